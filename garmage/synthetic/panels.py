"""From seams and panel outlines on parametric surfaces to a stitched, draped and flattened garment.

* A :class:`Seam` is a curve sampled once at the particle distance (equal 3D arc length steps): its 3D
  points are canonical, and every panel whose outline uses it takes exactly those points as boundary
  vertices, so stitched vertices coincide and both sides have the same number of points. It carries its
  parameters on each surface it lies on.
* A :class:`PanelSpec` is a closed outline (a sequence of seams, each possibly reversed) on one surface, plus
  optional darts (a seam used twice by the outline: both legs, closed in 3D, opened into a wedge in the
  chart) and interior seams (where a patch pocket is sewn on).
* :func:`build_panel` triangulates the outline in an approximately isometric chart of the surface (row and
  column arc lengths of a parameter grid), with Shewchuk's Triangle (``pq..a..YY``: no Steiner points on
  any segment, so the seam points are exactly the boundary vertices) and maps the interior points back to
  the surface.
* :func:`assemble` pushes any vertex closer than the clearance out of the avatar (a pure function of the
  position, so coinciding vertices stay coinciding), flattens every piece with ARAP (the 2D pattern is the
  flattening of the 3D piece), rotates it so the warp (the chart's +v) is +v, lays the pieces out side by
  side, and turns every seam used twice into vertex-pair stitches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from garmage.garment import Garment, GarmentMeta, Panel, dedupe_stitches
from garmage.mesh import signed_areas_2d
from garmage.synthetic.flatten import arap, lscm, true_boundary
from garmage.synthetic.surfaces import Surface
from garmage.triangulate import TriangulationError, triangulate


class DraftError(RuntimeError):
    """A panel could not be built (degenerate outline, triangulation failure)."""


@dataclass(eq=False)
class Seam:
    key: str
    xyz: np.ndarray                      # (n, 3) canonical points
    params: dict[str, np.ndarray]        # surface name -> (n, 2)

    @property
    def n(self) -> int:
        return len(self.xyz)

    def on(self, surface: Surface, params: np.ndarray) -> "Seam":
        self.params[surface.name] = np.asarray(params, np.float64)
        return self

    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.xyz, axis=0), axis=1).sum())

    def alias(self, surface: Surface, shift: tuple[float, float]) -> "Seam":
        """The same seam (same key and points) with parameters on ``surface`` shifted, e.g. by 2 pi."""
        return Seam(self.key, self.xyz, {surface.name: self.params[surface.name] + np.asarray(shift)})

    def reversed_copy(self, key: str) -> "Seam":
        return Seam(key, self.xyz[::-1].copy(), {k: v[::-1].copy() for k, v in self.params.items()})


def sample_curve(key: str, surface: Surface, fn, pd: float, n: int | None = None, dense: int = 256,
                 min_segments: int = 1) -> Seam:
    """Sample the parameter curve ``fn(s) -> (a, b)``, ``s`` in [0, 1], at equal 3D arc-length steps."""
    s = np.linspace(0.0, 1.0, dense)
    a, b = fn(s)
    a = np.broadcast_to(np.asarray(a, np.float64), s.shape)
    b = np.broadcast_to(np.asarray(b, np.float64), s.shape)
    p = surface.eval(a, b)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    L = cum[-1]
    if n is None:
        n = max(min_segments, int(math.ceil(L / pd - 0.3)))
    target = np.linspace(0.0, L, n + 1)
    s2 = np.interp(target, cum, s) if L > 0 else np.linspace(0, 1, n + 1)
    a2, b2 = fn(s2)
    a2 = np.broadcast_to(np.asarray(a2, np.float64), s2.shape).copy()
    b2 = np.broadcast_to(np.asarray(b2, np.float64), s2.shape).copy()
    xyz = surface.eval(a2, b2)
    return Seam(key, xyz, {surface.name: np.c_[a2, b2]})


def line(a0: float, b0: float, a1: float, b1: float):
    return lambda s: (a0 + (a1 - a0) * s, b0 + (b1 - b0) * s)


def polyline(pts):
    """Parameter curve through control points (piecewise linear in the parameter ``s``, by chord length)."""
    P = np.asarray(pts, np.float64)
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    d = d / d[-1]
    return lambda s: (np.interp(s, d, P[:, 0]), np.interp(s, d, P[:, 1]))


def curve(fa, fb):
    return lambda s: (fa(s), fb(s))


@dataclass
class Edge:
    seam: Seam
    reverse: bool = False
    dart_side: int = 0  # -1 / +1 for the two legs of a dart


@dataclass
class Dart:
    seam: Seam          # from the mouth on the outline (sample 0) to the tip (last sample)
    width: float        # chart opening at the mouth (m)


@dataclass
class PanelSpec:
    id: str
    label: str
    surface: Surface
    edges: list[Edge]
    darts: list[Dart] = field(default_factory=list)
    interior: list[Seam] = field(default_factory=list)


@dataclass
class PanelMesh:
    spec: PanelSpec
    chart: np.ndarray     # (n, 2) chart (init of the flattening; +v = warp)
    xyz: np.ndarray       # (n, 3)
    faces: np.ndarray     # (f, 3)
    refs: list[tuple[str, int, int]]  # (seam key, sample index, vertex index) per seam usage
    usages: list[tuple[str, list[int]]]  # (seam key, vertex per sample) per edge / interior seam
    segments: np.ndarray | None = None  # (s, 2) outline + interior seam segments over the first vertices


# ----------------------------------------------------------------------------------------- chart


class _Chart:
    """Row/column arc-length chart of a surface over a parameter box."""

    def __init__(self, surface: Surface, lo: np.ndarray, hi: np.ndarray, na: int = 36, nb: int = 36,
                 develop=None) -> None:
        self.lo, self.hi = lo, hi
        self.na, self.nb = na, nb
        A = np.linspace(lo[0], hi[0], na)
        B = np.linspace(lo[1], hi[1], nb)
        AA, BB = np.meshgrid(A, B)  # (nb, na)
        self.AA, self.BB = AA, BB
        self._inv = None
        if develop is not None:  # tables from an exact development (u, v) = develop(a, b)
            uv = develop(AA.ravel(), BB.ravel())
            self.U, self.V = uv[:, 0].reshape(nb, na), uv[:, 1].reshape(nb, na)
            return
        P = surface.eval(AA.ravel(), BB.ravel()).reshape(nb, na, 3)
        du = np.linalg.norm(np.diff(P, axis=1), axis=2)
        dv = np.linalg.norm(np.diff(P, axis=0), axis=2)
        u = np.concatenate([np.zeros((nb, 1)), np.cumsum(du, axis=1)], axis=1)
        jc = na // 2
        u = u - u[:, [jc]]
        v = np.concatenate([np.zeros((1, na)), np.cumsum(dv, axis=0)], axis=0)
        self.U, self.V = u, v
        self.AA, self.BB = AA, BB
        self._inv = None

    def _cells(self, a: np.ndarray, b: np.ndarray):
        sa = (self.na - 1) / (self.hi[0] - self.lo[0])
        sb = (self.nb - 1) / (self.hi[1] - self.lo[1])
        fa = np.clip((a - self.lo[0]) * sa, 0, self.na - 1.000001)
        fb = np.clip((b - self.lo[1]) * sb, 0, self.nb - 1.000001)
        i, j = np.floor(fb).astype(int), np.floor(fa).astype(int)
        return i, j, fa - j, fb - i, sa, sb

    def forward(self, a: np.ndarray, b: np.ndarray, jac: bool = False):
        i, j, wa, wb, sa, sb = self._cells(np.asarray(a, float), np.asarray(b, float))
        out, J = [], []
        for T in (self.U, self.V):
            t00, t01, t10, t11 = T[i, j], T[i, j + 1], T[i + 1, j], T[i + 1, j + 1]
            out.append(t00 * (1 - wa) * (1 - wb) + t01 * wa * (1 - wb) + t10 * (1 - wa) * wb + t11 * wa * wb)
            if jac:
                J.append(((t01 - t00) * (1 - wb) + (t11 - t10) * wb) * sa)
                J.append(((t10 - t00) * (1 - wa) + (t11 - t01) * wa) * sb)
        f = np.c_[out[0], out[1]]
        if not jac:
            return f
        return f, np.stack([np.c_[J[0], J[1]], np.c_[J[2], J[3]]], axis=1)  # (n, 2, 2): rows u, v

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        """Parameters of chart points: nearest grid node, then Newton steps on the bilinear chart."""
        from scipy.spatial import cKDTree

        if self._inv is None:
            self._inv = cKDTree(np.c_[self.U.ravel(), self.V.ravel()])
        _, k = self._inv.query(uv)
        a = self.AA.ravel()[k].astype(float)
        b = self.BB.ravel()[k].astype(float)
        for _ in range(8):
            f, J = self.forward(a, b, jac=True)
            r = uv - f
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-14, 1e-14, det)
            da = (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det
            db = (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / det
            a = np.clip(a + da, self.lo[0], self.hi[0])
            b = np.clip(b + db, self.lo[1], self.hi[1])
            if np.abs(r).max() < 1e-9:
                break
        return np.c_[a, b]


def _dart_shift(u: np.ndarray, v: np.ndarray, darts: list[tuple[np.ndarray, np.ndarray, float]],
                side: np.ndarray | None = None) -> np.ndarray:
    """Chart shift of points ``(u, v)`` (unshifted) that opens each dart into a wedge."""
    sh = np.zeros_like(u)
    for k, (du, dv, w0) in enumerate(darts):
        vm, vt = dv[0], dv[-1]
        f = (v - vt) / (vm - vt) if vm != vt else np.zeros_like(v)
        inside = (f >= 0) & (f <= 1 + 1e-9)
        order = np.argsort(dv)
        ud = np.interp(v, dv[order], du[order])
        sgn = np.where(u < ud, -1.0, 1.0)
        if side is not None:
            sgn = np.where(side[:, k] != 0, side[:, k], sgn)
        sh += np.where(inside, sgn * 0.5 * w0 * np.clip(f, 0, 1), 0.0)
    return sh


# ----------------------------------------------------------------------------------------- panel


def _check_pslg(pts: np.ndarray, seg: np.ndarray, pid: str, pd: float) -> None:
    """Refuse outlines Triangle cannot mesh safely: repeated points, crossing or touching segments."""
    if not np.isfinite(pts).all():
        raise DraftError(f"panel {pid}: non-finite chart coordinates")
    q = np.round(pts / (1e-6 * pd), 0)
    if len(np.unique(q, axis=0)) < len(q):
        raise DraftError(f"panel {pid}: repeated outline points")
    a, b = pts[seg[:, 0]], pts[seg[:, 1]]
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    m = len(seg)
    # candidate pairs by bounding boxes (vectorised in blocks)
    for i0 in range(0, m, 256):
        i1 = min(m, i0 + 256)
        ov = ((lo[i0:i1, None, 0] <= hi[None, :, 0]) & (hi[i0:i1, None, 0] >= lo[None, :, 0])
              & (lo[i0:i1, None, 1] <= hi[None, :, 1]) & (hi[i0:i1, None, 1] >= lo[None, :, 1]))
        ii, jj = np.nonzero(ov)
        ii = ii + i0
        keep = jj > ii
        ii, jj = ii[keep], jj[keep]
        share = ((seg[ii, 0] == seg[jj, 0]) | (seg[ii, 0] == seg[jj, 1]) | (seg[ii, 1] == seg[jj, 0])
                 | (seg[ii, 1] == seg[jj, 1]))
        ii, jj = ii[~share], jj[~share]
        if len(ii) == 0:
            continue
        p1, p2, p3, p4 = a[ii], b[ii], a[jj], b[jj]

        def orient(p, q, r):
            return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

        d1, d2, d3, d4 = orient(p3, p4, p1), orient(p3, p4, p2), orient(p1, p2, p3), orient(p1, p2, p4)
        cross = (d1 * d2 <= 0) & (d3 * d4 <= 0)
        if cross.any():
            k = int(np.argmax(cross))
            raise DraftError(f"panel {pid}: outline segments {int(ii[k])} and {int(jj[k])} cross")


def build_panel(spec: PanelSpec, pd: float, min_angle: float = 28.0) -> PanelMesh:
    surf = spec.surface
    loop_p, loop_x, refs, sides = [], [], [], []
    usages: list[tuple[str, list[int]]] = []
    k = 0
    nd = len(spec.darts)
    dart_keys = {d.seam.key: i for i, d in enumerate(spec.darts)}
    for e in spec.edges:
        if surf.name not in e.seam.params:
            raise DraftError(f"panel {spec.id}: seam {e.seam.key} has no parameters on {surf.name}")
        P = e.seam.params[surf.name]
        X = e.seam.xyz
        idx = np.arange(e.seam.n)
        if e.reverse:
            P, X, idx = P[::-1], X[::-1], idx[::-1]
        if loop_x and np.linalg.norm(loop_x[-1][-1] - X[0]) > 1e-6:
            raise DraftError(f"panel {spec.id}: seam {e.seam.key} does not start where the previous ends "
                             f"({np.linalg.norm(loop_x[-1][-1] - X[0]):.4f} m)")
        loop_p.append(P[:-1])
        loop_x.append(X)
        s = np.zeros((len(P) - 1, max(nd, 1)))
        if e.dart_side and e.seam.key in dart_keys:
            s[:, dart_keys[e.seam.key]] = e.dart_side  # the tip has zero opening whatever its side
        sides.append(s)
        verts = list(range(k, k + len(P) - 1)) + [-1]  # last = next edge's first (filled below)
        usages.append((e.seam.key, [int(v) for v in (np.array(verts)[np.argsort(idx)] if e.reverse else verts)]))
        refs.append((e.seam.key, idx, len(P) - 1))
        k += len(P) - 1
    nb_ = k
    if np.linalg.norm(loop_x[-1][-1] - loop_x[0][0]) > 1e-6:
        raise DraftError(f"panel {spec.id}: outline is not closed ({np.linalg.norm(loop_x[-1][-1] - loop_x[0][0]):.4f} m)")
    # Resolve the "-1" (end of edge = start of the next edge).
    starts, acc = [], 0
    for (_, _, m) in refs:
        starts.append(acc)
        acc += m
    fixed = []
    for ei, (key, verts) in enumerate(usages):
        nxt = starts[(ei + 1) % len(starts)]
        fixed.append((key, [nxt if v == -1 else v for v in verts]))
    usages = fixed
    params = np.concatenate(loop_p)
    bxyz = np.concatenate([x[:-1] for x in loop_x])
    side = np.concatenate(sides)
    # Interior seams (pocket placements): polylines inside the outline.
    int_p, int_x, int_seg = [], [], []
    for s in spec.interior:
        P = s.params[surf.name]
        base = nb_ + sum(len(q) for q in int_p)
        usages.append((s.key, list(range(base, base + s.n))))
        int_seg += [(base + i, base + i + 1) for i in range(s.n - 1)]
        int_p.append(P)
        int_x.append(s.xyz)
    all_p = np.concatenate([params] + int_p) if int_p else params
    all_x = np.concatenate([bxyz] + int_x) if int_x else bxyz
    side = np.concatenate([side] + [np.zeros((len(q), side.shape[1])) for q in int_p]) if int_p else side

    lo, hi = all_p.min(axis=0), all_p.max(axis=0)
    pad = (hi - lo) * 0.02 + 1e-6
    if hasattr(surf, "develop"):  # a developable surface: its exact development is the chart
        chart = _Chart(surf, lo - pad, hi + pad, na=max(64, 4 * len(all_p)), nb=3, develop=surf.develop)
    else:
        chart = _Chart(getattr(surf, "chart_surface", None) or surf, lo - pad, hi + pad)
    c0 = chart.forward(all_p[:, 0], all_p[:, 1])
    darts = []
    for d in spec.darts:
        dc = chart.forward(d.seam.params[surf.name][:, 0], d.seam.params[surf.name][:, 1])
        darts.append((dc[:, 0], dc[:, 1], d.width))
    if darts:
        c0[:, 0] += _dart_shift(c0[:, 0], c0[:, 1], darts, side)
    n_in = len(c0)
    seg = np.c_[np.arange(nb_), (np.arange(nb_) + 1) % nb_]
    if int_seg:
        seg = np.r_[seg, np.asarray(int_seg)]
    _check_pslg(c0, seg, spec.id, pd)
    max_area = 1.5 * math.sqrt(3.0) / 4.0 * 0.92 * pd * pd     # ~1.5 equilateral triangles of side pd
    try:
        tri = triangulate(c0, seg, min_angle=min_angle, max_area=max_area, scale=pd, keep_segments="all",
                          where=f"panel {spec.id}")
    except TriangulationError as ex:
        raise DraftError(str(ex)) from None
    V, F = tri.vertices, tri.faces
    extra = V[n_in:]
    if len(extra):
        ue = extra[:, 0].copy()
        if darts:
            u = ue.copy()
            for _ in range(4):
                u = extra[:, 0] - _dart_shift(u, extra[:, 1], darts)
            ue = u
        ab = chart.inverse(np.c_[ue, extra[:, 1]])
        ex3 = surf.eval(ab[:, 0], ab[:, 1])
        xyz = np.r_[all_x, ex3]
    else:
        xyz = all_x
    return PanelMesh(spec, V, xyz, F, [], usages, seg)


# ----------------------------------------------------------------------------------------- garment


def _push_out(meshes: list[PanelMesh], body, clearance: float, iterations: int = 5) -> None:
    """Move vertices closer than ``clearance`` to the avatar out along the distance gradient.

    Vertices on the sagittal plane (x = 0: centre seams shared with a mirror image) move within the plane,
    so they stay shared. The displacement is spread to interior neighbours so no spike remains.
    """
    for it in range(iterations):
        allx = np.concatenate([m.xyz for m in meshes])
        sd, cp = body.signed_distance(allx, with_closest=True)
        bad = sd < clearance
        if not bad.any():
            return
        d = allx - cp
        nrm = np.linalg.norm(d, axis=1, keepdims=True)
        dirn = np.where(sd[:, None] >= 0, d, -d) / np.maximum(nrm, 1e-12)
        sag = np.abs(allx[:, 0]) < 1e-9
        if sag.any():
            dp = dirn[sag].copy()
            dp[:, 0] = 0.0
            ln = np.linalg.norm(dp, axis=1, keepdims=True)
            dp = np.where(ln > 0.3, dp / np.maximum(ln, 1e-12), np.array([0.0, -1.0, 0.0]))
            dirn[sag] = dp
            step = (clearance + 0.0015 - sd[sag]) / np.maximum(ln[:, 0], 0.3)
        target = cp + dirn * (clearance + 0.0015)
        disp = np.where(bad[:, None], target - allx, 0.0)
        if sag.any():
            disp[sag] = np.where(bad[sag][:, None], dirn[sag] * step[:, None] * (1.0 + 0.5 * it), 0.0)
        off = 0
        for m in meshes:
            n = len(m.xyz)
            dm = disp[off:off + n]
            off += n
            if not np.any(dm):
                continue
            dm = _diffuse(m, dm)
            m.xyz = m.xyz + dm
            m.xyz[np.abs(m.xyz[:, 0]) < 1e-9, 0] = 0.0


def _diffuse(m: PanelMesh, disp: np.ndarray, steps: int = 6) -> np.ndarray:
    n = len(m.xyz)
    F = m.faces
    I = np.r_[F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]]
    J = np.r_[F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]]
    deg = np.bincount(I, minlength=n).astype(float)
    fixed = np.zeros(n, bool)
    for _, verts in m.usages:
        fixed[np.asarray(verts)] = True
    mag = np.linalg.norm(disp, axis=1)
    out = disp.copy()
    for _ in range(steps):
        nb = np.stack([np.bincount(I, out[J, k], minlength=n) for k in range(3)], axis=1) / np.maximum(deg, 1)[:, None]
        # keep the larger push where a vertex itself needs it; spread to neighbours otherwise
        nbm = np.linalg.norm(nb, axis=1)
        take = (~fixed) & (nbm > np.linalg.norm(out, axis=1))
        out[take] = 0.5 * (out[take] + nb[take])
        out[mag > 0] = disp[mag > 0]
    return out


def _initial_flattening(m: PanelMesh) -> np.ndarray:
    """LSCM of the piece (aligned to the chart), or the chart itself where LSCM is degenerate."""
    from garmage.mesh import boundary_edges, triangle_areas_3d

    nb = len(np.unique(boundary_edges(m.faces)))
    if nb < 0.22 * len(m.xyz):  # broad pieces: the chart is already close and converges fast
        return m.chart
    try:
        u = lscm(m.xyz, m.faces, m.chart)
    except Exception:  # noqa: BLE001 - singular systems on odd pieces
        return m.chart
    sa = signed_areas_2d(u, m.faces)
    a3 = triangle_areas_3d(m.xyz, m.faces)
    r = np.abs(sa) / np.maximum(a3, 1e-15)
    if not np.isfinite(u).all() or (np.sign(sa) != np.sign(np.median(sa))).mean() > 0.002 or np.percentile(r, 5) < 0.7 \
            or np.percentile(r, 95) > 1.4:
        return m.chart
    return u


def _flip_slivers(uv: np.ndarray, faces: np.ndarray, min_angle: float = 5.0, passes: int = 4) -> np.ndarray:
    """Flip the longest interior edge of every 2D triangle whose smallest angle is below ``min_angle``
    degrees, where the two triangles form a convex quad and the flip raises the smaller of their minimum
    angles. The vertices (2D and 3D) stay; only the connectivity of a few triangles changes."""
    from garmage.synthetic.checks import triangle_quality

    F = faces.copy()
    major = np.sign(np.median(signed_areas_2d(uv, F)))
    for _ in range(passes):
        ang, _ = triangle_quality(uv, F)
        bad = np.flatnonzero(ang < min_angle)
        if len(bad) == 0:
            break
        edge_faces: dict[tuple[int, int], list[int]] = {}
        for f, tri in enumerate(F):
            for k in range(3):
                a, b = int(tri[k]), int(tri[(k + 1) % 3])
                edge_faces.setdefault((min(a, b), max(a, b)), []).append(f)
        changed = False
        touched: set[int] = set()
        for f in bad:
            if f in touched:
                continue
            tri = F[f]
            L = [np.linalg.norm(uv[tri[(k + 1) % 3]] - uv[tri[k]]) for k in range(3)]
            k = int(np.argmax(L))
            a, b, c = int(tri[k]), int(tri[(k + 1) % 3]), int(tri[(k + 2) % 3])
            nb = [g for g in edge_faces.get((min(a, b), max(a, b)), []) if g != f]
            if len(nb) != 1 or nb[0] in touched:
                continue
            g = nb[0]
            d = int([v for v in F[g] if v != a and v != b][0])
            if (min(c, d), max(c, d)) in edge_faces:
                continue  # the new diagonal exists already: flipping would make a non-manifold edge
            new = np.array([[a, d, c], [d, b, c]])
            area = 0.5 * ((uv[new[:, 1], 0] - uv[new[:, 0], 0]) * (uv[new[:, 2], 1] - uv[new[:, 0], 1])
                          - (uv[new[:, 1], 1] - uv[new[:, 0], 1]) * (uv[new[:, 2], 0] - uv[new[:, 0], 0]))
            if not (np.sign(area[0]) == np.sign(area[1]) == major):
                continue  # not a convex quad (or folded): the flip would fold
            old_min = min(ang[f], ang[g])
            na, _ = triangle_quality(uv, new)
            if na.min() <= old_min:
                continue
            F[f], F[g] = new[0], new[1]  # (a, d, c), (d, b, c) keep the pair's orientation
            touched.update((f, g))
            changed = True
        if not changed:
            break
    return F


def _same_boundary(f0: np.ndarray, f1: np.ndarray) -> bool:
    """Whether two triangulations of the same vertices have the same (directed) boundary edges."""
    from garmage.mesh import boundary_edges

    a, b = boundary_edges(f0), boundary_edges(f1)
    return len(a) == len(b) and set(map(tuple, a.tolist())) == set(map(tuple, b.tolist()))


def _seam_errors(m: PanelMesh, uv: np.ndarray) -> np.ndarray:
    """Relative difference between the 2D and the 3D length of each seam usage of the piece: ``(u,)``."""
    out = np.zeros(len(m.usages))
    for k, (_, verts) in enumerate(m.usages):
        v = np.asarray(verts)
        if len(v) < 2:
            continue
        l3 = float(np.linalg.norm(np.diff(m.xyz[v], axis=0), axis=1).sum())
        l2 = float(np.linalg.norm(np.diff(uv[v], axis=0), axis=1).sum())
        if l3 > 0:
            out[k] = abs(l2 - l3) / l3
    return out


def _seam_length_error(m: PanelMesh, uv: np.ndarray) -> float:
    """Largest relative difference between the 2D and the 3D length of any seam of the piece."""
    e = _seam_errors(m, uv)
    return float(e.max()) if len(e) else 0.0


def _locate(uv: np.ndarray, faces: np.ndarray, q: np.ndarray, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """The triangle of the 2D mesh ``(uv, faces)`` holding each query point ``q : (m, 2)`` and the point's
    barycentric coordinates: ``(m,)`` face indices and ``(m, 3)`` weights. Candidates are the ``k``
    triangles with the nearest centroids; a point in none of them takes the best (clamped) candidate."""
    from scipy.spatial import cKDTree

    P = uv[faces]  # (f, 3, 2)
    k = min(k, len(faces))
    _, cand = cKDTree(P.mean(axis=1)).query(q, k=k)
    cand = cand.reshape(len(q), k)
    A, B, C = P[cand, 0], P[cand, 1], P[cand, 2]  # (m, k, 2)
    v0, v1, v2 = B - A, C - A, q[:, None, :] - A
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    b1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
    b2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=-1)  # (m, k, 3)
    j = np.argmax(bary.min(axis=-1), axis=1)
    w = np.clip(bary[np.arange(len(q)), j], 0.0, None)
    return cand[np.arange(len(q)), j], w / w.sum(axis=1, keepdims=True)


def _remesh(m: PanelMesh, uv: np.ndarray, pd: float, min_angle: float = 28.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Re-triangulate a flattened piece in its pattern plane (the quality gate).

    The seam points (outline and interior seams, the first vertices) stay, in 2D and 3D; Triangle meshes
    the pattern outline with the same angle and area bounds as the chart, and each new interior vertex
    takes the 3D position of its point on the old piece (barycentric in the old 2D triangle holding it),
    so the piece keeps its drape and its flattening. Returns ``(uv, xyz)`` and sets ``m.faces`` / ``m.xyz``,
    or None (mesh unchanged) where the flattened outline cannot be meshed (e.g. it touches itself).
    """
    if m.segments is None or len(m.segments) == 0:
        return None
    nf = int(m.segments.max()) + 1
    max_area = 1.5 * math.sqrt(3.0) / 4.0 * 0.92 * pd * pd
    try:
        _check_pslg(uv[:nf], m.segments, m.spec.id, pd)
    except DraftError:
        return None
    best = None
    # Triangle's angle bound is not guaranteed next to segments it may not split: other bounds give other
    # Steiner points; the first sliver-free mesh (or the one with the fewest slivers) is kept
    for ang, area in ((min_angle, max_area), (33.0, max_area), (22.0, max_area), (30.0, 0.6 * max_area)):
        try:
            tri = triangulate(uv[:nf], m.segments, min_angle=ang, max_area=area, scale=pd, keep_segments="all",
                              where=f"panel {m.spec.id}")
        except TriangulationError:
            continue
        nbad = _bad_triangles(tri.vertices, tri.faces)
        if best is None or nbad < best[0]:
            best = (nbad, tri)
        if nbad == 0:
            break
    if best is None:
        return None
    V, F = best[1].vertices, best[1].faces
    for _ in range(3):  # slivers left next to a segment: move Steiner points, re-triangulate them as they are
        from garmage.synthetic.checks import bad_triangle_mask

        bad = np.flatnonzero(bad_triangle_mask(V, F))
        if len(bad) == 0:
            break
        drop = np.zeros(len(V), bool)
        add = []
        for f in bad:
            st = [int(v) for v in F[f] if v >= nf]
            if st:
                drop[st] = True  # a Steiner point crowding a segment
            else:  # three seam points (an ear of the outline): a point inside, off its widest corner
                T = V[F[f]]
                e = [np.linalg.norm(T[(k + 2) % 3] - T[(k + 1) % 3]) for k in range(3)]  # opposite edges
                k = int(np.argmax(e))  # the widest corner faces the longest edge
                a, b = T[(k + 1) % 3], T[(k + 2) % 3]
                dirn = 0.5 * (a + b) - T[k]
                dirn = dirn / max(float(np.linalg.norm(dirn)), 1e-12)
                add.append(T[k] + dirn * 0.4 * min(np.linalg.norm(a - T[k]), np.linalg.norm(b - T[k])))
        P2 = np.r_[V[:nf], V[nf:][~drop[nf:]], np.asarray(add).reshape(-1, 2)]
        try:
            t2 = triangulate(P2, m.segments, min_angle=0.0, scale=pd, keep_segments="all",
                             where=f"panel {m.spec.id}")
        except TriangulationError:
            break
        if _bad_triangles(t2.vertices, t2.faces) >= len(bad):
            break
        V, F = t2.vertices, t2.faces
    if np.sign(np.median(signed_areas_2d(uv, m.faces))) < 0:
        F = F[:, ::-1].copy()  # keep the piece's orientation (mirrored pieces are clockwise)
    new = V[nf:]
    xyz = m.xyz[:nf]
    if len(new):
        fi, w = _locate(uv, m.faces, new)
        xyz = np.r_[xyz, np.einsum("mk,mkd->md", w, m.xyz[m.faces[fi]])]
    m.faces, m.xyz = F, xyz
    return V, xyz


