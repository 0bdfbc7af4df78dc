"""The A-pose avatar, measured once per process: landmarks, cross-section tables, arm axes, signed distance.

Everything the drafting needs from the body is measured from the mesh itself
(``garmage/data/avatar/f_smpl_average_A40.obj``: metres, Y up, feet at y = 0, +z = front, +x = the avatar's
left side), not taken from the measurement sheet, so that a different avatar of the same convention works too.

* **Samples.** The surface is sampled deterministically (vertices, face centroids and edge midpoints).
* **Segmentation.** Arm points lie outside a separating polyline in the x-y plane (extruded along z): from the
  shoulder point straight down to the armpit, then outward-down at slope ``_ARM_SLOPE`` (the arms hang in the
  A-pose away from the hips). Legs are the two halves below the crotch.
* **Cross-section tables.** For every height ``h`` on a 1 cm grid the convex hull of the non-arm points in a
  thin slab is ray-cast from a centre on the sagittal plane at 2-degree steps: ``torso_r[h, theta]`` is the
  body's radial extent, ``theta = 0`` pointing to the front (+z), ``theta = 90 deg`` to +x. Below the crotch
  the hull is that of both legs together (a skirt hangs over both legs, it does not wrap each one). The left
  leg has its own table around its own centre line (``leg_r``), closed by the sagittal plane above the crotch
  (used for trousers; the right leg is the mirror image).
* **Arms.** The arm axis is fitted to the left arm's points (principal direction, then station centroids):
  the real A-pose axis, about 40 degrees below horizontal. ``arm_r[t, phi]`` is the arm's radial extent at
  axial station ``t`` around that axis.
* **Signed distance.** An Open3D raycasting scene: distance to the closest surface point, sign by occupancy.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

AVATAR = Path(__file__).resolve().parents[1] / "data" / "avatar" / "f_smpl_average_A40.obj"

#: Height step of the cross-section tables (m) and angular samples per turn.
DH = 0.005
NTHETA = 180
#: Slope dx/dy of the arm/torso separation below the armpit (arms hang outward in the A-pose).
_ARM_SLOPE = 0.5
#: Half thickness of the slab a cross-section is taken from (m).
_SLAB = 0.007


def _load_mesh(path: Path):
    """Vertices and triangles of an OBJ (``v`` and ``f`` lines; ``f`` entries use their ``v`` index)."""
    verts, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                for k in range(1, len(idx) - 1):
                    faces.append((idx[0], idx[k], idx[k + 1]))
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    f = np.where(f > 0, f - 1, len(v) + f)
    return v, f


def _surface_samples(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Deterministic dense samples: vertices, face centroids, edge midpoints and two interior points."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    pts = [v, (a + b + c) / 3, (a + b) / 2, (b + c) / 2, (c + a) / 2,
           (4 * a + b + c) / 6, (a + 4 * b + c) / 6, (a + b + 4 * c) / 6]
    return np.concatenate(pts)


def ray_cast_polygon(poly: np.ndarray, center: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Distance from ``center`` along each unit ``dirs[j]`` (2D) to the boundary of convex polygon ``poly``.

    ``poly : (m, 2)`` closed implicitly, ``center : (2,)`` inside it, ``dirs : (k, 2)`` -> ``(k,)``.
    """
    p = poly - center
    q = np.roll(p, -1, axis=0)
    e = q - p  # (m, 2)
    # Solve t * d = p + s * e  ->  [d, -e] [t, s]^T = p
    dx, dz = dirs[:, 0][:, None], dirs[:, 1][:, None]
    den = dx * (-e[None, :, 1]) - dz * (-e[None, :, 0])  # (k, m)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p[None, :, 0] * (-e[None, :, 1]) - p[None, :, 1] * (-e[None, :, 0])) / den
        s = (dx * p[None, :, 1] - dz * p[None, :, 0]) / den
    ok = (np.abs(den) > 1e-14) & (s >= -1e-9) & (s <= 1 + 1e-9) & (t > 0)
    t = np.where(ok, t, 0.0)
    return t.max(axis=1)


def _hull(points2: np.ndarray) -> np.ndarray | None:
    if len(points2) < 3:
        return None
    try:
        h = ConvexHull(points2)
    except Exception:  # noqa: BLE001 - degenerate slab
        return None
    return points2[h.vertices]


