"""The ``train_vae`` stage: the masked UNet VAE on Garmage panels (the ``encode`` stage is :mod:`stages.encode`).

``train_vae`` reads the panels of the ``train`` split of a Garmage dataset (``data/garmages/``), trains
:class:`models.vae.GarmageVAE` through the shared loop (:func:`models.train.train`), evaluates it on the
``val`` split (mask IoU, geometry RMSE in mm, Chamfer in mm; full and silhouette-only input) and writes
``checkpoints/vae/``::

    model.pt        weights               config.json   train + model config (beside the weights)
    metrics.json    validation figures    history.json  per-step training losses
    previews/*.png  input vs output panels, full and silhouette-only
    manifest.json

No tracking here: per-step metrics go to the ``on_metrics`` callback the caller passes.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_write_json
from models.train import TrainConfig
from stages.common import StageReport, staged_output, write_manifest


def _vae_train_default() -> TrainConfig:
    return TrainConfig(steps=1600, batch_size=32, lr=2e-3, weight_decay=1e-5, grad_clip=5.0, warmup_steps=100,
                       precision="bf16", seed=0, log_every=10, progress=False, max_seconds=0.0)


@dataclass(frozen=True)
class VAEStageConfig:
    """Train the masked UNet VAE (``checkpoints/vae/``) through the shared loop.

    size : ``cpu`` (fast CPU blocks, the default) or ``paper`` (the authors' AutoencoderKL layout) or ``tiny``.
    mask_prob : probability of zeroing a panel's geometry channels (paper 0.25).
    mirror_prob : probability of training on a panel's sagittal mirror image (augmentation; paper: none).
    kl_weight : weight of the KL term (paper 1e-6).
    val_panels : held-out panels evaluated at the end.
    threads : torch threads (0 = one per core).
    device : ``cpu``, ``cuda`` (``cuda:N``) or ``auto`` (cuda when torch sees a GPU).
    train : the training loop's own :class:`models.train.TrainConfig` (steps, epochs, batch size, AdamW,
        warmup + cosine, precision, EMA, checkpoint/validation intervals, the clock guard ``max_seconds``);
        paper: AdamW 5e-4, batch 256, 200 epochs; release: wd 1e-5, clip 5.
    """

    size: str = "cpu"
    mask_prob: float = 0.25
    mirror_prob: float = 0.0
    kl_weight: float = 1e-6
    val_panels: int = 512
    threads: int = 0
    device: str = "cpu"
    train: TrainConfig = field(default_factory=_vae_train_default)

    def __post_init__(self) -> None:
        if self.size not in ("cpu", "paper", "tiny"):
            raise ConfigError(f"train_vae.size: must be cpu, paper or tiny, got {self.size!r}")
        if not 0 <= self.mask_prob <= 1:
            raise ConfigError(f"train_vae.mask_prob: must be in [0, 1], got {self.mask_prob}")
        if not 0 <= self.mirror_prob <= 1:
            raise ConfigError(f"train_vae.mirror_prob: must be in [0, 1], got {self.mirror_prob}")
        check_device(self.device, "train_vae")


def load_panels(garmages_dir: str | os.PathLike, split: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """All panels of a split: images ``(P, 4, R, R) float32``, half-extents ``(P, 3)``, garment id per panel."""
    from garmage.shards import GarmageDataset

    ds = GarmageDataset(garmages_dir)
    imgs, half, owner = [], [], []
    for gid, arr in ds.iter_arrays(split, names=["images", "bbox"]):
        im = np.asarray(arr["images"], np.float32)
        imgs.append(np.ascontiguousarray(im.transpose(0, 3, 1, 2)))
        half.append(np.asarray(arr["bbox"], np.float64)[:, 3:6])
        owner += [gid] * len(im)
    if not imgs:
        return np.zeros((0, 4, 1, 1), np.float32), np.zeros((0, 3)), []
    return np.concatenate(imgs), np.concatenate(half), owner


def dataset_fingerprint(garmages_dir: str | os.PathLike) -> str:
    """16 hex digits naming a Garmage dataset's content: SHA-256 of its manifest's per-file hashes (the
    params in the manifest, e.g. worker counts, do not enter), or of the folder when it has no manifest."""
    import hashlib

    from stages.common import fingerprint, read_manifest

    man = read_manifest(garmages_dir)
    if man is None or "files" not in man:
        return fingerprint(garmages_dir)[:16]
    return hashlib.sha256(json.dumps(man["files"], sort_keys=True).encode()).hexdigest()[:16]


def set_threads(n: int) -> None:
    import torch

    torch.set_num_threads(n or (os.cpu_count() or 1))


def train_vae(cfg: VAEStageConfig, garmages_dir: str | os.PathLike, out_dir: str | os.PathLike,
              on_metrics: Callable[[int, dict[str, float]], None] | None = None) -> StageReport:
    """Train the VAE on the train split and evaluate it on the val split; see the module docstring."""
    import torch

    from garmage.config import resolve_device
    from models.train import EpochBatches, seed_everything, train
    from models.vae import GarmageVAE, PanelBatch, VAELoss, VAELossConfig, evaluate_reconstruction, vae_config

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    tr_img, tr_half, _ = load_panels(garmages_dir, "train")
    va_img, va_half, _ = load_panels(garmages_dir, "val")
    if len(tr_img) == 0:
        raise ValueError(f"{garmages_dir}: the train split holds no panels")
    if len(va_img) == 0:  # tiny corpora: hold out the last 10 % of the training panels
        k = max(1, len(tr_img) // 10)
        va_img, va_half, tr_img, tr_half = tr_img[-k:], tr_half[-k:], tr_img[:-k], tr_half[:-k]
    if len(va_img) > cfg.val_panels:
        pick = np.random.default_rng(cfg.train.seed).choice(len(va_img), cfg.val_panels, replace=False)
        pick.sort()
        va_img, va_half = va_img[pick], va_half[pick]
    R = tr_img.shape[-1]
    mcfg = vae_config(cfg.size, R)
    seed_everything(cfg.train.seed)
    model = GarmageVAE(mcfg)
    loss = VAELoss(VAELossConfig(mask_prob=cfg.mask_prob, kl_weight=cfg.kl_weight, mirror_prob=cfg.mirror_prob))
    timgs, thalf = torch.from_numpy(tr_img), torch.from_numpy(tr_half.astype(np.float32))
    tc = cfg.train
    bs = min(tc.batch_size, len(tr_img))

    def make_batch(idx: np.ndarray) -> PanelBatch:
        return PanelBatch(images=timgs[idx], half_extents=thalf[idx])

    data = EpochBatches(len(tr_img), bs, make_batch, seed=tc.seed)
    total = tc.epochs * len(data) if tc.epochs > 0 else tc.steps
    tcfg = replace(tc, batch_size=bs, warmup_steps=min(tc.warmup_steps, total // 4))
    with staged_output(out_dir, "train_vae") as tmp:
        res = train(model, loss, data, tcfg, out_dir=tmp, resume=False, on_metrics=on_metrics, device=device,
                    model_config={"model": mcfg.to_dict(), "model_class": "GarmageVAE", "stage": to_dict(cfg)})
        (tmp / "checkpoint.pt").unlink(missing_ok=True)
        t_eval = time.perf_counter()
        metrics = evaluate_reconstruction(model, va_img, va_half)
        model.cpu()
        eval_s = time.perf_counter() - t_eval
        atomic_write_json(tmp / "metrics.json", metrics)
        hist = list(res.history)
        atomic_write_json(tmp / "history.json", hist)
        first = float(np.mean([h["loss"] for h in hist[: max(1, len(hist) // 10)]])) if hist else float("nan")
        last = float(np.mean([h["loss"] for h in hist[-max(1, len(hist) // 10):]])) if hist else float("nan")
        _previews(model, va_img[:8], tmp / "previews")
        figures = {
            **{f"val_{k}": float(v) for k, v in metrics.items()},
            "train_panels": float(len(tr_img)), "val_panels": float(len(va_img)),
            "steps": float(res.step), "loss_first": first, "loss_last": last,
            "loss_drop_ratio": first / last if last > 0 else float("nan"),
        }
        write_manifest(tmp, "train_vae", {"input": str(garmages_dir), **to_dict(cfg)}, figures, [], [])
    dt = time.perf_counter() - t0
    figures.update({"seconds": dt, "train_seconds": res.seconds, "eval_seconds": eval_s,
                    "train_samples_per_second": res.step * bs / res.seconds if res.seconds > 0 else 0.0})
    out = Path(out_dir)
    return StageReport("train_vae", out, figures, [], {
        "history": hist, "model": model, "metrics": metrics,
        "reference": {"dataset": dataset_fingerprint(garmages_dir), "split": "val", "val_panels": len(va_img)},
        "artifacts": [str(p) for p in sorted((out / "previews").glob("*.png"))],
    })


def _previews(model, images: np.ndarray, folder: Path) -> None:
    """Input vs output tiles (xyz as RGB on alpha), full and silhouette-only input."""
    import cv2
    import torch

    from garmage.modalities.preview import garmage_tiles, write_png

    if len(images) == 0:
        return
    x = torch.from_numpy(images)
    with torch.no_grad():
        full = model.reconstruct(x).numpy()
        sil = model.reconstruct(x, silhouette_only=True).numpy()
    for name, out in (("full", full), ("silhouette", sil)):
        rows = [garmage_tiles(images.transpose(0, 2, 3, 1), cols=8, tile=96),
                garmage_tiles(out.transpose(0, 2, 3, 1), cols=8, tile=96)]
        w = max(r.shape[1] for r in rows)
        img = np.concatenate([np.pad(r, ((0, 4), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows])
        cv2.putText(img, f"top: input, bottom: reconstruction ({name} input)", (4, img.shape[0] - 4),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
        write_png(folder / f"recon_{name}.png", img)


def load_vae(checkpoint_dir: str | os.PathLike):
    """The VAE of a ``train_vae`` output folder, in eval mode."""
    from models.train import load_weights
    from models.vae import GarmageVAE, VAEConfig

    d = Path(checkpoint_dir)
    conf = json.loads((d / "config.json").read_text())
    model = GarmageVAE(VAEConfig.from_dict(conf["model"]["model"]))
    return load_weights(model, d).eval()
