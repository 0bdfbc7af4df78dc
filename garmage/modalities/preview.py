"""Preview images for humans: xyz-as-RGB tiles, point-cloud projections, boundary points, sketch strips.

All functions return ``(H, W, 3) uint8`` BGR images (OpenCV order) and draw with numpy/OpenCV only (no
display, no matplotlib). :func:`write_png` writes atomically.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from garmage.garmage_image import inside
from garmage.garment import LABELS
from garmage.io.atomic import atomic_write_bytes


def palette(n: int) -> np.ndarray:
    """``(n, 3) uint8`` distinct BGR colours (golden-angle hues)."""
    h = (np.arange(n) * 137.508) % 360 / 2
    hsv = np.stack([h, np.full(n, 200), np.full(n, 230)], -1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0]


def garmage_tiles(images: np.ndarray, labels: np.ndarray | None = None, cols: int = 6, tile: int = 160, *,
                  threshold: float) -> np.ndarray:
    """Grid of panels: xyz mapped to RGB (``(xyz + 1) / 2``) on the :func:`~garmage.garmage_image.inside`
    pixels at ``threshold`` (required: ``0`` for ground truth, ``INSIDE`` for generated images), white
    elsewhere. ``images : (n, R, R, 4)``."""
    n = len(images)
    cols = max(1, min(cols, n))
    rows = max(1, -(-n // cols))
    out = np.full((rows * (tile + 4) + 4, cols * (tile + 4) + 4, 3), 255, np.uint8)
    for i in range(n):
        img = images[i]
        rgb = np.clip((img[..., :3] + 1) / 2, 0, 1)
        m = inside(img[..., 3:4], threshold)
        t = (255 * (rgb * m + ~m)).astype(np.uint8)[..., ::-1]
        t = cv2.resize(np.ascontiguousarray(t), (tile, tile), interpolation=cv2.INTER_AREA)
        r, c = divmod(i, cols)
        y, x = 4 + r * (tile + 4), 4 + c * (tile + 4)
        out[y : y + tile, x : x + tile] = t
        if labels is not None:
            name = LABELS[int(labels[i])] if 0 <= int(labels[i]) < len(LABELS) else str(labels[i])
            cv2.putText(out, f"{i}:{name}", (x + 2, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def project_points(points: np.ndarray, colors: np.ndarray, size: int = 320, views=("front", "side"),
                   radius: int = 1) -> np.ndarray:
    """Orthographic projections of ``points (P, 3)`` with ``colors (P, 3) uint8``, nearest drawn last.

    ``front`` looks along -z (x right, y up), ``side`` along -x (-z right... i.e. z to the left), ``top``
    along -y.
    """
    P = np.asarray(points, np.float64)
    panels = []
    lo, hi = (P.min(0), P.max(0)) if len(P) else (np.zeros(3), np.ones(3))
    span = max(float((hi - lo).max()), 1e-6) * 1.05
    c = (lo + hi) / 2
    for v in views:
        img = np.full((size, size, 3), 255, np.uint8)
        if v == "front":
            a, b, depth = P[:, 0], P[:, 1], P[:, 2]
            ca, cb = c[0], c[1]
        elif v == "side":
            a, b, depth = -P[:, 2], P[:, 1], P[:, 0]
            ca, cb = -c[2], c[1]
        else:
            a, b, depth = P[:, 0], -P[:, 2], P[:, 1]
            ca, cb = c[0], -c[2]
        x = ((a - ca) / span + 0.5) * (size - 1)
        y = (0.5 - (b - cb) / span) * (size - 1)
        order = np.argsort(depth, kind="stable")
        xi, yi = np.round(x[order]).astype(int), np.round(y[order]).astype(int)
        col = colors[order]
        for dy in range(-radius + 1, radius):
            for dx in range(-radius + 1, radius):
                ok = (xi + dx >= 0) & (xi + dx < size) & (yi + dy >= 0) & (yi + dy < size)
                img[yi[ok] + dy, xi[ok] + dx] = col[ok]
        if radius <= 1:
            ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
            img[yi[ok], xi[ok]] = col[ok]
        cv2.putText(img, v, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(img)
    return np.concatenate(panels, axis=1)


def label_colors(labels: np.ndarray) -> np.ndarray:
    """``(P, 3) uint8`` colours for integer labels."""
    labels = np.asarray(labels, np.int64)
    pal = palette(int(labels.max()) + 1 if len(labels) else 1)
    return pal[np.maximum(labels, 0)]


def boundary_preview(xyz: np.ndarray, sewing: np.ndarray, partner: np.ndarray, size: int = 320) -> np.ndarray:
    """Boundary points: sewing red, non-sewing grey, with a few partner links (front and side)."""
    col = np.where(np.asarray(sewing)[:, None], np.array([[0, 0, 230]], np.uint8), np.array([[160, 160, 160]], np.uint8))
    img = project_points(xyz, col.astype(np.uint8), size=size, radius=2)
    P = np.asarray(xyz, np.float64)
    if len(P):
        lo, hi = P.min(0), P.max(0)
        span = max(float((hi - lo).max()), 1e-6) * 1.05
        c = (lo + hi) / 2
        sew = np.flatnonzero(sewing)[::7]
        for k in sew:
            m = int(partner[k])
            if m < 0:
                continue
            p0 = (int(((P[k, 0] - c[0]) / span + 0.5) * (size - 1)), int((0.5 - (P[k, 1] - c[1]) / span) * (size - 1)))
            p1 = (int(((P[m, 0] - c[0]) / span + 0.5) * (size - 1)), int((0.5 - (P[m, 1] - c[1]) / span) * (size - 1)))
            cv2.line(img, p0, p1, (200, 120, 0), 1, cv2.LINE_AA)
    return img


def sketch_strip(images: np.ndarray) -> np.ndarray:
    """Sketch views side by side, ``(S, V*S, 3) uint8``, with a thin separator."""
    tiles = [cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_GRAY2BGR) for im in images]
    sep = np.full((images.shape[1], 2, 3), 128, np.uint8)
    out = []
    for t in tiles:
        out += [t, sep]
    return np.concatenate(out[:-1], axis=1) if out else np.zeros((1, 1, 3), np.uint8)


def write_png(path: str | os.PathLike, img: np.ndarray) -> None:
    """Encode ``img`` as PNG and write it atomically."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, buf.tobytes())
