"""Point-set operations of PointNet++ and the point transformer, vectorised torch, no compiled extension.

Every function takes a batch of padded point sets: ``mask (B, N) bool`` marks the real points and
``group (B, N) int64`` a group id per point (the panel). Grouping never crosses a group: ball query, kNN
and interpolation only return neighbours of the query's own group, as the release restricts PointNet++'s
ball query to one panel. All functions run unchanged on CPU and CUDA (dense ``(B, S, N)`` distance
matrices: memory ``O(B S N)``, e.g. 25 MB for B = 1, S = N = 2,500).

* :func:`farthest_point_sample` — FPS over the real points; with ``group`` given, the first picks cover
  every group once (groups are separated by a large offset), so no panel is left without a centroid
  when ``n_samples >= n_groups``.
* :func:`ball_query` — up to ``k`` nearest points within ``radius`` of each centre, same group.
* :func:`knn` — ``k`` nearest points, same group (self included), or of the other groups.
* :func:`gather` — ``points[b, idx[b, ...]]`` for any index shape.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["gather", "square_distance", "farthest_point_sample", "ball_query", "knn", "knn_same_and_other",
           "interpolate"]

#: Offset (in the coordinates' units) that separates groups in FPS; far larger than a garment.
GROUP_OFFSET = 1.0e3


def gather(points: Tensor, idx: Tensor) -> Tensor:
    """``out[b, i...] = points[b, idx[b, i...]]``.

    points : (B, N, C) any dtype
    idx : (B, *S) int64, values in ``[0, N)``
    returns (B, *S, C)
    """
    B, N, C = points.shape
    flat = idx.reshape(B, -1)                                                  # (B, S')
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, C))       # (B, S', C)
    return out.reshape(*idx.shape, C)


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared Euclidean distances ``(B, S, N)`` of ``a (B, S, C)`` and ``b (B, N, C)`` (>= 0)."""
    d = (a * a).sum(-1, keepdim=True) - 2.0 * a @ b.transpose(1, 2) + (b * b).sum(-1).unsqueeze(1)
    return d.clamp_min_(0.0)


def farthest_point_sample(xyz: Tensor, n_samples: int, mask: Tensor | None = None,
                          group: Tensor | None = None) -> Tensor:
    """Farthest-point sampling.

    Parameters
    ----------
    xyz : (B, N, C) float
    n_samples : int
        Samples per set ``S``.
    mask : (B, N) bool, optional
        Real points; padded points are never picked. A set with fewer than ``S`` real points repeats
        already-picked points once all are taken.
    group : (B, N) int64, optional
        With it the distance between points of different groups is at least :data:`GROUP_OFFSET`, so the
        first ``n_groups`` picks take one point of each group.

    Returns
    -------
    (B, S) int64
        ``idx[:, 0]`` is the first real point; ``idx[:, t]`` maximises the distance to ``idx[:, :t]``.
    """
    B, N, _ = xyz.shape
    x = xyz.float()
    if group is not None:
        x = torch.cat([x, group.to(x.dtype).unsqueeze(-1) * GROUP_OFFSET], -1)
    valid = torch.ones(B, N, dtype=torch.bool, device=xyz.device) if mask is None else mask
    dist = torch.full((B, N), float("inf"), device=xyz.device)
    dist = torch.where(valid, dist, torch.full_like(dist, -1.0))               # padded: never the argmax
    idx = torch.empty(B, n_samples, dtype=torch.long, device=xyz.device)
    cur = valid.to(torch.int8).argmax(1)                                       # first real point  (B,)
    ar = torch.arange(B, device=xyz.device)
    for t in range(n_samples):
        idx[:, t] = cur
        d = ((x - x[ar, cur].unsqueeze(1)) ** 2).sum(-1)                       # (B, N)
        dist = torch.where(valid, torch.minimum(dist, d), dist)
        cur = dist.argmax(1)
    return idx


def _masked_distance(query: Tensor, points: Tensor, query_group: Tensor | None, group: Tensor | None,
                     mask: Tensor | None, other_groups: bool = False) -> Tensor:
    d = square_distance(query.float(), points.float())                         # (B, S, N)
    bad = torch.zeros_like(d, dtype=torch.bool)
    if group is not None and query_group is not None:
        same = query_group.unsqueeze(-1) == group.unsqueeze(1)
        bad |= same if other_groups else ~same
    if mask is not None:
        bad |= ~mask.unsqueeze(1)
    return d.masked_fill(bad, float("inf"))


