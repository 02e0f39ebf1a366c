"""Cheap rollout recording on the device: body poses of a few worlds every ``stride`` steps.

A :class:`RolloutRecorder` attached to a :class:`dualwarp.sim.engine.TrialEngine` owns one
preallocated Warp buffer of shape [frames, recorded worlds, bodies per world] (transforms: x, y,
z, qx, qy, qz, qw). The engine launches :func:`dualwarp.sim.kernels.record_bodies_kernel` once per
step of :meth:`~dualwarp.sim.engine.TrialEngine.run`; the kernel reads the phase's step counter on
the device and writes only every ``stride`` steps, so the step loop stays graph-capturable and
nothing syncs with the host. After ``run`` the recorder keeps the round (device tensors, cloned)
in :attr:`rounds`; :func:`dualwarp.viz.rollout.log_rollout` streams it to rerun.

Frames: frame 0 is the grippers' spawn (before the first step of ``run``), then one frame every
``stride`` steps of each phase, then the final state if the last phase's length is not a multiple
of ``stride``. :attr:`times` gives each frame's simulated time since spawn [s].

This module needs no rerun: recording works on machines without it.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from dualwarp.sim import kernels as K

ROLES = ("pair", "solo1", "solo2")
"""The worlds of one trial: both grippers, gripper 1 alone, gripper 2 alone."""


@dataclass
class RolloutRound:
    """One recorded ``run`` (tensors on the engine's device unless moved with :meth:`to`).

    Attributes:
        task: task name.
        trials: trial index of each recorded world, int64 [R].
        roles: ``"pair"``, ``"solo1"`` or ``"solo2"`` of each recorded world, length R.
        worlds: engine world index of each recorded world, int64 [R].
        times: simulated time of each frame since spawn [s], float64 numpy [F].
        phases: name of the phase each frame belongs to, length F.
        body_q: body poses (x, y, z, qx, qy, qz, qw) [m], [F, R, bodies, 7]; bodies in the engine's
            world order: object, gripper 1 palm and its two fingers, gripper 2 palm and fingers.
        variant: asset index of the object in each recorded world, int64 [R].
        active: whether each gripper acts in the world (solo worlds park one), bool [R, 2].
        point: contact points [m], [R, 2, 3]. rotation: gripper rotations, [R, 2, 3, 3].
        task_param: task parameter in the world frame, [R, 3] (rotating: angle [rad], 0, 0).
        initial_pose, final_pose: object poses [R, 7].
        outcome: per recorded world's trial: success, solo1, solo2, positive, valid (bool),
            invalid_reason (int32), displacement [R, 3], yaw, tilt [R] of the recorded world.
    """

    task: str
    trials: torch.Tensor
    roles: list[str]
    worlds: torch.Tensor
    times: np.ndarray
    phases: list[str]
    body_q: torch.Tensor
    variant: torch.Tensor
    active: torch.Tensor
    point: torch.Tensor
    rotation: torch.Tensor
    task_param: torch.Tensor
    initial_pose: torch.Tensor
    final_pose: torch.Tensor
    outcome: dict[str, torch.Tensor]

    def to(self, device) -> RolloutRound:
        """A copy with every tensor on ``device``."""
        moved = {
            k: (v.to(device) if isinstance(v, torch.Tensor) else v)
            for k, v in self.__dict__.items()
            if k != "outcome"
        }
        return RolloutRound(**moved, outcome={k: v.to(device) for k, v in self.outcome.items()})


class RolloutRecorder:
    """Records the body poses of chosen trials' worlds during :meth:`TrialEngine.run`.

    Args:
        trials: indices of the trials to record (each < the engine's ``trial_count``).
        stride: record every ``stride`` simulation steps (>= 1).
        solo: also record each trial's two solo-replay worlds (needs an engine with ``solo=True``).
        max_rounds: how many of the latest rounds :attr:`rounds` keeps (older ones are dropped).

    Use::

        rec = RolloutRecorder([0, 1], stride=10, solo=True)
        engine = TrialEngine(assets, task="pushing", trial_count=B, recorder=rec)
        engine.reset(index); outcome = engine.run(actions, task_param)
        rec.rounds[-1]            # a RolloutRound
    """

    def __init__(
        self, trials: Sequence[int] = (0,), *, stride: int = 10, solo: bool = False, max_rounds: int = 1
    ):
        trials = [int(t) for t in trials]
        if not trials:
            raise ValueError("RolloutRecorder: trials must name at least one trial index")
        if len(set(trials)) != len(trials) or min(trials) < 0:
            raise ValueError(f"RolloutRecorder: trials must be distinct indices >= 0, got {trials}")
        if int(stride) < 1:
            raise ValueError(f"RolloutRecorder: stride must be >= 1, got {stride}")
        if int(max_rounds) < 1:
            raise ValueError(f"RolloutRecorder: max_rounds must be >= 1, got {max_rounds}")
        self.trials = trials
        self.stride = int(stride)
        self.solo = bool(solo)
        self.max_rounds = int(max_rounds)
        self.rounds: list[RolloutRound] = []
        self._engine_ref: weakref.ref | None = None
        self.generation = 0
        """Counts buffer allocations (the engine keys its captured graphs by it)."""

    # -- engine side ------------------------------------------------------------------------

    def attach(self, engine) -> None:
        """Allocate the frame buffer for ``engine`` (called by ``TrialEngine.set_recorder``).

        Re-attaching to the same engine keeps the buffer (graphs captured with it stay valid);
        every new allocation bumps :attr:`generation`.
        """
        if self._engine_ref is not None and self._engine_ref() is engine:
            return
        B = engine.trial_count
        if max(self.trials) >= B:
            raise ValueError(
                f"RolloutRecorder: trial index {max(self.trials)} >= the engine's trial_count {B}"
            )
        if self.solo and not engine.solo:
            raise ValueError("RolloutRecorder(solo=True) needs an engine built with solo=True")
        roles = ROLES if self.solo else ROLES[:1]
        self.world_trials = [t for _ in roles for t in self.trials]
        self.world_roles = [r for r in roles for _ in self.trials]
        self.world_index = [t + ROLES.index(r) * B for t, r in zip(self.world_trials, self.world_roles)]
        dt = engine.physics.dt
        bases: dict[str, int] = {}
        times = [0.0]
        phases = ["spawn"]
        frame, step0 = 1, 0
        for name, steps in engine.run_phases:
            bases[name] = frame
            n = steps // self.stride
            times += [(step0 + (k + 1) * self.stride) * dt for k in range(n)]
            phases += [name] * n
            frame += n
            step0 += steps
        last_steps = engine.run_phases[-1][1]
        self._final_frame = -1
        if last_steps % self.stride:
            self._final_frame = frame
            times.append(step0 * dt)
            phases.append(engine.run_phases[-1][0])
            frame += 1
        self._bases = bases
        self.times = np.asarray(times, dtype=np.float64)
        self.phases = phases
        self.frame_count = frame
        self.bodies = engine.layout.body_stride
        self._worlds = wp.array(
            np.asarray(self.world_index, dtype=np.int32), dtype=wp.int32, device=engine.device
        )
        self._frames = wp.zeros(
            (self.frame_count, len(self.world_index), self.bodies), dtype=wp.transform, device=engine.device
        )
        self._engine_ref = weakref.ref(engine)
        self.generation += 1

    def phase_frame_base(self, name: str) -> int:
        """Frame index of the first strided frame of phase ``name`` of ``run``."""
        return self._bases[name]

    def _launch(self, engine, base: int, always: int) -> None:
        wp.launch(
            K.record_bodies_kernel,
            dim=(len(self.world_index), self.bodies),
            inputs=[
                engine._step,
                self.stride,
                base,
                always,
                self._worlds,
                engine.layout.body_stride,
                engine.stepper.state.body_q,
            ],
            outputs=[self._frames],
        )

    def launch_step(self, engine, base: int) -> None:
        """The per-step launch (inside the engine's possibly captured step loop)."""
        self._launch(engine, base, 0)

    def launch_frame(self, engine, frame: int) -> None:
        """Write frame ``frame`` unconditionally from the current state."""
        self._launch(engine, frame, 1)

    def end_round(
        self, engine, point: torch.Tensor, rotation: torch.Tensor, task_param: torch.Tensor, outcome
    ) -> None:
        """Keep the finished round (device clones; no host sync beyond the engine's own).

        Args:
            engine: the engine that ran.
            point: contact points of all trials [m], [B, 2, 3]. rotation: [B, 2, 3, 3].
            task_param: world-frame task parameters, [B, 3].
            outcome: the :class:`~dualwarp.sim.engine.TrialOutcome` of the run.
        """
        if self._final_frame >= 0:
            self.launch_frame(engine, self._final_frame)
        dev = engine.torch_device
        trials = torch.as_tensor(self.world_trials, dtype=torch.int64, device=dev)
        worlds = torch.as_tensor(self.world_index, dtype=torch.int64, device=dev)
        role = torch.as_tensor([ROLES.index(r) for r in self.world_roles], dtype=torch.int64, device=dev)
        B = engine.trial_count
        disp = torch.cat([outcome.displacement[None], outcome.solo_displacement])  # [3, B, 3]
        yaw = torch.cat([outcome.yaw[None], outcome.solo_yaw])
        tilt = torch.cat([outcome.tilt[None], outcome.solo_tilt])
        pose0 = wp.to_torch(engine._pose0).view(-1, 7)
        pose1 = wp.to_torch(engine._pose1).view(-1, 7)
        out = {
            name: getattr(outcome, name)[trials].clone()
            for name in ("success", "solo1", "solo2", "positive", "valid", "invalid_reason")
        }
        out["world_success"] = wp.to_torch(engine._success)[worlds].bool()
        out["world_invalid"] = wp.to_torch(engine._invalid)[worlds].clone()
        out["displacement"] = disp[role, trials]
        out["yaw"] = yaw[role, trials]
        out["tilt"] = tilt[role, trials]
        rnd = RolloutRound(
            task=engine.task,
            trials=trials,
            roles=list(self.world_roles),
            worlds=worlds,
            times=self.times.copy(),
            phases=list(self.phases),
            body_q=wp.to_torch(self._frames)
            .view(self.frame_count, len(self.world_index), self.bodies, 7)
            .clone(),
            variant=wp.to_torch(engine._variant)[worlds].to(torch.int64),
            active=wp.to_torch(engine._active).view(-1, 2)[worlds].bool(),
            point=point[trials % B].clone(),
            rotation=rotation[trials % B].clone(),
            task_param=task_param[trials].clone(),
            initial_pose=pose0[worlds].clone(),
            final_pose=pose1[worlds].clone(),
            outcome=out,
        )
        self.rounds.append(rnd)
        del self.rounds[: -self.max_rounds]


__all__ = ["ROLES", "RolloutRecorder", "RolloutRound"]
