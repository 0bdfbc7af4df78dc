"""Meshing of one panel: constrained Delaunay triangulation of its seam-resampled outline, and the 3D lift.

Triangulation. The outline loops (outer first, then holes; their points are the panel's first vertices, in
order) go through the project's one constrained-Delaunay wrapper, :func:`garmage.triangulate.triangulate_loops`
(Shewchuk's Triangle, ``p q<min_angle> a<max_area> Y``): ``max_area = 1.5 * sqrt(3) / 4 * max_edge**2``
(the GarmentCode reader's bound), no Steiner point on the outline, so the seam points are exactly the mesh
boundary and come first. A self-crossing outline is refused (:class:`MeshError`); the panel is then
reported as skipped by the caller. Triangles are counter-clockwise in uv.

3D lift. Every vertex's 3D position is sampled from the Garmage: the vertex's pattern position maps to a
continuous pixel position (pixel centres at integers); inside, the four surrounding pixels are mixed
bilinearly; in the band along the outline (where a neighbour is not a clean interior pixel) the local
affine map of the nearest clean pixels is extrapolated to the vertex (:func:`lift_to_3d`). Normalised xyz
are mapped to metres by the panel's box. 2D and 3D therefore share the vertex order exactly.
"""

from __future__ import annotations

import numpy as np

from garmage.frames import PanelFrame
from garmage.garmage_image import inside
from garmage.postprocess.contours import pattern_to_pixels


class MeshError(ValueError):
    """A panel that cannot be meshed; one line naming the problem."""


