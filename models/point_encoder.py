"""Point cloud -> grouped tokens for the DiT's cross-attention, trained for per-point panel-label segmentation.

The paper fine-tunes PointTransformer v3 on GarmageSet for panel segmentation and conditions the DiT on its
point latent (§4.2.3). Here: a PointNet++ (single-scale grouping, Qi et al. 2017) built on the vectorised
ops of :mod:`models.point_ops` (farthest-point sampling, ball query, inverse-distance interpolation — the
ones GarmageJigsaw uses), trained here on the corpus' point clouds with per-point cross-entropy over the
16 panel labels. Its second set-abstraction level (``sa2_centres`` = 32 groups) is the condition: each
group's feature + an embedding of its centre -> ``(B, 32, dim)`` tokens.

Reads top to bottom: the input normalisation (:func:`prepare_points`, :func:`read_points`), the batch,
the network (set abstraction, feature propagation, tokens, segmentation head), the loss and mIoU.

**Normalisation** (corpus and user clouds alike): points in metres in the avatar frame (Y up, feet at
y = 0, facing +z, as every garment of the project); shifted by ``-ORIGIN`` = (0, -1, 0) m so values are
about ±1, **not** re-centred or rescaled per cloud — absolute height and width are what tell a skirt from
a top and place the generated panels (B is in the same frame). Subsampled to ``n_points`` (1024) by
farthest-point sampling (deterministic); a smaller cloud is used whole (at least 64 points). A cloud whose
coordinates exceed 5 m is refused with one line (millimetres are the usual cause).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from models.point_ops import ball_query, farthest_point_sample, gather, interpolate

__all__ = ["ORIGIN", "prepare_points", "read_points", "PointBatch", "PointEncoderConfig", "PointEncoder",
           "SegLoss", "confusion", "miou", "load_point_encoder"]

#: Subtracted from every point (metres): the avatar's hip height, so the normalised garment is ~[-1, 1].
ORIGIN = np.array([0.0, 1.0, 0.0], np.float32)
MAX_COORD_M = 5.0
MIN_POINTS = 64


#################################################################################
#                                 Input normalisation                            #
#################################################################################

def prepare_points(points: np.ndarray, n_points: int = 1024, name: str = "points") -> np.ndarray:
    """A point cloud as the encoder sees it (rule: module docstring).

    points : (P, 3) float, metres, avatar frame. Returns (min(P, n_points), 3) float32, shifted by
    ``-ORIGIN``, farthest-point subsampled when ``P > n_points``. Bad input: a one-line ValueError naming
    ``name``.
    """
    from garmage.io.inputs import MAX_POINTS, SUBSAMPLE_POINTS

    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: need (P, 3) points, got shape {p.shape}")
    if len(p) > MAX_POINTS:
        raise ValueError(f"{name}: {len(p)} points, a point cloud may have at most {MAX_POINTS}")
    try:
        p = p.astype(np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: points must be numbers, got dtype {p.dtype}") from None
    p = p[np.isfinite(p).all(1)]
    if len(p) > SUBSAMPLE_POINTS:        # uniform, seeded: the farthest-point sampling below stays fast
        p = p[np.sort(np.random.default_rng(0).choice(len(p), SUBSAMPLE_POINTS, replace=False))]
    if len(p) < MIN_POINTS:
        raise ValueError(f"{name}: {len(p)} finite points, need at least {MIN_POINTS}")
    m = float(np.abs(p).max())
    if m > MAX_COORD_M:
        raise ValueError(f"{name}: coordinates reach {m:.4g}, more than {MAX_COORD_M:g} m (points must be in metres "
                         f"in the avatar frame; millimetres? divide by 1000)")
    q = (p - ORIGIN).astype(np.float32)
    if len(q) > n_points:
        t = torch.from_numpy(q)[None]
        q = q[farthest_point_sample(t, n_points)[0].numpy()]
    return q


def read_points(path: str | os.PathLike, n_points: int = 1024) -> np.ndarray:
    """:func:`prepare_points` of a ``.ply`` / ``.obj`` / ``.xyz`` / ``.pcd`` file (its vertices; a mesh's
    vertices are its points), read with trimesh (Open3D for ``.pcd``). One-line errors naming the file."""
    from garmage.io.inputs import check_points_file

    p = Path(path)
    if not os.path.lexists(p):
        raise FileNotFoundError(f"{p}: no such point-cloud file")
    check_points_file(p)                 # a regular file within the limits; a PLY/PCD header that holds
    ext = p.suffix.lower()
    try:
        if ext == ".pcd":
            import open3d as o3d

            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                pts = np.asarray(o3d.io.read_point_cloud(str(p)).points)
            if len(pts) == 0:
                raise ValueError("Open3D read no points from its body")
        elif ext == ".xyz":
            pts = np.loadtxt(p, ndmin=2)[:, :3]
        elif ext in (".ply", ".obj"):
            import trimesh

            geo = trimesh.load(str(p), process=False)
            if isinstance(geo, trimesh.Scene):
                geo = [g for g in geo.dump()] if hasattr(geo, "dump") else list(geo.geometry.values())
                pts = np.concatenate([np.asarray(g.vertices) for g in geo]) if geo else np.zeros((0, 3))
            else:
                pts = np.asarray(geo.vertices)
        else:
            raise ValueError(f"unsupported point-cloud format {ext or '(none)'} (.ply, .obj, .xyz, .pcd)")
    except (ValueError, IndexError, KeyError, OSError, AttributeError, TypeError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{p}: not a readable point cloud ({msg})") from None
    return prepare_points(pts, n_points, name=str(p))


#################################################################################
#                                     Batch                                      #
#################################################################################

@dataclass
class PointBatch:
    """points : (B, N, 3) float32 normalised; labels : (B, N) int64 panel labels (-1 = ignore)."""

    points: Tensor
    labels: Tensor

    def __len__(self) -> int:
        return int(self.points.shape[0])


#################################################################################
#                                    Network                                     #
#################################################################################

def _fp32(x: Tensor):
    """Autocast off on ``x``'s device (the point-set distances must stay fp32)."""
    return torch.autocast(device_type=x.device.type, enabled=False)


