"""The cross-entropy method over the env's raw action: the alternative to PPO on the same budget.

One CEM *generation* is one env step, the same budget as one PPO iteration (``num_envs`` trials):
every env draws an action from a diagonal Gaussian ``N(mean, std^2)`` over R^n (the raw action
of :mod:`dualwarp.rl.actions`, so with the default residual mapping a bounded turn and offset of
the prior's grasp), the trials run, and the Gaussian is refitted to the best ``elite_fraction`` of
them by reward (mean and std, smoothed with the previous ones; std kept above ``min_std``).

The policy is state-independent: one residual for every contact the prior picks, read in each
contact's rim frame. Its action is the mean (``stochastic=False``, how collection uses it) or a draw.
Generation g draws with a generator seeded ``seed + g``, so a run continued from a saved policy
draws what the uninterrupted run would have.

Logs (``log_dir``): :class:`dualwarp.models.loop.RunLog` writes ``log.jsonl`` and tensorboard
(``tb/``) scalars ``cem/return`` (mean reward of the generation: episodes are one step),
``cem/elite_return``, ``cem/success``, ``cem/entropy`` (of the Gaussian [nats]), ``cem/std``.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

import torch

from dualwarp.models.loop import RunLog
from dualwarp.rl.actions import ActionMapping
from dualwarp.runtime import DEFAULT_SEED, SEED_BOUNDS

__all__ = ["CEMConfig", "CEMPolicy", "train_cem"]


@dataclass
class CEMConfig:
    """Settings of the cross-entropy method."""

    elite_fraction: float = 0.1
    """Share of a generation's trials (best rewards) the Gaussian is refitted to."""
    init_std: float = 0.3
    """Initial standard deviation of every raw action component (residual: about
    ``0.3 * sqrt(3) * max_angle`` of turn at first)."""
    min_std: float = 0.02
    """Smallest standard deviation (keeps exploring)."""
    smoothing: float = 0.5
    """Weight of a generation's elite estimate against the previous mean and std, in (0, 1]."""
    seed: int = field(default=DEFAULT_SEED, metadata=SEED_BOUNDS)
    """Seed of the draws (generation g: ``seed + g``)."""

    def __post_init__(self):
        if not (0.0 < self.elite_fraction <= 1.0 and 0.0 < self.smoothing <= 1.0
                and self.init_std > 0.0 and 0.0 <= self.min_std):
            raise ValueError(f"CEMConfig: need elite_fraction, smoothing in (0, 1], init_std > 0, "
                             f"min_std >= 0: {self}")


