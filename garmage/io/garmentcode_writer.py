"""Write a garment as a GarmentCode-style JSON specification (what :mod:`garmage.io.garmentcode` reads).

What is written (``properties.units_in_meter = 100``, centimetres; ``curvature_coords = "relative"``):

* one panel per garment panel, named after its id, with the outer outline only (GarmentCode panels have no
  holes): ``vertices`` are the outline's break points in the panel's own pattern frame; ``edges`` follow the
  outline (counter-clockwise), one or more per *piece* of the seam-aware resampling
  (:func:`garmage.postprocess.seams.resample_boundary`): corners and seam ends split edges, so each seam
  joins whole edges. An edge whose curve leaves its chord by more than ``straight_tol`` gets a cubic Bezier
  ``curvature`` fitted by least squares with fixed ends (control points in GarmentCode's relative form
  ``start + a (end - start) + b perp``); a piece one cubic cannot follow within ``bezier_tol`` is split
  into 2, 4, ... equal arc-length edges, the two sides of a seam alike;
* ``translation`` (cm) and ``rotation`` (extrinsic xyz Euler degrees) of the rigid placement that best maps
  ``(u, v, 0)`` onto the panel's 3D vertices (Kabsch, proper rotation): GarmentCode's flat placement, not
  the drape;
* one stitch per sub-seam part, ``[{"panel", "edge"}, {"panel", "edge"}]``, plus GarmentCode's third entry
  ``"right_wrong"`` when both edges run the same way (GarmentCode pairs the first edge's end with the
  second's start otherwise);
* per panel ``"garmage_label"`` and at the top ``"garmage"`` (id, category, caption): ignored by GarmentCode.

From a :class:`~garmage.postprocess.assemble.Reconstruction` the vectorised curves and seams are used as
they are; from a plain :class:`~garmage.garment.Garment` they are derived from its mesh: the longest
boundary loop of each panel, vectorised with the same corner filter, and its vertex stitches clustered into
seams (:func:`pattern_from_garment`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from garmage.garment import Garment
from garmage.io.atomic import atomic_write_json

__all__ = ["pattern_from_garment", "garment_to_spec", "write_garmentcode"]

UNITS = 100.0


def _signed_area(p: np.ndarray) -> float:
    return 0.5 * float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(np.roll(p[:, 0], -1), p[:, 1]))


def pattern_from_garment(g: Garment, *, corner_angle: float = 30.0):
    """Vectorised outer outlines and seams of a meshed garment.

    Returns ``(loops, seams, resampled, garment_index)`` as in
    :class:`~garmage.postprocess.assemble.Reconstruction` (one loop per panel, all panels kept).
    """
    from garmage.postprocess.seams import (cluster_seams, locate_ends, resample_boundary, resolve_overlaps,
                                           snap_to_corners)
    from garmage.postprocess.vectorize import vectorize_loop

    loops, edge = [], []
    for p in g.panels:
        b = p.boundary[0]
        pts = p.uv[b]
        if _signed_area(pts) < 0:
            pts = pts[::-1]
        e = float(np.median(np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)))
        edge.append(e)
        loops.append([vectorize_loop(pts, step=e / 2.0, window=3.0 * e, corner_angle=corner_angle)])
    e_med = float(np.median(edge))
    lengths = {(i, 0): L[0].length for i, L in enumerate(loops)}
    corners = {(i, 0): L[0].corner_params() for i, L in enumerate(loops)}
    seams = []
    st = g.stitches
    if len(st):
        uv = np.stack([np.stack([g.panels[int(i)].uv[int(v)] for i, v in row]) for row in st.tolist()])
        panel = st[..., 0]
        lp, s, ok = locate_ends(panel, uv, loops, 0.5 * e_med)
        ok = ok.all(1)
        seams = cluster_seams(panel[ok], lp[ok], s[ok], lengths, min_gap=1.5 * e_med)
        seams = snap_to_corners(seams, corners, lengths, e_med)
        seams = resolve_overlaps(seams, lengths, 0.5 * e_med)
    res = resample_boundary(loops, seams, e_med, snap=e_med)
    return loops, seams, res, np.arange(len(g.panels))


_TT = np.linspace(0.0, 1.0, 65)
_BT = np.c_[(1 - _TT) ** 3, 3 * _TT * (1 - _TT) ** 2, 3 * _TT**2 * (1 - _TT), _TT**3]  # (65, 4) Bernstein


def _fit_bezier_batch(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Beziers with fixed ends fitted to ``pts (P, m, 2)``: ``(ctrl (P, 4, 2), max error (P,))``.

    Least squares for the two inner control points at chord-length parameters, then one round of
    reparameterisation (each sample's nearest parameter on a dense evaluation); the error is the largest
    distance (m) from a sample to the dense curve. Vectorised over the ``P`` curves.
    """
    d = np.linalg.norm(np.diff(pts, axis=1), axis=2)  # (P, m-1)
    t = np.concatenate([np.zeros((len(pts), 1)), np.cumsum(d, 1)], 1) / np.maximum(d.sum(1, keepdims=True), 1e-15)
    P0, P3 = pts[:, 0], pts[:, -1]
    for it in range(2):
        b0, b1, b2, b3 = (1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3
        A = np.stack([b1, b2], -1)  # (P, m, 2)
        Y = pts - b0[..., None] * P0[:, None] - b3[..., None] * P3[:, None]
        AtA = np.einsum("pki,pkj->pij", A, A) + 1e-12 * np.eye(2)
        sol = np.linalg.solve(AtA, np.einsum("pki,pkj->pij", A, Y))  # (P, 2, 2)
        ctrl = np.concatenate([P0[:, None], sol, P3[:, None]], 1)
        dense = np.einsum("tk,pkd->ptd", _BT, ctrl)  # (P, 65, 2)
        d2 = ((pts[:, :, None] - dense[:, None]) ** 2).sum(-1)  # (P, m, 65)
        if it == 1:
            break
        t = _TT[d2.argmin(2)]
        t[:, 0], t[:, -1] = 0.0, 1.0
    return ctrl, np.sqrt(d2.min(2).max(1))


def _fit_bezier(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """One curve: ``pts (m, 2)`` -> ``(ctrl (4, 2), max error)`` (see :func:`_fit_bezier_batch`)."""
    c, e = _fit_bezier_batch(np.asarray(pts, np.float64)[None])
    return c[0], float(e[0])


def _rigid(uv: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Proper rotation ``R (3, 3)`` and ``t (3,)`` minimising ``|R [u, v, 0] + t - xyz|``."""
    X = np.c_[uv, np.zeros(len(uv))]
    cx, cy = X.mean(0), xyz.mean(0)
    H = (X - cx).T @ (xyz - cy)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cy - R @ cx


def _parts_needed(loop, spans: list[tuple[float, float]], tol: float, max_parts: int = 16) -> list[int]:
    """For each ``(lo, hi)`` of ``loop``, the smallest power of two ``m`` such that each of ``m`` equal
    arc-length parts is a cubic Bezier within ``tol`` (m) of the curve (capped at ``max_parts``)."""
    need = [max_parts] * len(spans)
    todo = list(range(len(spans)))
    m = 1
    while todo and m < max_parts:
        pts, owner = [], []
        for k in todo:
            lo, hi = spans[k]
            cut = np.linspace(lo, hi, m + 1)
            for a, b in zip(cut[:-1], cut[1:]):
                pts.append(loop.at(np.linspace(a, b, 17)))
                owner.append(k)
        _, err = _fit_bezier_batch(np.stack(pts))
        bad = {k for k, e in zip(owner, err) if e > tol}
        for k in todo:
            if k not in bad:
                need[k] = m
        todo = [k for k in todo if k in bad]
        m *= 2
    return need


def garment_to_spec(g: Garment, pattern=None, *, straight_tol: float = 5e-4, bezier_tol: float = 1e-3,
                    corner_angle: float = 30.0) -> dict[str, Any]:
    """The GarmentCode JSON object of ``g`` (layout: module docstring).

    Parameters
    ----------
    g : Garment
    pattern : Reconstruction or tuple, optional
        The vectorised outlines and seams: a :class:`~garmage.postprocess.assemble.Reconstruction` of ``g``
        or the tuple of :func:`pattern_from_garment`; derived from ``g`` when None.
    straight_tol : float
        Largest deviation (m) from the chord for an edge written as a straight line.
    bezier_tol : float
        Largest deviation (m) of a written cubic Bezier from the curve: a piece that one cubic cannot follow
        is split into 2, 4, ... equal arc-length edges (both sides of a seam alike, so every part is still
        one edge-to-edge stitch).
    """
    from scipy.spatial.transform import Rotation

    if pattern is None:
        pattern = pattern_from_garment(g, corner_angle=corner_angle)
    if hasattr(pattern, "resampled"):
        loops, res, gidx = pattern.loops, pattern.resampled, pattern.garment_index
    else:
        loops, _, res, gidx = pattern
    # parts per piece (a seam's two pieces get the same count)
    parts: dict[tuple[int, int, int], int] = {}  # (panel, loop, piece index) -> parts
    for k, L in enumerate(loops):
        pcs = [(j, pc) for j, pc in enumerate(res.pieces) if pc.panel == k and pc.loop == 0]
        for (j, _), m in zip(pcs, _parts_needed(L[0], [(pc.lo, pc.hi) for _, pc in pcs], bezier_tol)):
            parts[j] = m
    by_tag: dict[tuple[int, int, int], int] = {}
    for j, pc in enumerate(res.pieces):
        if pc.seam is not None and j in parts:
            by_tag[pc.seam] = parts[j]
    for j, pc in enumerate(res.pieces):
        if pc.seam is not None and j in parts:
            parts[j] = max(parts[j], by_tag.get((pc.seam[0], pc.seam[1], 1 - pc.seam[2]), 1))
    # every written edge: (panel k, lo, hi, seam tag); fitted in one batch
    spans: dict[int, list[tuple[float, float, tuple[int, int, int] | None]]] = {}
    for j, pc in enumerate(res.pieces):
        if pc.loop != 0 or int(gidx[pc.panel]) < 0:
            continue
        cut = np.linspace(pc.lo, pc.hi, parts[j] + 1)
        spans.setdefault(pc.panel, []).extend((a, b, pc.seam) for a, b in zip(cut[:-1], cut[1:]))
    keys = [(k, e) for k in spans for e in range(len(spans[k]))]
    samples = np.stack([loops[k][0].at(np.linspace(spans[k][e][0], spans[k][e][1], 17)) for k, e in keys])
    ctrls, _ = _fit_bezier_batch(samples)
    fit = {key: (samples[n], ctrls[n]) for n, key in enumerate(keys)}
    panels: dict[str, Any] = {}
    edge_of: dict[tuple[int, int, int], list[tuple[str, int]]] = {}  # (seam, sub, side) -> edges, loop order
    order = []
    for k in spans:
        p = g.panels[int(gidx[k])]
        verts, edges = [], []
        for e, (lo, hi, tag) in enumerate(spans[k]):
            pts, ctrl = fit[(k, e)]
            verts.append(pts[0])
            edge: dict[str, Any] = {"endpoints": [e, (e + 1) % len(spans[k])]}
            chord = pts[-1] - pts[0]
            cl = float(np.linalg.norm(chord))
            perp = np.array([-chord[1], chord[0]])
            dev = float(np.abs((pts - pts[0]) @ perp).max() / max(cl, 1e-15))
            if dev > straight_tol and cl > 1e-9:
                rel = [[float((c - pts[0]) @ chord / cl**2), float((c - pts[0]) @ perp / cl**2)] for c in ctrl[1:3]]
                edge["curvature"] = {"type": "cubic", "params": rel}
            edges.append(edge)
            if tag is not None:
                edge_of.setdefault(tag, []).append((p.id, e))
        R, t = _rigid(p.uv, p.xyz)
        panels[p.id] = {
            "translation": (t * UNITS).tolist(),
            "rotation": Rotation.from_matrix(R).as_euler("xyz", degrees=True).tolist(),
            "vertices": (np.asarray(verts) * UNITS).tolist(),
            "edges": edges,
            "garmage_label": p.label,
        }
        order.append(p.id)
    stitches = []
    for si, (sm, subs) in enumerate(res.sub_seams):
        for k, (a0, a1, b0, b1) in enumerate(subs):
            ea, eb = edge_of.get((si, k, 0)), edge_of.get((si, k, 1))
            if ea is None or eb is None or len(ea) != len(eb):
                continue  # a seam on a hole: GarmentCode panels have none
            same = b1 > b0  # B runs the same way as A
            for j in range(len(ea)):
                pb = eb[j] if same else eb[len(eb) - 1 - j]
                st: list[Any] = [{"panel": ea[j][0], "edge": ea[j][1]}, {"panel": pb[0], "edge": pb[1]}]
                if same:
                    st.append("right_wrong")  # GarmentCode pairs end-to-start unless told otherwise
                stitches.append(st)
    return {
        "pattern": {"panels": panels, "stitches": stitches, "panel_order": order},
        "properties": {"units_in_meter": UNITS, "curvature_coords": "relative"},
        "garmage": {"id": g.id, "category": g.meta.category, "caption": g.meta.caption, "source": g.meta.source},
    }


def write_garmentcode(g: Garment, path: str | os.PathLike, pattern=None, **kw) -> Path:
    """Write ``g`` as ``path`` (atomically; name it ``<id>_specification.json`` for GarmentCode tools)."""
    path = Path(path)
    atomic_write_json(path, garment_to_spec(g, pattern, **kw))
    return path
