"""Measures of a reconstructed garment against its source (pure functions; the evaluate stage calls them).

* :func:`panel_iou` — pixel IoU of each pattern panel with the source panel of the same id, both rasterized
  (triangle coverage at pixel centres) on one grid covering both, ``resolution`` pixels a side, in the
  source pattern frame; a source panel without a reconstruction scores 0.
* :func:`chamfer_mm` — symmetric Chamfer distance in millimetres between two 3D garments:
  ``(mean d(A_samples -> mesh B) + mean d(B_samples -> mesh A)) / 2`` with ``n`` area-uniform samples per
  garment and exact point-to-triangle distances (Open3D ``RaycastingScene``).
* :func:`stitch_f1` — curve-seam Stitch-F1. Matching rule: a stitch ``(P, u_a) -- (Q, u_b)`` (panel ids,
  pattern-frame 2D positions of its ends) matches another stitch when it joins the same unordered pair of
  panels and, in one of the two end orders, *both* ends lie within ``tol`` metres of the other stitch's
  ends. Precision = fraction of predicted stitches that match some ground-truth stitch, recall = fraction
  of ground-truth stitches matched by some predicted stitch, F1 their harmonic mean. Because the two
  garments may place seam points at different spacings, ``tol`` should be at least half the coarser
  spacing (default 1 cm for 18 mm ground-truth seams).
* :func:`area_ratios` / :func:`area_ratio_stats` — per-triangle 2D/3D area ratios (the pattern's area over
  the draped area), their median, the 95th percentile of ``|ratio - 1|``, and the per-panel ratios.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from garmage.frames import PanelFrame
from garmage.metrics import sample_mesh_surface
from garmage.rasterize import rasterize_panel_image
from garmage.garment import Garment, Panel
from garmage.mesh import triangle_areas_2d, triangle_areas_3d


def _occupancy(p: Panel, frame: PanelFrame, resolution: int) -> np.ndarray:
    img = rasterize_panel_image(p.uv, p.xyz, p.faces, frame, resolution=resolution, supersample=1)
    return img[..., 3] > 0


def panel_pair_iou(a: Panel, b: Panel, resolution: int = 512) -> float:
    """Pixel IoU of the 2D patterns of two panels (same pattern frame) on a shared ``resolution**2`` grid."""
    lo = np.minimum(a.uv.min(0), b.uv.min(0))
    hi = np.maximum(a.uv.max(0), b.uv.max(0))
    size = np.maximum(hi - lo, 1e-6) * (1.0 + 2.0 / resolution)  # one-pixel margin
    fr = PanelFrame(0.0, (lo + hi) / 2.0, np.array([size[1], size[0]]), np.r_[0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    oa, ob = _occupancy(a, fr, resolution), _occupancy(b, fr, resolution)
    union = np.logical_or(oa, ob).sum()
    return float(np.logical_and(oa, ob).sum() / union) if union else 0.0


def panel_iou(source: Garment, recon: Garment, resolution: int = 512) -> dict[str, float]:
    """Per source panel id, IoU with the reconstructed panel of the same id (0 when missing)."""
    by_id = {p.id: p for p in recon.panels}
    return {p.id: (panel_pair_iou(p, by_id[p.id], resolution) if p.id in by_id else 0.0) for p in source.panels}


def _mesh(g: Garment) -> tuple[np.ndarray, np.ndarray]:
    V = np.concatenate([p.xyz for p in g.panels])
    F = np.concatenate([p.faces + o for p, o in zip(g.panels, g.panel_offsets()[:-1])])
    return V, F


def chamfer_mm(a: Garment, b: Garment, n: int = 20000, seed: int = 0) -> dict[str, float]:
    """Symmetric Chamfer distance (mm) between the 3D meshes of two garments (rule: module docstring).

    Returns ``{"chamfer_mm", "a_to_b_mm", "b_to_a_mm"}``.
    """
    import open3d as o3d

    out = {}
    for name, (x, y) in {"a_to_b_mm": (a, b), "b_to_a_mm": (b, a)}.items():
        Vx, Fx = _mesh(x)
        Vy, Fy = _mesh(y)
        pts = sample_mesh_surface(Vx, Fx, n, seed)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(Vy.astype(np.float32)), o3d.core.Tensor(Fy.astype(np.uint32)))
        d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy().astype(np.float64)
        out[name] = float(d.mean()) * 1e3
    out["chamfer_mm"] = (out["a_to_b_mm"] + out["b_to_a_mm"]) / 2.0
    return out


def _stitch_rows(g: Garment) -> tuple[np.ndarray, np.ndarray]:
    """Per stitch: sorted panel-id pair key ``(m, 2)`` of str and ends ``(m, 2, 2)`` uv in that key's order."""
    st = g.stitches
    ids = np.array([p.id for p in g.panels], dtype=object)
    uv = np.zeros((len(st), 2, 2))
    for e in range(2):
        for i in np.unique(st[:, e, 0]):
            m = st[:, e, 0] == i
            uv[m, e] = g.panels[int(i)].uv[st[m, e, 1]]
    pid = ids[st[..., 0]] if len(st) else np.zeros((0, 2), object)
    swap = pid[:, 0] > pid[:, 1] if len(st) else np.zeros(0, bool)
    pid[swap] = pid[swap][:, ::-1]
    uv[swap] = uv[swap][:, ::-1]
    return pid, uv


