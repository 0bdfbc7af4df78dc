"""Soft and hard matching of GarmageJigsaw: log-space Sinkhorn (SuperGlue style) and filtered decoding.

Small pure functions, tested on their marginals:

* :func:`log_sinkhorn` — ``n x m`` scores -> log of a doubly-stochastic matrix (rows and columns sum to 1
  for a square input; to the given marginals otherwise), computed in log space.
* :func:`log_sinkhorn_dustbin` — SuperGlue's optimal transport with one extra "dustbin" row and column
  scored ``alpha``: real rows and real columns sum to 1, the dustbin row and column absorb the rest
  (marginals ``[1]*n + [m]`` and ``[1]*m + [n]``).
* :func:`decode_matches` — a probability matrix -> one partner per row, by Hungarian assignment
  (``scipy.optimize.linear_sum_assignment`` on ``-log p``) or row-wise argmax, then filtered by probability
  and 3D length (release inference: argmax, p >= 0.11, length < 120 mm; its evaluation: Hungarian,
  p >= 0.1).
* :func:`log_sinkhorn_sparse` and :func:`decode_matches_sparse` — the inference fast path: the same
  Sinkhorn on the entries of the kernels that do not underflow to zero (with τ = 0.05 and the geometric
  affinity term almost all of an ``n x n`` matrix does), and the same Hungarian / argmax on the entries
  with ``p >= 1e-30`` (the dense decoder's clip floor) as a sparse assignment
  (``scipy.sparse.csgraph.min_weight_full_bipartite_matching``, LAPJVsp) in which an unmatched row and
  column cost what the dense decoder pays for a pair below the floor.

Cost: ``O(iters * n * m)`` time either way; autograd keeps ``O(iters * n * m)`` floats with
``method="logsumexp"`` and ``O(n * m)`` with the default ``method="kernel"`` (see :func:`log_sinkhorn`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["connect_loose_panels", "log_sinkhorn", "log_sinkhorn_dustbin", "log_sinkhorn_sparse", "decode_matches", "decode_matches_sparse",
           "drop_weak_panel_pairs", "refine_along_seams", "MATCH_METHODS", "SINKHORN_METHODS"]

MATCH_METHODS = ("hungarian", "argmax")


SINKHORN_METHODS = ("kernel", "logsumexp")


def log_sinkhorn(scores: Tensor, iters: int = 20, log_mu: Tensor | None = None,
                 log_nu: Tensor | None = None, method: str = "kernel") -> Tensor:
    """Sinkhorn normalisation of ``exp(scores)`` in log space.

    Parameters
    ----------
    scores : (..., n, m) float
        Log-potentials (already divided by the temperature); ``-inf`` (or very negative) entries are
        forbidden pairs (every row and column needs at least one finite entry).
    iters : int
        Alternating row/column normalisations.
    log_mu, log_nu : (..., n) / (..., m) float, optional
        Log row / column marginals (default 0: every row and column sums to 1; for a non-square input
        pass marginals with equal totals).
    method : ``"kernel"`` or ``"logsumexp"``
        Both iterate the log potentials ``u, v`` (``log P = scores + u + v``). ``"logsumexp"`` takes two
        ``logsumexp`` over the matrix per iteration (SuperGlue; autograd keeps ``O(iters n m)`` floats).
        ``"kernel"`` exponentiates the scores once, stabilised by their row maxima and by their column
        maxima (two ``n x m`` kernels with entries in ``[0, 1]``), so each update is a matrix-vector product
        of the kernel with ``exp`` of the shifted potential: the same values (to float rounding) about 5x
        faster, and autograd keeps ``O(n m + iters (n + m))`` floats. Should a row or column sum
        underflow (scores spanning more than ~80 nats against the potentials), it falls back to
        ``"logsumexp"``.

    Returns
    -------
    (..., n, m) float
        ``log P``; the last update is a column normalisation, so columns match ``nu`` exactly and rows
        match ``mu`` to the convergence reached after ``iters`` passes.
    """
    if method not in SINKHORN_METHODS:
        raise ValueError(f"log_sinkhorn: method {method!r} is not one of {', '.join(SINKHORN_METHODS)}")
    z = scores.float()
    if log_mu is None:
        log_mu = z.new_zeros(z.shape[:-1])
    if log_nu is None:
        log_nu = z.new_zeros(z.shape[:-2] + z.shape[-1:])
    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    if method == "logsumexp":
        for _ in range(iters):
            u = log_mu - torch.logsumexp(z + v.unsqueeze(-2), dim=-1)
            v = log_nu - torch.logsumexp(z + u.unsqueeze(-1), dim=-2)
        return z + u.unsqueeze(-1) + v.unsqueeze(-2)
    a = z.amax(-1, keepdim=True)                                              # (..., n, 1) row maxima
    b = z.amax(-2, keepdim=True)                                              # (..., 1, m) column maxima
    kr = torch.exp(z - a)                                                     # rows: max entry 1
    kc = torch.exp(z - b)                                                     # columns: max entry 1
    a, b = a.squeeze(-1), b.squeeze(-2)
    for _ in range(iters):
        vm = v.amax(-1, keepdim=True)
        su = (kr @ torch.exp(v - vm).unsqueeze(-1)).squeeze(-1)               # (..., n)
        u = log_mu - a - vm - torch.log(su)
        um = u.amax(-1, keepdim=True)
        sv = (torch.exp(u - um).unsqueeze(-2) @ kc).squeeze(-2)               # (..., m)
        v = log_nu - b - um - torch.log(sv)
    out = z + u.unsqueeze(-1) + v.unsqueeze(-2)
    if not bool(torch.isfinite(u).all() & torch.isfinite(v).all()):           # an underflowed sum
        return log_sinkhorn(scores, iters, log_mu, log_nu, method="logsumexp")
    return out


def log_sinkhorn_dustbin(scores: Tensor, alpha: Tensor | float, iters: int = 20, method: str = "kernel") -> Tensor:
    """Optimal transport with a dustbin (SuperGlue): ``scores (..., n, m)`` -> ``log P (..., n + 1, m + 1)``.

    The scores are bordered by a dustbin row and column of value ``alpha`` (a learnable scalar); the
    marginals are ``[1]*n + [m]`` for rows and ``[1]*m + [n]`` for columns, so in ``P`` every real row and
    every real column sums to 1 (a real point is matched or dropped into the dustbin), the dustbin row
    sums to ``m`` and the dustbin column to ``n``.
    """
    z = scores.float()
    *lead, n, m = z.shape
    a = torch.as_tensor(alpha, dtype=z.dtype, device=z.device)
    col = a.expand(*lead, n, 1)
    row = a.expand(*lead, 1, m + 1)
    zz = torch.cat([torch.cat([z, col], -1), row], -2)                           # (..., n+1, m+1)
    log_mu = torch.cat([z.new_zeros(*lead, n), z.new_full((*lead, 1), float(np.log(m)) if m else float("-inf"))], -1)
    log_nu = torch.cat([z.new_zeros(*lead, m), z.new_full((*lead, 1), float(np.log(n)) if n else float("-inf"))], -1)
    return log_sinkhorn(zz, iters, log_mu, log_nu, method)


@dataclass(frozen=True)
class MatchResult:
    """partner : (n,) int64 — matched column per row, -1 if none; prob : (n,) float — its probability."""

    partner: np.ndarray
    prob: np.ndarray


def decode_matches(prob: np.ndarray, xyz: np.ndarray | None = None, *, method: str = "hungarian",
                   min_prob: float = 0.1, max_length: float | None = None) -> MatchResult:
    """One partner per row of a square probability matrix, filtered.

    Parameters
    ----------
    prob : (n, n) float
        Soft assignment (e.g. ``exp`` of :func:`log_sinkhorn`); the diagonal is never chosen.
    xyz : (n, 3) float, optional
        Point positions (metres) for the length filter.
    method : ``"hungarian"`` (one-to-one, maximises the summed log-probability) or ``"argmax"`` (row-wise).
    min_prob : float
        Keep a match only when its probability is ``>= min_prob``.
    max_length : float, optional
        Keep a match only when its 3D length is ``< max_length`` (metres; needs ``xyz``).

    Returns
    -------
    MatchResult
    """
    if method not in MATCH_METHODS:
        raise ValueError(f"decode_matches: method {method!r} is not one of {', '.join(MATCH_METHODS)}")
    p = np.array(prob, dtype=np.float64, copy=True)
    if p.ndim != 2 or p.shape[0] != p.shape[1]:
        raise ValueError(f"decode_matches: prob must be square (n, n), got {p.shape}")
    n = len(p)
    partner = np.full(n, -1, np.int64)
    if n < 2:
        return MatchResult(partner, np.zeros(n))
    np.fill_diagonal(p, 0.0)
    if method == "hungarian":
        from scipy.optimize import linear_sum_assignment

        cost = -np.log(np.clip(p, 1e-30, None))
        np.fill_diagonal(cost, 1e9)                                              # never its own partner
        rows, cols = linear_sum_assignment(cost)
        partner[rows] = cols
    else:
        partner = p.argmax(1).astype(np.int64)
    r = np.arange(n)
    pp = p[r, partner]
    keep = (pp >= min_prob) & (partner != r)
    if max_length is not None:
        if xyz is None:
            raise ValueError("decode_matches: max_length needs xyz")
        x = np.asarray(xyz, np.float64)
        keep &= np.linalg.norm(x - x[partner], axis=1) < max_length
    partner = np.where(keep, partner, -1)
    return MatchResult(partner, np.where(keep, pp, 0.0))


#: Entries more than this many nats below both their row maximum and their column maximum are exact zeros
#: of both fp32 Sinkhorn kernels (``exp(-103.98)`` is the smallest fp32 denormal); 120 leaves a margin.
SPARSE_SUPPORT_NATS = 120.0
#: Probability floor of the dense Hungarian (``-log`` of it is the cost of any pair below it).
PROB_FLOOR = 1e-30


def log_sinkhorn_sparse(scores: Tensor, iters: int = 20, support: float = SPARSE_SUPPORT_NATS,
                        certify: float | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`log_sinkhorn` (``method="kernel"``, unit marginals) of a square ``scores (n, n)`` on the
    entries where either kernel is non-zero, for inference (no autograd needed).

    An entry ``z_ij`` with ``z_ij < a_i - support`` and ``z_ij < b_j - support`` (``a``/``b`` the row/column
    maxima) is dropped. With ``support >= 104`` (the default 120) it is an exact zero of both fp32 kernels
    of the dense iteration, so the potentials ``u, v`` change by float rounding only (summation order).
    A smaller ``support`` (fewer entries, faster) needs ``certify``: after the iterations every dropped
    entry's ``P = exp(z + u + v)`` is checked (one dense pass) and, should one reach ``certify``, the
    exact support is used instead — so a dropped entry never carries more than ``certify`` mass. Falls back
    to the dense ``"logsumexp"`` iteration exactly where the dense kernel method does (an underflowed
    row/column sum), and then returns every entry.

    Returns
    -------
    rows, cols : (nnz,) int64 — the support, row-major
    log_p : (nnz,) float32 — ``log P`` there (``z + u + v``); elsewhere the dense ``P`` is negligible (below
        1e-20 in the tests with the exact support, below ``certify`` with a smaller one)
    """
    z = scores.float()
    n, m = z.shape
    a = z.amax(1)                                                              # (n,) row maxima
    b = z.amax(0)                                                              # (m,) column maxima
    exact = support >= SPARSE_SUPPORT_NATS
    if not exact and certify is None:
        raise ValueError(f"log_sinkhorn_sparse: support {support} < {SPARSE_SUPPORT_NATS} needs certify")
    keep = (z >= (a - support).unsqueeze(1)) | (z >= (b - support).unsqueeze(0))
    rows, cols = keep.nonzero(as_tuple=True)                                   # (nnz,) row-major
    zv = z[rows, cols]
    u, v = _sparse_potentials(rows, cols, zv, a, b, iters)
    if not bool(torch.isfinite(u).all() & torch.isfinite(v).all()):           # as the dense fallback, which has
        lp = log_sinkhorn(scores, iters, method="logsumexp")                   # no kernel zeros: every entry
        rows, cols = torch.ones_like(keep).nonzero(as_tuple=True)
        return rows, cols, lp.reshape(-1)
    if not exact:
        dropped = (z + u.unsqueeze(1)).add_(v.unsqueeze(0)).masked_fill_(keep, float("-inf")).amax()
        if float(dropped) >= math.log(certify):
            return log_sinkhorn_sparse(scores, iters)
    return rows, cols, zv + u[rows] + v[cols]

