"""Boundary points of noisy Garmages (:func:`extract_smoothed_boundary_points`) and sewing labels carried
onto them.

Carry sewing labels from a Garmage's ground-truth boundary points to points re-extracted from another
version of the same garment (a VAE round trip, a generated Garmage of known origin), pure numpy + scipy.

Rule (per panel, in the panel's normalised pixel domain ``uv``, where both versions share a frame):

* a target point takes the labels of the **nearest source point of its own panel** (the nearest position
  along that panel's loops); when that source point is farther than ``max_px`` pixels the target point is
  unlabelled (not sewing, no partner) — the decoded outline strayed from every true seam;
* a target point whose source point ``s`` is sewing with partner ``t`` (on panel ``q``) gets as partner
  the target point of panel ``q`` nearest to ``uv[t]`` (again within ``max_px``; else it is unlabelled).

This is how the held-out evaluation on noisy Garmages gets its ground truth: the stitches of the clean
garment, moved onto the outline the model actually sees.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["transfer_sewing_labels", "extract_smoothed_boundary_points"]


def _arr(points: Any, name: str) -> np.ndarray:
    return np.asarray(points[name] if isinstance(points, dict) else getattr(points, name))


def transfer_sewing_labels(source: Any, target: Any, resolution: int, *,
                           max_px: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Sewing labels of ``target`` carried over from ``source`` (see the module docstring).

    Parameters
    ----------
    source : points-like
        Labelled boundary points (attributes or keys ``uv (n, 2)``, ``panel (n,)``, ``sewing (n,)``,
        ``partner (n,)`` as :class:`garmage.modalities.boundary.BoundaryPoints`).
    target : points-like
        Unlabelled points of the same garment: ``uv (m, 2)``, ``panel (m,)``.
    resolution : int
        Pixels per panel side ``R`` (``max_px`` is converted to ``uv`` units as ``max_px / R``).
    max_px : float
        Largest source–target distance (pixels) a label travels.

    Returns
    -------
    sewing : (m,) bool
    partner : (m,) int64
        Index into ``target`` of each point's partner, ``-1`` where none.
    """
    from scipy.spatial import cKDTree

    s_uv, s_panel = _arr(source, "uv").astype(np.float64), _arr(source, "panel").astype(np.int64)
    s_sew, s_partner = _arr(source, "sewing").astype(bool), _arr(source, "partner").astype(np.int64)
    t_uv, t_panel = _arr(target, "uv").astype(np.float64), _arr(target, "panel").astype(np.int64)
    m = len(t_uv)
    if not resolution > 0:
        raise ValueError(f"transfer_sewing_labels: resolution must be > 0, got {resolution}")
    tol = float(max_px) / float(resolution)
    src_of = np.full(m, -1, np.int64)                  # nearest source point of the same panel
    for p in np.unique(t_panel):
        ti, si = np.flatnonzero(t_panel == p), np.flatnonzero(s_panel == p)
        if len(si) == 0:
            continue
        d, k = cKDTree(s_uv[si]).query(t_uv[ti])
        src_of[ti] = np.where(d <= tol, si[k], -1)
    trees = {int(p): (cKDTree(t_uv[t_panel == p]), np.flatnonzero(t_panel == p)) for p in np.unique(t_panel)}
    sewing = np.zeros(m, bool)
    partner = np.full(m, -1, np.int64)
    cand = np.flatnonzero(src_of >= 0)
    cand = cand[s_sew[src_of[cand]] & (s_partner[src_of[cand]] >= 0)]
    if len(cand):
        tgt_src = s_partner[src_of[cand]]                 # source partner of each candidate
        q = s_panel[tgt_src]
        for p in np.unique(q):
            if int(p) not in trees:
                continue
            tree, idx = trees[int(p)]
            sel = np.flatnonzero(q == p)
            d, k = tree.query(s_uv[tgt_src[sel]])
            ok = d <= tol
            partner[cand[sel[ok]]] = idx[k[ok]]
    partner[partner == np.arange(m)] = -1
    sewing = partner >= 0
    return sewing, partner


def extract_smoothed_boundary_points(g: Any, spacing: float = 0.01, *, threshold: float, smooth_px: int = 2,
                                     min_loop_px: int = 8):
    """Boundary points of a noisy (decoded or generated) Garmage: as
    :func:`garmage.modalities.boundary.extract_boundary_points` (inside mask at ``threshold``, border
    following, lift through xyz and bbox, uniform 3D arc-length resampling), but each loop's 3D positions
    are first averaged over a circular window of ``2 * smooth_px + 1`` boundary pixels — per-pixel xyz noise
    otherwise zig-zags the loop, inflating its 3D arc length (4x more points on a VAE round trip at 1 cm)
    and the noise of every point — and loops of fewer than ``min_loop_px`` pixels (specks of a soft alpha)
    are dropped. ``smooth_px = 0`` and ``min_loop_px = 0`` give the plain extraction.

    g : object with ``images (N, R, R, 4)``, ``bbox (N, 6)``; returns unlabelled ``BoundaryPoints``.
    """
    from garmage.modalities.boundary import BoundaryPoints, _loops, _resample_loop

    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    images, bbox = np.asarray(g.images), np.asarray(g.bbox, np.float64)
    R = images.shape[1]
    w = 2 * int(smooth_px) + 1
    xyz, uv, panel, loop = [], [], [], []
    n_loop = 0
    for i in range(len(images)):
        img = images[i]
        for rc in _loops(img[..., 3], threshold):
            if len(rc) < min_loop_px:
                continue
            p3 = img[rc[:, 0], rc[:, 1], :3].astype(np.float64) * bbox[i, 3:] + bbox[i, :3]
            if w > 1 and len(p3) > w:
                idx = (np.arange(len(p3))[:, None] + np.arange(-(w // 2), w // 2 + 1)[None]) % len(p3)
                p3 = p3[idx].mean(1)
            q = (rc[:, ::-1].astype(np.float64) + 0.5) / R
            a, b = _resample_loop(p3, q, spacing)
            xyz.append(a)
            uv.append(b)
            panel.append(np.full(len(a), i, np.int64))
            loop.append(np.full(len(a), n_loop, np.int64))
            n_loop += 1
    if not xyz:
        z = np.zeros(0, np.int64)
        return BoundaryPoints(np.zeros((0, 3), np.float32), np.zeros((0, 2), np.float32), z, z.copy(),
                              np.zeros(0, bool), z.copy())
    k = sum(len(a) for a in xyz)
    return BoundaryPoints(np.concatenate(xyz).astype(np.float32), np.concatenate(uv).astype(np.float32),
                          np.concatenate(panel), np.concatenate(loop), np.zeros(k, bool), np.full(k, -1, np.int64))
