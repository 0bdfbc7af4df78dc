"""The Garmage: per-panel geometry images (paper §4.1), their decoding, and stitches in the panel–pixel domain.

A garment of ``N`` panels becomes ``N`` triples ``(D_i, B_i, I_i)``:

* ``dims`` ``D = (h, w)`` — the panel's 2D size in metres, ``h`` along the warp (``+v`` after rotation),
  ``w`` along the weft (``+u``);
* ``bbox`` ``B = (o, s)`` — the axis-aligned 3D bounding box of the cloth piece: centre ``o`` and per-axis
  half-extents ``s`` (metres), each half-extent floored at :data:`MIN_HALF_EXTENT` so that panels that are
  flat along an axis (GarmentCode's rigidly placed panels have ``s_z = 0``) still divide safely;
* ``images`` ``I`` — ``(R, R, 4)`` float32: channels 0..2 are the piece's positions normalised by ``B``,
  ``(x - o) / s`` in ``[-1, 1]``, interpolated barycentrically inside each triangle; channel 3 is the
  occupancy ``alpha``.

Conventions (exact)
-------------------
**2D normalisation.** The panel's ``uv`` is first rotated about the origin by :func:`warp_rotation` so
that its warp direction becomes ``+v``; ``D`` is the extent of the rotated panel, ``c2`` its 2D bbox centre.
The normalised 2D coordinate is ``p = ((u' - c2_u) / (w / 2), (v' - c2_v) / (h / 2))`` in ``[-1, 1]^2`` —
*per axis*, as the paper: every panel fills its image whatever its aspect ratio, and ``D`` recovers the
metric size (one pixel is ``w / R`` by ``h / R`` metres). This keeps a 2 cm strap or a 30 cm x 1 m trouser
leg as many pixels wide as a square bodice. ``D`` is floored at :data:`MIN_DIM` (1 µm) before division.
``c2`` and the rotation angle are kept (``uv_center``, ``warp_angle``) so the original pattern layout can
be recovered exactly.

**Pixels.** Image row ``r`` and column ``c`` (``images[i, r, c]``) cover ``p_u in [-1 + 2c/R, -1 + 2(c+1)/R)``
and ``p_v in (1 - 2(r+1)/R, 1 - 2r/R]``: column grows with ``u`` (weft), row 0 is the top (``v = +1``), so a
panel image shows the panel upright (warp pointing up). The pixel centre is ``p = (-1 + (2c+1)/R,
1 - (2r+1)/R)``. The *normalised pixel coordinate* of a 2D point is ``q = ((p_u + 1)/2, (1 - p_v)/2) =
(col, row) / R`` in ``[0, 1]^2`` (continuous; pixel ``(r, c) = floor(q_row R), floor(q_col R)``).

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

**Decoding.** A pixel decodes to ``xyz * s + o`` (world metres) and to the 2D point ``p * D[::-1] / 2``
(the panel frame: metres, warp = +v, centred) or, with ``uv_center``/``warp_angle``, back to the original
pattern frame. :func:`decode_panels` returns per-panel points and a grid mesh of the occupied pixels.

**Stitches in the panel–pixel domain** (paper §5.1): a vertex stitch ``((i, a), (j, b))`` becomes
``s_k = (i + q_a, j + q_b)``, shape ``(M, 2, 2)``: end ``e`` is the 2-vector ``panel + q`` where ``q`` is the
end vertex's normalised pixel coordinate ``(col/R, row/R)`` clamped to ``[0, 1 - 2^-16]`` so the integer
part is the panel index. Decoding: ``panel = floor(s[..., 0])``, ``q = s - panel``; the pixel is
``floor(q * R)`` and the vertex is the nearest (boundary) vertex of that panel in pixel space.

Degenerate input
----------------
Triangles with zero 2D area are skipped. A panel flat along a 3D axis gets ``s = MIN_HALF_EXTENT`` there
(normalised coordinate 0, decoded exactly). A panel tiny in 2D (a 2 mm strap) still fills its image
because of the per-axis normalisation. Nothing produces NaN: every division is floored.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numba import njit

from garmage.garment import LABEL_INDEX, LABELS, Garment
from garmage.io.atomic import atomic_path

#: Half-extent floor (m) for panels flat along a 3D axis.
MIN_HALF_EXTENT = 1e-3
#: 2D size floor (m).
MIN_DIM = 1e-6
#: Stitch-encoding clamp: normalised pixel coordinates live in [0, 1 - STITCH_EPS].
STITCH_EPS = 2.0 ** -16
ALPHA_MODES = ("coverage", "binary")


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
            labels=np.asarray(d["labels"], np.int64),
            stitches=np.asarray(d["stitches"], np.float32).reshape(-1, 2, 2),
            uv_center=np.asarray(d.get("uv_center", np.zeros((n, 2))), np.float64),
            warp_angle=np.asarray(d.get("warp_angle", np.zeros(n)), np.float64),
            panel_ids=tuple(meta.get("panel_ids", [f"panel_{i}" for i in range(n)])),
            caption=meta.get("caption", ""),
            category=meta.get("category", "unknown"),
        )


# ----------------------------------------------------------------------------------------------------------
# Per-panel frames
# ----------------------------------------------------------------------------------------------------------


def warp_rotation(warp: np.ndarray) -> float:
    """Angle (radians, counter-clockwise) that turns the unit vector ``warp (2,)`` into ``+v = (0, 1)``."""
    w = np.asarray(warp, np.float64)
    return float(np.pi / 2 - np.arctan2(w[1], w[0]))


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class PanelFrame:
    """How one panel maps to its image: 2D rotation/normalisation and 3D bbox.

    ``angle`` (rad), ``center (2,)`` and ``dims (2,) = (h, w)`` define the 2D map, ``bbox (6,)`` the 3D one.
    """

    angle: float
    center: np.ndarray
    dims: np.ndarray
    bbox: np.ndarray

    def normalise_uv(self, uv: np.ndarray) -> np.ndarray:
        """``uv (n, 2)`` metres, pattern frame -> ``(n, 2)`` normalised ``p`` in ``[-1, 1]^2``."""
        r = np.asarray(uv, np.float64) @ _rot(self.angle).T - self.center
        return r / (np.maximum(self.dims[::-1], MIN_DIM) / 2.0)

    def pixel_coords(self, uv: np.ndarray) -> np.ndarray:
        """``uv (n, 2)`` metres -> ``(n, 2)`` normalised pixel coordinates ``q = (col, row) / R`` in ``[0, 1]``."""
        p = self.normalise_uv(uv)
        return np.c_[(p[:, 0] + 1.0) / 2.0, (1.0 - p[:, 1]) / 2.0]

    def normalise_xyz(self, xyz: np.ndarray) -> np.ndarray:
        """``xyz (n, 3)`` metres -> ``(x - o) / s``."""
        return (np.asarray(xyz, np.float64) - self.bbox[:3]) / self.bbox[3:]


def panel_frame(uv: np.ndarray, xyz: np.ndarray, warp: np.ndarray) -> PanelFrame:
    """The :class:`PanelFrame` of a panel (``uv (n, 2)``, ``xyz (n, 3)``, unit ``warp (2,)``)."""
    angle = warp_rotation(warp)
    r = np.asarray(uv, np.float64) @ _rot(angle).T
    lo, hi = r.min(0), r.max(0)
    center = (lo + hi) / 2.0
    w, h = np.maximum(hi - lo, MIN_DIM)
    lo3, hi3 = np.asarray(xyz).min(0), np.asarray(xyz).max(0)
    o = (lo3 + hi3) / 2.0
    s = np.maximum((hi3 - lo3) / 2.0, MIN_HALF_EXTENT)
    return PanelFrame(angle, center, np.array([h, w]), np.r_[o, s])


def frame_of(g: Garmage, i: int) -> PanelFrame:
    """The :class:`PanelFrame` stored in a Garmage for panel ``i``."""
    return PanelFrame(float(g.warp_angle[i]), np.asarray(g.uv_center[i]), np.asarray(g.dims[i]),
                      np.asarray(g.bbox[i]))


# ----------------------------------------------------------------------------------------------------------
# Compiled kernels
# ----------------------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _raster_kernel(pix, faces, coef, ids):  # pragma: no cover - compiled
    """Scanline-rasterize triangle ids into ``ids (H, W) int16/int32`` (-1 = empty).

    ``pix (n, 2)`` = (x = col, y = row) in high-resolution pixel units. Writes ``coef (f, 6)``: the affine
    barycentric weights ``w0 = c0 x + c1 y + c2``, ``w1 = c3 x + c4 y + c5`` of each triangle (zero rows for
    degenerate triangles). A pixel belongs to a triangle when at its centre all three weights are >= -1e-9.
    """
    H = ids.shape[0]
    W = ids.shape[1]
    eps = 1e-9
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        x0 = pix[a, 0]
        y0 = pix[a, 1]
        x1 = pix[b, 0]
        y1 = pix[b, 1]
        x2 = pix[c, 0]
        y2 = pix[c, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-14:
            for k in range(6):
                coef[f, k] = 0.0
            continue
        inv = 1.0 / area
        A0 = (y1 - y2) * inv
        B0 = (x2 - x1) * inv
        C0 = (x1 * y2 - x2 * y1) * inv
        A1 = (y2 - y0) * inv
        B1 = (x0 - x2) * inv
        C1 = (x2 * y0 - x0 * y2) * inv
        A2 = -A0 - A1
        B2 = -B0 - B1
        C2 = 1.0 - C0 - C1
        coef[f, 0] = A0
        coef[f, 1] = B0
        coef[f, 2] = C0
        coef[f, 3] = A1
        coef[f, 4] = B1
        coef[f, 5] = C1
        xmin = min(x0, min(x1, x2))
        xmax = max(x0, max(x1, x2))
        # scanline: sort the vertices by y (t: top, m: middle, b: bottom), walk the long edge t-b and the
        # two short edges t-m, m-b; a pixel is inside when its centre lies in [x_left, x_right] (+- tol)
        tx, ty, mx, my, bx, by = x0, y0, x1, y1, x2, y2
        if my < ty:
            tx, ty, mx, my = mx, my, tx, ty
        if by < my:
            mx, my, bx, by = bx, by, mx, my
            if my < ty:
                tx, ty, mx, my = mx, my, tx, ty
        tol = 1e-7
        r0 = max(0, int(np.ceil(ty - 0.5 - tol)))
        r1 = min(H - 1, int(np.floor(by - 0.5 + tol)))
        if r0 > r1 or xmax < 0.5 - tol or xmin > W - 0.5 + tol:
            continue
        s_long = (bx - tx) / (by - ty) if by > ty else 0.0
        s_top = (mx - tx) / (my - ty) if my > ty else 0.0
        s_bot = (bx - mx) / (by - my) if by > my else 0.0
        for r in range(r0, r1 + 1):
            py = r + 0.5
            xa = tx + (py - ty) * s_long
            if py < my:
                xb = tx + (py - ty) * s_top
            else:
                xb = mx + (py - my) * s_bot
            lo = min(max(min(xa, xb), xmin), xmax)
            hi = min(max(max(xa, xb), xmin), xmax)
            if by - ty <= 0.0:  # horizontal sliver (zero height): the whole x range
                lo = xmin
                hi = xmax
            cl = max(0, int(np.ceil(lo - 0.5 - tol)))
            cr = min(W - 1, int(np.floor(hi - 0.5 + tol)))
            if cl <= cr:
                ids[r, cl : cr + 1] = f  # slice fill: much faster than a scalar loop in numba


@njit(cache=True, nogil=True, inline="always")
def _edge(A, B, C, eps):  # pragma: no cover - compiled
    if abs(A) < 1e-15:
        return 0, 0.0, 0.0
    inv = 1.0 / A
    return (1 if A > 0 else -1), (-eps - C) * inv, -B * inv


@njit(cache=True, nogil=True, inline="always")
def _value(ids, coef, val, faces, r, c):  # pragma: no cover - compiled
    f = ids[r, c]
    px = c + 0.5
    py = r + 0.5
    w0 = min(max(coef[f, 0] * px + coef[f, 1] * py + coef[f, 2], 0.0), 1.0)
    w1 = min(max(coef[f, 3] * px + coef[f, 4] * py + coef[f, 5], 0.0), 1.0)
    w2 = max(1.0 - w0 - w1, 0.0)
    a = faces[f, 0]
    b = faces[f, 1]
    d = faces[f, 2]
    return (w0 * val[a, 0] + w1 * val[b, 0] + w2 * val[d, 0],
            w0 * val[a, 1] + w1 * val[b, 1] + w2 * val[d, 1],
            w0 * val[a, 2] + w1 * val[b, 2] + w2 * val[d, 2])


@njit(cache=True, nogil=True)
def _is_boundary(ids, r, c):  # pragma: no cover - compiled
    H = ids.shape[0]
    W = ids.shape[1]
    if r == 0 or c == 0 or r == H - 1 or c == W - 1:
        return True
    for dr in range(-1, 2):
        for dc in range(-1, 2):
            if ids[r + dr, c + dc] < 0:
                return True
    return False


@njit(cache=True, nogil=True)
def _pool_kernel(ids, coef, val, faces, ss, binary, out):  # pragma: no cover - compiled
    """Sparse pooling of the triangle-id buffer ``ids (H, W)`` into ``out (H/ss, W/ss, 4)``.

    High-resolution values are evaluated on demand (barycentric mix of ``val (n, 3)``) only where pooling
    reads them: boundary pixels of mixed blocks and the central sub-pixels of uniform ones.
    """
    H = ids.shape[0]
    W = ids.shape[1]
    R = H // ss
    Q = W // ss
    full = ss * ss
    m0 = (ss - 1) // 2
    m1 = ss // 2
    ncen = (m1 - m0 + 1) * (m1 - m0 + 1)
    counts = np.zeros((R + 2, Q + 2), np.int32)  # padded by one empty block on every side
    for bi in range(R):
        for dr in range(ss):
            r = bi * ss + dr
            for bj in range(Q):
                k = 0
                for dc in range(ss):
                    if ids[r, bj * ss + dc] >= 0:
                        k += 1
                counts[bi + 1, bj + 1] += k
    for bi in range(R):
        for bj in range(Q):
            r0 = bi * ss
            c0 = bj * ss
            cnt = counts[bi + 1, bj + 1]
            if cnt == 0:
                out[bi, bj, 0] = 0.0
                out[bi, bj, 1] = 0.0
                out[bi, bj, 2] = 0.0
                out[bi, bj, 3] = 0.0
                continue
            interior = False
            if cnt == full:
                interior = True
                for di in range(3):
                    for dj in range(3):
                        if counts[bi + di, bj + dj] != full:
                            interior = False
            if cnt == full and not interior and r0 > 0 and c0 > 0 and r0 + ss < H and c0 + ss < W:
                interior = True
                for dc in range(-1, ss + 1):
                    if ids[r0 - 1, c0 + dc] < 0 or ids[r0 + ss, c0 + dc] < 0:
                        interior = False
                        break
                if interior:
                    for dr in range(ss):
                        if ids[r0 + dr, c0 - 1] < 0 or ids[r0 + dr, c0 + ss] < 0:
                            interior = False
                            break
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            nb = 0
            if not interior:
                for dr in range(ss):
                    for dc in range(ss):
                        r = r0 + dr
                        c = c0 + dc
                        if ids[r, c] >= 0 and _is_boundary(ids, r, c):
                            nb += 1
                            v0, v1, v2 = _value(ids, coef, val, faces, r, c)
                            s0 += v0
                            s1 += v1
                            s2 += v2
            if nb == 0:
                # uniform block: the value at the block centre, from the central sub-pixel triangle that
                # contains it (mean of the central sub-pixels if none does)
                px = c0 + 0.5 * ss
                py = r0 + 0.5 * ss
                found = False
                last = -1
                for kk in range(ncen):
                    f = ids[r0 + m0 + kk // (m1 - m0 + 1), c0 + m0 + kk % (m1 - m0 + 1)]
                    if f == last:
                        continue
                    last = f
                    w0 = coef[f, 0] * px + coef[f, 1] * py + coef[f, 2]
                    w1 = coef[f, 3] * px + coef[f, 4] * py + coef[f, 5]
                    w2 = 1.0 - w0 - w1
                    if w0 >= -1e-6 and w1 >= -1e-6 and w2 >= -1e-6:
                        a = faces[f, 0]
                        b = faces[f, 1]
                        d = faces[f, 2]
                        s0 = w0 * val[a, 0] + w1 * val[b, 0] + w2 * val[d, 0]
                        s1 = w0 * val[a, 1] + w1 * val[b, 1] + w2 * val[d, 1]
                        s2 = w0 * val[a, 2] + w1 * val[b, 2] + w2 * val[d, 2]
                        found = True
                        break
                nb = 1
                if not found:
                    for dr in range(m0, m1 + 1):
                        for dc in range(m0, m1 + 1):
                            v0, v1, v2 = _value(ids, coef, val, faces, r0 + dr, c0 + dc)
                            s0 += v0
                            s1 += v1
                            s2 += v2
                    nb = ncen
            out[bi, bj, 0] = s0 / nb
            out[bi, bj, 1] = s1 / nb
            out[bi, bj, 2] = s2 / nb
            out[bi, bj, 3] = 1.0 if binary else cnt / full


@njit(cache=True, nogil=True)
def _dense_kernel(ids, coef, val, faces, out):  # pragma: no cover - compiled
    """Full-resolution values (no pooling): ``out (H, W, 4)``."""
    for r in range(ids.shape[0]):
        for c in range(ids.shape[1]):
            if ids[r, c] < 0:
                for k in range(4):
                    out[r, c, k] = 0.0
            else:
                v0, v1, v2 = _value(ids, coef, val, faces, r, c)
                out[r, c, 0] = v0
                out[r, c, 1] = v1
                out[r, c, 2] = v2
                out[r, c, 3] = 1.0


# ----------------------------------------------------------------------------------------------------------
# Rasterization
# ----------------------------------------------------------------------------------------------------------


class _Buffers:
    """High-resolution triangle-id scratch buffers reused across panels (one per process).

    ``int16`` ids when the panel has fewer than 32767 triangles (half the memory traffic), else ``int32``.
    """

    def __init__(self) -> None:
        self.bufs: dict[tuple[int, str], np.ndarray] = {}

    def get(self, size: int, n_faces: int = 0) -> np.ndarray:
        dt = "int16" if n_faces < 32767 else "int32"
        ids = self.bufs.get((size, dt))
        if ids is None:
            self.bufs = {k: v for k, v in self.bufs.items() if k[0] == size}
            ids = self.bufs[(size, dt)] = np.empty((size, size), dt)
        ids.fill(-1)
        return ids


_BUF = _Buffers()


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
    import time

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
    ids = _BUF.get(hi, len(faces))
    coef = np.empty((len(faces), 6), np.float64)
    _raster_kernel(q, faces, coef, ids)
    t1 = time.perf_counter()
    out = np.empty((resolution, resolution, 4), np.float32)
    if ss == 1:
        _dense_kernel(ids, coef, val, faces, out)
    else:
        _pool_kernel(ids, coef, val, faces, ss, alpha == "binary", out)
    t2 = time.perf_counter()
    if timings is not None:
        timings["raster"] = timings.get("raster", 0.0) + (t1 - t0)
        timings["pooling"] = timings.get("pooling", 0.0) + (t2 - t1)
    return out


def _quantize_stitch(q: np.ndarray) -> np.ndarray:
    return np.clip(q, 0.0, 1.0 - STITCH_EPS)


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


# ----------------------------------------------------------------------------------------------------------
# Stitches in the panel-pixel domain
# ----------------------------------------------------------------------------------------------------------


def vertex_pixel_coords(g: Garment, garmage: Garmage) -> list[np.ndarray]:
    """Per panel, ``(n_i, 2)`` normalised pixel coordinates ``q = (col, row) / R`` of its vertices."""
    return [frame_of(garmage, i).pixel_coords(p.uv) for i, p in enumerate(g.panels)]


def encode_stitches(g: Garment, garmage: Garmage) -> np.ndarray:
    """Vertex stitches ``g.stitches (M, 2, 2) int`` -> panel–pixel domain ``(M, 2, 2) float32``.

    ``out[k, e] = panel + clip(q, 0, 1 - 2^-16)`` where ``q (2,) = (col, row) / R`` of the end vertex.
    """
    st = np.asarray(g.stitches, np.int64).reshape(-1, 2, 2)
    if len(st) == 0:
        return np.zeros((0, 2, 2), np.float32)
    qs = vertex_pixel_coords(g, garmage)
    off = g.panel_offsets()
    allq = np.concatenate(qs)
    q = _quantize_stitch(allq[off[st[..., 0]] + st[..., 1]])  # (M, 2, 2)
    return (st[..., 0:1].astype(np.float64) + q).astype(np.float32)


@dataclass(frozen=True)
class DecodedStitches:
    """Stitches decoded from the panel–pixel domain.

    panel : (M, 2) int64
    q : (M, 2, 2) float64 — normalised pixel coordinates ``(col, row) / R``
    pixel : (M, 2, 2) int64 — ``(row, col)`` of the pixel holding each end
    xyz : (M, 2, 3) float64 — world position decoded from the Garmage at the nearest occupied pixel
    vertex : (M, 2) int64 or None — nearest panel vertex (when a garment was given)
    """

    panel: np.ndarray
    q: np.ndarray
    pixel: np.ndarray
    xyz: np.ndarray
    vertex: np.ndarray | None = None

    def as_vertex_stitches(self) -> np.ndarray:
        """``(M, 2, 2) int64`` ``(panel, vertex)`` per end, as :class:`Garment` stores them."""
        if self.vertex is None:
            raise ValueError("decoded without a garment: no vertex indices")
        return np.stack([self.panel, self.vertex], axis=-1)


def decode_stitches(stitches: np.ndarray, garmage: Garmage, garment: Garment | None = None, *,
                    boundary_only: bool = True, alpha_threshold: float = 0.0) -> DecodedStitches:
    """Invert :func:`encode_stitches`.

    Parameters
    ----------
    stitches : (M, 2, 2) float
        Panel–pixel stitches.
    garmage : Garmage
        Supplies ``R`` and, for ``xyz``, the images and boxes.
    garment : Garment, optional
        When given, each end snaps to the nearest vertex of its panel in pixel space (boundary vertices
        only when ``boundary_only``).
    alpha_threshold : float
        Pixels with ``alpha > alpha_threshold`` count as occupied for the ``xyz`` lookup.
    """
    from scipy.spatial import cKDTree

    s = np.asarray(stitches, np.float64).reshape(-1, 2, 2)
    R = garmage.resolution
    n = garmage.n_panels
    panel = np.clip(np.floor(s[..., 0]), 0, max(n - 1, 0)).astype(np.int64)
    q = np.clip(s - panel[..., None], 0.0, 1.0)
    pixel = np.clip(np.floor(q[..., ::-1] * R), 0, R - 1).astype(np.int64)  # (row, col)
    xyz = np.zeros(s.shape[:2] + (3,))
    vertex = None
    if garment is not None:
        vertex = np.full(panel.shape, -1, np.int64)
        qs = vertex_pixel_coords(garment, garmage)
    for i in np.unique(panel):
        sel = panel == i
        img = garmage.images[i]
        occ = np.argwhere(img[..., 3] > alpha_threshold)
        if len(occ):
            tree = cKDTree(occ + 0.5)
            _, k = tree.query(q[sel][:, ::-1] * R)
            rc = occ[k]
            xyz[sel] = img[rc[:, 0], rc[:, 1], :3].astype(np.float64) * garmage.bbox[i, 3:] + garmage.bbox[i, :3]
        if garment is not None:
            p = garment.panels[i]
            cand = np.unique(np.concatenate(p.boundary)) if boundary_only and p.boundary else np.arange(p.n_vertices)
            tree = cKDTree(qs[i][cand] * R)
            _, k = tree.query(q[sel] * R)
            vertex[sel] = cand[k]
    return DecodedStitches(panel, q, pixel, xyz, vertex)


# ----------------------------------------------------------------------------------------------------------
# Decoding
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DecodedPanel:
    """One panel decoded from its image.

    pixels : (k, 2) int64 — ``(row, col)`` of the occupied pixels
    xyz : (k, 3) float64 — world positions (metres)
    uv : (k, 2) float64 — 2D positions in the panel frame (metres, warp = +v, centred on the 2D bbox)
    alpha : (k,) float32
    faces : (f, 3) int64 — two triangles per 2x2 group of occupied pixels (a grid mesh)
    """

    pixels: np.ndarray
    xyz: np.ndarray
    uv: np.ndarray
    alpha: np.ndarray
    faces: np.ndarray

    def pattern_uv(self, frame: PanelFrame) -> np.ndarray:
        """``uv`` mapped back into the original pattern frame (undoing centring and warp rotation)."""
        return (self.uv + frame.center) @ _rot(frame.angle)


def decode_image(image: np.ndarray, dims: np.ndarray, bbox: np.ndarray, *, alpha_threshold: float = 0.0,
                 mesh: bool = True) -> DecodedPanel:
    """Decode one ``(R, R, 4)`` geometry image with its ``dims (2,)`` and ``bbox (6,)``.

    Pixels with ``alpha > alpha_threshold`` are kept (``0`` = every pixel the panel touches; use ``0.5`` on
    generated, soft images).
    """
    R = image.shape[0]
    mask = image[..., 3] > alpha_threshold
    pix = np.argwhere(mask)
    xyz = image[pix[:, 0], pix[:, 1], :3].astype(np.float64) * bbox[3:] + bbox[:3]
    pu = -1.0 + (2.0 * pix[:, 1] + 1.0) / R
    pv = 1.0 - (2.0 * pix[:, 0] + 1.0) / R
    h, w = float(dims[0]), float(dims[1])
    uv = np.c_[pu * w / 2.0, pv * h / 2.0]
    faces = np.zeros((0, 3), np.int64)
    if mesh and len(pix):
        idx = np.full((R, R), -1, np.int64)
        idx[pix[:, 0], pix[:, 1]] = np.arange(len(pix))
        a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
        ok = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
        a, b, c, d = a[ok], b[ok], c[ok], d[ok]
        # counter-clockwise in the (u, v) frame (row grows downwards): a=(r,c) b=(r,c+1) c=(r+1,c+1) d=(r+1,c)
        faces = np.concatenate([np.c_[d, c, b], np.c_[d, b, a]])
    return DecodedPanel(pix.astype(np.int64), xyz, uv, image[pix[:, 0], pix[:, 1], 3].copy(), faces)


def decode_panels(g: Garmage, *, alpha_threshold: float = 0.0, mesh: bool = True) -> list[DecodedPanel]:
    """Decode every panel of a Garmage (see :func:`decode_image`)."""
    return [decode_image(g.images[i], g.dims[i], g.bbox[i], alpha_threshold=alpha_threshold, mesh=mesh)
            for i in range(g.n_panels)]


def decode_points(g: Garmage, *, alpha_threshold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """All decoded world points ``(P, 3) float64`` and their panel indices ``(P,) int64``."""
    dec = decode_panels(g, alpha_threshold=alpha_threshold, mesh=False)
    pts = np.concatenate([d.xyz for d in dec]) if dec else np.zeros((0, 3))
    lab = np.concatenate([np.full(len(d.xyz), i, np.int64) for i, d in enumerate(dec)]) if dec else np.zeros(0, np.int64)
    return pts, lab


def panel_areas(g: Garmage, *, alpha_threshold: float | None = None) -> np.ndarray:
    """``(N,)`` 2D areas (m^2) from the images: ``sum(alpha)`` (or the count of ``alpha >= threshold``)."""
    a = g.images[..., 3].astype(np.float64)
    occ = a.sum(axis=(1, 2)) if alpha_threshold is None else (a >= alpha_threshold).sum(axis=(1, 2))
    R = g.resolution
    return occ * g.dims[:, 0] * g.dims[:, 1] / (R * R)


# ----------------------------------------------------------------------------------------------------------
# Round-trip measurements
# ----------------------------------------------------------------------------------------------------------


def sample_mesh_surface(xyz: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` area-uniform random points ``(n, 3)`` on a triangle mesh."""
    from garmage.mesh import triangle_areas_3d

    rng = np.random.default_rng(seed)
    area = triangle_areas_3d(xyz, faces)
    if area.sum() <= 0:
        return xyz[faces[:, 0]][:0]
    f = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    tri = xyz[faces[f]]
    return w0[:, None] * tri[:, 0] + w1[:, None] * tri[:, 1] + w2[:, None] * tri[:, 2]


