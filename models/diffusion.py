"""The noise process of GarmageNet's generator (paper §4.2.2–4.2.3): training loss, guided sampling, inpainting.

Like DiT's ``diffusion/`` this module knows nothing of the network: the model is any callable
``model(x_t (B, N, 72), t (B,), cond, cond_mask, drop) -> x̂0 or ε̂ (B, N, 72)`` (:class:`models.dit.GarmentDiT`).
The schedules are diffusers': :class:`diffusers.DDPMScheduler` (1000 steps, linear betas 1e-4…0.02 —
the release; x0- or ε-prediction) for training and for ancestral sampling, :class:`diffusers.DDIMScheduler`
(η = 0, "trailing" spacing so the first step starts at t = 999) for fast deterministic sampling at K steps.

* :class:`TokenBatch` — the typed batch: tokens, panel mask, condition tokens and their mask.
* :class:`DiTLoss` — ``loss_fn(model, batch)`` for :func:`models.train.train`: the release's loss
  ``latent MSE + 7 · (D, B) MSE`` of the prediction (x0 by default, ε as the release: see
  :class:`DiffusionConfig`) over all ``N`` slots (padding included: the model learns
  the empty token), with condition dropout (10 %) for classifier-free guidance. Returns
  ``{"loss", "latent", "geometry", "cond_dropped"}``.
* :meth:`Diffusion.sample` — K-step DDIM (or DDPM) with a classifier-free guidance scale, deterministic for
  a ``torch.Generator``; ``known`` / ``known_mask`` inpaint: the known values are re-noised to the current
  step's noise level after every update (raw sewing pattern -> garment: D and Z known, B generated; editing:
  kept panels known) and are exact in the result.
* :func:`pad_tokens`, :func:`token_batches` — training data from the ``encode`` stage's ``tokens.npz``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from models.dit import GEOMETRY_DIM, TokenStats

__all__ = ["TokenBatch", "DiffusionConfig", "Diffusion", "DiTLoss", "guided_eps", "pad_tokens", "token_batches", "token_range",
           "SAMPLERS"]

SAMPLERS = ("ddim", "ddpm")
PREDICTIONS = ("epsilon", "sample")
WEIGHTINGS = ("uniform", "min_snr", "truncated_snr")
Model = Callable[..., Tensor]


#################################################################################
#                                    Batch                                       #
#################################################################################

@dataclass
class TokenBatch:
    """A batch of garments as padded panel-token sets.

    tokens : (B, N, 72) float32 — normalised tokens, padding slots hold the empty token (:func:`pad_tokens`).
    mask : (B, N) bool — real panels (the loss runs over all slots; kept for metrics and inpainting).
    cond : (B, L, C) float32 or None — condition tokens (e.g. text token embeddings).
    cond_mask : (B, L) bool or None — real condition tokens (None = all real).
    """

    tokens: Tensor
    mask: Tensor
    cond: Tensor | None = None
    cond_mask: Tensor | None = None

    def __len__(self) -> int:
        return int(self.tokens.shape[0])


#################################################################################
#                                Noise process                                   #
#################################################################################

@dataclass(frozen=True)
class DiffusionConfig:
    """The DDPM of the release: ``train_steps`` 1000, linear betas ``beta_start`` … ``beta_end``, ε-prediction.

    geometry_weight : weight of the (D, B) noise MSE against the latent MSE (release: 7).
    cond_drop : probability per sample of training with the null condition (classifier-free guidance;
        the release has none; 0.1 is the usual choice).
    loss_weighting : per-timestep weight of the MSE, as a weight on the ε-equivalent error (x0 error² =
        ε error² / SNR): ``"uniform"`` (the release: the plain MSE of the prediction), ``"min_snr"``
        (Hang et al. 2023, Min-SNR-γ: ε-equivalent weight ``min(SNR, γ)``, i.e. x0 MSE · ``min(SNR, γ)``
        or ε MSE · ``min(SNR, γ) / SNR``) or ``"truncated_snr"`` (Salimans & Ho 2022: ε-equivalent weight
        ``max(SNR, 1)``, capped at γ: x0 MSE · ``min(max(SNR, 1), γ)``). Weights are normalised to mean 1
        over the timesteps so the lr means the same. snr_gamma : γ.
    prediction : what the network predicts: ``"sample"`` (x0, diffusers' ``prediction_type="sample"``;
        our default) or ``"epsilon"`` (the noise; the paper and the release); the loss compares the
        prediction to that target. Why x0 by default: with ε the sampler's x0 estimate at t ≈ 999 is
        ``(x_t − 0.99 ε̂) / 0.006``, so an ε̂ short of the identity by a little (a net trained for minutes)
        puts it at ~±100 and the deterministic path never recovers; measured on the two-cluster set of
        ``tests/test_dit.py`` (tiny size, 200-300 steps): ε samples ~12 (no clip: ~450) from either
        prototype set, x0 samples 0.5-3 from their own and 2-8 from the other.
    """

    train_steps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    beta_schedule: str = "linear"
    geometry_weight: float = 7.0
    cond_drop: float = 0.1
    prediction: str = "sample"
    loss_weighting: str = "uniform"
    snr_gamma: float = 5.0

    def __post_init__(self) -> None:
        if self.loss_weighting not in WEIGHTINGS:
            raise ValueError(f"DiffusionConfig.loss_weighting: {self.loss_weighting!r} is not one of {', '.join(WEIGHTINGS)}")
        if not self.snr_gamma > 0:
            raise ValueError(f"DiffusionConfig.snr_gamma must be > 0, got {self.snr_gamma}")
        if not 0.0 <= self.cond_drop <= 1.0:
            raise ValueError(f"DiffusionConfig.cond_drop must be in [0, 1], got {self.cond_drop}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"DiffusionConfig.prediction: {self.prediction!r} is not one of {', '.join(PREDICTIONS)}")
        if self.train_steps < 2:
            raise ValueError("DiffusionConfig.train_steps must be >= 2")


def loss_weights(alphas_cumprod: Tensor, cfg: DiffusionConfig) -> Tensor:
    """(T,) float32 weights of the prediction's MSE per timestep (:class:`DiffusionConfig` ``loss_weighting``),
    mean 1 over the timesteps; all ones for ``"uniform"``."""
    a = alphas_cumprod.double()
    snr = a / (1 - a)
    if cfg.loss_weighting == "uniform":
        return torch.ones_like(a, dtype=torch.float32)
    eps_w = (torch.clamp(snr, max=cfg.snr_gamma) if cfg.loss_weighting == "min_snr"
             else torch.clamp(torch.clamp(snr, min=1.0), max=cfg.snr_gamma))          # weight on the ε error
    w = eps_w if cfg.prediction == "sample" else eps_w / snr                            # x0 err = ε err / SNR
    return (w / w.mean()).float()


def guided_eps(model: Model, x: Tensor, t: Tensor, cond: Tensor | None, cond_mask: Tensor | None,
               scale: float) -> Tensor:
    """Classifier-free guidance ``ε_u + scale · (ε_c − ε_u)``.

    scale 1 is one conditional call (bit-identical to ``model(x, t, cond, cond_mask)``), scale 0 one
    unconditional call; otherwise both branches run as one batch of 2B. x : (B, N, 72); t : (B,).
    """
    B = x.shape[0]
    no_drop = torch.zeros(B, dtype=torch.bool, device=x.device)
    if cond is None or scale == 1.0:
        return model(x, t, cond, cond_mask, None if cond is None else no_drop)
    if scale == 0.0:
        return model(x, t, cond, cond_mask, ~no_drop)
    cm = None if cond_mask is None else torch.cat([cond_mask, cond_mask])
    eps = model(torch.cat([x, x]), torch.cat([t, t]), torch.cat([cond, cond]), cm,
                torch.cat([no_drop, ~no_drop]))                                        # (2B, N, 72)
    e_c, e_u = eps[:B], eps[B:]
    return e_u + scale * (e_c - e_u)


class Diffusion:
    """Training noise and sampling for any ε-prediction callable; see the module docstring."""

    def __init__(self, cfg: DiffusionConfig = DiffusionConfig()):
        from diffusers import DDPMScheduler

        self.cfg = cfg
        self.kw = dict(num_train_timesteps=cfg.train_steps, beta_start=cfg.beta_start, beta_end=cfg.beta_end,
                       beta_schedule=cfg.beta_schedule, prediction_type=cfg.prediction, clip_sample=False)
        self.train_scheduler = DDPMScheduler(**self.kw)
        self.alphas_cumprod = self.train_scheduler.alphas_cumprod.float()              # (T,)
        self.loss_weights = loss_weights(self.alphas_cumprod, cfg)                     # (T,)

    # -- training -----------------------------------------------------------------------------------
    def q_sample(self, x0: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        """``x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε``; x0, noise : (B, ...); t : (B,) long."""
        a = self.alphas_cumprod.to(x0.device)[t].to(x0.dtype)                          # (B,)
        a = a.reshape(-1, *([1] * (x0.ndim - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def loss(self, model: Model, batch: TokenBatch, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """The release's loss (see :class:`DiTLoss`); random draws from ``generator`` (None = global RNG)."""
        x0 = batch.tokens                                                              # (B, N, 72)
        B, dev = x0.shape[0], x0.device
        t = torch.randint(0, self.cfg.train_steps, (B,), generator=generator, device="cpu").to(dev)  # (B,)
        noise = torch.randn(x0.shape, generator=generator, device="cpu", dtype=torch.float32).to(dev, x0.dtype)
        drop = (torch.rand(B, generator=generator, device="cpu") < self.cfg.cond_drop).to(dev)        # (B,)
        xt = self.q_sample(x0, noise, t)                                               # (B, N, 72)
        pred = model(xt, t, batch.cond, batch.cond_mask, drop)                         # (B, N, 72)
        target = noise if self.cfg.prediction == "epsilon" else x0
        err = (pred.float() - target.float()).pow(2)                                   # (B, N, 72)
        if self.cfg.loss_weighting != "uniform":
            err = err * self.loss_weights.to(dev)[t].reshape(B, 1, 1)
        latent = err[..., GEOMETRY_DIM:].mean()
        geometry = err[..., :GEOMETRY_DIM].mean()
        return {"loss": latent + self.cfg.geometry_weight * geometry, "latent": latent.detach(),
                "geometry": geometry.detach(), "cond_dropped": drop.float().mean()}

    # -- sampling -----------------------------------------------------------------------------------
    def _scheduler(self, sampler: str, steps: int, clip: float | None = None):
        from diffusers import DDIMScheduler, DDPMScheduler

        kw = dict(self.kw, timestep_spacing="trailing")
        if clip is not None:
            if not clip > 0:
                raise ValueError(f"Diffusion.sample: clip must be > 0 or None, got {clip}")
            kw.update(clip_sample=True, clip_sample_range=float(clip))
        if sampler == "ddim":
            s = DDIMScheduler(**kw, set_alpha_to_one=True)
        elif sampler == "ddpm":
            s = DDPMScheduler(**kw)
        else:
            raise ValueError(f"Diffusion.sample: sampler {sampler!r} is not one of {', '.join(SAMPLERS)}")
        if not 1 <= steps <= self.cfg.train_steps:
            raise ValueError(f"Diffusion.sample: steps must be in [1, {self.cfg.train_steps}], got {steps}")
        s.set_timesteps(steps)
        return s

    @torch.no_grad()
    def sample(self, model: Model, n: int, *, cond: Tensor | None = None, cond_mask: Tensor | None = None,
               steps: int = 50, guidance: float = 1.0, sampler: str = "ddim",
               generator: torch.Generator | None = None, n_panels: int = 32, token_dim: int = 72,
               known: Tensor | None = None, known_mask: Tensor | None = None, eta: float = 0.0,
               clip: float | None = None, device: torch.device | str | None = None) -> Tensor:
        """Draw ``n`` garments: (n, n_panels, token_dim) float32 normalised tokens (padding ≈ empty token).

        cond : (n, L, C) or (1, L, C) (broadcast) or None; cond_mask : (n or 1, L) bool or None.
        steps : K denoising steps; guidance : classifier-free guidance scale (1 = plain conditional).
        sampler : ``"ddim"`` (η = ``eta``, 0 = deterministic given the initial noise) or ``"ddpm"``.
        generator : a CPU ``torch.Generator``: every draw comes from it, so the same seed gives the same
            bytes (on the same device and thread count).
        known : (n, N, 72) normalised values to keep; known_mask : bool broadcastable to ``known``
            (e.g. (n, N, 1) whole panels, (1, 1, 72) channels). Known entries are re-noised to each
            step's level, and are exactly ``known`` in the result.
        clip : clamp each step's predicted x0 to ``[-clip, clip]`` (diffusers' ``clip_sample``; None = off).
            With ε-prediction the x0 estimate at t ≈ 999 is ``(x_t − 0.99 ε̂) / 0.006``: an undertrained
            net (ε̂ shrunk towards 0) sends it to ~±100 and the deterministic DDIM path never recovers.
            Pass the range of the training tokens (padding included), see :func:`token_range`.
        """
        if device is None:
            p = next(iter(model.parameters()), None) if hasattr(model, "parameters") else None
            device = p.device if p is not None else "cpu"
        if cond is not None and cond.shape[0] == 1 and n > 1:
            cond = cond.expand(n, *cond.shape[1:])
            cond_mask = None if cond_mask is None else cond_mask.expand(n, *cond_mask.shape[1:])
        if cond is not None:
            cond = cond.to(device)
            cond_mask = None if cond_mask is None else cond_mask.to(device)
        shape = (n, n_panels, token_dim)
        sched = self._scheduler(sampler, steps, clip)

        def randn() -> Tensor:
            return torch.randn(shape, generator=generator, device="cpu").to(device)

        if (known is None) != (known_mask is None):
            raise ValueError("Diffusion.sample: known and known_mask go together")
        if known is not None:
            known = known.to(device, torch.float32).expand(shape)
            known_mask = known_mask.to(device, torch.bool).expand(shape)
        x = randn()                                                                    # (n, N, 72) x_T
        ts = [int(t) for t in sched.timesteps]
        if known is not None:
            x = torch.where(known_mask, self.q_sample(known, randn(), torch.full((n,), ts[0], device=device)), x)
        for i, t in enumerate(ts):
            tt = torch.full((n,), t, device=device, dtype=torch.long)
            eps = guided_eps(model, x, tt, cond, cond_mask, guidance).float()         # (n, N, 72)
            if sampler == "ddim":
                x = sched.step(eps, t, x, eta=eta, generator=generator).prev_sample
            else:
                x = sched.step(eps, t, x, generator=generator).prev_sample
            if known is not None:
                t_prev = ts[i + 1] if i + 1 < len(ts) else -1
                if t_prev >= 0:
                    re = self.q_sample(known, randn(), torch.full((n,), t_prev, device=device))
                    x = torch.where(known_mask, re, x)
                else:
                    x = torch.where(known_mask, known, x)
        return x.float()


