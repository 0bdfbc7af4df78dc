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


_TT = np.linspace(0.0, 1.0, 129)
_BT = np.c_[(1 - _TT) ** 3, 3 * _TT * (1 - _TT) ** 2, 3 * _TT**2 * (1 - _TT), _TT**3]  # (129, 4) Bernstein


def _fit_bezier(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Cubic Bezier with ends ``pts[0]``, ``pts[-1]`` fitted to ``pts (m, 2)``: ``(ctrl (4, 2), max error)``.

    Least squares for the two inner control points at chord-length parameters, then two rounds of
    reparameterisation (each sample's nearest parameter on a dense evaluation); the error is the largest
    distance (m) from a sample to the dense curve.
    """
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    t = np.r_[0.0, np.cumsum(d)] / max(d.sum(), 1e-15)
    P0, P3 = pts[0], pts[-1]
    for it in range(3):
        b0, b1, b2, b3 = (1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3
        sol, *_ = np.linalg.lstsq(np.c_[b1, b2], pts - np.outer(b0, P0) - np.outer(b3, P3), rcond=None)
        ctrl = np.vstack([P0, sol, P3])
        d2 = ((pts[:, None] - (_BT @ ctrl)[None]) ** 2).sum(-1)  # (m, 129)
        if it == 2:
            break
        t = _TT[d2.argmin(1)]
        t[0], t[-1] = 0.0, 1.0
    return ctrl, float(np.sqrt(d2.min(1).max()))


def _rigid(uv: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Proper rotation ``R (3, 3)`` and ``t (3,)`` minimising ``|R [u, v, 0] + t - xyz|``."""
    X = np.c_[uv, np.zeros(len(uv))]
    cx, cy = X.mean(0), xyz.mean(0)
    H = (X - cx).T @ (xyz - cy)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cy - R @ cx


def _parts_needed(loop, lo: float, hi: float, tol: float, max_parts: int = 16) -> int:
    """Smallest power of two ``m`` such that each of ``m`` equal arc-length parts of ``[lo, hi]`` is a cubic
    Bezier within ``tol`` (m) of the curve (capped at ``max_parts``)."""
    m = 1
    while m < max_parts:
        edges = np.linspace(lo, hi, m + 1)
        if all(_fit_bezier(loop.at(np.linspace(a, b, 33)))[1] <= tol for a, b in zip(edges[:-1], edges[1:])):
            return m
        m *= 2
    return m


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
    # parts per piece: a seam's two pieces get the same count
    parts: dict[tuple[int, int, int], int] = {}
    for pc in res.pieces:
        if pc.seam is not None and pc.loop == 0:
            parts[pc.seam] = _parts_needed(loops[pc.panel][0], pc.lo, pc.hi, bezier_tol)
    for key in list(parts):
        other = (key[0], key[1], 1 - key[2])
        m = max(parts[key], parts.get(other, 1))
        parts[key] = m
        if other in parts:
            parts[other] = m
    panels: dict[str, Any] = {}
    edge_of: dict[tuple[int, int, int], list[tuple[str, int]]] = {}  # (seam, sub, side) -> edges, loop order
    order = []
    for k, L in enumerate(loops):
        gi = int(gidx[k])
        if gi < 0:
            continue
        p = g.panels[gi]
        loop = L[0]
        spans: list[tuple[float, float, tuple[int, int, int] | None]] = []
        for pc in (pc for pc in res.pieces if pc.panel == k and pc.loop == 0):
            m = parts[pc.seam] if pc.seam is not None else _parts_needed(loop, pc.lo, pc.hi, bezier_tol)
            cut = np.linspace(pc.lo, pc.hi, m + 1)
            spans += [(a, b, pc.seam) for a, b in zip(cut[:-1], cut[1:])]
        verts, edges = [], []
        for e, (lo, hi, tag) in enumerate(spans):
            pts = loop.at(np.linspace(lo, hi, 33))
            verts.append(pts[0])
            edge: dict[str, Any] = {"endpoints": [e, (e + 1) % len(spans)]}
            chord = pts[-1] - pts[0]
            cl = float(np.linalg.norm(chord))
            perp = np.array([-chord[1], chord[0]])
            dev = float(np.abs((pts - pts[0]) @ perp).max() / max(cl, 1e-15))
            if dev > straight_tol and cl > 1e-9:
                ctrl, _ = _fit_bezier(pts)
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