def _mlp(dims: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.GELU()]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: FPS centres, ball-query groups, shared MLP on (local xyz / r ⊕ feature),
    max over the group's valid points."""

    def __init__(self, centres: int, radius: float, k: int, c_in: int, widths: tuple[int, ...]):
        super().__init__()
        self.centres, self.radius, self.k = centres, radius, k
        self.mlp = _mlp((3 + c_in, *widths))

    def forward(self, xyz: Tensor, feats: Tensor | None) -> tuple[Tensor, Tensor]:
        """xyz (B, N, 3), feats (B, N, C) or None -> centres (B, S, 3), features (B, S, widths[-1])."""
        S = min(self.centres, xyz.shape[1])
        with _fp32(xyz):                 # distances in fp32: a bf16 matmul misses a centre's own point
            xyz = xyz.float()
            cidx = farthest_point_sample(xyz, S)                                # (B, S)
            c = gather(xyz, cidx)                                               # (B, S, 3)
            idx, valid = ball_query(c, xyz, self.radius, self.k)                # (B, S, k)
            local = (gather(xyz, idx) - c.unsqueeze(2)) / self.radius           # (B, S, k, 3)
        x = local if feats is None else torch.cat([local, gather(feats, idx)], -1)  # (B, S, k, 3 + C)
        h = self.mlp(x)                                                         # (B, S, k, W)
        h = h.masked_fill(~valid.unsqueeze(-1), float("-inf")).amax(2)          # (B, S, W)
        return c, h


