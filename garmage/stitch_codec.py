"""Stitches in the panel–pixel domain (paper §5.1): vertex stitches <-> ``(M, 2, 2)`` panel + pixel coordinates.

A vertex stitch ``((i, a), (j, b))`` becomes ``s_k = (i + q_a, j + q_b)``, shape ``(M, 2, 2)``: end ``e`` is
the 2-vector ``panel + q`` where ``q`` is the end vertex's normalised pixel coordinate ``(col/R, row/R)``
(:meth:`garmage.frames.PanelFrame.pixel_coords`) clamped to ``[0, 1 - 2^-16]`` so the integer part is the
panel index. Decoding: ``panel = floor(s[..., 0])``, ``q = s - panel``; the pixel is ``floor(q * R)`` and the
vertex is the nearest (boundary) vertex of that panel in pixel space. The ``xyz`` of a decoded end is read
at the nearest :func:`~garmage.garmage_image.inside` pixel of its panel, at the threshold the caller gives
(``0`` on ground truth, :data:`~garmage.garmage_image.INSIDE` on generated Garmages).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from garmage.frames import frame_of
from garmage.garmage_image import Garmage, inside
from garmage.garment import Garment

#: Stitch-encoding clamp: normalised pixel coordinates live in [0, 1 - STITCH_EPS].
STITCH_EPS = 2.0 ** -16

__all__ = ["STITCH_EPS", "DecodedStitches", "vertex_pixel_coords", "encode_stitches", "decode_stitches"]


def _quantize_stitch(q: np.ndarray) -> np.ndarray:
    return np.clip(q, 0.0, 1.0 - STITCH_EPS)


def vertex_pixel_coords(g: Garment, garmage: Garmage) -> list[np.ndarray]:
    """Per panel, ``(n_i, 2)`` normalised pixel coordinates ``q = (col, row) / R`` of its vertices."""
    return [frame_of(garmage, i).pixel_coords(p.uv) for i, p in enumerate(g.panels)]


def encode_stitches(g: Garment, garmage: Garmage) -> np.ndarray:
    """Vertex stitches ``g.stitches (M, 2, 2) int`` -> panel–pixel domain ``(M, 2, 2) float32``.

    ``out[k, e] = panel + clip(q, 0, 1 - 2^-16)`` where ``q (2,) = (col, row) / R`` of the end vertex.
    """
    st = np.asarray(g.stitches, np.int64).reshape(-1, 2, 2)
    if len(st) == 0:
        return np.zeros((0, 2, 2), np.float32)
    qs = vertex_pixel_coords(g, garmage)
    off = g.panel_offsets()
    allq = np.concatenate(qs)
    q = _quantize_stitch(allq[off[st[..., 0]] + st[..., 1]])  # (M, 2, 2)
    return (st[..., 0:1].astype(np.float64) + q).astype(np.float32)


@dataclass(frozen=True)
class DecodedStitches:
    """Stitches decoded from the panel–pixel domain.

    panel : (M, 2) int64
    q : (M, 2, 2) float64 — normalised pixel coordinates ``(col, row) / R``
    pixel : (M, 2, 2) int64 — ``(row, col)`` of the pixel holding each end
    xyz : (M, 2, 3) float64 — world position decoded from the Garmage at the nearest occupied pixel
    vertex : (M, 2) int64 or None — nearest panel vertex (when a garment was given)
    """

    panel: np.ndarray
    q: np.ndarray
    pixel: np.ndarray
    xyz: np.ndarray
    vertex: np.ndarray | None = None

    def as_vertex_stitches(self) -> np.ndarray:
        """``(M, 2, 2) int64`` ``(panel, vertex)`` per end, as :class:`Garment` stores them."""
        if self.vertex is None:
            raise ValueError("decoded without a garment: no vertex indices")
        return np.stack([self.panel, self.vertex], axis=-1)


def decode_stitches(stitches: np.ndarray, garmage: Garmage, garment: Garment | None = None, *,
                    threshold: float, boundary_only: bool = True) -> DecodedStitches:
    """Invert :func:`encode_stitches`.

    Parameters
    ----------
    stitches : (M, 2, 2) float
        Panel–pixel stitches.
    garmage : Garmage
        Supplies ``R`` and, for ``xyz``, the images and boxes.
    garment : Garment, optional
        When given, each end snaps to the nearest vertex of its panel in pixel space (boundary vertices
        only when ``boundary_only``).
    threshold : float
        Pixels :func:`~garmage.garmage_image.inside` at this threshold count as occupied for the ``xyz``
        lookup (required: ``0`` on ground truth, ``INSIDE`` = 0.5 on generated Garmages).
    """
    from scipy.spatial import cKDTree

    s = np.asarray(stitches, np.float64).reshape(-1, 2, 2)
    R = garmage.resolution
    n = garmage.n_panels
    panel = np.clip(np.floor(s[..., 0]), 0, max(n - 1, 0)).astype(np.int64)
    q = np.clip(s - panel[..., None], 0.0, 1.0)
    pixel = np.clip(np.floor(q[..., ::-1] * R), 0, R - 1).astype(np.int64)  # (row, col)
    xyz = np.zeros(s.shape[:2] + (3,))
    vertex = None
    if garment is not None:
        vertex = np.full(panel.shape, -1, np.int64)
        qs = vertex_pixel_coords(garment, garmage)
    for i in np.unique(panel):
        sel = panel == i
        img = garmage.images[i]
        occ = np.argwhere(inside(img[..., 3], threshold))
        if len(occ):
            tree = cKDTree(occ + 0.5)
            _, k = tree.query(q[sel][:, ::-1] * R)
            rc = occ[k]
            xyz[sel] = img[rc[:, 0], rc[:, 1], :3].astype(np.float64) * garmage.bbox[i, 3:] + garmage.bbox[i, :3]
        if garment is not None:
            p = garment.panels[i]
            cand = np.unique(np.concatenate(p.boundary)) if boundary_only and p.boundary else np.arange(p.n_vertices)
            tree = cKDTree(qs[i][cand] * R)
            _, k = tree.query(q[sel] * R)
            vertex[sel] = cand[k]
    return DecodedStitches(panel, q, pixel, xyz, vertex)
