"""Several conditions in one DiT context: packing, per-condition dropout, the batcher of ``train_dit``.

A multi-condition :class:`models.dit.GarmentDiT` (``DiTConfig.cond_segments``) takes one packed tensor
``cond (B, sum L_k, C_max)`` with mask ``(B, sum L_k)``: segment ``k`` (text tokens, sketch patches, point
groups) at its own token range, zero-padded to the widest condition. An absent condition is all-masked,
which is exactly what :class:`ConditionDropLoss` trains (each condition dropped independently with its own
probability), so any subset — none, one, two or all — can be given at sampling.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from models.dit import segment_slices

__all__ = ["pack_conditions", "ConditionDropLoss", "condition_batches"]


def pack_conditions(segments: Sequence[tuple[str, int, int]], parts: Mapping[str, Any], batch: int
                    ) -> tuple[Tensor, Tensor]:
    """Pack per-condition tokens into the context layout of ``segments``.

    parts : name -> ``tokens (B or 1, L, C)`` or ``(tokens, mask (B or 1, L) bool)``, arrays or tensors; a
    name that is missing (or None) is absent (all-masked). Tokens longer than the segment are cut, shorter
    ones padded (masked); ``C`` must equal the segment's width. Returns cond (B, sum L_k, C_max) float32,
    mask (B, sum L_k) bool.
    """
    sl = segment_slices(segments)
    L = sl[-1][2] if sl else 0
    C = max((w for *_, w in sl), default=0)
    cond = torch.zeros(batch, L, C)
    mask = torch.zeros(batch, L, dtype=torch.bool)
    names = {n for n, *_ in sl}
    extra = set(k for k, v in parts.items() if v is not None) - names
    if extra:
        raise ValueError(f"pack_conditions: conditions {sorted(extra)} are not among this model's "
                         f"{sorted(names) or '(none)'}")
    for name, a, b, w in sl:
        v = parts.get(name)
        if v is None:
            continue
        tok, m = v if isinstance(v, tuple) else (v, None)
        tok = torch.as_tensor(np.asarray(tok, np.float32) if not isinstance(tok, Tensor) else tok).float()
        if tok.ndim != 3 or tok.shape[-1] != w:
            raise ValueError(f"pack_conditions: {name} tokens {tuple(tok.shape)} need width {w}")
        m = (torch.ones(tok.shape[:2], dtype=torch.bool) if m is None
             else torch.as_tensor(np.asarray(m) if not isinstance(m, Tensor) else m).bool())
        n = min(tok.shape[1], b - a)
        cond[:, a:a + n, :w] = tok[:, :n].expand(batch, n, w)
        mask[:, a:a + n] = m[:, :n].expand(batch, n)
    return cond, mask


class ConditionDropLoss:
    """Wrap a DiT ``loss_fn(model, TokenBatch)``: before it, each condition segment of every sample is
    masked with its own probability (``drop[name]``), independently (the wrapped loss still drops *all*
    of them with its ``cond_drop``: the unconditional branch of guidance). Draws come from the global torch
    RNG, which the training loop seeds and checkpoints. Adds ``kept_<name>`` (the share of samples that
    kept it) to the loss dict."""

    def __init__(self, loss_fn, segments: Sequence[tuple[str, int, int]], drop: Mapping[str, float]):
        self.loss_fn, self.slices = loss_fn, segment_slices(segments)
        self.drop = {n: float(drop.get(n, 0.0)) for n, *_ in self.slices}

    def __call__(self, model, batch) -> dict[str, Tensor]:
        import dataclasses

        B = len(batch)
        mask = batch.cond_mask.clone()
        kept: dict[str, Tensor] = {}
        for name, a, b, _ in self.slices:
            keep = torch.rand(B) >= self.drop[name]                                   # (B,)
            mask[:, a:b] &= keep.to(mask.device)[:, None]
            kept[f"kept_{name}"] = keep.float().mean()
        out = dict(self.loss_fn(model, dataclasses.replace(batch, cond_mask=mask)))
        out.update(kept)
        return out


def condition_batches(tokens: np.ndarray, mask: np.ndarray, batch_size: int, segments, sources: Mapping[str, Any],
                      *, stats=None, seed: int = 0):
    """Deterministic per-epoch :class:`models.diffusion.TokenBatch` batches with packed conditions.

    tokens (S, N, 72), mask (S, N): one row per sample. sources : name -> ``(tokens (S, L, C), mask (S, L))``
    arrays of each sample's condition (float16 is fine: packed as float32 per batch). Returns an
    :class:`models.train.EpochBatches`.
    """
    from models.diffusion import TokenBatch, pad_tokens
    from models.train import EpochBatches

    tok = torch.from_numpy(pad_tokens(tokens, mask, stats))
    msk = torch.from_numpy(np.asarray(mask, bool))
    src = {k: (torch.from_numpy(np.ascontiguousarray(t)), torch.from_numpy(np.asarray(m, bool)))
           for k, (t, m) in sources.items()}
    for k, (t, _) in src.items():
        if len(t) != len(tok):
            raise ValueError(f"condition_batches: {len(t)} {k} conditions for {len(tok)} samples")
    bs = min(batch_size, len(tok))

    def make(idx: np.ndarray) -> TokenBatch:
        i = torch.from_numpy(idx)
        cond, cm = pack_conditions(segments, {k: (t[i].float(), m[i]) for k, (t, m) in src.items()}, len(idx))
        return TokenBatch(tok[i], msk[i], cond, cm)

    return EpochBatches(len(tok), bs, make, seed=seed, drop_last=True)
