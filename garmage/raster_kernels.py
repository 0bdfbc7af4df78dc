"""Compiled (numba) kernels of the rasterizer: scanline triangle ids, sparse pooling, dense sampling.

Pure functions of their array arguments: every buffer they write is passed in by the caller
(:mod:`garmage.rasterize` allocates them per call), so any number of threads may run them at once
(``nogil=True`` releases the GIL while they run). The conventions they implement (pixel centres,
barycentric ownership of shared edges, the 3x3 boundary of sparse pooling) are documented in
:mod:`garmage.rasterize`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["raster_kernel", "pool_kernel", "dense_kernel"]


@njit(cache=True, nogil=True)
def raster_kernel(pix, faces, coef, ids):  # pragma: no cover - compiled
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
def pool_kernel(ids, coef, val, faces, ss, binary, out):  # pragma: no cover - compiled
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
def dense_kernel(ids, coef, val, faces, out):  # pragma: no cover - compiled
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
