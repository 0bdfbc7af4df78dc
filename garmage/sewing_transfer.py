"""Carry sewing labels from a Garmage's ground-truth boundary points to points re-extracted from another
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

__all__ = ["transfer_sewing_labels"]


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