def _sparse_potentials(rows: Tensor, cols: Tensor, zv: Tensor, a: Tensor, b: Tensor, iters: int
                             ) -> tuple[Tensor, Tensor]:
    """Sinkhorn potentials with torch CSR kernels (any device): ``K_r`` (n, m) and ``K_cᵀ`` (m, n), int32
    indices."""
    n, m = len(a), len(b)
    warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta", category=UserWarning)
    i32 = torch.int32
    crow = torch.zeros(n + 1, dtype=i32, device=zv.device)
    crow[1:] = torch.bincount(rows, minlength=n).cumsum(0)
    kr = torch.sparse_csr_tensor(crow, cols.to(i32), torch.exp(zv - a[rows]), (n, m), check_invariants=False)
    ccol = torch.zeros(m + 1, dtype=i32, device=zv.device)
    ccol[1:] = torch.bincount(cols, minlength=m).cumsum(0)
    order = torch.argsort(cols.to(i32), stable=True)                           # column-major
    kct = torch.sparse_csr_tensor(ccol, rows[order].to(i32), torch.exp(zv[order] - b[cols[order]]), (m, n),
                                  check_invariants=False)
    u = zv.new_zeros(n)
    v = zv.new_zeros(m)
    for _ in range(iters):
        vm = v.amax()
        u = -a - vm - torch.log(torch.mv(kr, torch.exp(v - vm)))
        um = u.amax()
        v = -b - um - torch.log(torch.mv(kct, torch.exp(u - um)))
    return u, v


