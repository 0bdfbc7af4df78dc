"""Benchmark Garmage rasterization and the modalities; prints one JSON object.

    python benchmarks/bench_rasterize.py [--reps 20] [--corpus 16] [--workers 2]

* ``single_core``: a 14-panel garment (GarmentCode ``js_mean_all``'s 12 panels + ``hoody_mean``'s two hood
  panels, ~26 k vertices) rasterized at 1024^2 -> 256^2 ``reps`` times in this process (numba is
  single-threaded): garments/s and the time split raster / pooling, plus per-garment boundary points,
  point cloud, sketches and shard write;
* ``stage``: the whole ``rasterize`` stage on ``corpus`` copies of that garment with ``workers`` processes
  (and on half as many, to show that memory does not grow with the corpus): garments/s, peak RSS.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def bench_garment():
    from garmage.garment import Garment
    from garmage.io import load_garment

    js = load_garment(REPO / "garmage/data/garmentcode/js_mean_all_specification.json")
    hood = load_garment(REPO / "garmage/data/garmentcode/hoody_mean_specification.json")
    extra = tuple(p for p in hood.panels if p.label == "hat")
    return Garment("bench14", js.panels + extra, js.stitches, js.meta)


def rss_mb(who=resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0


def single_core(g, reps: int) -> dict:
    from garmage.rasterize import rasterize_garment
    from garmage.modalities import boundary_points, render_sketches, sample_point_cloud
    from garmage.shards import GarmageRecord, ShardWriter

    rasterize_garment(g)  # compile / load the numba cache
    sample_point_cloud(g, 64)  # Open3D start-up
    tm: dict[str, float] = {}
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(reps):
        gm = rasterize_garment(g, resolution=256, supersample=4, timings=tm)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {
        "panels": len(g.panels), "vertices": g.n_vertices, "faces": g.n_faces,
        "hi_res_pixels_written": int(sum((gm.images[i, ..., 3] > 0).sum() for i in range(gm.n_panels)) * 16),
        "garmage_garments_per_second": reps / dt,
        "garmage_ms_per_garment": 1e3 * dt / reps,
        # per core = per CPU-second of this process (the machine may be shared: wall time can be longer)
        "garmage_garments_per_cpu_second": reps / cpu,
        "raster_ms": 1e3 * tm["raster"] / reps, "pooling_ms": 1e3 * tm["pooling"] / reps,
    }
    n = max(3, reps // 4)
    for name, fn in (
        ("boundary_ms", lambda: boundary_points(g, gm, 0.01)),
        ("point_cloud_ms", lambda: sample_point_cloud(g, 2048, seed=0)),
        ("sketch_ms", lambda: render_sketches(g, 4, 256)),
    ):
        t = time.perf_counter()
        for _ in range(n):
            res = fn()
        out[name] = 1e3 * (time.perf_counter() - t) / n
        if name == "boundary_ms":
            bp = res
        elif name == "point_cloud_ms":
            pc = res
        else:
            sk = res
    tmp = Path(tempfile.mkdtemp())
    for level in (0, 1):
        t = time.perf_counter()
        for k in range(n):
            with ShardWriter(tmp / f"s{level}-{k}.npz", level) as w:
                w.add(GarmageRecord(gm, bp, pc, sk))
        out[f"shard_write_ms_level{level}"] = 1e3 * (time.perf_counter() - t) / n
        out[f"shard_mb_per_garment_level{level}"] = (tmp / f"s{level}-0.npz").stat().st_size / 1e6
    shutil.rmtree(tmp, ignore_errors=True)
    total = out["garmage_ms_per_garment"] + out["boundary_ms"] + out["point_cloud_ms"] + out["sketch_ms"] + out["shard_write_ms_level0"]
    out["all_modalities_ms_per_garment"] = total
    out["all_modalities_garments_per_second"] = 1e3 / total
    out["peak_rss_mb"] = rss_mb()
    return out


def stage(g, corpus: int, workers: int) -> dict:
    from garmage.garment import Garment
    from garmage.io.obj import write_obj
    from stages.rasterize import RasterizeConfig, rasterize

    tmp = Path(tempfile.mkdtemp())
    res = {}
    try:
        for k in range(corpus):
            write_obj(Garment(f"bench{k:04d}", g.panels, g.stitches, g.meta), tmp / "garments/raw" / f"bench{k:04d}.obj")
        for n in (corpus // 2, corpus):
            src = tmp / f"g{n}"
            (src / "raw").mkdir(parents=True)
            for f in sorted((tmp / "garments/raw").glob("*"))[: 2 * n]:
                shutil.copy(f, src / "raw" / f.name)
            cfg = RasterizeConfig(workers=workers, shard_size=4, previews=0, roundtrip_checks=0)
            t = time.perf_counter()
            rep = rasterize(cfg, src, tmp / f"out{n}")
            dt = time.perf_counter() - t
            res[f"corpus_{n}"] = {
                "garments": rep.figures["garments"], "seconds": dt, "garments_per_second": rep.figures["garments"] / dt,
                "worker_seconds": {k[:-8]: round(v, 3) for k, v in rep.figures.items() if k.endswith("_seconds")},
                "peak_rss_children_mb": rss_mb(resource.RUSAGE_CHILDREN),
            }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--corpus", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="3 repetitions, a 4-garment corpus (< 2 minutes)")
    args = ap.parse_args()
    if args.quick:
        args.reps, args.corpus = 3, 4
    from _emit import Report

    g = bench_garment()
    out = Report()
    out["single_core"] = single_core(g, args.reps)
    if args.corpus > 0:
        out["stage"] = stage(g, args.corpus, args.workers)
    out["peak_rss_self_mb"] = rss_mb()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
