"""The one action-pair type: row selection, frames and validation."""

from __future__ import annotations

import pytest
import torch

from dualwarp.actions import ActionPair
from dualwarp.rotation import yaw_matrix


def _pair(B=4, seed=0, indices=True) -> ActionPair:
    g = torch.Generator().manual_seed(seed)
    R = yaw_matrix(torch.rand(2 * B, generator=g))
    i = torch.randint(0, 10, (2, B), generator=g)
    return ActionPair(torch.rand(B, 3, generator=g), R[:B], torch.rand(B, 3, generator=g), R[B:],
                      *(i if indices else (None, None)))


def test_take_where_and_cat_keep_rows_together():
    a, b = _pair(seed=0), _pair(seed=1)
    index = torch.tensor([2, 0])
    t = a.take(index)
    assert t.count == 2 and torch.equal(t.R2, a.R2[index]) and torch.equal(t.index1, a.index1[index])
    mask = torch.tensor([True, False, True, False])
    w = a.where(mask, b)
    for name in ("p1", "R1", "p2", "R2", "index1", "index2"):
        mine, theirs, got = getattr(a, name), getattr(b, name), getattr(w, name)
        assert torch.equal(got[mask], theirs[mask]) and torch.equal(got[~mask], mine[~mask]), name
    assert a.where(mask, _pair(indices=False)).index1 is None  # indices only where both have them
    c = ActionPair.cat([a, b])
    assert c.count == 8 and torch.equal(c.take(torch.arange(4, 8)).p2, b.p2)
    assert ActionPair.cat([a, _pair(indices=False)]).index2 is None


def test_on_scan_looks_up_the_points_and_turns_the_rotations():
    a = _pair()
    turn = yaw_matrix(torch.full((4,), 0.5))
    points = torch.rand(4, 10, 3)
    w = a.on_scan(turn, points)
    rows = torch.arange(4)
    assert torch.equal(w.p1, points[rows, a.index1]) and torch.equal(w.p2, points[rows, a.index2])
    torch.testing.assert_close(w.R1, turn @ a.R1)
    assert torch.equal(w.index2, a.index2)
    with pytest.raises(ValueError, match="needs the scan indices"):
        _pair(indices=False).on_scan(turn, points)


def test_identity_rotations_where_masked_and_checks():
    a = _pair()
    mask = torch.tensor([False, True, False, False])
    m = a.with_identity_where(mask)
    assert torch.equal(m.R1[1], torch.eye(3)) and torch.equal(m.R2[0], a.R2[0]) and torch.equal(m.p1, a.p1)
    a.check(4, where="test")
    with pytest.raises(ValueError, match=r"test: p1 must be finite with shape \[3, 3\], got \(4, 3\)"):
        a.check(3, where="test")
    a.p2[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"test: p2 must be finite"):
        a.check(4, where="test")


def test_a_pair_has_no_task_parameter():
    with pytest.raises(AttributeError):
        _pair().task_param = torch.zeros(4, 3)  # the engine takes it beside the pair
