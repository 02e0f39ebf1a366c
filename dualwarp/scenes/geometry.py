"""Convex parts: the building blocks of every dualwarp object.

An object is a list of :class:`Part` in the object frame (metres, z up). A part is one convex
solid: a box, a cylinder or capsule along its local z axis, or the convex hull of a point set.
Parts of one object may touch or overlap; together they are the object's collision geometry, and
their surfaces, concatenated, are its render mesh.

The functions here build parts (``box``, ``cylinder``, ``capsule``, ``hull`` and the composite
helpers ``frustum_wall``, ``profile_wall``, ``rect_walls``, ``arc_capsules``), and measure them
(analytic bounds, volume, mass properties, minimum thickness) without loops over points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

PART_KINDS = ("box", "cylinder", "capsule", "hull")
"""Kinds of convex part, in the order their USD prims are named."""

_DECIMALS = 6
"""Coordinates are rounded to 1 µm so that generated files are byte-stable."""


def _rounded(values: np.ndarray) -> np.ndarray:
    out = np.round(np.asarray(values, dtype=np.float64), _DECIMALS)
    out[out == 0.0] = 0.0  # no negative zeros in files
    return out


@dataclass(frozen=True, eq=False)
class Part:
    """One convex solid in the object frame.

    ``box``: ``size`` = half extents [m] (3,) along the local axes.
    ``cylinder`` / ``capsule``: ``size`` = (radius, half height of the straight section) [m],
    along the local z axis (a capsule adds hemispherical caps beyond the half height).
    ``hull``: ``vertices`` [m], shape [N, 3], already in the object frame (position zero,
    rotation identity).
    """

    kind: str
    """One of :data:`PART_KINDS`."""
    position: np.ndarray
    """Centre of the part's local frame in the object frame [m], shape [3]."""
    rotation: np.ndarray
    """Columns = the part's local axes in the object frame, shape [3, 3]."""
    size: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Kind-dependent dimensions [m] (see the class docstring)."""
    vertices: np.ndarray | None = None
    """Hull vertices [m], shape [N, 3] (``hull`` only)."""

    def moved(self, offset: np.ndarray, rotation: np.ndarray | None = None) -> Part:
        """This part rotated by ``rotation`` (3x3, about the origin), then shifted by ``offset`` [m]."""
        rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        offset = np.asarray(offset, dtype=np.float64)
        if self.kind == "hull":
            return Part("hull", np.zeros(3), np.eye(3), self.size, self.vertices @ rot.T + offset)
        return Part(self.kind, rot @ self.position + offset, rot @ self.rotation, self.size, None)

    def rounded(self) -> Part:
        """This part with coordinates rounded to 1 µm and the rotation re-orthonormalised."""
        if self.kind == "hull":
            return Part("hull", np.zeros(3), np.eye(3), np.zeros(0), _rounded(self.vertices))
        return Part(
            self.kind, _rounded(self.position), _orthonormal(self.rotation), _rounded(self.size), None
        )


def _orthonormal(rotation: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(np.asarray(rotation, dtype=np.float64))
    rot = u @ vt
    if np.linalg.det(rot) < 0:
        rot = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return rot


# ---------------------------------------------------------------------------------------------
# rotations


def rot_x(angle: float) -> np.ndarray:
    """Rotation about x by ``angle`` [rad], shape [3, 3]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y by ``angle`` [rad], shape [3, 3]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` [rad], shape [3, 3]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_from_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector along ``axis`` (shape [3])."""
    z = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(z)
    if not norm > 0.0:
        raise ValueError(f"frame_from_z: axis must be non-zero, got {axis!r}")
    z = z / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = helper - z * (helper @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix, shape [4]."""
    m = np.asarray(rotation, dtype=np.float64)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def rotation_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), shape [3, 3]."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------------------------------------
# primitive parts


def box(center, half_extents, rotation=None) -> Part:
    """A box of ``half_extents`` [m] (3,) centred at ``center`` [m] (3,), axes = columns of ``rotation``."""
    half = np.asarray(half_extents, dtype=np.float64)
    if half.shape != (3,) or not np.all(half > 0.0):
        raise ValueError(f"box: half_extents must be 3 positive lengths [m], got {half_extents!r}")
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    return Part("box", np.asarray(center, dtype=np.float64), rot, half)


def box_between(lo, hi) -> Part:
    """An axis-aligned box spanning the corners ``lo`` and ``hi`` [m] (3,)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return box((lo + hi) / 2.0, (hi - lo) / 2.0)


def cylinder(center, radius: float, half_height: float, axis=(0.0, 0.0, 1.0)) -> Part:
    """A solid cylinder of ``radius`` [m] and ``half_height`` [m] along ``axis`` through ``center`` [m]."""
    if not (radius > 0.0 and half_height > 0.0):
        raise ValueError(f"cylinder: radius and half_height must be > 0 m, got {radius}, {half_height}")
    return Part(
        "cylinder", np.asarray(center, dtype=np.float64), frame_from_z(axis), np.array([radius, half_height])
    )


def capsule(a, b, radius: float) -> Part:
    """A capsule of ``radius`` [m] whose spine runs from point ``a`` to point ``b`` [m] (3,)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    if not (radius > 0.0 and length > 0.0):
        raise ValueError(f"capsule: radius and spine length must be > 0 m, got {radius}, {length}")
    return Part("capsule", (a + b) / 2.0, frame_from_z(b - a), np.array([radius, length / 2.0]))


def hull(points) -> Part:
    """The convex hull of ``points`` [m], shape [N, 3] (N >= 4, not coplanar)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    try:
        qh = ConvexHull(pts)
    except Exception as exc:  # scipy raises QhullError for flat or degenerate sets
        raise ValueError(f"hull: points span no volume ({len(pts)} points): {exc}") from exc
    return Part("hull", np.zeros(3), np.eye(3), np.zeros(0), pts[np.sort(qh.vertices)])


def prism(outline_xy, z0: float, z1: float) -> Part:
    """A vertical prism: the convex hull of a 2D outline [m] (shape [N, 2]) between heights z0 < z1 [m]."""
    xy = np.asarray(outline_xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    pts = np.concatenate([np.column_stack([xy, np.full(n, z0)]), np.column_stack([xy, np.full(n, z1)])])
    return hull(pts)


# ---------------------------------------------------------------------------------------------
# composite helpers


def profile_wall(profile_rz, thickness: float, segments: int, *, theta0: float = 0.0) -> list[Part]:
    """A wall of revolution about z: ``segments`` convex sectors per profile segment.

    Args:
        profile_rz: the outer surface profile as (radius, height) points [m], shape [K, 2],
            K >= 2, ordered bottom to top.
        thickness: wall thickness [m] measured perpendicular to each profile segment; the inner
            surface is the outer one offset toward the axis/inside.
        segments: sectors around the axis (>= 3).
        theta0: angle of the first sector boundary [rad].

    Returns:
        ``segments * (K - 1)`` hull parts. Each sector is the hull of the outer arc (3 points)
        and the inner chord (2 points) at both ends of its profile segment, so the wall is
        watertight between sectors and at least ``thickness`` thick everywhere.
    """
    prof = np.asarray(profile_rz, dtype=np.float64).reshape(-1, 2)
    if len(prof) < 2 or segments < 3 or not thickness > 0.0:
        raise ValueError("profile_wall: need >= 2 profile points, >= 3 segments and thickness > 0 m")
    d = np.diff(prof, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    inward = np.column_stack([-d[:, 1], d[:, 0]])  # rotate the direction by +90 deg in (r, z)
    edges = theta0 + 2.0 * np.pi * np.arange(segments + 1) / segments
    mids = (edges[:-1] + edges[1:]) / 2.0
    parts = []
    for k in range(len(prof) - 1):
        outer = prof[k : k + 2]  # (2, [r, z])
        inner = outer + thickness * inward[k]
        for s in range(segments):
            ang_o = np.array([edges[s], mids[s], edges[s + 1]])
            ang_i = np.array([edges[s], edges[s + 1]])
            pts_o = np.stack(
                [np.outer(outer[:, 0], np.cos(ang_o)), np.outer(outer[:, 0], np.sin(ang_o))], axis=-1
            )  # (2, 3, 2)
            pts_i = np.stack(
                [np.outer(inner[:, 0], np.cos(ang_i)), np.outer(inner[:, 0], np.sin(ang_i))], axis=-1
            )
            zo = np.repeat(outer[:, 1:2], 3, axis=1)[..., None]
            zi = np.repeat(inner[:, 1:2], 2, axis=1)[..., None]
            pts = np.concatenate(
                [
                    np.concatenate([pts_o, zo], axis=-1).reshape(-1, 3),
                    np.concatenate([pts_i, zi], axis=-1).reshape(-1, 3),
                ]
            )
            parts.append(hull(pts))
    return parts


def frustum_wall(
    r_bottom: float,
    r_top: float,
    z0: float,
    z1: float,
    thickness: float,
    segments: int,
    *,
    theta0: float = 0.0,
) -> list[Part]:
    """A straight wall of revolution: outer radius r_bottom at z0 to r_top at z1 [m]."""
    return profile_wall([[r_bottom, z0], [r_top, z1]], thickness, segments, theta0=theta0)


def rect_walls(
    size_x: float, size_y: float, z0: float, z1: float, thickness: float, *, flare: float = 0.0
) -> list[Part]:
    """Four walls of a rectangular container, outer footprint size_x x size_y [m] at z0.

    ``flare`` [m] moves the top outer edge of every wall outward (tilted walls). The walls are
    hulls that meet at the corners; the long walls (x) overlap the short ones.
    """
    hx, hy, f, t = size_x / 2.0, size_y / 2.0, flare, thickness
    walls = []
    for sign in (-1.0, 1.0):
        # walls at +-y, spanning the full x length
        y_o0, y_o1 = sign * hy, sign * (hy + f)
        pts = []
        for z, yo, ext in ((z0, y_o0, hx), (z1, y_o1, hx + f)):
            for x in (-ext, ext):
                pts += [[x, yo, z], [x, yo - sign * t, z]]
        walls.append(hull(pts))
    for sign in (-1.0, 1.0):
        x_o0, x_o1 = sign * hx, sign * (hx + f)
        pts = []
        for z, xo, ext in ((z0, x_o0, hy), (z1, x_o1, hy + f)):
            for y in (-ext, ext):
                pts += [[xo, y, z], [xo - sign * t, y, z]]
        walls.append(hull(pts))
    return walls


def arc_points(center, u, v, radius: float, angle0: float, angle1: float, count: int) -> np.ndarray:
    """``count`` points [m] (shape [count, 3]) on center + r (cos a u + sin a v), a in [angle0, angle1]."""
    ang = np.linspace(angle0, angle1, count)
    c = np.asarray(center, dtype=np.float64)
    return c + radius * (np.outer(np.cos(ang), u) + np.outer(np.sin(ang), v))


def polyline_capsules(points, radius: float) -> list[Part]:
    """Capsules of ``radius`` [m] along consecutive points [m] (shape [N, 3]); N - 1 parts."""
    pts = np.asarray(points, dtype=np.float64)
    return [capsule(pts[i], pts[i + 1], radius) for i in range(len(pts) - 1)]


def arc_capsules(
    center, u, v, radius: float, angle0: float, angle1: float, count: int, tube: float
) -> list[Part]:
    """An arc (see :func:`arc_points`) built from ``count`` capsules of radius ``tube`` [m]."""
    return polyline_capsules(arc_points(center, u, v, radius, angle0, angle1, count + 1), tube)


# ---------------------------------------------------------------------------------------------
# measurement


def part_mesh(part: Part, *, sections: int = 24) -> trimesh.Trimesh:
    """The part's surface as a triangle mesh in the object frame [m] (cylinders get ``sections`` sides)."""
    if part.kind == "hull":
        return trimesh.convex.convex_hull(part.vertices)
    transform = np.eye(4)
    transform[:3, :3] = part.rotation
    transform[:3, 3] = part.position
    if part.kind == "box":
        return trimesh.creation.box(extents=2.0 * part.size, transform=transform)
    radius, half = part.size
    if part.kind == "cylinder":
        return trimesh.creation.cylinder(
            radius=radius, height=2.0 * half, sections=sections, transform=transform
        )
    if part.kind == "capsule":
        mesh = trimesh.creation.capsule(
            height=2.0 * half, radius=radius, count=[max(sections // 2, 4), max(sections // 4, 3)]
        )
        mesh.apply_transform(transform)
        return mesh
    raise ValueError(f"part_mesh: unknown part kind {part.kind!r}; expected one of {PART_KINDS}")


def part_bounds(part: Part) -> np.ndarray:
    """Exact axis-aligned bounds of a part, shape [2, 3] (min, max) [m]."""
    if part.kind == "hull":
        return np.stack([part.vertices.min(axis=0), part.vertices.max(axis=0)])
    rot = part.rotation
    if part.kind == "box":
        ext = np.abs(rot) @ part.size
    else:
        radius, half = part.size
        axis = rot[:, 2]
        if part.kind == "cylinder":
            ext = half * np.abs(axis) + radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
        else:
            ext = half * np.abs(axis) + radius
    return np.stack([part.position - ext, part.position + ext])


def bounds(parts: list[Part]) -> np.ndarray:
    """Axis-aligned bounds of a list of parts, shape [2, 3] (min, max) [m]."""
    b = np.stack([part_bounds(p) for p in parts])
    return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])


def recentre(parts: list[Part]) -> list[Part]:
    """Shift parts so that the origin is the centre of the bottom face of their bounds."""
    lo, hi = bounds(parts)
    offset = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    return [p.moved(offset) for p in parts]


def _local_inertia(part: Part) -> tuple[float, np.ndarray]:
    """Volume [m^3] and inertia per unit density about the part centroid in its local axes [m^5]."""
    if part.kind == "box":
        a, b, c = 2.0 * part.size
        vol = a * b * c
        return vol, np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * vol / 12.0
    radius, half = part.size
    h = 2.0 * half
    if part.kind == "cylinder":
        vol = np.pi * radius**2 * h
        ixx = vol * (3.0 * radius**2 + h**2) / 12.0
        return vol, np.diag([ixx, ixx, vol * radius**2 / 2.0])
    # capsule: cylinder plus two hemispheres (standard closed form)
    v_cyl = np.pi * radius**2 * h
    v_hem = 2.0 / 3.0 * np.pi * radius**3
    vol = v_cyl + 2.0 * v_hem
    izz = v_cyl * radius**2 / 2.0 + 2.0 * v_hem * 2.0 * radius**2 / 5.0
    ixx = v_cyl * (3.0 * radius**2 + h**2) / 12.0 + 2.0 * v_hem * (
        2.0 * radius**2 / 5.0 + h**2 / 4.0 + 3.0 * h * radius / 8.0
    )
    return vol, np.diag([ixx, ixx, izz])


def part_mass_properties(part: Part) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume [m^3], centroid [m] (3,), unit-density inertia about the centroid [m^5] (3, 3), object axes."""
    if part.kind == "hull":
        mesh = trimesh.convex.convex_hull(part.vertices)
        return float(mesh.volume), np.asarray(mesh.center_mass), np.asarray(mesh.moment_inertia)
    vol, local = _local_inertia(part)
    rot = part.rotation
    return vol, part.position.copy(), rot @ local @ rot.T


def mass_properties(parts: list[Part], mass: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre of mass [m] (3,), inertia about it [kg m^2] (3, 3), and the density [kg/m^3].

    The parts share one density chosen so that they weigh ``mass`` [kg]; volumes of overlapping
    parts are counted twice (the overlaps in the generated objects are small joints).
    """
    props = [part_mass_properties(p) for p in parts]
    vols = np.array([v for v, _, _ in props])
    cents = np.stack([c for _, c, _ in props])
    inertias = np.stack([i for _, _, i in props])
    total = vols.sum()
    if not total > 0.0:
        raise ValueError("mass_properties: parts have no volume")
    density = mass / total
    com = (vols[:, None] * cents).sum(axis=0) / total
    r = cents - com
    shift = (r * r).sum(axis=1)[:, None, None] * np.eye(3) - r[:, :, None] * r[:, None, :]
    inertia = density * (inertias + vols[:, None, None] * shift).sum(axis=0)
    return com, (inertia + inertia.T) / 2.0, density


def min_thickness(part: Part) -> float:
    """The part's smallest width [m] (for hulls: the smallest width over its face normals)."""
    if part.kind == "box":
        return float(2.0 * part.size.min())
    if part.kind == "cylinder":
        return float(2.0 * min(part.size[0], part.size[1]))
    if part.kind == "capsule":
        return float(2.0 * part.size[0])
    qh = ConvexHull(part.vertices)
    normals = qh.equations[:, :3]
    proj = part.vertices @ normals.T  # (N, F)
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def render_mesh(parts: list[Part], *, sections: int = 24) -> trimesh.Trimesh:
    """The parts' surfaces concatenated into one mesh [m] (not a boolean union: hidden faces remain)."""
    return trimesh.util.concatenate([part_mesh(p, sections=sections) for p in parts])


def mesh_buffers(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A trimesh-like mesh as the buffers a renderer takes: vertex positions [m] (float32 [V, 3]),
    triangle indices (uint32 [F, 3]) and vertex normals (float32 [V, 3])."""
    return (
        np.asarray(mesh.vertices, dtype=np.float32),
        np.asarray(mesh.faces, dtype=np.uint32),
        np.asarray(mesh.vertex_normals, dtype=np.float32),
    )
