"""Garmage (+ point stitches) -> simulation-ready :class:`~garmage.garment.Garment` (paper §5.3).

Per panel: sub-pixel contours (:mod:`.contours`) -> corners and B-spline edges (:mod:`.vectorize`); the
point stitches (panel–pixel domain, :mod:`garmage.garmage_image`) are decoded to pattern positions,
projected onto the outlines and clustered into curve-to-curve seams (:mod:`.seams`); every outline is
resampled at the particle distance with equal point counts on both sides of each seam; each panel is
meshed by constrained Delaunay and lifted to 3D by bilinear sampling of its image (:mod:`.mesh`). The
result is validated by :class:`~garmage.garment.Garment` itself, so every writer works on it.

Scales (all derived from the data, none hard-coded in pixels of one resolution): ``px`` is a panel's
largest pixel side ``max(w, h) / R``; contours are resampled at ``px / 2``, the corner filter window is
``window_px * px``; stitch ends farther than ``max_stitch_dist_px * px`` from the outline are dropped; the
chaining gap is at least ``3 * median px`` and seam ends snap to corners within ``max(2 * median px,
particle_distance)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from garmage.garment import LABELS, MIN_PANEL_AREA, Garment, GarmentMeta, Panel, dedupe_stitches
from garmage.frames import frame_of
from garmage.garmage_image import Garmage
from garmage.mesh import compact, triangle_areas_2d, triangle_areas_3d
from garmage.postprocess.contours import panel_contours, pixels_to_pattern
from garmage.postprocess.mesh import MeshError, lift_to_3d, triangulate_panel
from garmage.postprocess.seams import (Resampled, Seam, cluster_seams, locate_ends, resample_boundary,
                                       resolve_overlaps, snap_to_corners)
from garmage.postprocess.vectorize import Loop, vectorize_loop
from garmage.triangulate import TriangulationError, check_triangle_budget, edge_area_bound

#: Triangles one garment may use in total: each panel's CDT is refused before it runs when it would exceed
#: what is left (a real garment at a 10 mm particle distance has ~10-60k; a diverged generator's panels
#: metres wide would otherwise run the process out of memory). A refused panel is reported as skipped.
MAX_GARMENT_TRIANGLES = 3_000_000

#: The paper's particle distance (m).
PAPER_PARTICLE_DISTANCE = 0.006


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """What :func:`reconstruct` produced.

    garment : Garment
    source_index : (k,) int64 — Garmage panel index of each garment panel (empty panels are skipped)
    loops : list (per outlined panel) of list of Loop — the vectorised outlines
    seams : list of Seam — in outlined-panel indices
    resampled : Resampled — the seam-aware boundary (pieces, sub-seams), outlined-panel indices
    garment_index : (n_outlined,) int64 — garment panel index of each outlined panel (-1: not meshed)
    skipped : list of (int, str) — Garmage panels left out and why
    timings : dict — seconds per step
    """

    garment: Garment
    source_index: np.ndarray
    loops: list[list[Loop]]
    seams: list[Seam]
    resampled: Resampled
    garment_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    skipped: list[tuple[int, str]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


def decode_stitch_points(stitches: np.ndarray, g: Garmage) -> tuple[np.ndarray, np.ndarray]:
    """Panel–pixel stitches ``(M, 2, 2)`` -> panel index ``(M, 2) int64`` and pattern uv ``(M, 2, 2)`` metres."""
    s = np.asarray(stitches, np.float64).reshape(-1, 2, 2)
    R = g.resolution
    panel = np.clip(np.floor(s[..., 0]), 0, max(g.n_panels - 1, 0)).astype(np.int64)
    q = np.clip(s - panel[..., None], 0.0, 1.0)  # (col, row) / R
    uv = np.zeros(s.shape)
    for i in np.unique(panel):
        m = panel == i
        uv[m] = pixels_to_pattern(q[m][:, ::-1] * R - 0.5, frame_of(g, int(i)), R)
    return panel, uv


def reconstruct(g: Garmage, stitches: np.ndarray | None = None, *, particle_distance: float, min_angle: float,
                alpha_threshold: float = 0.5, valid_alpha: float = 0.0, corner_angle: float = 30.0,
                window_px: float = 3.0, boundary_nearest: bool = False, gap_factor: float = 3.5,
                min_stitches: int = 2, max_stitch_dist_px: float = 3.0) -> Reconstruction:
    """Rebuild a garment from a Garmage and point stitches.

    Parameters
    ----------
    g : Garmage
    stitches : (M, 2, 2) float, optional
        Point stitches in the panel–pixel domain (default ``g.stitches``; e.g. the Jigsaw's output).
    particle_distance : float
        Boundary point spacing and target triangle edge (m); the paper uses 6 mm.
    min_angle : float
        Triangle's minimum-angle quality bound (degrees, <= 34).
    alpha_threshold : float
        Contour iso-level.
    valid_alpha : float
        Inside threshold (:func:`garmage.garmage_image.inside`) of the pixels that hold 3D geometry for the
        lift: ``TOUCHED = 0`` on ground-truth Garmages, ``INSIDE = 0.5`` on generated, soft ones.
    corner_angle, window_px : float
        Corner filter threshold (degrees) and window (pixels), :mod:`.vectorize`.
    boundary_nearest : bool
        Outline vertices take the nearest valid pixel instead of the affine extrapolation of the clean
        interior (:func:`.mesh.lift_to_3d`; the nearest pixel pulls the outline inwards by ~1/4 pixel).
    gap_factor, min_stitches : float, int
        Seam chaining (:func:`.seams.cluster_seams`).
    max_stitch_dist_px : float
        Stitch ends farther than this from their panel's outline are dropped.
    """
    if not particle_distance > 0:
        raise ValueError(f"particle_distance must be > 0 m, got {particle_distance}")
    t = {"contours": 0.0, "vectorize": 0.0}
    t0 = time.perf_counter()
    loops: list[list[Loop]] = []
    kept: list[int] = []
    px_of: list[float] = []
    skipped: list[tuple[int, str]] = []
    max_area = edge_area_bound(particle_distance)                   # the CDT's area bound (.mesh)
    est_budget = MAX_GARMENT_TRIANGLES
    where = [f"panel {g.panel_ids[i] if i < len(g.panel_ids) else i!r}" for i in range(g.n_panels)]
    for i in range(g.n_panels):
        a = time.perf_counter()
        fr = frame_of(g, i)
        pc = panel_contours(g.images[i, ..., 3], fr, threshold=alpha_threshold)
        b = time.perf_counter()
        t["contours"] += b - a
        if pc is None:
            skipped.append((i, f"no pixel with alpha >= {alpha_threshold}"))
            continue
        try:   # before seams are resampled: a huge panel would give its seam partners as many points
            est_budget -= int(check_triangle_budget(pc.outer, max_area, est_budget, where[i]))
        except TriangulationError as e:
            skipped.append((i, str(e)))
            continue
        px = float(pc.pixel_size.max())
        kw = dict(step=px / 2.0, window=window_px * px, corner_angle=corner_angle)
        loops.append([vectorize_loop(pc.outer, **kw)] + [vectorize_loop(h, hole=True, **kw) for h in pc.holes])
        kept.append(i)
        px_of.append(px)
        t["vectorize"] += time.perf_counter() - b
    if not kept:
        raise ValueError(f"Garmage {g.id!r}: no panel has a pixel with alpha >= {alpha_threshold}")
    px_med = float(np.median(px_of))

    a = time.perf_counter()
    st = np.asarray(g.stitches if stitches is None else stitches, np.float64).reshape(-1, 2, 2)
    remap = np.full(g.n_panels, -1, np.int64)
    remap[kept] = np.arange(len(kept))
    seams: list[Seam] = []
    lengths = {(pi, li): L.length for pi, pl in enumerate(loops) for li, L in enumerate(pl)}
    corners = {(pi, li): L.corner_params() for pi, pl in enumerate(loops) for li, L in enumerate(pl)}
    snap = max(2.0 * px_med, particle_distance)
    if len(st):
        panel, uv = decode_stitch_points(st, g)
        panel = remap[panel]
        keep = (panel >= 0).all(1)
        panel, uv = panel[keep], uv[keep]
        lp, s, ok = locate_ends(panel, uv, loops, max_stitch_dist_px * np.asarray(px_of))
        ok = ok.all(1)
        seams = cluster_seams(panel[ok], lp[ok], s[ok], lengths, min_gap=3.0 * px_med, gap_factor=gap_factor,
                              min_stitches=min_stitches)
        seams = snap_to_corners(seams, corners, lengths, snap)
        seams = resolve_overlaps(seams, lengths, particle_distance)
    res = resample_boundary(loops, seams, particle_distance, snap=snap)
    t["seams"] = time.perf_counter() - a

    a = time.perf_counter()
    panels: list[Panel] = []
    vmap: list[np.ndarray] = []
    t_lift = 0.0
    final_index = np.full(len(kept), -1, np.int64)
    budget = MAX_GARMENT_TRIANGLES
    for k, i in enumerate(kept):
        bnd = res.boundary[k]
        nb = sum(len(x) for x in bnd)
        try:
            uv, faces = triangulate_panel(bnd, max_edge=particle_distance, min_angle=min_angle,
                                          where=where[i], max_triangles=budget)
            budget -= len(faces)
        except MeshError as e:
            skipped.append((i, str(e)))
            vmap.append(np.full(nb, -1, np.int64))
            continue
        used, faces = compact(faces, len(uv))
        m = np.full(len(uv), -1, np.int64)
        m[used] = np.arange(len(used))
        uv = uv[used]
        b = time.perf_counter()
        fr = frame_of(g, i)
        xyz = lift_to_3d(uv, g.images[i], fr, valid_alpha=valid_alpha,
                         nearest=(used < nb) if boundary_nearest else None)
        t_lift += time.perf_counter() - b
        if triangle_areas_2d(uv, faces).sum() < MIN_PANEL_AREA or triangle_areas_3d(xyz, faces).sum() < MIN_PANEL_AREA:
            skipped.append((i, "degenerate after meshing"))
            vmap.append(np.full(nb, -1, np.int64))
            continue
        ang = float(g.warp_angle[i])
        lab = int(g.labels[i])
        pid = g.panel_ids[i] if i < len(g.panel_ids) else f"panel_{i}"
        final_index[k] = len(panels)
        panels.append(Panel(pid, LABELS[lab] if 0 <= lab < len(LABELS) else "unknown", uv, xyz, faces,
                            np.array([np.sin(ang), np.cos(ang)])))
        vmap.append(m)
    t["mesh"] = time.perf_counter() - a - t_lift
    t["lift"] = t_lift
    if not panels:
        raise ValueError(f"Garmage {g.id!r}: no panel could be meshed")
    vst = res.stitches
    if len(vst):  # outlined-panel vertex numbering -> final garment (dropped panels, compacted vertices)
        pk = final_index[vst[..., 0]]  # (m, 2)
        vk = np.full(pk.shape, -1, np.int64)
        for e in range(2):
            for k in np.unique(vst[:, e, 0]):
                sel = vst[:, e, 0] == k
                if final_index[k] >= 0:
                    vk[sel, e] = vmap[k][vst[sel, e, 1]]
        good = (pk >= 0).all(1) & (vk >= 0).all(1)
        vst = dedupe_stitches(np.stack([pk, vk], -1)[good])
    meta = GarmentMeta(category=g.category, caption=g.caption, source=f"garmage:{g.id}",
                       attributes={"particle_distance": float(particle_distance), "min_angle": float(min_angle),
                                   "n_seams": len(seams), "resolution": g.resolution})
    garment = Garment(g.id or "garment", tuple(panels), vst, meta, max(len(panels), 32))
    t["total"] = time.perf_counter() - t0
    src = np.asarray(kept, np.int64)[final_index >= 0]
    return Reconstruction(garment, src, loops, seams, res, final_index, skipped, t)


def garment_from_garmage(g: Garmage, stitches: np.ndarray | None = None, *, particle_distance: float,
                         min_angle: float, alpha_threshold: float = 0.5, **kw) -> Garment:
    """:func:`reconstruct` and return only the :class:`~garmage.garment.Garment`."""
    return reconstruct(g, stitches, particle_distance=particle_distance, min_angle=min_angle,
                       alpha_threshold=alpha_threshold, **kw).garment
