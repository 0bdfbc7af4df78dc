"""GarmageNet's generator network: a diffusion transformer over a garment's set of panel tokens (paper §4.2.2).

Reads top to bottom like facebookresearch/DiT ``models.py``: helpers, embedders (timestep, token parts,
condition), the adaLN-Zero block with cross-attention, the final layer, the model with its one
``initialize_weights()``, the size registry, then the padding rule :func:`keep_mask`.

A garment is ``N = 32`` tokens of 72 values, the layout of the ``encode`` stage
(``stages.encode.TOKEN_LAYOUT``)::

    [0:2] D = (h, w) 2D panel size   [2:5] bbox centre   [5:8] bbox half-extents   [8:72] Z, the VAE latent

normalised per channel by the training split's mean/std (``stats.json``). The input embedding is
``PosEmb(D ⊕ B) + MLP(Z) + t_emb`` where "PosEmb" is the release's MLP (Linear-LN-SiLU-Linear), not a
sinusoid; the timestep also drives adaLN-Zero (the release). The panels are a *set*: no index embedding,
so permuting the input panels permutes the output. Conditions (text tokens, sketch patches, ...) enter by
cross-attention after self-attention in every block; a learnt null token is always key 0 of the
cross-attention, so a dropped or empty condition attends to it alone (classifier-free guidance's
unconditional branch) and a fully padded condition never gives a softmax over nothing (NaN).

Padding: a garment has ``n <= N`` panels; the remaining slots hold the *empty token* and the loss runs
over all ``N`` slots (the release), so the model itself decides how many panels a garment has. The empty
token is the *raw* zero token (D = 0, B = 0, Z = 0) expressed in normalised units, ``-mean / std`` (the
release trains on raw zero padding: its tokens are not standardised). :func:`keep_mask` tells generated
panels from empty slots; see :data:`KEEP_RULES` for why its default is the release's latent-variance rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "DiTConfig", "GarmentDiT", "DiTBlock", "DIT_SIZES", "dit_config", "TokenStats", "keep_mask", "KEEP_RULES",
    "latent_var_threshold", "split_tokens", "TOKEN_LAYOUT",
    "TOKEN_DIM", "GEOMETRY_DIM", "LATENT_DIM", "MultiConditionEmbedder", "segment_slices",
]

TOKEN_DIM = 72                 # D (2) ⊕ B (6) ⊕ Z (64)
GEOMETRY_DIM = 8               # D ⊕ B: the first 8 values
LATENT_DIM = TOKEN_DIM - GEOMETRY_DIM


#################################################################################
#                                   Helpers                                      #
#################################################################################

def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """adaLN: ``x * (1 + scale) + shift`` with one (shift, scale) per sample. x : (B, N, H); shift, scale : (B, H)."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    """The release's token-part embedder: Linear-LayerNorm-SiLU-Linear."""
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.LayerNorm(d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_out))


