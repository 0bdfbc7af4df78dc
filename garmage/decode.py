"""Decoding a Garmage: per-panel 3D points, 2D pattern positions and grid meshes (paper §4.1).

A pixel decodes to ``xyz * s + o`` (world metres) and to the 2D point ``p * D[::-1] / 2`` (the panel frame:
metres, warp = +v, centred; :meth:`garmage.frames.PanelFrame.pattern_uv` maps it back to the original
pattern frame). :func:`decode_panels` returns per-panel points and a grid mesh of the kept pixels;
:func:`decoded_mesh` joins them into one ``trimesh.Trimesh`` for export.

Which pixels are kept is the caller's choice, always explicit: ``threshold`` is required and a pixel is
kept when :func:`garmage.garmage_image.inside` holds (``alpha > 0 and alpha >= threshold``). Ground truth
from the rasterizer may use ``0`` (every pixel the panel touches); generated Garmages, whose soft alpha
is nowhere exactly 0, must use :data:`~garmage.garmage_image.INSIDE` (0.5) or they decode to the full
``R x R`` square.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from garmage.frames import PanelFrame
from garmage.garmage_image import Garmage, inside

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["DecodedPanel", "image_points", "decode_image", "decode_panels", "decode_points", "decoded_mesh"]


@dataclass(frozen=True)
class DecodedPanel:
    """One panel decoded from its image.

    pixels : (k, 2) int64 — ``(row, col)`` of the kept pixels
    xyz : (k, 3) float64 — world positions (metres)
    uv : (k, 2) float64 — 2D positions in the panel frame (metres, warp = +v, centred on the 2D bbox)
    alpha : (k,) float32
    faces : (f, 3) int64 — two triangles per 2x2 group of kept pixels (a grid mesh), counter-clockwise in uv
    """

    pixels: np.ndarray
    xyz: np.ndarray
    uv: np.ndarray
    alpha: np.ndarray
    faces: np.ndarray

    def pattern_uv(self, frame: PanelFrame) -> np.ndarray:
        """``uv`` mapped back into the original pattern frame (undoing centring and warp rotation)."""
        return frame.pattern_uv(self.uv)


def image_points(image: np.ndarray, bbox: np.ndarray, *, threshold: float) -> np.ndarray:
    """The 3D points ``xyz * s + o`` of one geometry image at its :func:`inside` pixels, row-major order.

    Parameters
    ----------
    image : (R, R, 4) float
    bbox : (6,) float
        ``(o, s)``; pass ``o = 0`` for points relative to the bbox centre.
    threshold : float
        Inside threshold (required; see the module docstring).

    Returns
    -------
    (k, 3) float64 metres
    """
    im = np.asarray(image)
    b = np.asarray(bbox, np.float64)
    m = inside(im[..., 3], threshold)
    return im[m][:, :3].astype(np.float64) * b[3:] + b[:3]


def decode_image(image: np.ndarray, dims: np.ndarray, bbox: np.ndarray, *, threshold: float,
                 mesh: bool = True) -> DecodedPanel:
    """Decode one ``(R, R, 4)`` geometry image with its ``dims (2,) = (h, w)`` and ``bbox (6,)``.

    Pixels :func:`inside` at ``threshold`` are kept (required: ``0`` = every pixel a ground-truth panel
    touches; :data:`~garmage.garmage_image.INSIDE` on generated, soft images).
    """
    R = image.shape[0]
    pix = np.argwhere(inside(image[..., 3], threshold))
    xyz = image[pix[:, 0], pix[:, 1], :3].astype(np.float64) * bbox[3:] + bbox[:3]
    pu = -1.0 + (2.0 * pix[:, 1] + 1.0) / R
    pv = 1.0 - (2.0 * pix[:, 0] + 1.0) / R
    h, w = float(dims[0]), float(dims[1])
    uv = np.c_[pu * w / 2.0, pv * h / 2.0]
    faces = np.zeros((0, 3), np.int64)
    if mesh and len(pix):
        idx = np.full((R, R), -1, np.int64)
        idx[pix[:, 0], pix[:, 1]] = np.arange(len(pix))
        a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
        ok = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
        a, b, c, d = a[ok], b[ok], c[ok], d[ok]
        # counter-clockwise in the (u, v) frame (row grows downwards): a=(r,c) b=(r,c+1) c=(r+1,c+1) d=(r+1,c)
        faces = np.concatenate([np.c_[d, c, b], np.c_[d, b, a]])
    return DecodedPanel(pix.astype(np.int64), xyz, uv, image[pix[:, 0], pix[:, 1], 3].copy(), faces)


def decode_panels(g: Garmage, *, threshold: float, mesh: bool = True) -> list[DecodedPanel]:
    """Decode every panel of a Garmage (see :func:`decode_image`)."""
    return [decode_image(g.images[i], g.dims[i], g.bbox[i], threshold=threshold, mesh=mesh)
            for i in range(g.n_panels)]


def decode_points(g: Garmage, *, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """All decoded world points ``(P, 3) float64`` and their panel indices ``(P,) int64``."""
    pts = [image_points(g.images[i], g.bbox[i], threshold=threshold) for i in range(g.n_panels)]
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    lab = np.concatenate([np.full(len(p), i, np.int64) for i, p in enumerate(pts)])
    return np.concatenate(pts), lab


def decoded_mesh(g: Garmage, *, threshold: float) -> "trimesh.Trimesh":
    """The grid meshes of every panel joined into one ``trimesh.Trimesh`` (world metres, not welded).

    ``visual`` is left empty; ``metadata["panel"]`` holds the ``(f,) int64`` panel index of each face and
    ``metadata["uv"]`` the ``(n, 2)`` panel-frame 2D position of each vertex. Export with
    ``mesh.export("garment.obj")`` / ``.ply`` (trimesh's writers).
    """
    import trimesh

    dec = decode_panels(g, threshold=threshold, mesh=True)
    off = np.cumsum([0] + [len(d.xyz) for d in dec])
    V = np.concatenate([d.xyz for d in dec]) if dec else np.zeros((0, 3))
    F = np.concatenate([d.faces + o for d, o in zip(dec, off)]) if dec else np.zeros((0, 3), np.int64)
    m = trimesh.Trimesh(vertices=V, faces=F, process=False)
    m.metadata["panel"] = np.concatenate([np.full(len(d.faces), i, np.int64) for i, d in enumerate(dec)]) \
        if dec else np.zeros(0, np.int64)
    m.metadata["uv"] = np.concatenate([d.uv for d in dec]) if dec else np.zeros((0, 2))
    return m