def _smooth1d(a: np.ndarray, sigma: float, axis: int = 0, mode: str = "nearest") -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    if sigma <= 0:
        return a
    return gaussian_filter1d(a, sigma, axis=axis, mode=mode)


@dataclass(frozen=True, eq=False)
class Body:
    """Measurements of the avatar (see the module docstring). Use :func:`get_body`."""

    vertices: np.ndarray
    faces: np.ndarray
    heights: np.ndarray          # (H,) table heights
    thetas: np.ndarray           # (T,) table angles, 0 = front (+z), pi/2 = +x
    torso_cz: np.ndarray         # (H,) z of the torso table centre (x = 0)
    torso_r: np.ndarray          # (H, T) radial extent of the non-arm body (both legs together below crotch)
    leg_c: np.ndarray            # (H, 2) left-leg table centre (x, z)
    leg_r: np.ndarray            # (H, T) radial extent of the left half (sagittal wall above the crotch)
    arm_origin: np.ndarray       # (3,) left shoulder joint (axis origin, t = 0)
    arm_dir: np.ndarray          # (3,) unit axis direction, shoulder -> wrist
    arm_e1: np.ndarray           # (3,) unit, perpendicular to the axis, pointing down (underarm, phi = 0)
    arm_e2: np.ndarray           # (3,) unit, arm_dir x arm_e1 ... completes the frame (phi = pi/2)
    arm_t: np.ndarray            # (A,) axial stations (m from the origin)
    arm_c: np.ndarray            # (A, 2) station centroid offsets in (e1, e2)
    arm_r: np.ndarray            # (A, T) radial extent of the arm around the station centroid
    y_crotch: float
    y_hip: float
    y_waist: float
    y_bust: float
    y_armpit: float
    x_armpit: float
    y_shoulder: float
    x_shoulder: float
    y_neck: float
    y_head_top: float
    y_knee: float
    y_ankle: float
    arm_len: float               # shoulder joint to wrist along the axis
    arm_pose_deg: float          # measured angle of the arm axis below horizontal
    _scene: object = None

    # ------------------------------------------------------------------ tables

    def row(self, h: float) -> int:
        return int(np.clip(round((h - self.heights[0]) / DH), 0, len(self.heights) - 1))

    def torso_radius(self, theta: np.ndarray, h: np.ndarray) -> np.ndarray:
        return bilinear_periodic(self.torso_r, self.heights[0], DH, theta, h)

    def circumference(self, h: float) -> float:
        r = self.torso_r[self.row(h)]
        x, z = r * np.sin(self.thetas), r * np.cos(self.thetas)
        return float(np.hypot(np.diff(np.r_[x, x[0]]), np.diff(np.r_[z, z[0]])).sum())

    def dilated(self, which: str, e: float) -> np.ndarray:
        """``torso_r``, ``leg_r`` or ``arm_r`` dilated by ``e`` metres (cached per value)."""
        from garmage.synthetic.shapes import dilate

        cache = self.__dict__.setdefault("_dil", {})
        key = (which, round(float(e), 5))
        if key not in cache:
            table = getattr(self, which)
            step = DH if which != "arm_r" else float(self.arm_t[1] - self.arm_t[0])
            cache[key] = dilate(table, e, step)
        return cache[key]

    # ------------------------------------------------------------------ distance

    @property
    def scene(self):
        sc = self.__dict__.get("_scene_obj")
        if sc is None:
            import open3d as o3d

            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                             o3d.core.Tensor(self.faces.astype(np.uint32)))
            object.__setattr__(self, "_scene_obj", sc)
        return sc

    def signed_distance(self, points: np.ndarray, with_closest: bool = False):
        """Signed distance (m, positive outside) of ``points : (n, 3)``; optionally the closest points."""
        import open3d as o3d

        p = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        sc = self.scene
        cp = sc.compute_closest_points(p)["points"].numpy().astype(np.float64)
        occ = sc.compute_occupancy(p).numpy() > 0.5
        d = np.linalg.norm(points - cp, axis=1)
        sd = np.where(occ, -d, d)
        return (sd, cp) if with_closest else sd


