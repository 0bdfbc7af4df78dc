"""Rasterization of a garment into its Garmage (paper §4.1), with the release's sparse pooling.

Frames and pixel conventions: :mod:`garmage.frames`; the container: :mod:`garmage.garmage_image`.

**Rasterization and sparse pooling.** Each panel is rasterized at ``R * ss`` (default 256 * 4 = 1024) by a
compiled (numba) scanline rasterizer into a triangle-id buffer: a high-resolution pixel belongs to a
triangle when its centre has all barycentric weights ``>= -1e-9`` (pixels on shared edges go to either
triangle, with the same value, so there are no cracks); its value is the barycentric mix of the vertices'
normalised positions, evaluated on demand where pooling reads it. It is
then pooled to ``R`` by *sparse pooling* (as the authors' release): high-resolution boundary pixels are
the occupied ones minus the 3x3 (square) binary erosion of occupancy (the image border counts as empty);
an ``ss x ss`` block that contains boundary pixels takes the mean xyz of those boundary pixels only (so a
boundary pixel's xyz lies on the panel's outline, not pulled inward nor towards zero); any other block is
uniform (all occupied or all empty) and takes the value at its centre — the low-resolution pixel centre —
from the triangle of the central sub-pixel that contains it (the release's "nearest"; if none of the
central sub-pixels' triangles contains the centre, the mean of the central sub-pixels).

**Alpha.** ``alpha="coverage"`` (default): alpha is the block's occupied fraction (k / ss^2): 1 inside, in
(0, 1) on the outline, 0 outside. ``alpha > 0`` is the release's occupancy (every block touched by the
panel, which keeps thin features such as dart tips), ``sum(alpha) * w * h / R^2`` is the panel's area to
1/ss^2 of a pixel, and ``alpha >= 0.5`` is an unbiased mask. ``alpha="binary"`` stores ``alpha > 0`` as
1.0 exactly as the release (its area is biased outwards by about half a pixel times the perimeter, 0.5 to
1.5 % at 256^2). Empty pixels hold ``(0, 0, 0, 0)``.


Degenerate input
----------------
Degenerate input
----------------
Triangles with zero 2D area are skipped. A panel flat along a 3D axis gets ``s = MIN_HALF_EXTENT`` there
(normalised coordinate 0, decoded exactly). A panel tiny in 2D (a 2 mm strap) still fills its image
because of the per-axis normalisation. Nothing produces NaN: every division is floored.

Threads
-------
Every scratch buffer (the ``(R ss)^2`` triangle-id buffer, the barycentric coefficients, the output) is
allocated per call and the compiled kernels release the GIL, so any number of threads (Prefect's thread
runner, Dask workers) may rasterize at once and get the same bytes as one thread.
"""

from __future__ import annotations

import time

import numpy as np

from garmage.frames import PanelFrame, panel_frame
from garmage.garmage_image import Garmage
from garmage.garment import LABEL_INDEX, Garment
from garmage.raster_kernels import dense_kernel, pool_kernel, raster_kernel
from garmage.stitch_codec import encode_stitches

ALPHA_MODES = ("coverage", "binary")

__all__ = ["ALPHA_MODES", "rasterize_panel_image", "rasterize_garment"]


def _id_buffer(size: int, n_faces: int) -> np.ndarray:
    """A fresh ``(size, size)`` triangle-id buffer filled with -1 (empty): ``int16`` ids when the panel has
    fewer than 32767 triangles (half the memory traffic), else ``int32``."""
    return np.full((size, size), -1, np.int16 if n_faces < 32767 else np.int32)


def rasterize_panel_image(uv: np.ndarray, xyz: np.ndarray, faces: np.ndarray, frame: PanelFrame, *,
                          resolution: int = 256, supersample: int = 4, alpha: str = "coverage",
                          timings: dict[str, float] | None = None) -> np.ndarray:
    """Rasterize one panel into its geometry image.

    Parameters
    ----------
    uv : (n, 2) float
        Pattern positions (metres).
    xyz : (n, 3) float
        3D positions (metres).
    faces : (f, 3) int
    frame : PanelFrame
    resolution : int
        Output ``R``.
    supersample : int
        ``ss``: rasterize at ``R * ss`` then sparse-pool (``1`` = no pooling: pixel-centre sampling).
    alpha : {"coverage", "binary"}
    timings : dict, optional
        Accumulates seconds under ``"raster"`` and ``"pooling"``.

    Returns
    -------
    (R, R, 4) float32
    """
    if alpha not in ALPHA_MODES:
        raise ValueError(f"alpha must be one of {ALPHA_MODES}, got {alpha!r}")
    ss = int(supersample)
    if ss < 1 or resolution < 1:
        raise ValueError(f"resolution and supersample must be >= 1, got {resolution}, {supersample}")
    hi = int(resolution) * ss
    t0 = time.perf_counter()
    q = np.ascontiguousarray(frame.pixel_coords(uv) * hi)
    val = np.ascontiguousarray(frame.normalise_xyz(xyz))
    faces = np.ascontiguousarray(faces, np.int64)
    ids = _id_buffer(hi, len(faces))
    coef = np.empty((len(faces), 6), np.float64)
    raster_kernel(q, faces, coef, ids)
    t1 = time.perf_counter()
    out = np.empty((resolution, resolution, 4), np.float32)
    if ss == 1:
        dense_kernel(ids, coef, val, faces, out)
    else:
        pool_kernel(ids, coef, val, faces, ss, alpha == "binary", out)
    t2 = time.perf_counter()
    if timings is not None:
        timings["raster"] = timings.get("raster", 0.0) + (t1 - t0)
        timings["pooling"] = timings.get("pooling", 0.0) + (t2 - t1)
    return out


def rasterize_garment(g: Garment, *, resolution: int = 256, supersample: int = 4, alpha: str = "coverage",
                      timings: dict[str, float] | None = None) -> Garmage:
    """Rasterize every panel of ``g`` and encode its stitches; see the module docstring for conventions.

    Returns
    -------
    Garmage
    """
    n = len(g.panels)
    frames = [panel_frame(p.uv, p.xyz, p.warp) for p in g.panels]
    images = np.empty((n, resolution, resolution, 4), np.float32)
    for i, (p, fr) in enumerate(zip(g.panels, frames)):
        images[i] = rasterize_panel_image(p.uv, p.xyz, p.faces, fr, resolution=resolution,
                                          supersample=supersample, alpha=alpha, timings=timings)
    dims = np.stack([f.dims for f in frames]) if n else np.zeros((0, 2))
    bbox = np.stack([f.bbox for f in frames]) if n else np.zeros((0, 6))
    garmage = Garmage(
        id=g.id, dims=dims, bbox=bbox, images=images,
        labels=np.array([LABEL_INDEX[p.label] for p in g.panels], np.int64),
        stitches=np.zeros((0, 2, 2), np.float32),
        uv_center=np.stack([f.center for f in frames]), warp_angle=np.array([f.angle for f in frames]),
        panel_ids=tuple(p.id for p in g.panels), caption=g.meta.caption, category=g.meta.category,
    )
    st = encode_stitches(g, garmage)
    return Garmage(**{**garmage.__dict__, "stitches": st})
