"""Meshing of one panel: constrained Delaunay triangulation of its seam-resampled outline, and the 3D lift.

Triangulation. The outline loops (outer first, then holes; their points are the panel's first vertices, in
order) are the segments of a planar straight-line graph; each hole gets a seed point inside it. Shewchuk's
Triangle builds a constrained quality Delaunay mesh with switches ``p q<min_angle> a<max_area> Y``:
``max_area = 1.5 * sqrt(3) / 4 * max_edge**2`` (the GarmentCode reader's bound), ``Y`` forbids Steiner
points on the outline so that the seam points stay exactly the mesh boundary (retried without ``Y`` if
Triangle refuses; the original points then still come first). Triangles are counter-clockwise in uv.

3D lift. Every vertex's 3D position is sampled from the Garmage: the vertex's pattern position maps to a
continuous pixel position (pixel centres at integers); the four surrounding pixels are mixed bilinearly
over those that are *valid* (``alpha > valid_alpha``), the weights renormalised; a vertex with no valid
neighbour, and by default every outline vertex, takes the nearest valid pixel (sparse pooling stores the
outline's own 3D position in the outline pixels, so this puts the boundary on the cloth's edge). Normalised
xyz are mapped to metres by the panel's box. 2D and 3D therefore share the vertex order exactly.
"""

from __future__ import annotations

import math

import numpy as np

from garmage.garmage_image import PanelFrame
from garmage.mesh import signed_areas_2d
from garmage.postprocess.contours import pattern_to_pixels


class MeshError(ValueError):
    """A panel that cannot be meshed; one line naming the problem."""


def _cdt(vertices: np.ndarray, segments: np.ndarray, holes: np.ndarray, switches: str) -> dict:
    """The one call into ``triangle`` (constrained Delaunay); kept behind this function."""
    import triangle

    data = {"vertices": vertices, "segments": segments}
    if len(holes):
        data["holes"] = holes
    return triangle.triangulate(data, switches)


def _hole_seed(loop: np.ndarray) -> np.ndarray:
    """A point strictly inside the simple polygon ``loop (n, 2)``: centroid of its largest CDT triangle."""
    n = len(loop)
    seg = np.c_[np.arange(n), (np.arange(n) + 1) % n]
    out = _cdt(loop, seg, np.zeros((0, 2)), "pQ")
    v, f = np.asarray(out["vertices"]), np.asarray(out["triangles"]).reshape(-1, 3)
    a = np.abs(signed_areas_2d(v, f))
    return v[f[int(np.argmax(a))]].mean(0)


def triangulate_panel(loops: list[np.ndarray], *, max_edge: float, min_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Quality CDT of a panel outline.

    Parameters
    ----------
    loops : list of (n_l, 2) float
        Outer loop first, then holes (metres, any orientation).
    max_edge : float
        Target edge length (m), the particle distance.
    min_angle : float
        Triangle's quality bound in degrees (at most 34).

    Returns
    -------
    uv : (n, 2) float64
        The loop points first (concatenated, unchanged), then interior points.
    faces : (f, 3) int64
        Counter-clockwise triangles; every vertex is used.

    Raises
    ------
    MeshError
    """
    if not 0 <= min_angle <= 34:
        raise MeshError(f"min_angle must be in [0, 34] degrees, got {min_angle}")
    pts = np.concatenate(loops)
    n = len(pts)
    off = np.r_[0, np.cumsum([len(l) for l in loops])]
    seg = np.concatenate([np.c_[np.arange(a, b), np.r_[np.arange(a + 1, b), a]] for a, b in zip(off[:-1], off[1:])])
    centre = pts.mean(0)
    scale = float(max_edge)
    v = (pts - centre) / scale
    holes = np.array([_hole_seed(v[a:b]) for a, b in zip(off[1:-1], off[2:])]).reshape(-1, 2)
    area = 1.5 * math.sqrt(3.0) / 4.0
    out = None
    for sw in (f"pq{min_angle:.4f}a{area:.6f}YQ", f"pq{min_angle:.4f}a{area:.6f}Q"):
        try:
            out = _cdt(v, seg, holes, sw)
        except Exception:  # noqa: BLE001 - Triangle fails in many ways
            out = None
            continue
        vv = np.asarray(out.get("vertices", np.zeros((0, 2))))
        if len(vv) >= n and np.allclose(vv[:n], v, atol=1e-9) and len(out.get("triangles", [])):
            break
        out = None
    if out is None:
        raise MeshError(f"triangulation failed ({n} outline points)")
    uv = np.asarray(out["vertices"], np.float64) * scale + centre
    uv[:n] = pts
    faces = np.asarray(out["triangles"], np.int64).reshape(-1, 3)
    sa = signed_areas_2d(uv, faces)
    faces = faces[np.abs(sa) > 1e-18]
    sa = sa[np.abs(sa) > 1e-18]
    faces[sa < 0] = faces[sa < 0][:, ::-1]
    return uv, faces


def lift_to_3d(uv: np.ndarray, image: np.ndarray, frame: PanelFrame, *, valid_alpha: float = 0.0,
               nearest: np.ndarray | None = None) -> np.ndarray:
    """3D positions ``(n, 3)`` metres of pattern points ``uv (n, 2)`` sampled from one geometry image.

    Parameters
    ----------
    uv : (n, 2) float
        Pattern-frame positions (metres).
    image : (R, R, 4) float
        The panel's geometry image (normalised xyz, alpha).
    frame : PanelFrame
        The panel's frame (2D map and 3D box).
    valid_alpha : float
        Pixels with ``alpha > valid_alpha`` hold geometry.
    nearest : (n,) bool, optional
        Vertices that take the nearest valid pixel instead of the bilinear mix (the outline).
    """
    from scipy.spatial import cKDTree

    R = image.shape[0]
    rc = pattern_to_pixels(uv, frame, R)
    valid = image[..., 3] > valid_alpha
    if not valid.any():
        raise MeshError("no valid pixel to sample 3D positions from")
    r0 = np.floor(rc[:, 0]).astype(np.int64)
    c0 = np.floor(rc[:, 1]).astype(np.int64)
    fr, fc = rc[:, 0] - r0, rc[:, 1] - c0
    acc = np.zeros((len(uv), 3))
    wsum = np.zeros(len(uv))
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r, c = r0 + dr, c0 + dc
        inb = (r >= 0) & (r < R) & (c >= 0) & (c < R)
        rr, cc = np.clip(r, 0, R - 1), np.clip(c, 0, R - 1)
        ok = inb & valid[rr, cc]
        ww = np.where(ok, w, 0.0)
        acc += ww[:, None] * image[rr, cc, :3]
        wsum += ww
    xyz = acc / np.maximum(wsum, 1e-12)[:, None]
    need = wsum < 1e-6
    if nearest is not None:
        need |= np.asarray(nearest, bool)
    if need.any():
        vp = np.argwhere(valid)
        _, k = cKDTree(vp.astype(np.float64)).query(rc[need])
        xyz[need] = image[vp[k, 0], vp[k, 1], :3]
    bbox = np.asarray(frame.bbox, np.float64)
    return xyz * bbox[3:] + bbox[:3]
