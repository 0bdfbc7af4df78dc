"""Is a draped garment a success? Five checks on the final positions, thresholds in :class:`DrapeThresholds`.

All checks work on garment-vertex positions ``(n, 3)`` (a welded run's particles mapped back with
:meth:`~garmage.simulate.weld.WeldedMesh.vertex_positions`), the garment-wide triangles, the *intended*
stitches (every stitch of the garment, also those a run did not weld) and the 2D pattern:

* ``penetration`` — no vertex deeper than ``penetration_eps`` inside the body. Inside is decided by the
  generalised winding number of the avatar mesh (solid angles summed with the van Oosterom–Strackee formula,
  > 0.5 inside; robust to small holes), depth is the exact point-to-surface distance (Open3D's raycasting
  scene).
* ``seams`` — the seams are closed and not torn: (1) the largest distance between the two ends of an
  intended stitch ``<= max_seam_gap_mm`` (welded pairs share a particle, so this measures the stitches the
  run did not or could not sew); (2) because a weld cannot open, the seam's *neighbourhood* is what shows a
  seam that failed to close: the 95th percentile of the stretch ratio (3D length / 2D rest length) of the
  edges of triangles touching a stitched vertex ``<= max_seam_stretch``. A rigid placement whose panels
  start decimetres apart leaves exactly these triangles over-stretched when the solver cannot pull the
  panels together.
* ``slide`` — the garment hangs where it is meant to: the vertices it hangs from (the top ``support_frac``
  of its vertices by height in the *reference* — the garment's own 3D, i.e. the Garmage's — shoulders,
  waistband) end at most ``max_drop`` metres (median) below their reference height. The same reference
  serves both initialisations, so a rigid placement that settles onto the shoulders is not penalised for
  its start, only for where it ends.
  The centroid is reported too but not judged: a long dress sags under its own weight (the whole-garment
  centroid drops by centimetres as the cloth stretches) while it hangs where it should.
* ``self_intersection`` — triangle pairs of the garment that cross each other (sharing no particle) number
  at most ``max_self_intersection_frac`` of the triangles.
* ``finite`` — every position finite and within ``max_escape`` metres of the avatar's bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class DrapeThresholds:
    """Success thresholds of a drape (the paper states none; each is justified here).

    penetration_eps : float, m
        10 mm. The solver's cloth-body contact is a soft penalty (``contact_ke``) acting on vertices only,
        with a 3 mm contact radius; on the coarse check mesh (~20-25 mm edges) a vertex can sit a few
        millimetres inside at tight spots (armpits, crotch) while the garment is fine. A vertex 10 mm deep is
        cloth through the skin, visible in any render.
    max_seam_gap_mm : float, mm
        10 mm: about half the coarse particle spacing; a seam open wider shows a hole.
    max_seam_stretch : float
        1.5: stretch of a 2D-rest edge next to a seam (95th percentile). Under gravity the Style3D cloth
        (stretch stiffness 100) strains by a few per cent; 50 % only occurs where the seam is still being
        pulled shut (panels that did not meet) or is torn apart by a body part between the two sides.
    max_drop : float, m
        0.05 m: median drop of the support region below where it is meant to hang. Drafted garments have 1-3 cm of
        ease above the shoulders or around the waist and settle by that; one that slides off the
        shoulders or down the hips drops by decimetres (free fall: 1.2 m in 0.5 s).
    support_frac : float
        The top 10 % of the vertices by start height are the support region.
    max_self_intersection_frac : float
        0.02 of the triangles in crossing pairs: a few crossings at folds of a coarse mesh are harmless,
        a tangled garment (panels pulled through each other) has many more.
    max_escape : float, m
        1.0: a vertex this far outside the avatar's bounding box has exploded.
    """

    penetration_eps: float = 0.010
    max_seam_gap_mm: float = 10.0
    max_seam_stretch: float = 1.5
    max_drop: float = 0.05
    support_frac: float = 0.10
    max_self_intersection_frac: float = 0.02
    max_escape: float = 1.0


# ---------------------------------------------------------------------------------------------------------
# geometry


def _winding_kernel():
    import numba

    @numba.njit(parallel=True, cache=True, fastmath=False)
    def kern(pts, tri, out):  # pragma: no cover - compiled
        for q in numba.prange(pts.shape[0]):
            px, py, pz = pts[q, 0], pts[q, 1], pts[q, 2]
            acc = 0.0
            for t in range(tri.shape[0]):
                ax, ay, az = tri[t, 0, 0] - px, tri[t, 0, 1] - py, tri[t, 0, 2] - pz
                bx, by, bz = tri[t, 1, 0] - px, tri[t, 1, 1] - py, tri[t, 1, 2] - pz
                cx, cy, cz = tri[t, 2, 0] - px, tri[t, 2, 1] - py, tri[t, 2, 2] - pz
                la = np.sqrt(ax * ax + ay * ay + az * az)
                lb = np.sqrt(bx * bx + by * by + bz * bz)
                lc = np.sqrt(cx * cx + cy * cy + cz * cz)
                det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
                den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la
                       + (cx * ax + cy * ay + cz * az) * lb)
                acc += np.arctan2(det, den)
            out[q] = acc / (2.0 * np.pi)

    return kern


_KERNELS: dict = {}


def winding_number(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of a triangle mesh at query points (1 inside a closed outward mesh, 0 out).

    Exact sum of the triangles' signed solid angles (van Oosterom–Strackee), compiled with numba and run in
    parallel over the points (O(points x triangles); ~0.1 s for 1000 points on the 13.8k-triangle avatar).

    Parameters
    ----------
    points : (q, 3) float
    vertices : (v, 3) float
    faces : (t, 3) int

    Returns
    -------
    (q,) float64
    """
    if "w" not in _KERNELS:
        _KERNELS["w"] = _winding_kernel()
    pts = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    tri = np.ascontiguousarray(np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)])
    out = np.zeros(len(pts))
    if len(pts) and len(tri):
        _KERNELS["w"](pts, tri, out)
    return out


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray):
    """An Open3D ``RaycastingScene`` holding one triangle mesh (distances, closest points, signed distances)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene


def surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact unsigned distance ``(q,) float64`` from each point to a triangle mesh (Open3D raycasting scene)."""
    import open3d as o3d

    q = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    return raycasting_scene(vertices, faces).compute_distance(q).numpy().astype(np.float64)


