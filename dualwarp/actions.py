"""The one dual-gripper action-pair type: what every proposer returns and the trial engine runs.

An :class:`ActionPair` is a batch of B pairs u1 = (p1, R1), u2 = (p2, R2) in one frame (the world
frame for the engine, the camera-base frame for the networks and the random sampler), with the
scan indices of the contact points where they are scan points. The task parameter is not part of
it: the engine takes it beside the pair (``engine.run(pair, task_param)``).

Rotations are matrices everywhere outside the networks (their 6D encoding, approach and finger
columns, is :func:`dualwarp.rotation.rotation_to_6d` / :func:`~dualwarp.rotation.rotation_from_6d`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch

__all__ = ["ActionPair"]


@dataclass(slots=True)
class ActionPair:
    """A batch of B dual-gripper action pairs in one frame (torch tensors on one device).

    Slotted, so that setting a field it does not have (say the task parameter) fails loudly.
    """

    p1: torch.Tensor
    """First contact points [m], shape [B, 3]."""
    R1: torch.Tensor
    """First gripper rotations (columns approach, finger, approach x finger), shape [B, 3, 3]."""
    p2: torch.Tensor
    """Second contact points [m], shape [B, 3]."""
    R2: torch.Tensor
    """Second gripper rotations, shape [B, 3, 3]."""
    index1: torch.Tensor | None = None
    """Index of p1 in its scan, int64 [B] (None where the proposer does not pick scan points)."""
    index2: torch.Tensor | None = None
    """Index of p2 in its scan, int64 [B] (None likewise)."""

    @property
    def count(self) -> int:
        """The number of pairs B."""
        return int(self.p1.shape[0])

    def _map(self, fn) -> ActionPair:
        """A pair of ``fn(name, value)`` for every field that is set (None stays None)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return ActionPair(**{k: None if v is None else fn(k, v) for k, v in values.items()})

    def take(self, index: torch.Tensor) -> ActionPair:
        """The pairs ``index`` (int64 [K]), in that order."""
        return self._map(lambda _, v: v[index])

    def to(self, device: str | torch.device) -> ActionPair:
        """The pair on ``device``."""
        return self._map(lambda _, v: v.to(device))

    def where(self, mask: torch.Tensor, other: ActionPair) -> ActionPair:
        """Rows of ``other`` where ``mask`` ([B] bool) is True, rows of ``self`` elsewhere (indices
        are kept only where both pairs have them)."""
        def pick(name: str, mine: torch.Tensor) -> torch.Tensor | None:
            theirs = getattr(other, name)
            if theirs is None:
                return None
            return torch.where(mask.reshape(-1, *([1] * (mine.dim() - 1))), theirs, mine)

        return self._map(pick)

    def with_identity_where(self, mask: torch.Tensor) -> ActionPair:
        """Identity rotations where ``mask`` ([B] bool) is True, e.g. the rows of scans without two
        usable points, so that the engine's checks see finite input; points and indices kept."""
        m = mask[:, None, None]
        eye = torch.eye(3, dtype=self.R1.dtype, device=self.R1.device).expand(self.count, 3, 3)
        return ActionPair(self.p1, torch.where(m, eye, self.R1), self.p2, torch.where(m, eye, self.R2),
                          self.index1, self.index2)

    def on_scan(self, rotation: torch.Tensor, points: torch.Tensor) -> ActionPair:
        """This pair of scan points in another frame of the same scans.

        Args:
            rotation: the other frame's axes of this one, shape [B, 3, 3] (``R -> rotation @ R``),
                e.g. the camera-base axes as world columns.
            points: the scans' points in the other frame [m], shape [B, N, 3]; the contact points
                are looked up there by index (exact scan points, so that the two frames agree).

        Raises:
            ValueError: the pair has no scan indices.
        """
        if self.index1 is None or self.index2 is None:
            raise ValueError("ActionPair.on_scan needs the scan indices index1 and index2")
        rows = torch.arange(self.count, device=points.device)
        i1, i2 = self.index1.to(points.device), self.index2.to(points.device)
        rotation = rotation.to(points.device)
        return ActionPair(points[rows, i1], rotation @ self.R1.to(points.device), points[rows, i2],
                          rotation @ self.R2.to(points.device), i1, i2)

    def check(self, count: int, *, where: str) -> None:
        """Raise ``ValueError`` naming ``where`` unless the pair is ``count`` finite points [count, 3]
        and rotations [count, 3, 3]."""
        shapes = {"p1": [count, 3], "R1": [count, 3, 3], "p2": [count, 3], "R2": [count, 3, 3]}
        for name, shape in shapes.items():
            v = getattr(self, name)
            if list(v.shape) != shape or not bool(torch.isfinite(v).all()):
                raise ValueError(f"{where}: {name} must be finite with shape {shape}, got {tuple(v.shape)}")

    @staticmethod
    def cat(pairs: Sequence[ActionPair]) -> ActionPair:
        """The pairs of ``pairs`` one after the other (indices kept where every part has them)."""
        out = {}
        for f in fields(ActionPair):
            parts = [getattr(p, f.name) for p in pairs]
            out[f.name] = None if any(v is None for v in parts) else torch.cat(parts)
        return ActionPair(**out)
