"""Sub-pixel outlines of a panel's alpha, in the panel's metric 2D pattern frame.

The iso-line ``alpha = threshold`` (0.5 by default: with coverage alpha this is the unbiased outline, see
:mod:`garmage.garmage_image`) is traced by marching squares (scikit-image ``find_contours``) on the alpha
padded by one empty pixel, so every contour is closed. Array index ``(r, c)`` is the centre of pixel
``(r, c)``, i.e. the normalised panel coordinate ``p = (-1 + (2c + 1)/R, 1 - (2r + 1)/R)``, which maps to
the panel frame ``p * (w, h) / 2`` (metres, warp = +v, centred) and, through ``uv_center`` and
``warp_angle``, to the original pattern frame.

Loops are classified by nesting: the largest loop is the outer outline, loops directly inside it are holes;
other islands (disconnected specks of a generated Garmage) and loops under ``min_area_px`` pixels are
dropped. The outer loop is returned counter-clockwise in the pattern frame (v up), holes clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from garmage.frames import MIN_DIM, PanelFrame


@dataclass(frozen=True)
class PanelContours:
    """The outline of one panel.

    outer : (n, 2) float64 — the outer loop, pattern frame metres, counter-clockwise, not repeated at the end
    holes : tuple of (k, 2) float64 — hole loops, clockwise
    pixel_size : (2,) float64 — metres per pixel along u (weft) and v (warp): ``(w / R, h / R)``
    """

    outer: np.ndarray
    holes: tuple[np.ndarray, ...]
    pixel_size: np.ndarray

    @property
    def loops(self) -> list[np.ndarray]:
        return [self.outer, *self.holes]


def signed_area(loop: np.ndarray) -> float:
    """Shoelace signed area of the closed polygon ``loop (n, 2)`` (positive = counter-clockwise)."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def pixels_to_pattern(rc: np.ndarray, frame: PanelFrame, resolution: int) -> np.ndarray:
    """Continuous pixel indices ``rc (n, 2) = (row, col)`` (centres at integers) -> pattern ``uv (n, 2)`` metres."""
    R = float(resolution)
    rc = np.asarray(rc, np.float64)
    p = np.c_[-1.0 + (2.0 * rc[:, 1] + 1.0) / R, 1.0 - (2.0 * rc[:, 0] + 1.0) / R]
    local = p * (np.maximum(np.asarray(frame.dims, np.float64)[::-1], MIN_DIM) / 2.0) + frame.center
    c, s = np.cos(frame.angle), np.sin(frame.angle)
    return local @ np.array([[c, -s], [s, c]])  # inverse rotation: row vectors times R


def pattern_to_pixels(uv: np.ndarray, frame: PanelFrame, resolution: int) -> np.ndarray:
    """Inverse of :func:`pixels_to_pattern`: ``uv (n, 2)`` metres -> continuous ``(row, col)``."""
    q = frame.pixel_coords(uv)  # (col, row) / R
    return q[:, ::-1] * resolution - 0.5


def _inside(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    from skimage.measure import points_in_poly

    return points_in_poly(points, loop)


def panel_contours(alpha: np.ndarray, frame: PanelFrame, *, threshold: float = 0.5,
                   min_area_px: float = 2.0) -> PanelContours | None:
    """Outline of one panel from its ``alpha (R, R)``; None when nothing reaches ``threshold``.

    Parameters
    ----------
    alpha : (R, R) float
    frame : PanelFrame
        The panel's frame (:func:`garmage.garmage_image.frame_of`).
    threshold : float
        Iso-level; 0.5 on coverage alpha and on generated soft alpha.
    min_area_px : float
        Loops enclosing fewer pixels than this are noise.
    """
    from skimage.measure import find_contours

    a = np.asarray(alpha, np.float64)
    R = a.shape[0]
    if not (a >= threshold).any():
        return None
    raw = find_contours(np.pad(a, 1), threshold, fully_connected="high")
    loops_px = []
    for c in raw:
        if len(c) < 4 or np.abs(c[0] - c[-1]).max() > 1e-9:
            continue  # open contours cannot occur on the padded image; guard anyway
        c = c[:-1] - 1.0
        area = abs(signed_area(c))
        if area >= min_area_px:
            loops_px.append((area, c))
    if not loops_px:
        return None
    loops_px.sort(key=lambda t: -t[0])
    outer_px = loops_px[0][1]
    holes_px = []
    for _, c in loops_px[1:]:
        if not _inside(c[:1], outer_px)[0]:
            continue  # another island
        if any(_inside(c[:1], h)[0] for h in holes_px):
            continue  # an island inside a hole
        holes_px.append(c)
    outer = pixels_to_pattern(outer_px, frame, R)
    if signed_area(outer) < 0:
        outer = outer[::-1]
    holes = []
    for h in holes_px:
        uv = pixels_to_pattern(h, frame, R)
        holes.append(uv[::-1] if signed_area(uv) > 0 else uv)
    h_m, w_m = np.maximum(np.asarray(frame.dims, np.float64), MIN_DIM)
    return PanelContours(np.ascontiguousarray(outer), tuple(np.ascontiguousarray(h) for h in holes),
                         np.array([w_m / R, h_m / R]))