class Attention(nn.Module):
    """Multi-head attention with fused QKV (self) or separate Q / KV projections (cross), via SDPA.

    ``key_mask`` (B, L) bool: True = the key may be attended to.
    """

    def __init__(self, dim: int, heads: int, kv_dim: int | None = None):
        super().__init__()
        if dim % heads:
            raise ValueError(f"Attention: width {dim} is not divisible by {heads} heads")
        self.heads, self.cross = heads, kv_dim is not None
        if self.cross:
            self.q = nn.Linear(dim, dim)
            self.kv = nn.Linear(kv_dim, 2 * dim)
        else:
            self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, ctx: Tensor | None = None, key_mask: Tensor | None = None) -> Tensor:
        B, N, H = x.shape
        h = self.heads
        if self.cross:
            q = self.q(x).reshape(B, N, h, H // h).transpose(1, 2)                    # (B, h, N, H/h)
            k, v = self.kv(ctx).reshape(B, ctx.shape[1], 2, h, H // h).permute(2, 0, 3, 1, 4)  # (B, h, L, H/h)
        else:
            q, k, v = self.qkv(x).reshape(B, N, 3, h, H // h).permute(2, 0, 3, 1, 4)  # (B, h, N, H/h) each
        m = None if key_mask is None else key_mask[:, None, None, :]                  # (B, 1, 1, L)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=m)                       # (B, h, N, H/h)
        return self.proj(o.transpose(1, 2).reshape(B, N, H))                           # (B, N, H)


#################################################################################
#                                   Embedders                                    #
#################################################################################

class TimestepEmbedder(nn.Module):
    """Scalar diffusion timesteps -> vectors: sinusoidal frequencies, then an MLP (DiT)."""

    def __init__(self, hidden: int, freq_dim: int = 256):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    @staticmethod
    def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
        """t : (B,) float (may be fractional) -> (B, dim) ``[cos(t f), sin(t f)]``."""
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
        args = t.float()[:, None] * freqs[None]                                        # (B, dim/2)
        emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)                     # (B, 2*(dim/2))
        return F.pad(emb, (0, dim % 2))                                                 # (B, dim)

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(self.timestep_embedding(t, self.freq_dim))                      # (B, H)


class TokenEmbedder(nn.Module):
    """``PosEmb(D ⊕ B) + MLP(Z)``: one release MLP per token part, summed (no index embedding: a set)."""

    def __init__(self, hidden: int, geometry_dim: int = GEOMETRY_DIM, latent_dim: int = LATENT_DIM):
        super().__init__()
        self.geometry_dim = geometry_dim
        self.pos = _mlp(geometry_dim, hidden, hidden)
        self.latent = _mlp(latent_dim, hidden, hidden)

    def forward(self, x: Tensor) -> Tensor:
        g = self.geometry_dim
        return self.pos(x[..., :g]) + self.latent(x[..., g:])                          # (B, N, H)


class ConditionEmbedder(nn.Module):
    """Condition tokens of any width -> the cross-attention context, with a learnt null token as key 0.

    forward(cond (B, L, C) or None, cond_mask (B, L) bool or None, drop (B,) bool or None) ->
    ``ctx (B, 1 + L, H)``, ``key_mask (B, 1 + L)``. The null token is always attendable; the condition
    tokens are attendable where ``cond_mask`` is True and the sample is not dropped. ``cond=None`` (or
    ``L = 0``, or a width-0 condition) is the unconditional model.
    """

    def __init__(self, cond_dim: int, hidden: int):
        super().__init__()
        self.cond_dim = cond_dim
        self.proj = nn.Sequential(nn.LayerNorm(cond_dim), nn.Linear(cond_dim, hidden)) if cond_dim > 0 else None
        self.null = nn.Parameter(torch.zeros(1, 1, hidden))

    def forward(self, cond: Tensor | None, cond_mask: Tensor | None, drop: Tensor | None,
                batch: int) -> tuple[Tensor, Tensor]:
        null = self.null.expand(batch, 1, -1)                                           # (B, 1, H)
        one = torch.ones(batch, 1, dtype=torch.bool, device=null.device)
        if cond is None or cond.shape[1] == 0 or self.proj is None:
            return null, one
        if cond.shape[-1] != self.cond_dim:
            raise ValueError(f"GarmentDiT: condition width {cond.shape[-1]} != config.cond_dim {self.cond_dim}")
        B, L, _ = cond.shape
        ctx = self.proj(cond.to(null.dtype))                                            # (B, L, H)
        keep = (torch.ones(B, L, dtype=torch.bool, device=ctx.device) if cond_mask is None
                else cond_mask.to(device=ctx.device, dtype=torch.bool))                 # (B, L)
        if drop is not None:
            keep = keep & ~drop.to(device=ctx.device, dtype=torch.bool)[:, None]
        ctx = ctx * keep[..., None].to(ctx.dtype)                                       # masked keys hold zeros
        return torch.cat([null, ctx], dim=1), torch.cat([one, keep], dim=1)             # (B, 1+L, H), (B, 1+L)


def segment_slices(segments) -> list[tuple[str, int, int, int]]:
    """``(name, start, stop, width)`` of each condition segment ``(name, length, width)`` in the packed
    context: segments are concatenated along the token axis, each zero-padded to the widest."""
    out, a = [], 0
    for name, length, width in segments:
        out.append((str(name), a, a + int(length), int(width)))
        a += int(length)
    return out


class MultiConditionEmbedder(nn.Module):
    """Several conditions (text tokens, sketch patches, point groups) -> one cross-attention context.

    The condition tensor is *packed*: ``cond (B, sum L_k, C_max)``, segment ``k`` at tokens
    ``[a_k, b_k)`` and channels ``[0, C_k)`` (see :func:`segment_slices`; :mod:`models.conditions` packs
    it). Each segment has its own ``LayerNorm + Linear(C_k -> hidden)`` and a learnt *type embedding*
    added to all its tokens; the projected segments are concatenated after the learnt null token (key 0).
    ``cond_mask (B, sum L_k)`` says which tokens are real: an absent condition is all-False (it is what
    per-condition dropout trains), so any subset of conditions can be given. Same forward contract as
    :class:`ConditionEmbedder`.
    """

    def __init__(self, segments, cond_dim: int, hidden: int):
        super().__init__()
        self.slices = segment_slices(segments)
        self.cond_dim = cond_dim
        self.proj = nn.ModuleList(nn.Sequential(nn.LayerNorm(w), nn.Linear(w, hidden)) for _, _, _, w in self.slices)
        self.type_embed = nn.Parameter(torch.zeros(len(self.slices), hidden))
        self.null = nn.Parameter(torch.zeros(1, 1, hidden))
        self.length = self.slices[-1][2] if self.slices else 0

    def forward(self, cond: Tensor | None, cond_mask: Tensor | None, drop: Tensor | None,
                batch: int) -> tuple[Tensor, Tensor]:
        null = self.null.expand(batch, 1, -1)                                           # (B, 1, H)
        one = torch.ones(batch, 1, dtype=torch.bool, device=null.device)
        if cond is None or cond.shape[1] == 0:
            return null, one
        if cond.shape[1] != self.length or cond.shape[-1] != self.cond_dim:
            raise ValueError(f"GarmentDiT: packed condition {tuple(cond.shape[1:])} != segments "
                             f"({self.length}, {self.cond_dim}) of config.cond_segments")
        B = cond.shape[0]
        parts = [p(cond[:, a:b, :w].to(null.dtype)) + self.type_embed[k]                  # (B, L_k, H)
                 for k, ((_, a, b, w), p) in enumerate(zip(self.slices, self.proj))]
        ctx = torch.cat(parts, dim=1)                                                   # (B, L, H)
        keep = (torch.ones(B, ctx.shape[1], dtype=torch.bool, device=ctx.device) if cond_mask is None
                else cond_mask.to(device=ctx.device, dtype=torch.bool))                 # (B, L)
        if drop is not None:
            keep = keep & ~drop.to(device=ctx.device, dtype=torch.bool)[:, None]
        ctx = ctx * keep[..., None].to(ctx.dtype)
        return torch.cat([null, ctx], dim=1), torch.cat([one, keep], dim=1)             # (B, 1+L, H), (B, 1+L)


#################################################################################
#                              adaLN-Zero DiT block                              #
#################################################################################

class DiTBlock(nn.Module):
    """Self-attention, cross-attention to the condition, MLP; adaLN-Zero on the timestep embedding.

    Self-attention and MLP are modulated and gated by ``c`` (DiT). The cross-attention is ungated
    (the release; its output projection is zero-initialised so that a fresh block is the identity) or,
    with ``gated_cross=True``, modulated and gated by ``c`` like the others (the release fork's NaN fix).
    """

    def __init__(self, hidden: int, heads: int, mlp_ratio: float = 4.0, cross: bool = True,
                 gated_cross: bool = False):
        super().__init__()
        self.cross, self.gated_cross = cross, gated_cross and cross
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(hidden, heads)
        if cross:
            self.norm_x = nn.LayerNorm(hidden, elementwise_affine=not self.gated_cross, eps=1e-6)
            self.cross_attn = Attention(hidden, heads, kv_dim=hidden)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        h_mlp = int(hidden * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(hidden, h_mlp), nn.GELU(approximate="tanh"), nn.Linear(h_mlp, hidden))
        self.n_mod = 9 if self.gated_cross else 6
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, self.n_mod * hidden))

    def forward(self, x: Tensor, c: Tensor, ctx: Tensor | None = None, key_mask: Tensor | None = None) -> Tensor:
        mods = self.adaLN_modulation(c).chunk(self.n_mod, dim=1)                        # n_mod x (B, H)
        sh_a, sc_a, g_a, sh_m, sc_m, g_m = mods[:6]
        x = x + g_a.unsqueeze(1) * self.attn(modulate(self.norm1(x), sh_a, sc_a))       # (B, N, H)
        if self.cross and ctx is not None:
            if self.gated_cross:
                sh_x, sc_x, g_x = mods[6:]
                x = x + g_x.unsqueeze(1) * self.cross_attn(modulate(self.norm_x(x), sh_x, sc_x), ctx, key_mask)
            else:
                x = x + self.cross_attn(self.norm_x(x), ctx, key_mask)                   # (B, N, H)
        x = x + g_m.unsqueeze(1) * self.mlp(modulate(self.norm2(x), sh_m, sc_m))        # (B, N, H)
        return x


