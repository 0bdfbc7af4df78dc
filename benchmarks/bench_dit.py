"""Speed of the garment DiT on this machine: training samples/s and sampling garments/s, per size.

Prints one JSON object per line as it measures:

* ``train``: samples/s of training steps through :func:`models.train.train` (forward, backward, AdamW) on
  random tokens (B, 32, 72) with 8 random condition tokens of width 384;
* ``sample``: garments/s of :meth:`models.diffusion.Diffusion.sample` (batch 16, DDIM) at each step count,
  guidance 1 (one network call per step) and guidance > 1 (two, batched);
* ``quality`` (``--quality SECONDS``): each size trained for a wall-clock budget on a synthetic clustered
  token set (``--quality-garments`` garments in 8 classes, condition = class tokens), then the held-out
  ε-MSE at fixed (t, ε) draws — the measurement behind the ``cpu`` size.

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_dit.py [--quick] [--sizes release,cpu] [--threads N]
        [--quality 60 --sizes cpu,h128d4,h256d6]

Sizes are names of :data:`models.dit.DIT_SIZES` or ``h<width>d<depth>[n<heads>]`` (heads default width/32).
``--quick`` (< 2 min): fewer steps, sampling at 50 steps only, release trained on 2 batches.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from models.diffusion import Diffusion, DiffusionConfig, DiTLoss, TokenBatch  # noqa: E402
from models.dit import DIT_SIZES, GarmentDiT, dit_config  # noqa: E402
from models.train import EpochBatches, TrainConfig, seed_everything, train  # noqa: E402


def emit(**kw) -> None:
    print(json.dumps(kw), flush=True)


def config_of(size: str, cond_dim: int = 384):
    if size in DIT_SIZES:
        return dit_config(size, cond_dim=cond_dim)
    m = re.fullmatch(r"h(\d+)d(\d+)(?:n(\d+))?", size)
    if not m:
        raise SystemExit(f"bench_dit: size {size!r} is neither in DIT_SIZES nor h<width>d<depth>[n<heads>]")
    h, d = int(m[1]), int(m[2])
    return dit_config("cpu", hidden=h, depth=d, heads=int(m[3]) if m[3] else max(1, h // 32), cond_dim=cond_dim)


def random_batches(n_batches: int, batch: int, cond_dim: int = 384, seed: int = 0) -> list[TokenBatch]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n_batches):
        mask = torch.arange(32)[None] < torch.randint(4, 33, (batch, 1), generator=g)
        out.append(TokenBatch(torch.randn(batch, 32, 72, generator=g), mask,
                              torch.randn(batch, 8, cond_dim, generator=g), torch.ones(batch, 8, dtype=torch.bool)))
    return out


def bench_train(size: str, batch: int, steps: int) -> None:
    cfg = config_of(size)
    seed_everything(0)
    model = GarmentDiT(cfg)
    data = random_batches(4, batch)
    loss = DiTLoss()
    warm = 2 if steps > 3 else 1
    train(model, loss, data, TrainConfig(steps=warm, batch_size=batch, progress=False))   # warm-up
    c0 = time.process_time()
    res = train(model, loss, data, TrainConfig(steps=steps, batch_size=batch, progress=False))
    cpu = time.process_time() - c0
    emit(kind="train", size=size, params_m=round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
         batch=batch, steps=steps, seconds=round(res.seconds, 3),
         samples_per_s=round(steps * batch / res.seconds, 2),
         # CPU seconds of this process: on a shared machine wall time also counts other processes' turns;
         # samples per CPU-second x threads is what an otherwise idle machine would give
         cpu_seconds=round(cpu, 3), samples_per_cpu_s=round(steps * batch / cpu, 2),
         threads=torch.get_num_threads())


def bench_sample(size: str, n: int, steps_list: list[int], guidance_list: list[float]) -> None:
    cfg = config_of(size)
    torch.manual_seed(0)
    model = GarmentDiT(cfg).eval()
    diff = Diffusion(DiffusionConfig())
    cond = torch.randn(n, 8, cfg.cond_dim)
    diff.sample(model, n, cond=cond, steps=2, generator=torch.Generator().manual_seed(0))  # warm-up
    for steps in steps_list:
        for gs in guidance_list:
            t0, c0 = time.perf_counter(), time.process_time()
            diff.sample(model, n, cond=cond, steps=steps, guidance=gs, generator=torch.Generator().manual_seed(0))
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            emit(kind="sample", size=size, batch=n, ddim_steps=steps, guidance=gs, seconds=round(dt, 3),
                 garments_per_s=round(n / dt, 3), ms_per_garment=round(1000 * dt / n, 2),
                 cpu_ms_per_garment=round(1000 * cpu / n, 2),
                 threads=torch.get_num_threads())


def clustered_set(n: int, classes: int = 8, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Synthetic garments: each class a prototype set of 4..20 panel tokens; a garment is its class's
    prototype with per-panel jitter (σ 0.1) and a per-garment global shift (σ 0.2), empty token (-1.5 on
    every value) in unused slots. Returns tokens (n, 32, 72), mask (n, 32), class-token conditions (n, 2, 32)."""
    g = np.random.default_rng(seed)
    protos = g.normal(size=(classes, 32, 72)).astype(np.float32)
    counts = g.integers(4, 21, classes)
    cls = g.integers(0, classes, n)
    tok = protos[cls] + 0.1 * g.normal(size=(n, 32, 72)) + 0.2 * g.normal(size=(n, 1, 72))
    mask = np.arange(32)[None] < counts[cls][:, None]
    tok = np.where(mask[..., None], tok, -1.5).astype(np.float32)
    emb = g.normal(size=(classes, 2, 32)).astype(np.float32)
    return torch.from_numpy(tok), torch.from_numpy(mask), torch.from_numpy(emb[cls])


