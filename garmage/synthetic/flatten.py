"""Flattening a 3D cloth piece to its 2D sewing pattern: local/global ARAP (Liu et al. 2008).

The pattern is the as-rigid-as-possible parameterisation of the draped piece, so each triangle's 2D shape is
as close to its 3D shape as the surface's curvature allows (an exact unrolling for developable pieces). The
global step's cotangent Laplacian is factorised once; each iteration is a closed-form 2x2 rotation fit per
triangle and one back-substitution.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


def _local_frames(xyz: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Isometric 2D coordinates of each triangle's corners: ``(f, 3, 2)``, corner 0 at the origin."""
    a, b, c = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    e1 = b - a
    l1 = np.linalg.norm(e1, axis=1)
    x1 = e1 / np.maximum(l1, 1e-15)[:, None]
    e2 = c - a
    px = (e2 * x1).sum(axis=1)
    py = np.linalg.norm(e2 - px[:, None] * x1, axis=1)
    out = np.zeros((len(faces), 3, 2))
    out[:, 1, 0] = l1
    out[:, 2, 0] = px
    out[:, 2, 1] = py
    return out


def _cotangents(loc: np.ndarray) -> np.ndarray:
    """Cotangent of the angle opposite each half-edge ``(i, j)`` = corner ``k``; ``(f, 3)`` for edges 01, 12, 20."""
    cots = np.zeros(loc.shape[:2])
    for e, (i, j, k) in enumerate(((0, 1, 2), (1, 2, 0), (2, 0, 1))):
        u = loc[:, i] - loc[:, k]
        v = loc[:, j] - loc[:, k]
        cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        cots[:, e] = (u * v).sum(axis=1) / np.maximum(np.abs(cross), 1e-15)
    return cots


_EDGES = ((0, 1), (1, 2), (2, 0))


def arap(xyz: np.ndarray, faces: np.ndarray, init: np.ndarray, iterations: int = 12,
         boundary_weight: float = 1.0, max_iterations: int = 100, tol: float = 2e-6,
         boost: np.ndarray | None = None, boost_factor: float = 8.0) -> np.ndarray:
    """ARAP parameterisation of ``(xyz, faces)`` starting from ``init : (n, 2)``; returns ``(n, 2)``.

    At least ``iterations`` local/global steps are made, then more (up to ``max_iterations``) until no
    vertex moves by more than ``tol`` metres in a step (long thin bands converge slowly).
    ``boundary_weight`` multiplies the weight of boundary edges: above 1 the outline keeps its 3D lengths
    more closely (seams stay length-true) and the interior takes the distortion. ``boost : (n,) bool``
    marks vertices whose boundary edges (both ends marked) get ``boost_factor`` times that weight again.
    The result is aligned to ``init`` by a rotation and translation (no reflection), so the caller's frame
    (e.g. warp = +v) is kept.
    """
    n = len(xyz)
    loc = _local_frames(xyz, faces)
    cot = np.clip(_cotangents(loc), 1e-3, 1e3) * 0.5
    if boundary_weight != 1.0:
        e = np.concatenate([faces[:, [i, j]] for i, j in _EDGES]).astype(np.int64)
        key = np.minimum(e[:, 0], e[:, 1]) * (n + 1) + np.maximum(e[:, 0], e[:, 1])  # one int per edge
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        bnd = (cnt[inv.reshape(-1)] == 1).reshape(3, -1).T  # (f, 3) per edge slot
        # cot weights are 0.5*cot >= ~0; give boundary half-edges a floor too so the constraint bites
        cot = np.where(bnd, np.maximum(cot, 0.3) * boundary_weight, cot)
        if boost is not None:
            both = np.stack([boost[faces[:, i]] & boost[faces[:, j]] for i, j in _EDGES], axis=1)
            cot = np.where(bnd & both, cot * boost_factor, cot)
    I = np.concatenate([faces[:, i] for i, _ in _EDGES])
    J = np.concatenate([faces[:, j] for _, j in _EDGES])
    W = np.concatenate([cot[:, e] for e in range(3)])
    L = sp.coo_matrix((np.r_[W, W, -W, -W], (np.r_[I, J, I, J], np.r_[I, J, J, I])), shape=(n, n)).tocsc()
    # Pin vertex 0 (translation); rotation is fixed by the local steps.
    keep = np.arange(1, n)
    Lk = L[keep]
    lu = splu(Lk[:, keep].tocsc())
    l0 = Lk[:, 0].toarray().ravel()
    nf = len(faces)
    # Edge vectors in the local frames, per half-edge, and the RHS assembly matrix.
    dloc = np.concatenate([loc[:, i] - loc[:, j] for i, j in _EDGES])  # (3f, 2)
    m = len(I)
    B = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[I, J], np.r_[np.arange(m), np.arange(m)])), shape=(n, m))
    Bk = B[keep]
    wd = W[:, None] * dloc
    u = np.asarray(init, np.float64).copy()
    prev = None
    tri = np.tile(np.arange(nf), 3)
    for it in range(max(iterations, max_iterations)):
        du = u[I] - u[J]  # (3f, 2)
        # covariance per triangle: sum_e w_e du_e dloc_e^T -> only the rotation-relevant combinations
        p = (du[:, 0] * wd[:, 0] + du[:, 1] * wd[:, 1])      # trace part
        q = (du[:, 1] * wd[:, 0] - du[:, 0] * wd[:, 1])      # antisymmetric part
        P = p[:nf] + p[nf:2 * nf] + p[2 * nf:]
        Q = q[:nf] + q[nf:2 * nf] + q[2 * nf:]
        ang = np.arctan2(Q, P)[tri]
        c, s_ = np.cos(ang), np.sin(ang)
        rd = np.c_[c * wd[:, 0] - s_ * wd[:, 1], s_ * wd[:, 0] + c * wd[:, 1]]
        rhs = Bk @ rd - np.outer(l0, u[0])
        u[keep] = lu.solve(rhs)
        if tol > 0 and it + 1 >= iterations:
            el = np.linalg.norm(u[I] - u[J], axis=1)
            step = float(np.abs(el - prev).max()) if prev is not None else np.inf
            prev = el
            if step < tol:
                break
    return align(u, init)


