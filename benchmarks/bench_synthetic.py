"""Benchmark of the procedural corpus: speed (1 and 2 processes), memory for N=50 and N=200, statistics.

Prints one JSON object. Run: ``python benchmarks/bench_synthetic.py [--n 50 200] [--seed 0]``.
Each size runs in a fresh subprocess so peak RSS (``resource.getrusage``) is per size.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _one(args):
    from garmage.synthetic import generate_garment

    i, seed = args
    g = generate_garment(i, seed)
    return {"category": g.meta.category, "panels": len(g.panels), "stitches": int(len(g.stitches)),
            "vertices": g.n_vertices, "labels": g.labels}


def _warm(_=None):
    from garmage.synthetic.body import get_body

    get_body()
    return os.getpid()


def run_size(n: int, seed: int) -> dict:
    """Generate n garments in this process (after loading the body once); report speed, RSS, stats."""
    import resource

    from garmage.synthetic import generate_garment
    from garmage.synthetic.body import get_body

    t0 = time.perf_counter()
    get_body()
    generate_garment(10_000_000, seed)  # warm-up: imports, open3d scene
    t_load = time.perf_counter() - t0
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    items = []
    t1 = time.perf_counter()
    for i in range(n):
        items.append(_one((i, seed)))
    dt = time.perf_counter() - t1
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"n": n, "seconds": dt, "garments_per_s_1proc": n / dt, "load_seconds": t_load,
            "peak_rss_mb_after_warmup": rss0, "peak_rss_mb": rss, "items": items}


def stats(items: list[dict]) -> dict:
    from garmage.garment import PANEL_CLASSES

    out = {}
    cats = [it["category"] for it in items]
    out["garments_per_category"] = {c: cats.count(c) for c in sorted(set(cats))}
    for key in ("panels", "stitches", "vertices"):
        a = np.array([it[key] for it in items], float)
        out[key] = {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}
    labels = [lab for it in items for lab in it["labels"]]
    out["label_counts"] = {lab: labels.count(lab) for lab in PANEL_CLASSES if labels.count(lab)}
    out["label_classes_present"] = len(out["label_counts"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[50, 200])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", type=int, default=0)
    ap.add_argument("--parallel", type=int, default=40)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(run_size(args.child, args.seed)))
        return
    result: dict = {"sizes": {}}
    biggest = None
    for n in args.n:
        out = subprocess.run([sys.executable, __file__, "--child", str(n), "--seed", str(args.seed)],
                             capture_output=True, text=True)
        if out.returncode:
            sys.exit(f"child for n={n} failed:\n{out.stderr[-3000:]}")
        r = json.loads(out.stdout.strip().splitlines()[-1])
        items = r.pop("items")
        result["sizes"][str(n)] = r
        if biggest is None or n > biggest[0]:
            biggest = (n, items)
    # two processes (each loads the body once)
    m = args.parallel
    with ProcessPoolExecutor(max_workers=2) as pool:
        list(pool.map(_warm, range(2)))
        t = time.perf_counter()
        list(pool.map(_one, [(i, args.seed) for i in range(m)], chunksize=4))
        dt = time.perf_counter() - t
    result["garments_per_s_2proc"] = m / dt
    result["parallel_n"] = m
    result["statistics"] = stats(biggest[1])
    result["statistics"]["n"] = biggest[0]
    from garmage.synthetic import DEFAULT_PARTICLE_DISTANCE

    result["particle_distance_m"] = DEFAULT_PARTICLE_DISTANCE
    result["cpu_count"] = os.cpu_count()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
