"""A flat pattern's part of the Garmage: each panel's size D and silhouette, in the rasterizer's panel frame.

For panel ``i`` the 2D frame is exactly :func:`garmage.frames.panel_frame`'s (rotate so the warp is +v,
normalise by the rotated bbox per axis), and the silhouette is the alpha channel that
:func:`garmage.rasterize.rasterize_panel_image` writes for the panel's 2D mesh (coverage alpha with sparse
pooling at ``supersample``): for a garment's own pattern it is bit-identical to the alpha of its Garmage.
The 3D part (B and the xyz channels) is what the generator adds (:mod:`models.inpaint`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from garmage.frames import panel_frame
from garmage.io.flat_pattern import FlatPattern, panel_mesh
from garmage.rasterize import rasterize_panel_image

__all__ = ["PatternRaster", "rasterize_pattern"]


@dataclass(frozen=True)
class PatternRaster:
    """dims (P, 2) float64 ``(h, w)`` m; alpha (P, R, R) float32; uv_center (P, 2) float64 and warp_angle
    (P,) float64 (the 2D frames, as in :class:`garmage.garmage_image.Garmage`)."""

    dims: np.ndarray
    alpha: np.ndarray
    uv_center: np.ndarray
    warp_angle: np.ndarray


def rasterize_pattern(pattern: FlatPattern, resolution: int = 64, supersample: int = 4, alpha: str = "coverage",
                      spacing: float = 0.01) -> PatternRaster:
    """D and the silhouette of every panel of ``pattern`` (see the module docstring); outlines without a
    mesh are triangulated at ``spacing`` m (:func:`garmage.io.flat_pattern.panel_mesh`)."""
    P, R = len(pattern.panels), int(resolution)
    dims, centers, angles = np.zeros((P, 2)), np.zeros((P, 2)), np.zeros(P)
    a = np.zeros((P, R, R), np.float32)
    for i, p in enumerate(pattern.panels):
        uv, faces = panel_mesh(p, spacing)
        xyz = np.zeros((len(uv), 3))
        fr = panel_frame(uv, xyz, p.warp)
        a[i] = rasterize_panel_image(uv, xyz, faces, fr, resolution=R, supersample=supersample, alpha=alpha)[..., 3]
        dims[i], centers[i], angles[i] = fr.dims, fr.center, fr.angle
    return PatternRaster(dims, a, centers, angles)
