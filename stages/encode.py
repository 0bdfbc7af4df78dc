"""The ``encode`` stage: every garment into padded, normalised 72-d panel tokens with the trained VAE.

Tokens T_i = D_i ⊕ B_i ⊕ Z_i (2 + 6 + 64 = 72 values), zero-padded to ``max_panels`` with a padding mask,
normalised per channel with statistics of the training split stored beside the tokens (``data/tokens/``)::

    tokens.npz      ids (G,), split (G,), tokens (G, N, 72) float32 normalised, mask (G, N) bool,
                    labels (G, N) int, raw (G, N, 72) float32 unnormalised
    stats.json      mean/std per token channel (train split), the layout of the 72 values
    manifest.json
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from garmage.config import check_device, to_dict
from garmage.io.atomic import atomic_write_json
from stages.common import StageReport, staged_output, write_manifest
from stages.train_vae import load_vae, set_threads


@dataclass(frozen=True)
class EncodeConfig:
    """Encode garments into padded 72-d tokens (``data/tokens/``): D (2) + B (6) + Z (64)."""

    max_panels: int = 32
    threads: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        check_device(self.device, "encode")



#: Layout of the 72 token values.
TOKEN_LAYOUT = {"dims": (0, 2), "bbox_center": (2, 5), "bbox_half": (5, 8), "latent": (8, 72)}


#: A channel's std is floored at this fraction of its group's RMS magnitude (:func:`token_std`).
STD_FLOOR = 0.05


def token_std(rows: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Per-channel std of ``rows (n, 72)``, floored at :data:`STD_FLOOR` x the RMS magnitude of the channel's
    group (:data:`TOKEN_LAYOUT`; at least 1e-6). A channel that barely varies in the training split (one
    garment, or panels that share a size) would otherwise get a std near 0: the empty token ``-mean / std``
    and any step off the training value then sit 1e5-1e6 units away, the DiT's loss is ~1e11 and what it
    samples decodes to panels kilometres wide. On a real corpus the floor is far below every std."""
    std = rows.std(0)
    out = std.copy()
    for lo, hi in TOKEN_LAYOUT.values():
        rms = float(np.sqrt(np.mean(std[lo:hi] ** 2 + mean[lo:hi] ** 2)))
        out[lo:hi] = np.maximum(std[lo:hi], max(STD_FLOOR * rms, 1e-6))
    return out


def encode(cfg: EncodeConfig, vae_dir: str | os.PathLike, garmages_dir: str | os.PathLike,
           out_dir: str | os.PathLike) -> StageReport:
    """Encode every garment into padded, normalised 72-d panel tokens; see the module docstring."""
    import torch

    from garmage.config import resolve_device
    from garmage.shards import GarmageDataset

    t0 = time.perf_counter()
    set_threads(cfg.threads)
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
    std = token_std(train_rows.astype(np.float64), mean)
    tokens = np.where(mask[..., None], (raw - mean) / std, 0.0).astype(np.float32)
    with staged_output(out_dir, "encode") as tmp:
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
