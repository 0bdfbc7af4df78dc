"""Radius-table operations that turn body cross-sections into cloth cross-sections.

Tables are ``r[row, col]``: rows along the surface's length (height, or axial station), columns around it
(periodic angle). Cloth keeps a clearance from the body in every direction, hangs straight down from where
it last touched (it cannot cling to concavities under gravity), flares and folds:

* :func:`dilate` — the exact polar dilation of each section by a disk (the clearance measured along the
  section's normal, not the ray) followed by the same in the meridian plane (over a near-horizontal shoulder
  the clearance is vertical);
* :func:`hang` — below a row, the radius may shrink downwards by at most ``slope`` per metre;
* :func:`flare` — a linearly widening radius below a start row;
* :func:`folds` — outward flutes whose depth grows from zero at a start row (gathers, flare folds, pleats).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d


def dilate_polar(r: np.ndarray, e: np.ndarray | float) -> np.ndarray:
    """Dilate every row's star-shaped section (radii at equal angles) by a disk of radius ``e``."""
    H, T = r.shape
    e = np.broadcast_to(np.asarray(e, np.float64).reshape(-1, 1), (H, 1))
    dth = 2 * np.pi / T
    rmin = max(float(np.percentile(r[r > 1e-4], 5)) if (r > 1e-4).any() else 0.01, 0.01)
    kmax = int(min(T // 4, np.ceil(float(e.max()) / rmin / dth) + 1))
    out = r + e
    for k in range(1, kmax + 1):
        s, c = np.sin(k * dth), np.cos(k * dth)
        for rr in (np.roll(r, k, axis=1), np.roll(r, -k, axis=1)):
            q = rr * s
            ok = q <= e
            t = rr * c + np.sqrt(np.maximum(e * e - q * q, 0.0))
            out = np.where(ok & (c > 0), np.maximum(out, t), out)
    return out


def dilate_meridian(r: np.ndarray, e: np.ndarray | float, dh: float) -> np.ndarray:
    """Dilate every column's profile ``r(h)`` by a disk of radius ``e`` in the (r, h) plane."""
    H, T = r.shape
    e = np.broadcast_to(np.asarray(e, np.float64).reshape(-1, 1), (H, 1))
    kmax = int(np.ceil(float(e.max()) / dh))
    out = r.copy()
    for k in range(1, kmax + 1):
        dz = k * dh
        add = np.sqrt(np.maximum(e * e - dz * dz, 0.0))
        ok = (e >= dz)
        up = np.r_[r[k:], np.repeat(r[-1:], k, axis=0)]   # row i + k (higher)
        dn = np.r_[np.repeat(r[:1], k, axis=0), r[:-k]]   # row i - k (lower)
        out = np.where(ok, np.maximum(out, np.maximum(up, dn) + add), out)
    return np.where(r > 0, out, out)


def dilate(r: np.ndarray, e: np.ndarray | float, dh: float) -> np.ndarray:
    """Close to the 3D dilation by a ball of radius ``e``: the meridian dilation (which already adds ``e``
    at the same height) less ``e``, then the polar dilation by ``e`` (exact for circular sections)."""
    ee = np.broadcast_to(np.asarray(e, np.float64).reshape(-1, 1), (r.shape[0], 1))
    return dilate_polar(np.maximum(dilate_meridian(r, e, dh) - ee, r), e)


def hang(r: np.ndarray, row_top: int, row_bottom: int, slope: float, dh: float) -> np.ndarray:
    """From ``row_top`` down to ``row_bottom`` the radius shrinks at most ``slope * dh`` per row."""
    out = r.copy()
    for i in range(row_top - 1, row_bottom - 1, -1):
        out[i] = np.maximum(out[i], out[i + 1] - slope * dh)
    return out


def flare(r: np.ndarray, row_start: int, row_bottom: int, rate: float, dh: float,
          base: np.ndarray | None = None) -> np.ndarray:
    """Below ``row_start`` the radius is at least ``base + rate * depth`` (``base`` = the start row)."""
    out = r.copy()
    b = r[row_start] if base is None else base
    for i in range(row_start - 1, row_bottom - 1, -1):
        out[i] = np.maximum(out[i], b + rate * (row_start - i) * dh)
    return out


def folds(r: np.ndarray, row_start: int, row_bottom: int, count: int, depth: float, phase: float,
          ramp: float, dh: float, sharp: float = 1.0) -> np.ndarray:
    """Add ``count`` outward flutes around, depth growing from 0 at ``row_start`` to ``depth`` after ``ramp`` m."""
    H, T = r.shape
    th = np.arange(T) * 2 * np.pi / T
    wave = 0.5 * (1 - np.cos(count * (th - phase)))
    if sharp != 1.0:
        wave = wave ** sharp
    out = r.copy()
    for i in range(row_start - 1, row_bottom - 1, -1):
        d = (row_start - i) * dh
        a = depth * min(1.0, d / max(ramp, 1e-6))
        a = a * (3 * min(1.0, d / max(ramp, 1e-6)) ** 2 - 2 * min(1.0, d / max(ramp, 1e-6)) ** 3) ** 0.5
        out[i] = out[i] + a * wave
    return out


def smooth(r: np.ndarray, rows: float = 1.0, cols: float = 1.0) -> np.ndarray:
    out = r
    if rows > 0:
        out = gaussian_filter1d(out, rows, axis=0, mode="nearest")
    if cols > 0:
        out = gaussian_filter1d(out, cols, axis=1, mode="wrap")
    return out


def bridge(r: np.ndarray, row_lo: int, row_hi: int) -> np.ndarray:
    """Between rows ``row_lo`` and ``row_hi`` every column's profile ``r(row)`` becomes its concave
    envelope (the smallest concave function above it): cloth held at the top and bottom of the range
    spans the hollows between (under and above the bust, between the shoulder blades and the waist)
    instead of following them, which leaves the piece closer to developable."""
    out = r.copy()
    lo, hi = max(int(row_lo), 0), min(int(row_hi), len(r) - 1)
    if hi - lo < 2:
        return out
    x = np.arange(lo, hi + 1, dtype=np.float64)
    for j in range(r.shape[1]):
        y = r[lo:hi + 1, j]
        hull = [0]
        for i in range(1, len(x)):  # upper hull, monotone chain
            while len(hull) >= 2:
                a, b = hull[-2], hull[-1]
                if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) >= 0:
                    hull.pop()
                else:
                    break
            hull.append(i)
        out[lo:hi + 1, j] = np.interp(x, x[hull], y[hull])
    return out
