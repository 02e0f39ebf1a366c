"""Driving trials: the scene batch every round starts from (settle, scan, observe)."""

from dualwarp.trials.scene_batch import Observation, SceneBatch

__all__ = ["Observation", "SceneBatch"]
