"""Headless matplotlib renders of recorded rollouts and perception maps (PNG for the README).

The pictures are drawn from the same data that is streamed to rerun (a
:class:`~dualwarp.viz.recorder.RolloutRound` and :class:`~dualwarp.viz.perception.PerceptionMaps`),
with the Agg backend, so they need no display and no viewer.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dualwarp.sim.gripper import GripperSpec
from dualwarp.tasks import get_task
from dualwarp.viz.perception import PerceptionMaps, map_range, score_colors
from dualwarp.viz.recorder import RolloutRound
from dualwarp.viz.rollout import GRIPPER_COLORS, gripper_boxes, invalid_reason_text


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _box_faces(centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The 6 quads [6, 4, 3] of a box in its own frame."""
    s = np.array(
        [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
        dtype=np.float64,
    )
    v = centre + s * half
    quads = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 3, 7, 4]]
    return v[np.array(quads)]


def _draw_box_outline(ax, bounds: np.ndarray, pose: np.ndarray) -> None:
    """Dashed edges of the object-frame box ``bounds`` [2, 3] [m] placed at ``pose`` [7]."""
    c, h = 0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[1] - bounds[0])
    rot = _quat_matrix(pose[3:])
    for quad in _box_faces(c, h):
        loop = np.vstack([quad, quad[:1]]) @ rot.T + pose[:3]
        ax.plot(*loop.T, color=(0.3, 0.3, 0.3), linestyle="--", linewidth=0.6)


def _save(fig, path: str | os.PathLike) -> Path:
    from dualwarp.io import atomic_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    return path


def render_rollout_png(
    rnd: RolloutRound,
    path: str | os.PathLike,
    *,
    meshes=None,
    world: int = 0,
    frames: int = 4,
    gripper: GripperSpec | None = None,
    max_faces: int = 3000,
) -> Path:
    """Draw ``frames`` evenly spaced frames of recorded world ``world`` into a PNG.

    Later frames outline (dashed) the object's bounding box at its start pose, so that the motion
    shows.

    Args:
        rnd: a recorded round. path: the PNG to write (atomically).
        meshes: render mesh (``trimesh.Trimesh``) of each asset index, or None for no object mesh.
        world: index into the round's recorded worlds. frames: panels (>= 1).
        gripper: gripper dimensions. max_faces: object triangles drawn at most (every k-th face).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rnd = rnd.to("cpu")
    F = rnd.body_q.shape[0]
    if not 0 <= world < rnd.body_q.shape[1]:
        raise ValueError(f"render_rollout_png: world {world} not in [0, {rnd.body_q.shape[1]})")
    if frames < 1:
        raise ValueError(f"render_rollout_png: frames must be >= 1, got {frames}")
    picks = np.unique(np.linspace(0, F - 1, frames).round().astype(int))
    q = rnd.body_q[:, world].numpy().astype(np.float64)
    boxes = gripper_boxes(gripper or GripperSpec())
    active = rnd.active[world].numpy()
    fig = plt.figure(figsize=(4.2 * len(picks), 4.6))
    centre = rnd.initial_pose[world, :3].numpy()
    seen = [q[picks, 0, :3]] + [q[picks, b, :3] for b in range(1, 7) if active[(b - 1) // 3]]
    if meshes is not None:
        seen.append(np.asarray(meshes[int(rnd.variant[world])].bounds) + centre)
    seen = np.concatenate(seen)
    mid = 0.5 * (seen.min(0) + seen.max(0))
    half = 0.5 * (seen.max(0) - seen.min(0)) + 0.12
    bounds = (np.maximum(mid - half, [-np.inf, -np.inf, 0.0]), mid + half)
    for k, f in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), k + 1, projection="3d")
        polys, colors = [], []
        if meshes is not None:
            m = meshes[int(rnd.variant[world])]
            faces = np.asarray(m.faces)[:: max(1, len(m.faces) // max_faces)]
            tri = np.asarray(m.vertices)[faces] @ _quat_matrix(q[f, 0, 3:]).T + q[f, 0, :3]
            polys.append(tri)
            colors += [(0.78, 0.78, 0.72, 0.45)] * len(tri)
            if f > 0:  # where the object started: its bounding box as a dashed outline
                _draw_box_outline(ax, np.asarray(m.bounds), q[0, 0])
        for b in range(1, 7):
            g = (b - 1) // 3
            if not active[g]:
                continue
            c, h = boxes[(b - 1) % 3]
            quads = _box_faces(c, h) @ _quat_matrix(q[f, b, 3:]).T + q[f, b, :3]
            polys.append(quads)
            colors += [tuple(np.asarray(GRIPPER_COLORS[g]) / 255.0) + (1.0,)] * len(quads)
        coll = Poly3DCollection(
            [poly for group in polys for poly in group],
            facecolors=colors,
            edgecolors=(0.2, 0.2, 0.2, 0.25),
            linewidths=0.2,
        )
        ax.add_collection3d(coll)
        pts = rnd.point[world].numpy()[active]
        ax.scatter(*pts.T, color="k", s=12)
        if get_task(rnd.task).param_dim == 3:  # a direction (an angle has no arrow)
            d = rnd.task_param[world].numpy()
            ax.quiver(*(centre + [0, 0, 0.02]), *(0.3 * d), color=(0.15, 0.75, 0.35), linewidth=2)
        lo, hi = bounds
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(hi - lo))
        ax.view_init(elev=25, azim=-60)
        ax.set_title(f"t = {rnd.times[f]:.2f} s ({rnd.phases[f]})", fontsize=10)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=6)
    o = rnd.outcome
    fig.suptitle(
        f"{rnd.task} rollout, trial {int(rnd.trials[world])} ({rnd.roles[world]} world): pair success "
        f"{bool(o['success'][world])}, solo1 {bool(o['solo1'][world])}, solo2 {bool(o['solo2'][world])}, "
        f"invalid: {invalid_reason_text(int(o['invalid_reason'][world]))}",
        fontsize=11,
    )
    out = _save(fig, path)
    plt.close(fig)
    return out


U_STYLE = {
    "u1": dict(marker="o", color=tuple(np.asarray(GRIPPER_COLORS[0]) / 255.0), label="u1: gripper 1 contact"),
    "u2": dict(marker="D", color=tuple(np.asarray(GRIPPER_COLORS[1]) / 255.0), label="u2: gripper 2 contact"),
}
"""Marker and colour of the two contacts in the perception PNG (the grippers' rollout colours)."""


def _contact(ax, key: str, p: np.ndarray, R: np.ndarray, *, length: float = 0.2) -> None:
    """A large outlined contact marker at ``p`` and the approach arrow ending there (drawn on top)."""
    st = U_STYLE[key]
    ax.quiver(*(p - length * R[:, 0]), *(length * R[:, 0]), color=st["color"], linewidth=3.0,
              arrow_length_ratio=0.3, zorder=10)
    ax.scatter(*p, marker=st["marker"], s=110, color=st["color"], edgecolors="k", linewidths=1.6,
               depthshade=False, zorder=11)


def _contact_legend(fig, keys) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], linestyle="none", marker=U_STYLE[k]["marker"], markersize=11,
                      markerfacecolor=U_STYLE[k]["color"], markeredgecolor="k", markeredgewidth=1.4,
                      label=U_STYLE[k]["label"]) for k in keys]
    handles.append(Line2D([], [], color="0.3", linewidth=2.5,
                          label="approach direction (arrow ends at the contact)"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.06))


