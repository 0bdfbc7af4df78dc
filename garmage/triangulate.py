"""The one constrained quality Delaunay wrapper (Shewchuk's Triangle, the ``triangle`` package).

Every panel mesher goes through :func:`triangulate` (a planar straight-line graph: points + segments,
optional hole points) or :func:`triangulate_loops` (an outer loop and hole loops):

* switches ``p`` (constrained by the segments), ``q<min_angle>`` (no angle below ``min_angle`` degrees,
  at most 34 — Triangle's guaranteed range), ``a<max_area>`` (area bound), ``Y`` (no Steiner points on
  the boundary: the boundary is exactly the input points and segments) or ``YY`` (none on any segment,
  interior seams included), ``Q`` (quiet);
* the input is centred on its mean and divided by ``scale`` before Triangle sees it (``max_area`` is given
  in the input's units and divided by ``scale ** 2``), so a mesh in metres with a 1 cm target edge is
  computed in units of the edge length, away from Triangle's absolute tolerances;
* the result keeps the input points first, in order and exactly (the returned ``vertices[:n]`` *are* the
  input), Steiner points follow; triangles are counter-clockwise;
* it is checked, and any failure is one line of :class:`TriangulationError` prefixed by ``where``: every
  input point kept, every vertex used, no edge shared by more than two triangles, every boundary edge of
  the mesh an input segment (and, with ``keep_segments="all"``, every input segment an edge), no
  zero-area triangle.

:func:`first_crossing` and :func:`polygon_area` are the input checks a caller runs first (Triangle itself
splits crossing segments, which would move the boundary).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import math

import numpy as np

__all__ = ["Triangulation", "TriangulationError", "triangulate", "triangulate_loops", "loop_segments",
           "interior_point", "first_crossing", "polygon_area"]

#: Triangle's quality bound is guaranteed to terminate up to about 34 degrees.
MAX_MIN_ANGLE = 34.0
_KEEP = {"boundary": "Y", "all": "YY"}


class TriangulationError(ValueError):
    """A triangulation failed or broke one of the guarantees of :func:`triangulate`."""


@dataclass(frozen=True, eq=False)
class Triangulation:
    """vertices : (n, 2) float64 — the input points first (exactly), then Steiner points;
    faces : (f, 3) int64 — counter-clockwise; n_input : the number of input points."""

    vertices: np.ndarray
    faces: np.ndarray
    n_input: int


def polygon_area(p: np.ndarray) -> float:
    """Signed area of the closed polygon ``p (N, 2)`` (positive = counter-clockwise), shoelace formula."""
    p = np.asarray(p, np.float64)
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def first_crossing(pts: np.ndarray) -> tuple[int, int] | None:
    """First pair ``(i, j)`` of non-adjacent segments of the closed polyline ``pts (N, 2)`` that touch or
    cross (segment ``i`` joins ``pts[i]`` and ``pts[i + 1]``), or ``None`` for a simple polygon.

    Vectorised over chunks of segments (bbox overlap, then orientation tests): ``O(N^2)`` work, ``O(N)``
    memory per chunk of ``2e6 / N`` segments.
    """
    pts = np.asarray(pts, np.float64)
    n = len(pts)
    if n < 4:
        return None
    a, b = pts, np.roll(pts, -1, axis=0)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    j_all = np.arange(n)
    chunk = max(1, 2_000_000 // n)

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    for start in range(0, n, chunk):
        i = np.arange(start, min(n, start + chunk))
        ov = ((lo[i][:, None, :] <= hi[None]) & (lo[None] <= hi[i][:, None, :])).all(axis=2)
        ov &= j_all[None] > i[:, None] + 1
        ov[i == 0, n - 1] = False
        ii, jj = np.nonzero(ov)
        if len(ii) == 0:
            continue
        ii = i[ii]
        p, q, r, s = a[ii], b[ii], a[jj], b[jj]
        hit = (orient(p, q, r) * orient(p, q, s) <= 0) & (orient(r, s, p) * orient(r, s, q) <= 0)
        if hit.any():
            k = int(np.argmax(hit))
            return int(ii[k]), int(jj[k])
    return None


def loop_segments(n: int, start: int = 0) -> np.ndarray:
    """``(n, 2) int64`` segments of a closed loop of points ``start .. start + n - 1``."""
    k = np.arange(n)
    return np.c_[start + k, start + (k + 1) % n].astype(np.int64)


def interior_point(loop: np.ndarray) -> np.ndarray:
    """A point ``(2,)`` strictly inside the simple polygon ``loop (N, 2)`` (convex or not): the centroid of
    the largest triangle of its constrained triangulation (what Triangle needs as a hole marker)."""
    import triangle

    loop = np.asarray(loop, np.float64)
    c = loop.mean(axis=0)
    s = max(float(np.ptp(loop, axis=0).max()), 1e-300)
    out = triangle.triangulate({"vertices": (loop - c) / s, "segments": loop_segments(len(loop))}, "pQ")
    v, f = np.asarray(out["vertices"]), np.asarray(out.get("triangles", np.zeros((0, 3))), np.int64)
    if len(f) == 0:
        raise TriangulationError("interior_point: the loop encloses no area")
    a, b, d = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = np.abs((b - a)[:, 0] * (d - a)[:, 1] - (b - a)[:, 1] * (d - a)[:, 0])
    k = int(np.argmax(area))
    return (a[k] + b[k] + d[k]) / 3.0 * s + c


def _bad(where: str, msg: str) -> TriangulationError:
    return TriangulationError(f"{where}: {msg}" if where else msg)


#: Default bound on the triangles a call may produce (estimated before Triangle runs, see
#: :func:`triangulate`): ~2e6 triangles is a 60 m² panel at a 10 mm edge, ~250 MB inside Triangle.
MAX_TRIANGLES = 2_000_000


def edge_area_bound(edge: float) -> float:
    """Triangle's ``max_area`` for a target edge length: 1.5 equilateral triangles of side ``edge``."""
    return 1.5 * math.sqrt(3.0) / 4.0 * float(edge) ** 2


