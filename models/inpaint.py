"""Inpainting with the garment DiT (paper §6): raw sewing pattern -> garment, and progressive editing.

Both are one sampler, :meth:`models.diffusion.Diffusion.sample` with ``known`` / ``known_mask``: after
every DDIM update the known entries are replaced by ``q_sample(known, ε, t_prev)`` (the known values
re-noised to the level of the next step, RePaint-style replacement) and, after the last step, by the
known values themselves, so they are exact in the result. This module builds what is known:

* **pattern -> garment** (:func:`pattern_known`): each pattern panel's ``D`` (its 2D size) and ``Z₀``
  (the VAE latent of its silhouette alone, geometry channels zeroed — the input the VAE's geometry
  masking, p = 0.25 in training, taught it to decode to 3D: :func:`silhouette_latents`) are known; ``B``
  (the 3D box) is generated. The slots past the pattern's panels are known to be the empty token, so the
  garment has exactly the pattern's panels, in its order (slot ``i`` = panel ``i``).
* **editing** (:func:`panel_known`): whole tokens of the kept panels are known; every other slot (the
  panels to change and the empty ones, so panels may be added or removed) is generated under the new
  condition. Which panels to keep: the user's list, or the paper's rule (:func:`similar_panels`): draw a
  fresh garment for the new prompt, match its panels to the old ones on ``D ⊕ B`` (Hungarian), keep the
  old panels whose match is within ``tol`` metres.

Our addition, measured side by side (``benchmarks/bench_pattern.py``): the generic DiT placing B by
replacement alone is weak on our small corpus (its B error is worse than a label-based rigid placement), so
:class:`KnownDiTLoss` fine-tunes a copy to denoise the unknown part given the known part *clean* (pattern
masks and editing masks, caption conditions); :func:`repaint_sample` with ``renoise=False`` samples it.
:func:`repaint_sample` with ``resample > 1`` is RePaint's resampling for the generic DiT.

Tokens are normalised (``stats``) as everywhere in the DiT; raw tokens are ``D (2) ⊕ B = (o (3), s (3)) ⊕
Z (64)`` (:data:`models.dit.TOKEN_LAYOUT`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from models.diffusion import TokenBatch

from models.dit import GEOMETRY_DIM, TOKEN_DIM, TokenStats

__all__ = ["silhouette_latents", "garmage_latents", "raw_tokens", "pattern_known", "panel_known",
           "geometry_distance", "match_panels", "similar_panels", "repaint_sample", "KnownDiTLoss", "KnownTokenBatch", "KNOWN_PATTERN_CHANNELS"]

#: The channels known for a pattern panel: D (0:2) and Z (8:72); B (2:8) is generated.
KNOWN_PATTERN_CHANNELS = np.r_[np.arange(0, 2), np.arange(GEOMETRY_DIM, TOKEN_DIM)]


@torch.no_grad()
def silhouette_latents(vae, alpha: np.ndarray | Tensor, batch: int = 128) -> Tensor:
    """Z₀ of silhouettes alone: (P, R, R) alpha in [0, 1] -> (P, 64) float32 posterior means of the VAE
    encoder given ``(0, 0, 0, alpha)`` (the geometry-masked input of training, :func:`models.vae.mask_geometry`)."""
    a = torch.as_tensor(np.asarray(alpha, np.float32) if not isinstance(alpha, Tensor) else alpha).float()
    if a.ndim != 3:
        raise ValueError(f"silhouette_latents: alpha must be (P, R, R), got {tuple(a.shape)}")
    R = int(vae.config.resolution)
    if a.shape[1:] != (R, R):
        raise ValueError(f"silhouette_latents: alpha is {tuple(a.shape[1:])}, the VAE takes {R}x{R}")
    dev = next(vae.parameters()).device
    x = torch.cat([torch.zeros(len(a), 3, R, R), a[:, None]], 1)                       # (P, 4, R, R)
    return torch.cat([vae.latents(x[k:k + batch].to(dev)).float().cpu() for k in range(0, len(x), batch)]) \
        if len(x) else torch.zeros(0, int(vae.config.latent_dim))


@torch.no_grad()
def garmage_latents(vae, images: np.ndarray, batch: int = 128) -> Tensor:
    """Z of full geometry images, as the ``encode`` stage: (P, R, R, 4) -> (P, 64) float32."""
    im = torch.from_numpy(np.ascontiguousarray(np.asarray(images, np.float32).transpose(0, 3, 1, 2)))
    dev = next(vae.parameters()).device
    return torch.cat([vae.latents(im[k:k + batch].to(dev)).float().cpu() for k in range(0, len(im), batch)]) \
        if len(im) else torch.zeros(0, int(vae.config.latent_dim))


def raw_tokens(dims: np.ndarray, bbox: np.ndarray | None, latents: Tensor | np.ndarray, n_panels: int) -> Tensor:
    """Raw (un-normalised) tokens (n_panels, 72) float64: panel ``i`` in slot ``i``, zeros (the empty token)
    after. dims : (P, 2) m; bbox : (P, 6) m or None (zeros); latents : (P, 64)."""
    z = torch.as_tensor(np.asarray(latents, np.float64))
    P = len(z)
    if P > n_panels:
        raise ValueError(f"the garment has {P} panels, the DiT takes at most {n_panels}")
    raw = torch.zeros(n_panels, TOKEN_DIM, dtype=torch.float64)
    raw[:P, 0:2] = torch.as_tensor(np.asarray(dims, np.float64)).reshape(P, 2)
    if bbox is not None:
        raw[:P, 2:8] = torch.as_tensor(np.asarray(bbox, np.float64)).reshape(P, 6)
    raw[:P, GEOMETRY_DIM:] = z
    return raw


def pattern_known(dims: np.ndarray, latents: Tensor | np.ndarray, stats: TokenStats,
                  n_panels: int = 32) -> tuple[Tensor, Tensor]:
    """What a flat pattern fixes: ``known (N, 72)`` float32 normalised and ``known_mask (N, 72)`` bool.

    Slot ``i < P``: D and Z known (:data:`KNOWN_PATTERN_CHANNELS`), B free (its known value is a
    placeholder, never used). Slots ``>= P``: the whole empty token known.
    """
    raw = raw_tokens(dims, None, latents, n_panels)
    P = int(np.asarray(dims).shape[0])
    mask = torch.zeros(n_panels, TOKEN_DIM, dtype=torch.bool)
    mask[:P, torch.as_tensor(KNOWN_PATTERN_CHANNELS)] = True
    mask[P:] = True
    return stats.normalise(raw).float(), mask


def panel_known(tokens: Tensor, keep: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
    """Editing: ``known = tokens (N, 72)`` normalised and ``known_mask (N, 72)`` True on the kept slots
    (``keep (N,) bool``); every other slot is generated."""
    keep = torch.as_tensor(np.asarray(keep, bool))
    if keep.shape != tokens.shape[:1]:
        raise ValueError(f"panel_known: keep has {tuple(keep.shape)}, tokens {tuple(tokens.shape)}")
    return tokens.float(), keep[:, None].expand(tokens.shape).clone()


def geometry_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, Q) float64 distances between raw ``D ⊕ B`` rows (P, 8) and (Q, 8), metres: ``|ΔD| + |Δo| + |Δs|``."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = lambda s: np.linalg.norm(a[:, None, s] - b[None, :, s], axis=-1)  # noqa: E731
    return d(slice(0, 2)) + d(slice(2, 5)) + d(slice(5, 8))


def match_panels(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hungarian matching of panels ``a (P, 8)`` to ``b (Q, 8)`` on :func:`geometry_distance`: the matched
    row indices, column indices and their distances (min(P, Q) each)."""
    from scipy.optimize import linear_sum_assignment

    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    D = geometry_distance(a, b)
    r, c = linear_sum_assignment(D)
    return r.astype(np.int64), c.astype(np.int64), D[r, c]