def roundtrip_errors(g: Garment, garmage: Garmage, *, n_samples: int = 20000, max_points: int | None = 200000,
                     seed: int = 0) -> dict[str, Any]:
    """Measure a rasterize -> decode round trip against the source garment.

    Returns a JSON-able dict:

    * ``chamfer_mm``: ``(d(P->M) + d(M->P)) / 2``, mean distances in mm, with ``P`` the decoded points
      (``alpha > 0``; at most ``max_points``, evenly strided) and ``M`` the mesh (exact point-to-mesh distance
      via Open3D for ``P->M``; ``n_samples`` area-uniform samples for ``M->P``); ``chamfer_p2m_mm``,
      ``chamfer_m2p_mm`` the two directions, ``chamfer_sum_mm`` their sum;
    * ``area_err_pct`` / ``area_err_pct_max``: mean / max over panels of ``|sum(alpha) px area - area_2d|
      / area_2d`` in %; ``area_err_mask_pct_max`` the same for the ``alpha >= 0.5`` mask;
    * ``stitch_px_err_max``: max distance (pixels) between stitch ends decoded from the panel–pixel domain
      and the source vertices' pixel positions; ``stitch_vertex_recovery``: fraction of ends whose nearest
      (boundary) vertex is the source vertex (or one at the same 2D position).
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    pts, _ = decode_points(garmage)
    if max_points and len(pts) > max_points:
        pts = pts[:: int(np.ceil(len(pts) / max_points))]
    V = np.concatenate([p.xyz for p in g.panels])
    F = np.concatenate([p.faces + o for p, o in zip(g.panels, g.panel_offsets()[:-1])])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    d_pm = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy().astype(np.float64)
    samp = sample_mesh_surface(V, F, n_samples, seed)
    d_mp = cKDTree(pts).query(samp)[0] if len(pts) else np.full(len(samp), np.inf)
    p2m, m2p = float(d_pm.mean()) * 1e3, float(d_mp.mean()) * 1e3
    true_area = np.array([p.area_2d for p in g.panels])
    err = np.abs(panel_areas(garmage) - true_area) / true_area * 100
    err_m = np.abs(panel_areas(garmage, alpha_threshold=0.5) - true_area) / true_area * 100
    out: dict[str, Any] = {
        "chamfer_mm": (p2m + m2p) / 2, "chamfer_p2m_mm": p2m, "chamfer_m2p_mm": m2p, "chamfer_sum_mm": p2m + m2p,
        "area_err_pct": float(err.mean()), "area_err_pct_max": float(err.max()),
        "area_err_mask_pct_max": float(err_m.max()),
        "stitch_px_err_max": 0.0, "stitch_vertex_recovery": 1.0,
    }
    if len(g.stitches):
        R = garmage.resolution
        dec = decode_stitches(garmage.stitches, garmage, g)
        qs = vertex_pixel_coords(g, garmage)
        st = g.stitches
        src = np.concatenate(qs)[g.panel_offsets()[st[..., 0]] + st[..., 1]]  # (M, 2, 2)
        out["stitch_px_err_max"] = float(np.abs(dec.q - src).max() * R)
        same = dec.vertex == st[..., 1]
        close = np.zeros_like(same)
        for k, e in np.argwhere(~same):
            i = int(st[k, e, 0])
            close[k, e] = np.linalg.norm(g.panels[i].uv[dec.vertex[k, e]] - g.panels[i].uv[st[k, e, 1]]) < 1e-9
        out["stitch_vertex_recovery"] = float((same | close).mean())
        out["stitch_panel_ok"] = bool((dec.panel == st[..., 0]).all())
    return out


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
    """Read a file written by :func:`save_garmage`."""
    with np.load(path, allow_pickle=False) as z:
        return Garmage.from_arrays({k: z[k] for k in z.files})


def summarize_garmage(g: Garmage) -> dict[str, Any]:
    """A JSON-able summary of a Garmage: counts, per-panel sizes, occupancy, value ranges, checks."""
    a = g.images[..., 3]
    xyz = g.images[..., :3]
    occ = (a > 0).sum(axis=(1, 2))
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
        "finite": finite,
        "xyz_range": [float(xyz.min()) if xyz.size else 0.0, float(xyz.max()) if xyz.size else 0.0],
        "alpha_range": [float(a.min()) if a.size else 0.0, float(a.max()) if a.size else 0.0],
        "occupancy_mean": float(occ.mean() / (R * R)) if g.n_panels else 0.0,
        "area_total_m2": float(areas.sum()),
        "panel_list": panels,
    }


def summarize_garmage_file(path: str | os.PathLike) -> dict[str, Any]:
    """Summarise a ``<id>.npz`` (see :func:`save_garmage`) as a JSON-able dict (for ``garmage inspect``)."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        files = list(z.files)
        g = Garmage.from_arrays({k: z[k] for k in files})
        shapes = {k: [list(z[k].shape), str(z[k].dtype)] for k in files}
    out = summarize_garmage(g)
    out.update(file=str(path), bytes=path.stat().st_size, arrays=shapes)
    return out


__all__ = [
    "Garmage", "PanelFrame", "DecodedPanel", "DecodedStitches", "MIN_HALF_EXTENT", "MIN_DIM", "STITCH_EPS",
    "warp_rotation", "panel_frame", "frame_of", "rasterize_panel_image", "rasterize_garment",
    "vertex_pixel_coords", "encode_stitches", "decode_stitches", "decode_image", "decode_panels",
    "decode_points", "panel_areas", "sample_mesh_surface", "roundtrip_errors", "save_garmage",
    "load_garmage", "summarize_garmage", "summarize_garmage_file",
]
