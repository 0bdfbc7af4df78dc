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

Cost: ``O(iters * n * m)`` time either way; autograd keeps ``O(iters * n * m)`` floats with
``method="logsumexp"`` and ``O(n * m)`` with the default ``method="kernel"`` (see :func:`log_sinkhorn`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["log_sinkhorn", "log_sinkhorn_dustbin", "decode_matches", "MATCH_METHODS", "SINKHORN_METHODS"]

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
