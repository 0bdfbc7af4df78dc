"""Reader/writer and ingest throughput. Prints one JSON object.

    .venv/bin/python benchmarks/bench_io.py [--repeat 3]

* OBJ write + read of a GarmageSet-sized garment (14 panels, ~72 k vertices, as the paper's 6 mm corpus);
* GarmentCode JSON -> meshed garment (the four embedded patterns, 1 cm spacing);
* GLB -> garment (the shared GarmageSet sample, when present);
* the ingest stage over the embedded patterns with 1 and 2 worker processes;
* peak RSS of this process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stages.ingest import IngestConfig  # noqa: E402
from garmage.garment import Garment, GarmentMeta, Panel  # noqa: E402
from garmage.io.garmentcode import read_garmentcode  # noqa: E402
from garmage.io.obj import read_obj, write_obj  # noqa: E402
from stages.ingest import ingest  # noqa: E402


def big_garment(n_panels: int = 14, verts_per_panel: int = 5200) -> Garment:
    side = int(np.sqrt(verts_per_panel))
    xs, ys = np.meshgrid(np.linspace(0, 0.5, side), np.linspace(0, 0.7, side))
    uv = np.c_[xs.ravel(), ys.ravel()]
    idx = np.arange(side * side).reshape(side, side)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    rng = np.random.default_rng(0)
    panels = []
    for i in range(n_panels):
        xyz = np.c_[uv[:, 0], uv[:, 1] + 0.8, 0.05 * np.sin(uv[:, 0] * 6) + 0.01 * i] + rng.normal(0, 1e-3, (len(uv), 3))
        panels.append(Panel(f"p{i}", "body_front", uv, xyz, faces))
    left = idx[:, 0]
    st = np.array([[[i, int(v)], [i + 1, int(v)]] for i in range(n_panels - 1) for v in left])
    return Garment("bench", tuple(panels), st, GarmentMeta("tops", {}, "tops, bench", "bench"))


def best(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one repeat (well under 2 minutes)")
    args = ap.parse_args()
    if args.quick:
        args.repeat = 1
    from _emit import Report

    out = Report()
    out["machine"] = f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"
    g = big_garment()
    out["obj_garment"] = {"panels": len(g.panels), "vertices": g.n_vertices, "faces": g.n_faces,
                          "stitches": int(len(g.stitches))}
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bench.obj"
        out["obj_write_s"] = round(best(lambda: write_obj(g, p), args.repeat), 4)
        out["obj_read_s"] = round(best(lambda: read_obj(p), args.repeat), 4)
        out["obj_size_mb"] = round(p.stat().st_size / 2**20, 2)
        h = read_obj(p)
        out["obj_round_trip_max_err_m"] = float(max(np.abs(a.xyz - b.xyz).max() for a, b in zip(g.panels, h.panels)))
        gc = {}
        for f in sorted((REPO / "garmage" / "data" / "garmentcode").glob("*.json")):
            gc[f.stem] = round(best(lambda: read_garmentcode(f), args.repeat), 4)
        out["garmentcode_read_s"] = gc
        glb = REPO.parent / "shared" / "data" / "garmageset" / "00005.glb"
        if glb.exists():
            from garmage.io.glb import read_glb

            out["glb_read_s"] = round(best(lambda: read_glb(glb), args.repeat), 4)
        for w in (1, 2):
            cfg = IngestConfig(input=str(REPO / "garmage" / "data" / "garmentcode"), workers=w)
            rep = None

            def run():
                nonlocal rep
                rep = ingest(cfg, Path(d) / f"ingest{w}")

            out[f"ingest_embedded_{w}_workers_s"] = round(best(run, args.repeat), 3)
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
