"""VAE speed and memory: the authors' configuration vs our CPU configuration, side by side; prints JSON.

    python benchmarks/bench_vae.py [--threads 2] [--equal-time 120] [--repeats 2] [--quick]

* **authors** — diffusers ``AutoencoderKL(block_out_channels=[16,32,32,64,64,128], layers_per_block=2,
  norm_num_groups=8, latent_channels=1)``: 6 blocks at 256², the first 4 at 64² (our own identical
  implementation, ``vae_config("paper", R)``, when diffusers is not installed); fp32, the release's loss
  (plain MSE over the 4 channels + 1e-6 KL).
* **ours** — ``vae_config("cpu", R)`` (space-to-depth stem / pixel-shuffle head, one resnet per encoder
  block, two per decoder block, no attention), bf16 autocast, loss ``geometry="inside"``.

Measured, each in its own subprocess so ``peak_rss_mb`` (ru_maxrss) belongs to one configuration: training
throughput (samples/s: forward + loss + backward + AdamW step, batch 8 at 256², 32 at 64², median over
steps after warm-up, best of ``--repeats`` interleaved rounds because the CPU is shared) and encode
throughput (panels/s: posterior mean, batch 16 at 256², 64 at 64²). Then an equal-wall-time reconstruction
comparison at 64²: both train *concurrently* (``--equal-threads`` each, so the other jobs on a shared CPU
slow both alike) for ``--equal-time`` seconds on the same synthetic geometry images through the shared loop (AdamW 5e-4, wd 1e-5, clip 5, warmup + cosine, masking p = 0.25) and are scored on
held-out images (IoU, xyz RMSE in mm, Chamfer in mm, MSE; full and silhouette-only input).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ISSUE_QUOTE = {"train_256": 1.0, "train_64": 21.0, "encode_256": 13.0, "encode_64": 198.0}


# -- synthetic Garmage-like panels ---------------------------------------------------------------------

def synthetic_panels(n: int, R: int, seed: int = 0):
    """``(n, R, R, 4)`` float32 images (ellipses, star blobs, convex polygons as alpha; a bent, waved,
    rotated sheet normalised by its bbox as xyz, zero outside) and ``(n, 3)`` half-extents in metres."""
    from garmage.synthetic.toy_panels import toy_panel_images

    return toy_panel_images(n, R, seed, polygons=True, harmonics=5, ripple=True)


# -- models --------------------------------------------------------------------------------------------

def build(kind: str, R: int):
    """(model, loss_cfg_geometry, precision, description) for ``authors`` / ``authors_bf16`` / ``ours`` /
    ``ours_fp32``."""
    import torch
    from torch import nn

    from models.vae import DiagonalGaussian, GarmageVAE, VAEOutput, postprocess, vae_config

    if kind.startswith("authors"):
        prec = "bf16" if kind.endswith("bf16") else "fp32"       # the release trains in fp32
        cfg = vae_config("paper", R)
        try:
            from diffusers import AutoencoderKL
        except ImportError:
            return GarmageVAE(cfg), "all", prec, "own implementation of the release's AutoencoderKL (diffusers absent)"
        n = len(cfg.block_out_channels)

        class DiffusersVAE(nn.Module):
            """diffusers AutoencoderKL behind GarmageVAE's interface (forward/encode/decode/reconstruct)."""

            def __init__(self):
                super().__init__()
                self.config = cfg
                self.vae = AutoencoderKL(in_channels=4, out_channels=4, down_block_types=["DownEncoderBlock2D"] * n,
                                         up_block_types=["UpDecoderBlock2D"] * n,
                                         block_out_channels=list(cfg.block_out_channels), layers_per_block=2,
                                         act_fn="silu", latent_channels=1, norm_num_groups=8, sample_size=R)

            def encode(self, x):
                return DiagonalGaussian(self.vae.encode(x).latent_dist.parameters)

            def decode(self, z):
                return self.vae.decode(z.reshape(z.shape[0], 1, 8, 8)).sample

            def forward(self, x, sample=True, generator=None):
                post = self.encode(x)
                z = post.sample(generator) if sample else post.mode()
                return VAEOutput(self.decode(z), post, z)

            @torch.no_grad()
            def latents(self, x):
                return self.encode(x).mode().flatten(1)

            @torch.no_grad()
            def reconstruct(self, x, silhouette_only=False):
                if silhouette_only:
                    x = torch.cat([torch.zeros_like(x[:, :3]), x[:, 3:]], 1)
                return postprocess(self.decode(self.encode(x).mode()))

        import diffusers

        return DiffusersVAE(), "all", prec, f"diffusers {diffusers.__version__} AutoencoderKL"
    prec = "fp32" if kind.endswith("fp32") else "bf16" if kind.endswith("bf16") else _auto()
    return GarmageVAE(vae_config("cpu", R)), "inside", prec, "GarmageVAE vae_config('cpu')"


