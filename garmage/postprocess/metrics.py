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
* :func:`generated_report` — a generated garment against the reference of its condition (no shared
  panel ids): Hungarian panel matching on 3D boxes, #Panels, matched Panel-IoU, seam-graph Stitch-F1,
  Chamfer (rules: its docstring).
* :func:`one_piece_fraction` — the share of the garment's vertices in its largest piece, pieces being what
  the triangles and the stitches join (a panel no seam reaches is a loose piece); :data:`ONE_PIECE` is the
  share above which a garment counts as one piece (issue 23's rule: faces + stitches join >= 95 %).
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


def _stitch_rows(g: Garment, attr: str = "uv") -> tuple[np.ndarray, np.ndarray]:
    """Per stitch: sorted panel-id pair key ``(m, 2)`` of str and ends ``(m, 2, D)`` (``attr``: ``uv`` the
    pattern, ``xyz`` the drape) in that key's order."""
    st = g.stitches
    ids = np.array([p.id for p in g.panels], dtype=object)
    uv = np.zeros((len(st), 2, 2 if attr == "uv" else 3))
    for e in range(2):
        for i in np.unique(st[:, e, 0]):
            m = st[:, e, 0] == i
            uv[m, e] = getattr(g.panels[int(i)], attr)[st[m, e, 1]]
    pid = ids[st[..., 0]] if len(st) else np.zeros((0, 2), object)
    swap = pid[:, 0] > pid[:, 1] if len(st) else np.zeros(0, bool)
    pid[swap] = pid[swap][:, ::-1]
    uv[swap] = uv[swap][:, ::-1]
    return pid, uv


def _matched(src_pid, src_uv, ref_pid, ref_uv, tol: float) -> np.ndarray:
    """Per source stitch: does some reference stitch join the same panel pair with both ends within ``tol``?
    ``*_uv`` are the ends ``(m, 2, D)`` in any dimension ``D`` (2: the pattern, 3: the drape)."""
    from scipy.spatial import cKDTree

    hit = np.zeros(len(src_pid), bool)
    if len(src_pid) == 0 or len(ref_pid) == 0:
        return hit
    D = int(np.asarray(src_uv).shape[-1])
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
        R = ref_uv[ri].reshape(len(ri), 2 * D)
        if key[0] == key[1]:  # same panel: either end order
            R = np.concatenate([R, ref_uv[ri][:, ::-1].reshape(len(ri), 2 * D)])
        S = src_uv[si].reshape(len(si), 2 * D)
        tree = cKDTree(R)
        cand = tree.query_ball_point(S, r=tol * np.sqrt(2.0) + 1e-12)
        for k, c in enumerate(cand):
            if not c:
                continue
            d = R[c] - S[k]
            ok = (np.linalg.norm(d[:, :D], axis=1) <= tol) & (np.linalg.norm(d[:, D:], axis=1) <= tol)
            hit[si[k]] = bool(ok.any())
    return hit


def stitch_f1(pred: Garment, gt: Garment, tol: float = 0.01) -> dict[str, float]:
    """Curve-seam Stitch-F1 of ``pred`` against ``gt`` (matching rule: module docstring)."""
    return _stitch_f1_by(pred, gt, tol, "uv")


def _stitch_f1_by(pred: Garment, gt: Garment, tol: float, attr: str) -> dict[str, float]:
    pp, pu = _stitch_rows(pred, attr)
    gp, gu = _stitch_rows(gt, attr)
    tp_p = _matched(pp, pu, gp, gu, tol)
    tp_g = _matched(gp, gu, pp, pu, tol)
    prec = float(tp_p.mean()) if len(tp_p) else 0.0
    rec = float(tp_g.mean()) if len(tp_g) else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"precision": prec, "recall": rec, "f1": f1, "pred": int(len(pp)), "gt": int(len(gp)), "tol_m": tol}


#: a garment is "one piece" when its largest connected piece holds at least this share of its vertices
ONE_PIECE = 0.95


def one_piece_fraction(g: Garment) -> float:
    """Fraction of ``g``'s vertices in its largest connected component of the graph whose edges are the
    triangle edges of every panel and the point-to-point stitches (0 for a garment with no vertices)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = g.n_vertices
    if n == 0:
        return 0.0
    off = g.panel_offsets()
    faces = [p.faces.astype(np.int64) + off[k] for k, p in enumerate(g.panels) if len(p.faces)]
    f = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
    st = g.global_stitches().reshape(-1, 2) if len(g.stitches) else np.zeros((0, 2), np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], st[:, 0]])
    b = np.concatenate([f[:, 1], f[:, 2], st[:, 1]])
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    _, lab = connected_components(graph, directed=False)
    return float(np.bincount(lab).max() / n)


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


def match_panels(a: Garment, b: Garment) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one panel matching of two garments whose panels share no ids (a generated garment against a
    reference): Hungarian assignment on the distance between the panels' 3D bounding boxes
    ``|c_a - c_b| + |s_a - s_b|`` (centre and half-extents, metres). Returns the matched indices
    ``(k,) int64`` into ``a.panels`` and ``b.panels`` (``k = min`` of the two counts)."""
    from scipy.optimize import linear_sum_assignment

    def boxes(g: Garment) -> np.ndarray:
        lo = np.stack([p.xyz.min(0) for p in g.panels])
        hi = np.stack([p.xyz.max(0) for p in g.panels])
        return np.concatenate([(lo + hi) / 2, (hi - lo) / 2], 1)

    ba, bb = boxes(a), boxes(b)
    cost = (np.linalg.norm(ba[:, None, :3] - bb[None, :, :3], axis=-1)
            + np.linalg.norm(ba[:, None, 3:] - bb[None, :, 3:], axis=-1))
    ia, ib = linear_sum_assignment(cost)
    return ia.astype(np.int64), ib.astype(np.int64)


