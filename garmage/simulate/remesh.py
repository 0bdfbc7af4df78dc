"""Coarse remesh of a garment for the drape check (CPU cost grows with the particle count).

Each panel's outline loops are subsampled at ``spacing`` along their arc length (kept points are original
vertices, so their 2D and 3D are exact), re-triangulated by the project's quality CDT
(:func:`garmage.postprocess.mesh.triangulate_panel`) and the new interior vertices are lifted to 3D by
barycentric interpolation in the old 2D mesh (nearest old vertex where a point falls outside it). Every
stitch end moves to the kept outline point nearest along its loop (interior ends: the nearest new vertex);
repeated and self stitches are dropped. Ground-truth Garmages do not need this: they are reconstructed at the
coarse particle distance directly (:func:`garmage.postprocess.assemble.reconstruct`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from garmage.garment import Garment, Panel, dedupe_stitches
from garmage.mesh import compact


def _subsample_loop(loop: np.ndarray, uv: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Kept positions (into ``loop``) and, for every loop vertex, the kept position nearest along the loop."""
    pts = uv[loop]
    seg = np.linalg.norm(np.roll(pts, -1, 0) - pts, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    L = float(seg.sum())
    k = max(3, int(round(L / spacing)))
    targets = np.arange(k) * (L / k)
    keep = np.unique(np.clip(np.searchsorted(s, targets), 0, len(loop) - 1))
    if len(keep) < 3:
        keep = np.unique(np.linspace(0, len(loop) - 1, 3).round().astype(int))
    ks = s[keep]
    d = np.abs(s[:, None] - ks[None])
    d = np.minimum(d, L - d)
    return keep, np.argmin(d, 1)


def coarsen(g: Garment, spacing: float, min_angle: float = 25.0) -> Garment:
    """The garment remeshed at ``spacing`` metres (outline points and target edge length)."""
    from matplotlib.tri import Triangulation

    from garmage.postprocess.mesh import triangulate_panel

    panels: list[Panel] = []
    vmaps: list[np.ndarray] = []
    for p in g.panels:
        loops = p.boundary
        kept_loops, vmap = [], np.full(p.n_vertices, -1, np.int64)
        base = 0
        for lp in loops:
            keep, near = _subsample_loop(lp, p.uv, spacing)
            kept_loops.append(lp[keep])
            vmap[lp] = base + near
            base += len(keep)
        uv, faces = triangulate_panel([p.uv[k] for k in kept_loops], max_edge=spacing, min_angle=min_angle,
                                      where=f"garment {g.id!r} panel {p.id!r}")
        used, faces = compact(faces, len(uv))
        remap = np.full(len(uv), -1, np.int64)
        remap[used] = np.arange(len(used))
        uv = uv[used]
        nb = base
        xyz = np.zeros((len(uv), 3))
        bidx = np.concatenate(kept_loops)
        isb = used < nb
        xyz[isb] = p.xyz[bidx[used[isb]]]
        inner = np.flatnonzero(~isb)
        if len(inner):
            tri = Triangulation(p.uv[:, 0], p.uv[:, 1], p.faces)
            t = tri.get_trifinder()(uv[inner, 0], uv[inner, 1])
            near = cKDTree(p.uv).query(uv[inner])[1]
            xyz[inner] = p.xyz[near]
            ok = t >= 0
            if ok.any():
                f = p.faces[t[ok]]
                a, b, c = p.uv[f[:, 0]], p.uv[f[:, 1]], p.uv[f[:, 2]]
                q = uv[inner[ok]]
                v0, v1, v2 = b - a, c - a, q - a
                den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
                w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
                w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
                w0 = 1 - w1 - w2
                xyz[inner[ok]] = (w0[:, None] * p.xyz[f[:, 0]] + w1[:, None] * p.xyz[f[:, 1]]
                                  + w2[:, None] * p.xyz[f[:, 2]])
        bm = np.where(vmap >= 0, remap[np.clip(vmap, 0, None)], -1)
        miss = bm < 0
        if miss.any():
            bm[miss] = cKDTree(uv).query(p.uv[miss])[1]
        vmaps.append(bm)
        panels.append(Panel(p.id, p.label, uv, xyz, faces, p.warp))
    st = g.stitches.copy()
    if len(st):
        for e in range(2):
            for pi in np.unique(st[:, e, 0]):
                sel = st[:, e, 0] == pi
                st[sel, e, 1] = vmaps[pi][st[sel, e, 1]]
        st = dedupe_stitches(st)
    return Garment(g.id, tuple(panels), st, g.meta, g.max_panels)
