"""The RL sampler's command-line options, importable without torch (for ``dualwarp collect``'s parser).

The defaults here are those of :class:`dualwarp.rl.collect.RLSamplerConfig` (a test checks that).
"""

from __future__ import annotations

import argparse

__all__ = ["add_rl_arguments"]


def add_rl_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The RL sampler's options (for ``dualwarp collect --sampler rl`` and this module's command)."""
    if any(a.dest == "rl_dir" for a in p._actions):
        return p  # already added (e.g. by ``dualwarp collect`` itself)
    g = p.add_argument_group("RL sampler")
    g.add_argument("--rl-dir", metavar="DIR", help="prior, policy and rsl-rl logs (default <out>.rl)")
    g.add_argument(
        "--prior",
        choices=("learned", "geometric"),
        default=None,
        help="contact-point prior (default learned for picking-up, geometric otherwise)",
    )
    g.add_argument(
        "--top-fraction",
        type=float,
        default=None,
        help="share of the best-scored points the contacts come from (default 0.1 for picking-up, "
        "1.0 otherwise)",
    )
    g.add_argument(
        "--min-pair-distance",
        type=float,
        default=0.25,
        metavar="M",
        help="smallest contact-point distance [m] (default 0.25)",
    )
    g.add_argument("--prior-rounds", type=int, default=4, help="rounds of single-gripper trials")
    g.add_argument("--ppo-iterations", type=int, default=100, help="PPO iterations if no policy")
    g.add_argument("--contact-frame", choices=("rim", "world"), default="rim",
                   help="frame the policy's orientations are read in: turned about z to lie across the "
                   "rim at each contact (default), or the world frame (the paper's)")
    g.add_argument("--stochastic", action="store_true",
                   help="collect with actions sampled from the policy's Gaussian (default: its mean)")
    return p
