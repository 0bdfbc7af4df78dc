"""Vectorisation of a closed outline (paper §5.3): corners, then piecewise B-splines between them.

1. The contour is resampled at a uniform arc-length ``step``.
2. Turning angles ``theta_k`` (signed, radians) at every sample are filtered by one circular 1D convolution
   with a zero-sum kernel: a box of ``window`` arc length minus the box of ``context_factor * window``
   scaled to the same area, normalised so that an isolated sharp corner of angle ``a`` responds ``a``. A
   smooth arc (constant curvature) responds 0 whatever its radius, so round armholes and hems are not split,
   while a sharp corner that marching squares rounded over a pixel or two still responds its full angle.
   Corners are the local maxima of ``|response|`` (over ``window``) of at least ``corner_angle`` degrees.
3. Between consecutive corners a least-squares cubic B-spline (``scipy.interpolate.make_lsq_spline``,
   uniform knots every ``knot_spacing`` of arc length) is fitted; its ends are pinned exactly on the corners
   (end weights, then a linear blend of the remaining end offsets). Edges of fewer than 6 samples are kept as polylines. A loop with fewer
   than 3 corners gets extra break points (flagged ``corner=False``) at the middle of its longest edges.
4. Each edge keeps a fine polyline of its spline (``fine_step``) with cumulative arc length, so later steps
   evaluate, project and resample the curve by arc length with plain vectorised numpy.

The release stops at polylines (no B-splines); this follows the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Samples below which an edge is kept as a polyline.
MIN_SPLINE_SAMPLES = 6


@dataclass(frozen=True, eq=False)
class Curve:
    """One edge: a fine polyline along its B-spline (or the raw samples), parameterised by arc length.

    points : (m, 2) float64 — from the start corner to the end corner
    cum : (m,) float64 — cumulative arc length, ``cum[0] = 0``
    spline : scipy BSpline or None
    """

    points: np.ndarray
    cum: np.ndarray
    spline: object | None = None

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points ``(k, 2)`` at arc lengths ``s (k,)`` (clipped to ``[0, length]``)."""
        s = np.clip(np.asarray(s, np.float64), 0.0, self.length)
        return np.c_[np.interp(s, self.cum, self.points[:, 0]), np.interp(s, self.cum, self.points[:, 1])]


