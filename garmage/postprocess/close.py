"""Closing a generated garment's seams before it is draped: one rigid translation per panel.

A generated Garmage places every panel in 3D by its own ``B`` (box centre and half-extents), so the two
sides of a seam start apart (a median ~6 cm on the CPU default's garments) and the drape check's welding
must pull them together at once. :func:`close_seams` moves each panel by the translation ``t_p`` that makes
its stitched vertices meet their partners, in the least-squares sense with a robust (Cauchy) weight per
stitch, so that a stray stitch to a wrong panel does not drag a panel across the body:

    minimise  sum_k w_k || (x_a + t_pa) - (x_b + t_pb) ||^2  +  reg * sum_p n_p || t_p ||^2

over the stitches ``k = (a, b)`` joining panels ``pa != pb`` (``n_p`` = the panel's stitch count, so a
panel's anchor grows with its seams and a panel without seams stays put). The normal equations are a
``P x P`` system per axis (``P <= 32``), solved a few times with re-weighted stitches (IRLS). Rotations and
shape are left alone (a simplification: a translation cannot close a seam whose sides are turned against
each other; the drape's welding still does the rest). Not in the paper or the release: the paper starts
the drape from the generated Garmage as it is.
"""

from __future__ import annotations

import numpy as np

from garmage.garment import Garment, Panel


def seam_gaps(g: Garment) -> np.ndarray:
    """(m,) float: 3D distance (m) between the two ends of every stitch of ``g``."""
    if not len(g.stitches):
        return np.zeros(0)
    xyz = np.concatenate([p.xyz for p in g.panels])
    st = g.global_stitches()
    return np.linalg.norm(xyz[st[:, 0]] - xyz[st[:, 1]], axis=1)


def panel_translations(g: Garment, *, reg: float = 0.05, scale: float = 0.03, iters: int = 4,
                       max_shift: float = 0.25) -> np.ndarray:
    """(P, 3) float: the robust least-squares translations of :func:`close_seams` (metres).

    reg : anchor weight per stitch of a panel (relative to one stitch's weight);
    scale : Cauchy scale of a stitch's residual (m): a residual of ``scale`` weighs 1/2;
    max_shift : no panel moves farther than this (m).
    """
    P = len(g.panels)
    t = np.zeros((P, 3))
    if not len(g.stitches) or P < 2:
        return t
    xyz = np.concatenate([p.xyz for p in g.panels])
    st = g.global_stitches()
    pa, pb = g.stitches[:, 0, 0].astype(np.int64), g.stitches[:, 1, 0].astype(np.int64)
    cross = pa != pb
    if not cross.any():
        return t
    pa, pb, d = pa[cross], pb[cross], xyz[st[cross, 0]] - xyz[st[cross, 1]]           # (m,), (m, 3)
    n = np.bincount(np.r_[pa, pb], minlength=P).astype(np.float64)
    w = np.ones(len(d))
    for _ in range(iters):
        L = np.zeros((P, P))                                                           # weighted Laplacian
        np.add.at(L, (pa, pa), w)
        np.add.at(L, (pb, pb), w)
        np.add.at(L, (pa, pb), -w)
        np.add.at(L, (pb, pa), -w)
        L[np.diag_indices(P)] += reg * np.maximum(n, 1.0)
        rhs = np.zeros((P, 3))
        np.add.at(rhs, pa, -w[:, None] * d)
        np.add.at(rhs, pb, w[:, None] * d)
        t = np.linalg.solve(L, rhs)
        r = np.linalg.norm(d + t[pa] - t[pb], axis=1)
        w = 1.0 / (1.0 + (r / scale) ** 2)
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    return t * np.minimum(1.0, max_shift / np.maximum(norm, 1e-12))


def close_seams(g: Garment, **kw) -> Garment:
    """``g`` with each panel translated by :func:`panel_translations` (its pattern, faces and stitches kept)."""
    t = panel_translations(g, **kw)
    if not np.any(t):
        return g
    panels = tuple(Panel(p.id, p.label, p.uv, p.xyz + t[k], p.faces, p.warp) for k, p in enumerate(g.panels))
    return Garment(g.id, panels, g.stitches, g.meta, g.max_panels)
