"""Per-panel frames: how a panel's 2D pattern and 3D piece map to its geometry image (paper §4.1).

**2D normalisation.** The panel's ``uv`` is first rotated about the origin by :func:`warp_rotation` so
that its warp direction becomes ``+v``; ``D = (h, w)`` is the extent of the rotated panel, ``c2`` its 2D
bbox centre. The normalised 2D coordinate is ``p = ((u' - c2_u) / (w / 2), (v' - c2_v) / (h / 2))`` in
``[-1, 1]^2`` — *per axis*, as the paper: every panel fills its image whatever its aspect ratio, and ``D``
recovers the metric size (one pixel is ``w / R`` by ``h / R`` metres). ``D`` is floored at :data:`MIN_DIM`
(1 µm) before division. ``c2`` and the rotation angle are kept (``Garmage.uv_center``, ``warp_angle``) so
the original pattern layout can be recovered exactly.

**Pixels.** Image row ``r`` and column ``c`` (``images[i, r, c]``) cover ``p_u in [-1 + 2c/R, -1 + 2(c+1)/R)``
and ``p_v in (1 - 2(r+1)/R, 1 - 2r/R]``: column grows with ``u`` (weft), row 0 is the top (``v = +1``), so a
panel image shows the panel upright (warp pointing up). The pixel centre is ``p = (-1 + (2c+1)/R,
1 - (2r+1)/R)``. The *normalised pixel coordinate* of a 2D point is ``q = ((p_u + 1)/2, (1 - p_v)/2) =
(col, row) / R`` in ``[0, 1]^2`` (continuous; pixel ``(r, c) = floor(q_row R), floor(q_col R)``).

**3D normalisation.** ``B = (o, s)``: the axis-aligned bbox centre and per-axis half-extents of the piece,
each half-extent floored at :data:`MIN_HALF_EXTENT` so that panels flat along an axis (GarmentCode's
rigidly placed panels have ``s_z = 0``) still divide safely; a position normalises to ``(x - o) / s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from garmage.garmage_image import Garmage

#: Half-extent floor (m) for panels flat along a 3D axis.
MIN_HALF_EXTENT = 1e-3
#: 2D size floor (m).
MIN_DIM = 1e-6

__all__ = ["MIN_HALF_EXTENT", "MIN_DIM", "PanelFrame", "warp_rotation", "rotation_2d", "panel_frame", "frame_of"]


def warp_rotation(warp: np.ndarray) -> float:
    """Angle (radians, counter-clockwise) that turns the unit vector ``warp (2,)`` into ``+v = (0, 1)``."""
    w = np.asarray(warp, np.float64)
    return float(np.pi / 2 - np.arctan2(w[1], w[0]))


def rotation_2d(theta: float) -> np.ndarray:
    """``(2, 2) float64`` counter-clockwise rotation by ``theta`` radians (applied as ``R @ p``)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class PanelFrame:
    """How one panel maps to its image: 2D rotation/normalisation and 3D bbox.

    ``angle`` (rad), ``center (2,)`` and ``dims (2,) = (h, w)`` define the 2D map, ``bbox (6,)`` the 3D one.
    """

    angle: float
    center: np.ndarray
    dims: np.ndarray
    bbox: np.ndarray

    def normalise_uv(self, uv: np.ndarray) -> np.ndarray:
        """``uv (n, 2)`` metres, pattern frame -> ``(n, 2)`` normalised ``p`` in ``[-1, 1]^2``."""
        r = np.asarray(uv, np.float64) @ rotation_2d(self.angle).T - self.center
        return r / (np.maximum(self.dims[::-1], MIN_DIM) / 2.0)

    def pixel_coords(self, uv: np.ndarray) -> np.ndarray:
        """``uv (n, 2)`` metres -> ``(n, 2)`` normalised pixel coordinates ``q = (col, row) / R`` in ``[0, 1]``."""
        p = self.normalise_uv(uv)
        return np.c_[(p[:, 0] + 1.0) / 2.0, (1.0 - p[:, 1]) / 2.0]

    def normalise_xyz(self, xyz: np.ndarray) -> np.ndarray:
        """``xyz (n, 3)`` metres -> ``(x - o) / s``."""
        return (np.asarray(xyz, np.float64) - self.bbox[:3]) / self.bbox[3:]

    def pattern_uv(self, uv: np.ndarray) -> np.ndarray:
        """Panel-frame ``uv (n, 2)`` (metres, warp = +v, centred on the 2D bbox) -> the original pattern frame."""
        return (np.asarray(uv, np.float64) + self.center) @ rotation_2d(self.angle)


def panel_frame(uv: np.ndarray, xyz: np.ndarray, warp: np.ndarray) -> PanelFrame:
    """The :class:`PanelFrame` of a panel (``uv (n, 2)``, ``xyz (n, 3)``, unit ``warp (2,)``)."""
    angle = warp_rotation(warp)
    r = np.asarray(uv, np.float64) @ rotation_2d(angle).T
    lo, hi = r.min(0), r.max(0)
    center = (lo + hi) / 2.0
    w, h = np.maximum(hi - lo, MIN_DIM)
    lo3, hi3 = np.asarray(xyz).min(0), np.asarray(xyz).max(0)
    o = (lo3 + hi3) / 2.0
    s = np.maximum((hi3 - lo3) / 2.0, MIN_HALF_EXTENT)
    return PanelFrame(angle, center, np.array([h, w]), np.r_[o, s])


def frame_of(g: "Garmage", i: int) -> PanelFrame:
    """The :class:`PanelFrame` stored in a Garmage for panel ``i``."""
    return PanelFrame(float(g.warp_angle[i]), np.asarray(g.uv_center[i]), np.asarray(g.dims[i]),
                      np.asarray(g.bbox[i]))