def check_triangle_budget(points: np.ndarray, max_area: float | None, max_triangles: int | None,
                          where: str = "") -> float:
    """Raise :class:`TriangulationError` when a region spanning ``points`` (n, 2) would need more than
    ``max_triangles`` triangles of area ``max_area`` (estimate ``2 * bbox_area / max_area``, an upper bound
    of Triangle's count); return the estimate (0 without ``max_area`` or points). Cheap (O(n)); run it before
    any O(n log n) or worse work on the outline. ``max_triangles`` None = estimate only."""
    if max_area is None or len(points) == 0:
        return 0.0
    P = np.asarray(points, np.float64).reshape(-1, 2)
    ext = P.max(axis=0) - P.min(axis=0)
    est = 2.0 * float(ext[0]) * float(ext[1]) / float(max_area)
    if max_triangles is not None and est > max_triangles:
        raise _bad(where, f"outline spans {ext[0]:.4g} x {ext[1]:.4g} units: about {est:.3g} triangles at "
                          f"max_area {max_area:.3g}, over the limit of {max_triangles}")
    return est


def triangulate(points: np.ndarray, segments: np.ndarray, *, holes: np.ndarray | None = None,
                min_angle: float = 25.0, max_area: float | None = None, scale: float = 1.0,
                keep_segments: str = "boundary", where: str = "",
                max_triangles: int | None = MAX_TRIANGLES) -> Triangulation:
    """Constrained quality Delaunay triangulation of a planar straight-line graph.

    Parameters
    ----------
    points : (n, 2) float
        Input points (any unit); all are kept, first and in order.
    segments : (s, 2) int
        Constrained segments (indices into ``points``): the outline, hole outlines, interior seams.
    holes : (h, 2) float, optional
        One point strictly inside each hole (see :func:`interior_point`).
    min_angle : float
        Minimum angle in degrees, in ``[0, 34]`` (0 = no quality refinement).
    max_area : float, optional
        Largest triangle area in the input's units squared (None = no bound).
    scale : float
        Length unit Triangle works in (e.g. the target edge length), > 0.
    keep_segments : {"boundary", "all"}
        ``Y``: no Steiner points on boundary segments; ``YY``: none on any segment.
    where : str
        Prefix of error messages (e.g. ``"panel 'front'"``).
    max_triangles : int, optional
        Refuse, before Triangle runs, an input whose area bound asks for more triangles than this
        (estimate ``2 * bbox_area / max_area``; None = no limit). A decoded panel metres or kilometres
        wide (a diverged generator) otherwise makes Triangle allocate until the OOM killer stops the
        process, taking the whole batch with it.

    Returns
    -------
    Triangulation
    """
    import triangle

    P = np.asarray(points, np.float64)
    S = np.asarray(segments, np.int64).reshape(-1, 2)
    n = len(P)
    if P.ndim != 2 or P.shape[1] != 2 or n < 3 or not np.isfinite(P).all():
        raise _bad(where, f"triangulate needs (n >= 3, 2) finite points, got shape {P.shape}")
    if len(S) == 0 or S.min() < 0 or S.max() >= n:
        raise _bad(where, f"segments must index the {n} points, got {len(S)} segments")
    if not 0.0 <= float(min_angle) <= MAX_MIN_ANGLE:
        raise _bad(where, f"min_angle must be in [0, {MAX_MIN_ANGLE:g}] degrees, got {min_angle}")
    if not scale > 0 or (max_area is not None and not max_area > 0):
        raise _bad(where, f"scale and max_area must be > 0, got {scale}, {max_area}")
    if keep_segments not in _KEEP:
        raise _bad(where, f"keep_segments must be one of {tuple(_KEEP)}, got {keep_segments!r}")
    k = n - len(np.unique(P, axis=0))
    if k:   # Triangle merges them and then leaves a vertex unused or, on some inputs, no triangle at all
        raise _bad(where, f"{k} duplicate input points (every boundary point must be distinct)")
    check_triangle_budget(P, max_area, max_triangles, where)
    center = P.mean(axis=0)
    flags = "p"
    if min_angle > 0:
        flags += f"q{float(min_angle):.6f}"
    if max_area is not None:
        flags += f"a{max_area / scale ** 2:.6f}"
    flags += _KEEP[keep_segments] + "Q"
    pslg = {"vertices": (P - center) / scale, "segments": S}
    if holes is not None and len(holes):
        pslg["holes"] = (np.asarray(holes, np.float64).reshape(-1, 2) - center) / scale
    try:
        out = triangle.triangulate(pslg, flags)
    except Exception as e:  # noqa: BLE001 - Triangle reports failures in many ways
        raise _bad(where, f"triangulation failed ({type(e).__name__}: {e})") from None
    V = np.asarray(out.get("vertices", np.zeros((0, 2))), np.float64) * scale + center
    F = np.asarray(out.get("triangles", np.zeros((0, 3))), np.int64).reshape(-1, 3)
    if len(F) == 0:
        raise _bad(where, "triangulation produced no triangles")
    if len(V) < n or not np.allclose(V[:n], P, rtol=0, atol=1e-9 * max(1.0, scale)):
        raise _bad(where, "triangulation moved or dropped input points")
    V = np.concatenate([P, V[n:]])
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    if not used.all():
        raise _bad(where, f"{int((~used).sum())} unused vertices after triangulation (duplicate input points?)")
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    key, cnt = np.unique(e[:, 0] * len(V) + e[:, 1], return_counts=True)
    Ss = np.sort(S, axis=1)
    seg_key = np.unique(Ss[:, 0] * len(V) + Ss[:, 1])
    if (cnt > 2).any():
        raise _bad(where, "triangulation has an edge shared by more than two triangles")
    if not np.isin(key[cnt == 1], seg_key).all():
        raise _bad(where, "mesh boundary differs from the input segments (a Steiner point on the boundary)")
    if keep_segments == "all" and not np.isin(seg_key, key).all():
        raise _bad(where, "an input segment was split")
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    sa = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    if (sa == 0).any():
        raise _bad(where, "triangulation produced a zero-area triangle")
    neg = sa < 0
    F[neg] = F[neg][:, ::-1]
    return Triangulation(V, F, n)