class DiTLoss:
    """``loss_fn(model, batch) -> {"loss", "latent", "geometry", "cond_dropped"}`` for :func:`models.train.train`.

    ``loss = latent + geometry_weight · geometry`` where ``latent`` / ``geometry`` are the ε-MSE over the
    64 latent / 8 (D, B) values of all slots. Random draws (t, ε, condition dropout) use the global torch
    RNG, which the loop seeds and checkpoints.
    """

    def __init__(self, cfg: DiffusionConfig = DiffusionConfig()):
        self.cfg = cfg
        self.diffusion = Diffusion(cfg)

    def __call__(self, model: Model, batch: TokenBatch) -> dict[str, Tensor]:
        return self.diffusion.loss(model, batch)


#################################################################################
#                        Training data from tokens.npz                           #
#################################################################################

def token_range(tokens: np.ndarray, margin: float = 1.2) -> float:
    """``margin · max |value|`` of padded normalised tokens (G, N, 72): the ``clip`` of :meth:`Diffusion.sample`."""
    return float(margin * np.abs(np.asarray(tokens, np.float32)).max())


def pad_tokens(tokens: np.ndarray, mask: np.ndarray, stats: TokenStats | None) -> np.ndarray:
    """Padding slots set to the empty token: the raw zero token in normalised units (``stats.empty_token()``),
    or normalised zeros when ``stats`` is None. tokens : (G, N, 72) float32; mask : (G, N) bool."""
    empty = np.zeros(tokens.shape[-1], np.float32) if stats is None else stats.empty_token()
    return np.where(np.asarray(mask, bool)[..., None], tokens, empty[None, None]).astype(np.float32)


