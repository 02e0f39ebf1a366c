"""dualwarp: dual-gripper collaborative affordance (DualAfford) at GPU scale on Newton and Warp.

Subpackages, one concern each:

- :mod:`dualwarp.rotation`: the gripper-rotation convention, its 6D representation and the
  geodesic distance (torch only; any layer may import it).
- :mod:`dualwarp.scenes`: procedural object categories, importers, USD assets and the catalog.
- :mod:`dualwarp.sim`: the parallel two-gripper trial engine and the success checks.
- :mod:`dualwarp.sensing`: partial scans (ray-cast depth) and farthest-point sampling.
- :mod:`dualwarp.data`: interaction samplers and the HDF5 dataset.
- :mod:`dualwarp.models`: PointNet++ and the affordance / proposal / critic networks.
- :mod:`dualwarp.viz`: rerun recordings.
"""

__version__ = "0.1.0"