@dataclass(frozen=True, eq=False)
class Loop:
    """A closed outline as consecutive curves; curve ``e`` ends where curve ``e + 1`` starts.

    curves : tuple of Curve
    corner : (E,) bool — whether the start of curve ``e`` is a detected corner (False: an added break)
    hole : bool
    """

    curves: tuple[Curve, ...]
    corner: np.ndarray
    hole: bool = False
    _fine: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def offsets(self) -> np.ndarray:
        """``(E + 1,)`` loop arc length at the start of each curve (and the total length last)."""
        return np.r_[0.0, np.cumsum([c.length for c in self.curves])]

    @property
    def length(self) -> float:
        return float(self.offsets[-1])

    def corner_params(self) -> np.ndarray:
        """Loop arc length of every curve start ``(E,)``."""
        return self.offsets[:-1]

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points ``(k, 2)`` at loop arc lengths ``s (k,)`` (taken modulo the length)."""
        off = self.offsets
        s = np.mod(np.asarray(s, np.float64), off[-1])
        e = np.clip(np.searchsorted(off, s, side="right") - 1, 0, len(self.curves) - 1)
        out = np.empty((len(s), 2))
        for k in np.unique(e):
            m = e == k
            out[m] = self.curves[k].at(s[m] - off[k])
        return out

    def fine(self) -> tuple[np.ndarray, np.ndarray]:
        """All fine points ``(K, 2)`` and their loop arc lengths ``(K,)``."""
        if "pts" not in self._fine:
            off = self.offsets
            self._fine["pts"] = np.concatenate([c.points for c in self.curves])
            self._fine["s"] = np.concatenate([c.cum + o for c, o in zip(self.curves, off[:-1])])
        return self._fine["pts"], self._fine["s"]

    def polyline(self) -> np.ndarray:
        """The loop as one closed polyline ``(K, 2)`` (curve ends not repeated)."""
        return np.concatenate([c.points[:-1] for c in self.curves])


def resample_closed(points: np.ndarray, step: float, min_points: int = 8) -> np.ndarray:
    """Uniform arc-length resampling of the closed polyline ``points (n, 2)`` -> ``(k, 2)``, ``k >= min_points``."""
    p = np.asarray(points, np.float64)
    q = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    L = cum[-1]
    k = max(min_points, int(round(L / step)))
    t = np.arange(k) * (L / k)
    return np.c_[np.interp(t, cum, q[:, 0]), np.interp(t, cum, q[:, 1])]


def turning_angles(points: np.ndarray) -> np.ndarray:
    """Signed turning angle ``(n,)`` (radians, positive = left turn) at each vertex of a closed polyline."""
    d = np.roll(points, -1, axis=0) - points
    dp = np.roll(d, 1, axis=0)
    return np.arctan2(dp[:, 0] * d[:, 1] - dp[:, 1] * d[:, 0], (dp * d).sum(1))


def _circular_box(x: np.ndarray, w: int) -> np.ndarray:
    """Sum of ``x`` over the centred circular window of ``w`` samples (``w`` odd)."""
    n = len(x)
    h = w // 2
    ext = np.concatenate([x[n - h:] if h else x[:0], x, x[:h]]) if h < n else np.tile(x, 3)[n - h: 2 * n + h]
    c = np.r_[0.0, np.cumsum(ext)]
    return c[w:w + n] - c[:n]


def corner_response(theta: np.ndarray, window: int, context_factor: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """The corner filter (module docstring, step 2) on turning angles ``theta (n,)``.

    Returns ``(local, response)``, both ``(n,)`` radians: ``local`` the turn summed over ``window`` samples
    (made odd), ``response`` the zero-sum filtered turn (local minus the context window's turn scaled to
    ``window``, normalised so that an isolated corner of angle ``a`` gives ``a``).
    """
    n = len(theta)
    w = max(1, int(window) | 1)
    W = min(max(w + 2, int(round(w * context_factor)) | 1), n - (1 - n % 2))
    local = _circular_box(theta, w)
    if W <= w:
        return local, local
    return local, (local - (w / W) * _circular_box(theta, W)) / (1.0 - w / W)


def detect_corners(points: np.ndarray, *, window: int, corner_angle: float = 30.0,
                   context_factor: float = 3.0, smooth: float = 1.0) -> np.ndarray:
    """Indices ``(k,)`` (sorted) of the corners of a uniformly sampled closed polyline ``points (n, 2)``.

    The coordinates are first smoothed by a circular Gaussian of ``smooth`` samples (contour noise would
    otherwise dominate per-sample turning). A corner is a local maximum (over ``window + 2`` samples) of
    ``|local|`` where both ``|local|`` and the same-signed ``response`` of :func:`corner_response` reach
    ``corner_angle`` degrees: a sharp turn that stands out of its context, not the flank of one nor an arc.
    """
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    n = len(points)
    if n < 4:
        return np.arange(n)
    p = gaussian_filter1d(np.asarray(points, np.float64), smooth, axis=0, mode="wrap") if smooth > 0 else points
    local, resp = corner_response(turning_angles(p), window, context_factor)
    thr = np.deg2rad(corner_angle)
    a = np.abs(local)
    ok = (a >= thr) & (resp * np.sign(local) >= thr)
    size = max(3, (int(window) | 1) + 2)
    peak = ok & (a >= maximum_filter1d(np.where(ok, a, 0.0), size, mode="wrap"))
    idx = np.flatnonzero(peak)
    if len(idx) > 1:  # plateaus: keep one of consecutive equal maxima
        keep = np.r_[True, np.diff(idx) > 1]
        if idx[-1] == n - 1 and idx[0] == 0 and keep.sum() > 1:
            keep[0] = False
        idx = idx[keep]
    return idx


def _fit_curve(pts: np.ndarray, knot_every: int, fine_step: float) -> Curve:
    """Least-squares cubic B-spline through ``pts (m, 2)``, ends pinned; fine polyline at ``fine_step``.

    Interior knots are uniform in chord-length parameter, one per ``knot_every`` samples; the two end
    samples get a large weight and the remaining end offset is removed by a linear blend, so the curve
    starts and ends exactly on its corners.
    """
    from scipy.interpolate import make_lsq_spline

    m = len(pts)
    chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    fine, spl = pts, None
    if m >= MIN_SPLINE_SAMPLES and chord.sum() > 0 and (chord > 0).all():
        cum = np.r_[0.0, np.cumsum(chord)]
        u = cum / cum[-1]
        n_int = max(0, min(m - 4, m // max(1, knot_every) - 1))
        t = np.r_[[0.0] * 4, np.linspace(0.0, 1.0, n_int + 2)[1:-1], [1.0] * 4]
        w = np.ones(m)
        w[[0, -1]] = 1e3
        try:
            spl = make_lsq_spline(u, pts, t, k=3, w=w)
        except (ValueError, np.linalg.LinAlgError):  # Schoenberg-Whitney failure: keep the samples
            spl = None
        if spl is not None:
            nf = max(8, int(np.ceil(chord.sum() / fine_step)) + 1)
            tt = np.linspace(0.0, 1.0, nf)
            f = np.asarray(spl(tt))  # (nf, 2)
            f += (1.0 - tt)[:, None] * (pts[0] - f[0]) + tt[:, None] * (pts[-1] - f[-1])
            fine = f
    seg = np.linalg.norm(np.diff(fine, axis=0), axis=1)
    return Curve(np.ascontiguousarray(fine), np.r_[0.0, np.cumsum(seg)], spl)


def vectorize_loop(points: np.ndarray, *, step: float, window: float, corner_angle: float = 30.0,
                   knot_spacing: float | None = None, fine_step: float | None = None, context_factor: float = 3.0,
                   hole: bool = False, min_edges: int = 3) -> Loop:
    """Corners and B-spline edges of the closed outline ``points (n, 2)`` (metres).

    Parameters
    ----------
    points : (n, 2) float
        A closed outline (not repeated at the end), e.g. a :mod:`~garmage.postprocess.contours` loop.
    step : float
        Resampling step (m); half a pixel for a Garmage contour.
    window : float
        Corner filter window (m, arc length), a few pixels.
    corner_angle : float
        Smallest corner (degrees of filtered turning).
    knot_spacing : float, optional
        Arc length (m) between B-spline knots; default ``6 * step`` (3 pixels for a Garmage contour), which
        averages out the marching-squares staircase but follows any shape a few pixels across.
    fine_step : float, optional
        Spacing of each curve's fine polyline; default ``step / 4``.
    min_edges : int
        Break points are added at the middle of the longest edges until the loop has this many.
    """
    pts = resample_closed(points, step)
    n = len(pts)
    knot_every = max(1, int(round((6.0 * step if knot_spacing is None else knot_spacing) / step)))
    fine_step = step / 4.0 if fine_step is None else float(fine_step)
    corners = detect_corners(pts, window=max(1, int(round(window / step))), corner_angle=corner_angle,
                             context_factor=context_factor)
    is_corner = {int(c) for c in corners}
    br = sorted(is_corner)
    if not br:
        br = [0]
    while len(br) < min(min_edges, n):
        gaps = np.diff(np.r_[br, br[0] + n])
        k = int(np.argmax(gaps))
        br.insert(k + 1, int((br[k] + gaps[k] // 2) % n))
        br = sorted(set(br))
    curves = []
    for a, b in zip(br, br[1:] + [br[0] + n]):
        idx = np.arange(a, b + 1) % n
        curves.append(_fit_curve(pts[idx], knot_every, fine_step))
    return Loop(tuple(curves), np.array([b in is_corner for b in br]), hole)
