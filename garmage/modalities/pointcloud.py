"""Occlusion-aware Poisson-disk point clouds with per-point panel labels (paper §6.1.3).

Real scans and multi-view reconstructions see the outside of a garment, so the point cloud is denser on
what a camera can see. Rule:

1. *visibility*: a triangle is visible when the segment from its centroid (lifted 0.2 mm towards the
   camera) to at least one of ``n_views`` virtual cameras is unobstructed by the garment itself
   (Open3D ``RaycastingScene``). Cameras: ``n_views - 2`` on a horizontal circle around the garment (from
   the front, +z, at 10 degrees elevation) plus one above and one below, at 3 garment radii;
2. *allocation*: each (panel, visible) group of triangles gets ``round(n_points * W_g / sum W)`` samples
   (largest remainders, so the total is exactly ``n_points``), ``W_g = area_g`` for visible triangles and
   ``inner_density * area_g`` for hidden ones — outer panels dense, inner panels sparse;
3. *sampling*: Open3D Poisson-disk sampling (``sample_points_poisson_disk``, ``init_factor`` 5) of each
   group, seeded (``o3d.utility.random.seed``), so the same garment and seed give the same points.

Threads: Open3D's samplers draw from one process-wide generator that can only be seeded globally
(``o3d.utility.random.seed``; neither ``sample_points_poisson_disk`` nor ``sample_points_uniformly`` takes
a seed). So the seeding and every draw of one call happen under :data:`_OPEN3D_RNG_LOCK`: calls in
several threads (Prefect's thread runner, Dask threads) are serialised for the sampling step only (the
visibility ray casts run in parallel) and each gets the bytes it would get alone. Processes have their
own generator and need no lock.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from garmage.garment import Garment
from garmage.mesh import triangle_areas_3d

#: Serialises the use of Open3D's global random generator (seed + draws of one sampling call).
_OPEN3D_RNG_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class PointCloud:
    """points : (P, 3) float32, normals : (P, 3) float32, panel : (P,) int64, visible : (P,) bool."""

    points: np.ndarray
    normals: np.ndarray
    panel: np.ndarray
    visible: np.ndarray

    def __len__(self) -> int:
        return int(len(self.points))

    def arrays(self, prefix: str = "pc_") -> dict[str, np.ndarray]:
        return {f"{prefix}{k}": getattr(self, k) for k in ("points", "normals", "panel", "visible")}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray], prefix: str = "pc_") -> "PointCloud":
        return cls(*(np.asarray(d[f"{prefix}{k}"]) for k in ("points", "normals", "panel", "visible")))


def garment_mesh(g: Garment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merged mesh: ``V (n, 3) float64``, ``F (f, 3) int64``, ``panel_of_face (f,) int64``."""
    off = g.panel_offsets()
    V = np.concatenate([p.xyz for p in g.panels])
    F = np.concatenate([p.faces + off[i] for i, p in enumerate(g.panels)])
    lab = np.concatenate([np.full(p.n_faces, i, np.int64) for i, p in enumerate(g.panels)])
    return V, F, lab


def camera_positions(V: np.ndarray, n_views: int = 10, distance: float = 3.0) -> np.ndarray:
    """``(n_views, 3)`` camera eyes around the mesh: a ring at 10 degrees elevation, plus top and bottom."""
    lo, hi = V.min(0), V.max(0)
    c = (lo + hi) / 2
    r = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3) * distance
    ring = max(1, n_views - 2) if n_views >= 3 else n_views
    th = 2 * np.pi * np.arange(ring) / ring
    el = np.deg2rad(10.0)
    eyes = [c + r * np.array([np.sin(t) * np.cos(el), np.sin(el), np.cos(t) * np.cos(el)]) for t in th]
    if n_views >= 3:
        eyes += [c + np.array([0, r, 0]), c - np.array([0, r, 0])]
    return np.asarray(eyes[:n_views])


def triangle_visibility(V: np.ndarray, F: np.ndarray, n_views: int = 10) -> np.ndarray:
    """``(f,) bool``: is each triangle's centroid seen unobstructed from at least one camera?"""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    cen = V[F].mean(1)
    seen = np.zeros(len(F), bool)
    for eye in camera_positions(V, n_views):
        d = eye[None] - cen
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        d = d / np.maximum(dist, 1e-12)
        origin = cen + 2e-4 * d
        rays = o3d.core.Tensor(np.c_[origin, d].astype(np.float32))
        t = scene.cast_rays(rays)["t_hit"].numpy()
        seen |= ~(t < dist[:, 0] - 4e-4)
    return seen


def _largest_remainder(weights: np.ndarray, n: int) -> np.ndarray:
    w = np.asarray(weights, np.float64)
    if w.sum() <= 0 or n <= 0:
        return np.zeros(len(w), np.int64)
    x = w / w.sum() * n
    k = np.floor(x).astype(np.int64)
    rest = n - int(k.sum())
    if rest > 0:
        k[np.argsort(-(x - k), kind="stable")[:rest]] += 1
    return k


def sample_point_cloud(g: Garment, n_points: int = 4096, inner_density: float = 0.25, n_views: int = 10,
                       seed: int = 0) -> PointCloud:
    """Occlusion-aware Poisson-disk sample of the garment surface (rule: module docstring).

    Parameters
    ----------
    g : Garment
    n_points : int
        Total points ``P`` (exact unless the garment has no area).
    inner_density : float
        Density of hidden triangles relative to visible ones, in ``[0, 1]``.
    n_views : int
        Virtual cameras for the visibility test.
    seed : int
    """
    import open3d as o3d

    V, F, lab = garment_mesh(g)
    vis = triangle_visibility(V, F, n_views) if n_views > 0 else np.ones(len(F), bool)
    area = triangle_areas_3d(V, F)
    groups = lab * 2 + vis.astype(np.int64)  # (panel, visible)
    keys = np.unique(groups)
    w = np.array([area[groups == k].sum() * (1.0 if k % 2 else inner_density) for k in keys])
    counts = _largest_remainder(w, n_points)
    meshes = []
    for k, n in zip(keys.tolist(), counts.tolist()):
        if n <= 0:
            continue
        sel = F[groups == k]
        used, inv = np.unique(sel, return_inverse=True)
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V[used]),
                                      o3d.utility.Vector3iVector(inv.reshape(-1, 3).astype(np.int32)))
        m.compute_vertex_normals()
        meshes.append((k, n, m))
    clouds = []
    with _OPEN3D_RNG_LOCK:  # Open3D's generator is process-wide: seed and draw without interleaving
        o3d.utility.random.seed(int(seed))
        for k, n, m in meshes:
            if n >= 3:
                pc = m.sample_points_poisson_disk(number_of_points=int(n), init_factor=5)
            else:
                pc = m.sample_points_uniformly(number_of_points=int(n))
            clouds.append((k, pc))
    pts, nrm, pan, vv = [], [], [], []
    for k, pc in clouds:
        p = np.asarray(pc.points)
        pts.append(p)
        nrm.append(np.asarray(pc.normals) if pc.has_normals() else np.zeros_like(p))
        pan.append(np.full(len(p), k // 2, np.int64))
        vv.append(np.full(len(p), bool(k % 2)))
    if not pts:
        return PointCloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.int64),
                          np.zeros(0, bool))
    return PointCloud(np.concatenate(pts).astype(np.float32), np.concatenate(nrm).astype(np.float32),
                      np.concatenate(pan), np.concatenate(vv))