def similar_panels(old_geom: np.ndarray, new_geom: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """The paper's keep rule: (P,) bool, True for the old panels (``old_geom (P, 8)`` raw D ⊕ B) whose
    Hungarian match among a fresh sample's panels (``new_geom (Q, 8)``) lies within ``tol`` metres."""
    keep = np.zeros(len(old_geom), bool)
    r, _, d = match_panels(old_geom, new_geom)
    keep[r[d <= tol]] = True
    return keep


@torch.no_grad()
def repaint_sample(diffusion, model, known: Tensor, known_mask: Tensor, n: int = 1, *, cond: Tensor | None = None,
                   cond_mask: Tensor | None = None, steps: int = 50, resample: int = 1, guidance: float = 1.0,
                   generator: torch.Generator | None = None, clip: float | None = None,
                   renoise: bool = True) -> Tensor:
    """Inpainting by DDIM with RePaint resampling (Lugmayr et al. 2022), (n, N, 72) normalised tokens.

    Each of the ``steps`` DDIM updates ``t -> t'`` is done ``resample`` times: update, replace the known
    entries by ``q_sample(known, ε, t')``, and (but the last time) diffuse the whole state back to ``t``
    (``x_t = sqrt(ᾱ_t / ᾱ_t') x_t' + sqrt(1 - ᾱ_t / ᾱ_t') ε``), so the generated part is re-denoised
    against known parts it has already seen. ``resample = 1`` is exactly :meth:`Diffusion.sample`'s
    replacement. After the last step the known entries are exactly ``known``.
    known : (N, 72) or (n, N, 72); known_mask : bool broadcastable to it.
    renoise : False = the known entries are given clean at every step (for a model fine-tuned that way,
        :class:`KnownDiTLoss`), not re-noised.
    """
    from models.diffusion import guided_eps

    dev = next(model.parameters()).device
    N, C = known.shape[-2:]
    shape = (n, N, C)
    known = known.to(dev, torch.float32).expand(shape)
    km = known_mask.to(dev, torch.bool).expand(shape)
    if cond is not None:
        cond = cond.to(dev).expand(n, *cond.shape[1:])
        cond_mask = None if cond_mask is None else cond_mask.to(dev).expand(n, *cond_mask.shape[1:])
    sched = diffusion._scheduler("ddim", steps, clip)
    ac = diffusion.alphas_cumprod.to(dev)
    ts = [int(t) for t in sched.timesteps]

    def randn() -> Tensor:
        return torch.randn(shape, generator=generator, device="cpu").to(dev)

    def at(t: int) -> Tensor:
        return torch.full((n,), t, device=dev, dtype=torch.long)

    def known_at(t: int) -> Tensor:
        return diffusion.q_sample(known, randn(), at(t)) if renoise and t >= 0 else known

    x = torch.where(km, known_at(ts[0]), randn())
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else -1
        for r in range(max(1, int(resample))):
            pred = guided_eps(model, x, at(t), cond, cond_mask, guidance).float()
            x_prev = sched.step(pred, t, x, eta=0.0).prev_sample
            x_prev = torch.where(km, known_at(t_prev), x_prev)
            if r + 1 < resample and t_prev >= 0:
                a = (ac[t] / ac[t_prev]).to(x.dtype)
                x = a.sqrt() * x_prev + (1 - a).sqrt() * randn()
            else:
                x = x_prev
    return x.float()


@dataclass
class KnownTokenBatch(TokenBatch):
    """A :class:`models.diffusion.TokenBatch` (``tokens`` = x0 with full-geometry Z, ``mask`` = real slots,
    ``cond`` (B, V, L, C) caption variants or None, ``cond_mask`` (B, V, L)) plus ``sil`` (B, N, 72): the same
    tokens with the silhouette Z₀, and ``known_mask`` (B, N, 72) bool: :func:`pattern_known`'s mask."""

    sil: Tensor | None = None
    known_mask: Tensor | None = None


class KnownDiTLoss:
    """``loss_fn(model, batch)`` fine-tuning the DiT to denoise the unknown part given the known part *clean*
    — our addition (the paper re-noises the known values and uses the generic DiT, :func:`pattern_known`).

    Per garment one of two tasks: with probability ``edit_prob`` *editing* (a random subset of the real
    panels, each with probability ~U(0.2, 0.8), whole tokens known; the other panels and the empty slots
    free, so the count of new panels is learned), else *pattern* (D and Z of every real panel and the empty
    slots known, B free; the known Z is the silhouette Z₀ with probability ``sil_prob``). x_t is noised as
    usual, then the known entries are set to their clean values; the loss is the x0 MSE over the unknown
    entries. With ``batch.cond`` a random caption variant per garment conditions it, dropped with
    ``cond_drop`` (classifier-free guidance). Random draws use the global torch RNG (seeded by the loop).
    batch : :class:`KnownTokenBatch`. Returns ``{"loss"}``.
    """

    def __init__(self, cfg=None, sil_prob: float = 0.5, edit_prob: float = 0.0):
        from models.diffusion import Diffusion, DiffusionConfig

        self.diffusion = Diffusion(cfg or DiffusionConfig())
        if self.diffusion.cfg.prediction != "sample":
            raise ValueError("KnownDiTLoss: the DiT must predict x0 (DiffusionConfig.prediction='sample')")
        self.sil_prob, self.edit_prob = float(sil_prob), float(edit_prob)

    def __call__(self, model, batch) -> dict[str, Tensor]:
        x0, km, real = batch.tokens, batch.known_mask, batch.mask
        B, dev = x0.shape[0], x0.device
        use = (torch.rand(B) < self.sil_prob).to(dev)[:, None, None]
        edit = (torch.rand(B) < self.edit_prob).to(dev)                             # (B,)
        x0 = torch.where(use & ~edit[:, None, None], batch.sil, x0)                  # (B, N, 72)
        frac = 0.2 + 0.6 * torch.rand(B, 1).to(dev)
        kept = (torch.rand(real.shape).to(dev) < frac) & real                        # (B, N)
        km = torch.where(edit[:, None, None], kept[..., None].expand_as(km), km)
        t = torch.randint(0, self.diffusion.cfg.train_steps, (B,)).to(dev)
        xt = torch.where(km, x0, self.diffusion.q_sample(x0, torch.randn_like(x0), t))
        cond = cm = drop = None
        if batch.cond is not None:
            v = torch.randint(0, batch.cond.shape[1], (B,)).to(dev)
            cond = batch.cond[torch.arange(B, device=dev), v]                          # (B, L, C)
            cm = None if batch.cond_mask is None else batch.cond_mask[torch.arange(B, device=dev), v]
            drop = (torch.rand(B) < self.diffusion.cfg.cond_drop).to(dev)
        pred = model(xt, t, cond, cm, drop)                                          # (B, N, 72)
        err = (pred.float() - x0.float()).pow(2) * (~km)
        return {"loss": err.sum() / (~km).sum().clamp_min(1)}
