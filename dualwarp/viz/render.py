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
from dualwarp.viz.recorder import ROLES, RolloutRound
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


_CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])


def _box_corners(bounds: np.ndarray) -> np.ndarray:
    """The 8 corners [8, 3] of the box ``bounds`` [2, 3] (min, max)."""
    return bounds[_CORNERS, [0, 1, 2]]


def _draw_box_outline(ax, bounds: np.ndarray, pose: np.ndarray, **style) -> None:
    """The 12 dashed edges (each once) of the object-frame box ``bounds`` [2, 3] [m] at ``pose`` [7]."""
    v = _box_corners(bounds) @ _quat_matrix(pose[3:]).T + pose[:3]
    for a in range(8):
        for b in range(a + 1, 8):
            if np.abs(_CORNERS[a] - _CORNERS[b]).sum() == 1:
                ax.plot(*v[[a, b]].T, **{**_START_BOX, **style})


def _save(fig, path: str | os.PathLike) -> Path:
    from dualwarp.io import atomic_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    return path


_START_BOX = dict(color=(0.15, 0.15, 0.15), linestyle="--", linewidth=0.9, zorder=2)
_PATH = dict(color=(0.1, 0.1, 0.1), linewidth=1.8, marker=".", markersize=4, zorder=3)
_TASK_COLOR = (0.15, 0.7, 0.3)
_OBJECT_RGBA = (0.78, 0.78, 0.72, 0.3)
_ROLE_TEXT = {"pair": "pair: both grippers", "solo1": "solo 1: gripper 1 alone",
              "solo2": "solo 2: gripper 2 alone"}


def _gripper_rgb(g: int) -> tuple:
    return tuple(np.asarray(GRIPPER_COLORS[g]) / 255.0)


def trial_rows(rnd: RolloutRound, world: int) -> list[int]:
    """Recorded worlds of ``world``'s trial, pair first, then the solo replays that were recorded."""
    trial = int(rnd.trials[world])
    rows = [r for r in range(len(rnd.roles)) if int(rnd.trials[r]) == trial]
    return sorted(rows, key=lambda r: ROLES.index(rnd.roles[r]))


def _view_azimuth(q0: np.ndarray, active: np.ndarray) -> float:
    """Azimuth [deg] looking at the object from the grippers' side (both in front of it when they can be).

    Of azimuths every 5 deg, the one whose horizontal view direction best sees the least visible
    gripper (the largest minimum cosine to the grippers' offsets from the object), turned 30 deg for
    depth; ``q0``: body poses [bodies, 7] at spawn.
    """
    offsets = [q0[1 + 3 * g, :2] - q0[0, :2] for g in range(2) if active[g]]
    offsets = [o / np.linalg.norm(o) for o in offsets if np.linalg.norm(o) > 1e-6]
    if not offsets:
        return -60.0
    az = np.radians(np.arange(0.0, 360.0, 5.0))
    view = np.stack([np.cos(az), np.sin(az)], axis=1)
    score = np.min(view @ np.stack(offsets, axis=1), axis=1)
    return float(np.degrees(az[int(np.argmax(score))])) + 30.0


def _world_text(rnd: RolloutRound, r: int) -> str:
    o = rnd.outcome
    moved = float(np.linalg.norm(o["displacement"][r].numpy()))
    return (f"$\\bf{{{_ROLE_TEXT[rnd.roles[r]].replace(' ', '~')}}}$\nsuccess {bool(o['world_success'][r])}; "
            f"moved {moved:.2f} m, yaw {np.degrees(float(o['yaw'][r])):+.0f}, "
            f"tilt {np.degrees(float(o['tilt'][r])):.0f} deg")


