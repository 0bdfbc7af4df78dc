"""Stratified train/val/test splits (used by every ingest source)."""

from __future__ import annotations

import numpy as np


def stratified_split(ids: list[str], categories: list[str], seed: int,
                     fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> dict[str, str]:
    """Map id -> train/val/test, stratified per category and deterministic in (ids, categories, seed).

    Within each category the ids are shuffled by a Generator seeded from (seed, category) and cut by the
    fractions (largest-remainder rounding, so every split of a category with >= 3 garments is non-empty
    when its fraction is positive).
    """
    if len(ids) != len(categories):
        raise ValueError("ids and categories must have the same length")
    f = np.asarray(fractions, np.float64)
    if f.shape != (3,) or (f < 0).any() or f.sum() <= 0:
        raise ValueError(f"fractions must be three non-negative numbers, got {fractions}")
    f = f / f.sum()
    names = ("train", "val", "test")
    out: dict[str, str] = {}
    by: dict[str, list[str]] = {}
    for i, c in zip(ids, categories):
        by.setdefault(c, []).append(i)
    for c in sorted(by):
        members = sorted(by[c])
        key = [int(seed)] + [ord(ch) for ch in c]
        perm = np.random.default_rng(key).permutation(len(members))
        n = len(members)
        raw = f * n
        cnt = np.floor(raw).astype(int)
        for k in np.argsort(-(raw - cnt), kind="stable")[: n - cnt.sum()]:
            cnt[k] += 1
        if n >= 3:
            for k in range(3):
                if f[k] > 0 and cnt[k] == 0:
                    j = int(np.argmax(cnt))
                    cnt[j] -= 1
                    cnt[k] += 1
        bounds = np.cumsum(cnt)
        for rank, j in enumerate(perm):
            out[members[j]] = names[int(np.searchsorted(bounds, rank, side="right"))]
    return out
