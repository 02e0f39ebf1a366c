"""The spawn-contact rule of the stages that judge proposals (evaluation, adaptation)."""

import pytest
import torch

from dualwarp.sim.kernels import INVALID_REASONS, INVALID_SPAWN_CONTACT
from dualwarp.trials.judging import judged_valid, spawn_contact_rule, spawned_in_contact


def test_a_spawn_in_contact_is_judged_under_released_and_invalid_under_realistic():
    assert spawn_contact_rule("profile", "released") == "runs"
    assert spawn_contact_rule("profile", "realistic") == "fails"
    assert spawn_contact_rule("fails", "released") == "fails"
    with pytest.raises(ValueError, match="spawn_contact must be one of"):
        spawn_contact_rule("sometimes", "released")


def test_only_the_spawn_contact_bit_is_forgiven():
    spawn = int(INVALID_SPAWN_CONTACT)
    other = next(bit for bit in INVALID_REASONS if bit != spawn)
    reason = torch.tensor([0, spawn, other, spawn | other])
    assert judged_valid(reason, "runs").tolist() == [True, True, False, False]
    assert judged_valid(reason, "fails").tolist() == [True, False, False, False]
    assert spawned_in_contact(reason).tolist() == [False, True, False, True]
    with pytest.raises(ValueError, match="'runs' or 'fails'"):
        judged_valid(reason, "profile")
