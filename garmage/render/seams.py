"""What the Jigsaw's errors look like: true vs predicted point stitches of one garment (matplotlib Agg).

:func:`seam_comparison` draws a garment's boundary points (coloured by panel) from the front (x–y) and the
side (z–y) twice: left the true stitches, right the predicted ones, each a segment between the two stitched
points. A predicted stitch is green when the predicted partner lies within ``tol`` (3D) of the true
partner, red otherwise (a wrong or spurious partner); the title carries the counts and the AMD.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _segments(xyz: np.ndarray, partner: np.ndarray, axes: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(k, 2, 2)`` 2D segments of the directed matches ``i -> partner[i]`` (each unordered pair once) and
    their source indices."""
    i = np.flatnonzero(partner >= 0)
    j = partner[i]
    keep = i < j
    keep |= partner[j] != i                         # one-directional matches are drawn too
    i, j = i[keep], j[keep]
    a, b = axes
    seg = np.stack([xyz[i][:, [a, b]], xyz[j][:, [a, b]]], 1)
    return seg, i


def seam_comparison(xyz: np.ndarray, panel: np.ndarray, true_partner: np.ndarray, pred_partner: np.ndarray,
                    out_png: str | os.PathLike, *, tol: float = 0.01, title: str = "", dpi: int = 110) -> Path:
    """Write the true-vs-predicted stitch picture of one garment to ``out_png`` (atomically).

    Parameters
    ----------
    xyz : (n, 3) float — boundary points (m); panel : (n,) int
    true_partner, pred_partner : (n,) int — partner index per point, ``-1`` = none
    tol : 3D distance (m) between the predicted and the true partner under which a stitch counts as right.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from garmage.io.atomic import atomic_path

    xyz = np.asarray(xyz, np.float64)
    panel = np.asarray(panel, np.int64)
    tp, pp = np.asarray(true_partner, np.int64), np.asarray(pred_partner, np.int64)
    both = (pp >= 0) & (tp >= 0)
    err = np.full(len(xyz), np.inf)
    err[both] = np.linalg.norm(xyz[pp[both]] - xyz[tp[both]], axis=1)
    right = err <= tol
    amd = float(err[both].mean() * 1e3) if both.any() else float("nan")
    cmap = plt.get_cmap("tab20")
    colors = cmap(panel % 20)
    fig, axs = plt.subplots(2, 2, figsize=(9.0, 9.0), dpi=dpi)
    for col, (name, partner) in enumerate((("true", tp), ("predicted", pp))):
        for row, axes in enumerate(((0, 1), (2, 1))):
            ax = axs[row][col]
            ax.scatter(xyz[:, axes[0]], xyz[:, axes[1]], s=1.5, c=colors, linewidths=0)
            seg, src = _segments(xyz, partner, axes)
            if len(seg):
                c = "#1f77b4" if name == "true" else np.where(right[src][:, None], [[0.1, 0.6, 0.1, 0.8]],
                                                               [[0.85, 0.1, 0.1, 0.8]])
                ax.add_collection(LineCollection(seg, colors=c, linewidths=0.6))
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name} stitches, {'front (x-y)' if axes[0] == 0 else 'side (z-y)'}", fontsize=8)
    n_pred, n_true = int((pp >= 0).sum()), int((tp >= 0).sum())
    fig.suptitle(f"{title}\n{n_true} points with a true partner, {n_pred} predicted; "
                 f"{int(right.sum())} within {tol * 1e3:.0f} mm (green), {int(n_pred - right.sum())} not (red); "
                 f"AMD {amd:.1f} mm", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out_png
