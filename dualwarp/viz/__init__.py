"""dualwarp.viz: seeing rollouts, scans, affordance heatmaps and proposals (rerun, matplotlib).

- :mod:`dualwarp.viz.recorder`: :class:`RolloutRecorder`, a device buffer the trial engine fills
  every ``stride`` steps (no rerun needed);
- :mod:`dualwarp.viz.rollout`: :func:`log_rollout` streams a recorded round to rerun;
- :mod:`dualwarp.viz.perception`: :func:`log_perception_snapshot` (A1, A2 | u1, C1 | R,
  C2 | R, u1 heatmaps and P1/P2 proposals side by side);
- :mod:`dualwarp.viz.output`: .rrd file / ``--spawn`` / ``--serve-web`` / ``--connect`` sinks, and
  the optional rerun import;
- :mod:`dualwarp.viz.render`: headless matplotlib PNGs of both;
- :mod:`dualwarp.cli.viz`: ``dualwarp viz rollout|affordance``.
"""
