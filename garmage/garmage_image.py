"""The Garmage container (paper §4.1): per-panel geometry images, their boxes and sizes; save, load, summary.

A garment of ``N`` panels becomes ``N`` triples ``(D_i, B_i, I_i)``:

* ``dims`` ``D = (h, w)`` — the panel's 2D size in metres, ``h`` along the warp (``+v`` after rotation),
  ``w`` along the weft (``+u``);
* ``bbox`` ``B = (o, s)`` — the axis-aligned 3D bounding box of the cloth piece: centre ``o`` and per-axis
  half-extents ``s`` (metres), floored at :data:`~garmage.frames.MIN_HALF_EXTENT`;
* ``images`` ``I`` — ``(R, R, 4)`` float32: channels 0..2 are the piece's positions normalised by ``B``,
  ``(x - o) / s`` in ``[-1, 1]``; channel 3 is the occupancy ``alpha`` in ``[0, 1]``.

The rest of the Garmage code, one module per concern:

* :mod:`garmage.frames` — panel frames: warp rotation, 2D/3D normalisation, pixel coordinates;
* :mod:`garmage.rasterize` (kernels in :mod:`garmage.raster_kernels`) — garment -> Garmage, sparse pooling;
* :mod:`garmage.stitch_codec` — stitches <-> the panel–pixel domain;
* :mod:`garmage.decode` — Garmage -> points, grid meshes, 2D pattern positions;
* :mod:`garmage.metrics` — Chamfer distance, surface sampling, the rasterize -> decode round trip.

Alpha and the inside threshold (one owner: :data:`INSIDE`, :func:`inside`)
-------------------------------------------------------------------------
A pixel is *inside* a panel at threshold ``t`` when ``alpha > 0 and alpha >= t`` (:func:`inside`).

* Ground-truth Garmages from the rasterizer have coverage alpha (``k / ss^2``: 1 inside, fractional on the
  outline, exactly 0 outside). There ``t = TOUCHED = 0`` (``alpha > 0``: every pixel the panel touches,
  the authors' release's occupancy, which keeps thin features such as dart tips) and ``t = INSIDE = 0.5``
  (an unbiased mask) differ only on outline pixels.
* Generated Garmages (a decoder's output: the VAE's sigmoid alpha, a diffusion sample) have *soft* alpha
  that is nowhere exactly 0, so ``alpha > 0`` selects the whole square. Anything applied to model outputs
  passes ``t = INSIDE``.

Every decoder (:mod:`garmage.decode`, :mod:`garmage.stitch_codec`, boundary extraction, previews) takes
``threshold=`` explicitly, without a default, so each call site says which kind of Garmage it reads.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from garmage.frames import MIN_DIM, MIN_HALF_EXTENT, PanelFrame, frame_of, panel_frame, warp_rotation
from garmage.garment import LABELS
from garmage.io.atomic import atomic_path

#: Inside threshold for soft (generated) alpha: a pixel belongs to the panel when ``alpha >= INSIDE``.
INSIDE = 0.5
#: Threshold of the release's occupancy on ground-truth coverage alpha: every pixel the panel touches.
TOUCHED = 0.0


def inside(alpha: np.ndarray, threshold: float) -> np.ndarray:
    """The inside mask ``alpha > 0 and alpha >= threshold`` (same shape, bool).

    Parameters
    ----------
    alpha : (...) float array (numpy; a torch tensor works too)
    threshold : float
        :data:`INSIDE` (0.5) for generated, soft alpha; :data:`TOUCHED` (0) for ground-truth coverage alpha
        when every touched pixel counts. Must be in ``[0, 1]``.
    """
    t = float(threshold)
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"inside: threshold must be in [0, 1], got {threshold!r}")
    return (alpha > 0) & (alpha >= t)


# ----------------------------------------------------------------------------------------------------------
# The Garmage container
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Garmage:
    """A rasterized garment.

    Parameters
    ----------
    id : str
    dims : (N, 2) float64
        ``(h, w)`` metres along warp / weft.
    bbox : (N, 6) float64
        ``(o_x, o_y, o_z, s_x, s_y, s_z)``: 3D bbox centre and floored half-extents, metres.
    images : (N, R, R, 4) float32
        Normalised xyz and alpha.
    labels : (N,) int64
        Panel classes as indices into :data:`garmage.garment.LABELS`.
    stitches : (M, 2, 2) float32
        Stitches in the panel–pixel domain (see the module docstring).
    uv_center : (N, 2) float64
        2D bbox centre of the warp-rotated panel (metres).
    warp_angle : (N,) float64
        Rotation (radians, counter-clockwise) applied to ``uv`` so that warp is ``+v``.
    panel_ids : tuple of str
    caption, category : str
    """

    id: str
    dims: np.ndarray
    bbox: np.ndarray
    images: np.ndarray
    labels: np.ndarray
    stitches: np.ndarray
    uv_center: np.ndarray
    warp_angle: np.ndarray
    panel_ids: tuple[str, ...] = ()
    caption: str = ""
    category: str = "unknown"

    @property
    def n_panels(self) -> int:
        return int(self.images.shape[0])

    @property
    def resolution(self) -> int:
        return int(self.images.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-garment export's arrays (what ``<id>.npz`` holds, see :func:`save_garmage`)."""
        meta = {"id": self.id, "panel_ids": list(self.panel_ids), "caption": self.caption,
                "category": self.category, "label_names": list(LABELS)}
        return {
            "dims": np.asarray(self.dims, np.float64),
            "bbox": np.asarray(self.bbox, np.float64),
            "images": np.asarray(self.images, np.float32),
            "labels": np.asarray(self.labels, np.int64),
            "stitches": np.asarray(self.stitches, np.float32).reshape(-1, 2, 2),
            "uv_center": np.asarray(self.uv_center, np.float64),
            "warp_angle": np.asarray(self.warp_angle, np.float64),
            "meta": np.array(json.dumps(meta, sort_keys=True)),
        }

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> "Garmage":
        meta = json.loads(str(d["meta"])) if "meta" in d else {}
        n = int(np.asarray(d["images"]).shape[0])
        return cls(
            id=meta.get("id", ""),
            dims=np.asarray(d["dims"], np.float64),
            bbox=np.asarray(d["bbox"], np.float64),
            images=np.asarray(d["images"], np.float32),
            labels=np.asarray(d["labels"], np.int64) if "labels" in d else np.full(n, LABELS.index("unknown"), np.int64),
            stitches=np.asarray(d.get("stitches", np.zeros((0, 2, 2))), np.float32).reshape(-1, 2, 2),
            uv_center=np.asarray(d.get("uv_center", np.zeros((n, 2))), np.float64),
            warp_angle=np.asarray(d.get("warp_angle", np.zeros(n)), np.float64),
            panel_ids=tuple(meta.get("panel_ids", [f"panel_{i}" for i in range(n)])),
            caption=meta.get("caption", ""),
            category=meta.get("category", "unknown"),
        )



