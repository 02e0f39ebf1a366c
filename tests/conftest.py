"""Fixtures shared by the whole suite."""

from __future__ import annotations

import contextlib
import dataclasses

import pytest

SHORT_PROTOCOL = {"object_settle_steps": 100, "hold_steps": 40, "close_steps": 60, "approach_speed": 1.0}
"""Protocol fields of :func:`short_protocols`: about a third of a trial's steps (a pick-up trial
takes ~480 steps instead of ~1,400). On the CPU a step costs its ~140 kernel launches whatever the
world count, so step count is what a plumbing test pays for."""


@contextlib.contextmanager
def shortened_protocols():
    """Every registered task with a shorter trial protocol (:data:`SHORT_PROTOCOL`) inside the block.

    For tests of plumbing (resuming, tables, bookkeeping, spawn draws) whose assertions do not
    depend on the physics' outcomes; tests of outcomes keep the real protocol.
    """
    from dualwarp.tasks import get_task, register_task, task_names

    originals = [get_task(name) for name in task_names()]
    try:
        for task in originals:
            overrides = {**task.protocol_overrides, **SHORT_PROTOCOL}
            register_task(dataclasses.replace(task, protocol_overrides=overrides), replace=True)
        yield SHORT_PROTOCOL
    finally:
        for task in originals:
            register_task(task, replace=True)


@pytest.fixture
def short_protocols():
    """:func:`shortened_protocols` for one test."""
    with shortened_protocols() as fields:
        yield fields