def triangulate_panel(loops: list[np.ndarray], *, max_edge: float, min_angle: float,
                      where: str = "", max_triangles: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Quality CDT of a panel outline through :func:`garmage.triangulate.triangulate_loops`.

    Parameters
    ----------
    loops : list of (n_l, 2) float
        Outer loop first, then holes (metres, any orientation).
    max_edge : float
        Target edge length (m), the particle distance.
    min_angle : float
        Triangle's quality bound in degrees (at most 34).
    where : str
        Prefix of error messages.
    max_triangles : int, optional
        Refuse (before Triangle runs) an outline that would need more triangles than this; default
        :data:`garmage.triangulate.MAX_TRIANGLES`.

    Returns
    -------
    uv : (n, 2) float64
        The loop points first (concatenated, unchanged), then interior points.
    faces : (f, 3) int64
        Counter-clockwise triangles; every vertex is used.

    Raises
    ------
    MeshError
        A self-crossing outline or a failed triangulation (one line).
    """
    from garmage.triangulate import (MAX_TRIANGLES, TriangulationError, check_triangle_budget, edge_area_bound,
                                     first_crossing, triangulate_loops)

    if not 0 <= min_angle <= 34:
        raise MeshError(f"{where}: min_angle must be in [0, 34] degrees, got {min_angle}")
    d = float(max_edge)
    area = edge_area_bound(d)
    try:   # first: the self-crossing test below is O(n log n) or worse on a huge outline
        check_triangle_budget(np.concatenate(loops), area, MAX_TRIANGLES if max_triangles is None else max_triangles,
                              where)
    except TriangulationError as e:
        raise MeshError(str(e)) from None
    for k, lp in enumerate(loops):
        hit = first_crossing(lp)
        if hit is not None:
            raise MeshError(f"{where}: outline loop {k} crosses itself (segments {hit[0]} and {hit[1]})")
    try:   # the same points and bound were checked above
        tri = triangulate_loops(loops, min_angle=min_angle, max_area=area, scale=d, where=where, max_triangles=None)
    except TriangulationError as e:
        raise MeshError(str(e)) from None
    return tri.vertices, tri.faces


def lift_to_3d(uv: np.ndarray, image: np.ndarray, frame: PanelFrame, *, valid_alpha: float = 0.0,
               nearest: np.ndarray | None = None, k: int = 9) -> np.ndarray:
    """3D positions ``(n, 3)`` metres of pattern points ``uv (n, 2)`` sampled from one geometry image.

    A pixel is *valid* when :func:`garmage.garmage_image.inside` at ``valid_alpha`` and *clean* when its 3x3 neighbourhood is valid (its value
    is then the surface at the pixel centre; sparse pooling gives outline pixels the mean of the outline
    instead). A vertex whose four surrounding pixels are clean is mixed bilinearly; any other vertex (the
    outline band) takes the least-squares affine map pixel -> xyz of its ``k`` nearest clean pixels,
    evaluated at its own pixel position (exact on flat and affine pieces, no inward pull of the outline).
    With fewer than 3 clean pixels, or for the vertices flagged ``nearest``, the nearest valid pixel is used.

    Parameters
    ----------
    uv : (n, 2) float
        Pattern-frame positions (metres).
    image : (R, R, 4) float
        The panel's geometry image (normalised xyz, alpha).
    frame : PanelFrame
        The panel's frame (2D map and 3D box).
    valid_alpha : float
        Inside threshold of the pixels that hold geometry (``TOUCHED = 0`` on ground truth, ``INSIDE = 0.5``
        on generated soft alpha).
    nearest : (n,) bool, optional
        Vertices that take the nearest valid pixel.
    k : int
        Clean pixels per affine fit.
    """
    import cv2
    from scipy.spatial import cKDTree

    R = image.shape[0]
    rc = pattern_to_pixels(uv, frame, R)
    valid = inside(image[..., 3], valid_alpha)
    if not valid.any():
        raise MeshError("no valid pixel to sample 3D positions from")
    v8 = valid.astype(np.uint8)
    clean8 = cv2.erode(v8, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    clean = clean8 > 0
    r0 = np.floor(rc[:, 0]).astype(np.int64)
    c0 = np.floor(rc[:, 1]).astype(np.int64)
    fr, fc = rc[:, 0] - r0, rc[:, 1] - c0
    xyz = np.zeros((len(uv), 3))
    allclean = np.ones(len(uv), bool)
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r, c = r0 + dr, c0 + dc
        inb = (r >= 0) & (r < R) & (c >= 0) & (c < R)
        rr, cc = np.clip(r, 0, R - 1), np.clip(c, 0, R - 1)
        allclean &= inb & clean[rr, cc]
        xyz += w[:, None] * image[rr, cc, :3]
    near = np.zeros(len(uv), bool) if nearest is None else np.asarray(nearest, bool).copy()
    band = ~allclean & ~near
    if band.any():
        # the k nearest clean pixels of a band vertex lie within a few pixels of the clean region's edge
        deep = cv2.erode(clean8, np.ones((9, 9), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        cp = np.argwhere(clean & ~deep)
        if len(cp) >= 3:
            kk = min(k, len(cp))
            _, nb = cKDTree(cp.astype(np.float64)).query(rc[band], kk)
            nb = nb.reshape(-1, kk)
            P = cp[nb].astype(np.float64)  # (b, k, 2)
            A = np.concatenate([P - rc[band][:, None], np.ones(P.shape[:2] + (1,))], -1)  # centred at the vertex
            Y = image[P[..., 0].astype(int), P[..., 1].astype(int), :3].astype(np.float64)  # (b, k, 3)
            AtA = np.einsum("bki,bkj->bij", A, A) + 1e-9 * np.eye(3)
            AtY = np.einsum("bki,bkj->bij", A, Y)
            ok = np.abs(np.linalg.det(AtA)) > 1e-6  # >= 3 non-collinear clean pixels (pixel units)
            sol = np.zeros((len(A), 3, 3))
            sol[ok] = np.linalg.solve(AtA[ok], AtY[ok])
            idx = np.flatnonzero(band)
            xyz[idx[ok]] = sol[ok, 2]  # the affine map at the vertex (offset row)
            near[idx[~ok]] = True
        else:
            near |= band
    if near.any():
        vp = np.argwhere(valid)
        _, j = cKDTree(vp.astype(np.float64)).query(rc[near])
        xyz[near] = image[vp[j, 0], vp[j, 1], :3]
    bbox = np.asarray(frame.bbox, np.float64)
    return xyz * bbox[3:] + bbox[:3]
