"""Headless pictures of assets (matplotlib): one asset, or a gallery of several.

The camera looks at the object's front (-x) from the front-left and above, like the paper's
cameras (azimuth in [pi/2, 3pi/2], elevation in [pi/6, pi/3]); faces are shaded by a fixed
light so shapes read without a renderer.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

_LIGHT = np.array([-0.5, -0.35, 0.8]) / np.linalg.norm([-0.5, -0.35, 0.8])


def _draw(ax, mesh: trimesh.Trimesh, color, *, title: str | None = None, elev: float, azim: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = mesh.vertices[mesh.faces]
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(length > 0, length, 1.0)
    # back-face culling (the parts are convex, so this removes most of the painter's-algorithm errors)
    e, a = np.radians(elev), np.radians(azim)
    eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    front = normals @ eye > 1e-6
    tris, normals = tris[front], normals[front]
    shade = 0.35 + 0.65 * np.clip(normals @ _LIGHT, 0.0, 1.0)
    face_colors = np.clip(np.asarray(color)[None, :] * shade[:, None], 0.0, 1.0)
    coll = Poly3DCollection(tris, facecolors=face_colors, edgecolors=face_colors, linewidths=0.25)
    ax.add_collection3d(coll)
    lo, hi = mesh.bounds
    centre, half = (lo + hi) / 2.0, (hi - lo).max() / 2.0 * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)


def render_png(
    meshes: Sequence[trimesh.Trimesh],
    colors: Sequence[Sequence[float]],
    path: str | os.PathLike,
    *,
    titles: Sequence[str] | None = None,
    columns: int = 5,
    tile: float = 2.4,
    elev: float = 25.0,
    azim: float = -140.0,
    dpi: int = 100,
) -> Path:
    """Render meshes (object frame, metres), one per tile, to a PNG.

    Args:
        meshes: one mesh per tile.
        colors: RGB in [0, 1] per mesh.
        path: output ``.png``.
        titles: a caption per tile.
        columns: tiles per row.
        tile: tile size [inch].
        elev: camera elevation [deg].
        azim: camera azimuth [deg] (-140: from the front-left; fronts face -x).
        dpi: resolution.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not meshes:
        raise ValueError("render_png: nothing to render")
    columns = max(1, min(columns, len(meshes)))
    rows = (len(meshes) + columns - 1) // columns
    fig = plt.figure(figsize=(tile * columns, tile * rows))
    for i, mesh in enumerate(meshes):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        _draw(ax, mesh, colors[i], title=None if titles is None else titles[i], elev=elev, azim=azim)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.95, wspace=0.0, hspace=0.08)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def asset_color(path: str | os.PathLike) -> tuple[float, float, float]:
    """The render colour authored on an asset's render mesh (grey if none)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    for prim in Usd.PrimRange(stage.GetDefaultPrim()):
        if prim.IsA(UsdGeom.Mesh) and prim.GetName() == "render":
            value = UsdGeom.Mesh(prim).GetDisplayColorAttr().Get()
            if value:
                return tuple(float(c) for c in value[0])
    return (0.7, 0.7, 0.7)


def render_assets(
    paths: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    titles: Sequence[str] | None = None,
    **kwargs,
) -> Path:
    """Render the render meshes of asset files into one PNG (see :func:`render_png` for ``kwargs``)."""
    from .usd import read_render_mesh

    meshes = [read_render_mesh(p) for p in paths]
    colors = [asset_color(p) for p in paths]
    return render_png(meshes, colors, out, titles=titles, **kwargs)
