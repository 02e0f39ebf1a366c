"""dualwarp.data: interaction data on disk and as training batches (storage only: nothing here
drives the simulator; rounds of trials are made by :mod:`dualwarp.trials`).

- :mod:`dualwarp.data.store`: crash-safe chunked HDF5 shards (scans once per scene, trials
  referencing them) and the JSON manifest; reading returns torch tensors.
- :mod:`dualwarp.data.parts`: rank-sharded collections (one store a ``torchrun`` rank plus
  ``parts.json``) and :func:`~dualwarp.data.parts.open_dataset`, which reads either layout as one.
- :mod:`dualwarp.data.dataset`: the torch Dataset of the batch contract and the sampler with the
  released DualAfford positive / negative mix.
- :mod:`dualwarp.data.report`: random-sampling success rates per category from a manifest.
"""