class CEMPolicy:
    """A diagonal Gaussian over the raw action, state-independent.

    Args:
        mapping: the env's action mapping (the mean starts at its ``initial_action``: the prior's grasp).
        contact_frame: the env's contact frame (kept with the policy, like the mapping).
        config: CEM settings (``init_std`` sets the initial std).
        device: where the tensors live.
    """

    def __init__(self, mapping: ActionMapping, *, contact_frame: str = "rim", config: CEMConfig | None = None,
                 device: str | torch.device = "cpu"):
        self.action_mapping = mapping
        self.contact_frame = contact_frame
        self.config = config or CEMConfig()
        self.mean = torch.tensor(mapping.initial_action, dtype=torch.float32, device=device)
        self.std = torch.full_like(self.mean, self.config.init_std)
        self.generations = 0
        """Generations trained so far."""
        self.device = torch.device(device)

    @property
    def entropy(self) -> float:
        """Differential entropy of the Gaussian [nats]."""
        return float((0.5 * torch.log(2 * math.pi * math.e * self.std.square())).sum())

    def draw(self, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``count`` actions from the Gaussian, shape [count, n]."""
        noise = torch.randn(count, self.mean.numel(), generator=generator, device=self.device)
        return self.mean + self.std * noise

    def actions(self, obs, *, stochastic: bool = False) -> torch.Tensor:
        """Actions [B, n] for observations ``obs`` (a TensorDict of B rows; only its size is used):
        the mean, or draws from the global torch generator with ``stochastic``."""
        B = obs.batch_size[0]
        if stochastic:
            return self.draw(B)
        return self.mean.expand(B, -1).clone()

    def state_dict(self) -> dict:
        """Plain tensors and numbers (CPU): ``mean``, ``std``, ``generations``, ``config``."""
        return {"mean": self.mean.cpu(), "std": self.std.cpu(), "generations": self.generations,
                "config": asdict(self.config)}

    @classmethod
    def from_state(cls, state: dict, mapping: ActionMapping, *, contact_frame: str,
                   device: str | torch.device = "cpu") -> CEMPolicy:
        """The policy of :meth:`state_dict` (for an env of that mapping and contact frame)."""
        policy = cls(mapping, contact_frame=contact_frame, config=CEMConfig(**state["config"]), device=device)
        if state["mean"].shape != policy.mean.shape:
            raise ValueError(f"CEM state has {state['mean'].numel()} action numbers, "
                             f"the mapping {mapping.dim}")
        policy.mean = state["mean"].to(device).float().clone()
        policy.std = state["std"].to(device).float().clone()
        policy.generations = int(state["generations"])
        return policy

    def update(self, actions: torch.Tensor, reward: torch.Tensor) -> dict[str, torch.Tensor]:
        """Refit to the elite of one generation's ``actions`` [B, n] and rewards [B] (in place).

        Returns:
            Device scalars ``elite_return`` (mean reward of the elite).
        """
        cfg = self.config
        k = max(1, math.ceil(cfg.elite_fraction * reward.numel()))
        top = reward.topk(k).indices
        elite = actions[top]
        mean = elite.mean(dim=0)
        std = elite.std(dim=0, unbiased=False)  # 0 for a single elite
        a = cfg.smoothing
        self.mean = (1 - a) * self.mean + a * mean
        self.std = ((1 - a) * self.std + a * std).clamp_min(cfg.min_std)
        self.generations += 1
        return {"elite_return": reward[top].mean()}


def train_cem(
    env,
    generations: int,
    *,
    policy: CEMPolicy | None = None,
    config: CEMConfig | None = None,
    log_dir: str | os.PathLike | None = None,
) -> CEMPolicy:
    """Run ``generations`` CEM generations on ``env`` (each one ``env.step``: ``env.num_envs`` trials).

    Args:
        env: a :class:`dualwarp.rl.env.DualGripperEnv`.
        generations: generations to run (>= 1).
        policy: continue this policy (default: a fresh one at the env's prior grasp).
        config: CEM settings of a fresh policy.
        log_dir: where ``log.jsonl`` and tensorboard's ``tb/`` go (None: no logs).

    Returns:
        The policy.
    """
    if generations < 1:
        raise ValueError(f"generations must be >= 1, got {generations}")
    policy = policy or CEMPolicy(env.action_mapping, contact_frame=env.contact_frame, config=config,
                                 device=env.device)
    if policy.action_mapping != env.action_mapping or policy.contact_frame != env.contact_frame:
        raise ValueError("train_cem: the policy's action mapping or contact frame is not the env's")
    log = RunLog(log_dir, tensorboard=True) if log_dir is not None else None
    try:
        for _ in range(int(generations)):
            g = torch.Generator(device=env.device).manual_seed(policy.config.seed + policy.generations)
            actions = policy.draw(env.num_envs, g)
            _, reward, _, extras = env.step(actions)
            stats = policy.update(actions, reward)
            if log is None:
                continue
            # One host sync a generation (a whole batch of trials), for the log line.
            log.scalars("cem", policy.generations, {
                "return": float(extras["log"]["/trial/return"]),
                "elite_return": float(stats["elite_return"]),
                "success": float(extras["log"]["/trial/success"]),
                "entropy": policy.entropy,
                "std": float(policy.std.mean()),
            })
    finally:
        if log is not None:
            log.close()
    return policy
