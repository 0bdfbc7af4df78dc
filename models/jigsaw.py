"""GarmageJigsaw (paper §5): point-to-point stitches from the boundary points of a Garmage.

Reads top to bottom: the batch type and its collation (padding to K, loop neighbours, seeded
augmentations), the PointNet++ MSG encoder, the loop convolution, the point-transformer blocks, the
model with its config and size registry, the affinity + Sinkhorn, the loss, and inference
(:func:`predict_stitches`).

Architecture (paper §5.2, with the release's sizes where the paper is vague):

* two PointNet++ encoders with multi-scale grouping, grouping restricted to one panel — one on the 3D
  boundary points (metres, centred per garment), one on their 2D panel–pixel positions ``uv`` —
  ``enc_dim`` each (release 128), concatenated (``d = 2 * enc_dim``, release 256);
* a per-panel residual 1D convolution along each boundary loop (kernel 5, circular);
* point-transformer blocks alternating local attention (``k_local = 16`` nearest points of the same
  panel, in 3D or in feature space, with a relative-position encoding) and global attention over the
  garment (release 3 + 3 blocks, 8 heads);
* a point classifier (logit per point, BCE) that picks the sewing points; primal and dual MLP heads
  whose L2-normalised outputs ``f_p, f_d`` give the affinity ``S = f_p Λ f_dᵀ / τ`` with a learnable
  ``Λ`` (identity-initialised; ``affinity="full"`` as the release, ``"symmetric"`` uses ``(Λ + Λᵀ) / 2``
  as the paper); the diagonal is masked (a point is never its own partner, darts within one panel are
  allowed); log-space Sinkhorn (20 iterations, τ = 0.05, optional dustbin) gives the soft assignment.

Ours, beyond the paper and the release (each a config switch; measured on the cpu size, 40 corpus
garments, 90 steps: classifier accuracy 0.87 -> 0.955 and stitch F1 0.80 -> 0.86 on 8 val garments with
the first, and matching collapsing without the second): ``cross_k`` local blocks also attend to the 8
nearest points of other panels and ``cross_distance_feature`` embeds the distance to the nearest one;
``geo_affinity`` adds ``-w |x_i - x_j|² / (2 σ²)`` (σ = 1 cm, learnable ``w``) to the affinity.

Loss (:class:`JigsawLoss`): ``w_cls * BCE(classifier) + w_mat * matching`` where the matching term is the
BCE of the Sinkhorn matrix over all real points (the full ``n x n`` block, diagonal excluded) against
``T = GT + GTᵀ`` with zero rows and columns for non-sewing points (so mass put on them is penalised
and the net cannot win by predicting no stitches), summed over entries and divided by ``n``.
Sinkhorn runs per garment (a Python loop over the batch), so its memory is linear in the batch and
quadratic in the garment's points ``n``: time ``O(iters * n²)``; autograd keeps a few ``n x n`` float
matrices per garment with the default kernel Sinkhorn (``O(iters * n²)`` with ``"logsumexp"``).

Inference (:func:`predict_stitches`): sewing points are those with ``sigmoid(logit) >= cls_threshold``;
Sinkhorn over them only; then Hungarian or row-argmax with probability and 3D length filters
(:func:`models.matching.decode_matches`); stitches come back in the panel–pixel domain ``panel + uv``
(as :mod:`garmage.garmage_image`'s stitch codec) with a probability each. By default it takes the sparse
fast path (``StitchDecodeConfig.sparse``: Sinkhorn on the entries its kernels do not underflow on, Hungarian
as a sparse full matching; identical stitches on 61 of 61 real garments, 1.7-2.5x faster on 4,000 points);
``sparse=False`` is the dense reference.

This module does not import ``garmage`` (``models/`` ships alone); points are any object with the
attributes of ``garmage.modalities.boundary.BoundaryPoints`` (``xyz, uv, panel, loop, sewing, partner``)
or a mapping with those keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from models.matching import (MATCH_METHODS, SINKHORN_METHODS, connect_loose_panels, decode_matches, decode_matches_sparse,
                             drop_weak_panel_pairs, log_sinkhorn, log_sinkhorn_dustbin, log_sinkhorn_sparse, PROB_FLOOR,
                             SPARSE_SUPPORT_NATS, refine_along_seams)
from models.point_ops import (ball_query, farthest_point_sample, gather, interpolate, knn, knn_same_and_other,
                              square_distance)

__all__ = [
    "SHARD_NAMES", "JigsawBatch", "JigsawBatches", "AugmentConfig", "make_batch", "ring_neighbours", "subsample_points", "augment_points",
    "JigsawConfig", "JIGSAW_SIZES", "jigsaw_config", "GarmageJigsaw", "JigsawOutput", "JigsawLoss",
    "StitchDecodeConfig", "StitchPrediction", "predict_stitches", "stitches_to_panel_pixel",
]

#: Largest panel–pixel coordinate inside a panel (as garmage.garmage_image's stitch codec clamps).
_Q_MAX = 1.0 - 2.0 ** -16
_FIELDS = ("xyz", "uv", "panel", "loop", "sewing", "partner")


#################################################################################
#                          Batch, collation, augmentation                        #
#################################################################################

@dataclass
class JigsawBatch:
    """Boundary points of ``B`` garments padded to ``K`` points (real points first).

    xyz : (B, K, 3) float32 — world positions (metres)
    uv : (B, K, 2) float32 — normalised pixel coordinates ``(col, row) / R`` in the panel image
    panel : (B, K) int64 — panel index, -1 at padding
    ring : (B, K, W) int64 — indices of the loop neighbours at offsets ``-W//2 .. W//2`` (circular)
    mask : (B, K) bool — real points (a prefix of each row)
    sewing : (B, K) float32 — ground-truth sewing label (0 at padding)
    partner : (B, K) int64 — index of the ground-truth partner, -1 if none
    """

    xyz: Tensor
    uv: Tensor
    panel: Tensor
    ring: Tensor
    mask: Tensor
    sewing: Tensor
    partner: Tensor

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def n_points(self) -> Tensor:
        """(B,) int64 real points per garment."""
        return self.mask.sum(1)


@dataclass(frozen=True)
class AugmentConfig:
    """Seeded augmentations of one garment's boundary points (paper §5.2), applied before padding.

    translate_3d, scale_3d : per-panel uniform translation (metres, ±) and relative scale (±) in 3D
    translate_2d, scale_2d : the same on ``uv`` (normalised pixel units)
    inward_offset : (lo, hi) per-panel offset (metres) of the boundary towards the panel's inside, in 3D
        and in 2D (converted with the panel's uv-per-metre ratio along its loops); the inward direction
        is the component, normal to the loop tangent, of the direction to the panel's centroid
    seam_noise : (along, across) std (metres) of the 3D noise at sewing points, along the loop tangent
        and across it
    noise : std (metres) of the isotropic 3D noise at the other points
    """

    translate_3d: float = 0.01
    scale_3d: float = 0.03
    translate_2d: float = 0.01
    scale_2d: float = 0.03
    inward_offset: tuple[float, float] = (0.002, 0.008)
    seam_noise: tuple[float, float] = (0.003, 0.001)
    noise: float = 0.001


#: Names of the boundary-point arrays in a shard (``GarmageDataset.iter_arrays(split, names=SHARD_NAMES)``).
SHARD_NAMES = tuple(f"boundary_{k}" for k in _FIELDS)


def _get(points: Any, name: str) -> np.ndarray:
    if isinstance(points, Mapping):
        v = points[name] if name in points else points[f"boundary_{name}"]   # shard arrays carry a prefix
    else:
        v = getattr(points, name)
    return np.asarray(v)


def _as_arrays(points: Any) -> dict[str, np.ndarray]:
    try:
        d = {k: _get(points, k) for k in _FIELDS}
    except (KeyError, AttributeError) as e:
        raise ValueError(f"jigsaw points: missing field {e}; need {', '.join(_FIELDS)}") from None
    n = len(d["xyz"])
    if d["xyz"].shape != (n, 3) or d["uv"].shape != (n, 2) or any(len(d[k]) != n for k in _FIELDS[2:]):
        raise ValueError(f"jigsaw points: inconsistent shapes xyz {d['xyz'].shape}, uv {d['uv'].shape}, "
                         f"panel {d['panel'].shape}, loop {d['loop'].shape}")
    return {"xyz": d["xyz"].astype(np.float64), "uv": d["uv"].astype(np.float64),
            "panel": d["panel"].astype(np.int64), "loop": d["loop"].astype(np.int64),
            "sewing": d["sewing"].astype(bool), "partner": d["partner"].astype(np.int64)}


def ring_neighbours(loop: np.ndarray, width: int = 5) -> np.ndarray:
    """Circular loop neighbours: ``(n, width) int64`` indices at offsets ``-width//2 .. width//2``.

    ``loop (n,)`` ids must be consecutive runs (one run per loop), as the boundary extraction writes them.
    """
    loop = np.asarray(loop)
    n = len(loop)
    if n == 0:
        return np.zeros((0, width), np.int64)
    change = np.r_[True, loop[1:] != loop[:-1]]
    run = np.cumsum(change) - 1
    if run[-1] + 1 != len(np.unique(loop)):
        raise ValueError("ring_neighbours: loop ids are not consecutive runs (points of a loop must be adjacent)")
    start = np.flatnonzero(change)[run]
    length = np.bincount(run)[run]
    pos = np.arange(n) - start
    off = np.arange(width) - width // 2
    return (start[:, None] + (pos[:, None] + off[None, :]) % length[:, None]).astype(np.int64)


def subsample_points(d: dict[str, np.ndarray], max_points: int) -> dict[str, np.ndarray]:
    """Keep ``max_points`` evenly spaced points (loop order kept); partners move to the nearest kept point of
    the partner's loop (-1 when that loop keeps none)."""
    n = len(d["xyz"])
    if n <= max_points:
        return d
    keep = np.unique(np.linspace(0, n, max_points, endpoint=False).astype(np.int64))
    new = np.full(n, -1, np.int64)
    new[keep] = np.arange(len(keep))
    p = d["partner"][keep]
    has = p >= 0
    pos = np.clip(np.searchsorted(keep, np.maximum(p, 0)), 1, len(keep) - 1)
    lo, hi = keep[pos - 1], keep[pos]
    q = np.where(np.abs(lo - p) <= np.abs(hi - p), lo, hi)
    q_alt = np.where(q == lo, hi, lo)
    loop = d["loop"]
    ok = loop[q] == loop[np.maximum(p, 0)]
    ok_alt = loop[q_alt] == loop[np.maximum(p, 0)]
    q = np.where(ok, q, q_alt)
    partner = np.where(has & (ok | ok_alt), new[q], -1)
    out = {k: v[keep] for k, v in d.items()}
    out["partner"] = partner
    return out


def _panel_sum(values: np.ndarray, panel: np.ndarray, n: int) -> np.ndarray:
    if values.ndim == 1:
        return np.bincount(panel, values, n)
    return np.stack([np.bincount(panel, values[:, c], n) for c in range(values.shape[1])], 1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def augment_points(d: dict[str, np.ndarray], cfg: AugmentConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Augmented copy of one garment's points (``xyz``, ``uv`` change; labels do not). See :class:`AugmentConfig`."""
    xyz, uv, panel = d["xyz"].copy(), d["uv"].copy(), d["panel"]
    n = len(xyz)
    if n == 0:
        return d
    P = int(panel.max()) + 1
    cnt = np.maximum(np.bincount(panel, minlength=P), 1)[:, None]
    # per-panel scale about the centroid + translation
    for pts, sc, tr in ((xyz, cfg.scale_3d, cfg.translate_3d), (uv, cfg.scale_2d, cfg.translate_2d)):
        c = _panel_sum(pts, panel, P) / cnt
        s = 1.0 + rng.uniform(-sc, sc, (P, 1))
        t = rng.uniform(-tr, tr, (P, pts.shape[1]))
        pts[:] = (pts - c[panel]) * s[panel] + c[panel] + t[panel]
    ring = ring_neighbours(d["loop"], 3)
    t3 = _unit(xyz[ring[:, 2]] - xyz[ring[:, 0]])                                  # (n, 3) loop tangent
    t2 = _unit(uv[ring[:, 2]] - uv[ring[:, 0]])
    # inward boundary offset, per panel
    lo, hi = cfg.inward_offset
    if hi > 0:
        off = rng.uniform(lo, hi, P)[panel]                                        # (n,) metres
        seg3 = np.linalg.norm(xyz[ring[:, 2]] - xyz[ring[:, 1]], axis=1)
        seg2 = np.linalg.norm(uv[ring[:, 2]] - uv[ring[:, 1]], axis=1)
        ratio = (np.bincount(panel, seg2, P) / np.maximum(np.bincount(panel, seg3, P), 1e-12))[panel]
        for pts, t, scale in ((xyz, t3, 1.0), (uv, t2, ratio)):
            w = (_panel_sum(pts, panel, P) / cnt)[panel] - pts
            inward = _unit(w - (w * t).sum(1, keepdims=True) * t)
            pts += inward * (off * scale)[:, None]
    # noise: anisotropic along the seam at sewing points, isotropic elsewhere
    e = rng.normal(0.0, 1.0, (n, 3))
    along = (e * t3).sum(1, keepdims=True)
    across = e - along * t3
    sew = d["sewing"][:, None]
    xyz += np.where(sew, along * t3 * cfg.seam_noise[0] + across * cfg.seam_noise[1], e * cfg.noise)
    out = dict(d)
    out["xyz"], out["uv"] = xyz, uv
    return out


def make_batch(garments: Sequence[Any], *, max_points: int | None = None, pad_to: int | None = None,
               augment: AugmentConfig | None = None, seed: int | Sequence[int] = 0,
               ring_width: int = 5) -> JigsawBatch:
    """Collate garments' boundary points into a :class:`JigsawBatch`.

    Parameters
    ----------
    garments : sequence of points-like
        Objects (or mappings) with ``xyz (n, 3)``, ``uv (n, 2)``, ``panel (n,)``, ``loop (n,)``,
        ``sewing (n,)``, ``partner (n,)`` (``garmage.modalities.boundary.BoundaryPoints``), or a shard's
        arrays with the ``boundary_`` prefix (:data:`SHARD_NAMES`).
    max_points : int, optional
        Garments with more points are evenly subsampled to this many (:func:`subsample_points`).
    pad_to : int, optional
        Pad every garment to this ``K`` (default: the largest garment of the batch).
    augment : AugmentConfig, optional
        Apply :func:`augment_points` with ``numpy.random.default_rng(seed)`` (one generator for the batch).
    seed : int or sequence of int
        Seed of the augmentation generator (e.g. ``[seed, epoch, batch_index]``).
    ring_width : int
        Kernel width of the loop convolution (odd).
    """
    if not garments:
        raise ValueError("make_batch: no garments")
    rng = np.random.default_rng(seed)
    ds = []
    for g in garments:
        d = _as_arrays(g)
        if max_points is not None:
            d = subsample_points(d, max_points)
        if augment is not None:
            d = augment_points(d, augment, rng)
        ds.append(d)
    K = max(len(d["xyz"]) for d in ds)
    if pad_to is not None:
        if pad_to < K:
            raise ValueError(f"make_batch: pad_to={pad_to} < {K} points of a garment (set max_points)")
        K = pad_to
    B = len(ds)
    xyz = np.zeros((B, K, 3), np.float32)
    uv = np.zeros((B, K, 2), np.float32)
    panel = np.full((B, K), -1, np.int64)
    ring = np.zeros((B, K, ring_width), np.int64)
    mask = np.zeros((B, K), bool)
    sewing = np.zeros((B, K), np.float32)
    partner = np.full((B, K), -1, np.int64)
    for b, d in enumerate(ds):
        n = len(d["xyz"])
        xyz[b, :n], uv[b, :n], panel[b, :n] = d["xyz"], d["uv"], d["panel"]
        ring[b, :n] = ring_neighbours(d["loop"], ring_width)
        ring[b, n:] = np.arange(n, K)[:, None]
        mask[b, :n], sewing[b, :n], partner[b, :n] = True, d["sewing"], d["partner"]
    t = torch.from_numpy
    return JigsawBatch(t(xyz), t(uv), t(panel), t(ring), t(mask), t(sewing), t(partner))


class JigsawBatches:
    """Training batches for :func:`models.train.train`: ``JigsawBatches(points, batch_size, ...)(epoch)``.

    Each epoch draws a permutation of the garments from ``(seed, epoch)`` and yields :func:`make_batch` of
    consecutive groups (the short last group dropped), augmented with the seed
    ``[seed, epoch, batch_index]`` — a function of the epoch alone, so a resumed run sees the same batches.
    ``len()`` is the number of batches per epoch.
    """

    def __init__(self, points: Sequence[Any], batch_size: int, *, max_points: int | None = None,
                 augment: AugmentConfig | None = AugmentConfig(), seed: int = 0, shuffle: bool = True,
                 ring_width: int = 5):
        if not points or batch_size < 1 or batch_size > len(points):
            raise ValueError(f"JigsawBatches: need 1 <= batch_size <= {len(points)} garments, got {batch_size}")
        self.points, self.batch_size, self.max_points = list(points), batch_size, max_points
        self.augment, self.seed, self.shuffle, self.ring_width = augment, seed, shuffle, ring_width

    def __len__(self) -> int:
        return len(self.points) // self.batch_size

    def __call__(self, epoch: int):
        n = len(self.points)
        order = np.random.default_rng([self.seed, epoch]).permutation(n) if self.shuffle else np.arange(n)
        for b in range(len(self)):
            idx = order[b * self.batch_size:(b + 1) * self.batch_size]
            yield make_batch([self.points[i] for i in idx], max_points=self.max_points, augment=self.augment,
                             seed=[self.seed, epoch, b], ring_width=self.ring_width)


#################################################################################
#                               PointNet++ (MSG)                                 #
#################################################################################

def _mlp(dims: Sequence[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_act:
            layers += [nn.LayerNorm(dims[i + 1]), nn.GELU()]
    return nn.Sequential(*layers)


class SetAbstractionMSG(nn.Module):
    """FPS centroids, per-scale ball query (same panel) + shared MLP + max-pool, scales concatenated."""

    def __init__(self, n_points: int, radii: Sequence[float], n_samples: Sequence[int], coord_dim: int,
                 in_dim: int, width: int):
        super().__init__()
        self.n_points, self.radii, self.n_samples = n_points, tuple(radii), tuple(n_samples)
        self.mlps = nn.ModuleList(_mlp([coord_dim + in_dim, width, width]) for _ in self.radii)
        self.out_dim = width * len(self.radii)

    def forward(self, coords: Tensor, feats: Tensor, group: Tensor, mask: Tensor):
        idx = farthest_point_sample(coords, self.n_points, mask, group)           # (B, S)
        c = gather(coords, idx)                                                    # (B, S, c)
        g = torch.gather(group, 1, idx)                                            # (B, S)
        m = torch.gather(mask, 1, idx)                                             # (B, S)
        outs = []
        for r, k, mlp in zip(self.radii, self.n_samples, self.mlps):
            nb, valid = ball_query(c, coords, r, k, g, group, mask)               # (B, S, k)
            rel = (gather(coords, nb) - c.unsqueeze(2)) / r                        # (B, S, k, c)
            h = mlp(torch.cat([rel, gather(feats, nb)], -1))                       # (B, S, k, w)
            h = h.masked_fill(~valid.unsqueeze(-1), float("-inf")).amax(2)         # (B, S, w)
            outs.append(torch.where(torch.isfinite(h), h, torch.zeros_like(h)))
        return c, torch.cat(outs, -1), g, m


class FeaturePropagation(nn.Module):
    """Interpolate coarse features to fine points (3-NN, same panel), concat the skip features, MLP."""

    def __init__(self, in_dim: int, skip_dim: int, out_dim: int):
        super().__init__()
        self.mlp = _mlp([in_dim + skip_dim, out_dim, out_dim])

    def forward(self, fine: Tensor, fine_group: Tensor, skip: Tensor, coarse: Tensor, coarse_group: Tensor,
                coarse_mask: Tensor, feats: Tensor) -> Tensor:
        up = interpolate(fine, coarse, feats, 3, fine_group, coarse_group, coarse_mask)   # (B, N, F)
        return self.mlp(torch.cat([up, skip], -1))


class PointNet2MSG(nn.Module):
    """PointNet++ segmentation encoder (MSG set abstractions + feature propagation) -> ``(B, N, out_dim)``."""

    def __init__(self, coord_dim: int, out_dim: int, n_points: Sequence[int], radii: Sequence[Sequence[float]],
                 n_samples: Sequence[Sequence[int]], widths: Sequence[int]):
        super().__init__()
        self.sa = nn.ModuleList()
        dims = [coord_dim]
        for S, r, k, w in zip(n_points, radii, n_samples, widths):
            sa = SetAbstractionMSG(S, r, k, coord_dim, dims[-1], w)
            self.sa.append(sa)
            dims.append(sa.out_dim)
        self.fp = nn.ModuleList()
        up = dims[-1]
        for lvl in range(len(self.sa) - 1, -1, -1):
            o = out_dim if lvl == 0 else dims[lvl]
            self.fp.append(FeaturePropagation(up, dims[lvl], o))
            up = o

    def forward(self, coords: Tensor, group: Tensor, mask: Tensor) -> Tensor:
        levels = [(coords, coords, group, mask)]                                   # (coords, feats, group, mask)
        for sa in self.sa:
            levels.append(sa(*levels[-1]))
        feats = levels[-1][1]
        for fp, lvl in zip(self.fp, range(len(self.sa) - 1, -1, -1)):
            c, f, g, _ = levels[lvl]
            cc, _, cg, cm = levels[lvl + 1]
            feats = fp(c, g, f, cc, cg, cm, feats)
        return feats                                                               # (B, N, out_dim)


#################################################################################
#                       Loop convolution, transformer blocks                     #
#################################################################################

class LoopConv(nn.Module):
    """Residual circular 1D convolution along each boundary loop (``ring`` gives the taps)."""

    def __init__(self, dim: int, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.conv = nn.Linear(width * dim, dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, ring: Tensor) -> Tensor:
        B, N, C = x.shape
        taps = gather(self.norm(x), ring).reshape(B, N, -1)                        # (B, N, W*C)
        return x + self.out(F.gelu(self.conv(taps)))                               # (B, N, C)


class FeedForward(nn.Module):
    def __init__(self, dim: int, ratio: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, ratio * dim), nn.GELU(), nn.Linear(ratio * dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.net(x)


class LocalAttention(nn.Module):
    """Multi-head attention over the ``k`` neighbours of each point (same panel), with a learned encoding
    of the relative 3D position added to keys and values (point transformer)."""

    def __init__(self, dim: int, heads: int, ffn_ratio: int):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.pos = nn.Sequential(nn.Linear(3, dim), nn.GELU(), nn.Linear(dim, dim))
        self.proj = nn.Linear(dim, dim)
        self.ffn = FeedForward(dim, ffn_ratio)

    def forward(self, x: Tensor, xyz: Tensor, nbr: Tensor, valid: Tensor) -> Tensor:
        B, N, C = x.shape
        H, dh = self.heads, C // self.heads
        q, k, v = self.qkv(self.norm(x)).chunk(3, -1)                              # (B, N, C) each
        pe = self.pos(gather(xyz, nbr) - xyz.unsqueeze(2))                         # (B, N, k, C)
        kg = (gather(k, nbr) + pe).reshape(B, N, -1, H, dh)                        # (B, N, k, H, dh)
        vg = (gather(v, nbr) + pe).reshape(B, N, -1, H, dh)
        att = torch.einsum("bnhd,bnkhd->bnhk", q.reshape(B, N, H, dh), kg) / math.sqrt(dh)
        att = att.masked_fill(~valid.unsqueeze(2), float("-inf")).softmax(-1)      # (B, N, H, k)
        out = torch.einsum("bnhk,bnkhd->bnhd", att, vg).reshape(B, N, C)
        return self.ffn(x + self.proj(out))


class GlobalAttention(nn.Module):
    """Multi-head self-attention over all real points of the garment (padding masked as keys)."""

    def __init__(self, dim: int, heads: int, ffn_ratio: int):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.ffn = FeedForward(dim, ffn_ratio)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        B, N, C = x.shape
        H = self.heads
        q, k, v = self.qkv(self.norm(x)).reshape(B, N, 3, H, C // H).permute(2, 0, 3, 1, 4)  # (B, H, N, dh)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None, None, :])     # (B, H, N, dh)
        return self.ffn(x + self.proj(out.transpose(1, 2).reshape(B, N, C)))


#################################################################################
#                                   The model                                    #
#################################################################################

AFFINITIES = ("full", "symmetric")
LOCAL_SPACES = ("xyz", "feature")
FEATURES = ("both", "3d", "2d")


@dataclass(frozen=True)
class JigsawConfig:
    """Sizes of :class:`GarmageJigsaw` (see :data:`JIGSAW_SIZES`).

    enc_dim : output width of each PointNet++ encoder (model width ``d = 2 * enc_dim``).
    sa_points : centroids per set-abstraction level (fixed, so a garment's output does not depend on the
        padding of its batch).
    sa_radii_3d, sa_radii_2d : ball radii per level and scale (metres; normalised pixel units).
    sa_samples : neighbours per level and scale.
    sa_widths : MLP width per level (each scale outputs this many channels).
    loop_kernel : taps of the loop convolution (odd).
    blocks : transformer blocks, alternating local (even index) and global (odd index).
    heads, k_local, ffn_ratio : attention heads, neighbours of local attention, FFN expansion.
    local_space : ``"xyz"`` (neighbours in 3D, fixed per garment) or ``"feature"`` (the release: kNN in
        feature space, recomputed per block); both within one panel.
    match_dim : width of the primal/dual features (``Λ`` is ``match_dim x match_dim``).
    affinity : ``"full"`` (release: Λ free) or ``"symmetric"`` (paper: ``(Λ + Λᵀ) / 2``).
    tau, sinkhorn_iters, dustbin : Sinkhorn temperature, iterations, optional dustbin (learnable score).
    geo_affinity, geo_sigma : add ``-w * |x_i - x_j|² / (2 geo_sigma²)`` to the affinity (``w = exp(.)``
        learnable, starts at 1; not in the paper or the release): the 3D proximity prior of stitched points.
    cross_k : local blocks also attend to the ``cross_k`` nearest points of the other panels in 3D
        (0 = off, as the paper and the release).
    cross_distance_feature : add an embedding of ``log`` of the distance to the nearest point of another
        panel to the features before the loop convolution (needs ``cross_k > 0``; not in the paper).
    sinkhorn_method : ``"kernel"`` (default: exponentiated once, matrix-vector updates, autograd memory
        ``O(n²)``) or ``"logsumexp"`` (SuperGlue's, autograd memory ``O(iters n²)``); same values.
    checkpoint_sinkhorn : recompute the Sinkhorn in the backward (saves the kernels' ``O(n²)`` too).
    features : ``"both"`` (the paper: 3D and 2D encoders concatenated), or the paper's ablations ``"3d"`` /
        ``"2d"`` (one encoder, ``2 * enc_dim`` wide). ``"2d"`` sees no 3D at all: its local neighbours and
        relative-position encodings are in the panel's 2D, and it needs ``geo_affinity=False`` and
        ``cross_k=0`` (both read 3D distances); :func:`jigsaw_config` sets them for it.
    """

    enc_dim: int = 64
    sa_points: tuple[int, ...] = (256, 64)
    sa_radii_3d: tuple[tuple[float, ...], ...] = ((0.03, 0.06), (0.08, 0.16))
    sa_radii_2d: tuple[tuple[float, ...], ...] = ((0.05, 0.1), (0.15, 0.3))
    sa_samples: tuple[tuple[int, ...], ...] = ((8, 16), (8, 16))
    sa_widths: tuple[int, ...] = (32, 64)
    loop_kernel: int = 5
    blocks: int = 2
    heads: int = 4
    k_local: int = 16
    ffn_ratio: int = 2
    local_space: str = "xyz"
    match_dim: int = 128
    affinity: str = "full"
    tau: float = 0.05
    sinkhorn_iters: int = 20
    dustbin: bool = False
    geo_affinity: bool = True
    geo_sigma: float = 0.01
    cross_k: int = 8
    cross_distance_feature: bool = True
    sinkhorn_method: str = "kernel"
    checkpoint_sinkhorn: bool = False
    features: str = "both"

    def __post_init__(self) -> None:
        def tup(v):
            return tuple(tup(x) for x in v) if isinstance(v, (list, tuple)) else v
        for f in fields(self):
            object.__setattr__(self, f.name, tup(getattr(self, f.name)))
        L = len(self.sa_points)
        if not (len(self.sa_radii_3d) == len(self.sa_radii_2d) == len(self.sa_samples) == len(self.sa_widths) == L):
            raise ValueError("JigsawConfig: sa_points, sa_radii_3d, sa_radii_2d, sa_samples, sa_widths need one entry per level")
        for lvl in range(L):
            if not len(self.sa_radii_3d[lvl]) == len(self.sa_radii_2d[lvl]) == len(self.sa_samples[lvl]):
                raise ValueError(f"JigsawConfig: level {lvl} has different numbers of radii and sample counts")
        if self.affinity not in AFFINITIES:
            raise ValueError(f"JigsawConfig.affinity: {self.affinity!r} is not one of {', '.join(AFFINITIES)}")
        if self.local_space not in LOCAL_SPACES:
            raise ValueError(f"JigsawConfig.local_space: {self.local_space!r} is not one of {', '.join(LOCAL_SPACES)}")
        if self.sinkhorn_method not in SINKHORN_METHODS:
            raise ValueError(f"JigsawConfig.sinkhorn_method: {self.sinkhorn_method!r} is not one of "
                             f"{', '.join(SINKHORN_METHODS)}")
        if self.loop_kernel % 2 != 1:
            raise ValueError(f"JigsawConfig.loop_kernel must be odd, got {self.loop_kernel}")
        if (2 * self.enc_dim) % self.heads:
            raise ValueError(f"JigsawConfig: width {2 * self.enc_dim} is not divisible by heads {self.heads}")
        if not self.tau > 0:
            raise ValueError(f"JigsawConfig.tau must be > 0, got {self.tau}")
        if self.features not in FEATURES:
            raise ValueError(f"JigsawConfig.features: {self.features!r} is not one of {', '.join(FEATURES)}")
        if self.features == "2d" and (self.geo_affinity or self.cross_k or self.local_space != "xyz"):
            raise ValueError("JigsawConfig: features '2d' sees no 3D, so it needs geo_affinity=False, cross_k=0 "
                             "and local_space='xyz' (neighbours then in the panel's 2D)")

    @property
    def dim(self) -> int:
        return 2 * self.enc_dim

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class JigsawOutput:
    """logit : (B, K) sewing logits; primal, dual : (B, K, D) unit-norm matching features; feat : (B, K, d);
    xyz : (B, K, 3) the centred 3D positions (for the geometric affinity term)."""

    logit: Tensor
    primal: Tensor
    dual: Tensor
    feat: Tensor
    xyz: Tensor


class GarmageJigsaw(nn.Module):
    def __init__(self, config: JigsawConfig):
        super().__init__()
        c = self.config = config
        w = c.enc_dim if c.features == "both" else c.dim                          # one encoder: the whole width
        self.enc3d = (PointNet2MSG(3, w, c.sa_points, c.sa_radii_3d, c.sa_samples, c.sa_widths)
                      if c.features != "2d" else None)
        self.enc2d = (PointNet2MSG(2, w, c.sa_points, c.sa_radii_2d, c.sa_samples, c.sa_widths)
                      if c.features != "3d" else None)
        d = c.dim
        self.loop_conv = LoopConv(d, c.loop_kernel)
        self.blocks = nn.ModuleList(
            (LocalAttention if i % 2 == 0 else GlobalAttention)(d, c.heads, c.ffn_ratio) for i in range(c.blocks))
        self.norm = nn.LayerNorm(d)
        self.classifier = _mlp([d, d // 2, 1], last_act=False)
        self.primal = _mlp([d, d, c.match_dim], last_act=False)
        self.dual = _mlp([d, d, c.match_dim], last_act=False)
        self.lam = nn.Parameter(torch.eye(c.match_dim))
        self.bin_score = nn.Parameter(torch.tensor(0.0)) if c.dustbin else None
        self.geo_log_weight = nn.Parameter(torch.tensor(0.0)) if c.geo_affinity else None
        self.cross_embed = (nn.Sequential(nn.Linear(1, d), nn.GELU(), nn.Linear(d, d))
                            if c.cross_k and c.cross_distance_feature else None)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.zeros_(self.loop_conv.out.weight)                # the loop conv starts as the identity
        with torch.no_grad():
            self.lam.copy_(torch.eye(self.config.match_dim))

    def forward(self, batch: JigsawBatch) -> JigsawOutput:
        mask, panel = batch.mask, batch.panel
        m = mask.unsqueeze(-1).to(batch.xyz.dtype)
        centre = (batch.xyz * m).sum(1, keepdim=True) / m.sum(1, keepdim=True).clamp_min(1.0)
        xyz = (batch.xyz - centre) * m                                             # (B, K, 3) centred
        uv = (batch.uv * 2.0 - 1.0) * m                                            # (B, K, 2)
        x = torch.cat([e(p, panel, mask) for e, p in ((self.enc3d, xyz), (self.enc2d, uv)) if e is not None],
                      -1)                                                          # (B, K, d)
        geo = xyz if self.enc3d is not None else F.pad(uv, (0, 1))                 # 2D-only: neighbours in 2D
        nbr = valid = cross = local = None
        if self.config.cross_k and self.config.local_space == "xyz":               # both from one distance matrix
            local, cross = knn_same_and_other(geo, self.config.k_local, self.config.cross_k, panel, mask)
        elif self.config.cross_k:                                                  # nearest points of other panels
            cross = knn(xyz, xyz, self.config.cross_k, panel, panel, mask, other_groups=True)
        if cross is not None:
            if self.cross_embed is not None:                                       # distance to the nearest one
                near = cross[1][..., :1].clamp(max=1.0).sqrt()                     # (B, K, 1) metres
                x = x + self.cross_embed(torch.log(near + 1e-3)).to(x.dtype)
        x = self.loop_conv(x, batch.ring)                                          # (B, K, d)
        for i, blk in enumerate(self.blocks):
            if i % 2 == 0:
                if nbr is None or self.config.local_space == "feature":
                    space = geo if self.config.local_space == "xyz" else x.detach().float()
                    nbr, _, valid = (local if local is not None else
                                     knn(space, space, self.config.k_local, panel, panel, mask))   # (B, K, k)
                    valid = valid.clone()
                    valid[..., 0] = True                                           # padding attends to slot 0
                    if cross is not None:
                        nbr, valid = torch.cat([nbr, cross[0]], -1), torch.cat([valid, cross[2]], -1)
                x = blk(x, geo, nbr, valid)
            else:
                x = blk(x, mask)                                                   # (B, K, d)
        x = self.norm(x)
        logit = self.classifier(x).squeeze(-1)                                     # (B, K)
        fp = F.normalize(self.primal(x).float(), dim=-1)                           # (B, K, D)
        fd = F.normalize(self.dual(x).float(), dim=-1)
        return JigsawOutput(logit, fp, fd, x, xyz.float())

    def _lambda(self) -> Tensor:
        return self.lam if self.config.affinity == "full" else 0.5 * (self.lam + self.lam.T)

    def _scores(self, fp: Tensor, fd: Tensor, xyz: Tensor | None) -> Tensor:
        n = fp.shape[0]
        if not torch.is_grad_enabled():                                            # the same values, in place
            s = (fp @ self._lambda() @ fd.T).div_(self.config.tau)
            if self.geo_log_weight is not None and xyz is not None:
                d2 = square_distance(xyz[None], xyz[None])[0].div_(2.0 * self.config.geo_sigma ** 2)
                s.sub_(d2.mul_(self.geo_log_weight.exp()))
            s.diagonal().fill_(-1e4)
            return s
        s = (fp @ self._lambda() @ fd.T) / self.config.tau                         # (n, n)
        if self.geo_log_weight is not None and xyz is not None:
            d2 = square_distance(xyz[None], xyz[None])[0] / (2.0 * self.config.geo_sigma ** 2)   # (n, n)
            s = s - self.geo_log_weight.exp() * d2
        eye = torch.eye(n, dtype=torch.bool, device=s.device)
        return s.masked_fill(eye, -1e4)                                            # never its own partner

    def _log_assign(self, fp: Tensor, fd: Tensor, xyz: Tensor | None) -> Tensor:
        s = self._scores(fp, fd, xyz)                                              # (n, n)
        if self.bin_score is not None:
            return log_sinkhorn_dustbin(s, self.bin_score, self.config.sinkhorn_iters,
                                        self.config.sinkhorn_method)                # (n+1, n+1)
        return log_sinkhorn(s, self.config.sinkhorn_iters, method=self.config.sinkhorn_method)   # (n, n)

    def log_assignment(self, primal: Tensor, dual: Tensor, xyz: Tensor | None = None) -> Tensor:
        """``log P`` of one garment's points: ``primal, dual (n, D)`` (and ``xyz (n, 3)`` for the geometric
        term) -> ``(n, n)`` (``(n+1, n+1)`` with the dustbin, its last row/column). fp32 outside autocast."""
        with torch.autocast(device_type=primal.device.type, enabled=False):
            fp, fd = primal.float(), dual.float()
            x = None if xyz is None else xyz.float()
            if self.config.checkpoint_sinkhorn and torch.is_grad_enabled():
                return checkpoint(self._log_assign, fp, fd, x, use_reentrant=False)
            return self._log_assign(fp, fd, x)

    @property
    def supports_sparse_assignment(self) -> bool:
        """Whether :meth:`sparse_log_assignment` computes what :meth:`log_assignment` does (no dustbin, the
        kernel Sinkhorn)."""
        return self.bin_score is None and self.config.sinkhorn_method == "kernel"

    def sparse_log_assignment(self, primal: Tensor, dual: Tensor, xyz: Tensor | None = None,
                              support: float = SPARSE_SUPPORT_NATS, certify: float | None = None
                              ) -> tuple[Tensor, Tensor, Tensor]:
        """Inference fast path of :meth:`log_assignment` (no dustbin): ``rows, cols (nnz,) int64`` and
        ``log_p (nnz,) float32`` on the entries where the Sinkhorn kernels are non-zero
        (:func:`models.matching.log_sinkhorn_sparse`; equal to the dense ``log P`` there up to float
        rounding, the dense ``P`` elsewhere negligible). No autograd."""
        if not self.supports_sparse_assignment:
            raise ValueError("sparse_log_assignment: needs dustbin=False and sinkhorn_method='kernel'")
        with torch.autocast(device_type=primal.device.type, enabled=False), torch.no_grad():
            s = self._scores(primal.float(), dual.float(), None if xyz is None else xyz.float())
            return log_sinkhorn_sparse(s, self.config.sinkhorn_iters, support, certify)


JIGSAW_SIZES: dict[str, dict[str, Any]] = {
    # tests: a few seconds on one core
    "tiny": dict(enc_dim=16, sa_points=(32,), sa_radii_3d=((0.05,),), sa_radii_2d=((0.1,),), sa_samples=((8,),),
                 sa_widths=(16,), blocks=2, heads=2, k_local=8, match_dim=32),
    # the default run: 2 CPU cores, ~500-1500 points per garment
    "cpu": dict(enc_dim=32, sa_points=(128, 32), sa_radii_3d=((0.03, 0.06), (0.08, 0.16)),
                sa_radii_2d=((0.05, 0.1), (0.15, 0.3)), sa_samples=((8, 16), (8, 16)), sa_widths=(16, 32),
                blocks=2, heads=4, k_local=16, match_dim=64),
    # the release's sizes, for a GPU: 128-d per encoder, MSG with 3 scales, 3 local + 3 global blocks, 8 heads
    "release": dict(enc_dim=128, sa_points=(1024, 256), sa_radii_3d=((0.02, 0.04, 0.08), (0.05, 0.1, 0.2)),
                    sa_radii_2d=((0.03, 0.06, 0.12), (0.1, 0.2, 0.4)), sa_samples=((16, 32, 64), (16, 32, 64)),
                    sa_widths=(64, 128), blocks=6, heads=8, k_local=16, ffn_ratio=4, match_dim=256),
}


def jigsaw_config(size: str = "cpu", **overrides: Any) -> JigsawConfig:
    """The :class:`JigsawConfig` of a named size; ``overrides`` replace any field."""
    if size not in JIGSAW_SIZES:
        raise ValueError(f"jigsaw_config: unknown size {size!r}; known: {', '.join(JIGSAW_SIZES)}")
    unknown = set(overrides) - {f.name for f in fields(JigsawConfig)}
    if unknown:
        raise ValueError(f"jigsaw_config: unknown fields {', '.join(sorted(unknown))}")
    if overrides.get("features") == "2d":      # the 2D-only ablation: no 3D distance anywhere in the net
        overrides = {"geo_affinity": False, "cross_k": 0, **overrides}
    return JigsawConfig(**{**JIGSAW_SIZES[size], **overrides})


#################################################################################
#                                     Loss                                       #
#################################################################################

def match_target(partner: Tensor, n: int, dustbin: bool = False) -> Tensor:
    """``T = GT + GTᵀ`` (clipped to 1) of ``partner (n,)`` (-1 = none): ``(n, n)`` float, zero rows and
    columns for points without a partner; with ``dustbin`` ``(n+1, n+1)`` whose last column/row marks the
    points without a partner."""
    T = partner.new_zeros((n, n), dtype=torch.float32)
    i = torch.nonzero(partner[:n] >= 0).squeeze(1)
    j = partner[i]
    keep = (j != i) & (j < n)
    i, j = i[keep], j[keep]
    T[i, j] = 1.0
    T[j, i] = 1.0
    if not dustbin:
        return T
    full = T.new_zeros((n + 1, n + 1))
    full[:n, :n] = T
    none = 1.0 - T.amax(1)
    full[:n, n] = none
    full[n, :n] = none
    return full


def matching_bce(log_p: Tensor, target: Tensor) -> Tensor:
    """BCE of a Sinkhorn matrix ``exp(log_p)`` against ``target`` (same shape), summed over the entries
    off the diagonal of the real block and divided by the number of real rows."""
    n = target.shape[0]
    log_p = log_p.clamp(max=-1e-7)
    log_1mp = torch.log(-torch.expm1(log_p))
    ent = -torch.where(target > 0, target * log_p, torch.zeros_like(log_p)) - (1.0 - target) * log_1mp
    off = ~torch.eye(n, dtype=torch.bool, device=log_p.device)
    return ent.masked_fill(~off, 0.0).sum() / n


@dataclass(frozen=True)
class JigsawLoss:
    """``loss = cls_weight * BCE(sewing) + match_weight * matching`` (release: 1.0, 0.1); see the module doc.

    Returns ``{"loss", "cls", "match", "cls_acc"}`` (``cls_acc``: point-classifier accuracy on real points).
    """

    cls_weight: float = 1.0
    match_weight: float = 0.1

    def __call__(self, model: GarmageJigsaw, batch: JigsawBatch) -> dict[str, Tensor]:
        out = model(batch)
        mask = batch.mask
        logit = out.logit.float()[mask]
        target = batch.sewing[mask]
        cls = F.binary_cross_entropy_with_logits(logit, target)
        dustbin = model.config.dustbin
        terms = []
        for b, n in enumerate(batch.n_points.tolist()):
            if n < 2:
                continue
            log_p = model.log_assignment(out.primal[b, :n], out.dual[b, :n], out.xyz[b, :n])
            terms.append(matching_bce(log_p, match_target(batch.partner[b, :n], n, dustbin)))
        match = torch.stack(terms).mean() if terms else logit.new_zeros(())
        acc = ((logit > 0).float() == target).float().mean()
        return {"loss": self.cls_weight * cls + self.match_weight * match, "cls": cls.detach(),
                "match": match.detach(), "cls_acc": acc.detach()}


#################################################################################
#                                   Inference                                    #
#################################################################################

@dataclass(frozen=True)
class StitchDecodeConfig:
    """How soft assignments become stitches (choose on val).

    cls_threshold : a point is sewing when ``sigmoid(logit) >= cls_threshold`` (release 0.5).
    method : ``"hungarian"`` (the authors' evaluation) or ``"argmax"`` (the release's inference).
    min_prob : keep matches with probability ``>= min_prob`` (evaluation 0.1; inference 0.11).
    max_length : keep matches shorter than this in 3D (metres; release inference 0.12; None = off).
    restrict_to_sewing : Sinkhorn over the predicted sewing points only (release) instead of all points.
    sparse : the inference fast path (:meth:`GarmageJigsaw.sparse_log_assignment` +
        :func:`models.matching.decode_matches_sparse`: no dense ``n x n`` kernels, probabilities or
        assignment; the same stitches up to float rounding and tie-breaking) where the model supports it;
        ``False`` = the dense reference path.
    sparse_support : Sinkhorn entries more than this many nats below both their row and column maxima are
        dropped by the fast path (120: only exact zeros of the fp32 kernels; 60, the default, keeps about half
        of those entries and is ~2x faster on 4,000 sewing points, certified by ``sparse_certify``).
    sparse_certify : with ``sparse_support < 120``, a dropped entry whose final probability reaches this
        sends the garment back to the exact support (:func:`models.matching.log_sinkhorn_sparse`).
    min_pair_points : a panel pair (or a dart) whose matches involve fewer distinct points than this loses
        them (:func:`models.matching.drop_weak_panel_pairs`; 0 = off); ``train_jigsaw`` tunes it on val.
    seam_refine : after that, move each partner onto the line its seam's run of matches fits in 3D arc
        length (:func:`models.matching.refine_along_seams`; not in the paper or the release);
        ``train_jigsaw`` chooses it on val.
    connect_loose : metres; > 0 sews every group of panels no match joins to the rest to its nearest
        neighbour within this distance (:func:`models.matching.connect_loose_panels`, after the filters
        above; not in the paper or the release; 0 = off, the stage's evaluation).
    candidates : the fast path's matching graph keeps each row's ``candidates`` most probable partners
        (None = every entry above the floor). A row of the doubly stochastic matrix sums to 1, so at most
        ``1 / min_prob`` of its entries can ever be a kept stitch; the rest only complete the assignment.
        Near-uniform scores (an untrained or confused model) otherwise hand the matcher all n² entries
        (~2.5 GB at 5,000 points).
    """

    cls_threshold: float = 0.5
    method: str = "hungarian"
    min_prob: float = 0.1
    max_length: float | None = 0.12
    restrict_to_sewing: bool = True
    sparse: bool = True
    sparse_support: float = 60.0
    sparse_certify: float | None = 1e-12
    candidates: int | None = 32
    min_pair_points: int = 0
    seam_refine: bool = False
    connect_loose: float = 0.0

    def __post_init__(self) -> None:
        if self.min_pair_points < 0:
            raise ValueError(f"StitchDecodeConfig.min_pair_points must be >= 0, got {self.min_pair_points}")
        if self.method not in MATCH_METHODS:
            raise ValueError(f"StitchDecodeConfig.method: {self.method!r} is not one of {', '.join(MATCH_METHODS)}")

    @classmethod
    def release_inference(cls) -> "StitchDecodeConfig":
        return cls(method="argmax", min_prob=0.11, max_length=0.12)

    @classmethod
    def release_evaluation(cls) -> "StitchDecodeConfig":
        return cls(method="hungarian", min_prob=0.1, max_length=None)


@dataclass(frozen=True)
class StitchPrediction:
    """Predicted stitches of one garment.

    stitches : (M, 2, 2) float32 — panel–pixel domain, end ``e`` = ``panel + clip(uv, 0, 1 - 2^-16)``
    stitch_prob : (M,) float32 — assignment probability (the larger of the two directions)
    pairs : (M, 2) int64 — point indices ``i < j`` of each stitch (unordered, unique)
    partner : (n,) int64 — per point, its matched point (directed), -1 if none
    partner_prob : (n,) float32
    sewing_prob : (n,) float32 — the classifier's probability
    """

    stitches: np.ndarray
    stitch_prob: np.ndarray
    pairs: np.ndarray
    partner: np.ndarray
    partner_prob: np.ndarray
    sewing_prob: np.ndarray


def stitches_to_panel_pixel(pairs: np.ndarray, panel: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Point pairs ``(M, 2)`` -> panel–pixel stitches ``(M, 2, 2) float32`` (``panel + uv``, as the codec)."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    q = np.clip(np.asarray(uv, np.float64)[pairs], 0.0, _Q_MAX)                   # (M, 2, 2)
    return (np.asarray(panel, np.int64)[pairs][..., None] + q).astype(np.float32)


def _pairs_from_partner(partner: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = np.flatnonzero(partner >= 0)
    if len(i) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
    a, b = np.minimum(i, partner[i]), np.maximum(i, partner[i])
    n = len(partner)
    key, inv = np.unique(a * n + b, return_inverse=True)
    p = np.zeros(len(key))
    np.maximum.at(p, inv, prob[i])
    return np.stack([key // n, key % n], 1).astype(np.int64), p.astype(np.float32)


def _top_per_row(r: Tensor, c: Tensor, lp: Tensor, k: int) -> tuple[Tensor, Tensor, Tensor]:
    """The ``k`` largest ``lp`` of each row of a row-major sparse matrix, still row-major sorted."""
    if len(r) == 0 or int(torch.bincount(r).max()) <= k:
        return r, c, lp
    order = torch.argsort(lp, descending=True, stable=True)
    order = order[torch.argsort(r[order], stable=True)]                  # by row, then lp descending
    rs = r[order]
    start = torch.zeros(int(rs.max()) + 2, dtype=torch.long, device=r.device)
    start[1:] = torch.bincount(rs, minlength=int(rs.max()) + 1).cumsum(0)
    rank = torch.arange(len(rs), device=r.device) - start[rs]
    keep = order[rank < k]
    keep = keep.sort().values                                             # back to row-major (r, c) order
    return r[keep], c[keep], lp[keep]


@torch.inference_mode()
def predict_stitches(model: GarmageJigsaw, garments: Sequence[Any], decode: StitchDecodeConfig = StitchDecodeConfig(),
                     *, batch_size: int = 4, device: torch.device | str | None = None) -> list[StitchPrediction]:
    """Stitches of each garment (points-like, as :func:`make_batch`; ``sewing``/``partner`` may be absent).

    Runs the model in eval mode on batches of ``batch_size`` garments (all points, no subsampling), then per
    garment: sewing points by the classifier, Sinkhorn among them, Hungarian/argmax with filters.
    """
    dev = torch.device(device) if device is not None else next(model.parameters()).device
    was = model.training
    model.eval()
    preds: list[StitchPrediction] = []
    try:
        for s in range(0, len(garments), batch_size):
            chunk = []
            for g in garments[s:s + batch_size]:
                d = {k: _get(g, k) for k in ("xyz", "uv", "panel", "loop")}
                n = len(d["xyz"])
                d["sewing"] = np.zeros(n, bool)
                d["partner"] = np.full(n, -1, np.int64)
                chunk.append(d)
            batch = make_batch(chunk, ring_width=model.config.loop_kernel)
            batch = JigsawBatch(**{f.name: getattr(batch, f.name).to(dev) for f in fields(batch)})
            out = model(batch)
            for b, d in enumerate(chunk):
                n = len(d["xyz"])
                sp = torch.sigmoid(out.logit[b, :n].float()).cpu().numpy()
                sel = (np.flatnonzero(sp >= decode.cls_threshold) if decode.restrict_to_sewing else np.arange(n))
                partner = np.full(n, -1, np.int64)
                pprob = np.zeros(n, np.float32)
                if len(sel) >= 2:
                    idx = torch.as_tensor(sel, device=dev)
                    xyz = np.asarray(d["xyz"], np.float64)[sel]
                    if decode.sparse and model.supports_sparse_assignment:
                        r, c, lp = model.sparse_log_assignment(out.primal[b, idx], out.dual[b, idx], out.xyz[b, idx],
                                                               decode.sparse_support, decode.sparse_certify)
                        cand = lp >= math.log(PROB_FLOOR)                          # the dense decoder's floor
                        r, c, lp = r[cand], c[cand], lp[cand]
                        if decode.candidates is not None:
                            r, c, lp = _top_per_row(r, c, lp, int(decode.candidates))
                        res = decode_matches_sparse(len(sel), r.cpu().numpy(), c.cpu().numpy(), lp.cpu().numpy(),
                                                    xyz, method=decode.method, min_prob=decode.min_prob,
                                                    max_length=decode.max_length)
                    else:
                        P = model.log_assignment(out.primal[b, idx], out.dual[b, idx], out.xyz[b, idx])
                        P = P[:len(sel), :len(sel)]
                        P = P.exp().cpu().numpy()
                        res = decode_matches(P, xyz, method=decode.method, min_prob=decode.min_prob,
                                             max_length=decode.max_length)
                    ok = res.partner >= 0
                    if not decode.restrict_to_sewing:
                        ok &= sp[sel] >= decode.cls_threshold
                    partner[sel[ok]] = sel[res.partner[ok]]
                    pprob[sel[ok]] = res.prob[ok]
                    if decode.min_pair_points > 1:
                        partner = drop_weak_panel_pairs(partner, d["panel"], decode.min_pair_points)
                        pprob[partner < 0] = 0.0
                    if decode.seam_refine:
                        partner = refine_along_seams(partner, d["xyz"], d["loop"])
                    if decode.connect_loose > 0:
                        partner = connect_loose_panels(partner, d["xyz"], d["panel"], decode.connect_loose)
                        pprob[(partner >= 0) & (pprob == 0)] = decode.min_prob
                pairs, prob = _pairs_from_partner(partner, pprob)
                preds.append(StitchPrediction(stitches_to_panel_pixel(pairs, d["panel"], d["uv"]), prob, pairs,
                                              partner, pprob, sp.astype(np.float32)))
    finally:
        model.train(was)
    return preds