def _open_darts(m: PanelMesh, uv: np.ndarray, min_angle: float = 7.0) -> bool:
    """Open every dart of the flattened piece to a wedge of at least ``min_angle`` degrees (in place).

    A dart is a seam used by two outline edges of the same piece (its legs, meeting at the tip). Where the
    piece's surface has no cone to take up (the legs close in 3D over a developable region), the flattening
    closes the wedge to a sliver at the tip; each pair of leg points in the tip's 60 % of the dart is moved
    apart symmetrically, about their midpoint, to the wedge's minimum width at its distance from the tip
    (the mouth stays where the hem seams meet it). Both legs keep equal 2D lengths. Returns whether any point moved."""
    seen: dict[str, list[int]] = {}
    moved = False
    half = math.tan(math.radians(min_angle) / 2)
    for key, verts in m.usages:
        if key not in seen:
            seen[key] = verts
            continue
        la, lb = np.asarray(seen[key]), np.asarray(verts)
        if len(la) != len(lb) or len(la) < 3 or la[-1] != lb[-1]:
            continue
        tip = uv[la[-1]]
        A, B = uv[la[:-1]], uv[lb[:-1]]
        mid = 0.5 * (A + B)
        axis = mid[0] - tip
        axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
        dist = (mid - tip) @ axis
        sep = B - A
        w = np.linalg.norm(sep, axis=1)
        perp = np.array([-axis[1], axis[0]])
        sgn = np.sign(sep @ perp)
        sgn = np.where(sgn == 0, 1.0, sgn)
        need = 2.0 * half * np.clip(dist, 0.0, None)
        small = (w < need) & (np.arange(len(w)) > 0) & (dist < 0.6 * dist[0])  # the mouth stays (hem seams)
        if small.any():
            d = np.where(small[:, None], sgn[:, None] * perp[None, :] * (0.5 * need)[:, None], 0.5 * sep)
            uv[la[:-1][small]] = (mid - d)[small]
            uv[lb[:-1][small]] = (mid + d)[small]
            moved = True
    return moved