def _matched(src_pid, src_uv, ref_pid, ref_uv, tol: float) -> np.ndarray:
    from scipy.spatial import cKDTree

    hit = np.zeros(len(src_pid), bool)
    if len(src_pid) == 0 or len(ref_pid) == 0:
        return hit
    keys_ref = {}
    for k, key in enumerate(map(tuple, ref_pid)):
        keys_ref.setdefault(key, []).append(k)
    keys_src = {}
    for k, key in enumerate(map(tuple, src_pid)):
        keys_src.setdefault(key, []).append(k)
    for key, si in keys_src.items():
        ri = keys_ref.get(key)
        if not ri:
            continue
        si, ri = np.asarray(si), np.asarray(ri)
        R = ref_uv[ri].reshape(-1, 4)
        if key[0] == key[1]:  # same panel: either end order
            R = np.concatenate([R, ref_uv[ri][:, ::-1].reshape(-1, 4)])
        S = src_uv[si].reshape(-1, 4)
        tree = cKDTree(R)
        cand = tree.query_ball_point(S, r=tol * np.sqrt(2.0) + 1e-12)
        for k, c in enumerate(cand):
            if not c:
                continue
            d = R[c] - S[k]
            ok = (np.hypot(d[:, 0], d[:, 1]) <= tol) & (np.hypot(d[:, 2], d[:, 3]) <= tol)
            hit[si[k]] = bool(ok.any())
    return hit


def stitch_f1(pred: Garment, gt: Garment, tol: float = 0.01) -> dict[str, float]:
    """Curve-seam Stitch-F1 of ``pred`` against ``gt`` (matching rule: module docstring)."""
    pp, pu = _stitch_rows(pred)
    gp, gu = _stitch_rows(gt)
    tp_p = _matched(pp, pu, gp, gu, tol)
    tp_g = _matched(gp, gu, pp, pu, tol)
    prec = float(tp_p.mean()) if len(tp_p) else 0.0
    rec = float(tp_g.mean()) if len(tp_g) else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"precision": prec, "recall": rec, "f1": f1, "pred": int(len(pp)), "gt": int(len(gp)), "tol_m": tol}


def area_ratios(g: Garment) -> np.ndarray:
    """Per-triangle 2D/3D area ratio ``(f,)`` over the whole garment (triangles with zero 3D area dropped)."""
    r = []
    for p in g.panels:
        a2, a3 = triangle_areas_2d(p.uv, p.faces), triangle_areas_3d(p.xyz, p.faces)
        ok = a3 > 0
        r.append(a2[ok] / a3[ok])
    return np.concatenate(r) if r else np.zeros(0)


def area_ratio_stats(g: Garment) -> dict[str, Any]:
    """``median``, ``p95_abs_dev`` (95th percentile of ``|ratio - 1|``) of per-triangle ratios; ``panels``."""
    r = area_ratios(g)
    return {
        "median": float(np.median(r)) if len(r) else float("nan"),
        "p95_abs_dev": float(np.percentile(np.abs(r - 1.0), 95)) if len(r) else float("nan"),
        "panels": {p.id: float(p.area_2d / p.area_3d) for p in g.panels},
    }


def reconstruction_report(source: Garment, recon: Garment, *, iou_resolution: int = 512,
                          stitch_tol: float | Sequence[float] = 0.01, chamfer_samples: int = 20000) -> dict[str, Any]:
    """All figures of one reconstruction as a JSON-able dict."""
    iou = panel_iou(source, recon, iou_resolution)
    tols = [stitch_tol] if np.isscalar(stitch_tol) else list(stitch_tol)
    return {
        "panel_iou_mean": float(np.mean(list(iou.values()))),
        "panel_iou_min": float(np.min(list(iou.values()))),
        "panel_iou": iou,
        **chamfer_mm(source, recon, chamfer_samples),
        "stitch_f1": {f"{t:g}": stitch_f1(recon, source, t) for t in tols},
        "area_ratio": area_ratio_stats(recon),
        "area_ratio_source": area_ratio_stats(source),
        "panels": len(recon.panels), "source_panels": len(source.panels),
        "vertices": recon.n_vertices, "stitches": int(len(recon.stitches)),
    }
