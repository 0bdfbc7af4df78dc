"""Fast garment previews without matplotlib: a painter's-algorithm triangle rasterizer (the scanline kernel of
:mod:`garmage.raster_kernels`, faces drawn far to near so the nearest wins) and OpenCV lines.

:func:`garment_preview` gives one ``(H, W, 3) uint8`` BGR image: the garment on the avatar from two views
(``front``, ``back`` or ``side``; Lambert-shaded, two-sided) and the flat sewing pattern, every seam drawn
in the colour of its stitch run (:func:`garmage.synthetic.checks._seam_runs`) on both of its sides. A
70 k-triangle garment renders in ~0.1 s, where :func:`garmage.render.contact_sheet` (matplotlib
``PolyCollection``) takes ~2 s.
"""

from __future__ import annotations

import numpy as np

from garmage.garment import Garment

__all__ = ["render_view", "render_pattern", "garment_preview"]

#: (screen axes, depth axis, depth sign, mirror screen x, light direction, x window half-width)
_VIEWS = {"front": ((0, 1), 2, 1.0, False, (0.3, 0.4, 0.86), 0.75),
          "back": ((0, 1), 2, -1.0, True, (-0.3, 0.4, -0.86), 0.75),
          "side": ((2, 1), 0, 1.0, False, (0.86, 0.4, 0.3), 0.45)}
_Y_RANGE = (-0.02, 1.72)


def _fill(pix: np.ndarray, faces: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Face ids ``(H, W) int32`` (-1 = empty) of triangles ``faces (f, 3)`` at pixel positions ``pix (n, 2)``
    = (col, row), drawn in order (a later face overwrites)."""
    from garmage.raster_kernels import raster_kernel

    ids = np.full(shape, -1, np.int32)
    if len(faces):
        coef = np.zeros((len(faces), 6))
        raster_kernel(np.ascontiguousarray(pix, np.float64), np.ascontiguousarray(faces, np.int64), coef, ids)
    return ids


def _colors(garment: Garment) -> list[np.ndarray]:
    from garmage.render.contact import _panel_rgb

    return [_panel_rgb(garment, k) for k in range(len(garment.panels))]


def render_view(garment: Garment, body=None, view: str = "front", size: tuple[int, int] = (360, 310)) -> np.ndarray:
    """The garment (and ``body``: anything with ``vertices (v, 3)`` and ``faces (f, 3)``) from ``view``:
    ``(H, W, 3) uint8`` BGR, white background, the avatar light grey, panels in their colours."""
    axes, depth, sign, mirror, light, half = _VIEWS[view]
    light = np.asarray(light) / np.linalg.norm(light)
    H, W = size
    V, F, C = [], [], []
    off = 0
    cols = _colors(garment)
    parts = ([(body.vertices, body.faces, np.array([0.82, 0.82, 0.82]), 0.0)] if body is not None else []) + \
        [(p.xyz, p.faces, cols[k], 0.001) for k, p in enumerate(garment.panels)]
    dep = []
    for v, f, base, lift in parts:
        v = np.asarray(v, np.float64)
        t = v[f]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        C.append(np.clip(base[None] * (0.45 + 0.55 * np.abs(n @ light))[:, None], 0, 1))
        dep.append(sign * t[:, :, depth].mean(1) + lift)
        V.append(v)
        F.append(np.asarray(f, np.int64) + off)
        off += len(v)
    if not V:
        return np.full((H, W, 3), 255, np.uint8)
    V, F, C, D = np.concatenate(V), np.concatenate(F), np.concatenate(C), np.concatenate(dep)
    x = V[:, axes[0]] * (-1.0 if mirror else 1.0)
    y = V[:, axes[1]]
    pix = np.c_[(x + half) / (2 * half) * W, (_Y_RANGE[1] - y) / (_Y_RANGE[1] - _Y_RANGE[0]) * H]
    order = np.argsort(D, kind="stable")                     # far first: the nearest face is drawn last
    ids = _fill(pix, F[order], (H, W))
    img = np.full((H, W, 3), 255, np.uint8)
    m = ids >= 0
    img[m] = (C[order][ids[m]][:, ::-1] * 255).astype(np.uint8)   # RGB -> BGR
    return img


def render_pattern(garment: Garment, size: tuple[int, int] = (360, 480), pad: int = 8) -> np.ndarray:
    """The flat pattern: panels filled (light tint of their colour), outlines dark grey, seams coloured by
    stitch run (tab20) on both sides. ``(H, W, 3) uint8`` BGR, aspect ratio kept."""
    import cv2
    from matplotlib import colormaps

    H, W = size
    img = np.full((H, W, 3), 255, np.uint8)
    if not garment.panels:
        return img
    allv = np.concatenate([p.uv for p in garment.panels])
    lo, hi = allv.min(0), allv.max(0)
    s = min((W - 2 * pad) / max(hi[0] - lo[0], 1e-6), (H - 2 * pad) / max(hi[1] - lo[1], 1e-6))

    def px(uv):
        return np.c_[pad + (uv[:, 0] - lo[0]) * s, H - pad - (uv[:, 1] - lo[1]) * s]

    cols = _colors(garment)
    P = [px(p.uv) for p in garment.panels]
    off = np.r_[0, np.cumsum([len(p) for p in P])]
    F = np.concatenate([p.faces + o for p, o in zip(garment.panels, off[:-1])])
    tint = np.concatenate([np.repeat((0.55 + 0.45 * c)[None], len(p.faces), 0) for p, c in zip(garment.panels, cols)])
    ids = _fill(np.concatenate(P), F, (H, W))
    m = ids >= 0
    img[m] = (tint[ids[m]][:, ::-1] * 255).astype(np.uint8)
    for p, q in zip(garment.panels, P):
        for loop in p.boundary:
            cv2.polylines(img, [np.round(q[loop]).astype(np.int32)], True, (90, 90, 90), 1, cv2.LINE_AA)
    if len(garment.stitches):
        from garmage.synthetic.checks import _seam_runs

        cmap = colormaps["tab20"]
        st = garment.stitches
        for k, run in enumerate(_seam_runs(garment)):
            c = tuple(int(255 * v) for v in cmap(k % 20)[:3][::-1])
            for e in (0, 1):
                q = P[int(st[run[0], e, 0])][st[run, e, 1]]
                if len(q) > 1:
                    cv2.polylines(img, [np.round(q).astype(np.int32)], False, c, 2, cv2.LINE_AA)
                else:
                    cv2.circle(img, tuple(np.round(q[0]).astype(int)), 2, c, -1, cv2.LINE_AA)
    return img


def garment_preview(garment: Garment, body=None, title: str = "", views: tuple[str, ...] = ("front", "back"),
                    height: int = 360) -> np.ndarray:
    """Two (or more) 3D views + the flat pattern side by side under a one-line title: ``(H, W, 3) uint8`` BGR."""
    import cv2

    tiles = [render_view(garment, body, v, (height, int(height * (0.86 if v != "side" else 0.52)))) for v in views]
    tiles.append(render_pattern(garment, (height, int(height * 1.3))))
    sep = np.full((height, 4, 3), 255, np.uint8)
    row = np.concatenate([x for t in tiles for x in (t, sep)][:-1], axis=1)
    head = np.full((22, row.shape[1], 3), 255, np.uint8)
    text = f"{garment.id}  ({len(garment.panels)} panels, {len(garment.stitches)} stitches)  {title}"
    cv2.putText(head, text[:150], (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([head, row])
