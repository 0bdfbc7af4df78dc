"""Metrics of generated garments against a reference set: Chamfer MMD / COV, occupancy JSD, conditioning.

The release's protocol (PAPER_NOTES): points per garment split evenly across its panels, Chamfer on
*squared* distances (``mean_a min_b |a-b|² + mean_b min_a |b-a|²``, m²), MMD = mean over the reference
garments of the smallest Chamfer to any generated one, COV = share of reference garments that are the
nearest reference of at least one generated garment, JSD between the point-count distributions of both
sets on a ``28³`` grid over the reference set's bounding box (base 2, so in [0, 1]).

All functions are numpy / scipy; garments are ``(n, 3)`` float arrays of points in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["panel_points", "chamfer_sq", "chamfer_matrix", "chamfer_nearest", "ChamferNearest", "mmd_cov",
           "mmd_cov_nearest", "occupancy", "jsd", "spearman", "hem_height", "arm_span"]


def panel_points(panels: Sequence[np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points split evenly across the non-empty panels (each ``(k_i, 3)``), drawn with replacement
    where a panel has fewer. Returns (n, 3) float64 (zeros (0, 3) when every panel is empty)."""
    ps = [np.asarray(p, np.float64) for p in panels if len(p)]
    if not ps:
        return np.zeros((0, 3))
    share = np.full(len(ps), n // len(ps))
    share[: n - share.sum()] += 1
    out = [p[rng.choice(len(p), int(s), replace=len(p) < s)] for p, s in zip(ps, share) if s > 0]
    return np.concatenate(out)


def chamfer_sq(a: np.ndarray, b: np.ndarray, tree_a=None, tree_b=None) -> float:
    """Chamfer on squared distances between (n, 3) and (m, 3): ``mean min d² (a→b) + mean min d² (b→a)``.
    ``inf`` when exactly one is empty, 0 when both are."""
    from scipy.spatial import cKDTree

    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    da, _ = (tree_b or cKDTree(b)).query(a)
    db, _ = (tree_a or cKDTree(a)).query(b)
    return float((da ** 2).mean() + (db ** 2).mean())


def _threaded(fn, items) -> None:
    """``fn(item)`` for every item, on one thread per core (the k-d tree queries release the GIL)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    workers = min(len(items), os.cpu_count() or 1)
    if workers <= 1:
        for it in items:
            fn(it)
    else:
        with ThreadPoolExecutor(workers) as ex:
            list(ex.map(fn, items))


def chamfer_matrix(gen: Sequence[np.ndarray], ref: Sequence[np.ndarray]) -> np.ndarray:
    """(len(gen), len(ref)) float64 of :func:`chamfer_sq` (one k-d tree per garment; rows on one thread per
    core — the queries release the GIL — so the values are those of a serial loop, bit for bit)."""
    from scipy.spatial import cKDTree

    tg = [cKDTree(g) if len(g) else None for g in gen]
    tr = [cKDTree(r) if len(r) else None for r in ref]
    M = np.empty((len(gen), len(ref)))

    def fill(i: int) -> None:
        for j, r in enumerate(ref):
            M[i, j] = chamfer_sq(gen[i], r, tg[i], tr[j])

    _threaded(fill, list(range(len(gen))))
    return M


@dataclass(frozen=True)
class ChamferNearest:
    """What MMD / COV and nearest-garment searches read of a Chamfer matrix (:func:`chamfer_nearest`).

    row_min, row_arg : (G,) — each generated garment's smallest Chamfer and its reference index
    col_min : (R,) — each reference garment's smallest Chamfer (``nan`` when ``cols=False``)
    evaluated : fraction of the ``G x R`` pairs whose full Chamfer was computed
    """

    row_min: np.ndarray
    row_arg: np.ndarray
    col_min: np.ndarray
    evaluated: float

    def mmd_cov(self) -> tuple[float, float]:
        """:func:`mmd_cov` of the matrix these were read from (needs ``cols=True``)."""
        return float(self.col_min.mean()), float(len(np.unique(self.row_arg)) / len(self.col_min))


def chamfer_nearest(gen: Sequence[np.ndarray], ref: Sequence[np.ndarray], cols: bool = True) -> ChamferNearest:
    """Row minima / argmins (and, with ``cols``, column minima) of :func:`chamfer_matrix` without all of it.

    Exact branch and bound: the ``gen -> ref`` half of the Chamfer (``mean_a min_b d²``) is a lower bound of
    the whole, so it is computed for every pair first (half the queries); the full value then only for each
    row's and column's smallest bound, and for every pair whose bound is below the larger of its row's and
    column's best full value so far — any other pair is at least that best and cannot be a minimum. The
    values found are those of :func:`chamfer_sq`, bit for bit; an argmin can differ from
    ``chamfer_matrix(...).argmin(1)`` only between pairs of exactly equal Chamfer. Empty clouds follow
    :func:`chamfer_sq` (``inf`` against a non-empty one).
    """
    import os

    from scipy.spatial import cKDTree

    gen = [np.asarray(g, np.float64) for g in gen]
    ref = [np.asarray(r, np.float64) for r in ref]
    G, R = len(gen), len(ref)
    if G == 0 or R == 0:
        raise ValueError("chamfer_nearest: empty generated or reference set")
    tg = [cKDTree(g) if len(g) else None for g in gen]
    tr = [cKDTree(r) if len(r) else None for r in ref]
    half = np.empty((G, R))
    full = np.full((G, R), np.nan)

    def bound(i: int) -> None:
        for j in range(R):
            if len(gen[i]) and len(ref[j]):
                half[i, j] = (tr[j].query(gen[i])[0] ** 2).mean()
            else:
                half[i, j] = full[i, j] = chamfer_sq(gen[i], ref[j])

    def complete(pairs: np.ndarray) -> None:
        def one(chunk: np.ndarray) -> None:
            for i, j in chunk:
                db = tg[i].query(ref[j])[0]
                full[i, j] = float(half[i, j] + (db ** 2).mean())
        todo = pairs[np.isnan(full[pairs[:, 0], pairs[:, 1]])] if len(pairs) else pairs
        if len(todo):
            _threaded(one, np.array_split(todo, min(len(todo), 4 * (os.cpu_count() or 1))))

    _threaded(bound, list(range(G)))
    first = [np.c_[np.arange(G), half.argmin(1)]]
    if cols:
        first.append(np.c_[half.argmin(0), np.arange(R)])
    complete(np.unique(np.concatenate(first), axis=0))
    with np.errstate(invalid="ignore"):
        best = np.fmin.reduce(full, 1)[:, None]
        if cols:
            best = np.maximum(best, np.fmin.reduce(full, 0)[None, :])
    complete(np.argwhere(half < best))
    f = np.where(np.isnan(full), np.inf, full)
    return ChamferNearest(f.min(1), f.argmin(1), f.min(0) if cols else np.full(R, np.nan),
                          float((~np.isnan(full)).mean()))


def mmd_cov_nearest(gen: Sequence[np.ndarray], ref: Sequence[np.ndarray]) -> tuple[float, float]:
    """``mmd_cov(chamfer_matrix(gen, ref))`` through :func:`chamfer_nearest` (the same values, ~half the
    queries)."""
    return chamfer_nearest(gen, ref, cols=True).mmd_cov()


def mmd_cov(d: np.ndarray) -> tuple[float, float]:
    """MMD and COV of a (generated, reference) distance matrix: ``mean_r min_g d[g, r]`` and the share of
    reference columns that are some row's argmin (in [0, 1])."""
    d = np.asarray(d, np.float64)
    if d.size == 0:
        raise ValueError("mmd_cov: empty distance matrix")
    return float(d.min(0).mean()), float(len(np.unique(d.argmin(1))) / d.shape[1])


def occupancy(clouds: Sequence[np.ndarray], lo: np.ndarray, hi: np.ndarray, res: int = 28) -> np.ndarray:
    """Point counts of all ``clouds`` on a ``res³`` grid over the box [lo, hi] (points outside clamped to the
    border cells). Returns (res, res, res) float64."""
    pts = np.concatenate([np.asarray(c, np.float64) for c in clouds if len(c)] or [np.zeros((0, 3))])
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    idx = np.clip(((pts - lo) / np.maximum(hi - lo, 1e-9) * res).astype(np.int64), 0, res - 1)
    g = np.zeros(res ** 3)
    np.add.at(g, (idx[:, 0] * res + idx[:, 1]) * res + idx[:, 2], 1.0)
    return g.reshape(res, res, res)


def jsd(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen–Shannon divergence (base 2, in [0, 1]) between two non-negative count arrays."""
    p = np.asarray(p, np.float64).ravel()
    q = np.asarray(q, np.float64).ravel()
    if p.sum() <= 0 or q.sum() <= 0:
        raise ValueError("jsd: a distribution has no mass")
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)

    def kl(a: np.ndarray) -> float:
        k = a > 0
        return float((a[k] * np.log2(a[k] / m[k])).sum())

    return 0.5 * kl(p) + 0.5 * kl(q)


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (ties get average ranks); nan when either is constant."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(spearmanr(x, y).statistic)


def hem_height(points: np.ndarray, quantile: float = 0.02) -> float:
    """Height of a garment's hem: the ``quantile`` of its points' y (m; robust to a stray point)."""
    p = np.asarray(points, np.float64)
    return float(np.quantile(p[:, 1], quantile)) if len(p) else float("nan")


def arm_span(points: np.ndarray, quantile: float = 0.01) -> float:
    """Extent along x between the ``quantile`` and ``1 - quantile`` of the points (m): sleeves widen it."""
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return float("nan")
    lo, hi = np.quantile(p[:, 0], [quantile, 1 - quantile])
    return float(hi - lo)