def render_heatmaps_png(
    maps: PerceptionMaps, path: str | os.PathLike, *, title: str, point_size: float = 4.0
) -> Path:
    """Draw the A1, A2 | u1, C1 | R and C2 | R, u1 maps (and the proposal) side by side into a PNG.

    Every map is coloured over the same fixed [0, 1] scale (the colour bar), so that scores of
    0.49-0.51 look flat as they are; each panel's title gives its map's actual range. u1 (and in
    the proposal panel u2) are large outlined markers with their approach arrows, drawn on top.

    Args:
        maps: the maps of one cloud. path: the PNG (written atomically).
        title: figure title (say whether the networks are trained).
    """
    import matplotlib.pyplot as plt

    fig = heatmaps_figure(maps, title=title, point_size=point_size)
    out = _save(fig, path)
    plt.close(fig)
    return out


def heatmaps_figure(maps: PerceptionMaps, *, title: str, point_size: float = 4.0):
    """The matplotlib figure of :func:`render_heatmaps_png` (close it when done)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors

    from dualwarp.rotation import rotation_from_6d

    pts = maps.points.numpy()
    panels = [("a1", "A1 (first contact)"), ("a2", "A2 | u1"), ("c1", "C1 | R = u1's orientation"),
              ("c2", "C2 | R, u1")]
    n = len(panels) + (maps.proposal is not None)
    fig = plt.figure(figsize=(3.6 * n, 4.4))
    R1 = rotation_from_6d(maps.rot1[None])[0].numpy()
    p1 = maps.p1.numpy()
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max()) + 0.05
    for k, (name, label) in enumerate(panels):
        ax = fig.add_subplot(1, n, k + 1, projection="3d", computed_zorder=False)
        s = getattr(maps, name).numpy()
        lo, hi = map_range(s, relative=False)
        ax.scatter(*pts.T, c=score_colors(s, vmin=lo, vmax=hi) / 255.0, s=point_size, depthshade=False,
                   zorder=1)
        if name != "a1":
            _contact(ax, "u1", p1, R1)
        ax.set_title(f"{label}\nthis map: {s.min():.3f} .. {s.max():.3f}", fontsize=9)
        _frame(ax, mid, half)
    if maps.proposal is not None:
        ax = fig.add_subplot(1, n, n, projection="3d", computed_zorder=False)
        ax.scatter(*pts.T, color=(0.75, 0.75, 0.75), alpha=0.35, s=0.6 * point_size, depthshade=False,
                   zorder=1)
        for key in ("1", "2"):
            _contact(ax, "u" + key, maps.proposal["p" + key].numpy(), maps.proposal["R" + key].numpy())
        ax.set_title(f"P1/P2 proposal (u1, u2)\nC2 score {maps.proposal['score']:.2f}", fontsize=9)
        _frame(ax, mid, half)
    fig.colorbar(
        cm.ScalarMappable(norm=colors.Normalize(0, 1), cmap="viridis"),
        ax=fig.axes,
        shrink=0.6,
        label="score (fixed scale 0 to 1, every map)",
    )
    _contact_legend(fig, ("u1", "u2") if maps.proposal is not None else ("u1",))
    task = ", ".join(f"{v:+.2f}" for v in maps.task.tolist())
    fig.suptitle(f"{title} (task l = [{task}]; camera-base frame)", fontsize=11)
    return fig


def _frame(ax, mid, half) -> None:
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=20, azim=-150)
    ax.tick_params(labelsize=6)


__all__ = ["heatmaps_figure", "render_heatmaps_png", "render_rollout_png"]
