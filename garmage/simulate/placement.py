"""The rigid-placement baseline (GarmentCode-style): every panel laid flat in a 3D plane around the body.

GarmentCode places each flat panel with a rigid transform from its specification (front panels in front
of the torso, back panels behind, sleeves beside the arms) and lets the simulator sew them. We have no
specification, so the placement is derived per panel from its label and, for the side and the in-plane
pose, from where the panel is in the garment:

* plane normal: +z for front labels (``body_front``, ``skirt_pant_front``), -z for back labels, +-x
  (the side of the panel's centroid) for side labels; for every other label (sleeves, collars, cuffs, ...)
  the normal of the panel's best-fit plane (PCA of its 3D vertices), pointing away from the body's
  vertical axis;
* in-plane pose: the flat pattern rotated (or mirrored) by 2D Procrustes onto the panel's 3D vertices
  projected into that plane, centred on the panel's 3D centroid — the best rigid, flat stand-in for the
  panel, as generous to the baseline as a placement can be;
* offset: pushed out along the normal until every vertex clears the body by ``clearance`` metres.

The result is only a start position: the same welded mesh and the same solver drape both this and the
Garmage initialisation.
"""

from __future__ import annotations

import numpy as np

from garmage.garment import Garment

FRONT = ("body_front", "skirt_pant_front")
BACK = ("body_back", "skirt_pant_back")
SIDE = ("body_side", "skirt_pant_side")


def _signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import open3d as o3d

    from garmage.simulate.checks import raycasting_scene

    return raycasting_scene(vertices, faces).compute_signed_distance(
        o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


def _procrustes_2d(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Orthogonal 2x2 ``R`` (rotation or reflection) minimising ``|src @ R.T - dst|``; both centred."""
    u, _, vt = np.linalg.svd(dst.T @ src)
    return u @ vt


def panel_normal(label: str, xyz: np.ndarray, axis_z: float) -> np.ndarray:
    """Unit normal ``(3,)`` of the placement plane of a panel (see the module docstring)."""
    c = xyz.mean(0)
    if label in FRONT:
        return np.array([0.0, 0.0, 1.0])
    if label in BACK:
        return np.array([0.0, 0.0, -1.0])
    if label in SIDE:
        return np.array([1.0 if c[0] >= 0 else -1.0, 0.0, 0.0])
    _, _, vt = np.linalg.svd(xyz - c, full_matrices=False)
    n = vt[-1]
    out = np.array([c[0], 0.0, c[2] - axis_z])
    if np.linalg.norm(out) < 1e-6:
        out = np.array([0.0, 0.0, 1.0])
    return n if n @ out >= 0 else -n


def rigid_placement(g: Garment, body_vertices: np.ndarray, body_faces: np.ndarray, *, clearance: float = 0.02,
                    max_offset: float = 0.5, step: float = 0.01) -> np.ndarray:
    """Flat, rigidly placed start positions ``(n, 3) float64`` of every garment vertex (garment-wide order).

    Parameters
    ----------
    g : Garment
        Its 3D is used for the panel's side, centroid and in-plane pose only.
    body_vertices, body_faces : the avatar.
    clearance : float
        Smallest distance (m) between a placed panel and the body.
    max_offset, step : float
        The outward search along the normal (m).
    """
    axis_z = float(np.median(body_vertices[:, 2]))
    offsets = np.arange(0.0, max_offset + 1e-9, step)
    out = []
    for p in g.panels:
        n = panel_normal(p.label, p.xyz, axis_z)
        c = p.xyz.mean(0)
        helper = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(helper, n)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        q = np.stack([(p.xyz - c) @ e1, (p.xyz - c) @ e2], 1)
        uv = p.uv - p.uv.mean(0)
        flat2 = uv @ _procrustes_2d(uv, q).T
        flat = c + flat2[:, :1] * e1 + flat2[:, 1:] * e2  # (v, 3) in the plane through the centroid
        cand = flat[None] + offsets[:, None, None] * n  # (o, v, 3)
        sd = _signed_distance(cand.reshape(-1, 3), body_vertices, body_faces).reshape(len(offsets), -1)
        ok = np.flatnonzero(sd.min(1) >= clearance)
        out.append(cand[ok[0]] if len(ok) else cand[-1])
    return np.concatenate(out).astype(np.float64)


def push_out_of_body(points: np.ndarray, body_vertices: np.ndarray, body_faces: np.ndarray,
                     clearance: float = 0.005, rounds: int = 3) -> tuple[np.ndarray, int]:
    """Start positions with every point inside the body moved just outside it: ``(out (n, 3), moved)``.

    A cloth solver's body contact is a penalty on vertices near the surface; cloth that *starts* inside the
    body (a generated Garmage's panels cut into the torso) is held there rather than pushed out, and the
    drape fails its penetration check for where it began. This is the usual pre-simulation step of resolving
    initial intersections: each point whose generalised winding number exceeds 1/2
    (:func:`garmage.simulate.checks.winding_number`) is translated along the outward normal of its closest
    body triangle by its distance to the surface plus ``clearance`` metres (Open3D raycasting scene), up to
    ``rounds`` times (a point near a body edge can need a second step). Translating rather than projecting
    onto the closest point keeps neighbouring points apart (projection collapses every point whose closest
    point is one body vertex, and the solver then drops the degenerate triangles). Points outside are
    untouched; the drape and its checks then run as before — only the start changes.
    """
    import open3d as o3d

    from garmage.simulate.checks import raycasting_scene, winding_number

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = pts.copy()
    moved = np.zeros(len(pts), bool)
    if not len(pts):
        return out, 0
    bv, bf = np.asarray(body_vertices, np.float64), np.asarray(body_faces, np.int64)
    scene = raycasting_scene(bv, bf)
    for _ in range(rounds):
        inside = np.flatnonzero(winding_number(out, bv, bf) > 0.5)
        if not len(inside):
            break
        ans = scene.compute_closest_points(o3d.core.Tensor(out[inside].astype(np.float32)))
        near = ans["points"].numpy().astype(np.float64)
        tri = bv[bf[ans["primitive_ids"].numpy().astype(np.int64)]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        depth = np.linalg.norm(near - out[inside], axis=1)
        out[inside] += (depth + clearance)[:, None] * n
        moved[inside] = True
    return out, int(moved.sum())