def triangulate_loops(loops: Sequence[np.ndarray], *, min_angle: float = 25.0, max_area: float | None = None,
                      scale: float = 1.0, where: str = "", max_triangles: int | None = MAX_TRIANGLES) -> Triangulation:
    """Quality CDT of the region inside ``loops[0]`` and outside ``loops[1:]`` (holes).

    Each loop is ``(N_k, 2)``, closed implicitly, either orientation, simple (check with
    :func:`first_crossing`), the holes inside the outer loop and disjoint. The result's first vertices are
    the loops' points, concatenated in order; the boundary is exactly them (``Y``). See :func:`triangulate`
    for the other parameters.
    """
    loops = [np.asarray(lp, np.float64) for lp in loops]
    if not loops:
        raise _bad(where, "triangulate_loops needs at least one loop")
    starts = np.cumsum([0] + [len(lp) for lp in loops])
    segs = np.concatenate([loop_segments(len(lp), int(s)) for lp, s in zip(loops, starts)])
    holes = np.array([interior_point(lp) for lp in loops[1:]]).reshape(-1, 2)
    return triangulate(np.concatenate(loops), segs, holes=holes, min_angle=min_angle, max_area=max_area,
                       scale=scale, keep_segments="boundary", where=where, max_triangles=max_triangles)
