"""dualwarp.data: interaction data, from random trials to training batches.

- :mod:`dualwarp.data.sampling`: the paper's random interaction sampler (contact points,
  hemisphere orientations, task parameters), batched on the device.
- :mod:`dualwarp.data.store`: crash-safe chunked HDF5 shards (scans once per scene, trials
  referencing them) and the JSON manifest; reading returns torch tensors.
- :mod:`dualwarp.data.collect`: rounds of engine trials appended to a store, resumable, ending
  with an exact positive count (``dualwarp collect``, see :mod:`dualwarp.data.cli`).
- :mod:`dualwarp.data.parts`: rank-sharded collections (one store a ``torchrun`` rank plus
  ``parts.json``) and :func:`~dualwarp.data.parts.open_dataset`, which reads either layout as one.
- :mod:`dualwarp.data.dataset`: the torch Dataset of the batch contract and the sampler with the
  released DualAfford positive / negative mix.
- :mod:`dualwarp.data.report`: random-sampling success rates per category from a manifest.
"""
