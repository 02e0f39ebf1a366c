"""Collaborative adaptation: execute M1 + M2's proposals in simulation, fine-tune on the outcomes."""

from dualwarp.adaptation.adapt import (
    AdaptationConfig,
    AdaptationSummary,
    adapt,
    adaptation_rounds_done,
    critic_schedule,
    select_for_critic,
)

__all__ = ["AdaptationConfig", "AdaptationSummary", "adapt", "adaptation_rounds_done", "critic_schedule",
           "select_for_critic"]
