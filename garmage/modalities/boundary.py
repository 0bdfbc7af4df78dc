"""Boundary points of a Garmage (paper §5.1) and their sewing labels — GarmageJigsaw's inputs and targets.

Extraction (per panel ``i``, exactly the paper's Eq. 6–7):

1. ``∂I_i = M \\ (M ⊖ Λ)`` with ``M`` the :func:`~garmage.garmage_image.inside` mask at threshold ``t``
   (``alpha > 0 and alpha >= t``), ``Λ`` the 3x3 elliptical structuring element (OpenCV's
   ``MORPH_ELLIPSE`` 3x3, the 4-neighbour cross), the image border counting as empty. ``t`` is required
   of every caller: ``0`` on ground-truth Garmages (every touched pixel), ``INSIDE = 0.5`` on generated
   soft ones (whose alpha is nowhere exactly 0);
2. the pixels of ``∂I_i`` are ordered into closed loops by border following (``cv2.findContours``,
   ``CHAIN_APPROX_NONE``, outer contours and holes) — with 8-connected foreground its border pixels are
   exactly the pixels with an empty 4-neighbour, i.e. ``∂I_i``;
3. each loop is lifted to 3D through the xyz channels and ``B_i`` (``xyz * s + o``);
4. each loop is resampled at a uniform 3D arc-length spacing (the particle distance, default 1 cm):
   ``n = max(1, round(L / spacing))`` points at arc lengths ``k L / n``, positions (3D and 2D) linearly
   interpolated between consecutive boundary pixels.

Sewing labels and partners (the ground truth, from the garment's vertex stitches), rule:

* a mesh boundary segment ``(a, b)`` of panel ``i`` (consecutive vertices of a boundary loop) is *stitched*
  when there are stitches ``a -- a'`` and ``b -- b'`` with ``a'`` and ``b'`` on the same panel ``j`` and at
  most :data:`MAX_PARTNER_GAP` steps apart along a boundary loop of ``j`` (``a' == b'`` allowed: gathers);
  the first such pair in stitch order wins when there are several (multi-layer seams);
* a boundary point is projected (in pixel units of its panel) onto the nearest mesh boundary segment; it
  is *sewing* when that segment is stitched and the projection is within ``tol_px`` pixels;
* its partner is the boundary point of panel ``j`` nearest (in ``j``'s pixel units) to
  ``(1 - t) q(a') + t q(b')``, ``t`` the projection parameter along ``(a, b)`` — the stitch correspondence
  interpolated linearly along the seam. ``partner = -1`` for non-sewing points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from garmage.garment import Garment
from garmage.frames import frame_of
from garmage.garmage_image import TOUCHED, Garmage, inside

#: Largest boundary-loop index gap between the partners of a stitched segment's two ends.
MAX_PARTNER_GAP = 3
_CROSS = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


@dataclass(frozen=True, eq=False)
class BoundaryPoints:
    """Resampled boundary points of a garment's panels.

    xyz : (K, 3) float32 — world positions (metres)
    uv : (K, 2) float32 — normalised pixel coordinates ``q = (col, row) / R`` in the panel's image
    panel : (K,) int64 — panel index
    loop : (K,) int64 — loop index (garment-wide, consecutive points of a loop are neighbours)
    sewing : (K,) bool — ground-truth sewing label
    partner : (K,) int64 — index of the ground-truth partner point, ``-1`` if none
    """

    xyz: np.ndarray
    uv: np.ndarray
    panel: np.ndarray
    loop: np.ndarray
    sewing: np.ndarray
    partner: np.ndarray

    def __len__(self) -> int:
        return int(len(self.xyz))

    def arrays(self, prefix: str = "boundary_") -> dict[str, np.ndarray]:
        return {f"{prefix}{k}": getattr(self, k) for k in ("xyz", "uv", "panel", "loop", "sewing", "partner")}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray], prefix: str = "boundary_") -> "BoundaryPoints":
        return cls(*(np.asarray(d[f"{prefix}{k}"]) for k in ("xyz", "uv", "panel", "loop", "sewing", "partner")))


def boundary_mask(alpha: np.ndarray, *, threshold: float) -> np.ndarray:
    """``∂I``: ``(R, R) bool`` inside pixels (at ``threshold``) minus the 3x3-ellipse erosion (border = empty)."""
    occ = inside(np.asarray(alpha), threshold).astype(np.uint8)
    ero = cv2.erode(occ, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (occ > 0) & (ero == 0)


def _loops(alpha: np.ndarray, threshold: float) -> list[np.ndarray]:
    occ = np.pad(inside(np.asarray(alpha), threshold).astype(np.uint8), 1)
    contours, _ = cv2.findContours(occ, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    return [c.reshape(-1, 2)[:, ::-1] - 1 for c in contours if len(c)]  # (L, 2) (row, col)


def _resample_loop(p3: np.ndarray, p2: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a closed polyline ``p3 (L, 3)`` (with attached ``p2 (L, 2)``) at uniform arc length."""
    if len(p3) == 1:
        return p3, p2
    nxt = np.roll(np.arange(len(p3)), -1)
    seg = np.linalg.norm(p3[nxt] - p3, axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    total = cum[-1]
    if total <= 1e-12:
        return p3[:1], p2[:1]
    n = max(1, int(round(total / spacing)))
    t = np.arange(n) * (total / n)
    k = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(p3) - 1)
    f = ((t - cum[k]) / np.maximum(seg[k], 1e-15))[:, None]
    return p3[k] * (1 - f) + p3[nxt[k]] * f, p2[k] * (1 - f) + p2[nxt[k]] * f


