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

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_write_json
from models.train_config import TrainConfig
from stages.common import StageReport, staged_output, write_manifest


def _vae_train_default() -> TrainConfig:
    return TrainConfig(steps=1600, batch_size=32, lr=2e-3, weight_decay=1e-5, grad_clip=5.0, warmup_steps=100,
                       precision="auto", seed=0, log_every=10, progress=False, max_seconds=0.0)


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


def load_panels(garmages_dir: str | os.PathLike, split: str,
                ids: set[str] | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The panels of a split (or of ``ids`` in it) in memory: images ``(P, 4, R, R) float32``, half-extents
    ``(P, 3)``, garment id per panel. For the held-out panels only: training streams (``ShardPanels``)."""
    from garmage.shards import GarmageDataset

    ds = GarmageDataset(garmages_dir)
    imgs, half, owner = [], [], []
    for gid, arr in ds.iter_arrays(split, names=["images", "bbox"]):
        if ids is not None and gid not in ids:
            continue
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
              on_metrics: Callable[[int, dict[str, float]], None] | None = None,
              state_dir: str | os.PathLike | None = None,
              warn: Callable[[str], None] | None = None) -> StageReport:
    """Train the VAE on the train split and evaluate it on the val split; see the module docstring.

    state_dir : persistent folder of the loop's ``checkpoint.pt`` (the runner passes
        ``<state>/train/train_vae``): a killed run resumes from it and, step-bound, ends with the same weights
        as an uninterrupted one; it is removed once the outputs are in place. None = no resume.
    warn : receives the loop's one-line warnings (clock bound, undertrained, warmup cut); default stderr.
    """
    import torch

    from garmage.config import resolve_device
    from garmage.shards import GarmageDataset
    from models.data import ShardPanels
    from models.train import fingerprint, seed_everything, train
    from models.vae import GarmageVAE, PanelBatch, VAELoss, VAELossConfig, evaluate_reconstruction, vae_config

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    tc = cfg.train
    ds = GarmageDataset(garmages_dir)
    train_ids, val_ids = ds.ids("train"), ds.ids("val")
    if not train_ids:
        raise ValueError(f"{garmages_dir}: the train split holds no garments")
    val_split = "val"
    if not val_ids:  # tiny corpora: hold out the last 10 % of the training garments
        k = max(1, len(train_ids) // 10) if len(train_ids) > 1 else 0
        val_ids, train_ids = (train_ids[-k:], train_ids[:-k]) if k else (train_ids, train_ids)
        val_split = "train"
    va_img, va_half, _ = load_panels(garmages_dir, val_split, set(val_ids))
    if len(va_img) > cfg.val_panels:
        pick = np.random.default_rng(tc.seed).choice(len(va_img), cfg.val_panels, replace=False)
        pick.sort()
        va_img, va_half = va_img[pick], va_half[pick]

    def make_batch(a: dict[str, np.ndarray]) -> PanelBatch:
        return PanelBatch.from_numpy(a["images"], a["bbox"][:, 3:6])

    probe = ShardPanels(garmages_dir, "train", 1, ids=set(train_ids), prefetch=False)
    bs = min(tc.batch_size, probe.n_panels)
    data = ShardPanels(garmages_dir, "train", bs, make_batch, seed=tc.seed, ids=set(train_ids))
    R = int(va_img.shape[-1]) if len(va_img) else int(next(ds.iter_arrays("train", names=["images"]))[1]["images"].shape[1])
    mcfg = vae_config(cfg.size, R)
    seed_everything(tc.seed)
    model = GarmageVAE(mcfg)
    lcfg = VAELossConfig(mask_prob=cfg.mask_prob, kl_weight=cfg.kl_weight, mirror_prob=cfg.mirror_prob)
    loss = VAELoss(lcfg)
    tcfg = replace(tc, batch_size=bs)
    fp = fingerprint(mcfg.to_dict(), dataclasses.asdict(lcfg), dataset_fingerprint(garmages_dir), sorted(train_ids))
    said: list[str] = []

    def _warn(msg: str) -> None:
        said.append(msg)
        (warn or (lambda m: print(f"train_vae: {m}", file=sys.stderr, flush=True)))(msg)

    with staged_output(out_dir, "train_vae") as tmp:
        res = train(model, loss, data, tcfg, out_dir=tmp, state_dir=state_dir, resume=state_dir is not None,
                    fingerprint=fp, on_metrics=on_metrics, warn=_warn, device=device,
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
            "train_panels": float(data.n_panels), "val_panels": float(len(va_img)),
            "steps": float(res.step), "planned_steps": float(res.planned_steps),
            "warmup_steps": float(res.warmup_steps), "clock_bound": float(res.clock_bound),
            "precision_bf16": float(res.precision == "bf16"),
            "loss_first": first, "loss_last": last,
            "loss_drop_ratio": first / last if last > 0 else float("nan"),
        }
        run = {"precision": res.precision, "clock_bound": res.clock_bound, "warnings": res.warnings + [
            m for m in said if m not in res.warnings], "resumed_from": res.resumed_from, "device": str(device)}
        write_manifest(tmp, "train_vae", {"input": str(garmages_dir), **to_dict(cfg)}, figures, [], [],
                       extra={"run": run})
    if state_dir is not None:                     # the outputs are in place: the resume state has served
        (Path(state_dir) / "checkpoint.pt").unlink(missing_ok=True)
    dt = time.perf_counter() - t0
    figures.update({"seconds": dt, "train_seconds": res.seconds, "eval_seconds": eval_s,
                    "train_samples_per_second": res.step * bs / res.seconds if res.seconds > 0 else 0.0})
    out = Path(out_dir)
    return StageReport("train_vae", out, figures, [], {
        "history": hist, "model": model, "metrics": metrics, "tags": {"precision": res.precision},
        "reference": {"dataset": dataset_fingerprint(garmages_dir), "split": val_split, "val_panels": len(va_img)},
        "artifacts": [str(p) for p in sorted((out / "previews").glob("*.png"))],
    })


def _previews(model, images: np.ndarray, folder: Path) -> None:
    """Input vs output tiles (xyz as RGB on alpha), full and silhouette-only input."""
    import cv2
    import torch

    from garmage.garmage_image import INSIDE
    from garmage.modalities.preview import garmage_tiles, write_png

    if len(images) == 0:
        return
    x = torch.from_numpy(images)
    with torch.no_grad():
        full = model.reconstruct(x).numpy()
        sil = model.reconstruct(x, silhouette_only=True).numpy()
    for name, out in (("full", full), ("silhouette", sil)):
        # both rows at the model's inside threshold: the output's alpha is soft (alpha > 0 = the square)
        rows = [garmage_tiles(images.transpose(0, 2, 3, 1), cols=8, tile=96, threshold=INSIDE),
                garmage_tiles(out.transpose(0, 2, 3, 1), cols=8, tile=96, threshold=INSIDE)]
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
