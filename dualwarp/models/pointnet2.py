"""PointNet++ (single-scale grouping, segmentation version): per-point features of a point cloud.

Four set-abstraction (SA) levels downsample the cloud by farthest-point sampling, group each
centre's neighbours by ball query and run a shared MLP with max pooling; four feature-propagation
(FP) levels interpolate the features back up (inverse-distance weights over the three nearest
coarser points) with skip connections; a final 1x1 layer gives ``feat_dim`` features a point.

The index computations (FPS, ball query, three nearest neighbours) come from
:mod:`dualwarp.sensing.pointops`: ``backend="warp"`` uses its Warp kernels (zero-copy on the
tensors' device), ``backend="torch"`` its pure-torch references. Both give the same indices, so
one set of weights gives the same features with either backend. Gathers, interpolation and the
MLPs are torch operations (differentiable; the index ops are not and need no gradient).

The index structure depends only on the clouds and the sizes (npoints, radii, nsample; plus the
backend, which may break FPS ties differently), not on the weights: :func:`compute_geometry`
computes it once as a :class:`PointNet2Geometry`, and every backbone of those sizes can take it
(``PointNet2SSG.forward(xyz, geometry)``) instead of recomputing it, with the same features.
:class:`GeometryCache` keeps one geometry per distinct size set for networks that see the same
clouds.

Defaults follow DualAfford's released backbone: SA npoint 1024/256/64/16, radius 0.1/0.2/0.4/0.8 m,
32 samples a ball, MLPs (32,32,64)/(64,64,128)/(128,128,256)/(256,256,512), FP MLPs
(128,128,128)/(256,128)/(256,256)/(256,256), xyz also fed as the input point features.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from dualwarp.config import choices
from dualwarp.sensing import pointops

BACKENDS = ("warp", "torch")


@dataclass
class PointNet2Config:
    """Sizes of the SSG segmentation backbone."""

    npoints: tuple[int, ...] = (1024, 256, 64, 16)
    """Centres kept by each SA level (farthest-point sampling)."""
    radii: tuple[float, ...] = (0.1, 0.2, 0.4, 0.8)
    """Ball-query radius of each SA level [m]."""
    nsample: int = 32
    """Neighbours grouped per centre (ball query, padded with the first neighbour found)."""
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
    """Output widths of each SA level's shared MLP."""
    fp_mlps: tuple[tuple[int, ...], ...] = ((128, 128, 128), (256, 128), (256, 256), (256, 256))
    """Output widths of each FP level's MLP, finest level (the one giving per-point features) first."""
    feat_dim: int = 128
    """Width of the per-point feature the backbone outputs."""
    use_xyz_features: bool = True
    """Feed the coordinates as the input point features too (as the released code does)."""
    backend: str = field(default="warp", metadata=choices(*BACKENDS))
    """Index operations: ``"warp"`` (Warp kernels) or ``"torch"`` (pure-torch references)."""

    def __post_init__(self):
        self.npoints = tuple(int(n) for n in self.npoints)
        self.radii = tuple(float(r) for r in self.radii)
        self.sa_mlps = tuple(tuple(int(c) for c in m) for m in self.sa_mlps)
        self.fp_mlps = tuple(tuple(int(c) for c in m) for m in self.fp_mlps)
        levels = len(self.npoints)
        if levels == 0 or not (len(self.radii) == len(self.sa_mlps) == len(self.fp_mlps) == levels):
            raise ValueError(
                "PointNet2Config: npoints, radii, sa_mlps and fp_mlps need one entry per level, got "
                f"{len(self.npoints)}, {len(self.radii)}, {len(self.sa_mlps)}, {len(self.fp_mlps)}"
            )
        if any(b >= a for a, b in zip(self.npoints, self.npoints[1:])) or min(self.npoints) < 3:
            raise ValueError(f"PointNet2Config.npoints must decrease and stay >= 3, got {self.npoints}")
        if any(r <= 0 for r in self.radii) or self.nsample < 1 or self.feat_dim < 1:
            raise ValueError("PointNet2Config: radii, nsample and feat_dim must be positive")
        if any(len(m) == 0 for m in (*self.sa_mlps, *self.fp_mlps)):
            raise ValueError("PointNet2Config: every MLP needs at least one layer")
        if self.backend not in BACKENDS:
            raise ValueError(f"PointNet2Config.backend must be one of {BACKENDS}, got {self.backend!r}")

    def to_dict(self) -> dict:
        """Plain-type dict (for checkpoints)."""
        d = asdict(self)
        return {k: (list(map(list, v)) if k in ("sa_mlps", "fp_mlps") else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> PointNet2Config:
        """Inverse of :meth:`to_dict`."""
        return cls(**d)

    @classmethod
    def small(cls, **overrides) -> PointNet2Config:
        """A narrow backbone for CPU tests on a few hundred points."""
        base = dict(
            npoints=(64, 32, 16, 8),
            radii=(0.15, 0.3, 0.6, 1.2),
            nsample=8,
            sa_mlps=((16, 16), (16, 32), (32, 32), (32, 64)),
            fp_mlps=((32, 32), (32,), (32,), (32,)),
            feat_dim=32,
        )
        base.update(overrides)
        return cls(**base)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` picked per batch, ``out[b, ...] = x[b, idx[b, ...]]``: x [B, N, C], idx [B, *S] int64 ->
    [B, *S, C] (differentiable in ``x``; :func:`dualwarp.sensing.pointops.index_points`)."""
    return pointops.index_points(x, idx)


def _shared_mlp(widths: list[int], conv: type[nn.Module], norm: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for c_in, c_out in zip(widths, widths[1:]):
        layers += [conv(c_in, c_out, kernel_size=1, bias=False), norm(c_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


GeometryKey = tuple
"""``(npoints, radii, nsample, backend)``: what a cloud batch's index structure depends on besides xyz."""


def geometry_key(config: PointNet2Config) -> GeometryKey:
    """The sizes and index-op backend that fix a backbone's index structure (FPS centres, ball-query
    groups, three-NN), independent of the layer widths. Backbones with equal keys share it."""
    return (tuple(config.npoints), tuple(config.radii), int(config.nsample), str(config.backend))


@dataclass(frozen=True)
class PointNet2Geometry:
    """The index structure of one cloud batch for one :func:`geometry_key`: everything a
    :class:`PointNet2SSG` computes without weights, shared by every backbone of that key.

    Shapes below: ``L = len(npoints)`` levels; level 0 is the input cloud (``S_0 = N`` points),
    level ``l + 1`` the ``S_{l+1} = npoints[l]`` centres picked from level ``l``.
    """

    key: GeometryKey
    """:func:`geometry_key` of the config the indices were computed for."""
    batch_size: int
    """Clouds B."""
    num_points: int
    """Points a cloud N."""
    level_xyz: tuple[torch.Tensor, ...]
    """L + 1 entries: points of each level [m], [B, S_l, 3] float32 (entry 0 is the input cloud)."""
    centre_idx: tuple[torch.Tensor, ...]
    """L entries: FPS picks of level ``l + 1`` in level ``l``, [B, S_{l+1}] int64."""
    group_idx: tuple[torch.Tensor, ...]
    """L entries: ball-query neighbours (in level ``l``) of each level-``l + 1`` centre,
    [B, S_{l+1}, nsample] int64."""
    interp_idx: tuple[torch.Tensor, ...]
    """L entries: the three nearest level-``l + 1`` points of each level-``l`` point, [B, S_l, 3] int64."""
    interp_weight: tuple[torch.Tensor, ...]
    """L entries: their inverse-distance weights, [B, S_l, 3] float32, summing to 1 over the last axis."""

    @property
    def device(self) -> torch.device:
        """Device of the index tensors."""
        return self.level_xyz[0].device

    def check(self, xyz: torch.Tensor, config: PointNet2Config) -> None:
        """Raise ValueError unless this geometry fits clouds ``xyz`` [B, N, 3] under ``config``
        (same B, N, device and :func:`geometry_key`). The coordinates themselves are not compared:
        the geometry must have been computed from these clouds."""
        problems = []
        if xyz.shape[0] != self.batch_size or xyz.shape[1] != self.num_points:
            problems.append(f"computed for [B={self.batch_size}, N={self.num_points}] clouds, "
                            f"given [B={xyz.shape[0]}, N={xyz.shape[1]}]")
        if xyz.device != self.device:
            problems.append(f"on {self.device}, clouds on {xyz.device}")
        key = geometry_key(config)
        if key != self.key:
            problems.append(f"computed for (npoints, radii, nsample, backend) {self.key}, "
                            f"the backbone has {key}")
        if problems:
            raise ValueError("PointNet2Geometry does not match: " + "; ".join(problems))


def _check_clouds(xyz: torch.Tensor, config: PointNet2Config) -> torch.Tensor:
    if not isinstance(xyz, torch.Tensor) or xyz.dim() != 3 or xyz.shape[-1] != 3:
        shape = list(getattr(xyz, "shape", []))
        raise ValueError(f"PointNet2SSG expects points of shape [B, N, 3], got {shape}")
    if xyz.shape[1] < config.npoints[0]:
        raise ValueError(
            f"PointNet2SSG: {xyz.shape[1]} points a cloud, fewer than the first level's "
            f"npoint {config.npoints[0]}"
        )
    return xyz.contiguous().float()


def compute_geometry(xyz: torch.Tensor, config: PointNet2Config) -> PointNet2Geometry:
    """The index structure of clouds ``xyz`` for ``config``'s sizes and backend, computed once.

    Args:
        xyz: point clouds [m], shape [B, N, 3], N >= ``config.npoints[0]``.
        config: backbone config (only npoints, radii, nsample and backend matter).

    Returns:
        A :class:`PointNet2Geometry` to pass to every backbone of the same :func:`geometry_key`
        (``PointNet2SSG.forward(xyz, geometry)``); the features are the same as without it.
    """
    xyz = _check_clouds(xyz, config)
    backend = config.backend
    level_xyz = [xyz]
    centres, groups = [], []
    with torch.no_grad():
        for npoint, radius in zip(config.npoints, config.radii):
            src = level_xyz[-1]
            centre_idx = pointops.farthest_point_sample(src, npoint, backend=backend)
            new_xyz = gather_points(src, centre_idx)
            centres.append(centre_idx)
            groups.append(pointops.ball_query(radius, config.nsample, src, new_xyz, backend=backend))
            level_xyz.append(new_xyz)
        interp_idx, interp_weight = [], []
        for fine, coarse in zip(level_xyz, level_xyz[1:]):
            # Euclidean distances [m] and indices, [B, n, 3]
            dist, idx = pointops.three_nn(fine, coarse, backend=backend)
            interp_idx.append(idx)
            interp_weight.append(pointops.three_interpolation_weights(dist))
    return PointNet2Geometry(
        key=geometry_key(config), batch_size=int(xyz.shape[0]), num_points=int(xyz.shape[1]),
        level_xyz=tuple(level_xyz), centre_idx=tuple(centres), group_idx=tuple(groups),
        interp_idx=tuple(interp_idx), interp_weight=tuple(interp_weight),
    )


class GeometryCache:
    """Geometries of one cloud batch, computed on first request once per distinct :func:`geometry_key`.

    Pass one cache to every network that sees the same clouds (``features(pcs, geometry=cache)``):
    backbones of equal sizes share one :class:`PointNet2Geometry`, a backbone of other sizes gets
    its own.

    Args:
        xyz: the clouds [m], shape [B, N, 3].
    """

    def __init__(self, xyz: torch.Tensor):
        self.xyz = xyz
        self._by_key: dict[GeometryKey, PointNet2Geometry] = {}

    def get(self, config: PointNet2Config) -> PointNet2Geometry:
        """The geometry of the cached clouds for ``config`` (computed now if it is the first)."""
        key = geometry_key(config)
        if key not in self._by_key:
            self._by_key[key] = compute_geometry(self.xyz, config)
        return self._by_key[key]

    def __len__(self) -> int:
        """Distinct geometries computed so far."""
        return len(self._by_key)


class SetAbstraction(nn.Module):
    """One SA level: FPS centres, ball-query groups, shared MLP, max pool."""

    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, widths: tuple[int, ...],
                 *, backend: str):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.backend = backend
        self.mlp = _shared_mlp([in_channels + 3, *widths], nn.Conv2d, nn.BatchNorm2d)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None, centre_idx: torch.Tensor | None = None,
                group_idx: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: xyz [B, N, 3] [m]; feats [B, N, C] or None; optionally precomputed FPS centres
        centre_idx [B, S] and ball-query groups group_idx [B, S, nsample] (int64, as
        :func:`compute_geometry` gives). Returns centres [B, S, 3], feats [B, S, C']."""
        if centre_idx is None:
            with torch.no_grad():
                centre_idx = pointops.farthest_point_sample(xyz, self.npoint, backend=self.backend)
        new_xyz = gather_points(xyz, centre_idx)
        if group_idx is None:
            with torch.no_grad():
                group_idx = pointops.ball_query(self.radius, self.nsample, xyz, new_xyz, backend=self.backend)
        grouped = gather_points(xyz, group_idx) - new_xyz.unsqueeze(2)  # [B, S, K, 3]
        if feats is not None:
            grouped = torch.cat([grouped, gather_points(feats, group_idx)], dim=-1)
        out = self.mlp(grouped.permute(0, 3, 1, 2))  # [B, C', S, K]
        return new_xyz, out.amax(dim=-1).transpose(1, 2).contiguous()


class FeaturePropagation(nn.Module):
    """One FP level: inverse-distance interpolation from the 3 nearest coarse points + skip + MLP."""

    def __init__(self, in_channels: int, widths: tuple[int, ...], *, backend: str):
        super().__init__()
        self.backend = backend
        self.mlp = _shared_mlp([in_channels, *widths], nn.Conv1d, nn.BatchNorm1d)

    def forward(self, fine_xyz: torch.Tensor, coarse_xyz: torch.Tensor, fine_feats: torch.Tensor | None,
                coarse_feats: torch.Tensor, idx: torch.Tensor | None = None,
                weight: torch.Tensor | None = None) -> torch.Tensor:
        """Args: fine_xyz [B, n, 3], coarse_xyz [B, m, 3], fine_feats [B, n, C1] or None, coarse_feats
        [B, m, C2]; optionally precomputed three-NN indices idx [B, n, 3] int64 and their weights
        [B, n, 3] (both or neither). Returns features [B, n, C'] of the fine points."""
        if (idx is None) != (weight is None):
            raise ValueError("FeaturePropagation: give both idx and weight, or neither")
        if idx is None:
            with torch.no_grad():
                # Euclidean distances [m] and indices, [B, n, 3]
                dist, idx = pointops.three_nn(fine_xyz, coarse_xyz, backend=self.backend)
                weight = pointops.three_interpolation_weights(dist)
        interp = (gather_points(coarse_feats, idx) * weight.unsqueeze(-1)).sum(2)  # [B, n, C2]
        x = interp if fine_feats is None else torch.cat([interp, fine_feats], dim=-1)
        return self.mlp(x.transpose(1, 2)).transpose(1, 2).contiguous()


class PointNet2SSG(nn.Module):
    """PointNet++ SSG segmentation backbone: point cloud to per-point features.

    Args:
        config: layer sizes and index-op backend (defaults: the paper's sizes, Warp ops).
    """

    def __init__(self, config: PointNet2Config | None = None):
        super().__init__()
        self.config = cfg = config or PointNet2Config()
        in_ch = 3 if cfg.use_xyz_features else 0
        level_ch = [in_ch]
        self.sa = nn.ModuleList()
        for npoint, radius, widths in zip(cfg.npoints, cfg.radii, cfg.sa_mlps):
            self.sa.append(
                SetAbstraction(npoint, radius, cfg.nsample, level_ch[-1], widths, backend=cfg.backend)
            )
            level_ch.append(widths[-1])
        self.fp = nn.ModuleList()
        levels = len(cfg.npoints)
        for i in range(levels):
            coarse_ch = level_ch[-1] if i == levels - 1 else cfg.fp_mlps[i + 1][-1]
            self.fp.append(FeaturePropagation(coarse_ch + level_ch[i], cfg.fp_mlps[i], backend=cfg.backend))
        self.head = nn.Sequential(
            nn.Conv1d(cfg.fp_mlps[0][-1], cfg.feat_dim, kernel_size=1, bias=False),
            nn.BatchNorm1d(cfg.feat_dim),
            nn.ReLU(inplace=True),
        )

    @property
    def backend(self) -> str:
        """The index-op backend in use."""
        return self.config.backend

    def set_backend(self, backend: str) -> None:
        """Switch every level between the Warp ops and the torch references (weights unchanged)."""
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.config.backend = backend
        for m in (*self.sa, *self.fp):
            m.backend = backend

    def geometry(self, xyz: torch.Tensor) -> PointNet2Geometry:
        """The index structure of clouds ``xyz`` [B, N, 3] for this backbone (:func:`compute_geometry`)."""
        return compute_geometry(xyz, self.config)

    def forward(self, xyz: torch.Tensor,
                geometry: PointNet2Geometry | GeometryCache | None = None) -> torch.Tensor:
        """Per-point features.

        Args:
            xyz: point cloud [m], float32, shape [B, N, 3] with N >= ``config.npoints[0]``.
            geometry: the clouds' index structure if already computed (a :class:`PointNet2Geometry`
                of this backbone's :func:`geometry_key`, or a :class:`GeometryCache` of these
                clouds); None computes it. The features are the same either way.

        Returns:
            Features, shape [B, N, feat_dim].

        Raises:
            ValueError: bad clouds, or a geometry of other clouds' shape or other sizes.
        """
        xyz = _check_clouds(xyz, self.config)
        if geometry is None:
            geometry = compute_geometry(xyz, self.config)
        elif isinstance(geometry, GeometryCache):
            if tuple(geometry.xyz.shape) != tuple(xyz.shape):
                raise ValueError(f"GeometryCache of clouds {list(geometry.xyz.shape)}, "
                                 f"given {list(xyz.shape)}")
            geometry = geometry.get(self.config)
        elif not isinstance(geometry, PointNet2Geometry):
            raise ValueError(f"geometry must be a PointNet2Geometry, a GeometryCache or None, "
                             f"got {type(geometry).__name__}")
        geometry.check(xyz, self.config)
        l_xyz = [xyz]
        l_feats: list[torch.Tensor | None] = [xyz if self.config.use_xyz_features else None]
        for sa, centre_idx, group_idx in zip(self.sa, geometry.centre_idx, geometry.group_idx):
            nx, nf = sa(l_xyz[-1], l_feats[-1], centre_idx, group_idx)
            l_xyz.append(nx)
            l_feats.append(nf)
        feats = l_feats[-1]
        for i in reversed(range(len(self.fp))):
            feats = self.fp[i](l_xyz[i], l_xyz[i + 1], l_feats[i], feats, geometry.interp_idx[i],
                               geometry.interp_weight[i])
        return self.head(feats.transpose(1, 2)).transpose(1, 2).contiguous()


__all__ = [
    "BACKENDS", "FeaturePropagation", "GeometryCache", "GeometryKey", "PointNet2Config", "PointNet2Geometry",
    "PointNet2SSG", "SetAbstraction", "compute_geometry", "gather_points", "geometry_key",
]