def bilinear_periodic(table: np.ndarray, h0: float, dh: float, theta: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Bilinear lookup in a ``(H, T)`` table periodic in theta (2 pi), clamped in h."""
    H, T = table.shape
    fh = np.clip((np.asarray(h, np.float64) - h0) / dh, 0.0, H - 1.000001)
    i0 = np.floor(fh).astype(np.int64)
    wh = fh - i0
    ft = np.mod(np.asarray(theta, np.float64), 2 * np.pi) / (2 * np.pi) * T
    j0 = np.floor(ft).astype(np.int64) % T
    wt = ft - np.floor(ft)
    j1 = (j0 + 1) % T
    a = table[i0, j0] * (1 - wt) + table[i0, j1] * wt
    b = table[i0 + 1, j0] * (1 - wt) + table[i0 + 1, j1] * wt
    return a * (1 - wh) + b * wh


class _Slicer:
    """Horizontal plane sections of a closed triangle mesh: crossing points grouped into loops."""

    def __init__(self, v: np.ndarray, f: np.ndarray) -> None:
        self.v, self.f = v, f
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        self.edges, inv = np.unique(e, axis=0, return_inverse=True)
        self.face_edges = inv.reshape(3, -1).T  # (F, 3) edge ids

    def __call__(self, y: float) -> list[np.ndarray]:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        vy = self.v[:, 1] - y
        vy = np.where(vy == 0, 1e-12, vy)
        a, b = self.edges[:, 0], self.edges[:, 1]
        cross = (vy[a] > 0) != (vy[b] > 0)
        ids = np.flatnonzero(cross)
        if len(ids) == 0:
            return []
        t = vy[a[ids]] / (vy[a[ids]] - vy[b[ids]])
        pts = self.v[a[ids]] + t[:, None] * (self.v[b[ids]] - self.v[a[ids]])
        local = np.full(len(self.edges), -1)
        local[ids] = np.arange(len(ids))
        fe = local[self.face_edges]
        fe = fe[(fe >= 0).sum(axis=1) == 2]
        fe = np.sort(fe, axis=1)[:, 1:]
        n = len(ids)
        g = coo_matrix((np.ones(len(fe)), (fe[:, 0], fe[:, 1])), shape=(n, n))
        k, lab = connected_components(g, directed=False)
        return [pts[lab == i] for i in range(k)]


def _measure(path: Path) -> Body:
    v, f = _load_mesh(path)
    pts = _surface_samples(v, f)
    y_top = float(v[:, 1].max())

    # --- crotch: highest height with two separate leg loops; armpit: highest with three loops.
    tm = _Slicer(v, f)
    ys = np.arange(0.55, 1.0, 0.005)
    y_crotch = 0.0
    for y in ys:
        loops = tm(float(y))
        if len(loops) == 2 and all(abs(lp[:, 0].mean()) > 0.03 for lp in loops):
            y_crotch = float(y)
    y_armpit, x_armpit = 0.0, 0.0
    for y in np.arange(1.05, 1.34, 0.0025):
        loops = tm(float(y))
        side = [lp for lp in loops if lp[:, 0].min() > 0.1]
        mid = [lp for lp in loops if lp[:, 0].min() < 0 < lp[:, 0].max()]
        if side and mid:
            y_armpit = float(y)
            x_armpit = 0.5 * (max(lp[:, 0].max() for lp in mid) + min(lp[:, 0].min() for lp in side))
    # --- shoulder point: the top of the shoulder where the separation line meets it.
    x_sh = x_armpit + 0.012
    near = pts[np.abs(pts[:, 0] - x_sh) < 0.006]
    y_sh = float(near[:, 1].max())

    def x_line(y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, np.float64)
        up = x_armpit + (y - y_armpit) * (x_sh - x_armpit) / max(y_sh - y_armpit, 1e-6)
        down = x_armpit + (y_armpit - y) * _ARM_SLOPE
        return np.where(y >= y_armpit, up, down)

    is_arm = (np.abs(pts[:, 0]) > x_line(pts[:, 1])) & (pts[:, 1] > y_crotch + 0.02)
    body_pts = pts[~is_arm]
    arm_pts = pts[is_arm & (pts[:, 0] > 0)]

    heights = np.round(np.arange(0.0, y_top + 0.03, DH), 6)
    thetas = np.arange(NTHETA) * (2 * np.pi / NTHETA)
    dirs = np.c_[np.sin(thetas), np.cos(thetas)]  # (x, z)

    order = np.argsort(body_pts[:, 1])
    by = body_pts[order]
    yk = by[:, 1]

    def slab(h: float, half: float = _SLAB) -> np.ndarray:
        lo, hi = np.searchsorted(yk, [h - half, h + half])
        return by[lo:hi]

    H = len(heights)
    torso_r = np.zeros((H, NTHETA))
    cz = np.zeros(H)
    hulls: list[np.ndarray | None] = []
    for i, h in enumerate(heights):
        s = slab(float(h))
        hp = _hull(s[:, [0, 2]]) if len(s) else None
        if hp is None:
            s = slab(float(h), 3 * _SLAB)
            hp = _hull(s[:, [0, 2]]) if len(s) else None
        hulls.append(hp)
        if hp is not None:
            hp = np.r_[hp, hp * [-1, 1]]  # symmetrise
            hp = _hull(hp)
            cz[i] = 0.5 * (hp[:, 1].min() + hp[:, 1].max())
    # Centre line: smoothed z midpoint (filled where no slab).
    good = cz != 0
    cz = np.interp(heights, heights[good], cz[good])
    cz = _smooth1d(cz, 6.0)
    for i, h in enumerate(heights):
        hp = hulls[i]
        if hp is None:
            continue
        hp = _hull(np.r_[hp, hp * [-1, 1]])
        torso_r[i] = ray_cast_polygon(hp, np.array([0.0, cz[i]]), dirs)
    # Rows without data (above the head): shrink to zero.
    for i in range(1, H):
        if hulls[i] is None:
            torso_r[i] = 0.0

    # --- left leg (x >= 0): own centre; above the crotch the torso hull closed by the sagittal plane.
    leg_r = np.zeros((H, NTHETA))
    leg_c = np.zeros((H, 2))
    leg_hulls = []
    for i, h in enumerate(heights):
        s = slab(float(h))
        if h < y_crotch:
            s = s[s[:, 0] > 0]
            hp = _hull(s[:, [0, 2]]) if len(s) >= 3 else None
        else:
            hp = hulls[i]
            if hp is not None:
                hp = _hull(np.r_[hp, hp * [-1, 1]])
        leg_hulls.append(hp)
        if hp is not None:
            c = hp.mean(axis=0)
            leg_c[i] = [max(c[0], 0.0) if h < y_crotch else 0.0, c[1]]
    y_hip = _hip_height(torso_r, heights, y_crotch)
    # Centre: the leg's centroid below the crotch; on the sagittal plane at and above the hip; blended.
    below = heights < y_crotch
    legx = leg_c[:, 0].copy()
    lx_c = float(np.median(legx[(heights > y_crotch - 0.15) & below]))
    w = np.clip((y_hip - heights) / max(y_hip - y_crotch, 1e-6), 0, 1)
    legx = np.where(below, legx, w * lx_c)
    legx = _smooth1d(legx, 4.0)
    legz = np.where(below, leg_c[:, 1], cz)
    legz = _smooth1d(legz, 6.0)
    leg_c = np.c_[legx, legz]
    for i, hp in enumerate(leg_hulls):
        if hp is None:
            continue
        leg_r[i] = ray_cast_polygon(hp, leg_c[i], dirs)

    # --- arm axis.
    ap = arm_pts[arm_pts[:, 1] > 0.80]
    cen = ap.mean(axis=0)
    _, _, vt = np.linalg.svd(ap - cen, full_matrices=False)
    d = vt[0]
    if d[0] < 0:
        d = -d
    proj = (ap - cen) @ d
    # origin: the shoulder joint, on the axis level with the separation line.
    e1 = np.array([0.0, -1.0, 0.0]) - d * (-d[1])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    # Station centroids refine the axis (elbow bend etc. are small in this pose).
    s_all = proj
    t_lo, t_hi = float(s_all.min()), float(s_all.max())
    joint = np.array([x_armpit, y_armpit + 0.45 * (y_sh - y_armpit), 0.0])
    # z of the joint: mid depth of the arm root slab.
    root = ap[np.abs((ap - joint) @ d) < 0.03]
    joint[2] = 0.5 * (root[:, 2].min() + root[:, 2].max()) if len(root) else cen[2]
    # Move the joint onto the fitted line (closest point), keeping it at the shoulder.
    joint = cen + d * float((joint - cen) @ d) + 0.0 * e1
    tt = (ap - joint) @ d
    arm_t = np.arange(0.0, float(tt.max()), 0.01)
    A = len(arm_t)
    arm_c = np.zeros((A, 2))
    arm_r = np.zeros((A, NTHETA))
    q1, q2 = (ap - joint) @ e1, (ap - joint) @ e2
    dirs_a = np.c_[np.cos(thetas), np.sin(thetas)]  # phi = 0 along e1 (down), phi = pi/2 along e2
    widths = np.zeros(A)
    for k, t in enumerate(arm_t):
        sel = np.abs(tt - t) < 0.008
        if sel.sum() < 8:
            arm_c[k] = arm_c[k - 1] if k else 0.0
            arm_r[k] = arm_r[k - 1] if k else 0.05
            continue
        P = np.c_[q1[sel], q2[sel]]
        hp = _hull(P)
        c = 0.5 * (P.min(axis=0) + P.max(axis=0))
        arm_c[k] = c
        arm_r[k] = ray_cast_polygon(hp, c, dirs_a)
        widths[k] = P[:, 1].max() - P[:, 1].min()
    arm_c = _smooth1d(arm_c, 2.0, axis=0)
    # Wrist: the narrowest station in the outer half before the hand widens.
    circ = arm_r.mean(axis=1)
    outer = (arm_t > 0.35 * arm_t[-1]) & (arm_t < 0.8 * arm_t[-1])
    k_w = int(np.flatnonzero(outer)[np.argmin(circ[outer])])
    arm_len = float(arm_t[k_w])
    pose = float(np.degrees(np.arcsin(-d[1])))

    # --- landmarks from circumferences.
    circum = np.array([_poly_len(r, thetas) for r in torso_r])
    def argext(lo, hi, fn):
        sel = (heights >= lo) & (heights <= hi)
        idx = np.flatnonzero(sel)
        return float(heights[idx[fn(circum[sel])]])
    y_waist = argext(y_hip + 0.05, y_armpit - 0.08, np.argmin)
    y_bust = argext(y_waist + 0.05, y_armpit - 0.02, np.argmax)
    y_neck = argext(y_sh + 0.01, y_sh + 0.10, np.argmin)
    # knee: narrowest leg between 0.35 and 0.6 of crotch height... use leg table
    lc = np.array([_poly_len(r, thetas) for r in leg_r])
    sel = (heights > 0.45 * y_crotch) & (heights < 0.75 * y_crotch)
    y_knee = float(heights[np.flatnonzero(sel)[np.argmin(lc[sel])]])
    sel = (heights > 0.07) & (heights < 0.25 * y_crotch)
    y_ankle = float(heights[np.flatnonzero(sel)[np.argmin(lc[sel])]])

    return Body(
        vertices=v, faces=f, heights=heights, thetas=thetas, torso_cz=cz, torso_r=torso_r,
        leg_c=leg_c, leg_r=leg_r, arm_origin=joint, arm_dir=d, arm_e1=e1, arm_e2=e2, arm_t=arm_t,
        arm_c=arm_c, arm_r=arm_r, y_crotch=y_crotch, y_hip=y_hip, y_waist=y_waist, y_bust=y_bust,
        y_armpit=y_armpit, x_armpit=float(x_armpit), y_shoulder=y_sh, x_shoulder=float(x_sh), y_neck=y_neck,
        y_head_top=y_top, y_knee=y_knee, y_ankle=y_ankle, arm_len=arm_len, arm_pose_deg=pose,
    )


def _poly_len(r: np.ndarray, thetas: np.ndarray) -> float:
    x, z = r * np.sin(thetas), r * np.cos(thetas)
    return float(np.hypot(np.diff(np.r_[x, x[0]]), np.diff(np.r_[z, z[0]])).sum())


def _hip_height(torso_r: np.ndarray, heights: np.ndarray, y_crotch: float) -> float:
    circ = np.array([_poly_len(r, np.arange(r.size) * 2 * np.pi / r.size) for r in torso_r])
    sel = (heights > y_crotch) & (heights < y_crotch + 0.25)
    return float(heights[np.flatnonzero(sel)[np.argmax(circ[sel])]])


@functools.lru_cache(maxsize=4)
def _cached(path: str) -> Body:
    return _measure(Path(path))


def get_body(path: str | os.PathLike | None = None) -> Body:
    """The measured avatar (loaded once per process, lazily)."""
    return _cached(str(Path(path) if path is not None else AVATAR))