class FinalLayer(nn.Module):
    """adaLN-modulated LayerNorm, then a linear map to the 72 token values."""

    def __init__(self, hidden: int, out_dim: int):
        super().__init__()
        self.norm_final = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(hidden, out_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 2 * hidden))

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=1)                         # (B, H) each
        return self.linear(modulate(self.norm_final(x), shift, scale))                 # (B, N, out)


#################################################################################
#                                  The model                                     #
#################################################################################

@dataclass(frozen=True)
class DiTConfig:
    """Constructor arguments of :class:`GarmentDiT` (saved beside the weights).

    hidden, depth, heads : width, blocks, attention heads (release: 768, 12, 12).
    mlp_ratio : MLP width / ``hidden`` (4).
    cond_dim : width of the condition tokens (384 for MiniLM text, 1024 for the paper's CLIP/DINOv2/PTv3;
        0 = unconditional: the context is the null token alone).
    gated_cross : gate the cross-attention by adaLN like self-attention (the release fork's NaN fix).
    cond_adaln : also add the mean of the attendable context tokens (null token included), through a
        zero-initialised linear, to the adaLN vector (as SD3/Flux add a pooled text vector); the release
        has cross-attention only. Global conditions (category, length) then steer every block directly.
    max_panels : N, the panel slots of a garment (32); informational (the network takes any N).
    token_dim, geometry_dim : 72 values, the first 8 are D ⊕ B.
    time_in_tokens : also add the timestep embedding to every token (the paper's "input = PosEmb(D⊕B) +
        MLP(Z) + timestep"); it always drives adaLN (the release).
    freq_dim : sinusoidal timestep features.
    cond_segments : several conditions at once, ``((name, length, width), ...)`` (e.g. ``(("text", 64, 384),
        ("sketch", 64, 128), ("points", 32, 128))``): the context is packed (:class:`MultiConditionEmbedder`,
        a type embedding per condition); ``cond_dim`` must be the widest. Empty (default) = one condition.
    """

    hidden: int = 768
    depth: int = 12
    heads: int = 12
    mlp_ratio: float = 4.0
    cond_dim: int = 384
    gated_cross: bool = False
    cond_adaln: bool = True
    max_panels: int = 32
    token_dim: int = TOKEN_DIM
    geometry_dim: int = GEOMETRY_DIM
    time_in_tokens: bool = True
    freq_dim: int = 256
    cond_segments: tuple = ()

    def __post_init__(self) -> None:
        segs = tuple((str(n), int(L), int(w)) for n, L, w in self.cond_segments)
        object.__setattr__(self, "cond_segments", segs)
        if segs and (self.cond_dim != max(w for _, _, w in segs) or min(min(L, w) for _, L, w in segs) < 1
                     or len({n for n, _, _ in segs}) != len(segs)):
            raise ValueError("DiTConfig: cond_segments need distinct names, lengths and widths >= 1, and "
                             "cond_dim = the widest segment")
        if self.hidden % self.heads:
            raise ValueError(f"DiTConfig: hidden {self.hidden} is not divisible by heads {self.heads}")
        if self.depth < 1 or self.cond_dim < 0 or not 0 < self.geometry_dim < self.token_dim:
            raise ValueError("DiTConfig: need depth >= 1, cond_dim >= 0 and 0 < geometry_dim < token_dim")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["cond_segments"] = [list(s) for s in self.cond_segments]
        if not self.cond_segments:
            d.pop("cond_segments")          # a one-condition config reads as before (old checkpoints)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DiTConfig":
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"DiTConfig: unknown keys {sorted(unknown)}")
        return cls(**d)