def penetration_depth(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Depth ``(q,) float64`` of each point inside the mesh (0 outside): distance to the surface where the
    winding number exceeds 1/2."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    dist = surface_distance(pts, vertices, faces)
    out = np.zeros(len(pts))
    cand = np.flatnonzero(dist > 1e-4)  # at the surface the depth is ~0 whatever the side
    if len(cand):
        inside = winding_number(pts[cand], vertices, faces) > 0.5
        out[cand[inside]] = dist[cand[inside]]
    return out


def _segment_hits(p0, p1, v0, v1, v2, eps: float = 1e-9) -> np.ndarray:
    """Vectorised segment–triangle intersection (Möller–Trumbore), ``(k,) bool``; all inputs ``(k, 3)``."""
    d = p1 - p0
    e1, e2 = v1 - v0, v2 - v0
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > eps * np.maximum(np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1)
                                      * np.linalg.norm(e2, axis=1), 1e-300)
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = p0 - v0
    u = f * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = f * np.einsum("ij,ij->i", d, q)
    t = f * np.einsum("ij,ij->i", e2, q)
    tol = 1e-7
    return ok & (u > tol) & (v > tol) & (u + v < 1 - tol) & (t > tol) & (t < 1 - tol)


def self_intersections(pos: np.ndarray, faces: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Pairs of triangles that cross each other, ``(k, 2) int64`` (``i < j``).

    Triangles sharing a vertex (or, with ``groups``, a vertex of the same group — welded seam particles)
    are neighbours and never counted. Broad phase: centroid pairs closer than the largest triangle
    diameter (k-d tree), then axis-aligned boxes; narrow phase: each triangle's edges against the other.

    Parameters
    ----------
    pos : (n, 3) float
    faces : (f, 3) int
    groups : (n,) int, optional
        Vertex -> particle; vertices of one group count as the same vertex.
    """
    pos = np.asarray(pos, np.float64)
    faces = np.asarray(faces, np.int64)
    if len(faces) < 2:
        return np.zeros((0, 2), np.int64)
    ids = faces if groups is None else np.asarray(groups, np.int64)[faces]
    tri = pos[faces]
    cen = tri.mean(1)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(1)
    pairs = cKDTree(cen).query_pairs(2.0 * float(rad.max()) + 1e-12, output_type="ndarray")
    if not len(pairs):
        return np.zeros((0, 2), np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    share = (ids[i][:, :, None] == ids[j][:, None, :]).any((1, 2))
    lo, hi = tri.min(1), tri.max(1)
    box = ((lo[i] <= hi[j]) & (lo[j] <= hi[i])).all(1)
    keep = ~share & box
    i, j = i[keep], j[keep]
    hit = np.zeros(len(i), bool)
    for A, B in ((i, j), (j, i)):
        for e in range(3):
            p0, p1 = tri[A, e], tri[A, (e + 1) % 3]
            hit |= _segment_hits(p0, p1, tri[B, 0], tri[B, 1], tri[B, 2])
    out = np.stack([i[hit], j[hit]], 1)
    return np.sort(out, 1) if len(out) else np.zeros((0, 2), np.int64)


# ---------------------------------------------------------------------------------------------------------
# the checks


def seam_measures(pos: np.ndarray, uv: np.ndarray, faces: np.ndarray, stitches: np.ndarray) -> dict[str, float]:
    """``seam_gap_mm`` (largest intended-stitch distance, mm), ``seam_gap_p95_mm`` and ``seam_stretch``
    (95th percentile of the 3D/2D length ratio of the edges of triangles touching a stitched vertex)."""
    st = np.asarray(stitches, np.int64).reshape(-1, 2)
    if not len(st):
        return {"seam_gap_mm": 0.0, "seam_gap_p95_mm": 0.0, "seam_stretch": 1.0}
    gap = np.linalg.norm(pos[st[:, 0]] - pos[st[:, 1]], axis=1) * 1e3
    stitched = np.zeros(len(pos), bool)
    stitched[st.ravel()] = True
    f = faces[stitched[faces].any(1)]
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    rest = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    cur = np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1)
    ratio = cur[rest > 0] / rest[rest > 0]
    with np.errstate(invalid="ignore"):
        return {"seam_gap_mm": float(np.max(gap)), "seam_gap_p95_mm": float(np.percentile(gap, 95)),
                "seam_stretch": float(np.percentile(ratio, 95)) if len(ratio) else 1.0}


def check_drape(pos: np.ndarray, start: np.ndarray, uv: np.ndarray, faces: np.ndarray, stitches: np.ndarray,
                body_vertices: np.ndarray, body_faces: np.ndarray, groups: np.ndarray | None = None,
                thresholds: DrapeThresholds = DrapeThresholds(), reference: np.ndarray | None = None) -> dict:
    """Run every check on a draped garment.

    Parameters
    ----------
    pos, start : (n, 3) float
        Garment-vertex positions after and before the drape (m).
    uv : (n, 2) float
        2D pattern (rest) positions (m).
    faces : (f, 3) int
        Garment-wide triangles.
    stitches : (m, 2) int
        Intended stitches (garment-wide vertex pairs).
    body_vertices, body_faces : the avatar.
    groups : (n,) int, optional
        Vertex -> particle of the welded run (neighbours for the self-intersection count).
    thresholds : DrapeThresholds
    reference : (n, 3) float, optional
        Where the garment is meant to hang (the slide check); default ``start``.

    Returns
    -------
    dict
        ``measures`` (floats), ``passed`` (check name -> bool), ``success`` (all passed), ``failed`` (names).
    """
    th = thresholds
    pos = np.asarray(pos, np.float64)
    finite = bool(np.isfinite(pos).all())
    lo, hi = body_vertices.min(0) - th.max_escape, body_vertices.max(0) + th.max_escape
    escaped = int((~((pos >= lo) & (pos <= hi)).all(1)).sum()) if finite else len(pos)
    m: dict[str, float] = {"nonfinite": int((~np.isfinite(pos)).any(1).sum()), "escaped": escaped}
    if finite:
        depth = penetration_depth(pos, body_vertices, body_faces)
        m["max_penetration_mm"] = float(depth.max() * 1e3) if len(depth) else 0.0
        m["penetrating_vertices"] = int((depth > th.penetration_eps).sum())
        m.update(seam_measures(pos, uv, faces, stitches))
        m["centroid_drop_m"] = float(np.mean(start[:, 1]) - np.mean(pos[:, 1]))
        ref = start if reference is None else np.asarray(reference, np.float64)
        top = ref[:, 1] >= np.quantile(ref[:, 1], 1.0 - th.support_frac)
        m["support_drop_m"] = float(np.median(ref[top, 1] - pos[top, 1]))
        k = len(self_intersections(pos, faces, groups))
        m["self_intersections"] = k
        m["self_intersection_frac"] = k / max(len(faces), 1)
        passed = {
            "penetration": m["max_penetration_mm"] <= th.penetration_eps * 1e3,
            "seams": m["seam_gap_mm"] <= th.max_seam_gap_mm and m["seam_stretch"] <= th.max_seam_stretch,
            "slide": m["support_drop_m"] <= th.max_drop,
            "self_intersection": m["self_intersection_frac"] <= th.max_self_intersection_frac,
            "finite": escaped == 0,
        }
    else:
        passed = {"penetration": False, "seams": False, "slide": False, "self_intersection": False, "finite": False}
    failed = [k for k, v in passed.items() if not v]
    return {"measures": m, "passed": passed, "success": not failed, "failed": failed}