def extract_boundary_points(g: Garmage, spacing: float = 0.01, *, threshold: float) -> BoundaryPoints:
    """Boundary points of every panel of ``g`` at 3D ``spacing`` (metres), unlabelled (no sewing).

    ``threshold`` (required) is the inside threshold of step 1 (module docstring): ``0`` on ground truth,
    :data:`~garmage.garmage_image.INSIDE` on generated Garmages.

    Returns
    -------
    BoundaryPoints
    """
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    R = g.resolution
    xyz, uv, panel, loop = [], [], [], []
    n_loop = 0
    for i in range(g.n_panels):
        img = g.images[i]
        for rc in _loops(img[..., 3], threshold):
            p3 = img[rc[:, 0], rc[:, 1], :3].astype(np.float64) * g.bbox[i, 3:] + g.bbox[i, :3]
            q = (rc[:, ::-1].astype(np.float64) + 0.5) / R
            a, b = _resample_loop(p3, q, spacing)
            xyz.append(a)
            uv.append(b)
            panel.append(np.full(len(a), i, np.int64))
            loop.append(np.full(len(a), n_loop, np.int64))
            n_loop += 1
    if not xyz:
        z = np.zeros(0, np.int64)
        return BoundaryPoints(np.zeros((0, 3), np.float32), np.zeros((0, 2), np.float32), z, z.copy(),
                              np.zeros(0, bool), z.copy())
    k = sum(len(a) for a in xyz)
    return BoundaryPoints(np.concatenate(xyz).astype(np.float32), np.concatenate(uv).astype(np.float32),
                          np.concatenate(panel), np.concatenate(loop), np.zeros(k, bool), np.full(k, -1, np.int64))


def _project(points: np.ndarray, a: np.ndarray, b: np.ndarray, step: float = 0.5):
    """Nearest segment ``(a[e], b[e])`` for each of ``points (K, 2)``: ``(index (K,), t (K,), distance (K,))``.

    Candidates come from a KD-tree over points spaced ``step`` along every segment; the exact projection is
    then taken on the candidate segment and its two loop neighbours (``e - 1``, ``e + 1``).
    """
    from scipy.spatial import cKDTree

    E = len(a)
    ab = b - a
    L = np.linalg.norm(ab, axis=1)
    n = np.maximum(1, np.ceil(L / step).astype(np.int64)) + 1
    seg = np.repeat(np.arange(E), n)
    start = np.r_[0, np.cumsum(n)[:-1]]
    f = (np.arange(len(seg)) - start[seg]) / (n[seg] - 1)
    samples = a[seg] + f[:, None] * ab[seg]
    _, k = cKDTree(samples).query(points)
    cand = np.stack([seg[k] - 1, seg[k], seg[k] + 1], 1) % E  # (K, 3)
    A, AB = a[cand], ab[cand]
    L2 = np.maximum((AB ** 2).sum(-1), 1e-18)
    t = np.clip(((points[:, None] - A) * AB).sum(-1) / L2, 0.0, 1.0)
    d = np.linalg.norm(A + t[..., None] * AB - points[:, None], axis=-1)
    j = d.argmin(1)
    r = np.arange(len(points))
    return cand[r, j], t[r, j], d[r, j]


