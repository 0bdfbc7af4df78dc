"""The ``train_vae`` and ``encode`` stages: the masked UNet VAE on Garmage panels, then garment tokens.

``train_vae`` reads the panels of the ``train`` split of a Garmage dataset (``data/garmages/``), trains
:class:`models.vae.GarmageVAE` through the shared loop (:func:`models.train.train`), evaluates it on the
``val`` split (mask IoU, geometry RMSE in mm, Chamfer in mm; full and silhouette-only input) and writes
``checkpoints/vae/``::

    model.pt        weights               config.json   train + model config (beside the weights)
    metrics.json    validation figures    history.json  per-step training losses
    previews/*.png  input vs output panels, full and silhouette-only
    manifest.json

``encode`` turns every garment into tokens T_i = D_i ⊕ B_i ⊕ Z_i (2 + 6 + 64 = 72 values), zero-padded to
``max_panels`` with a padding mask, normalised per part with statistics of the training split stored
beside the tokens (``data/tokens/``)::

    tokens.npz      ids (G,), split (G,), tokens (G, N, 72) float32 normalised, mask (G, N) bool,
                    labels (G, N) int, raw (G, N, 72) float32 unnormalised
    stats.json      mean/std per token channel (train split), the layout of the 72 values
    manifest.json

No tracking here: per-step metrics go to the ``on_metrics`` callback the caller passes.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from garmage.config import EncodeConfig, VAEStageConfig, to_dict
from garmage.io.atomic import atomic_write_json
from garmage.stages.common import StageReport, staged_output, write_manifest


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


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(n or (os.cpu_count() or 1))


def train_vae(cfg: VAEStageConfig, garmages_dir: str | os.PathLike, out_dir: str | os.PathLike,
              on_metrics: Callable[[int, dict[str, float]], None] | None = None) -> StageReport:
    """Train the VAE on the train split and evaluate it on the val split; see the module docstring."""
    import torch

    from garmage.config import resolve_device
    from models.train import EpochBatches, TrainConfig, seed_everything, train
    from models.vae import GarmageVAE, PanelBatch, VAELoss, VAELossConfig, evaluate_reconstruction, vae_config

    t0 = time.perf_counter()
    _threads(cfg.threads)
    device = resolve_device(cfg.device)
    tr_img, tr_half, _ = load_panels(garmages_dir, "train")
    va_img, va_half, _ = load_panels(garmages_dir, "val")
    if len(tr_img) == 0:
        raise ValueError(f"{garmages_dir}: the train split holds no panels")
    if len(va_img) == 0:  # tiny corpora: hold out the last 10 % of the training panels
        k = max(1, len(tr_img) // 10)
        va_img, va_half, tr_img, tr_half = tr_img[-k:], tr_half[-k:], tr_img[:-k], tr_half[:-k]
    if len(va_img) > cfg.val_panels:
        pick = np.random.default_rng(cfg.seed).choice(len(va_img), cfg.val_panels, replace=False)
        pick.sort()
        va_img, va_half = va_img[pick], va_half[pick]
    R = tr_img.shape[-1]
    mcfg = vae_config(cfg.size, R)
    seed_everything(cfg.seed)
    model = GarmageVAE(mcfg)
    loss = VAELoss(VAELossConfig(mask_prob=cfg.mask_prob, kl_weight=cfg.kl_weight, mirror_prob=cfg.mirror_prob))
    timgs, thalf = torch.from_numpy(tr_img), torch.from_numpy(tr_half.astype(np.float32))
    bs = min(cfg.batch_size, len(tr_img))

    def make_batch(idx: np.ndarray) -> PanelBatch:
        return PanelBatch(images=timgs[idx], half_extents=thalf[idx])

    data = EpochBatches(len(tr_img), bs, make_batch, seed=cfg.seed)
    total = cfg.epochs * len(data) if cfg.epochs > 0 else cfg.steps
    tcfg = TrainConfig(steps=cfg.steps, epochs=cfg.epochs, batch_size=bs, lr=cfg.lr,
                       weight_decay=cfg.weight_decay, grad_clip=cfg.grad_clip,
                       warmup_steps=min(cfg.warmup_steps, total // 4), seed=cfg.seed, precision=cfg.precision,
                       log_every=max(1, total // 200), progress=cfg.progress, max_seconds=cfg.max_seconds,
                       time_schedule=cfg.time_schedule)
    with staged_output(out_dir) as tmp:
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


#: Layout of the 72 token values.
TOKEN_LAYOUT = {"dims": (0, 2), "bbox_center": (2, 5), "bbox_half": (5, 8), "latent": (8, 72)}


def encode(cfg: EncodeConfig, vae_dir: str | os.PathLike, garmages_dir: str | os.PathLike,
           out_dir: str | os.PathLike) -> StageReport:
    """Encode every garment into padded, normalised 72-d panel tokens; see the module docstring."""
    import torch

    from garmage.config import resolve_device
    from garmage.shards import GarmageDataset

    t0 = time.perf_counter()
    _threads(cfg.threads)
    device = resolve_device(cfg.device)
    model = load_vae(vae_dir).to(device)
    ds = GarmageDataset(garmages_dir)
    N = cfg.max_panels
    ids, splits, raws, masks, labels = [], [], [], [], []
    truncated = 0
    for split in ("train", "val", "test"):
        for gid, arr in ds.iter_arrays(split, names=["images", "bbox", "dims", "labels"]):
            im = torch.from_numpy(np.ascontiguousarray(np.asarray(arr["images"], np.float32).transpose(0, 3, 1, 2)))
            with torch.no_grad():
                z = torch.cat([model.latents(im[k:k + 64].to(device)).float().cpu()
                               for k in range(0, len(im), 64)]).numpy()
            n = min(len(im), N)
            truncated += int(len(im) > N)
            tok = np.zeros((N, 72), np.float32)
            tok[:n, 0:2] = np.asarray(arr["dims"], np.float32)[:n]
            tok[:n, 2:8] = np.asarray(arr["bbox"], np.float32)[:n]
            tok[:n, 8:] = z[:n]
            m = np.zeros(N, bool)
            m[:n] = True
            lab = np.full(N, -1, np.int64)
            lab[:n] = np.asarray(arr["labels"])[:n]
            ids.append(gid), splits.append(split), raws.append(tok), masks.append(m), labels.append(lab)
    if not ids:
        raise ValueError(f"{garmages_dir}: no garments to encode")
    raw = np.stack(raws)
    mask = np.stack(masks)
    train_rows = raw[np.array(splits) == "train"][mask[np.array(splits) == "train"]]
    if len(train_rows) == 0:
        train_rows = raw[mask]
    mean = train_rows.astype(np.float64).mean(0)
    std = np.maximum(train_rows.astype(np.float64).std(0), 1e-6)
    tokens = np.where(mask[..., None], (raw - mean) / std, 0.0).astype(np.float32)
    with staged_output(out_dir) as tmp:
        from garmage.io.atomic import atomic_path

        with atomic_path(tmp / "tokens.npz") as p:
            with open(p, "wb") as f:
                np.savez(f, ids=np.array(ids), split=np.array(splits), tokens=tokens, mask=mask,
                         labels=np.stack(labels), raw=raw)
        atomic_write_json(tmp / "stats.json", {"mean": mean.tolist(), "std": std.tolist(),
                                               "layout": {k: list(v) for k, v in TOKEN_LAYOUT.items()},
                                               "max_panels": N, "normalised_on": "train"})
        figures = {"garments": float(len(ids)), "panels": float(mask.sum()),
                   "panels_per_garment": float(mask.sum(1).mean()),
                   "truncated_garments": float(truncated)}
        write_manifest(tmp, "encode", {"vae": str(vae_dir), "input": str(garmages_dir), **to_dict(cfg)},
                       figures, [], [])
    figures["seconds"] = time.perf_counter() - t0
    return StageReport("encode", Path(out_dir), figures, [], {})