class GarmentDiT(nn.Module):
    """ε-prediction network: noisy tokens ``x_t`` (B, N, 72), timesteps (B,), condition -> ε̂ (B, N, 72)."""

    def __init__(self, config: DiTConfig = DiTConfig()):
        super().__init__()
        self.config = c = config
        self.x_embedder = TokenEmbedder(c.hidden, c.geometry_dim, c.token_dim - c.geometry_dim)
        self.t_embedder = TimestepEmbedder(c.hidden, c.freq_dim)
        self.c_embedder = (MultiConditionEmbedder(c.cond_segments, c.cond_dim, c.hidden) if c.cond_segments
                           else ConditionEmbedder(c.cond_dim, c.hidden))
        self.c_pool = nn.Linear(c.hidden, c.hidden) if c.cond_adaln else None
        self.blocks = nn.ModuleList(DiTBlock(c.hidden, c.heads, c.mlp_ratio, cross=True, gated_cross=c.gated_cross)
                                    for _ in range(c.depth))
        self.final_layer = FinalLayer(c.hidden, c.token_dim)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """All init in one place: Xavier linears, N(0, 0.02) timestep MLP and null token, adaLN-Zero
        (every modulation zeroed), zero cross-attention output, zero output layer."""
        def _basic(m: nn.Module) -> None:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm) and m.elementwise_affine:
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

        self.apply(_basic)
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        nn.init.normal_(self.c_embedder.null, std=0.02)
        if isinstance(self.c_embedder, MultiConditionEmbedder):
            nn.init.normal_(self.c_embedder.type_embed, std=0.02)
        if self.c_pool is not None:                 # zero: a fresh model ignores the pooled condition
            nn.init.zeros_(self.c_pool.weight)
            nn.init.zeros_(self.c_pool.bias)
        for b in self.blocks:
            nn.init.zeros_(b.adaLN_modulation[-1].weight)
            nn.init.zeros_(b.adaLN_modulation[-1].bias)
            if b.cross and not b.gated_cross:       # ungated: a zero output keeps the fresh block the identity
                nn.init.zeros_(b.cross_attn.proj.weight)
                nn.init.zeros_(b.cross_attn.proj.bias)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final_layer.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.linear.weight)
        nn.init.zeros_(self.final_layer.linear.bias)

    def forward(self, x: Tensor, t: Tensor, cond: Tensor | None = None, cond_mask: Tensor | None = None,
                drop: Tensor | None = None) -> Tensor:
        """Predict the noise.

        x : (B, N, 72) float — noisy normalised tokens; t : (B,) or () int/float — timesteps in [0, 1000);
        cond : (B, L, C) float or None — condition tokens; cond_mask : (B, L) bool or None (True = real);
        drop : (B,) bool or None — samples whose condition is replaced by the null token.
        Returns (B, N, 72) float.
        """
        B = x.shape[0]
        t = t.reshape(-1).expand(B) if t.numel() == 1 else t.reshape(B)                 # (B,)
        c = self.t_embedder(t.to(x.device))                                             # (B, H)
        h = self.x_embedder(x)                                                          # (B, N, H)
        if self.config.time_in_tokens:
            h = h + c.unsqueeze(1)                                                      # (B, N, H)
        ctx, key_mask = self.c_embedder(cond, cond_mask, drop, B)                       # (B, 1+L, H), (B, 1+L)
        if self.c_pool is not None:
            w = key_mask.to(ctx.dtype)[..., None]                                       # (B, 1+L, 1)
            c = c + self.c_pool((ctx * w).sum(1) / w.sum(1))                            # (B, H)
        for block in self.blocks:
            h = block(h, c, ctx, key_mask)                                              # (B, N, H)
        return self.final_layer(h, c)                                                   # (B, N, 72)