def decode_matches_sparse(n: int, rows: np.ndarray, cols: np.ndarray, log_p: np.ndarray,
                          xyz: np.ndarray | None = None, *, method: str = "hungarian", min_prob: float = 0.1,
                          max_length: float | None = None, floor: float = PROB_FLOOR) -> MatchResult:
    """:func:`decode_matches` of an ``n x n`` matrix given by its entries ``log_p`` at ``(rows, cols)``
    (unique, row-major sorted as ``nonzero`` gives them; any other entry counts as below ``floor``).

    Hungarian: only entries with ``p >= floor`` off the diagonal are edges, costed ``-log p``. The square
    assignment of the dense decoder is solved as a full matching of a ``2n x 2n`` sparse graph: row ``i``
    may instead take its own dummy column and column ``j`` its own dummy row, each at half the floor's cost
    ``-log(floor)`` (so an unmatched row-column pair costs what the dense decoder pays for a pair below
    the floor), and dummy row ``j`` may meet dummy column ``i`` at no cost wherever ``(i, j)`` is an edge
    (so every partial matching completes). Same optimum as the dense decoder up to how pairs below the
    floor are arranged (they never survive ``min_prob``) and tie-breaking. Argmax: the largest entry of
    each row (rows without an entry above the floor match nothing, as ``min_prob`` would drop them).
    """
    if method not in MATCH_METHODS:
        raise ValueError(f"decode_matches_sparse: method {method!r} is not one of {', '.join(MATCH_METHODS)}")
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    lp = np.asarray(log_p, np.float64)
    if len(rows) > 1 and not (np.diff(rows * n + cols) > 0).all():
        raise ValueError("decode_matches_sparse: entries must be unique and row-major sorted")
    partner = np.full(n, -1, np.int64)
    if n < 2:
        return MatchResult(partner, np.zeros(n))
    log_floor = float(np.log(floor))
    ok = (rows != cols) & (lp >= log_floor) & np.isfinite(lp)
    r, c, lp = rows[ok], cols[ok], lp[ok]
    pp = np.zeros(n)
    if len(r) == 0:
        return MatchResult(partner, pp)
    if method == "hungarian":
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import min_weight_full_bipartite_matching

        half = -log_floor / 2.0
        ar = np.arange(n)
        # every full matching of the 2n x 2n graph has 2n edges: +1 on all costs keeps them non-zero
        # (explicit zeros are not edges) without changing the optimum
        gr = np.concatenate([r, ar, n + ar, n + c])
        gc = np.concatenate([c, n + ar, ar, n + r])
        w = np.concatenate([-lp, np.full(n, half), np.full(n, half), np.zeros(len(r))]) + 1.0
        G = csr_matrix((w, (gr, gc)), shape=(2 * n, 2 * n))
        _, match = min_weight_full_bipartite_matching(G)
        m = match[:n]
        real = m < n
        partner[ar[real]] = m[real]
        key = r * n + c                                                        # sorted: (rows, cols) row-major
        q = np.flatnonzero(real)
        pos = np.searchsorted(key, q * n + partner[q])
        pp[q] = np.exp(lp[pos])
    else:
        o = np.lexsort((-lp, r))                                               # by row, largest first
        first = o[np.r_[True, r[o][1:] != r[o][:-1]]]
        partner[r[first]] = c[first]
        pp[r[first]] = np.exp(lp[first])
    keep = (pp >= min_prob) & (partner >= 0)
    if max_length is not None:
        if xyz is None:
            raise ValueError("decode_matches_sparse: max_length needs xyz")
        x = np.asarray(xyz, np.float64)
        keep &= np.linalg.norm(x - x[np.maximum(partner, 0)], axis=1) < max_length
    partner = np.where(keep, partner, -1)
    return MatchResult(partner, np.where(keep, pp, 0.0))