class FeaturePropagation(nn.Module):
    """Interpolate coarse features at the fine points (3-NN inverse distance), concatenate, MLP."""

    def __init__(self, c_coarse: int, c_fine: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = _mlp((c_coarse + c_fine, *widths))

    def forward(self, xyz_f: Tensor, xyz_c: Tensor, f_f: Tensor, f_c: Tensor) -> Tensor:
        with _fp32(xyz_f):
            up = interpolate(xyz_f.float(), xyz_c.float(), f_c.float(), k=3)     # (B, Nf, Cc)
        return self.mlp(torch.cat([up, f_f], -1))                               # (B, Nf, W)


@dataclass(frozen=True)
class PointEncoderConfig:
    """Constructor arguments of :class:`PointEncoder` (saved beside the weights).

    n_points : input points (FPS-subsampled). sa1_* / sa2_* : centres, radius (normalised units = metres),
    group size and MLP widths of the two set-abstraction levels. dim : token width. n_labels : classes of
    the per-point segmentation (the 16 panel labels).
    """

    n_points: int = 1024
    sa1_centres: int = 256
    sa1_radius: float = 0.1
    sa1_k: int = 24
    sa1_widths: tuple[int, ...] = (64, 64, 128)
    sa2_centres: int = 32
    sa2_radius: float = 0.35
    sa2_k: int = 32
    sa2_widths: tuple[int, ...] = (128, 128, 256)
    dim: int = 128
    n_labels: int = 16

    def __post_init__(self) -> None:
        for k in ("sa1_widths", "sa2_widths"):
            object.__setattr__(self, k, tuple(int(w) for w in getattr(self, k)))
        if not 0 < self.sa2_centres <= self.sa1_centres <= self.n_points:
            raise ValueError("PointEncoderConfig: need 0 < sa2_centres <= sa1_centres <= n_points")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PointEncoderConfig":
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"PointEncoderConfig: unknown keys {sorted(unknown)}")
        return cls(**d)


class PointEncoder(nn.Module):
    """Normalised points (B, N, 3) -> group tokens (B, sa2_centres, dim) and per-point label logits."""

    def __init__(self, config: PointEncoderConfig = PointEncoderConfig()):
        super().__init__()
        self.config = c = config
        self.sa1 = SetAbstraction(c.sa1_centres, c.sa1_radius, c.sa1_k, 0, c.sa1_widths)
        self.sa2 = SetAbstraction(c.sa2_centres, c.sa2_radius, c.sa2_k, c.sa1_widths[-1], c.sa2_widths)
        self.fp2 = FeaturePropagation(c.sa2_widths[-1], c.sa1_widths[-1], (256, 128))
        self.fp1 = FeaturePropagation(128, 3, (128, 128))
        self.seg_head = nn.Linear(128, c.n_labels)
        self.token_feat = nn.Linear(c.sa2_widths[-1], c.dim)
        self.token_pos = nn.Sequential(nn.Linear(3, c.dim), nn.GELU(), nn.Linear(c.dim, c.dim))
        self.norm = nn.LayerNorm(c.dim)

    @property
    def dim(self) -> int:
        return self.config.dim

    def features(self, xyz: Tensor) -> dict[str, Tensor]:
        """xyz (B, N, 3) -> ``tokens (B, S2, dim)``, ``centres (B, S2, 3)``, ``logits (B, N, n_labels)``."""
        c1, f1 = self.sa1(xyz, None)                                            # (B, S1, 3), (B, S1, W1)
        c2, f2 = self.sa2(c1, f1)                                               # (B, S2, 3), (B, S2, W2)
        tokens = self.norm(self.token_feat(f2) + self.token_pos(c2))            # (B, S2, dim)
        u1 = self.fp2(c1, c2, f1, f2)                                           # (B, S1, 128)
        u0 = self.fp1(xyz, c1, xyz, u1)                                         # (B, N, 128)
        return {"tokens": tokens, "centres": c2, "logits": self.seg_head(u0)}   # (B, N, n_labels)

    def forward(self, xyz: Tensor) -> Tensor:
        """xyz (B, N, 3) normalised -> condition tokens (B, sa2_centres, dim) (set abstraction only)."""
        c1, f1 = self.sa1(xyz, None)                                            # (B, S1, 3), (B, S1, W1)
        c2, f2 = self.sa2(c1, f1)                                               # (B, S2, 3), (B, S2, W2)
        return self.norm(self.token_feat(f2) + self.token_pos(c2))              # (B, S2, dim)

    @torch.no_grad()
    def encode(self, points: np.ndarray | list[np.ndarray]) -> np.ndarray:
        """Prepared clouds (one (N, 3) or a list / (B, N, 3) of equal N) -> tokens (B, S2, dim) float32."""
        was = self.training
        self.eval()
        arr = [np.asarray(points, np.float32)] if np.ndim(points) == 2 else [np.asarray(p, np.float32) for p in points]
        dev = next(self.parameters()).device
        out = [self(torch.from_numpy(p)[None].to(dev)).float().cpu().numpy()[0] for p in arr]
        self.train(was)
        return np.stack(out) if out else np.zeros((0, self.config.sa2_centres, self.dim), np.float32)

    @torch.no_grad()
    def segment(self, points: np.ndarray) -> np.ndarray:
        """Prepared (N, 3) -> (N,) int64 predicted labels."""
        was = self.training
        self.eval()
        dev = next(self.parameters()).device
        lab = self.features(torch.from_numpy(np.asarray(points, np.float32))[None].to(dev))["logits"][0].argmax(-1)
        self.train(was)
        return lab.cpu().numpy()


