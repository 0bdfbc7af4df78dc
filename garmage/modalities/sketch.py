"""Line-art sketches of a garment rendered on the CPU, without a display (paper §6.1.3).

Cameras: ``n_views`` pinhole cameras evenly spaced on a horizontal circle around the garment's bbox centre,
view 0 in front (on +z, looking at -z), then counter-clockwise seen from above (view ``k`` at azimuth
``2 pi k / n_views`` about +y). Horizontal field of view ``fov_deg``; the radius is chosen so that the
front view's frame holds the garment's bbox with 5 % margin ("nearly fills the frame", as the paper).
Camera parameters are kept NeRF-style: ``camera_angle_x`` (radians) and a camera-to-world matrix per view
in the OpenGL convention (camera looks along its -z, +y up) — see :meth:`Sketches.nerf`.

Rendering: Open3D ``RaycastingScene`` casts one ray per pixel and returns depth, the hit triangle (hence
its panel) and its normal (turned to face the camera: cloth is two-sided). A pixel is drawn black when,
towards its right or lower neighbour, there is

* a *silhouette* edge: one hits the garment, the other does not;
* a *seam*: both hit, on different panels;
* an *occlusion contour* (folds over folds): the depth jumps by more than ``depth_px`` pixel footprints;
* a *fold / crease*: same panel, normals differ by more than ``crease_deg``.

Lines are ``line_width`` pixels wide (dilation), black (0) on white (255), ``uint8``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from garmage.garment import Garment
from garmage.modalities.pointcloud import garment_mesh


@dataclass(frozen=True, eq=False)
class Sketches:
    """images : (V, S, S) uint8; c2w : (V, 4, 4) float64; fov_x : float (radians)."""

    images: np.ndarray
    c2w: np.ndarray
    fov_x: float

    def arrays(self, prefix: str = "sketch_") -> dict[str, np.ndarray]:
        return {f"{prefix}images": self.images, f"{prefix}c2w": self.c2w.astype(np.float64),
                f"{prefix}fov_x": np.array(float(self.fov_x))}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray], prefix: str = "sketch_") -> "Sketches":
        return cls(np.asarray(d[f"{prefix}images"]), np.asarray(d[f"{prefix}c2w"]), float(d[f"{prefix}fov_x"]))

    def nerf(self, file_pattern: str = "sketch_{:02d}.png") -> dict[str, Any]:
        """``transforms.json``-style dict: ``camera_angle_x`` and one frame per view."""
        return {"camera_angle_x": float(self.fov_x),
                "frames": [{"file_path": file_pattern.format(k), "transform_matrix": self.c2w[k].tolist()}
                           for k in range(len(self.c2w))]}


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Camera-to-world ``(4, 4)`` (OpenGL: the camera looks along its -z)."""
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r = r / max(np.linalg.norm(r), 1e-12)
    u = np.cross(r, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, eye
    return m


def sketch_cameras(V: np.ndarray, n_views: int = 4, fov_deg: float = 40.0, margin: float = 1.05) -> np.ndarray:
    """``(n_views, 4, 4)`` camera-to-world matrices on a circle (see the module docstring)."""
    lo, hi = V.min(0), V.max(0)
    c = (lo + hi) / 2
    half = max(hi[0] - lo[0], hi[1] - lo[1], 1e-3) / 2 * margin
    r = half / np.tan(np.deg2rad(fov_deg) / 2) + (hi[2] - lo[2]) / 2
    out = []
    for k in range(n_views):
        th = 2 * np.pi * k / n_views
        eye = c + r * np.array([np.sin(th), 0.0, np.cos(th)])
        out.append(look_at(eye, c))
    return np.stack(out)


def _edges(hit, pid, depth, nrm, foot, depth_px, cos_crease):
    E = np.zeros(hit.shape, bool)
    for ax in (0, 1):
        sl_a = (slice(None, -1), slice(None)) if ax == 0 else (slice(None), slice(None, -1))
        sl_b = (slice(1, None), slice(None)) if ax == 0 else (slice(None), slice(1, None))
        ha, hb = hit[sl_a], hit[sl_b]
        both = ha & hb
        e = ha != hb
        e |= both & (pid[sl_a] != pid[sl_b])
        e |= both & (np.abs(depth[sl_a] - depth[sl_b]) > depth_px * np.minimum(foot[sl_a], foot[sl_b]))
        cosn = (nrm[sl_a] * nrm[sl_b]).sum(-1)
        e |= both & (pid[sl_a] == pid[sl_b]) & (cosn < cos_crease)
        E[sl_a] |= e & ha  # draw on the garment side of a silhouette
        E[sl_b] |= e & ~ha
    return E


def render_sketches(g: Garment, n_views: int = 4, size: int = 256, fov_deg: float = 40.0, line_width: int = 1,
                    crease_deg: float = 35.0, depth_px: float = 6.0) -> Sketches:
    """Render ``n_views`` line-art sketches of ``g`` at ``size x size`` (rules: module docstring)."""
    import open3d as o3d

    V, F, lab = garment_mesh(g)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    c2w = sketch_cameras(V, n_views, fov_deg)
    fx = size / 2 / np.tan(np.deg2rad(fov_deg) / 2)
    # pixel rays in camera space (OpenGL: x right, y up, looking at -z)
    jj, ii = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    d_cam = np.stack([(jj - size / 2) / fx, -(ii - size / 2) / fx, -np.ones_like(jj)], -1)
    images = np.empty((n_views, size, size), np.uint8)
    cos_crease = np.cos(np.deg2rad(crease_deg))
    kernel = np.ones((line_width, line_width), np.uint8) if line_width > 1 else None
    for k in range(n_views):
        R, eye = c2w[k, :3, :3], c2w[k, :3, 3]
        d = d_cam @ R.T
        rays = np.concatenate([np.broadcast_to(eye, d.shape), d], -1).reshape(-1, 6).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().reshape(size, size)
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy().reshape(size, size).astype(np.int64)
        pid = np.where(hit, lab[np.where(hit, prim, 0)], -1)
        depth = np.where(hit, t, 0.0)  # |d_cam.z| = 1: t is the camera-space depth
        nrm = ans["primitive_normals"].numpy().reshape(size, size, 3).astype(np.float64)
        flip = (nrm * d).sum(-1) > 0
        nrm[flip] *= -1
        foot = np.maximum(depth, 1e-6) / fx  # pixel footprint (m) at that depth
        E = _edges(hit, pid, depth, nrm, foot, depth_px, cos_crease)
        img = np.where(E, 0, 255).astype(np.uint8)
        if kernel is not None:
            img = cv2.erode(img, kernel)
        images[k] = img
    return Sketches(images, c2w, float(np.deg2rad(fov_deg)))