def label_sewing(bp: BoundaryPoints, garment: Garment, g: Garmage, tol_px: float = 2.0) -> BoundaryPoints:
    """Sewing labels and partners of boundary points from the garment's vertex stitches (rule: module doc).

    Parameters
    ----------
    bp : BoundaryPoints
        From :func:`extract_boundary_points` on ``g``.
    garment : Garment
        The source garment (its panels in the same order as ``g``).
    g : Garmage
    tol_px : float
        Largest distance (pixels) from a boundary point to a stitched mesh segment for it to be sewing.
    """
    from scipy.spatial import cKDTree

    K = len(bp)
    sewing = np.zeros(K, bool)
    partner = np.full(K, -1, np.int64)
    st = np.asarray(garment.stitches, np.int64).reshape(-1, 2, 2)
    if K == 0 or len(st) == 0:
        return BoundaryPoints(bp.xyz, bp.uv, bp.panel, bp.loop, sewing, partner)
    R = g.resolution
    panels = garment.panels
    qpix = [frame_of(g, i).pixel_coords(p.uv) * R for i, p in enumerate(panels)]
    # vertex -> (loop id, position, loop length) on its panel's mesh boundary
    loop_pos: list[dict[int, tuple[int, int, int]]] = []
    for p in panels:
        d: dict[int, tuple[int, int, int]] = {}
        for li, lp in enumerate(p.boundary):
            for k, v in enumerate(lp.tolist()):
                d.setdefault(v, (li, k, len(lp)))
        loop_pos.append(d)
    partners: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for (i0, v0), (i1, v1) in st.tolist():
        partners.setdefault((i0, v0), []).append((i1, v1))
        partners.setdefault((i1, v1), []).append((i0, v0))

    def seam_partner(i: int, a: int, b: int) -> tuple[int, int, int] | None:
        for j, pa in partners.get((i, a), ()):
            for j2, pb in partners.get((i, b), ()):
                if j2 != j:
                    continue
                la, lb = loop_pos[j].get(pa), loop_pos[j].get(pb)
                if la is None or lb is None or la[0] != lb[0]:
                    continue
                gap = abs(la[1] - lb[1])
                if min(gap, la[2] - gap) <= MAX_PARTNER_GAP:
                    return j, pa, pb
        return None

    pts_pix = bp.uv.astype(np.float64) * R
    stitched_v = {key for key in partners}
    trees: dict[int, tuple[cKDTree, np.ndarray]] = {}
    for j in np.unique(bp.panel):
        sel = np.flatnonzero(bp.panel == j)
        trees[int(j)] = (cKDTree(pts_pix[sel]), sel)
    for i, p in enumerate(panels):
        sel = np.flatnonzero(bp.panel == i)
        if len(sel) == 0 or not p.boundary:
            continue
        # boundary segments (a, b) per loop; in general a loop's segments are consecutive in this array
        # except across loops, so _project's "neighbour" candidates may cross a loop seam harmlessly
        a_idx = np.concatenate(p.boundary)
        b_idx = np.concatenate([np.roll(lp, -1) for lp in p.boundary])
        info = np.full((len(a_idx), 3), -1, np.int64)  # (j, a', b') per stitched segment
        for e, (a, b) in enumerate(zip(a_idx.tolist(), b_idx.tolist())):
            if (i, a) in stitched_v and (i, b) in stitched_v:
                hit = seam_partner(i, a, b)
                if hit is not None:
                    info[e] = hit
        if not (info[:, 0] >= 0).any():
            continue
        e, t, d = _project(pts_pix[sel], qpix[i][a_idx], qpix[i][b_idx])
        ok = (info[e, 0] >= 0) & (d <= tol_px)
        if not ok.any():
            continue
        k_ok = np.flatnonzero(ok)
        j_of = info[e[k_ok], 0]
        for j in np.unique(j_of):
            if int(j) not in trees:
                continue
            m = k_ok[j_of == j]
            pa, pb = info[e[m], 1], info[e[m], 2]
            target = (1 - t[m, None]) * qpix[j][pa] + t[m, None] * qpix[j][pb]
            tree, jsel = trees[int(j)]
            _, nn = tree.query(target)
            sewing[sel[m]] = True
            partner[sel[m]] = jsel[nn]
    return BoundaryPoints(bp.xyz, bp.uv, bp.panel, bp.loop, sewing, partner)


def boundary_points(garment: Garment, g: Garmage, spacing: float = 0.01, threshold: float = TOUCHED,
                    tol_px: float = 2.0) -> BoundaryPoints:
    """:func:`extract_boundary_points` then :func:`label_sewing`: ground truth only (it needs the source
    garment ``g`` was rasterized from), hence the default ``threshold = TOUCHED`` (every touched pixel)."""
    return label_sewing(extract_boundary_points(g, spacing, threshold=threshold), garment, g, tol_px)


def partner_stats(bp: BoundaryPoints) -> dict[str, float]:
    """Figures of a labelled set: counts, sewing fraction, partner symmetry, mean partner 3D distance (m)."""
    K = len(bp)
    sew = np.flatnonzero(bp.sewing)
    out = {"points": float(K), "sewing": float(len(sew)), "sewing_fraction": float(len(sew) / K) if K else 0.0}
    if len(sew):
        pp = bp.partner[bp.partner[sew]]
        # symmetric: the partner's partner is the point itself or a neighbour on the same loop
        near = (pp >= 0) & (np.abs(pp - sew) <= 1) & (bp.loop[np.maximum(pp, 0)] == bp.loop[sew])
        out["partner_symmetry"] = float(near.mean())
        out["partner_distance_m"] = float(np.linalg.norm(bp.xyz[sew] - bp.xyz[bp.partner[sew]], axis=1).mean())
    return out
