"""Small triangle-mesh helpers shared by the readers and the data model (numpy only)."""

from __future__ import annotations

import numpy as np


def triangle_areas_2d(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned triangle areas. ``uv : (n, 2) float``, ``faces : (f, 3) int`` -> ``(f,) float``."""
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def signed_areas_2d(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed triangle areas (positive = counter-clockwise)."""
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def triangle_areas_3d(xyz: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas. ``xyz : (n, 3) float``, ``faces : (f, 3) int`` -> ``(f,) float``."""
    a, b, c = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def vertex_normals(xyz: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(n, 3)``; isolated or degenerate vertices get ``(0, 1, 0)``."""
    a, b, c = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(xyz)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    out = np.where(norm > 1e-20, vn / np.maximum(norm, 1e-30), np.array([0.0, 1.0, 0.0]))
    return out


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """Directed edges ``(e, 2)`` used by exactly one triangle, oriented as in that triangle."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    if len(e) == 0:
        return e
    lo, hi = np.minimum(e[:, 0], e[:, 1]).astype(np.int64), np.maximum(e[:, 0], e[:, 1]).astype(np.int64)
    key = lo * (int(hi.max()) + 1) + hi  # one int per undirected edge: a 1-D sort, not a row-wise unique
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup = ks[1:] == ks[:-1]
    single = np.ones(len(ks), bool)
    single[1:] &= ~dup
    single[:-1] &= ~dup
    mask = np.empty(len(ks), bool)
    mask[order] = single
    return e[mask]


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a triangle mesh as ordered vertex-index arrays, longest first.

    Follows each boundary edge to the next one starting at its end vertex. At a non-manifold boundary
    vertex (two boundary edges leave it) the loops are still closed, one per cycle.
    """
    edges = boundary_edges(np.asarray(faces, dtype=np.int64))
    if len(edges) == 0:
        return []
    order = np.argsort(edges[:, 0], kind="stable")
    starts = edges[order, 0]
    used = np.zeros(len(edges), bool)
    loops: list[np.ndarray] = []
    for seed in range(len(edges)):
        if used[seed]:
            continue
        loop = []
        cur = seed
        while not used[cur]:
            used[cur] = True
            loop.append(int(edges[cur, 0]))
            nxt_v = edges[cur, 1]
            lo, hi = np.searchsorted(starts, [nxt_v, nxt_v + 1])
            cand = [int(order[j]) for j in range(lo, hi) if not used[order[j]]]
            if not cand:
                break
            cur = cand[0]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def compact(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Keep only referenced vertices, in their original order.

    Returns ``(kept, new_faces)``: ``kept : (k,) int`` original indices, ``new_faces`` reindexed.
    """
    used = np.zeros(n_vertices, bool)
    used[faces.reshape(-1)] = True
    kept = np.flatnonzero(used)
    remap = np.full(n_vertices, -1, np.int64)
    remap[kept] = np.arange(len(kept))
    return kept, remap[faces]
