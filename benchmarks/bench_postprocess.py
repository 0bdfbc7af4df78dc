"""Benchmark Garmage -> garment post-processing and export on ground-truth Garmages; prints one JSON object.

    python benchmarks/bench_postprocess.py [--corpus 4] [--seed 0] [--resolutions 64 256]
        [--particle-distance 0.006] [--min-angle 25] [--real PATH ...]
        [--garmages G.npz ... [--jigsaw checkpoints/jigsaw]]

``--garmages``: Garmage files (e.g. ``outputs/generate/*/garmage.npz``, generated ones) run through
:func:`garmage.export.export_garmage` exactly as ``garmage generate`` does — the Jigsaw's stitches
(``--jigsaw``; else the file's), post-processing, every file format — timed per step (``postprocess``,
``obj``, ``glb``, ``json``, ``usd``, ``npz``, ``png`` and the Jigsaw) after a warm-up; summary under
``summary_garmages`` with ``postprocess_export_s`` = post-processing + OBJ + GLB + JSON + NPZ (the issue's
"post-processing + export", preview and USD reported beside it) and the peak RSS.

For each garment (procedural corpus ``generate_garment(i, seed)`` for ``i < corpus``, with its ground-truth
stitches, and every ``--real`` file, e.g. the GarmageSet GLB, without stitches) and each resolution: rasterize,
reconstruct (:func:`garmage.postprocess.reconstruct`), measure against the source
(:func:`garmage.postprocess.metrics.reconstruction_report`: Panel-IoU, Chamfer mm, Stitch-F1 at 1 and 2 cm,
per-triangle 2D/3D area ratios) and time post-processing and export (OBJ + sidecar, GLB, GarmentCode JSON)
separately; every written file is read back (our OBJ, GLB and GarmentCode readers). Seconds are wall time
(``*_s``) and this process's CPU time (``*_cpu_s``, what a free core would take; the two differ on a loaded
machine) after a warm-up garment (numba / scipy import costs excluded). The run's load average is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def one(g, R, args, out: Path) -> dict:
    from garmage.rasterize import rasterize_garment
    from garmage.io.garmentcode import load_garmentcode
    from garmage.io.garmentcode_writer import write_garmentcode
    from garmage.io.glb import read_glb
    from garmage.io.glb_writer import write_glb
    from garmage.io.obj import read_obj, write_obj
    from garmage.postprocess.assemble import reconstruct
    from garmage.postprocess.metrics import reconstruction_report

    G = rasterize_garment(g, resolution=R)
    t0, c0 = time.perf_counter(), time.process_time()
    rec = reconstruct(G, particle_distance=args.particle_distance, min_angle=args.min_angle)
    t1, c1 = time.perf_counter(), time.process_time()
    h = rec.garment
    base = out / f"{h.id}_{R}"
    write_obj(h, base.with_suffix(".obj"))
    write_glb(h, base.with_suffix(".glb"))
    spec = write_garmentcode(h, Path(f"{base}_specification.json"), rec)
    t2, c2 = time.perf_counter(), time.process_time()
    o, b = read_obj(base.with_suffix(".obj")), read_glb(base.with_suffix(".glb"))
    m = load_garmentcode(spec, spacing=0.01)
    n_spec = len(json.loads(spec.read_text())["pattern"]["stitches"])
    rep = reconstruction_report(g, h, stitch_tol=(0.01, 0.02))
    rep.pop("panel_iou")
    for k in ("area_ratio", "area_ratio_source"):
        rep[k].pop("panels")
    return {
        "garment": g.id, "resolution": R, "postprocess_s": t1 - t0, "export_s": t2 - t1,
        "postprocess_cpu_s": c1 - c0, "export_cpu_s": c2 - c1,
        "timings": rec.timings, "seams": len(rec.seams), "skipped": rec.skipped, "source_stitches": int(len(g.stitches)),
        **rep,
        "readback": {"obj": o.n_vertices == h.n_vertices and np.array_equal(o.stitches, h.stitches),
                     "glb_panels": len(b.panels) == len(h.panels),
                     "garmentcode_panels": len(m.garment.panels) == len(h.panels),
                     "garmentcode_stitches": m.garment.meta.attributes["n_garmentcode_stitches"] == n_spec},
    }


def bench_garmages(args) -> dict:
    """Time :func:`garmage.export.export_garmage` (all formats) + the Jigsaw on Garmage files."""
    import resource

    from garmage.export import FORMATS, ExportConfig, export_garmage
    from garmage.garmage_image import load_garmage
    from garmage.synthetic.body import get_body

    stitcher = None
    if args.jigsaw:
        import torch

        from stages.generate import Stitcher

        torch.set_num_threads(1)
        stitcher = Stitcher.from_dir(args.jigsaw)
    cfg = ExportConfig(particle_distance=args.particle_distance, min_angle=args.min_angle)
    body = get_body()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, f in enumerate([args.garmages[0], *args.garmages]):       # the first one twice: warm-up
            g = load_garmage(f)
            t = time.perf_counter()
            st, prob = stitcher.predict(g.images, g.bbox) if stitcher else (None, None)
            jig = time.perf_counter() - t
            try:
                res = export_garmage(g, Path(tmp) / str(k), stitches=st, stitch_prob=prob, formats=FORMATS, cfg=cfg,
                                     body=body)
            except ValueError as e:
                rows.append({"file": str(f), "error": str(e)})
                continue
            if k == 0:
                continue
            tm = res.timings
            rows.append({"file": str(f), "panels": len(res.garment.panels), "vertices": res.garment.n_vertices,
                         "faces": res.garment.n_faces, "stitches": int(len(res.garment.stitches)),
                         "jigsaw_s": jig, **{f"{k2}_s": v for k2, v in tm.items()},
                         "postprocess_export_s": sum(tm[x] for x in ("postprocess", "obj", "glb", "json", "npz")),
                         "postprocess_export_cpu_s": sum(tm[f"{x}_cpu"] for x in ("postprocess", "obj", "glb", "json",
                                                                                   "npz"))})
    ok = [r for r in rows if "error" not in r]

    def stat(key):
        v = [r[key] for r in ok]
        return {"mean": float(np.mean(v)), "median": float(np.median(v)), "max": float(np.max(v))} if v else {}

    import os

    return {"particle_distance": args.particle_distance, "loadavg": os.getloadavg(),
            "summary_garmages": {"garmages": len(rows), "failed": len(rows) - len(ok),
                                 **{k: stat(k) for k in ("postprocess_export_s", "postprocess_export_cpu_s",
                                                         "png_cpu_s", "postprocess_s", "obj_s", "glb_s",
                                                         "json_s", "npz_s", "usd_s", "png_s", "jigsaw_s",
                                                         "vertices", "panels", "stitches")},
                                 "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0},
            "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--corpus", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--particle-distance", type=float, default=0.006)
    ap.add_argument("--min-angle", type=float, default=25.0)
    ap.add_argument("--real", nargs="*", default=[])
    ap.add_argument("--garmages", nargs="*", default=[])
    ap.add_argument("--jigsaw", default="")
    args = ap.parse_args()
    if args.garmages:
        print(json.dumps(bench_garmages(args), indent=1, default=float))
        return
    from garmage.io import load_garment
    from garmage.synthetic import generate_garment

    from _emit import Report

    garments = [generate_garment(i, args.seed) for i in range(args.corpus)] + [load_garment(p) for p in args.real]
    rows = []
    live = Report()  # one JSON line per garment and resolution as it is measured
    with tempfile.TemporaryDirectory() as tmp:
        one(garments[0], args.resolutions[0], args, Path(tmp))  # warm-up
        for g in garments:
            for R in args.resolutions:
                rows.append(one(g, R, args, Path(tmp)))
                live[f"{g.id}@{R}"] = rows[-1]
    summary = {}
    for R in args.resolutions:
        rs = [r for r in rows if r["resolution"] == R and r["source_stitches"] > 0]
        if not rs:
            continue
        summary[str(R)] = {
            "garments": len(rs),
            "panel_iou_mean": float(np.mean([r["panel_iou_mean"] for r in rs])),
            "panel_iou_min": float(np.min([r["panel_iou_min"] for r in rs])),
            "chamfer_mm_mean": float(np.mean([r["chamfer_mm"] for r in rs])),
            "stitch_f1_1cm_mean": float(np.mean([r["stitch_f1"]["0.01"]["f1"] for r in rs])),
            "stitch_f1_2cm_mean": float(np.mean([r["stitch_f1"]["0.02"]["f1"] for r in rs])),
            "area_ratio_median": float(np.median([r["area_ratio"]["median"] for r in rs])),
            "area_ratio_p95_abs_dev": float(np.median([r["area_ratio"]["p95_abs_dev"] for r in rs])),
            "source_area_ratio_median": float(np.median([r["area_ratio_source"]["median"] for r in rs])),
            "source_area_ratio_p95_abs_dev": float(np.median([r["area_ratio_source"]["p95_abs_dev"] for r in rs])),
            "postprocess_s_mean": float(np.mean([r["postprocess_s"] for r in rs])),
            "postprocess_s_max": float(np.max([r["postprocess_s"] for r in rs])),
            "export_s_mean": float(np.mean([r["export_s"] for r in rs])),
            "postprocess_cpu_s_mean": float(np.mean([r["postprocess_cpu_s"] for r in rs])),
            "postprocess_cpu_s_max": float(np.max([r["postprocess_cpu_s"] for r in rs])),
            "export_cpu_s_mean": float(np.mean([r["export_cpu_s"] for r in rs])),
            "export_cpu_s_max": float(np.max([r["export_cpu_s"] for r in rs])),
        }
    import os

    print(json.dumps({"particle_distance": args.particle_distance, "min_angle": args.min_angle,
                      "loadavg": os.getloadavg(),
                      "summary_corpus": summary, "rows": rows}, indent=1, default=float))


if __name__ == "__main__":
    main()
