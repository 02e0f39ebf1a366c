"""A synthetic interaction dataset with a known success rule, for tests, benchmarks and demos.

Each record follows the training batch contract (see :mod:`dualwarp.models.training`): a cloud of
points on the surface of a random box (centred, camera-base frame), a task parameter, two
contact points drawn from the cloud (``p1_index``/``p2_index`` index into ``pcs``), two
orientations (6D) and an outcome given by the rule

    success  iff  the contact points lie on opposite sides of the plane y = 0
                  and the approach directions face each other (a1 . a2 < 0).

Approach directions are drawn around the inward direction (-p, normalised, plus Gaussian
noise), finger axes uniformly about them; records are picked so that ``positive_fraction`` of
them succeed. Generation is vectorised torch and seeded, so a dataset is reproducible.
"""

from __future__ import annotations

import math

import torch
from torch.utils.data import Dataset

from dualwarp.rotation import rotation_to_6d
from dualwarp.tasks import get_task


def box_surface_points(count: int, points: int, *, generator: torch.Generator) -> torch.Tensor:
    """Points on the surfaces of ``count`` random boxes (sides 0.2-0.8 m), centred: [count, points, 3]."""
    size = 0.2 + 0.6 * torch.rand(count, 1, 3, generator=generator)
    u = torch.rand(count, points, 3, generator=generator) * 2.0 - 1.0
    face_axis = torch.randint(0, 3, (count, points), generator=generator)
    face_sign = torch.randint(0, 2, (count, points), generator=generator).float() * 2.0 - 1.0
    u.scatter_(2, face_axis[..., None], face_sign[..., None])
    return 0.5 * u * size


def success_rule(p1: torch.Tensor, p2: torch.Tensor, a1: torch.Tensor, a2: torch.Tensor) -> torch.Tensor:
    """The synthetic rule: points [B, 3] [m] on opposite sides of y = 0 and a1 . a2 < 0 -> bool [B]."""
    return (p1[:, 1] * p2[:, 1] < 0) & ((a1 * a2).sum(-1) < 0)


def actionable_second_points(pcs: torch.Tensor, p1: torch.Tensor) -> torch.Tensor:
    """The rule's right answer for an affordance map: the points where some second action succeeds.

    Given u1 = (p1, R1), a second gripper succeeds at p2 for some orientation (one facing a1) iff
    p2 lies on the other side of y = 0 than p1, whatever R1.

    Args:
        pcs: clouds [m], shape [B, N, 3]; p1: first contact points [m], shape [B, 3].

    Returns:
        bool [B, N].
    """
    return pcs[..., 1] * p1[:, None, 1] < 0


class SyntheticPairDataset(Dataset):
    """Interactions on random boxes with the success rule of :func:`success_rule`.

    Args:
        size: number of records.
        num_clouds: distinct clouds the records share.
        num_points: points a cloud.
        task: task name (sets the task parameter: a random horizontal unit vector, or an angle
            [rad] in [-pi/2, pi/2] for a task with an angle parameter).
        positive_fraction: fraction of successful records.
        approach_noise: standard deviation of the noise added to the inward direction (unitless).
        seed: generator seed.
    """

    def __init__(self, size: int, *, num_clouds: int = 8, num_points: int = 256, task: str = "pushing",
                 positive_fraction: float = 0.5, approach_noise: float = 0.8, seed: int = 0):
        if size < 1 or num_clouds < 1 or num_points < 2:
            raise ValueError(f"SyntheticPairDataset: size, num_clouds >= 1 and num_points >= 2 needed, got "
                             f"{size}, {num_clouds}, {num_points}")
        if not 0.0 <= positive_fraction <= 1.0:
            raise ValueError(f"positive_fraction must be in [0, 1], got {positive_fraction}")
        g = torch.Generator().manual_seed(int(seed))
        self.task_name = task
        self.clouds = box_surface_points(num_clouds, num_points, generator=g)
        want_pos = round(size * positive_fraction)
        pool = 8 * size + 64
        cloud = torch.randint(0, num_clouds, (pool,), generator=g)
        i1 = torch.randint(0, num_points, (pool,), generator=g)
        i2 = torch.randint(0, num_points, (pool,), generator=g)
        p1, p2 = self.clouds[cloud, i1], self.clouds[cloud, i2]
        r1, r2 = self._orientations(p1, approach_noise, g), self._orientations(p2, approach_noise, g)
        ok = success_rule(p1, p2, r1[:, :, 0], r2[:, :, 0])
        pos = torch.nonzero(ok).squeeze(1)[:want_pos]
        neg = torch.nonzero(~ok).squeeze(1)[: size - want_pos]
        if pos.numel() < want_pos or neg.numel() < size - want_pos:
            raise RuntimeError("SyntheticPairDataset: candidate pool too small; lower positive_fraction")
        pick = torch.cat([pos, neg])[torch.randperm(size, generator=g)]
        self.cloud_index = cloud[pick]
        self.p1_index, self.p2_index = i1[pick], i2[pick]
        self.p1, self.p2 = p1[pick], p2[pick]
        self.rot1, self.rot2 = rotation_to_6d(r1[pick]), rotation_to_6d(r2[pick])
        self.success = ok[pick].float()
        # The rule ignores the task: its parameter is a random horizontal direction, or an angle.
        if get_task(task).param_dim == 1:
            self.task = (torch.rand(size, 1, generator=g) - 0.5) * math.pi
        else:
            yaw = torch.rand(size, generator=g) * 2 * math.pi
            self.task = torch.stack([yaw.cos(), yaw.sin(), torch.zeros_like(yaw)], -1)

    @staticmethod
    def _orientations(p: torch.Tensor, noise: float, g: torch.Generator) -> torch.Tensor:
        a = -p / p.norm(dim=-1, keepdim=True).clamp_min(1e-6) + noise * torch.randn(p.shape, generator=g)
        a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        f = torch.randn(p.shape, generator=g)
        f = f - (f * a).sum(-1, keepdim=True) * a
        f = f / f.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        return torch.stack([a, f, torch.linalg.cross(a, f, dim=-1)], dim=-1)

    def __len__(self) -> int:
        return int(self.success.shape[0])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {
            "pcs": self.clouds[self.cloud_index[i]],
            "task": self.task[i],
            "p1": self.p1[i],
            "p2": self.p2[i],
            "R1": self.rot1[i],
            "R2": self.rot2[i],
            "success": self.success[i],
            "p1_index": self.p1_index[i],
            "p2_index": self.p2_index[i],
            "scene": self.cloud_index[i],  # the cloud's index: the records of one cloud share its scan
        }