def _auto() -> str:
    """The precision the training loop's ``precision: auto`` picks on this CPU (bf16 only where native)."""
    from models.train import resolve_precision

    return resolve_precision("auto", "cpu")


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- workers (run in a subprocess) ---------------------------------------------------------------------

def worker_throughput(kind: str, R: int, threads: int, steps: int, channels_last: bool) -> dict:
    import contextlib

    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    from models.vae import PanelBatch, VAELoss, VAELossConfig

    model, geometry, prec, desc = build(kind, R)
    B, Be = (8, 16) if R >= 256 else (32, 64)
    imgs, _ = synthetic_panels(max(B, Be), R, seed=0)
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).contiguous()
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    ac = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if prec == "bf16" else contextlib.nullcontext
    loss_fn = VAELoss(VAELossConfig(geometry=geometry))
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-5)
    model.train()
    times = []
    for i in range(steps + 2):                     # 2 warm-up steps
        t = time.perf_counter()
        with ac():
            loss = loss_fn(model, PanelBatch(x[:B]))["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        times.append(time.perf_counter() - t)
    train_sps = B / statistics.median(times[2:])
    model.eval()
    xe = x[:Be]
    with torch.no_grad(), ac():
        model.latents(xe)
        reps = max(2, steps // 2)
        t = time.perf_counter()
        for _ in range(reps):
            model.latents(xe)
        enc = reps * Be / (time.perf_counter() - t)
    return {"kind": kind, "model": desc, "R": R, "precision": prec, "channels_last": channels_last,
            "train_batch": B, "train_samples_per_s": train_sps, "encode_batch": Be, "encode_panels_per_s": enc,
            "params": sum(p.numel() for p in model.parameters()), "peak_rss_mb": rss_mb(),
            "loss_finite": bool(torch.isfinite(loss))}


def worker_equal_time(kind: str, threads: int, seconds: float, sps: float, n_train: int) -> dict:
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    from models.train import EpochBatches, TrainConfig, seed_everything, train
    from models.vae import PanelBatch, VAELoss, VAELossConfig, evaluate_reconstruction

    R, B = 64, 32
    imgs, hs = synthetic_panels(n_train + 256, R, seed=1)
    X = torch.from_numpy(imgs).permute(0, 3, 1, 2).contiguous()
    H = torch.from_numpy(hs)
    Xtr, Xva, Htr, Hva = X[:n_train], X[n_train:], H[:n_train], H[n_train:]
    data = EpochBatches(n_train, B, lambda i: PanelBatch(Xtr[i], Htr[i]), seed=0)
    seed_everything(0)
    model, geometry, prec, desc = build(kind, R)
    steps = max(20, int(seconds * sps / B))        # the schedule spans what fits in the budget
    cfg = TrainConfig(steps=steps, batch_size=B, lr=5e-4, weight_decay=1e-5, grad_clip=5.0,
                      warmup_steps=min(100, steps // 10), precision=prec, progress=False, max_seconds=seconds)
    r = train(model, VAELoss(VAELossConfig(geometry=geometry)), data, cfg)
    ev = evaluate_reconstruction(model, Xva, Hva)
    return {"kind": kind, "model": desc, "precision": prec, "loss_geometry": geometry, "seconds": r.seconds,
            "steps": r.step, "planned_steps": steps, "samples_seen": r.step * B,
            "train_loss_last": r.metrics.get("loss"), **{f"val_{k}": v for k, v in ev.items()},
            "peak_rss_mb": rss_mb()}


def _worker_cmd(args: list) -> tuple[list[str], dict]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return [sys.executable, __file__, "--worker", json.dumps(args)], env


def _parse(p_stdout: str, p_stderr: str, rc: int, args: list) -> dict:
    if rc != 0:
        raise RuntimeError(f"worker {args} failed: {p_stderr.strip().splitlines()[-1] if p_stderr else rc}")
    return json.loads(p_stdout.strip().splitlines()[-1])


def run_worker(args: list, timeout: float = 1800) -> dict:
    cmd, env = _worker_cmd(args)
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    return _parse(p.stdout, p.stderr, p.returncode, args)


def run_concurrently(jobs: list[list], timeout: float = 3600) -> list[dict]:
    """Run workers at the same time (so a shared CPU's load hits them alike)."""
    procs = []
    for args in jobs:
        cmd, env = _worker_cmd(args)
        procs.append((args, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)))
    out = []
    for args, p in procs:
        so, se = p.communicate(timeout=timeout)
        out.append(_parse(so, se, p.returncode, args))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2, help="interleaved rounds; best throughput is kept")
    ap.add_argument("--steps", type=int, default=6, help="timed training steps per throughput run")
    ap.add_argument("--equal-time", type=float, default=120.0, help="seconds of training each at 64² (0 = skip)")
    ap.add_argument("--n-train", type=int, default=4096)
    ap.add_argument("--equal-threads", type=int, default=1,
                    help="threads per model in the equal-time run; both models train concurrently")
    ap.add_argument("--no-throughput", action="store_true", help="only the equal-time comparison")
    ap.add_argument("--ablations", action="store_true", help="also authors bf16, ours fp32, channels-last")
    ap.add_argument("--quick", action="store_true", help="64² only, 1 round, 3 steps, 20 s equal time (< 2 min)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        w = json.loads(a.worker)
        fn = {"throughput": worker_throughput, "equal_time": worker_equal_time}[w[0]]
        print(json.dumps(fn(*w[1:])))
        return
    if a.quick:
        a.repeats, a.steps, a.equal_time = 1, 3, min(a.equal_time, 20.0)
    sizes = (64,) if a.quick else (64, 256)

    kinds = ["authors", "ours"] + (["authors_bf16", "ours_fp32"] if a.ablations else [])
    variants = [(k, False) for k in kinds] + ([("ours", True)] if a.ablations else [])
    best: dict[tuple, dict] = {}
    for _ in range(0 if a.no_throughput else a.repeats):
        for R in sizes:
            for kind, cl in variants:
                steps = a.steps if not (kind.startswith("authors") and R == 256) else max(3, a.steps // 2)
                r = run_worker(["throughput", kind, R, a.threads, steps, cl])
                print(json.dumps({"measured": "throughput", **r}), flush=True)      # each figure as measured
                key = (kind, cl, R)
                if key not in best:
                    best[key] = r
                else:
                    for f in ("train_samples_per_s", "encode_panels_per_s"):
                        best[key][f] = max(best[key][f], r[f])
                    best[key]["peak_rss_mb"] = max(best[key]["peak_rss_mb"], r["peak_rss_mb"])

    def get(kind, R, cl=False):
        return best[(kind, cl, R)]

    speed = {}
    for R in (() if a.no_throughput else sizes):
        au, us = get("authors", R), get("ours", R)
        speed[f"{R}"] = {
            "train_speedup": us["train_samples_per_s"] / au["train_samples_per_s"],
            "encode_speedup": us["encode_panels_per_s"] / au["encode_panels_per_s"],
        }
    out = {
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": a.threads,
                    "note": "2 CPU cores shared with other jobs; best of interleaved rounds"},
        "issue_quote_authors": ISSUE_QUOTE,
        "throughput": [best[k] for k in sorted(best, key=lambda k: (k[2], k[0], k[1]))],
        "speedup_ours_over_authors": speed,
    }
    if a.equal_time > 0:
        # Both train at the same time, each on --equal-threads threads, for the same wall time; the LR
        # schedule of each spans the steps it is expected to reach (its measured 64² throughput, or the
        # defaults below, scaled to the thread count).
        guess = {"authors": 20.0, "ours": 110.0}
        sps = {k: (get(k, 64)["train_samples_per_s"] * a.equal_threads / a.threads if best else guess[k])
               for k in ("authors", "ours")}
        res = run_concurrently([["equal_time", k, a.equal_threads, a.equal_time, sps[k], a.n_train]
                                for k in ("authors", "ours")])
        eq = dict(zip(("authors", "ours"), res))
        for k, r in eq.items():
            print(json.dumps({"measured": "equal_time_64", **r}), flush=True)
        au, us = eq["authors"], eq["ours"]
        out["equal_time_64"] = eq
        out["reconstruction_at_least_as_good"] = {
            k: (us[f"val_{k}"] >= au[f"val_{k}"]) if "iou" in k else (us[f"val_{k}"] <= au[f"val_{k}"])
            for k in ("iou", "rmse_mm", "chamfer_mm", "mse", "sil_iou", "sil_rmse_mm", "sil_chamfer_mm", "sil_mse")
        }
    out["goal_3x"] = {R: {k: v >= 3.0 for k, v in s.items()} for R, s in speed.items()}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
