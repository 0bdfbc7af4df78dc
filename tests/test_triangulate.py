"""The constrained Delaunay wrapper (garmage/triangulate.py): exact boundary, quality, holes, interior seams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from garmage.mesh import boundary_edges, signed_areas_2d, triangle_areas_2d
from garmage.triangulate import (TriangulationError, first_crossing, interior_point, loop_segments, polygon_area,
                                 triangulate, triangulate_loops)


def circle(n, r, c=(0.0, 0.0), ccw=True):
    t = 2 * np.pi * np.arange(n) / n * (1 if ccw else -1)
    return np.c_[np.cos(t), np.sin(t)] * r + np.asarray(c)


def min_angles(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    out = []
    for p, q, r in ((a, b, c), (b, c, a), (c, a, b)):
        u, v = q - p, r - p
        cos = (u * v).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(out, axis=0)


def test_loops_with_hole_keep_boundary_quality_and_area():
    # an L-shaped outline (non-convex, clockwise) with a circular hole in its wide part; metres, 2 cm edges
    outer = np.array([[0, 0], [0.4, 0], [0.4, 0.2], [0.2, 0.2], [0.2, 0.5], [0, 0.5]], float)[::-1]
    h = 0.02                                                 # boundary points every h, as the readers do
    n_edge = [int(round(np.linalg.norm(outer[(k + 1) % 6] - outer[k]) / h)) for k in range(6)]
    outer = np.concatenate([np.linspace(outer[k], outer[(k + 1) % 6], n_edge[k], endpoint=False) for k in range(6)])
    hole = circle(24, 0.05, (0.1, 0.1))
    tri = triangulate_loops([outer, hole], min_angle=28.0, max_area=math.sqrt(3) / 4 * h ** 2 * 1.5, scale=h)
    V, F = tri.vertices, tri.faces
    n = len(outer) + len(hole)
    assert tri.n_input == n and np.array_equal(V[:n], np.concatenate([outer, hole]))  # exact, first, in order
    assert (signed_areas_2d(V, F) > 0).all()                                           # counter-clockwise
    assert min_angles(V, F).min() >= 28.0 - 1e-6             # quality bound (holds: boundary spacing ~ h)
    assert triangle_areas_2d(V, F).max() <= math.sqrt(3) / 4 * h ** 2 * 1.5 * (1 + 1e-6)
    # the boundary is exactly the two loops (no Steiner point on it); the hole is empty
    be = {tuple(sorted(e)) for e in boundary_edges(F).tolist()}
    want = {tuple(sorted(e)) for e in np.r_[loop_segments(len(outer)), loop_segments(len(hole), len(outer))].tolist()}
    assert be == want
    area = abs(polygon_area(outer)) - abs(polygon_area(hole))
    assert triangle_areas_2d(V, F).sum() == pytest.approx(area, rel=1e-12)
    cen = V[F].mean(1)
    assert (np.linalg.norm(cen - [0.1, 0.1], axis=1) > 0.05 * math.cos(math.pi / 24) - 1e-9).all()


def test_interior_seams_kept_whole_for_the_corpus():
    """The corpus' call: an outline plus an open interior polyline (a pocket placement), ``YY``."""
    outline = circle(40, 0.2)
    seam = np.c_[np.linspace(-0.08, 0.08, 9), np.full(9, 0.03)]
    P = np.r_[outline, seam]
    S = np.r_[loop_segments(40), np.c_[np.arange(8), np.arange(1, 9)] + 40]
    tri = triangulate(P, S, min_angle=25.0, max_area=0.0003, scale=0.02, keep_segments="all")
    edges = {tuple(sorted(e)) for f in tri.faces.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    assert all(tuple(sorted(s)) in edges for s in S.tolist())      # every seam segment is a mesh edge
    assert np.array_equal(tri.vertices[:49], P)


def test_input_checks_and_errors():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    bow = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)
    assert first_crossing(sq) is None and first_crossing(bow) == (0, 2)
    assert polygon_area(sq) == 1.0 and polygon_area(sq[::-1]) == -1.0
    p = interior_point(np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]], float))  # an L: centroid outside
    assert 0 < p[0] < 4 and 0 < p[1] < 4 and (p[0] < 1 or p[1] < 1)
    with pytest.raises(TriangulationError, match="panel 'x': min_angle"):
        triangulate(sq, loop_segments(4), min_angle=40.0, where="panel 'x'")
    with pytest.raises(TriangulationError, match="segments must index"):
        triangulate(sq, [[0, 7]])
    with pytest.raises(TriangulationError, match="1 duplicate input points"):
        triangulate(np.r_[sq, sq[:1]], loop_segments(4))                   # refused before Triangle merges it


def test_an_outline_that_would_need_too_many_triangles_is_refused_before_triangle_runs():
    import time

    big = circle(64, 500.0)                      # a 1 km wide "panel" (a diverged generator) at a 10 mm edge
    t0 = time.perf_counter()
    with pytest.raises(TriangulationError, match=r"panel 'p0'.*triangles.*over the limit of 2000000"):
        triangulate_loops([big], max_area=6.5e-5, scale=0.01, where="panel 'p0'")
    assert time.perf_counter() - t0 < 1.0
    tri = triangulate_loops([circle(64, 0.5)], max_area=6.5e-5, scale=0.01)   # a 1 m disc: ~25k, allowed
    assert 15_000 < len(tri.faces) < 60_000
    with pytest.raises(TriangulationError, match="over the limit of 1000"):
        triangulate(circle(64, 0.5), loop_segments(64, 0), max_area=6.5e-5, scale=0.01, max_triangles=1000)
