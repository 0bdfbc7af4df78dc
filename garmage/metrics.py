"""Measurements on decoded Garmages: Chamfer distance, mesh surface sampling, the rasterize -> decode round trip.

Used by the rasterize stage's checks and by the models' evaluation (``models/`` imports this pure core;
the MLflow pyfunc ships ``garmage/`` in its ``code_paths``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from garmage.decode import decode_points
from garmage.garmage_image import INSIDE, TOUCHED, Garmage, panel_areas
from garmage.garment import Garment
from garmage.mesh import triangle_areas_3d
from garmage.stitch_codec import decode_stitches, vertex_pixel_coords

__all__ = ["chamfer_distance", "sample_mesh_surface", "roundtrip_errors"]


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance ``(mean_a min_b |a-b| + mean_b min_a |b-a|) / 2`` (units of the input).

    a : (n, 3) float; b : (m, 3) float. ``inf`` when exactly one is empty, 0 when both are.
    """
    from scipy.spatial import cKDTree

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(0.5 * (da.mean() + db.mean()))


def sample_mesh_surface(xyz: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` area-uniform random points ``(n, 3)`` on a triangle mesh (``xyz (v, 3)``, ``faces (f, 3)``),
    drawn from a local ``numpy.random.default_rng(seed)`` (no global RNG)."""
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
    """Measure a rasterize -> decode round trip against the source garment (ground truth: decoded at
    ``threshold = TOUCHED``, every pixel the panel touches).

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

    pts, _ = decode_points(garmage, threshold=TOUCHED)  # ground truth: every touched pixel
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
    err_m = np.abs(panel_areas(garmage, threshold=INSIDE) - true_area) / true_area * 100
    out: dict[str, Any] = {
        "chamfer_mm": (p2m + m2p) / 2, "chamfer_p2m_mm": p2m, "chamfer_m2p_mm": m2p, "chamfer_sum_mm": p2m + m2p,
        "area_err_pct": float(err.mean()), "area_err_pct_max": float(err.max()),
        "area_err_mask_pct_max": float(err_m.max()),
        "stitch_px_err_max": 0.0, "stitch_vertex_recovery": 1.0,
    }
    if len(g.stitches):
        R = garmage.resolution
        dec = decode_stitches(garmage.stitches, garmage, g, threshold=TOUCHED)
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