def align(u: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Rotate and translate ``u`` onto ``ref`` (least squares, no reflection)."""
    cu, cr = u.mean(axis=0), ref.mean(axis=0)
    a, r = u - cu, ref - cr
    H = a.T @ r
    ang = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    c, s = np.cos(ang), np.sin(ang)
    R = np.array([[c, -s], [s, c]])
    return a @ R.T + cr


def lscm(xyz: np.ndarray, faces: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Least-squares conformal map (Levy et al. 2002) with two pinned vertices, scaled to the 3D area and
    aligned to ``ref`` (rotation + translation). A good start for ARAP on long curved strips."""
    n = len(xyz)
    loc = _local_frames(xyz, faces)
    area = 0.5 * np.abs(loc[:, 1, 0] * loc[:, 2, 1] - loc[:, 2, 0] * loc[:, 1, 1])
    sq = 1.0 / np.sqrt(np.maximum(2 * area, 1e-20))
    rows, cols, vals = [], [], []
    f = len(faces)
    for k in range(3):
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        a = (loc[:, k2, 0] - loc[:, k1, 0]) * sq
        b = (loc[:, k2, 1] - loc[:, k1, 1]) * sq
        vk = faces[:, k]
        # real rows (0..f-1): a U - b V ; imaginary rows (f..2f-1): b U + a V
        rows += [np.arange(f), np.arange(f), f + np.arange(f), f + np.arange(f)]
        cols += [vk, n + vk, vk, n + vk]
        vals += [a, -b, b, a]
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * f, 2 * n))
    # pin the two boundary vertices farthest apart in ref
    from garmage.mesh import boundary_loops

    loops = boundary_loops(faces)
    cand = loops[0] if loops else np.arange(n)
    c0 = cand[int(np.argmin(ref[cand, 0] + ref[cand, 1]))]
    d = np.linalg.norm(ref[cand] - ref[c0], axis=1)
    c1 = cand[int(np.argmax(d))]
    pins = np.array([c0, c1])
    pv = np.array([[0.0, 0.0], [float(np.linalg.norm(xyz[c1] - xyz[c0])), 0.0]])
    pin_cols = np.r_[pins, n + pins]
    pin_vals = np.r_[pv[:, 0], pv[:, 1]]
    free = np.setdiff1d(np.arange(2 * n), pin_cols)
    Af = A[:, free]
    rhs = -(A[:, pin_cols] @ pin_vals)
    from scipy.sparse.linalg import spsolve

    x = spsolve((Af.T @ Af).tocsc(), Af.T @ rhs)
    sol = np.zeros(2 * n)
    sol[free] = x
    sol[pin_cols] = pin_vals
    u = np.c_[sol[:n], sol[n:]]
    # scale to the 3D area, align to ref
    from garmage.mesh import triangle_areas_2d, triangle_areas_3d

    s = np.sqrt(triangle_areas_3d(xyz, faces).sum() / max(triangle_areas_2d(u, faces).sum(), 1e-20))
    return align(u * s, ref)


