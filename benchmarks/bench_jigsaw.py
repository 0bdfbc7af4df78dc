"""GarmageJigsaw speed and memory: training samples/s per size, inference seconds per garment, Sinkhorn vs K.

Prints one JSON object per measurement as it goes, then a summary object. ``--quick`` (< 2 min on 2 CPU
cores) uses fewer garments, steps and repeats. Runs on CUDA when available (``--device``).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_jigsaw.py --quick
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np
import torch


def emit(**kv) -> dict:
    print(json.dumps(kv), flush=True)
    return kv


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def peak_mb(device: str) -> float:
    return torch.cuda.max_memory_allocated() / 2 ** 20 if device.startswith("cuda") else rss_mb()


def reset_peak(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()


def corpus_points(n: int, resolution: int, spacing: float, start: int = 0):
    """Boundary points of ``n`` procedural garments (index ``start``...)."""
    from garmage.rasterize import rasterize_garment
    from garmage.modalities.boundary import boundary_points
    from garmage.synthetic import generate_garment

    out, i = [], start
    while len(out) < n:
        try:
            g = generate_garment(i, 0)
        except Exception:                                      # a draft that fails its checks: next index
            i += 1
            continue
        out.append(boundary_points(g, rasterize_garment(g, resolution=resolution), spacing=spacing))
        i += 1
    return out


class _SavedBytes:
    """Bytes of the distinct storages autograd saves for the backward inside the context (device independent;
    a tensor saved by several ops counts once)."""

    def __init__(self):
        self.bytes = 0
        self._seen: set[int] = set()

    def pack(self, t):
        st = t.untyped_storage()
        if st.data_ptr() not in self._seen:
            self._seen.add(st.data_ptr())
            self.bytes += st.nbytes()
        return t

    def __enter__(self):
        self._ctx = torch.autograd.graph.saved_tensors_hooks(self.pack, lambda t: t)
        self._ctx.__enter__()
        return self

    def __exit__(self, *a):
        self._ctx.__exit__(*a)


def bench_sinkhorn(Ks, device: str, repeats: int, iters: int = 20, tau: float = 0.05):
    from models.matching import log_sinkhorn

    rows = []
    for K in Ks:
        for method in ("kernel", "logsumexp"):
            g = torch.Generator().manual_seed(K)
            f = torch.nn.functional.normalize(torch.randn(K, 128, generator=g), dim=-1).to(device)
            fd = f.clone().requires_grad_(True)
            times_f, times_b = [], []
            saved = 0
            reset_peak(device)
            for _ in range(repeats):
                sync(device)
                t0 = time.perf_counter()
                with _SavedBytes() as sb:
                    s = (f @ fd.T / tau).masked_fill(torch.eye(K, dtype=torch.bool, device=device), -1e4)
                    lp = log_sinkhorn(s, iters, method=method)
                    loss = lp.exp().mul(torch.eye(K, device=device).roll(1, 0)).sum()
                sync(device)
                t1 = time.perf_counter()
                loss.backward()
                sync(device)
                times_f.append(t1 - t0)
                times_b.append(time.perf_counter() - t1)
                saved = sb.bytes
                fd.grad = None
            rows.append(emit(bench="sinkhorn", K=K, method=method, iters=iters, device=device,
                             forward_s=float(np.median(times_f)), backward_s=float(np.median(times_b)),
                             autograd_saved_mb=saved / 2 ** 20,
                             **({"peak_cuda_mb": peak_mb(device)} if device.startswith("cuda") else {})))
    return rows


def bench_training(garments, size: str, device: str, batch: int, max_points: int, steps: int):
    from models.jigsaw import AugmentConfig, GarmageJigsaw, JigsawBatches, JigsawLoss, jigsaw_config
    from models.train import TrainConfig, seed_everything, train

    seed_everything(0)
    model = GarmageJigsaw(jigsaw_config(size))
    n = len(garments)
    data = JigsawBatches(garments, min(batch, n), max_points=max_points, augment=AugmentConfig(), seed=0)
    reset_peak(device)
    res = train(model, JigsawLoss(), data, TrainConfig(steps=steps, batch_size=batch, lr=1e-3, grad_clip=1.0,
                                                       progress=False), device=device)
    sps = [h["samples_per_s"] for h in res.history[1:]] or [res.history[-1]["samples_per_s"]]
    peak = peak_mb(device)
    from models.train import move_batch
    b = move_batch(next(iter(data(0))), device)
    with _SavedBytes() as sb:                                   # what one step keeps for its backward
        JigsawLoss()(model, b)
    return emit(bench="train", size=size, device=device, batch=min(batch, n), max_points=max_points, steps=steps,
                params=sum(p.numel() for p in model.parameters()), samples_per_s=float(np.median(sps)),
                s_per_step=float(min(batch, n) / np.median(sps)), peak_mb=peak,
                peak_kind="cuda_allocated" if device.startswith("cuda") else "process_max_rss",
                autograd_saved_mb=sb.bytes / 2 ** 20)


def bench_inference(garment, size: str, device: str, repeats: int, decodes=("hungarian", "argmax")):
    from models.jigsaw import GarmageJigsaw, StitchDecodeConfig, jigsaw_config, predict_stitches
    from models.train import seed_everything

    seed_everything(0)
    model = GarmageJigsaw(jigsaw_config(size)).to(device)
    out = {}
    for name, dec in (("hungarian", StitchDecodeConfig(cls_threshold=0.0)),        # every point is matched
                      ("argmax", StitchDecodeConfig.release_inference())):
        if name not in decodes:
            continue
        ts = []
        predict_stitches(model, [garment], dec, device=device)                   # warm-up
        reset_peak(device)
        for _ in range(repeats):
            sync(device)
            t0 = time.perf_counter()
            predict_stitches(model, [garment], dec, device=device)
            sync(device)
            ts.append(time.perf_counter() - t0)
        out[name] = emit(bench="inference", size=size, device=device, points=len(garment["xyz"]), decode=name,
                         s_per_garment=float(np.median(ts)), peak_mb=peak_mb(device))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer garments, steps and repeats (< 2 min on 2 cores)")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch threads on CPU")
    ap.add_argument("--sizes", default="cpu,release")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    dev = args.device
    quick = args.quick
    gpu = dev.startswith("cuda")
    emit(bench="setup", device=dev, quick=quick, torch=torch.__version__, threads=args.threads)

    t0 = time.perf_counter()
    garments = corpus_points(4 if quick else 8, 64, 0.01, start=100)
    emit(bench="data", garments=len(garments), points=[len(g) for g in garments],
         seconds=time.perf_counter() - t0)

    summary: dict = {"device": dev}
    # training: the release's batch (6 x 2500) on a GPU; on CPU a batch of 2 at the default run's 1000 points
    for size in args.sizes.split(","):
        if size == "release":
            batch, mp = (6, 2500) if gpu else (2, 1000)
        else:
            batch, mp = (2, 1000)
        steps = 20 if gpu else (2 if size == "release" else 3) if quick else 10
        summary[f"train_{size}"] = bench_training(garments, size, dev, batch, mp, steps)
    # inference on a garment of 1,500 points (the largest one, evenly subsampled to 1,500 when larger)
    from models.jigsaw import _as_arrays, subsample_points
    g = subsample_points(_as_arrays(max(garments, key=len)), 1500)
    for size in args.sizes.split(","):
        slow = quick and size == "release" and not gpu
        summary[f"inference_{size}"] = bench_inference(g, size, dev, 1 if quick else 3,
                                                       ("hungarian",) if slow else ("hungarian", "argmax"))
    # last: the process's peak RSS above is not inflated by the K x K matrices
    summary["sinkhorn"] = bench_sinkhorn((500, 1000, 2000, 2500), dev, 1 if quick else 3)
    summary["seconds"] = time.perf_counter() - t0
    print(json.dumps({"bench": "summary", **summary}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
