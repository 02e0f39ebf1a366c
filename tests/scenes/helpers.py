"""Small shared helpers for the scenes tests (geometry made by the tests themselves)."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from dualwarp.scenes.geometry import Part, part_mesh


def inside_any(parts: list[Part], points: np.ndarray, *, tol: float = 1e-9) -> np.ndarray:
    """Whether each point [m] (shape [N, 3]) lies inside at least one convex part."""
    points = np.atleast_2d(points)
    inside = np.zeros(len(points), dtype=bool)
    for part in parts:
        verts = part.vertices if part.kind == "hull" else part_mesh(part, sections=64).vertices
        eq = ConvexHull(verts).equations
        inside |= np.all(points @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


def ell_prism(scale: float = 0.1, height: float = 0.05) -> trimesh.Trimesh:
    """A watertight, non-convex L-shaped prism: 3x3 units with a 2x2 notch, ``height`` thick."""
    outline = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float) * scale
    triangles = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    return trimesh.creation.extrude_triangulation(outline, triangles, height)
