"""A small hand-built garment for the post-processing and writer tests (two panels, a dart, a hole)."""

from __future__ import annotations

import numpy as np
import triangle

from garmage.garment import Garment, GarmentMeta, Panel


def _edge(a, b, n):
    t = np.linspace(0.0, 1.0, n + 1)[:-1, None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))


def _mesh(loops, spacing):
    pts = np.concatenate(loops)
    off = np.r_[0, np.cumsum([len(l) for l in loops])]
    seg = np.concatenate([np.c_[np.arange(a, b), np.r_[np.arange(a + 1, b), a]] for a, b in zip(off[:-1], off[1:])])
    data = {"vertices": pts, "segments": seg}
    if len(loops) > 1:
        data["holes"] = np.array([l.mean(0) for l in loops[1:]])
    out = triangle.triangulate(data, f"pq25a{spacing**2 * 0.65:.8f}Y")
    uv, faces = out["vertices"], out["triangles"].astype(np.int64)
    e1, e2 = uv[faces[:, 1]] - uv[faces[:, 0]], uv[faces[:, 2]] - uv[faces[:, 0]]
    a = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    faces[a < 0] = faces[a < 0][:, ::-1]
    return uv, faces


def toy_garment(spacing: float = 0.02) -> Garment:
    """Front (0.4 x 0.6 m, a 10 x 12 cm dart in its bottom edge) and back (0.4 x 0.6 m, a round hole),
    stitched along both side edges (reversed, as garments are) and along the dart's two legs."""
    n_side = int(round(0.6 / spacing))
    n_w = int(round(0.4 / spacing))
    n_d = 6
    # front, counter-clockwise from bottom-left; the dart is a V notch in the bottom edge
    fr = [_edge((0, 0), (0.15, 0), int(round(0.15 / spacing))),
          _edge((0.15, 0), (0.2, 0.12), n_d), _edge((0.2, 0.12), (0.25, 0), n_d),
          _edge((0.25, 0), (0.4, 0), int(round(0.15 / spacing))),
          _edge((0.4, 0), (0.4, 0.6), n_side), _edge((0.4, 0.6), (0, 0.6), n_w), _edge((0, 0.6), (0, 0), n_side)]
    front = np.concatenate(fr)
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    hole = np.c_[0.2 + 0.06 * np.cos(th), 0.4 - 0.06 * np.sin(th)]  # clockwise
    bk = [_edge((0, 0), (0.4, 0), n_w), _edge((0.4, 0), (0.4, 0.6), n_side), _edge((0.4, 0.6), (0, 0.6), n_w),
          _edge((0, 0.6), (0, 0), n_side)]
    back = np.concatenate(bk)
    uf, ff = _mesh([front], spacing)
    ub, fb = _mesh([back, hole], spacing)
    # 3D: the front bulges towards +z, the back is flat at z = -0.1, both stand at y in [1.0, 1.6]
    xf = np.c_[uf[:, 0] - 0.2, uf[:, 1] + 1.0, 0.1 + 0.08 * np.sin(np.pi * uf[:, 0] / 0.4)]
    xb = np.c_[0.2 - ub[:, 0], ub[:, 1] + 1.0, np.full(len(ub), -0.1)]
    panels = (Panel("front", "body_front", uf, xf, ff), Panel("back", "body_back", ub, xb, fb))
    o = np.r_[0, np.cumsum([len(e) for e in fr])]
    ob = np.r_[0, np.cumsum([len(e) for e in bk])]
    ring_f, ring_b = len(front), len(back)
    st = []
    # front right side (edge 4, up) <-> back left side as seen from the back (edge 3, down): reversed
    for k in range(n_side + 1):
        st.append(((0, (o[4] + k) % ring_f), (1, (ob[3] + n_side - k) % ring_b)))
    # front left side (edge 6, down) <-> back right side (edge 1, up)
    for k in range(n_side + 1):
        st.append(((0, (o[6] + k) % ring_f), (1, (ob[1] + n_side - k) % ring_b)))
    # dart: leg 1 (edge 1, up to the tip) <-> leg 2 (edge 2, down from the tip), tip excluded
    for k in range(n_d):
        st.append(((0, o[1] + k), (0, (o[2] + n_d - k) % ring_f)))
    return Garment("toy", panels, np.array(st, np.int64), GarmentMeta(category="tops", caption="toy top"))