#################################################################################
#                                 Size registry                                  #
#################################################################################

DIT_SIZES: dict[str, dict[str, Any]] = {
    # The authors' release: width 768, 12 heads, 12 layers, MLP ratio 4 (~ 0.1 B parameters).
    "release": dict(hidden=768, depth=12, heads=12),
    # CPU default (~1.7 M parameters), chosen by measurement (benchmarks/bench_dit.py --quality): trained
    # for the same wall time on a clustered token set, held-out loss 1.25 at width 128 / depth 4 against
    # 2.41 at 192 / 6 and 2.60 at 256 / 6 — in a few-minute CPU budget the optimizer steps matter more than
    # the width (training on 2 idle cores: ~164 samples/s at 192 / 6, ~6 at the release size).
    "cpu": dict(hidden=128, depth=4, heads=4),
    # Smallest: for tests. Wider than the 72 token values, so the net can carry the noisy input through
    # (at width 64 the ε-MSE at t = 999 stayed > 0.3 after 300 steps).
    "tiny": dict(hidden=96, depth=2, heads=4),
}


def dit_config(size: str = "cpu", **overrides: Any) -> DiTConfig:
    """The :class:`DiTConfig` of a named size (see :data:`DIT_SIZES`); ``overrides`` replace any field."""
    if size not in DIT_SIZES:
        raise ValueError(f"dit_config: unknown size {size!r}; known: {', '.join(DIT_SIZES)}")
    return DiTConfig(**{**DIT_SIZES[size], **overrides})


