"""The one training loop of dualwarp: every trainer supplies networks, a loss and batches, and runs it.

Its users: the perception stages (:func:`dualwarp.models.training.train_stage`), the M-Where2Act
baseline (:func:`dualwarp.baselines.where2act.train_where2act`), the RL sampler's single-gripper
prior (:func:`dualwarp.rl.prior.train_prior`) and collaborative adaptation's fine-tuning and
distillation (:func:`dualwarp.adaptation.adapt`). A user builds its networks and optimizer, then

.. code-block:: python

    loop = TrainLoop({"c2": c2, "p2": p2}, optimizer, scheduler, device=device, amp=True,
                     checkpoint=CheckpointSpec(path, kind="perception", stage="c2p2", config=...,
                                               network_config=..., every=500))
    if ckpt is not None:
        loop.resume(ckpt)                       # weights, optimizer, scheduler, step, RNG
    result = loop.run(loss, batches, total_steps, log_dir=path.parent, log_every=20, progress=True)

and the loop owns the rest:

* **steps**: ``batches(step)`` gives the batches of the steps from ``step`` on (a batch source
  that a resumed run asks for the batches the straight run got, e.g. orders keyed by seed and
  epoch); each step evaluates ``loss(batch, step)`` (a dict of scalar terms, ``"total"`` the one
  minimised; ``step`` counts the steps before it), then zero-grads, back-propagates, steps the
  optimizer and the optional scheduler (:func:`optimizer_step`);
* **mixed precision**: with ``amp`` on CUDA the loss runs under bf16 autocast (:func:`autocast`);
  the backward pass and the step outside it;
* **several processes**: when a ``torch.distributed`` process group is initialised (``torchrun``),
  the trained modules are wrapped in ``DistributedDataParallel`` (:meth:`TrainLoop.wrap` gives the
  wrappers, for the loss to call), logged terms are means over the ranks, only rank 0 logs and
  writes, and a checkpoint keeps every rank's RNG state (``rng_ranks``); the batch source shards;
* **resumption**: :meth:`TrainLoop.resume` restores what :meth:`TrainLoop.save` wrote, RNG states
  included, so that a resumed run continues bit-exactly; a run resumed from a finished checkpoint
  at its last step does nothing;
* **progress and logs**: a tqdm bar, and the mean terms of every ``log_every`` steps (plus the
  learning rate) through :class:`RunLog` (``log.jsonl`` and, when installed, tensorboard);
* **early stopping**: an ``after_step`` callback that sets ``stop_requested`` ends the run after
  that step with a finished checkpoint marked ``stopped_early`` (which a later call treats as
  finished); :class:`EarlyStopping` keeps the counters of the usual rule (stop after ``patience``
  validations without a new lowest value) and goes into checkpoints;
* **time budgets**: a callback that sets ``pause_requested`` ends the run after that step with an
  unfinished checkpoint (a later call resumes it), e.g. at a wall-clock deadline;
* **checkpoints**: one payload of the common schema (:func:`dualwarp.models.checkpoint.checkpoint_payload`),
  written atomically every ``CheckpointSpec.every`` steps (or when ``save_at`` says), and at the
  end with ``done`` set.

The loop draws nothing from torch's global random generator, so a user's draws (initial weights,
proposal noise) stay what they were before the loop took them over.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from dualwarp.models.checkpoint import checkpoint_payload, save_checkpoint

LossFn = Callable[[dict, int], Mapping[str, torch.Tensor]]
"""``loss(batch, step) -> {"total": ..., term: ...}``: scalar tensors of one batch (``step``: the
optimizer steps done before this one)."""
BatchSource = Callable[[int], Iterable] | Iterable
"""``batches(start)``: the batches of steps ``start``, ``start + 1``, ...; or a plain iterable (its
batches from step 0 on; such a loop cannot resume mid-way)."""


# --------------------------------------------------------------------------------------- helpers
def process_group() -> tuple[int, int]:
    """(rank, world size) of the default ``torch.distributed`` process group, (0, 1) without one."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def autocast(device: torch.device | str, enabled: bool):
    """bf16 autocast on ``device`` when ``enabled`` and it is a CUDA device, else a no-op context."""
    if enabled and torch.device(device).type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def rng_state(device: torch.device) -> dict:
    """The global torch generator states: the CPU one, and ``device``'s when it is a CUDA device."""
    state = {"cpu": torch.random.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict, device: torch.device) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.random.set_rng_state(state["cpu"].cpu())
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"].cpu(), device)