def _bad_triangles(uv: np.ndarray, faces: np.ndarray) -> int:
    from garmage.synthetic.checks import bad_triangle_mask

    return int(bad_triangle_mask(uv, faces).sum())


def assemble(garment_id: str, meshes: list[PanelMesh], meta: GarmentMeta, pd: float, body,
             clearance: float = 0.003, arap_iters: int = 12, gap: float = 0.05,
             boundary_weight: float = 15.0, seam_tolerance: float = 0.008) -> Garment:
    """Push the pieces clear of the avatar, flatten each (ARAP; the outline made length-true by
    :func:`true_boundary` where a seam's 2D length is off its 3D length by more than ``seam_tolerance``,
    so the two sides of every seam stay within twice that), lay the pieces out and stitch the seams."""
    _push_out(meshes, body, clearance)
    panels = []
    x_cursor = 0.0
    uvs: list[np.ndarray] = []
    remeshed: list[PanelMesh] = []
    for m in meshes:
        k = arap_iters if len(m.xyz) > 600 else (2 * arap_iters if len(m.xyz) > 250 else 3 * arap_iters)
        init = _initial_flattening(m)
        uv = arap(m.xyz, m.faces, init, iterations=k, max_iterations=k, tol=0.0, boundary_weight=boundary_weight)
        boost = np.zeros(len(m.xyz), bool)
        for _ in range(2):  # stiffen the seams that came out too long or short, re-solve from there
            bad = _seam_errors(m, uv) > seam_tolerance
            if not bad.any():
                break
            for (key, verts), b in zip(m.usages, bad):
                if b:
                    boost[np.asarray(verts)] = True
            uv = arap(m.xyz, m.faces, uv, iterations=k, max_iterations=k, tol=0.0,
                      boundary_weight=boundary_weight, boost=boost)
        if _seam_length_error(m, uv) > seam_tolerance:  # the last resort: an exactly length-true outline
            uv = true_boundary(m.xyz, m.faces, uv, iterations=16)  # (it costs interior distortion)
        flipped = _flip_slivers(uv, m.faces)  # slivers the flattening made: better diagonals
        if _same_boundary(m.faces, flipped):
            m.faces = flipped
        uv0 = uv.copy()
        opened = _open_darts(m, uv)
        if opened or _bad_triangles(uv, m.faces):  # the quality gate: re-mesh the pattern piece in its plane
            old = (m.faces, m.xyz)
            out = _remesh(m, uv, pd)
            if out is not None and _bad_triangles(out[0], m.faces) < max(_bad_triangles(uv0, old[0]), 1):
                uv = out[0]
                remeshed.append(m)
            else:
                m.faces, m.xyz = old
                uv = uv0
        uvs.append(uv)
    if remeshed:  # new vertices lie on the old piece's chords: keep them clear of the avatar too
        _push_out(remeshed, body, clearance)
    for m, uv in zip(meshes, uvs):
        uv = uv - [uv[:, 0].min() - x_cursor, uv[:, 1].min()]
        x_cursor = uv[:, 0].max() + gap
        panels.append(Panel(m.spec.id, m.spec.label, uv, m.xyz, m.faces, np.array([0.0, 1.0])))
    # Stitches: every seam used by exactly two outline edges / interior placements.
    uses: dict[str, list[tuple[int, list[int]]]] = {}
    for pi, m in enumerate(meshes):
        for key, verts in m.usages:
            uses.setdefault(key, []).append((pi, verts))
    st = []
    for key in sorted(uses, key=lambda k: [u[0] for u in uses[k]] + [0]):
        u = uses[key]
        if len(u) == 1:
            continue
        if len(u) != 2:
            raise DraftError(f"seam {key} is used {len(u)} times")
        (pa, va), (pb, vb) = u
        for a, b in zip(va, vb):
            st.append(((pa, a), (pb, b)))
    stitches = dedupe_stitches(np.asarray(st, np.int64).reshape(-1, 2, 2))
    return Garment(garment_id, tuple(panels), stitches, meta)