def panel_areas(g: Garmage, *, threshold: float | None = None) -> np.ndarray:
    """``(N,)`` 2D areas (m^2) from the images.

    ``threshold=None``: ``sum(alpha)`` pixels (the coverage area, exact to ``1 / ss^2`` of a pixel on
    ground truth); else the count of :func:`inside` pixels at that threshold.
    """
    a = g.images[..., 3].astype(np.float64)
    occ = a.sum(axis=(1, 2)) if threshold is None else inside(a, threshold).sum(axis=(1, 2))
    R = g.resolution
    return occ * g.dims[:, 0] * g.dims[:, 1] / (R * R)


# ----------------------------------------------------------------------------------------------------------
# Per-garment export
# ----------------------------------------------------------------------------------------------------------


def save_garmage(path: str | os.PathLike, garmage: Garmage, extra: dict[str, np.ndarray] | None = None,
                 compress: bool = True) -> Path:
    """Write ``<id>.npz`` atomically (temp file, then rename).

    Arrays: ``dims (N, 2) float64``, ``bbox (N, 6) float64`` (centre, half-extent), ``images (N, R, R, 4)
    float32``, ``labels (N,) int64`` (indices into ``LABELS``), ``stitches (M, 2, 2) float32`` (panel–pixel
    domain), ``uv_center (N, 2)``, ``warp_angle (N,)``, ``meta`` (0-d unicode: JSON with id, panel_ids,
    caption, category, label_names), plus any ``extra`` arrays. Loadable with ``np.load`` (no pickle).
    """
    path = Path(path)
    arrays = {**garmage.arrays(), **(extra or {})}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            (np.savez_compressed if compress else np.savez)(f, **arrays)
    return path


