"""A fifth task added the documented way (a Task subclass and one register call) runs a batch."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch
import warp as wp

from dualwarp.tasks import SuccessThresholds, Task, get_task, register_task, task_names, unregister_task
from dualwarp.tasks.base import horizontal

from ..sim.conftest import box_variant, frame


@wp.func
def sliding_succeeded(th: SuccessThresholds, l: wp.vec3, displacement: wp.vec3, yaw: float, tilt: float,
                      tilt_dir: wp.vec3) -> int:
    """Any horizontal motion beyond ``min_distance``, upright."""
    if wp.length(wp.vec3(displacement[0], displacement[1], 0.0)) <= th.min_distance:
        return 0
    if tilt >= th.max_tilt:
        return 0
    return 1


@dataclass(frozen=True)
class Sliding(Task):
    """A toy task: slide the object anywhere (its parameter, a direction, is only the label)."""

    name: str = "sliding"
    train_categories: tuple[str, ...] = ("box",)
    test_categories: tuple[str, ...] = ("toaster",)

    success = sliding_succeeded

    def sample(self, count, *, generator=None, device=None):
        u = torch.rand(int(count), generator=generator, device=device or "cpu")
        return horizontal(6.283185307179586 * u)

    def label(self, displacement, yaw, tilt_direction):
        return torch.cat([displacement[:, :2], torch.zeros_like(displacement[:, 2:])], dim=1)


@pytest.fixture
def sliding():
    task = register_task(Sliding())
    yield task
    unregister_task(task.name)
    assert "sliding" not in task_names()


def test_a_registered_task_runs_an_engine_batch(sliding):
    from dualwarp.actions import ActionPair
    from dualwarp.models.networks import NetworkConfig
    from dualwarp.sim.engine import TrialEngine

    assert get_task("sliding") is sliding and "sliding" in task_names()
    assert NetworkConfig(task="sliding").task_dim == 3
    engine = TrialEngine([box_variant(0.2, 0.4, 0.2)], task="sliding", trial_count=2, device="cpu",
                         config=sliding.protocol(physics="realistic"))  # the points suit a 1x hand
    push = frame((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    # Trial 0 pushes the box along +x from its back face; trial 1 leaves both grippers in the air.
    task_param = sliding.sample(2, generator=torch.Generator().manual_seed(0))
    actions = ActionPair(
        p1=torch.tensor([[-0.2, 0.24, 0.15], [-0.2, 0.24, 1.5]]), R1=push.expand(2, 3, 3),
        p2=torch.tensor([[-0.2, -0.24, 0.15], [-0.2, -0.24, 1.5]]), R2=push.expand(2, 3, 3),
    )
    engine.reset(torch.zeros(2, dtype=torch.int64))
    out = engine.run(actions, task_param)
    assert out.valid.tolist() == [True, True]
    assert out.success.tolist() == [True, False]  # its own rule: any direction counts
    label = sliding.hindsight(out.displacement, out.yaw, out.tilt_direction, fallback=task_param)
    assert float(label[0, 0]) > 0.95


def test_registering_checks_the_task():
    with pytest.raises(ValueError, match="already registered"):
        register_task(Sliding(name="pushing"))
    with pytest.raises(ValueError, match="param_dim"):
        register_task(Sliding(name="twisting", param_dim=2))
    with pytest.raises(ValueError, match="built-in"):
        unregister_task("pushing")


def test_a_task_without_a_rule_names_what_it_lacks(sliding):
    lacks = r"task 'sliding' \(Sliding\) does not define heuristic\(\)"
    with pytest.raises(NotImplementedError, match=lacks):
        sliding.heuristic(torch.zeros(1, 7), torch.ones(1, 3), torch.zeros(1, 3))
