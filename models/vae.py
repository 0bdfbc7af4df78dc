"""Garmage VAE: one panel's ``(4, R, R)`` geometry image <-> a 64-d latent (``8 x 8 x 1``), paper §4.2.1.

Reads top to bottom like facebookresearch/DiT ``models.py``: the batch type, helpers, the ResNet /
attention / resampling blocks, encoder, decoder, the posterior, the model with its ``initialize_weights()``,
the size registry, then the training loss (geometry masking, MSE + KL) and the quality metrics.

The architecture is diffusers' ``AutoencoderKL`` (``DownEncoderBlock2D`` / ``UpDecoderBlock2D``, GroupNorm,
a mid block resnet-attention-resnet, ``quant_conv`` / ``post_quant_conv``, decoder blocks with
``layers_per_block + 1`` resnets, ``pad (0,1,0,1)`` + stride-2 conv downsampling, nearest x2 + conv
upsampling). With ``patch_size=1`` and the ``"paper"`` size it has exactly the parameters of the release's
``AutoencoderKL(block_out_channels=[16,32,32,64,64,128], layers_per_block=2, norm_num_groups=8,
latent_channels=1)`` at 256² (or its first 4 blocks at 64²). The ``"cpu"`` size is the faster default: a
space-to-depth stem and a pixel-shuffle head (``patch_size``), so no layer runs at full resolution, with one
resnet per encoder block — see :data:`VAE_SIZES`.

Loss (:class:`VAELoss`, decided here): the release takes a plain MSE over all 4 channels and all pixels,
so the decoder also spends capacity on drawing ``xyz = 0`` outside the panel and is pulled towards 0 at the
outline (a step from ~±1 to 0), which blurs the geometry exactly where seams are. We take alpha MSE over
all pixels (the silhouette is learned everywhere) plus xyz MSE over the target's occupied pixels only,
weighted by the target alpha and normalised by its area (each panel's geometry counts the same whatever
its size); :func:`postprocess` writes ``xyz = 0`` where the decoded ``alpha < 0.5``, so the output keeps
the convention. ``VAELossConfig(geometry="all")`` is the release's loss. KL weight 1e-6 and the geometry
masking (p = 0.25 per sample, xyz zeroed in the encoder input only, the target stays whole) follow the paper.

Image convention (the rasterizer's): channels 0..2 = xyz normalised to ``[-1, 1]`` by the piece's bbox
half-extents, channel 3 = alpha in ``[0, 1]`` (0/1, or fractional coverage on the outline); empty pixels are
``(0, 0, 0, 0)``. A pixel is *inside* when ``alpha >= 0.5`` — the core's one owner of that threshold,
:data:`garmage.garmage_image.INSIDE` / :func:`garmage.garmage_image.inside`. The decoded alpha is soft
(``alpha_activation="sigmoid"`` is nowhere exactly 0), so every metric here thresholds at ``INSIDE``:
``alpha > 0`` would keep the full ``R x R`` square. Points and the Chamfer distance come from the pure core
(:func:`garmage.decode.image_points`, :func:`garmage.metrics.chamfer_distance`), shipped with this module in
the MLflow pyfunc's ``code_paths``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from garmage.decode import image_points
from garmage.garmage_image import INSIDE, inside
from garmage.metrics import chamfer_distance

__all__ = [
    "PanelBatch", "VAEConfig", "GarmageVAE", "DiagonalGaussian", "VAEOutput", "VAE_SIZES", "vae_config",
    "VAELossConfig", "VAELoss", "mask_geometry", "mirror_panels", "mask_iou", "geometry_rmse_mm",
    "evaluate_reconstruction", "INSIDE",
]
ALPHA_ACTIVATIONS = ("none", "sigmoid")


#################################################################################
#                                   Batch                                        #
#################################################################################

@dataclass
class PanelBatch:
    """A batch of single-panel Garmage images.

    images : (B, 4, R, R) float32 — xyz in [-1, 1] (channels 0..2) and alpha (channel 3).
    half_extents : (B, 3) float32 or None — the bbox half-extents ``s`` in metres (for metrics in mm).
    valid : (B,) bool or None — rows that are real panels (False = padding, ignored by the loss).
    """

    images: Tensor
    half_extents: Tensor | None = None
    valid: Tensor | None = None

    def __len__(self) -> int:
        return int(self.images.shape[0]) if self.valid is None else int(self.valid.sum())

    def to(self, device: torch.device | str = "cpu", memory_format: torch.memory_format | None = None) -> "PanelBatch":
        img = self.images.to(device)
        if memory_format is not None:
            img = img.contiguous(memory_format=memory_format)
        return PanelBatch(
            img,
            None if self.half_extents is None else self.half_extents.to(device),
            None if self.valid is None else self.valid.to(device),
        )

    @staticmethod
    def from_numpy(images: np.ndarray, half_extents: np.ndarray | None = None) -> "PanelBatch":
        """From ``(B, R, R, 4)`` (the rasterizer's layout) or ``(B, 4, R, R)`` float arrays."""
        x = torch.as_tensor(np.asarray(images, dtype=np.float32))
        if x.ndim != 4:
            raise ValueError(f"PanelBatch: expected a 4-d image array, got shape {tuple(x.shape)}")
        if x.shape[1] != 4 and x.shape[-1] == 4:
            x = x.permute(0, 3, 1, 2)
        s = None if half_extents is None else torch.as_tensor(np.asarray(half_extents, dtype=np.float32))
        return PanelBatch(x.contiguous(), s)


#################################################################################
#                                   Helpers                                      #
#################################################################################

def _norm(channels: int, groups: int) -> nn.GroupNorm:
    return nn.GroupNorm(num_groups=min(groups, channels), num_channels=channels, eps=1e-6, affine=True)


#################################################################################
#                       ResNet, attention and resampling blocks                  #
#################################################################################

class ResnetBlock(nn.Module):
    """diffusers ``ResnetBlock2D`` without time embedding: norm-SiLU-conv twice + (1x1) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, groups: int, dropout: float = 0.0):
        super().__init__()
        self.norm1 = _norm(in_channels, groups)
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.norm2 = _norm(out_channels, groups)
        self.dropout = nn.Dropout(dropout)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.conv_shortcut = nn.Conv2d(in_channels, out_channels, 1) if in_channels != out_channels else None

    def forward(self, x: Tensor) -> Tensor:
        h = self.conv1(F.silu(self.norm1(x)))                          # (B, Co, H, W)
        h = self.conv2(self.dropout(F.silu(self.norm2(h))))            # (B, Co, H, W)
        if self.conv_shortcut is not None:
            x = self.conv_shortcut(x)                                   # (B, Co, H, W)
        return x + h


class AttnBlock(nn.Module):
    """diffusers ``Attention`` as used in the VAE mid block: GroupNorm, single-head self-attention, residual."""

    def __init__(self, channels: int, groups: int):
        super().__init__()
        self.group_norm = _norm(channels, groups)
        self.to_q = nn.Linear(channels, channels)
        self.to_k = nn.Linear(channels, channels)
        self.to_v = nn.Linear(channels, channels)
        self.to_out = nn.ModuleList([nn.Linear(channels, channels), nn.Dropout(0.0)])  # diffusers' layout

    def forward(self, x: Tensor) -> Tensor:
        B, C, H, W = x.shape
        h = self.group_norm(x).flatten(2).transpose(1, 2)              # (B, HW, C)
        q, k, v = self.to_q(h), self.to_k(h), self.to_v(h)              # (B, HW, C) each
        h = F.scaled_dot_product_attention(q[:, None], k[:, None], v[:, None])[:, 0]  # (B, HW, C)
        h = self.to_out[0](h).transpose(1, 2).reshape(B, C, H, W)         # (B, C, H, W)
        return x + h


class Downsample(nn.Module):
    """diffusers ``Downsample2D(padding=0)``: pad right/bottom by 1, 3x3 conv stride 2."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, stride=2, padding=0)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.pad(x, (0, 1, 0, 1)))                        # (B, C, H/2, W/2)


class Upsample(nn.Module):
    """diffusers ``Upsample2D(use_conv=True)``: nearest x2, 3x3 conv."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))  # (B, C, 2H, 2W)


class DownBlock(nn.Module):
    """diffusers ``DownEncoderBlock2D``: ``layers`` resnets, then an optional downsample."""

    def __init__(self, in_channels: int, out_channels: int, layers: int, groups: int, downsample: bool,
                 dropout: float = 0.0):
        super().__init__()
        self.resnets = nn.ModuleList(
            ResnetBlock(in_channels if i == 0 else out_channels, out_channels, groups, dropout) for i in range(layers)
        )
        self.downsamplers = nn.ModuleList([Downsample(out_channels)] if downsample else [])

    def forward(self, x: Tensor) -> Tensor:
        for r in self.resnets:
            x = r(x)
        for d in self.downsamplers:
            x = d(x)
        return x


class UpBlock(nn.Module):
    """diffusers ``UpDecoderBlock2D``: ``layers`` resnets, then an optional upsample."""

    def __init__(self, in_channels: int, out_channels: int, layers: int, groups: int, upsample: bool,
                 dropout: float = 0.0):
        super().__init__()
        self.resnets = nn.ModuleList(
            ResnetBlock(in_channels if i == 0 else out_channels, out_channels, groups, dropout) for i in range(layers)
        )
        self.upsamplers = nn.ModuleList([Upsample(out_channels)] if upsample else [])

    def forward(self, x: Tensor) -> Tensor:
        for r in self.resnets:
            x = r(x)
        for u in self.upsamplers:
            x = u(x)
        return x


class MidBlock(nn.Module):
    """diffusers ``UNetMidBlock2D`` (one layer): resnet, optional attention, resnet."""

    def __init__(self, channels: int, groups: int, attention: bool, dropout: float = 0.0):
        super().__init__()
        self.attentions = nn.ModuleList([AttnBlock(channels, groups)] if attention else [])
        self.resnets = nn.ModuleList([ResnetBlock(channels, channels, groups, dropout),
                                      ResnetBlock(channels, channels, groups, dropout)])

    def forward(self, x: Tensor) -> Tensor:
        x = self.resnets[0](x)
        for attn in self.attentions:
            x = attn(x)
        return self.resnets[1](x)


#################################################################################
#                               Encoder and decoder                              #
#################################################################################

@dataclass(frozen=True)
class VAEConfig:
    """Constructor arguments of :class:`GarmageVAE` (saved beside the weights).

    resolution : R, the side of the geometry image.
    in_channels : 4 (xyz + alpha); the decoder outputs the same channels.
    block_out_channels : channels of each encoder block (the decoder mirrors them).
    layers_per_block : resnets per encoder block; decoder blocks get ``decoder_layers_per_block``
        (``None`` = ``layers_per_block + 1``, as diffusers).
    norm_groups : GroupNorm groups (clamped to the channel count).
    latent_channels, latent_size : the latent is ``(latent_channels, latent_size, latent_size)``;
        ``latent_dim = latent_channels * latent_size ** 2`` (64 in the paper).
    mid_attention : self-attention in the encoder's and decoder's mid block.
    patch_size : 1 = a 3x3 ``conv_in`` / ``conv_out`` at full resolution (diffusers); p > 1 = space-to-depth
        by p at the input and pixel-shuffle by p at the output, so the first block runs at ``R / p``.
    dropout : dropout inside the resnets.
    alpha_activation : ``"none"`` — the decoder's 4th channel is alpha itself (the release); ``"sigmoid"`` —
        it is a logit and :meth:`GarmageVAE.decode` returns ``sigmoid(logit)``, trained with a binary
        cross-entropy against the coverage alpha (sharper outlines for the same budget, see :class:`VAELoss`).

    ``resolution == latent_size * patch_size * 2 ** (len(block_out_channels) - 1)`` must hold.
    """

    resolution: int = 256
    in_channels: int = 4
    block_out_channels: tuple[int, ...] = (16, 32, 32, 64, 64, 128)
    layers_per_block: int = 2
    decoder_layers_per_block: int | None = None
    norm_groups: int = 8
    latent_channels: int = 1
    latent_size: int = 8
    mid_attention: bool = True
    patch_size: int = 1
    dropout: float = 0.0
    alpha_activation: str = "none"

    def __post_init__(self) -> None:
        if self.alpha_activation not in ALPHA_ACTIVATIONS:
            raise ValueError(f"VAEConfig.alpha_activation must be one of {ALPHA_ACTIVATIONS}, "
                             f"got {self.alpha_activation!r}")
        object.__setattr__(self, "block_out_channels", tuple(int(c) for c in self.block_out_channels))
        n = len(self.block_out_channels)
        if n < 1 or self.layers_per_block < 1 or self.patch_size < 1:
            raise ValueError("VAEConfig: need at least one block, one layer per block and patch_size >= 1")
        if self.decoder_layers_per_block is not None and self.decoder_layers_per_block < 1:
            raise ValueError("VAEConfig: decoder_layers_per_block must be >= 1")
        want = self.latent_size * self.patch_size * 2 ** (n - 1)
        if self.resolution != want:
            raise ValueError(
                f"VAEConfig: resolution {self.resolution} != latent_size {self.latent_size} x patch_size "
                f"{self.patch_size} x 2^{n - 1} blocks = {want}; use vae_config(size, resolution)")

    @property
    def latent_dim(self) -> int:
        return self.latent_channels * self.latent_size ** 2

    @property
    def decoder_layers(self) -> int:
        return self.layers_per_block + 1 if self.decoder_layers_per_block is None else self.decoder_layers_per_block

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["block_out_channels"] = list(self.block_out_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "VAEConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"VAEConfig: unknown keys {sorted(unknown)}")
        return cls(**d)


class Encoder(nn.Module):
    def __init__(self, cfg: VAEConfig):
        super().__init__()
        ch, g, p = cfg.block_out_channels, cfg.norm_groups, cfg.patch_size
        self.patch_size = p
        self.conv_in = nn.Conv2d(cfg.in_channels * p * p, ch[0], 3, padding=1)
        self.down_blocks = nn.ModuleList(
            DownBlock(ch[max(i - 1, 0)], ch[i], cfg.layers_per_block, g, downsample=i < len(ch) - 1,
                      dropout=cfg.dropout)
            for i in range(len(ch))
        )
        self.mid_block = MidBlock(ch[-1], g, cfg.mid_attention, cfg.dropout)
        self.conv_norm_out = _norm(ch[-1], g)
        self.conv_out = nn.Conv2d(ch[-1], 2 * cfg.latent_channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        if self.patch_size > 1:
            x = F.pixel_unshuffle(x, self.patch_size)                  # (B, 4p², R/p, R/p)
        h = self.conv_in(x)                                             # (B, C0, R/p, R/p)
        for blk in self.down_blocks:
            h = blk(h)                                                  # (B, Ci, ., .)
        h = self.mid_block(h)                                           # (B, C-1, L, L)
        return self.conv_out(F.silu(self.conv_norm_out(h)))            # (B, 2c, L, L)


class Decoder(nn.Module):
    def __init__(self, cfg: VAEConfig):
        super().__init__()
        ch, g, p = tuple(reversed(cfg.block_out_channels)), cfg.norm_groups, cfg.patch_size
        self.patch_size = p
        self.conv_in = nn.Conv2d(cfg.latent_channels, ch[0], 3, padding=1)
        self.mid_block = MidBlock(ch[0], g, cfg.mid_attention, cfg.dropout)
        self.up_blocks = nn.ModuleList(
            UpBlock(ch[max(i - 1, 0)], ch[i], cfg.decoder_layers, g, upsample=i < len(ch) - 1, dropout=cfg.dropout)
            for i in range(len(ch))
        )
        self.conv_norm_out = _norm(ch[-1], g)
        self.conv_out = nn.Conv2d(ch[-1], cfg.in_channels * p * p, 3, padding=1)

    def forward(self, z: Tensor) -> Tensor:
        h = self.mid_block(self.conv_in(z))                             # (B, C-1, L, L)
        for blk in self.up_blocks:
            h = blk(h)                                                  # (B, Ci, ., .)
        h = self.conv_out(F.silu(self.conv_norm_out(h)))               # (B, 4p², R/p, R/p)
        if self.patch_size > 1:
            h = F.pixel_shuffle(h, self.patch_size)                    # (B, 4, R, R)
        return h


#################################################################################
#                                 Posterior and model                            #
#################################################################################

class DiagonalGaussian:
    """diffusers ``DiagonalGaussianDistribution``: ``params`` = mean ⊕ logvar along channels."""

    def __init__(self, params: Tensor):
        self.mean, logvar = params.float().chunk(2, dim=1)             # (B, c, L, L) each
        self.logvar = logvar.clamp(-30.0, 20.0)
        self.std = torch.exp(0.5 * self.logvar)

    def sample(self, generator: torch.Generator | None = None) -> Tensor:
        eps = torch.randn(self.mean.shape, generator=generator, device=self.mean.device, dtype=self.mean.dtype)
        return self.mean + self.std * eps

    def mode(self) -> Tensor:
        return self.mean

    def kl(self) -> Tensor:
        """KL(q || N(0, I)) per sample, summed over latent elements: (B,)."""
        return 0.5 * (self.mean.pow(2) + self.logvar.exp() - 1.0 - self.logvar).sum(dim=(1, 2, 3))


@dataclass
class VAEOutput:
    recon: Tensor              # (B, 4, R, R) decoded image (alpha activated when the config says so)
    posterior: DiagonalGaussian
    z: Tensor                  # (B, c, L, L) the latent that was decoded
    raw: Tensor | None = None  # (B, 4, R, R) the decoder's output before the alpha activation (None: no activation)


class GarmageVAE(nn.Module):
    """UNet-style KL autoencoder for one panel's geometry image: ``(B, 4, R, R) -> (B, 64) -> (B, 4, R, R)``."""

    def __init__(self, cfg: VAEConfig = VAEConfig()):
        super().__init__()
        self.config = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        self.quant_conv = nn.Conv2d(2 * cfg.latent_channels, 2 * cfg.latent_channels, 1)
        self.post_quant_conv = nn.Conv2d(cfg.latent_channels, cfg.latent_channels, 1)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """PyTorch's default conv/linear init (as diffusers), GroupNorm affine = (1, 0); the attention output
        projection is zeroed so a fresh attention block is the identity (DiT's adaLN-Zero idea)."""
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                m.reset_parameters()
            elif isinstance(m, nn.GroupNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for m in self.modules():
            if isinstance(m, AttnBlock):
                nn.init.zeros_(m.to_out[0].weight)
                nn.init.zeros_(m.to_out[0].bias)

    # -- encode / decode ------------------------------------------------------------------------------
    def encode(self, x: Tensor) -> DiagonalGaussian:
        """x : (B, 4, R, R) -> posterior over (B, c, L, L)."""
        return DiagonalGaussian(self.quant_conv(self.encoder(x)))      # (B, 2c, L, L)

    def decode_raw(self, z: Tensor) -> Tensor:
        """z : (B, latent_dim) or (B, c, L, L) -> the decoder's output (B, 4, R, R), alpha not activated."""
        c, L = self.config.latent_channels, self.config.latent_size
        if z.ndim == 2:
            z = z.reshape(z.shape[0], c, L, L)                         # (B, c, L, L)
        return self.decoder(self.post_quant_conv(z))                    # (B, 4, R, R)

    def activate(self, raw: Tensor) -> Tensor:
        """Decoder output -> image: xyz as is, alpha = ``sigmoid(logit)`` when ``alpha_activation="sigmoid"``."""
        if self.config.alpha_activation == "sigmoid":
            return torch.cat([raw[:, :3], torch.sigmoid(raw[:, 3:])], dim=1)
        return raw

    def decode(self, z: Tensor) -> Tensor:
        """z : (B, latent_dim) or (B, c, L, L) -> reconstruction (B, 4, R, R) (not post-processed)."""
        return self.activate(self.decode_raw(z))

    def forward(self, x: Tensor, sample: bool = True, generator: torch.Generator | None = None) -> VAEOutput:
        post = self.encode(x)
        z = post.sample(generator) if sample else post.mode()          # (B, c, L, L)
        raw = self.decode_raw(z)
        return VAEOutput(self.activate(raw), post, z, raw if self.config.alpha_activation != "none" else None)

    @torch.no_grad()
    def latents(self, x: Tensor) -> Tensor:
        """Deterministic latent tokens Z (posterior mean): (B, 4, R, R) -> (B, latent_dim)."""
        return self.encode(x).mode().flatten(1)                         # (B, 64)

    @torch.no_grad()
    def reconstruct(self, x: Tensor, silhouette_only: bool = False) -> Tensor:
        """Encode the mean, decode, post-process: alpha clamped to [0, 1], xyz clamped to [-1, 1] and zeroed
        where alpha < 0.5 (the Garmage convention for empty pixels). (B, 4, R, R) -> (B, 4, R, R)."""
        if silhouette_only:
            x = torch.cat([torch.zeros_like(x[:, :3]), x[:, 3:]], dim=1)
        return postprocess(self.decode(self.encode(x).mode()))


def postprocess(recon: Tensor) -> Tensor:
    """Raw decoder output -> a valid Garmage image (alpha in [0, 1], xyz in [-1, 1], xyz = 0 outside)."""
    recon = recon.float()
    alpha = recon[:, 3:].clamp(0.0, 1.0)                               # (B, 1, R, R)
    xyz = recon[:, :3].clamp(-1.0, 1.0) * inside(alpha, INSIDE)        # (B, 3, R, R)
    return torch.cat([xyz, alpha], dim=1)


#################################################################################
#                                   Size registry                                #
#################################################################################

# Per size: channels of the blocks *as at 256²*; vae_config() keeps the first n blocks so that the latent is
# latent_size² at any resolution (paper: 6 blocks at 256², 4 at 64²). "patch" is the space-to-depth factor.
VAE_SIZES: dict[str, dict[str, Any]] = {
    # The authors' release (diffusers AutoencoderKL): full-resolution conv_in, 2 resnets per encoder
    # block, 3 per decoder block, mid attention.
    "paper": dict(block_out_channels=(16, 32, 32, 64, 64, 128), layers_per_block=2, norm_groups=8,
                  mid_attention=True, patch_size=1),
    # CPU default: space-to-depth by 4 at 256² (2 at 64²) so nothing runs at full resolution, one resnet
    # per encoder block, two per decoder block, no attention (the 8x8 bottleneck gains nothing measurable
    # from it on these images, and it costs a GroupNorm + 4 linears); alpha as a logit trained with BCE
    # (at 600 steps on the default corpus: val mask IoU 0.967 vs 0.948 with the release's linear alpha).
    "cpu": dict(block_out_channels=(16, 32, 64, 128), layers_per_block=1, decoder_layers_per_block=2,
                norm_groups=8, mid_attention=False, patch_size=None, alpha_activation="sigmoid"),
    # Smallest: for tests.
    "tiny": dict(block_out_channels=(16, 32, 32, 32), layers_per_block=1, decoder_layers_per_block=1,
                 norm_groups=8, mid_attention=False, patch_size=None, alpha_activation="sigmoid"),
}


def vae_config(size: str = "cpu", resolution: int = 256, **overrides: Any) -> VAEConfig:
    """The :class:`VAEConfig` of a named size at a resolution (a power-of-two multiple of the latent size).

    The number of blocks is chosen so that the latent is ``latent_size²``: with patch p, ``R / (p * L)`` must
    be ``2 ** (n - 1)``; the first ``n`` channels of the size are kept. A size with ``patch_size=None`` uses
    ``p = 4`` at R >= 256, ``p = 2`` at R >= 32 and 1 below. ``overrides`` replace any field.
    """
    if size not in VAE_SIZES:
        raise ValueError(f"vae_config: unknown size {size!r}; known: {', '.join(VAE_SIZES)}")
    spec = dict(VAE_SIZES[size])
    spec.update(overrides)
    L = int(spec.get("latent_size", 8))
    p = spec.get("patch_size")
    if p is None:
        p = 4 if resolution >= 256 else 2 if resolution >= 32 else 1
    ratio = resolution / (L * p)
    n = int(round(math.log2(ratio))) + 1 if ratio >= 1 else 0
    if ratio < 1 or 2 ** (n - 1) != ratio:
        raise ValueError(f"vae_config: resolution {resolution} is not latent_size {L} x patch {p} x a power of 2")
    ch = tuple(spec["block_out_channels"])
    if n > len(ch):
        ch = ch + (ch[-1],) * (n - len(ch))
    spec.update(block_out_channels=ch[:n], patch_size=p, resolution=resolution)
    return VAEConfig(**spec)


#################################################################################
#                                      Loss                                      #
#################################################################################

@dataclass(frozen=True)
class VAELossConfig:
    """Training objective.

    mask_prob : per sample, the probability that the encoder sees the silhouette only (xyz zeroed, alpha
        kept); the target stays the full image (paper: 0.25).
    kl_weight : weight of the KL term, ``KL`` summed over latent elements and averaged over the batch (1e-6).
    geometry : ``"inside"`` — xyz MSE over the target's occupied pixels only (weighted by the target alpha)
        plus an alpha term over all pixels (MSE, or for a model with ``alpha_activation="sigmoid"`` the
        Bernoulli KL of the predicted to the coverage alpha: BCE minus the target's entropy); ``"all"`` — the release's plain MSE over all 4 channels and pixels.
    alpha_weight, xyz_weight : weights of the alpha and xyz terms (``"inside"`` only).
    sample_posterior : decode a posterior sample (True, the release) or the mean.
    mirror_prob : per sample, the probability of training on its mirror image instead — the image's columns
        reversed and the x channel negated, which is the same panel of the garment mirrored through the
        body's sagittal plane (x -> -x; a left sleeve becomes a right one), so still a valid Garmage.
        0 = off (the paper has no augmentation).
    """

    mask_prob: float = 0.25
    kl_weight: float = 1e-6
    geometry: str = "inside"
    alpha_weight: float = 1.0
    xyz_weight: float = 1.0
    sample_posterior: bool = True
    mirror_prob: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.mask_prob <= 1.0:
            raise ValueError(f"VAELossConfig.mask_prob must be in [0, 1], got {self.mask_prob}")
        if not 0.0 <= self.mirror_prob <= 1.0:
            raise ValueError(f"VAELossConfig.mirror_prob must be in [0, 1], got {self.mirror_prob}")
        if self.geometry not in ("inside", "all"):
            raise ValueError(f"VAELossConfig.geometry must be 'inside' or 'all', got {self.geometry!r}")


def mirror_panels(images: Tensor, prob: float, generator: torch.Generator | None = None) -> Tensor:
    """With probability ``prob`` per sample, the panel mirrored through the sagittal plane: columns reversed
    and the x channel negated (images : (B, 4, R, R); a new tensor, same memory format)."""
    if prob <= 0:
        return images
    flip = torch.rand(images.shape[0], generator=generator, device=images.device) < prob  # (B,)
    sign = torch.tensor([-1.0, 1.0, 1.0, 1.0], device=images.device, dtype=images.dtype).view(1, 4, 1, 1)
    mirrored = images.flip(-1) * sign                                   # (B, 4, R, R)
    out = torch.where(flip.view(-1, 1, 1, 1), mirrored, images)
    if images.is_contiguous(memory_format=torch.channels_last):
        out = out.contiguous(memory_format=torch.channels_last)
    return out


def mask_geometry(images: Tensor, prob: float, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """Zero the xyz channels of each sample with probability ``prob`` (alpha kept).

    images : (B, 4, R, R). Returns the masked images (a new tensor) and the (B,) bool mask of the samples
    whose geometry was dropped.
    """
    drop = torch.rand(images.shape[0], generator=generator, device=images.device) < prob  # (B,)
    keep = (~drop).to(images.dtype).view(-1, 1, 1, 1)
    out = torch.cat([images[:, :3] * keep, images[:, 3:]], dim=1)       # (B, 4, R, R)
    if images.is_contiguous(memory_format=torch.channels_last):
        out = out.contiguous(memory_format=torch.channels_last)
    return out, drop


class VAELoss:
    """``loss_fn(model, batch) -> {"loss", "mse", "kl", "alpha_mse", "xyz_mse", "masked_frac"}`` for the
    shared training loop. Random draws (geometry mask, posterior sample) use the global torch RNG, which the
    loop seeds and checkpoints."""

    def __init__(self, cfg: VAELossConfig = VAELossConfig()):
        self.cfg = cfg

    def __call__(self, model: GarmageVAE, batch: PanelBatch) -> dict[str, Tensor]:
        cfg, x = self.cfg, batch.images                                 # (B, 4, R, R)
        x = mirror_panels(x, cfg.mirror_prob)
        x_in, dropped = mask_geometry(x, cfg.mask_prob)
        out = model(x_in, sample=cfg.sample_posterior)
        rec = out.recon.float()                                         # (B, 4, R, R)
        x = x.float()
        w = torch.ones(x.shape[0], device=x.device) if batch.valid is None else batch.valid.float()  # (B,)
        nv = w.sum().clamp_min(1.0)
        err = (rec - x).pow(2)                                          # (B, 4, R, R)
        alpha_mse = err[:, 3].mean(dim=(1, 2))                          # (B,)
        if out.raw is not None:                                         # alpha is a logit: raw[:, 3]
            # binary cross-entropy against the coverage alpha minus the target's own entropy: the KL between
            # Bernoulli(target) and Bernoulli(prediction) per pixel, 0 at a perfect outline.
            t = x[:, 3].clamp(0.0, 1.0)
            bce = F.binary_cross_entropy_with_logits(out.raw[:, 3].float(), t, reduction="none")
            ent = -(torch.xlogy(t, t) + torch.xlogy(1.0 - t, 1.0 - t))
            alpha_term = (bce - ent).mean(dim=(1, 2))                   # (B,)
        else:
            alpha_term = alpha_mse
        occ = x[:, 3:]                                                  # (B, 1, R, R) target alpha as weight
        xyz_in = (err[:, :3] * occ).sum(dim=(1, 2, 3)) / (3 * occ.sum(dim=(1, 2, 3))).clamp_min(1.0)  # (B,)
        mse_all = err.mean(dim=(1, 2, 3))                               # (B,)
        if cfg.geometry == "all":
            rec_loss = mse_all
        else:
            rec_loss = cfg.alpha_weight * alpha_term + cfg.xyz_weight * xyz_in
        kl = out.posterior.kl()                                         # (B,)
        red = lambda v: (v * w).sum() / nv                              # noqa: E731
        loss = red(rec_loss) + cfg.kl_weight * red(kl)
        return {
            "loss": loss, "mse": red(mse_all).detach(), "kl": red(kl).detach(),
            "alpha_mse": red(alpha_mse).detach(), "alpha_loss": red(alpha_term).detach(),
            "xyz_mse": red(xyz_in).detach(),
            "masked_frac": dropped.float().mean(),
        }


#################################################################################
#                                     Metrics                                    #
#################################################################################

def _np(a: Tensor | np.ndarray) -> np.ndarray:
    return a.detach().float().cpu().numpy() if isinstance(a, Tensor) else np.asarray(a, dtype=np.float32)


def _chw(a: np.ndarray) -> np.ndarray:
    """(B, R, R, 4) or (B, 4, R, R) -> (B, 4, R, R)."""
    return a if a.shape[1] == 4 else np.moveaxis(a, -1, 1)


def mask_iou(pred: Tensor | np.ndarray, target: Tensor | np.ndarray, threshold: float = INSIDE) -> np.ndarray:
    """Per-panel IoU of the :func:`~garmage.garmage_image.inside` masks at ``threshold``.

    pred, target : (B, 4, R, R) or (B, R, R, 4) images. Returns (B,) float64; 1.0 where both are empty.
    """
    p, t = inside(_chw(_np(pred))[:, 3], threshold), inside(_chw(_np(target))[:, 3], threshold)
    inter = (p & t).sum(axis=(1, 2)).astype(np.float64)
    union = (p | t).sum(axis=(1, 2)).astype(np.float64)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def geometry_rmse_mm(pred: Tensor | np.ndarray, target: Tensor | np.ndarray, half_extents: Tensor | np.ndarray,
                     threshold: float = INSIDE) -> np.ndarray:
    """Per-panel RMSE of the 3D positions in millimetres over the target's inside pixels.

    The xyz channels are denormalised by the per-panel half-extents (``(x - o) / s`` -> ``x - o``; the centre
    cancels in a difference). pred, target : (B, 4, R, R) or (B, R, R, 4); half_extents : (B, 3) metres.
    Returns (B,) float64 (NaN for an empty target).
    """
    p, t = _chw(_np(pred)), _chw(_np(target))
    s = _np(half_extents).reshape(-1, 3, 1, 1)
    m = inside(t[:, 3], threshold)                                      # (B, R, R)
    d2 = (((p[:, :3] - t[:, :3]) * s) ** 2).sum(axis=1)                # (B, R, R) m²
    n = m.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt((d2 * m).sum(axis=(1, 2)) / n) * 1000.0


def _points(image: np.ndarray, half_extent: np.ndarray, threshold: float) -> np.ndarray:
    """(4, R, R) image -> its (n, 3) inside points in metres relative to the bbox centre (the core's
    :func:`garmage.decode.image_points` on the channel-last view)."""
    return image_points(np.moveaxis(image, 0, -1), np.r_[0.0, 0.0, 0.0, half_extent], threshold=threshold)


@torch.no_grad()
def evaluate_reconstruction(model: GarmageVAE, images: Tensor | np.ndarray, half_extents: Tensor | np.ndarray,
                            source_points: Sequence[np.ndarray] | None = None, batch_size: int = 64,
                            threshold: float = INSIDE) -> dict[str, float]:
    """Reconstruction quality of a VAE (posterior mean), from the full input and from the silhouette only.

    images : (N, 4, R, R) or (N, R, R, 4) float32; half_extents : (N, 3) metres; source_points : N arrays
    (n_i, 3) in metres relative to the bbox centre (default: the target image's own inside pixels);
    threshold : the inside threshold of every mask and point set here (:data:`INSIDE`: the decoded alpha is
    soft, so ``0`` would keep every pixel). Returns means over panels of

    * ``iou`` — :func:`mask_iou` of the post-processed output;
    * ``rmse_mm`` — :func:`geometry_rmse_mm` of the decoded xyz (clamped to [-1, 1], *not* zeroed by the
      predicted mask) over the target's inside pixels: geometry error separate from silhouette error;
    * ``chamfer_mm`` — :func:`chamfer_distance` between the points of the post-processed output (its own
      mask) and the source points: silhouette and geometry together;
    * ``mse`` — plain 4-channel MSE of the post-processed output against the target;

    and the same keys prefixed ``sil_`` for silhouette-only input (xyz zeroed before encoding).
    """
    was_training = model.training
    model.eval()
    x = torch.as_tensor(_chw(_np(images)))
    s = _np(half_extents)
    dev = next(model.parameters()).device
    tgt = x.numpy()
    srcs = (list(source_points) if source_points is not None
            else [_points(tgt[i], s[i], threshold) for i in range(len(tgt))])   # once for both inputs
    out: dict[str, float] = {}
    for prefix, sil in (("", False), ("sil_", True)):
        raws = []
        for i in range(0, len(x), batch_size):
            xb = x[i:i + batch_size].to(dev)
            if sil:
                xb = torch.cat([torch.zeros_like(xb[:, :3]), xb[:, 3:]], dim=1)
            raws.append(model.decode(model.encode(xb).mode()).float().cpu())
        raw = torch.cat(raws)
        rec = postprocess(raw).numpy()
        geo = raw.clamp(-1.0, 1.0).numpy()
        ch = [chamfer_distance(_points(rec[i], s[i], threshold), srcs[i]) * 1000.0 for i in range(len(tgt))]
        out[prefix + "iou"] = float(np.mean(mask_iou(rec, tgt, threshold)))
        out[prefix + "rmse_mm"] = float(np.nanmean(geometry_rmse_mm(geo, tgt, s, threshold)))
        out[prefix + "chamfer_mm"] = float(np.mean(ch))
        out[prefix + "mse"] = float(((rec - tgt) ** 2).mean())
    model.train(was_training)
    return out