def optimizer_step(optimizer: torch.optim.Optimizer, scheduler,
                   losses: Callable[[], Mapping[str, torch.Tensor]], *,
                   context=None) -> dict[str, torch.Tensor]:
    """One optimizer step: ``losses()`` (under ``context``, e.g. :func:`autocast`), zero-grad,
    backward of ``"total"``, optimizer and scheduler steps. Returns the detached terms (no host sync)."""
    with context if context is not None else contextlib.nullcontext():
        terms = losses()
    optimizer.zero_grad(set_to_none=True)
    terms["total"].backward()
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return {k: v.detach() for k, v in terms.items()}


# --------------------------------------------------------------------------------------- logging
class RunLog:
    """Scalars of one run to ``<directory>/log.jsonl`` and, when installed and wanted, tensorboard
    (``<directory>/tb``). Each record is ``{"split", "step", "time", **values}``."""

    def __init__(self, directory: Path, *, tensorboard: bool, fresh: bool = False):
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / "log.jsonl"
        if fresh:
            self.path.write_text("", encoding="utf-8")
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional; log.jsonl always exists
                SummaryWriter = None
            if SummaryWriter is not None:
                self.writer = SummaryWriter(str(directory / "tb"))

    def scalars(self, split: str, step: int, values: dict[str, float]) -> None:
        """Log ``values`` of ``split`` (e.g. "train" or "val") at ``step``."""
        now = _dt.datetime.now(_dt.timezone.utc).isoformat()
        rec = {"split": split, "step": int(step), "time": now, **values}
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")
        if self.writer is not None:
            for k, v in values.items():
                self.writer.add_scalar(f"{split}/{k}", v, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


class NoLog:
    """What a loop without a log directory, and ranks other than 0, log to: nothing."""

    def scalars(self, split: str, step: int, values: dict[str, float]) -> None:
        pass

    def close(self) -> None:
        pass


def read_run_log(directory: str | os.PathLike) -> list[dict]:
    """The records of ``<directory>/log.jsonl`` (empty when there is none)."""
    path = Path(directory) / "log.jsonl"
    if not path.is_file():
        return []
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


# --------------------------------------------------------------------------------------- the loop
@dataclass
class EarlyStopping:
    """Model selection on a validation figure: the lowest value seen, where it came, and whether the
    run should stop because ``patience`` validations in a row brought no improvement.

    Its :meth:`state` goes into checkpoints, so a resumed run keeps counting where it stopped.
    """

    patience: int | None = None
    """Validations without a new lowest value before :attr:`stop` turns True (None: never)."""
    min_delta: float = 0.0
    """An improvement must lower the best value by more than this."""
    best: float = math.inf
    """Lowest value seen."""
    best_step: int = -1
    """The step of :attr:`best` (-1: none yet)."""
    since_best: int = 0
    """Validations since :attr:`best`."""

    def __post_init__(self):
        if self.patience is not None and int(self.patience) < 1:
            raise ValueError(f"EarlyStopping.patience must be >= 1 or None, got {self.patience}")
        if not self.min_delta >= 0.0:
            raise ValueError(f"EarlyStopping.min_delta must be >= 0, got {self.min_delta}")

    def update(self, value: float, step: int) -> bool:
        """Count one validation of ``value`` at ``step``; True when it is the new best (a
        non-finite value never is)."""
        if math.isfinite(value) and value < self.best - self.min_delta:
            self.best, self.best_step, self.since_best = float(value), int(step), 0
            return True
        self.since_best += 1
        return False

    @property
    def stop(self) -> bool:
        """Whether ``patience`` validations in a row brought no new best."""
        return self.patience is not None and self.since_best >= self.patience

    def state(self) -> dict:
        """The counters, for a checkpoint."""
        return {"best": self.best, "best_step": self.best_step, "since_best": self.since_best}

    def load_state(self, state: Mapping | None) -> None:
        """Restore :meth:`state` (None: keep the fresh counters)."""
        if state:
            self.best = float(state["best"])
            self.best_step = int(state["best_step"])
            self.since_best = int(state["since_best"])


@dataclass
class CheckpointSpec:
    """Where and what a :class:`TrainLoop` writes (the common schema of
    :mod:`dualwarp.models.checkpoint`)."""

    path: Path
    """The checkpoint file."""
    kind: str
    """The writer (one of :data:`dualwarp.models.checkpoint.KINDS`)."""
    stage: str
    """Its name within the kind."""
    config: dict
    """Training settings."""
    network_config: dict
    """Network sizes."""
    every: int | None = None
    """Write every this many steps (None: only when ``save_at`` says, and at the end)."""
    extra: Callable[[], dict] | None = None
    """The kind's own keys, asked for at every write."""
    physics_profile: dict | None = None
    """The physics profile of the simulated data or trials the networks learn from
    (:class:`dualwarp.tasks.PhysicsProfile` as a dict; None: synthetic data)."""


@dataclass
class LoopResult:
    """What :meth:`TrainLoop.run` returns."""

    step: int
    """Optimizer steps done in all."""
    ran: int
    """Steps run by this call."""
    train: dict[str, float]
    """Mean terms of the last logged window, and ``lr`` (empty without logging)."""
    last: dict[str, float]
    """Terms of the last step this call ran (empty when it ran none)."""
    paused: bool = False
    """The run ended at ``pause_requested`` before its last step (its checkpoint is unfinished)."""


class TrainLoop:
    """Optimizes ``modules`` with ``optimizer`` over a batch source (module docstring).

    Args:
        modules: the trained networks by name: checkpointed (``networks``) and, in a multi-process
            run, wrapped in DistributedDataParallel.
        optimizer: over their parameters.
        scheduler: stepped after every optimizer step (or None).
        device: the device the networks and batches are on.
        amp: bf16 autocast around the loss on CUDA.
        distributed: use DDP when a process group is initialised (False: every process trains alone).
        checkpoint: where and what to write (None: nothing is written).
    """

    def __init__(self, modules: Mapping[str, nn.Module], optimizer: torch.optim.Optimizer, scheduler=None, *,
                 device: torch.device | str, amp: bool = False, distributed: bool = True,
                 checkpoint: CheckpointSpec | None = None):
        self.modules = dict(modules)
        self.optimizer, self.scheduler = optimizer, scheduler
        self.device = torch.device(device)
        self.amp = bool(amp)
        self.rank, self.world = process_group() if distributed else (0, 1)
        self.main = self.rank == 0
        self.checkpoint = checkpoint
        self.step = 0
        self.resumed: dict | None = None
        self.log: RunLog | NoLog = NoLog()
        self.last: dict[str, torch.Tensor] = {}
        self._wrapped: dict[str, nn.Module] | None = None
        self.stop_requested = False
        """Set by an ``after_step`` callback (e.g. early stopping) to end :meth:`run` after this step:
        the finished checkpoint is written with ``stopped_early``."""
        self.pause_requested = False
        """Set by an ``after_step`` callback (e.g. a time budget) to end :meth:`run` after this step
        with an unfinished checkpoint, which a later call resumes (every rank must set it alike)."""
        self._sums: dict[str, torch.Tensor] = {}
        self._window = 0
        """The terms summed over the steps since the last log line, and how many steps: saved with a
        checkpoint, so that a resumed run's first log line averages the same steps as a straight run's."""

    def resume(self, ckpt: Mapping) -> None:
        """Continue from a checkpoint :meth:`save` wrote: module, optimizer and scheduler states,
        the step and this rank's RNG state (a multi-process checkpoint resumes with as many ranks)."""
        self.check_world(ckpt)
        for name, module in self.modules.items():
            module.load_state_dict(ckpt["networks"][name])
        if ckpt.get("optimizer") is not None:
            self.optimizer.load_state_dict(ckpt["optimizer"])
        if self.scheduler is not None and ckpt.get("scheduler") is not None:
            self.scheduler.load_state_dict(ckpt["scheduler"])
        self.step = int(ckpt["step"])
        rng = ckpt["rng_ranks"][self.rank] if self.world > 1 else ckpt.get("rng")
        if rng is not None:
            set_rng_state(rng, self.device)
        window = (ckpt.get("log_window_ranks") or [None] * self.world)[self.rank] if self.world > 1 \
            else ckpt.get("log_window")
        window = window or {"sums": {}, "count": 0}
        self._sums = {k: torch.tensor(v, dtype=torch.float32, device=self.device)
                      for k, v in window["sums"].items()}
        self._window = int(window["count"])
        self.resumed = dict(ckpt)

    def check_world(self, ckpt: Mapping) -> None:
        """Raise ValueError unless ``ckpt`` was written by as many processes as this loop has."""
        saved = ckpt.get("world_size", 1)
        if saved != self.world:
            where = self.checkpoint.path if self.checkpoint is not None else "checkpoint"
            raise ValueError(f"{where}: checkpoint was trained by {saved} process(es), this run has "
                             f"{self.world}; resume with the same number or pass resume=False")

    def finished(self, total: int) -> bool:
        """Whether the loop resumed from a finished checkpoint with ``total`` steps done, or one that
        stopped early (:meth:`run` then does nothing)."""
        if self.resumed is None or not self.resumed.get("done"):
            return False
        return self.step >= total or bool(self.resumed.get("stopped_early"))

    def wrap(self) -> dict[str, nn.Module]:
        """The modules' forward passes to train through: their DistributedDataParallel wrappers in a
        multi-process run (built once; they broadcast rank 0's weights), else the modules."""
        if self._wrapped is None:
            if self.world > 1:
                from torch.nn.parallel import DistributedDataParallel

                dev = self.device
                ids = [dev.index] if dev.type == "cuda" and dev.index is not None else None
                self._wrapped = {n: DistributedDataParallel(m, device_ids=ids)
                                 for n, m in self.modules.items()}
                # 1x1 convolutions' weight gradients [C', C, 1, 1] get strides that differ from the
                # bucket views' in the size-1 dimensions only: the reducer copies them, nothing is wrong
                warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
            else:
                self._wrapped = dict(self.modules)
        return self._wrapped

    def autocast(self):
        """The loss's mixed-precision context (:func:`autocast` with this loop's ``amp``)."""
        return autocast(self.device, self.amp)

    def save(self, *, done: bool) -> None:
        """Write the checkpoint; every rank calls it (a multi-process run gathers the RNG states),
        rank 0 writes."""
        spec = self.checkpoint
        if spec is None:
            return
        rng = rng_state(self.device)
        window = {"sums": {k: float(v) for k, v in self._sums.items()}, "count": self._window}
        rng_ranks = window_ranks = None
        if self.world > 1:
            gathered = [None] * self.world
            torch.distributed.all_gather_object(gathered, (rng, window))
            rng_ranks, window_ranks = [g[0] for g in gathered], [g[1] for g in gathered]
        if not self.main:
            return
        # the last step's terms (those of the checkpoint resumed from, when this call ran none)
        last = ({k: float(v) for k, v in self.last.items()} if self.last
                else dict((self.resumed or {}).get("last_losses") or {}))
        save_checkpoint(spec.path, checkpoint_payload(
            kind=spec.kind, stage=spec.stage, config=spec.config, network_config=spec.network_config,
            networks={n: m.state_dict() for n, m in self.modules.items()},
            optimizer=self.optimizer.state_dict(),
            scheduler=self.scheduler.state_dict() if self.scheduler is not None else None,
            step=self.step, done=done, rng=rng, physics_profile=spec.physics_profile, last_losses=last,
            log_window=window, stopped_early=done and self.stop_requested,
            **(spec.extra() if spec.extra is not None else {}),
            **({"world_size": self.world, "rng_ranks": rng_ranks, "log_window_ranks": window_ranks}
               if self.world > 1 else {}),
        ))

    def run(
        self,
        loss: LossFn,
        batches: BatchSource,
        total: int,
        *,
        log_dir: str | os.PathLike | None = None,
        tensorboard: bool = False,
        log_every: int | None = None,
        progress: bool = False,
        desc: str = "train",
        save_at: Callable[[int], bool] | None = None,
        after_step: Callable[[TrainLoop], None] | None = None,
        finish: Callable[[TrainLoop], None] | None = None,
    ) -> LoopResult:
        """Train until ``total`` steps are done in all, then write the finished checkpoint.

        Args:
            loss: ``loss(batch, step)`` (:data:`LossFn`).
            batches: the batch source (:data:`BatchSource`); it must last until ``total``.
            total: optimizer steps in all (a resumed loop runs ``total - step``).
            log_dir: where :class:`RunLog` writes (rank 0; None: no log). A loop that did not
                resume starts the log afresh.
            tensorboard: also log to tensorboard when installed.
            log_every: log the mean terms every this many steps and at the last (None: never).
            progress: show a tqdm bar (rank 0).
            desc: the bar's label.
            save_at: ``save_at(step)``: also write the checkpoint after this step (besides every
                ``checkpoint.every`` steps).
            after_step: called after every step (after logging, before writing), e.g. to validate
                (the loop's ``step`` and ``log`` are there to use); setting the loop's
                ``stop_requested`` ends the run after this step (every rank must set it alike),
                its ``pause_requested`` too but with an unfinished checkpoint.
            finish: called once after the last step, before the finished checkpoint is written.

        Returns:
            A :class:`LoopResult`.
        """
        from tqdm.auto import tqdm

        if self.finished(total):
            return LoopResult(self.step, 0, {}, {})
        every = self.checkpoint.every if self.checkpoint is not None else None
        start = self.step
        if callable(batches):
            source = batches(start)
        elif start == 0:
            source = batches
        else:
            raise ValueError(f"resuming at step {start} needs a batch source that starts at a given step "
                             f"(a callable), got {type(batches).__name__}")
        self.log = (RunLog(Path(log_dir), tensorboard=tensorboard, fresh=self.resumed is None)
                    if log_dir is not None and self.main else NoLog())
        self.wrap()
        train: dict[str, float] = {}
        bar = tqdm(total=total, initial=start, desc=desc, disable=not (progress and self.main),
                   dynamic_ncols=True)
        it = iter(source)
        try:
            while self.step < total:
                batch = next(it, _END)
                if batch is _END:
                    raise RuntimeError(f"{desc}: the batch source ended at step {self.step} of {total}")
                self.last = optimizer_step(self.optimizer, self.scheduler,
                                           lambda b=batch: loss(b, self.step), context=self.autocast())
                self.step += 1
                bar.update(1)
                if log_every:
                    for k, v in self.last.items():
                        self._sums[k] = self._sums[k] + v if k in self._sums else v
                    self._window += 1
                    if self.step % log_every == 0 or self.step == total:
                        train = self._log_window(self._sums, self._window)
                        bar.set_postfix({k: f"{v:.4g}" for k, v in train.items() if k != "lr"}, refresh=False)
                        self._sums, self._window = {}, 0
                if after_step is not None:
                    after_step(self)
                if self.stop_requested or self.pause_requested:
                    break
                if (every and self.step % every == 0) or (save_at is not None and save_at(self.step)):
                    self.save(done=False)
            paused = self.pause_requested and not self.stop_requested and self.step < total
            if paused:
                self.save(done=False)
            else:
                if finish is not None:
                    finish(self)
                self.save(done=True)
            if self.world > 1 and self.checkpoint is not None:
                torch.distributed.barrier()  # the checkpoint exists before any rank moves on
        finally:
            if hasattr(it, "close"):  # a generator source: its open DataLoader goes now
                it.close()
            bar.close()
            self.log.close()
        return LoopResult(self.step, self.step - start, train, {k: float(v) for k, v in self.last.items()},
                          paused=paused)

    def _log_window(self, sums: dict[str, torch.Tensor], window: int) -> dict[str, float]:
        """Mean terms of the window (over the ranks too) and the learning rate, logged as "train"."""
        if self.world > 1:
            keys = sorted(sums)
            stacked = torch.stack([sums[k].float() for k in keys])
            torch.distributed.all_reduce(stacked)
            sums = dict(zip(keys, stacked / self.world))
        values = {k: float(v) / window for k, v in sums.items()}
        values["lr"] = self.optimizer.param_groups[0]["lr"]
        self.log.scalars("train", self.step, values)
        return values


_END = object()

__all__ = [
    "BatchSource", "CheckpointSpec", "EarlyStopping", "LossFn", "LoopResult", "NoLog", "RunLog", "TrainLoop",
    "autocast", "optimizer_step", "process_group", "read_run_log", "rng_state", "set_rng_state",
]