#################################################################################
#                           Token statistics, padding                            #
#################################################################################

@dataclass(frozen=True)
class TokenStats:
    """Per-channel normalisation of the 72 token values (``stats.json`` of the ``encode`` stage).

    mean, std : (72,) float64. ``normalise(raw) = (raw - mean) / std``.
    """

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        m, s = np.asarray(self.mean, np.float64).reshape(-1), np.asarray(self.std, np.float64).reshape(-1)
        if m.shape != s.shape or (s <= 0).any():
            raise ValueError(f"TokenStats: mean {m.shape} and std {s.shape} must match and std must be > 0")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "std", s)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "TokenStats":
        return cls(np.asarray(d["mean"]), np.asarray(d["std"]))

    @classmethod
    def identity(cls, dim: int = TOKEN_DIM) -> "TokenStats":
        return cls(np.zeros(dim), np.ones(dim))

    def _t(self, a: np.ndarray, like: Tensor) -> Tensor:
        return torch.as_tensor(a, dtype=like.dtype, device=like.device)

    def normalise(self, raw: Tensor) -> Tensor:
        """raw (..., 72) -> normalised (..., 72)."""
        return (raw - self._t(self.mean, raw)) / self._t(self.std, raw)

    def denormalise(self, tok: Tensor) -> Tensor:
        """normalised (..., 72) -> raw (..., 72) (metres for D and B, latent units for Z)."""
        return tok * self._t(self.std, tok) + self._t(self.mean, tok)

    def empty_token(self) -> np.ndarray:
        """The normalised empty token: the raw zero token, ``-mean / std`` (72,) float32."""
        return (-self.mean / self.std).astype(np.float32)