#################################################################################
#                                  Loss, mIoU                                    #
#################################################################################

class SegLoss:
    """``loss_fn(model, PointBatch)``: per-point cross-entropy (label -1 ignored), optionally class-weighted
    (``weight (n_labels,)``, e.g. inverse square-root frequency so that small panels — cuffs, collars —
    count); also ``accuracy``."""

    def __init__(self, weight: Tensor | None = None):
        self.weight = weight

    def __call__(self, model: nn.Module, batch: PointBatch) -> dict[str, Tensor]:
        core = getattr(model, "module", model)
        logits = core.features(batch.points)["logits"]                          # (B, N, L)
        w = None if self.weight is None else self.weight.to(logits.device)
        loss = F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), batch.labels.reshape(-1),
                               weight=w, ignore_index=-1)
        with torch.no_grad():
            ok = batch.labels >= 0
            acc = (logits.argmax(-1) == batch.labels)[ok].float().mean()
        return {"loss": loss, "accuracy": acc}


def confusion(pred: np.ndarray, truth: np.ndarray, n: int) -> np.ndarray:
    """(n, n) int64 confusion counts, rows = truth."""
    t, p = np.asarray(truth).ravel(), np.asarray(pred).ravel()
    k = (t >= 0) & (t < n)
    return np.bincount(t[k] * n + p[k], minlength=n * n).reshape(n, n)


def miou(conf: np.ndarray) -> tuple[float, np.ndarray]:
    """Mean IoU over the classes present in the truth, and the per-class IoU ((n,), nan where absent)."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - tp
    present = conf.sum(1) > 0
    iou = np.where(present, tp / np.maximum(union, 1), np.nan)
    return float(np.nanmean(iou)) if present.any() else float("nan"), iou


def load_point_encoder(weights_dir: str | os.PathLike) -> PointEncoder:
    """A trained :class:`PointEncoder` from its folder (``model.pt`` + ``config.json``), in eval mode."""
    import json

    from models.train import load_weights

    d = Path(weights_dir)
    if not (d / "model.pt").is_file() or not (d / "config.json").is_file():
        raise FileNotFoundError(f"{d / 'model.pt'}: missing (not a trained point encoder folder)")
    conf = json.loads((d / "config.json").read_text())["model"]
    return load_weights(PointEncoder(PointEncoderConfig.from_dict(conf)), d).eval()