def _warp_frame(p: Panel) -> Panel:
    """``p`` with its pattern rotated warp-up and centred on its 2D bounding box (the panel's own frame)."""
    from garmage.frames import rotation_2d, warp_rotation

    uv = p.uv @ rotation_2d(warp_rotation(p.warp)).T
    uv = uv - (uv.min(0) + uv.max(0)) / 2.0
    return Panel(p.id, p.label, uv, p.xyz, p.faces)


def _pair_set(g: Garment, to_ref: np.ndarray) -> set[tuple[int, int]]:
    """Unordered panel pairs joined by stitches, panels renamed by ``to_ref`` (-1: unmatched, kept apart as
    negative indices so that they never match)."""
    st = g.stitches
    if not len(st):
        return set()
    pi = np.unique(np.sort(st[..., 0], axis=1), axis=0)
    out = set()
    for i, j in pi:
        a = int(to_ref[i]) if to_ref[i] >= 0 else -1 - int(i)
        b = int(to_ref[j]) if to_ref[j] >= 0 else -1 - int(j)
        out.add((min(a, b), max(a, b)))
    return out


def generated_report(gen: Garment, ref: Garment, *, iou_resolution: int = 256, tol_3d: float = 0.03,
                     chamfer_samples: int = 20000) -> dict[str, Any]:
    """A generated garment against the reference garment of its condition (paper Table 2's measures, no ids
    shared): panels matched by :func:`match_panels`, then

    * ``panels_correct`` — 1.0 when the panel counts are equal (the mean over garments is #Panels accuracy);
    * ``panel_iou`` — mean over matched pairs of the pixel IoU of the two patterns, each warp-up and centred
      on its 2D bounding box (:func:`panel_pair_iou`); ``panel_iou_strict`` divides the sum by the larger
      panel count (a missing or extra panel scores 0);
    * ``stitch_f1`` — seam-graph F1: the sets of unordered panel pairs joined by at least one stitch (darts
      as ``(i, i)``), the generated garment's renamed by the matching (a pair with an unmatched panel is a
      false positive); ``stitch_f1_3d`` — point stitches, a generated stitch matching a reference one when
      it joins the matched pair and both ends lie within ``tol_3d`` metres in 3D (either end order);
    * ``chamfer_mm`` — :func:`chamfer_mm` of the two meshes (the paper measures it after a drape).
    """
    ia, ib = match_panels(gen, ref)
    ious = [panel_pair_iou(_warp_frame(gen.panels[i]), _warp_frame(ref.panels[j]), iou_resolution)
            for i, j in zip(ia, ib)]
    to_ref = np.full(len(gen.panels), -1, np.int64)
    to_ref[ia] = ib
    P = _pair_set(gen, to_ref)
    G = _pair_set(ref, np.arange(len(ref.panels)))
    tp = len(P & G)
    prec = tp / len(P) if P else 0.0
    rec = tp / len(G) if G else 0.0
    # 3D point stitches: generated panel ids renamed to the matched reference ids (unmatched: unique names)
    ids = [ref.panels[int(to_ref[k])].id if to_ref[k] >= 0 else f"unmatched-{k}" for k in range(len(gen.panels))]
    renamed = Garment(gen.id, tuple(Panel(ids[k], p.label, p.uv, p.xyz, p.faces, p.warp)
                                    for k, p in enumerate(gen.panels)), gen.stitches, gen.meta, gen.max_panels)
    f3 = _stitch_f1_by(renamed, ref, tol_3d, "xyz")
    n = max(len(gen.panels), len(ref.panels))
    return {
        "panels": len(gen.panels), "reference_panels": len(ref.panels),
        "panels_correct": float(len(gen.panels) == len(ref.panels)),
        "panel_iou": float(np.mean(ious)) if ious else 0.0,
        "panel_iou_strict": float(np.sum(ious) / n) if n else 0.0,
        "stitch_precision": prec, "stitch_recall": rec,
        "stitch_f1": 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0,
        "stitch_f1_3d": f3["f1"], "tol_3d_m": tol_3d,
        **chamfer_mm(gen, ref, chamfer_samples),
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
