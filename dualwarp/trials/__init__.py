"""dualwarp.trials: driving trials in the engine to make data.

- :mod:`dualwarp.trials.scene_batch`: :class:`SceneBatch` (engine, scanner and asset table of one
  set of assets: settle, cameras, scans) and the one :class:`Observation` every round starts from.
- :mod:`dualwarp.trials.sampling`: the paper's random interaction sampler (contact points,
  hemisphere orientations, the task's parameter), batched on the device.
- :mod:`dualwarp.trials.states`: :class:`SceneStates` (object, start yaw, camera, task of a round's
  scenes), read back from a stored dataset's positives and observed again (the configurations of
  the evaluation, the states of collaborative adaptation).
- :mod:`dualwarp.trials.collect`: the random round source (:class:`EngineRoundSource`)
  and rounds of trials appended to a :mod:`dualwarp.data` store, resumable, ending with an exact
  positive count (``dualwarp collect``).
"""

from dualwarp.trials.scene_batch import Observation, SceneBatch

__all__ = ["Observation", "SceneBatch"]