def _footprint(points: np.ndarray) -> np.ndarray:
    """The convex hull [K, 2] of the xy of ``points`` [N, 3] (a top view's outline)."""
    from scipy.spatial import ConvexHull, QhullError

    xy = points[:, :2]
    try:
        return xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # degenerate (a flat or tiny part): its bounding rectangle
        (x0, y0), (x1, y1) = xy.min(0), xy.max(0)
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _top_view(ax, rnd: RolloutRound, r: int, q: np.ndarray, *, verts, obj_path, boxes, lo, hi) -> None:
    """The whole rollout of world ``r`` seen from above: the object's start outline and end
    footprint, its path, the grippers' paths and end footprints, the contacts, the task direction."""
    from matplotlib.patches import Polygon

    act = rnd.active[r].numpy()
    if verts is not None:
        start = _footprint(verts @ _quat_matrix(q[0, 0, 3:]).T + q[0, 0, :3])
        end = _footprint(verts @ _quat_matrix(q[-1, 0, 3:]).T + q[-1, 0, :3])
        ax.add_patch(Polygon(end, closed=True, facecolor=_OBJECT_RGBA, edgecolor="0.45", zorder=1))
        ax.add_patch(Polygon(start, closed=True, fill=False, edgecolor=_START_BOX["color"],
                             linestyle=_START_BOX["linestyle"], linewidth=_START_BOX["linewidth"], zorder=2))
        ax.plot(*obj_path[:, :2].T, **{**_PATH, "zorder": 4})
    for g in range(2):
        if not act[g]:
            continue
        ax.plot(*q[:, 1 + 3 * g, :2].T, color=_gripper_rgb(g), linestyle=":", linewidth=1.6, zorder=4)
        for b, (c, h) in zip(range(1 + 3 * g, 4 + 3 * g), boxes):
            corners = _box_faces(c, h).reshape(-1, 3) @ _quat_matrix(q[-1, b, 3:]).T + q[-1, b, :3]
            ax.add_patch(Polygon(_footprint(corners), closed=True, facecolor=_gripper_rgb(g),
                                 edgecolor="k", linewidth=0.5, zorder=5))
        ax.scatter(*rnd.point[r, g, :2].numpy(), s=55, color=_gripper_rgb(g), edgecolors="k",
                   linewidths=1.4, zorder=6)
    start_xy = rnd.initial_pose[r, :2].numpy()
    if get_task(rnd.task).param_dim == 3:  # a direction: an arrow
        tip = start_xy + 0.3 * rnd.task_param[r, :2].numpy()
    else:  # an angle about z: an arc of the target rotation
        a = np.linspace(0.0, float(rnd.task_param[r, 0]), 24)
        arc = start_xy + 0.2 * np.stack([np.cos(a), np.sin(a)], axis=1)
        ax.plot(*arc[:-1].T, color=_TASK_COLOR, linewidth=2.5, zorder=3.5)
        start_xy, tip = arc[-2], arc[-1]
    ax.annotate("", xy=tip, xytext=start_xy, zorder=3.5,
                arrowprops=dict(arrowstyle="-|>", color=_TASK_COLOR, linewidth=2.5))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]", fontsize=7)
    ax.set_ylabel("y [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(True, linewidth=0.3)
    ax.set_title(f"from above, t = 0 .. {rnd.times[-1]:.2f} s\n(object and grippers at the end)", fontsize=9)


def _rollout_legend(fig, *, mesh: bool) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=_gripper_rgb(0), edgecolor="k", label="gripper 1"),
               Patch(facecolor=_gripper_rgb(1), edgecolor="k", label="gripper 2")]
    if mesh:
        handles += [Patch(facecolor=_OBJECT_RGBA, edgecolor="0.5", label="object (translucent)"),
                    Line2D([], [], **{k: v for k, v in _START_BOX.items() if k != "zorder"},
                           label="object at start (3D: its bounding box)"),
                    Line2D([], [], **{k: v for k, v in _PATH.items() if k != "zorder"},
                           label="object path (bounding-box centre)")]
    handles += [Line2D([], [], color="0.4", linestyle=":", linewidth=1.6, label="gripper paths (palm)"),
                Line2D([], [], linestyle="none", marker="o", markersize=8, markerfacecolor="w",
                       markeredgecolor="k", markeredgewidth=1.4,
                       label="contact points u1, u2 (gripper colour)")]
    handles.append(Line2D([], [], color=_TASK_COLOR, linewidth=2.5, label="task (direction, or rotation)"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, -0.01))


