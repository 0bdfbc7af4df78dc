"""GarmageJigsaw speed and memory: training samples/s per size, inference seconds per garment, Sinkhorn vs K.

Prints one JSON object per measurement as it goes, then a summary object. ``--quick`` (< 2 min on 2 CPU
cores) uses fewer garments, steps and repeats. Runs on CUDA when available (``--device``).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_jigsaw.py --quick

``--checkpoint checkpoints/jigsaw`` instead times the trained model's dense reference inference path against
the fast one (``StitchDecodeConfig.sparse``) on the same garments in one run and reports whether their
stitches are identical (and stitch P/R/F1 of both against ground truth).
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


def bench_fast_vs_reference(checkpoint: str, garmages: str, generated: str, limit: int, device: str):
    """The trained model's stitches, dense reference path vs. the fast path, on the same garments in one run:
    the stored (clean) boundary points of the test + val splits (stitch P/R/F1 against their ground truth)
    and the generated Garmages under ``generated`` (``*/garmage.npz``, through ``stitch_garmage``: boundary
    extraction included). Per garment: seconds of each path, points, identical pairs."""
    import glob
    from dataclasses import replace

    from garmage.sewing_metrics import aggregate_sewing_metrics, garment_sewing_counts
    from models.jigsaw import predict_stitches
    from stages.generate import Stitcher
    from stages.train_jigsaw import load_split, stitch_garmage

    st = Stitcher.from_dir(checkpoint, device=device)
    model = st.model.to(device)
    decs = {"reference": replace(st.decode, sparse=False), "fast": replace(st.decode, sparse=True)}
    items = [("points", g["id"], g["points"]) for split in ("test", "val") for g in load_split(garmages, split)]
    items = items[:limit] if limit else items
    for path in sorted(glob.glob(f"{generated}/*/garmage.npz")) if generated else []:
        z = np.load(path)
        items.append(("garmage", path, (np.asarray(z["images"], np.float32), np.asarray(z["bbox"], np.float64))))
    for dec in decs.values():                                                  # warm-up (imports, allocator)
        predict_stitches(model, [items[0][2]] if items[0][0] == "points" else [], dec, device=device)
    rows, counts = [], {k: [] for k in decs}
    for kind, gid, x in items:
        res = {}
        for name, dec in decs.items():
            sync(device)
            t0 = time.perf_counter()
            if kind == "points":
                pr = predict_stitches(model, [x], dec, batch_size=1, device=device)[0]
                pairs, n = pr.pairs, len(x["xyz"])
                counts[name].append(garment_sewing_counts(pr.sewing_prob >= dec.cls_threshold, pr.partner, x["sewing"],
                                                          x["partner"], x["xyz"], x["panel"]))
            else:
                stt, _, n = stitch_garmage(model, x[0], x[1], dec, spacing=st.spacing, smooth_px=st.smooth_px,
                                           device=device)
                pairs = np.round(stt.reshape(len(stt), -1) * 2 ** 16).astype(np.int64)
            sync(device)
            res[name] = (time.perf_counter() - t0, {tuple(p) for p in np.asarray(pairs).tolist()})
        a, b = res["reference"][1], res["fast"][1]
        rows.append(emit(bench="stitch_fast_vs_reference", kind=kind, id=str(gid)[-48:], points=int(n),
                         reference_s=res["reference"][0], fast_s=res["fast"][0], stitches=len(a),
                         identical=bool(a == b), common=len(a & b), union=len(a | b)))
    out = {}
    for kind in ("points", "garmage"):
        rs = [r for r in rows if r["kind"] == kind]
        if not rs:
            continue
        out[kind] = {"garments": len(rs), "points_mean": float(np.mean([r["points"] for r in rs])),
                     "points_max": max(r["points"] for r in rs),
                     "identical_garments": sum(r["identical"] for r in rs),
                     "pair_jaccard": sum(r["common"] for r in rs) / max(sum(r["union"] for r in rs), 1)}
        for name in ("reference", "fast"):
            t = np.array([r[f"{name}_s"] for r in rs])
            out[kind][f"{name}_s_mean"], out[kind][f"{name}_s_max"] = float(t.mean()), float(t.max())
    for name, c in counts.items():
        if c:
            m = aggregate_sewing_metrics(c)
            out[f"metrics_{name}"] = {k: m[k] for k in ("stitch_precision", "stitch_recall", "stitch_f1", "AMD_mm",
                                                        "CP", "CR", "panel_f1")}
    return emit(bench="stitch_fast_vs_reference_summary", device=device, **out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer garments, steps and repeats (< 2 min on 2 cores)")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--threads", type=int, default=1, help="torch threads on CPU")
    ap.add_argument("--sizes", default="cpu,release")
    ap.add_argument("--checkpoint", default=None,
                    help="a train_jigsaw folder: only compare the dense reference and the fast inference paths "
                         "of its model on real garments (--garmages, --generated)")
    ap.add_argument("--garmages", default="data/garmages", help="with --checkpoint: Garmage shards (test + val)")
    ap.add_argument("--generated", default="outputs/generate", help="with --checkpoint: folder of */garmage.npz")
    ap.add_argument("--limit", type=int, default=0, help="with --checkpoint: at most this many split garments")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.checkpoint:
        emit(bench="setup", device=args.device, torch=torch.__version__, threads=args.threads)
        bench_fast_vs_reference(args.checkpoint, args.garmages, args.generated, args.limit, args.device)
        return 0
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
