"""dualwarp.models: DualAfford's perception module.

- :mod:`~dualwarp.models.pointnet2`: PointNet++ SSG segmentation backbone over
  :mod:`dualwarp.sensing.pointops` (``backend="warp"`` kernels or ``"torch"`` references).
- :mod:`~dualwarp.models.networks`: A1, P1, C1 (first gripper) and A2, P2, C2 (second, given u1).
- :mod:`~dualwarp.models.losses`: BCE, cVAE (geodesic + KL) and the critic-made L1 targets.
- :mod:`~dualwarp.models.training`: the four stages in the paper's order, resumable checkpoints.
- :mod:`~dualwarp.models.loop`: the one training loop (steps, AMP, DDP, resume, progress, logs,
  checkpoints) that the stages, the M-Where2Act baseline, the RL prior and adaptation run on.
- :mod:`~dualwarp.models.checkpoint`: the one checkpoint format of every trainer.
- :mod:`~dualwarp.models.inference`: A1 -> P1 -> C1 -> A2 -> P2 -> C2 proposals, scan loading.
- :mod:`~dualwarp.cli.propose`: ``dualwarp propose``.
- :mod:`~dualwarp.models.metrics`: learning checks: a critic's ranking AUC over labelled actions,
  the critic's per-point map and how an affordance map (A2) agrees with it.
- :mod:`~dualwarp.models.synthetic`: a dataset with a known success rule (tests, benchmarks).
"""