def token_batches(tokens: np.ndarray, mask: np.ndarray, batch_size: int, *, stats: TokenStats | None = None,
                  cond: np.ndarray | None = None, cond_mask: np.ndarray | None = None, seed: int = 0,
                  drop_last: bool = True) -> Any:
    """Deterministic per-epoch batches of :class:`TokenBatch` for :func:`models.train.train`.

    tokens : (G, N, 72) float32 normalised (``tokens.npz["tokens"]`` of the rows to train on); mask :
    (G, N) bool; stats : the ``stats.json`` statistics (padding becomes their empty token, see
    :func:`pad_tokens`); cond : (G, L, C) float or None, cond_mask : (G, L) bool or None — e.g. the
    cached caption embeddings of each garment. Panels are not shuffled: the model is permutation
    equivariant and the loss covers every slot, so their order changes nothing.
    Returns a :class:`models.train.EpochBatches`.
    """
    from models.train import EpochBatches

    tok = torch.from_numpy(pad_tokens(tokens, mask, stats))
    msk = torch.from_numpy(np.asarray(mask, bool))
    c = None if cond is None else torch.from_numpy(np.asarray(cond, np.float32))
    cm = None if cond_mask is None else torch.from_numpy(np.asarray(cond_mask, bool))
    if c is not None and len(c) != len(tok):
        raise ValueError(f"token_batches: {len(c)} conditions for {len(tok)} garments")
    bs = min(batch_size, len(tok))

    def make(idx: np.ndarray) -> TokenBatch:
        i = torch.from_numpy(idx)
        return TokenBatch(tok[i], msk[i], None if c is None else c[i], None if cm is None else cm[i])

    return EpochBatches(len(tok), bs, make, seed=seed, drop_last=drop_last)
