"""Sewing by welding: every stitched vertex pair becomes one shared particle (Style3D's own garment scenes).

A garment's vertices are numbered garment-wide (panel after panel, :meth:`Garment.panel_offsets`). The stitch
graph (vertices = garment vertices, edges = stitches) is split into connected components with
``scipy.sparse.csgraph.connected_components``; each component is one particle, placed at the mean 3D position
of its members. The 3D triangles index particles, the 2D (rest) triangles keep indexing the per-panel pattern
corners (face-varying), so the rest shape of every triangle is its own panel's flat pattern.

Two things the solver would otherwise do silently are fixed here:

* a triangle that is clockwise in 2D has a negative rest area and is dropped by
  ``newton.solvers.style3d.add_cloth_mesh``: such triangles are re-oriented (two corners swapped in the 3D
  and the 2D triangle alike);
* a triangle two of whose corners were welded into one particle (a stitch inside one triangle, a dart tip)
  is degenerate in 3D: it is removed and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from garmage.garment import Garment


@dataclass(frozen=True, eq=False)
class WeldedMesh:
    """A garment as one particle mesh with shared seam particles.

    particles : (p, 3) float64 — start positions (mean of the welded vertices), metres
    faces : (f, 3) int64 — triangles over particles, counter-clockwise in 2D
    uv : (n, 2) float64 — 2D pattern position of every garment vertex (metres)
    uv_faces : (f, 3) int64 — the same triangles over garment vertices (2D rest shape)
    vertex_particle : (n,) int64 — particle of every garment vertex
    face_panel : (f,) int64 — panel of every triangle
    flipped : int — triangles re-oriented because they were clockwise in 2D
    collapsed : int — triangles removed because welding merged two of their corners
    """

    particles: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    uv_faces: np.ndarray
    vertex_particle: np.ndarray
    face_panel: np.ndarray
    flipped: int = 0
    collapsed: int = 0

    @property
    def n_particles(self) -> int:
        return int(len(self.particles))

    def vertex_positions(self, particle_q: np.ndarray) -> np.ndarray:
        """Particle positions ``(p, 3)`` -> garment-vertex positions ``(n, 3)``."""
        return np.asarray(particle_q, np.float64)[self.vertex_particle]


def weld_groups(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected components of the stitch graph: ``(n,) int64`` group of every vertex, groups numbered
    by their smallest member's order (so unwelded vertices keep their relative order).

    Parameters
    ----------
    n : int
        Number of vertices.
    pairs : (m, 2) int
        Vertex pairs to merge (garment-wide indices).
    """
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= n):
        raise ValueError(f"weld: stitch vertex index out of range [0, {n})")
    adj = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(adj, directed=False)
    first = np.full(lab.max() + 1 if n else 0, n, np.int64)
    np.minimum.at(first, lab, np.arange(n))
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[lab].astype(np.int64)


def garment_arrays(g: Garment, xyz: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Garment-wide ``(xyz (n, 3), uv (n, 2), faces (f, 3), face_panel (f,))``; ``xyz`` overrides the 3D."""
    off = g.panel_offsets()
    uv = np.concatenate([p.uv for p in g.panels])
    pos = np.concatenate([p.xyz for p in g.panels]) if xyz is None else np.asarray(xyz, np.float64)
    faces = np.concatenate([p.faces + off[k] for k, p in enumerate(g.panels)])
    fp = np.repeat(np.arange(len(g.panels)), [p.n_faces for p in g.panels])
    return pos, uv, faces, fp


def weld(g: Garment, stitches: np.ndarray | None = None, xyz: np.ndarray | None = None) -> WeldedMesh:
    """Weld a garment's stitched vertices into shared particles.

    Parameters
    ----------
    g : Garment
    stitches : (m, 2) int, optional
        Garment-wide vertex pairs to weld (default: all of ``g.global_stitches()``). Pass a subset to leave
        seams open.
    xyz : (n, 3) float, optional
        Start positions of the garment vertices (default: the garment's own 3D; e.g. a rigid placement).
    """
    pos, uv, faces, fp = garment_arrays(g, xyz)
    n = len(pos)
    pairs = g.global_stitches() if stitches is None else np.asarray(stitches, np.int64).reshape(-1, 2)
    grp = weld_groups(n, pairs)
    p = int(grp.max()) + 1 if n else 0
    cnt = np.bincount(grp, minlength=p).astype(np.float64)
    parts = np.stack([np.bincount(grp, weights=pos[:, k], minlength=p) for k in range(3)], 1) / cnt[:, None]
    # winding: counter-clockwise in 2D (positive rest area) or the solver drops the triangle
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cross < 0
    faces = faces.copy()
    faces[cw] = faces[cw][:, [0, 2, 1]]
    pf = grp[faces]
    ok = (pf[:, 0] != pf[:, 1]) & (pf[:, 1] != pf[:, 2]) & (pf[:, 0] != pf[:, 2]) & (cross != 0)
    return WeldedMesh(parts, pf[ok], uv, faces[ok], grp, fp[ok], int(cw.sum()), int((~ok).sum()))