def render_rollout_png(
    rnd: RolloutRound,
    path: str | os.PathLike,
    *,
    meshes=None,
    world: int = 0,
    frames: int = 3,
    gripper: GripperSpec | None = None,
    max_faces: int = 3000,
) -> Path:
    """Draw ``frames`` evenly spaced frames of the trial of recorded world ``world`` into a PNG.

    One row a recorded world of that trial: the pair world, then its two solo replays when the
    recorder had ``solo=True`` (the collaboration check: the pair succeeds where each gripper alone
    does not). Each panel draws the translucent object, the grippers opaque and on top of it, the
    object's start pose (dashed box), the object's and the grippers' paths so far, the contact
    points and the task direction; a legend explains them.

    Args:
        rnd: a recorded round. path: the PNG to write (atomically).
        meshes: render mesh (``trimesh.Trimesh``) of each asset index, or None for no object mesh.
        world: index into the round's recorded worlds (its trial's worlds are drawn).
        frames: columns (>= 1). gripper: gripper dimensions. max_faces: object triangles drawn at
            most (every k-th face).
    """
    import matplotlib.pyplot as plt

    fig = rollout_figure(rnd, meshes=meshes, world=world, frames=frames, gripper=gripper,
                         max_faces=max_faces)
    out = _save(fig, path)
    plt.close(fig)
    return out


