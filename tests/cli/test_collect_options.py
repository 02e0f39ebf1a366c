"""The RL sampler's command-line options: defaults agree with RLSamplerConfig, task-dependent choices."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from dualwarp.cli.collect import add_rl_arguments, rl_sampler_config
from dualwarp.rl.collect import RLSamplerConfig, default_rl_dir


def _parser():
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/data")
    add_rl_arguments(p)
    add_rl_arguments(p)  # a second call adds nothing (no argparse conflict)
    return p


def test_defaults_match_the_sampler_config():
    args = _parser().parse_args([])
    assert rl_sampler_config(args, "picking-up") == RLSamplerConfig()
    push = rl_sampler_config(args, "pushing")
    assert push.prior == "geometric" and push.top_fraction == 1.0 and push.actions == "rot6d"
    args = _parser().parse_args(
        ["--prior", "geometric", "--top-fraction", "0.2", "--stochastic", "--seed", "4"]
    )
    cfg = rl_sampler_config(args, "picking-up")
    assert (cfg.prior, cfg.top_fraction, cfg.stochastic, cfg.seed) == ("geometric", 0.2, True, 4)
    assert not rl_sampler_config(_parser().parse_args([]), "picking-up").stochastic
    assert default_rl_dir("runs/data").as_posix() == "runs/data.rl"


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="top_fraction"):
        RLSamplerConfig(top_fraction=0.0)
    with pytest.raises(ValueError, match="prior"):
        RLSamplerConfig(prior="magic")
    with pytest.raises(ValueError, match="contact_frame"):
        RLSamplerConfig(contact_frame="camera")


def test_the_top_level_parser_imports_without_torch():
    code = "import sys, dualwarp.cli; dualwarp.cli.build_parser([]); assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_dualwarp_collect_takes_the_rl_sampler():
    from dualwarp.cli import build_parser

    argv = [
        "collect",
        "--task",
        "picking-up",
        "--positives",
        "3",
        "--out",
        "d",
        "--sampler",
        "rl",
        "--prior",
        "geometric",
    ]
    args = build_parser(argv).parse_args(argv)
    assert args.sampler == "rl"
    assert rl_sampler_config(args, args.task).prior == "geometric"
    argv = ["collect", "--task", "pushing", "--positives", "3", "--out", "d"]
    assert build_parser(argv).parse_args(argv).sampler == "random"