def true_boundary(xyz: np.ndarray, faces: np.ndarray, u: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Make every boundary edge of the flattening exactly as long as in 3D, then re-fit the interior.

    Each outline edge keeps its 2D direction and takes its 3D length; the (small) closure error of the
    resulting polygon is spread over the edges in proportion to their length. With the outline fixed, the
    interior is re-solved by ARAP local/global steps. Both sides of a seam then flatten to the same length
    (their 3D polylines are the same points), whatever the piece's curvature does to the interior.
    """
    from garmage.mesh import boundary_loops

    loops = boundary_loops(faces)
    if not loops:
        return u
    u = u.copy()
    fixed = np.zeros(len(u), bool)
    for loop in loops:
        nxt = np.roll(loop, -1)
        e = u[nxt] - u[loop]
        le = np.linalg.norm(e, axis=1)
        L = np.linalg.norm(xyz[nxt] - xyz[loop], axis=1)
        phi = np.arctan2(e[:, 1], e[:, 0])
        # close the polygon by the least-norm change of the edge directions (lengths stay exact)
        for _ in range(6):
            c, s_ = np.cos(phi), np.sin(phi)
            delta = np.array([(L * c).sum(), (L * s_).sum()])
            if np.linalg.norm(delta) < 1e-12 * max(L.sum(), 1e-9):
                break
            A = np.stack([-L * s_, L * c])  # d(sum L e_k)/d phi_k
            lam = np.linalg.solve(A @ A.T + 1e-18 * np.eye(2), -delta)
            phi = phi + A.T @ lam
        e2 = np.c_[L * np.cos(phi), L * np.sin(phi)]
        pos = u[loop[0]] + np.r_[np.zeros((1, 2)), np.cumsum(e2, axis=0)[:-1]]
        u[loop] = pos
        fixed[loop] = True
    free = np.flatnonzero(~fixed)
    if len(free) == 0:
        return u
    n = len(xyz)
    loc = _local_frames(xyz, faces)
    cot = np.clip(_cotangents(loc), 1e-3, 1e3) * 0.5
    I = np.concatenate([faces[:, i] for i, _ in _EDGES])
    J = np.concatenate([faces[:, j] for _, j in _EDGES])
    W = np.concatenate([cot[:, e] for e in range(3)])
    L = sp.coo_matrix((np.r_[W, W, -W, -W], (np.r_[I, J, I, J], np.r_[I, J, J, I])), shape=(n, n)).tocsr()
    Lf = L[free]
    lu = splu(Lf[:, free].tocsc())
    Lb = Lf[:, np.flatnonzero(fixed)]
    ub = u[fixed]
    dloc = np.concatenate([loc[:, i] - loc[:, j] for i, j in _EDGES])
    m = len(I)
    B = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[I, J], np.r_[np.arange(m), np.arange(m)])), shape=(n, m))
    Bf = B[free]
    wd = W[:, None] * dloc
    nf = len(faces)
    tri = np.tile(np.arange(nf), 3)
    rhs_b = Lb @ ub
    for _ in range(iterations):
        du = u[I] - u[J]
        p = du[:, 0] * wd[:, 0] + du[:, 1] * wd[:, 1]
        q = du[:, 1] * wd[:, 0] - du[:, 0] * wd[:, 1]
        ang = np.arctan2(q[:nf] + q[nf:2 * nf] + q[2 * nf:], p[:nf] + p[nf:2 * nf] + p[2 * nf:])[tri]
        c, s_ = np.cos(ang), np.sin(ang)
        rd = np.c_[c * wd[:, 0] - s_ * wd[:, 1], s_ * wd[:, 0] + c * wd[:, 1]]
        u[free] = lu.solve(Bf @ rd - rhs_b)
    return u