#: Layout of the 72 token values (the ``encode`` stage's ``TOKEN_LAYOUT``): name -> (start, stop).
TOKEN_LAYOUT = {"dims": (0, 2), "bbox_center": (2, 5), "bbox_half": (5, 8), "latent": (8, 72)}


def split_tokens(raw: Tensor) -> dict[str, Tensor]:
    """De-normalised tokens (..., 72) -> ``{"dims" (..., 2) m, "bbox_center" (..., 3) m, "bbox_half"
    (..., 3) m, "latent" (..., 64)}``; ``latent`` is what :meth:`models.vae.GarmageVAE.decode` takes."""
    return {k: raw[..., a:b] for k, (a, b) in TOKEN_LAYOUT.items()}


#: Rules of :func:`keep_mask`. ``"latent_var"`` (default, the release's code): a slot is a panel when the
#: variance of its 64 de-normalised latent values exceeds ``latent_var`` (1e-3). ``"geometry"`` (the
#: paper's text): a panel when its bbox volume ``prod(2 s)`` >= ``volume`` (0.075 in the paper's normalised
#: units, so the caller must give it in the units of the raw tokens) and ``||D||² >= dims_sq`` (1e-4).
#: Why the default: our raw tokens are in metres (the paper's thresholds are for its own normalised units,
#: which it does not define: 0.075 m³ would drop every real panel, which is ~0.3 x 0.4 x 0.05 m at most),
#: and a flat panel (a bbox half-extent floored near 0 along its normal) has a tiny volume while its latent
#: is as rich as any other; the latent variance is what the release deploys and does not depend on units.
#: Its threshold does depend on the VAE's latent scale: pass ``latent_var_threshold(raw_train, mask_train)``
#: rather than the release's 1e-3 when the VAE is ours.
KEEP_RULES = ("latent_var", "geometry")


def latent_var_threshold(raw: np.ndarray, mask: np.ndarray, quantile: float = 0.01, factor: float = 0.1) -> float:
    """A ``latent_var`` for :func:`keep_mask` fitted to a VAE's latent scale: ``factor`` x the ``quantile``
    of the latent variance of the real panels (raw (G, N, 72) de-normalised tokens, mask (G, N) bool).
    The release's fixed 1e-3 assumes its VAE's latent scale; this keeps the rule meaningful for any VAE."""
    v = np.asarray(raw, np.float64)[np.asarray(mask, bool)][:, GEOMETRY_DIM:].var(axis=1)
    if len(v) == 0:
        raise ValueError("latent_var_threshold: no real panels in the mask")
    return float(factor * np.quantile(v, quantile))


def keep_mask(tokens: Tensor, stats: TokenStats | None = None, rule: str = "latent_var", latent_var: float = 1e-3,
              volume: float = 0.075, dims_sq: float = 1e-4) -> Tensor:
    """Which generated slots are panels (True) rather than empty padding.

    tokens : (..., 72) float — normalised tokens when ``stats`` is given (de-normalised first), else raw.
    rule : one of :data:`KEEP_RULES`. Returns (...) bool.
    """
    raw = stats.denormalise(tokens) if stats is not None else tokens
    if rule == "latent_var":
        return raw[..., GEOMETRY_DIM:].float().var(dim=-1, unbiased=False) > latent_var
    if rule == "geometry":
        vol = (2.0 * raw[..., 5:8].float().abs()).prod(dim=-1)
        d2 = raw[..., 0:2].float().pow(2).sum(dim=-1)
        return (vol >= volume) & (d2 >= dims_sq)
    raise ValueError(f"keep_mask: rule {rule!r} is not one of {', '.join(KEEP_RULES)}")
