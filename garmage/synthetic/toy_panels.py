"""Toy Garmage-like panel images for model tests and benchmarks (no garment, no rasterizer).

:func:`toy_panel_images` draws ``n`` single-panel images: an outline (ellipse, a star-shaped blob of a few
harmonics, or a convex polygon) as alpha, and as xyz a bent sheet — optionally with a small ripple — under
a random rotation, normalised by its bbox half-extents like a real Garmage (zero outside the outline).
They exercise the VAE's loss, metrics and throughput with panel-like statistics in milliseconds, where a
procedural garment + rasterization takes seconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["toy_panel_images"]


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    a, b, c, d = q / np.linalg.norm(q)
    return np.array([[a*a+b*b-c*c-d*d, 2*(b*c-a*d), 2*(b*d+a*c)],
                     [2*(b*c+a*d), a*a-b*b+c*c-d*d, 2*(c*d-a*b)],
                     [2*(b*d-a*c), 2*(c*d+a*b), a*a-b*b-c*c+d*d]])


def toy_panel_images(n: int, R: int, seed: int = 0, *, polygons: bool = False, harmonics: int = 4,
                     ripple: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(n, R, R, 4)`` float32 images (xyz in [-1, 1], binary alpha) and ``(n, 3)`` float32 half-extents (m).

    polygons : also draw convex polygons (a third of the outlines) besides ellipses and blobs (half each
        otherwise); harmonics : cosine terms of the blob radius; ripple : add a small wave across the sheet.
    Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    c = (np.arange(R) + 0.5) / R * 2 - 1
    u, v = np.meshgrid(c, -c)
    rho, th = np.hypot(u, v), np.arctan2(v, u)
    imgs, hs = np.zeros((n, R, R, 4), np.float32), np.zeros((n, 3), np.float32)
    for i in range(n):
        kind = int(rng.integers(0, 3)) if polygons else (0 if rng.random() < 0.5 else 1)
        if kind == 0:
            a, b = rng.uniform(0.6, 0.98, 2)
            inside = (u / a) ** 2 + (v / b) ** 2 <= 1
        elif kind == 1:
            r = 0.75 + sum(rng.uniform(-0.1, 0.1) * np.cos(m * th + rng.uniform(0, 6.3))
                           for m in range(1, harmonics + 1))
            inside = rho <= r
        else:
            m = rng.integers(4, 7)
            ang, rad = np.sort(rng.uniform(0, 2 * np.pi, m)), rng.uniform(0.7, 1.0, m)
            px, py = rad * np.cos(ang), rad * np.sin(ang)
            inside = np.ones_like(u, bool)
            for j in range(m):                                   # a half-plane per edge (m <= 6)
                x0, y0, x1, y1 = px[j], py[j], px[(j + 1) % m], py[(j + 1) % m]
                inside &= (x1 - x0) * (v - y0) - (y1 - y0) * (u - x0) >= 0
            if inside.sum() < 0.1 * R * R:
                inside = (u / 0.8) ** 2 + (v / 0.8) ** 2 <= 1
        w, h = rng.uniform(0.1, 0.6, 2)
        X, Y = u * w / 2, v * h / 2
        k = rng.uniform(0.5, 4.0) * rng.choice([-1, 1])
        z = (1 - np.cos(k * X)) / k
        if ripple:
            z = z + rng.uniform(0, 0.02) * np.sin(rng.uniform(2, 8) * Y + rng.uniform(0, 6))
        P = np.stack([np.sin(k * X) / k, Y, z], -1) @ _quaternion_matrix(rng.normal(size=4)).T
        lo, hi = P[inside].min(0), P[inside].max(0)
        o, s = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-4)
        imgs[i, ..., :3] = np.where(inside[..., None], (P - o) / s, 0)
        imgs[i, ..., 3] = inside
        hs[i] = s
    return imgs, hs