def rollout_figure(rnd: RolloutRound, *, meshes=None, world: int = 0, frames: int = 3,
                   gripper: GripperSpec | None = None, max_faces: int = 3000):
    """The matplotlib figure of :func:`render_rollout_png` (close it when done)."""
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
    rows = trial_rows(rnd, world)
    q_all = rnd.body_q.numpy().astype(np.float64)
    boxes = gripper_boxes(gripper or GripperSpec())
    mesh = None if meshes is None else meshes[int(rnd.variant[world])]
    if mesh is not None:
        faces = np.asarray(mesh.faces)[:: max(1, len(mesh.faces) // max_faces)]
        tri_local = np.asarray(mesh.vertices)[faces]
        mbounds = np.asarray(mesh.bounds, dtype=np.float64)
        mcentre = 0.5 * (mbounds[0] + mbounds[1])
    seen = []
    for r in rows:
        act = rnd.active[r].numpy()
        seen += [q_all[:, r, 0, :3]] + [q_all[:, r, b, :3] for b in range(1, 7) if act[(b - 1) // 3]]
        if mesh is not None:  # the object's bounding-box corners at the start and at the end
            seen += [_box_corners(mbounds) @ _quat_matrix(q_all[f, r, 0, 3:]).T + q_all[f, r, 0, :3]
                     for f in (0, -1)]
    seen = np.concatenate(seen)
    mid = 0.5 * (seen.min(0) + seen.max(0))
    half = 0.5 * (seen.max(0) - seen.min(0)) + 0.1
    lo, hi = np.maximum(mid - half, [-np.inf, -np.inf, 0.0]), mid + half
    azim = _view_azimuth(q_all[0, world], rnd.active[world].numpy())
    direction = get_task(rnd.task).param_dim == 3  # a direction (an angle has no arrow)
    cols = len(picks) + 1
    fig = plt.figure(figsize=(3.9 * cols + 0.6, 3.7 * len(rows) + 0.9))
    for i, r in enumerate(rows):
        q = q_all[:, r]
        act = rnd.active[r].numpy()
        path = None if mesh is None else q[:, 0, :3] + np.einsum("fij,j->fi", np.stack(
            [_quat_matrix(x) for x in q[:, 0, 3:]]), mcentre)
        for k, f in enumerate(picks):
            ax = fig.add_subplot(len(rows), cols, i * cols + k + 1, projection="3d", computed_zorder=False)
            if mesh is not None:
                tri = tri_local @ _quat_matrix(q[f, 0, 3:]).T + q[f, 0, :3]
                ax.add_collection3d(Poly3DCollection(tri, facecolors=_OBJECT_RGBA, linewidths=0.2,
                                                     edgecolors=(0.3, 0.3, 0.3, 0.12), zorder=1))
                if f > 0:
                    _draw_box_outline(ax, mbounds, q[0, 0])
                    ax.plot(*path[: f + 1].T, **_PATH)
            for g in range(2):
                if not act[g]:
                    continue  # the parked gripper of a solo world
                quads = np.concatenate([_box_faces(c, h) @ _quat_matrix(q[f, b, 3:]).T + q[f, b, :3]
                                        for b, (c, h) in zip(range(1 + 3 * g, 4 + 3 * g), boxes)])
                ax.add_collection3d(Poly3DCollection(quads, facecolors=_gripper_rgb(g) + (1.0,),
                                                     edgecolors=(0.1, 0.1, 0.1, 0.6), linewidths=0.4,
                                                     zorder=5))
                if f > 0:
                    ax.plot(*q[: f + 1, 1 + 3 * g, :3].T, color=_gripper_rgb(g), linestyle=":",
                            linewidth=1.6, zorder=4)
                ax.scatter(*rnd.point[r, g].numpy(), s=55, color=_gripper_rgb(g), edgecolors="k",
                           linewidths=1.4, depthshade=False, zorder=6)
            if direction:
                start = rnd.initial_pose[r, :3].numpy() + [0.0, 0.0, 0.02]
                ax.quiver(*start, *(0.3 * rnd.task_param[r].numpy()), color=_TASK_COLOR, linewidth=2.5,
                          zorder=4)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_box_aspect(tuple(hi - lo))
            ax.view_init(elev=25, azim=azim)
            ax.set_title(f"t = {rnd.times[f]:.2f} s ({rnd.phases[f]})", fontsize=9)
            if k == 0:
                ax.text2D(-0.1, 0.5, _world_text(rnd, r), transform=ax.transAxes, rotation=90,
                          ha="center", va="center", fontsize=9)
            ax.set_xlabel("x [m]", fontsize=7)
            ax.set_ylabel("y [m]", fontsize=7)
            ax.tick_params(labelsize=6)
        _top_view(fig.add_subplot(len(rows), cols, (i + 1) * cols), rnd, r, q,
                  verts=None if mesh is None else np.asarray(mesh.vertices, dtype=np.float64),
                  obj_path=path, boxes=boxes, lo=lo, hi=hi)
    o = rnd.outcome
    checked = "" if len(rows) == 3 else "\n(solo replays not recorded: record with solo=True / --solo)"
    fig.suptitle(
        f"{rnd.task} rollout, trial {int(rnd.trials[world])}: pair success {bool(o['success'][world])}, "
        f"gripper 1 alone {bool(o['solo1'][world])}, gripper 2 alone {bool(o['solo2'][world])} -> "
        f"collaborative (positive) {bool(o['positive'][world])}; invalid: "
        f"{invalid_reason_text(int(o['invalid_reason'][world]))}{checked}",
        fontsize=11,
    )
    _rollout_legend(fig, mesh=mesh is not None)
    return fig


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

    pts = maps.points.numpy()
    panels = [("a1", "A1 (first contact)"), ("a2", "A2 | u1"), ("c1", "C1 | R = u1's orientation"),
              ("c2", "C2 | R, u1")]
    n = len(panels) + (maps.proposal is not None)
    fig = plt.figure(figsize=(3.6 * n, 4.4))
    R1 = maps.R1.numpy()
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


__all__ = ["heatmaps_figure", "render_heatmaps_png", "render_rollout_png", "rollout_figure", "trial_rows"]