def bench_quality(size: str, seconds: float, garments: int, batch: int) -> None:
    tok, mask, cond = clustered_set(garments + 256)
    tr = slice(0, garments)
    data = EpochBatches(garments, batch, lambda i: TokenBatch(tok[tr][i], mask[tr][i], cond[tr][i]), seed=0)
    cfg = config_of(size, cond_dim=32)
    seed_everything(0)
    model = GarmentDiT(cfg)
    loss = DiTLoss()
    res = train(model, loss, data, TrainConfig(steps=100000, batch_size=batch, lr=5e-4, warmup_steps=50,
                                              max_seconds=seconds, time_schedule=True, progress=False,
                                              grad_clip=1.0))
    va = TokenBatch(tok[garments:], mask[garments:], cond[garments:])
    g = torch.Generator().manual_seed(123)
    model.eval()
    with torch.no_grad():
        terms = [loss.diffusion.loss(model, va, generator=g) for _ in range(4)]
    emit(kind="quality", size=size, params_m=round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
         train_seconds=round(res.seconds, 1), steps=res.step, batch=batch,
         val_loss=round(float(np.mean([float(t["loss"]) for t in terms])), 4),
         val_latent=round(float(np.mean([float(t["latent"]) for t in terms])), 4),
         val_geometry=round(float(np.mean([float(t["geometry"]) for t in terms])), 4),
         threads=torch.get_num_threads())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="end in < 2 minutes")
    ap.add_argument("--sizes", default="release,cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = all cores)")
    ap.add_argument("--batch", type=int, default=32, help="training batch")
    ap.add_argument("--quality", type=float, default=0.0, help="seconds of training per size for the quality run")
    ap.add_argument("--quality-garments", type=int, default=512)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads or os.cpu_count() or 1)
    sizes = a.sizes.split(",")
    if a.quality > 0:
        for s in sizes:
            bench_quality(s, a.quality, a.quality_garments, a.batch)
        return
    for s in sizes:
        big = s == "release"
        bench_train(s, a.batch, (2 if a.quick else 5) if big else (10 if a.quick else 40))
    for s in sizes:
        big = s == "release"                       # ~0.16 B parameters: ~1-2 s per step on 2 cores
        bench_sample(s, 16, [50] if a.quick or big else [25, 50, 100], [1.0] if a.quick or big else [1.0, 3.0])


if __name__ == "__main__":
    main()
