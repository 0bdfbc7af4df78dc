"""Metrics of stitch recovery (GarmageJigsaw, paper §7) on boundary points, pure numpy, and a geometric baseline.

A garment's prediction and ground truth are per-point arrays over the same ``n`` boundary points:
``sewing (n,) bool`` and ``partner (n,) int64`` (the matched point, -1 for none; a prediction's partner
is directed, e.g. a Hungarian row assignment). Stitches are the unordered unique pairs ``{i, partner[i]}``.

Definitions (all reported as fractions in ``[0, 1]``; the paper prints percentages):

* ``CP`` — precision of the point classifier, ``TP / (TP + FP)`` over points (sewing = positive);
  ``CR`` — its recall ``TP / (TP + FN)``; ``cls_acc`` — its accuracy. (The authors' script swaps the
  names CP and CR; these are the definitions the paper states.) Pooled over all points of all garments.
* ``AMD_mm`` — mean 3D distance (mm) between a point's predicted partner and its true partner, over the
  points that have both; ``AMD_coverage`` — the fraction of points with a true partner that also have
  a predicted one. Pooled over points.
* panel adjacency ``A (P, P)`` — ``A[a, b]`` when at least ``min_stitches`` stitches join a point of panel
  ``a`` and one of panel ``b`` (symmetric; the diagonal marks stitches within a panel, darts).
* ``tACC_paper`` / ``tP_paper`` (the authors' evaluation) — entry-wise accuracy / precision of the
  predicted ``A`` against the true one over the whole ``P x P`` matrix (true negatives and the diagonal
  included), per garment, then the mean over garments; a garment missing a panel (an index in
  ``range(n_panels)`` without any point) is skipped, and one without any predicted entry has no tP.
* ``panel_precision`` / ``panel_recall`` / ``panel_f1`` (strict) — over the set of stitched panel pairs
  ``{a <= b}``, pooled over garments, none skipped.
* ``stitch_precision`` / ``stitch_recall`` / ``stitch_f1`` at tolerance ``tol`` (metres, 3D) — a
  predicted stitch ``{i, j}`` is correct when some true stitch ``{a, b}`` has both ends within ``tol``
  (``|x_i - x_a| <= tol`` and ``|x_j - x_b| <= tol``, either orientation); a true stitch is found when
  some predicted stitch is within ``tol`` of it in the same sense (not one-to-one). Pooled over stitches.

Baseline: :func:`mutual_nearest_stitches` — each point's nearest point on another panel in 3D; a pair is a
stitch when it is mutual and shorter than ``max_dist`` (tune it on val).

Use :func:`garment_sewing_counts` per garment and :func:`aggregate_sewing_metrics` over them.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

__all__ = [
    "stitch_pairs", "panel_adjacency", "garment_sewing_counts", "aggregate_sewing_metrics", "sewing_metrics",
    "mutual_nearest_stitches",
]


def stitch_pairs(partner: np.ndarray) -> np.ndarray:
    """Unordered unique stitches ``(M, 2) int64`` (``i < j``) of ``partner (n,)`` (-1 = none; self-pairs dropped)."""
    partner = np.asarray(partner, np.int64)
    i = np.flatnonzero((partner >= 0) & (partner != np.arange(len(partner))))
    if len(i) == 0:
        return np.zeros((0, 2), np.int64)
    pairs = np.stack([np.minimum(i, partner[i]), np.maximum(i, partner[i])], 1)
    return np.unique(pairs, axis=0)


def panel_adjacency(partner: np.ndarray, panel: np.ndarray, n_panels: int, min_stitches: int = 1) -> np.ndarray:
    """``(P, P) bool`` symmetric: panels joined by at least ``min_stitches`` stitches of ``partner``."""
    pairs = stitch_pairs(partner)
    panel = np.asarray(panel, np.int64)
    cnt = np.zeros((n_panels, n_panels), np.int64)
    if len(pairs):
        a, b = panel[pairs[:, 0]], panel[pairs[:, 1]]
        np.add.at(cnt, (np.minimum(a, b), np.maximum(a, b)), 1)
    A = cnt >= min_stitches
    return A | A.T


def _tol_hits(pa: np.ndarray, pb: np.ndarray, xyz: np.ndarray, tol: float) -> np.ndarray:
    """``(len(pa),) bool``: stitch ``pa[k]`` has both ends within ``tol`` of the ends of some stitch of ``pb``."""
    if len(pa) == 0 or len(pb) == 0:
        return np.zeros(len(pa), bool)
    from scipy.spatial.distance import cdist

    a0, a1 = xyz[pa[:, 0]], xyz[pa[:, 1]]
    b0, b1 = xyz[pb[:, 0]], xyz[pb[:, 1]]
    hit = np.zeros(len(pa), bool)
    step = max(1, 4_000_000 // max(len(pb), 1))
    for s in range(0, len(pa), step):                                           # chunks bound the memory
        d00, d11 = cdist(a0[s:s + step], b0) <= tol, cdist(a1[s:s + step], b1) <= tol
        d01, d10 = cdist(a0[s:s + step], b1) <= tol, cdist(a1[s:s + step], b0) <= tol
        hit[s:s + step] = ((d00 & d11) | (d01 & d10)).any(1)
    return hit


def garment_sewing_counts(pred_sewing: np.ndarray, pred_partner: np.ndarray, true_sewing: np.ndarray,
                          true_partner: np.ndarray, xyz: np.ndarray, panel: np.ndarray, n_panels: int | None = None,
                          *, tol: float = 0.01, min_stitches: int = 1) -> dict[str, float]:
    """Counts and per-garment values of one garment (inputs ``(n,)``, ``xyz (n, 3)`` metres), for
    :func:`aggregate_sewing_metrics`. ``n_panels`` defaults to ``panel.max() + 1``."""
    ps, ts = np.asarray(pred_sewing, bool), np.asarray(true_sewing, bool)
    pp, tp_ = np.asarray(pred_partner, np.int64), np.asarray(true_partner, np.int64)
    xyz = np.asarray(xyz, np.float64)
    panel = np.asarray(panel, np.int64)
    n = len(xyz)
    if not (len(ps) == len(ts) == len(pp) == len(tp_) == len(panel) == n):
        raise ValueError(f"garment_sewing_counts: arrays of different lengths (xyz has {n} points)")
    P = int(n_panels) if n_panels is not None else (int(panel.max()) + 1 if n else 0)
    out: dict[str, float] = {
        "points": float(n), "cls_tp": float((ps & ts).sum()), "cls_fp": float((ps & ~ts).sum()),
        "cls_fn": float((~ps & ts).sum()), "cls_tn": float((~ps & ~ts).sum()),
    }
    both = (pp >= 0) & (tp_ >= 0)
    d = np.linalg.norm(xyz[pp[both]] - xyz[tp_[both]], axis=1) * 1000.0
    out.update(amd_sum_mm=float(d.sum()), amd_n=float(both.sum()), partner_true_n=float((tp_ >= 0).sum()))
    # panel level
    Ap, At = panel_adjacency(pp, panel, P, min_stitches), panel_adjacency(tp_, panel, P, min_stitches)
    missing = P > 0 and len(np.unique(panel)) < P
    if missing or P == 0:
        out.update(tacc_paper=float("nan"), tp_paper=float("nan"), skipped=1.0)
    else:
        npos = Ap.sum()
        out.update(tacc_paper=float((Ap == At).mean()),
                   tp_paper=float((Ap & At).sum() / npos) if npos else float("nan"), skipped=0.0)
    iu = np.triu_indices(P)
    up, ut = Ap[iu], At[iu]
    out.update(panel_tp=float((up & ut).sum()), panel_fp=float((up & ~ut).sum()), panel_fn=float((~up & ut).sum()))
    # point-stitch level
    sp, st = stitch_pairs(pp), stitch_pairs(tp_)
    out.update(stitch_pred_n=float(len(sp)), stitch_pred_ok=float(_tol_hits(sp, st, xyz, tol).sum()),
               stitch_true_n=float(len(st)), stitch_true_found=float(_tol_hits(st, sp, xyz, tol).sum()))
    return out


def _div(a: float, b: float) -> float:
    return float(a / b) if b else float("nan")


def _f1(p: float, r: float) -> float:
    return float(2 * p * r / (p + r)) if (p + r) > 0 and np.isfinite(p) and np.isfinite(r) else float("nan")


def aggregate_sewing_metrics(counts: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """The metrics of the module doc from per-garment :func:`garment_sewing_counts` (``nan`` when undefined)."""
    rows = list(counts)
    if not rows:
        raise ValueError("aggregate_sewing_metrics: no garments")

    def s(k: str) -> float:
        return float(sum(r[k] for r in rows))

    tp, fp, fn, tn = s("cls_tp"), s("cls_fp"), s("cls_fn"), s("cls_tn")
    out = {"garments": float(len(rows)), "CP": _div(tp, tp + fp), "CR": _div(tp, tp + fn),
           "cls_acc": _div(tp + tn, tp + fp + fn + tn)}
    out["cls_f1"] = _f1(out["CP"], out["CR"])
    out["AMD_mm"] = _div(s("amd_sum_mm"), s("amd_n"))
    out["AMD_coverage"] = _div(s("amd_n"), s("partner_true_n"))
    tacc = np.array([r["tacc_paper"] for r in rows], np.float64)
    tpp = np.array([r["tp_paper"] for r in rows], np.float64)
    out["tACC_paper"] = float(np.nanmean(tacc)) if np.isfinite(tacc).any() else float("nan")
    out["tP_paper"] = float(np.nanmean(tpp)) if np.isfinite(tpp).any() else float("nan")
    out["paper_skipped"] = s("skipped")
    ptp, pfp, pfn = s("panel_tp"), s("panel_fp"), s("panel_fn")
    out["panel_precision"], out["panel_recall"] = _div(ptp, ptp + pfp), _div(ptp, ptp + pfn)
    out["panel_f1"] = _f1(out["panel_precision"], out["panel_recall"])
    out["stitch_precision"] = _div(s("stitch_pred_ok"), s("stitch_pred_n"))
    out["stitch_recall"] = _div(s("stitch_true_found"), s("stitch_true_n"))
    out["stitch_f1"] = _f1(out["stitch_precision"], out["stitch_recall"])
    return out


def sewing_metrics(pred_sewing, pred_partner, true_sewing, true_partner, xyz, panel, n_panels=None, *,
                   tol: float = 0.01, min_stitches: int = 1) -> dict[str, float]:
    """:func:`aggregate_sewing_metrics` of one garment."""
    return aggregate_sewing_metrics([garment_sewing_counts(pred_sewing, pred_partner, true_sewing, true_partner,
                                                           xyz, panel, n_panels, tol=tol, min_stitches=min_stitches)])


def mutual_nearest_stitches(xyz: np.ndarray, panel: np.ndarray, max_dist: float) -> np.ndarray:
    """Geometric baseline: ``partner (n,) int64`` of mutual 3D nearest neighbours across panels within
    ``max_dist`` metres (-1 otherwise). The predicted sewing label is ``partner >= 0``."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, np.float64)
    panel = np.asarray(panel, np.int64)
    n = len(xyz)
    nn = np.full(n, -1, np.int64)
    dist = np.full(n, np.inf)
    for p in np.unique(panel):
        own, other = np.flatnonzero(panel == p), np.flatnonzero(panel != p)
        if len(other) == 0:
            continue
        d, k = cKDTree(xyz[other]).query(xyz[own])
        nn[own], dist[own] = other[k], d
    r = np.arange(n)
    ok = (nn >= 0) & (dist <= max_dist)
    ok &= nn[np.maximum(nn, 0)] == r
    return np.where(ok, nn, -1)