def load_garmage(path: str | os.PathLike) -> Garmage:
    """Read a file written by :func:`save_garmage`, checked by :func:`garmage.io.garmage_npz.read_garmage_arrays`
    (keys, dtypes, agreeing shapes, limits on N and R, finite values: one-line ValueError naming the file)."""
    from garmage.io.garmage_npz import read_garmage_arrays

    return Garmage.from_arrays(read_garmage_arrays(path))


def summarize_garmage(g: Garmage, *, threshold: float = TOUCHED) -> dict[str, Any]:
    """A JSON-able summary of a Garmage: counts, per-panel sizes, occupancy, value ranges, checks.

    ``occupied_px`` counts the :func:`inside` pixels at ``threshold`` (default :data:`TOUCHED`, for the
    rasterizer's ground truth; pass :data:`INSIDE` for a generated Garmage).
    """
    a = g.images[..., 3]
    xyz = g.images[..., :3]
    occ = inside(a, threshold).sum(axis=(1, 2))
    R = g.resolution
    finite = bool(np.isfinite(g.images).all() and np.isfinite(g.dims).all() and np.isfinite(g.bbox).all())
    areas = panel_areas(g)
    panels = [
        {"id": pid, "label": LABELS[int(lab)] if 0 <= int(lab) < len(LABELS) else str(int(lab)),
         "dims_m": [round(float(x), 5) for x in g.dims[i]],
         "bbox_center_m": [round(float(x), 5) for x in g.bbox[i, :3]],
         "bbox_half_extent_m": [round(float(x), 5) for x in g.bbox[i, 3:]],
         "occupied_px": int(occ[i]), "area_m2": round(float(areas[i]), 6)}
        for i, (pid, lab) in enumerate(zip(g.panel_ids, g.labels))
    ]
    return {
        "id": g.id, "caption": g.caption, "category": g.category,
        "panels": g.n_panels, "resolution": R, "stitches": int(len(g.stitches)),
        "finite": finite, "inside_threshold": float(threshold),
        "xyz_range": [float(xyz.min()) if xyz.size else 0.0, float(xyz.max()) if xyz.size else 0.0],
        "alpha_range": [float(a.min()) if a.size else 0.0, float(a.max()) if a.size else 0.0],
        "occupancy_mean": float(occ.mean() / (R * R)) if g.n_panels else 0.0,
        "area_total_m2": float(areas.sum()),
        "panel_list": panels,
    }


def summarize_garmage_file(path: str | os.PathLike) -> dict[str, Any]:
    """Summarise a ``<id>.npz`` (see :func:`save_garmage`) as a JSON-able dict (for ``garmage inspect``)."""
    from garmage.io.garmage_npz import read_garmage_arrays

    path = Path(path)
    arrays = read_garmage_arrays(path)
    g = Garmage.from_arrays(arrays)
    shapes = {k: [list(a.shape), str(a.dtype)] for k, a in arrays.items()}
    out = summarize_garmage(g)
    out.update(file=str(path), bytes=path.stat().st_size, arrays=shapes)
    return out



__all__ = [
    "Garmage", "INSIDE", "TOUCHED", "inside", "panel_areas", "save_garmage", "load_garmage", "summarize_garmage",
    "summarize_garmage_file",
    # re-exported from garmage.frames
    "PanelFrame", "MIN_HALF_EXTENT", "MIN_DIM", "warp_rotation", "panel_frame", "frame_of",
]