def _panel_components(partner: np.ndarray, panel: np.ndarray, n_panels: int) -> np.ndarray:
    """(n_panels,) component label of each panel in the graph whose edges are the matched point pairs."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    i = np.flatnonzero(partner >= 0)
    a, b = panel[i], panel[partner[i]]
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n_panels, n_panels))
    return connected_components(g, directed=False)[1]


def connect_loose_panels(partner: np.ndarray, xyz: np.ndarray, panel: np.ndarray, max_dist: float,
                         min_points: int = 4) -> np.ndarray:
    """``partner`` with every group of panels that no match joins to the rest sewn to its nearest
    neighbour, when that neighbour lies within ``max_dist`` metres in 3D (not in the paper or the release).

    A garment is one piece of cloth: a panel (or a group of panels sewn only to each other) that no seam
    reaches falls off in a drape. Repeatedly, the loose group nearest to the rest (closest boundary points)
    is joined by the mutual nearest neighbours between its *unmatched* boundary points and the rest's
    unmatched points within ``max_dist`` (at least ``min_points`` of them, else that group stays loose);
    existing matches are never changed. ``partner (n,)`` int (``-1`` none), ``xyz (n, 3)``, ``panel (n,)``.
    """
    from scipy.spatial import cKDTree

    partner = np.asarray(partner, np.int64).copy()
    pan = np.asarray(panel, np.int64)
    xyz = np.asarray(xyz, np.float64)
    if len(pan) == 0 or max_dist <= 0:
        return partner
    P = int(pan.max()) + 1
    present = np.unique(pan)
    stuck: set[int] = set()
    for _ in range(len(present)):
        comp = _panel_components(partner, pan, P)
        labels = np.unique(comp[present])
        if len(labels) <= 1:
            break
        size = {c: int(np.sum(comp[pan] == c)) for c in labels}
        main = max(labels, key=lambda c: size[c])
        best = None
        for c in labels:
            if c == main or c in stuck:
                continue
            inside = comp[pan] == c
            a, b = np.flatnonzero(inside & (partner < 0)), np.flatnonzero(~inside & (partner < 0))
            if len(a) == 0 or len(b) == 0:
                stuck.add(int(c))
                continue
            d, k = cKDTree(xyz[b]).query(xyz[a])
            if best is None or d.min() < best[0]:
                best = (float(d.min()), int(c), a, b, d, k)
        if best is None or best[0] > max_dist:
            break
        _, c, a, b, d, k = best
        back = cKDTree(xyz[a]).query(xyz[b])[1]                     # b's nearest point of the group
        mutual = (back[k] == np.arange(len(a))) & (d <= max_dist)
        ia, ib = a[mutual], b[k[mutual]]
        if len(ia) < min_points:
            stuck.add(c)
            continue
        partner[ia], partner[ib] = ib, ia
    return partner


def drop_weak_panel_pairs(partner: np.ndarray, panel: np.ndarray, min_points: int) -> np.ndarray:
    """``partner`` with the matches of every panel pair (darts: a panel with itself) that involve fewer than
    ``min_points`` distinct points removed (``-1``); ``min_points <= 1`` keeps everything.

    A seam is a run of stitched points along two edges, so a panel pair carried by one or two isolated
    matches is far more often a stray match than a seam (each one adds a false pair of panels to the
    garment's seam graph: the panel-level precision tP). ``partner (n,)`` int (``-1`` = none),
    ``panel (n,)`` int panel index per point.
    """
    partner = np.asarray(partner, np.int64).copy()
    if min_points <= 1:
        return partner
    pan = np.asarray(panel, np.int64)
    i = np.flatnonzero(partner >= 0)
    if len(i) == 0:
        return partner
    j = partner[i]
    P = int(pan.max()) + 1
    key = np.minimum(pan[i], pan[j]) * P + np.maximum(pan[i], pan[j])          # unordered panel pair
    ends = np.unique(np.stack([np.r_[key, key], np.r_[i, j]], 1), axis=0)    # (pair, point), distinct
    pairs, count = np.unique(ends[:, 0], return_counts=True)
    weak = pairs[count < int(min_points)]
    partner[i[np.isin(key, weak)]] = -1
    return partner


def _loop_arclength(xyz: np.ndarray, loop: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per point: arc length ``s`` from its loop's first point (3D, along the loop order) and its loop ``run``;
    per loop run: ``start`` index, point ``count`` and closed ``length`` (the closing segment included)."""
    n = len(loop)
    change = np.r_[True, loop[1:] != loop[:-1]]
    run = np.cumsum(change) - 1
    start = np.flatnonzero(change)
    count = np.bincount(run)
    seg = np.zeros(n)
    seg[1:] = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    seg[start] = 0.0
    s = np.cumsum(seg)
    s -= s[start][run]
    last = start + count - 1
    length = s[last] + np.linalg.norm(xyz[last] - xyz[start], axis=1)
    return s, run, start, count, np.maximum(length, 1e-9)


def refine_along_seams(partner: np.ndarray, xyz: np.ndarray, loop: np.ndarray, *, min_run: int = 4,
                       gap_points: float = 3.5, fit_tol: float = 0.03, max_shift: float = 0.06,
                       slope_range: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Partners made consistent along each seam: ``partner (n,)`` (``-1`` = none) -> refined copy.

    A seam joins two stretches of boundary that advance together: in 3D arc length the partner of a point
    at ``s`` on loop A sits at ``t = c + b s`` on loop B, with ``|b|`` near 1 (sewn sides have equal length;
    gathers make it larger) and the sign the seam's orientation. The matcher picks each partner on its own,
    so on noisy geometry (VAE round trips, generated Garmages) partners scatter centimetres along the right
    edge. Per directed loop pair, the matched points of A sorted by ``s`` are cut into runs wherever
    consecutive ones are more than ``gap_points`` median point spacings apart (joined across the loop
    start); a run of at least ``min_run`` points gets a line ``t = c + b s`` fitted to its partners' arc
    lengths (least squares, refitted twice on the points within ``fit_tol`` metres of the line; ``|b|``
    clipped to ``slope_range``), and each point whose partner is at most ``max_shift`` metres (arc length)
    off the line moves to the point of loop B nearest to ``c + b s``; farther ones keep their partner (a
    different seam sharing the loop pair, or a run the line does not describe). Darts (A = B) are handled
    alike. ``xyz (n, 3)``, ``loop (n,)`` ids in consecutive runs (boundary order), as the Jigsaw's inputs.
    """
    partner = np.asarray(partner, np.int64).copy()
    xyz = np.asarray(xyz, np.float64)
    loop = np.asarray(loop)
    i_all = np.flatnonzero(partner >= 0)
    if len(i_all) < min_run:
        return partner
    s, run, start, count, length = _loop_arclength(xyz, loop)
    spacing = float(np.median(np.diff(s)[np.diff(run) == 0])) if len(s) > 1 else 0.01
    gap = gap_points * max(spacing, 1e-6)
    ra, rb = run[i_all], run[partner[i_all]]
    key = ra * (int(run.max()) + 1) + rb
    lo_lim, hi_lim = slope_range
    for k in np.unique(key):
        grp = i_all[key == k]
        if len(grp) < min_run:
            continue
        a, b = int(run[grp[0]]), int(run[partner[grp[0]]])
        La, Lb = float(length[a]), float(length[b])
        grp = grp[np.argsort(s[grp], kind="stable")]
        sa = s[grp]
        cut = np.flatnonzero(np.diff(sa) > gap) + 1
        chains = np.split(np.arange(len(grp)), cut)
        if len(chains) > 1 and sa[0] + La - sa[-1] <= gap:                 # join across the loop start
            chains[0] = np.r_[chains[-1], chains[0]]
            chains.pop()
        sb_all = s[partner[grp]]
        jb0, nb = int(start[b]), int(count[b])
        sb_loop = s[jb0:jb0 + nb]
        for ch in chains:
            if len(ch) < min_run:
                continue
            x = sa[ch].copy()
            x[1:] = x[0] + np.cumsum(np.mod(np.diff(x), La))                # unwrap A across the loop start
            y = sb_all[ch].copy()
            dy = np.diff(y)
            y[1:] = y[0] + np.cumsum(dy - Lb * np.round(dy / Lb))             # B cyclically unwrapped
            if np.ptp(x) <= 1e-9:
                continue
            sign = float(np.sign(np.polyfit(x, y, 1)[0]))                  # the seam's orientation
            if sign == 0:
                continue
            inl = np.ones(len(x), bool)
            for it in range(3):                       # a median line first, then least squares on inliers
                if inl.sum() < 2 or np.ptp(x[inl]) <= 1e-9:
                    break
                slope = float(np.polyfit(x[inl], y[inl], 1)[0])
                slope = sign * float(np.clip(abs(slope) if slope * sign > 0 else 1.0, lo_lim, hi_lim))
                res = y[inl] - slope * x[inl]
                icpt = float(np.median(res) if it == 0 else np.mean(res))
                inl = np.abs(y - (icpt + slope * x)) <= fit_tol
            if inl.sum() < min_run // 2 + 1:
                continue
            pred = icpt + slope * x
            move = np.abs(y - pred) <= max_shift
            t = np.mod(pred[move], Lb)
            pos = np.searchsorted(sb_loop, t)
            lo_i, hi_i = np.clip(pos - 1, 0, nb - 1), np.clip(pos, 0, nb - 1)
            d_lo, d_hi = np.abs(sb_loop[lo_i] - t), np.abs(sb_loop[hi_i] - t)
            near = np.where(d_lo <= d_hi, lo_i, hi_i)
            wrapd = Lb - t < np.minimum(d_lo, d_hi)                          # the loop's first point, cyclically
            near = np.where(wrapd, 0, near)
            new = jb0 + near
            src = grp[ch[move]]
            ok = new != src                                                  # never its own partner
            partner[src[ok]] = new[ok]
    return partner
