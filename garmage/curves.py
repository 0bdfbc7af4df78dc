"""Plane curves discretised by arc length: Bezier curves, circular arcs (SVG endpoint form), segments.

What sewing-pattern readers need to turn an edge into boundary points: :class:`Curve` measures a line, a
Bezier curve of any degree or a circular arc and samples it at ``n + 1`` points of equal arc length
(endpoints exact). Beziers are sampled densely (:data:`BEZIER_SAMPLES` intervals), their arc length
accumulated and inverted by linear interpolation, and the points evaluated exactly on the curve; arcs are
split by angle; lines by linspace. :func:`arc_center` converts SVG's endpoint parameterisation of a
circular arc to its centre form (W3C SVG implementation notes F.6.5, radii too small for the chord scaled
up as in F.6.6). Used by :mod:`garmage.io.garmentcode`; pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: Dense samples per Bezier curve used to measure and invert its arc length.
BEZIER_SAMPLES = 2048

__all__ = ["BEZIER_SAMPLES", "Curve", "arc_center", "bezier"]


def bezier(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Evaluate a Bezier curve. ``ctrl : (d + 1, 2)``, ``t : (m,)`` -> ``(m, 2)``."""
    d = len(ctrl) - 1
    i = np.arange(d + 1)
    coef = np.array([math.comb(d, k) for k in range(d + 1)], dtype=np.float64)
    tt = t[:, None]
    basis = coef * tt**i * (1.0 - tt) ** (d - i)
    return basis @ ctrl


def arc_center(p0: Sequence[float], p1: Sequence[float], radius: float, large_arc: bool,
               sweep: bool) -> tuple[np.ndarray, float, float, float]:
    """SVG endpoint-to-centre conversion for a circular arc (W3C SVG implementation notes F.6.5).

    Parameters
    ----------
    p0, p1 : (2,) float
        Arc start and end, distinct.
    radius : float
        Requested radius (> 0); scaled up to half the chord when too small (F.6.6).
    large_arc, sweep : bool
        SVG flags. In a y-up frame ``sweep=True`` means the angle increases (counter-clockwise).

    Returns
    -------
    center : (2,) float
    radius : float
        The (possibly corrected) radius.
    theta1 : float
        Angle of ``p0`` seen from the centre, radians.
    dtheta : float
        Signed sweep angle in radians (positive = counter-clockwise), ``|dtheta| <= 2 pi``.
    """
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    r = float(radius)
    half = (p0 - p1) / 2.0  # (x1', y1') with phi = 0
    d2 = float(half @ half)
    if not d2 > 0.0:
        raise ValueError("arc endpoints coincide")
    if not (np.isfinite(r) and r > 0.0):
        raise ValueError(f"arc radius must be positive, got {radius}")
    lam = d2 / (r * r)
    if lam > 1.0:
        r = math.sqrt(lam) * r
    coef = math.sqrt(max(0.0, (r * r - d2) / d2))
    if bool(large_arc) == bool(sweep):
        coef = -coef
    cprime = coef * np.array([half[1], -half[0]])
    center = cprime + (p0 + p1) / 2.0
    u = (half - cprime) / r
    v = (-half - cprime) / r
    theta1 = math.atan2(u[1], u[0])
    dtheta = math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1])
    if not sweep and dtheta > 0.0:
        dtheta -= 2.0 * math.pi
    elif sweep and dtheta < 0.0:
        dtheta += 2.0 * math.pi
    return center, r, theta1, dtheta


@dataclass
class Curve:
    """One plane curve from ``p0 (2,)`` to ``p1 (2,)`` (any length unit), with its arc ``length``.

    ``kind="line"``; ``"bezier"`` with ``ctrl (d + 1, 2)`` the control polygon including both endpoints;
    ``"arc"`` with ``arc = (center (2,), radius, theta1, dtheta)`` as :func:`arc_center` returns it.
    """

    kind: str  # "line" | "bezier" | "arc"
    p0: np.ndarray
    p1: np.ndarray
    ctrl: np.ndarray | None = None  # bezier control polygon incl. endpoints, (d + 1, 2)
    arc: tuple[np.ndarray, float, float, float] | None = None  # center, r, theta1, dtheta
    length: float = 0.0
    _t: np.ndarray | None = None  # dense bezier parameters
    _s: np.ndarray | None = None  # cumulative arc length at _t

    def __post_init__(self) -> None:
        if self.kind == "line":
            self.length = float(np.linalg.norm(self.p1 - self.p0))
        elif self.kind == "arc":
            _, r, _, dth = self.arc
            self.length = abs(r * dth)
        else:
            t = np.linspace(0.0, 1.0, BEZIER_SAMPLES + 1)
            pts = bezier(self.ctrl, t)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            self._t, self._s, self.length = t, s, float(s[-1])

    def sample(self, n: int) -> np.ndarray:
        """``n + 1`` points ``(n + 1, 2)`` at equal arc-length steps, endpoints exact."""
        f = np.linspace(0.0, 1.0, n + 1)
        if self.kind == "line":
            pts = self.p0 + f[:, None] * (self.p1 - self.p0)
        elif self.kind == "arc":
            c, r, th1, dth = self.arc
            th = th1 + f * dth
            pts = c + r * np.stack([np.cos(th), np.sin(th)], axis=1)
        else:
            t = np.interp(f * self.length, self._s, self._t)
            pts = bezier(self.ctrl, t)
        pts[0], pts[-1] = self.p0, self.p1
        return pts
