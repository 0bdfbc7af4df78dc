"""Preview contact sheets (matplotlib Agg): per garment its drape on the avatar from the front and the side,
and its flat sewing pattern with every seam drawn in the colour of its stitch pair.

The 3D views are painter's-algorithm projections: triangles of the avatar (light grey) and of the panels
(coloured by label) are sorted by depth and drawn as one ``PolyCollection`` with Lambert shading, which is
fast and needs no 3D axes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from garmage.garment import LABELS, Garment

#: One colour per panel label (tab20-like, fixed so sheets are comparable).
LABEL_COLORS = {
    "collar": "#e6194b", "sleeve": "#3cb44b", "body_front": "#4363d8", "body_back": "#f58231",
    "body_side": "#911eb4", "skirt_pant_front": "#42d4f4", "skirt_pant_back": "#f032e6",
    "skirt_pant_side": "#bfef45", "hat": "#fabed4", "stripe": "#469990", "cuff": "#dcbeff",
    "waist": "#9a6324", "hem": "#fffac8", "pocket": "#800000", "ruffles": "#aaffc3", "unknown": "#808080",
}
_SEAM_CMAP = "tab20"


def _rgb(c: str) -> np.ndarray:
    from matplotlib.colors import to_rgb

    return np.array(to_rgb(c))


def _panel_rgb(garment: Garment, k: int) -> np.ndarray:
    """The colour of panel ``k``: its label's, or when no panel is labelled (a generated garment) one colour
    per panel (tab10), so that panels stay apart from each other and from the grey avatar."""
    p = garment.panels[k]
    if all(q.label == "unknown" for q in garment.panels):
        from matplotlib import colormaps

        return np.array(colormaps["tab10"](k % 10)[:3])
    return _rgb(LABEL_COLORS.get(p.label, "#808080"))


def _shade(tri: np.ndarray, base: np.ndarray, light: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    lam = np.abs(n @ light)  # two-sided cloth
    k = 0.45 + 0.55 * lam
    return np.clip(base * k[:, None], 0, 1)


def _view(ax, garment: Garment, body, view: str) -> None:
    from matplotlib.collections import PolyCollection

    sign = 1.0
    if view == "front":
        axes, depth, light = (0, 1), 2, np.array([0.3, 0.4, 0.86])
    elif view == "back":  # seen from -z: screen x = -x, nearer = smaller z
        axes, depth, light, sign = (0, 1), 2, np.array([-0.3, 0.4, -0.86]), -1.0
    else:  # side: seen from the avatar's left (+x), front (+z) to the right
        axes, depth, light = (2, 1), 0, np.array([0.86, 0.4, 0.3])
    light = light / np.linalg.norm(light)
    tris, cols, dep = [], [], []
    if body is not None:
        bt = body.vertices[body.faces]
        tris.append(bt)
        cols.append(_shade(bt, np.array([0.82, 0.82, 0.82]), light))
        dep.append(sign * bt[:, :, depth].mean(axis=1))
    for k, p in enumerate(garment.panels):
        t = p.xyz[p.faces]
        tris.append(t)
        cols.append(_shade(t, _panel_rgb(garment, k), light))
        dep.append(sign * t[:, :, depth].mean(axis=1) + 0.001)
    T = np.concatenate(tris)
    C = np.concatenate(cols)
    D = np.concatenate(dep)
    order = np.argsort(D, kind="stable")
    if view != "front":
        order = order  # increasing x: far (-x) first when viewed from +x
    P = T[order][:, :, list(axes)]
    if view == "back":
        P = P * np.array([-1.0, 1.0])
    pc = PolyCollection(P, facecolors=C[order], edgecolors="none", antialiased=False)
    ax.add_collection(pc)
    wide = view in ("front", "back")
    ax.set_xlim(-0.75 if wide else -0.45, 0.75 if wide else 0.45)
    ax.set_ylim(-0.02, 1.72)
    ax.set_aspect("equal")
    ax.axis("off")


def _pattern(ax, garment: Garment) -> None:
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection, PolyCollection

    polys, fcs = [], []
    for k, p in enumerate(garment.panels):
        polys.append(p.uv[p.faces])
        c = _panel_rgb(garment, k)
        fcs.append(np.repeat((0.55 + 0.45 * c)[None], len(p.faces), axis=0))
    ax.add_collection(PolyCollection(np.concatenate(polys), facecolors=np.concatenate(fcs), edgecolors="none"))
    segs = []
    for p in garment.panels:
        for loop in p.boundary:
            q = p.uv[np.r_[loop, loop[:1]]]
            segs.extend(np.stack([q[:-1], q[1:]], axis=1))
    ax.add_collection(LineCollection(segs, colors="0.35", linewidths=0.4))
    # seams: colour stitch pairs by the pair of panels they join (and run)
    st = garment.stitches
    if len(st):
        from garmage.synthetic.checks import _seam_runs

        cmap = colormaps[_SEAM_CMAP]
        runs = _seam_runs(garment)
        lines, colors = [], []
        for k, run in enumerate(runs):
            col = cmap(k % 20)
            for e in (0, 1):
                p = garment.panels[int(st[run[0], e, 0])]
                q = p.uv[st[run, e, 1]]
                lines.extend(np.stack([q[:-1], q[1:]], axis=1))
                colors.extend([col] * (len(q) - 1))
        if lines:
            ax.add_collection(LineCollection(lines, colors=colors, linewidths=1.1))
    allv = np.concatenate([p.uv for p in garment.panels])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")


def contact_sheet(garments: Sequence[Garment], out_png: str | os.PathLike, cols: int = 6, body=None,
                  dpi: int = 100, cell: tuple[float, float] = (4.2, 2.3),
                  views: tuple[str, str] = ("front", "side")) -> Path:
    """Render ``garments`` into one PNG (atomically). ``body`` defaults to the shared avatar; ``views`` are
    the two 3D views drawn before the flat pattern (``front``, ``back`` or ``side``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from garmage.io.atomic import atomic_path

    if body is None:
        from garmage.synthetic.body import get_body

        body = get_body()
    n = len(garments)
    cols = max(1, min(cols, n)) if n else 1
    rows = max(1, -(-n // cols))
    fig = plt.figure(figsize=(cols * cell[0], rows * cell[1]), dpi=dpi)
    fig.patch.set_facecolor("white")
    for k, g in enumerate(garments):
        r, c = divmod(k, cols)
        x0, y0 = c / cols, 1 - (r + 1) / rows
        w, h = 1 / cols, 1 / rows
        title_h = 0.14 * h
        w1, w2 = (0.27 if v != "side" else 0.17 for v in views)
        ax1 = fig.add_axes([x0 + 0.00 * w, y0, w1 * w, h - title_h])
        ax2 = fig.add_axes([x0 + w1 * w, y0, w2 * w, h - title_h])
        ax3 = fig.add_axes([x0 + (w1 + w2 + 0.01) * w, y0 + 0.02 * h, (0.98 - w1 - w2) * w, h - title_h - 0.04 * h])
        _view(ax1, g, body, views[0])
        _view(ax2, g, body, views[1])
        _pattern(ax3, g)
        cap = g.meta.caption or g.id
        if len(cap) > 70:
            cap = cap[:67] + "..."
        fig.text(x0 + 0.01 * w, y0 + h - 0.02 * h, f"{g.id}  ({len(g.panels)} panels)\n{cap}", fontsize=6.0,
                 va="top", ha="left")
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, facecolor="white")
    plt.close(fig)
    return out_png


__all__ = ["contact_sheet", "LABEL_COLORS", "LABELS"]