def ball_query(centers: Tensor, points: Tensor, radius: float, k: int, center_group: Tensor | None = None,
               group: Tensor | None = None, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Up to ``k`` nearest points within ``radius`` of each centre, in the centre's group.

    centers : (B, S, C); points : (B, N, C); groups (B, S) / (B, N) int64; mask (B, N) bool.

    Returns
    -------
    idx : (B, S, k) int64
        Neighbours by increasing distance; empty slots repeat the nearest one.
    valid : (B, S, k) bool
        Which slots hold a point within ``radius`` (distance <= radius). A centre that is itself a real
        point of the set always has its slot 0 valid.
    """
    d = _masked_distance(centers, points, center_group, group, mask)           # (B, S, N)
    kk = min(k, d.shape[-1])
    dk, idx = torch.topk(d, kk, dim=-1, largest=False)                        # (B, S, kk)
    valid = dk <= radius * radius
    idx = torch.where(valid, idx, idx[..., :1].expand_as(idx))
    if kk < k:
        pad = k - kk
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], pad)], -1)
        valid = torch.cat([valid, valid.new_zeros(*valid.shape[:-1], pad)], -1)
    return idx, valid


def _topk_smallest(d: Tensor, k: int) -> tuple[Tensor, Tensor, Tensor]:
    kk = min(k, d.shape[-1])
    dk, idx = torch.topk(d, kk, dim=-1, largest=False)
    valid = torch.isfinite(dk)
    idx = torch.where(valid, idx, idx[..., :1].expand_as(idx))
    if kk < k:
        pad = k - kk
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], pad)], -1)
        dk = torch.cat([dk, dk.new_full((*dk.shape[:-1], pad), float("inf"))], -1)
        valid = torch.cat([valid, valid.new_zeros(*valid.shape[:-1], pad)], -1)
    return idx, dk, valid


def knn_same_and_other(points: Tensor, k_same: int, k_other: int, group: Tensor, mask: Tensor | None = None
                       ) -> tuple[tuple[Tensor, Tensor, Tensor], tuple[Tensor, Tensor, Tensor]]:
    """``knn(points, points, k_same, group, group, mask)`` and ``knn(..., k_other, ..., other_groups=True)``
    from one distance matrix (the same values as the two calls)."""
    d = square_distance(points.float(), points.float())                        # (B, N, N)
    same = group.unsqueeze(-1) == group.unsqueeze(1)
    if mask is not None:
        bad = ~mask.unsqueeze(1)
        d_same, d_other = d.masked_fill(~same | bad, float("inf")), d.masked_fill_(same | bad, float("inf"))
    else:
        d_same, d_other = d.masked_fill(~same, float("inf")), d.masked_fill_(same, float("inf"))
    return _topk_smallest(d_same, k_same), _topk_smallest(d_other, k_other)


def knn(query: Tensor, points: Tensor, k: int, query_group: Tensor | None = None, group: Tensor | None = None,
        mask: Tensor | None = None, other_groups: bool = False) -> tuple[Tensor, Tensor, Tensor]:
    """``k`` nearest points of each query in its group (a query point of the set finds itself first), or
    with ``other_groups`` the ``k`` nearest points of the other groups.

    query : (B, S, C); points : (B, N, C); groups (B, S) / (B, N) int64; mask (B, N) bool.

    Returns
    -------
    idx : (B, S, k) int64 — by increasing distance; slots without a neighbour repeat slot 0
    dist2 : (B, S, k) float — squared distances (``inf`` for empty slots)
    valid : (B, S, k) bool
    """
    return _topk_smallest(_masked_distance(query, points, query_group, group, mask, other_groups), k)


def interpolate(query: Tensor, points: Tensor, feats: Tensor, k: int = 3, query_group: Tensor | None = None,
                group: Tensor | None = None, mask: Tensor | None = None, eps: float = 1e-8) -> Tensor:
    """Inverse-squared-distance interpolation of ``feats (B, N, F)`` at ``query (B, S, C)`` from its ``k``
    nearest ``points (B, N, C)`` of the same group (PointNet++ feature propagation). A query with no
    neighbour in its group gets zeros. Returns ``(B, S, F)``."""
    idx, _, valid = knn(query, points, k, query_group, group, mask)
    # exact squared distances to the k chosen neighbours (the expanded |a|^2 + |b|^2 - 2ab form used to rank
    # them cancels catastrophically near 0, so a query on a point would not get its own feature back)
    d2 = ((query.unsqueeze(-2) - gather(points, idx)) ** 2).sum(-1)                 # (B, S, k)
    w = torch.where(valid, 1.0 / (d2 + eps), torch.zeros_like(d2))                   # (B, S, k)
    w = w / w.sum(-1, keepdim=True).clamp_min(eps)
    return (gather(feats, idx) * w.unsqueeze(-1).to(feats.dtype)).sum(-2)            # (B, S, F)
