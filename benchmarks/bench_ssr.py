"""Simulation success rate (SSR): Garmage initialisation (a) vs rigid placement (b), same solver settings.

For >= 50 garments with ground-truth Garmages (the held-out ``test`` and ``val`` splits first, then ``train``
garments to reach ``--garments``): reconstruct each at the coarse particle distance with its ground-truth
stitches (:func:`garmage.postprocess.assemble.reconstruct`), drape it with newton's Style3D solver from
(a) its Garmage 3D and (b) a GarmentCode-style rigid placement (:mod:`garmage.simulate`), and run the
success checks. Prints one JSON line per drape (particles, wall seconds, failed checks) and the summary:
SSR (a) and (b), per-check failure counts, particles and seconds per garment. The paper reports 91.41 %
(Garmage init) vs 59.38 % (rigid placement) with Style3D's commercial simulator at 6 mm.

Run: ``PYTHONPATH=. python benchmarks/bench_ssr.py [--garments 50 --garmages data/garmages --frames 30]
[--jigsaw checkpoints/jigsaw] [--inits garmage] [--generated outputs/generate]`` (``--jigsaw``: the predicted
stitches instead of the ground truth's; ``--generated``: generated ``garment.obj`` files instead of Garmages).
(warp's kernels compile once into ``WARP_CACHE_PATH`` = ``.state/warp`` of the checkout, via ``tasks.env``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the checkout's .state/warp)
from benchmarks._emit import Report


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--garmages", default="data/garmages")
    ap.add_argument("--garments", type=int, default=50)
    ap.add_argument("--particle-distance", type=float, default=0.03)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", default="", help="also write the report (JSON) here")
    ap.add_argument("--jigsaw", default="", help="a train_jigsaw output folder: stitch every garment with the "
                    "Jigsaw's predicted stitches (on its ground-truth Garmage) instead of the ground truth's")
    ap.add_argument("--inits", default="garmage,rigid", help="comma-separated initialisations to drape")
    ap.add_argument("--generated", default="", help="a generate output folder: drape its <garment>/garment.obj "
                    "files instead (coarsened as the simulate stage does; stitches = the Jigsaw's, in the file)")
    ap.add_argument("--stretch-ke", type=float, default=0.0,
                    help="weft/warp stretch stiffness (shear = a tenth of it); 0 = SolverSettings' default")
    ap.add_argument("--resolve-clearance", type=float, default=None,
                    help="particles starting inside the body moved this far out first (m); default: params.yaml's")
    args = ap.parse_args()

    from garmage.postprocess.assemble import reconstruct
    from garmage.shards import GarmageDataset
    from garmage.simulate import SolverSettings, simulate_garment, ssr
    from garmage.synthetic.body import get_body

    if args.generated:
        from pathlib import Path

        from garmage.io.obj import read_obj
        from garmage.simulate.remesh import coarsen

        objs = {p.parent.name: p for p in sorted(Path(args.generated).glob("*/garment.obj"))}
        ids, held, ds = list(objs)[:args.garments], set(objs), None
    else:
        ds = GarmageDataset(args.garmages)
        ids = (ds.ids("test") + ds.ids("val") + ds.ids("train"))[:args.garments]
        held = set(ds.ids("test") + ds.ids("val"))
    body = get_body()
    inits = tuple(x for x in args.inits.split(",") if x)
    model = None
    if args.jigsaw:
        from stages.train_jigsaw import decode_config, load_jigsaw, stitch_garmage

        model, decode = load_jigsaw(args.jigsaw), decode_config(args.jigsaw)
    settings = SolverSettings(frames=args.frames)
    if args.stretch_ke > 0:
        from dataclasses import replace

        settings = replace(settings, tri_aniso_ke=(args.stretch_ke, args.stretch_ke, args.stretch_ke / 10.0))
    if args.resolve_clearance is None:
        from stages.params import load_params

        resolve = load_params("params.yaml").simulate.resolve_clearance
    else:
        resolve = args.resolve_clearance
    rep = Report()
    rep["resolve_clearance_m"] = resolve
    rows: list[dict] = []
    t0 = time.perf_counter()
    for gid in ids:
        a = time.perf_counter()
        if ds is None:          # a generated garment: its own 3D, its own (predicted) stitches
            g = coarsen(read_obj(objs[gid]), args.particle_distance, 25.0)
        else:
            G = ds.get(gid).garmage
            st = None
            if model is not None:   # the Jigsaw's stitches replace the ground truth's
                st, _, _ = stitch_garmage(model, G.images, G.bbox, decode)
            g = reconstruct(G, st, particle_distance=args.particle_distance, min_angle=25.0).garment
        t_rec = time.perf_counter() - a
        for init in inits:
            r = simulate_garment(g, init, body=body, settings=settings, resolve_clearance=resolve)
            s = r.summary()
            row = {"garment": gid, "split": ("generated" if ds is None else "heldout") if gid in held else "train",
                   "category": g.meta.category,
                   "init": init, "particles": s["particles"], "success": s["success"], "failed": s["failed"],
                   "seconds": round(s["seconds"]["total_s"] + (t_rec if init == "garmage" else 0.0), 3),
                   "simulate_s": s["seconds"]["simulate_s"],
                   "max_penetration_mm": round(s["measures"].get("max_penetration_mm", float("nan")), 2),
                   "centroid_drop_m": round(s["measures"].get("centroid_drop_m", float("nan")), 4),
                   "support_drop_m": round(s["measures"].get("support_drop_m", float("nan")), 4),
                   "seam_stretch": round(s["measures"].get("seam_stretch", float("nan")), 3),
                   "resolved_particles": s["measures"].get("resolved_particles", 0)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    by = {i: [r for r in rows if r["init"] == i] for i in inits}
    rep["garments"] = len(ids)
    rep["heldout_garments"] = sum(1 for g in ids if g in held)
    rep["particle_distance_m"] = args.particle_distance
    rep["frames"] = args.frames
    rep["tri_aniso_ke"] = list(settings.tri_aniso_ke)
    rep["stitches"] = f"jigsaw {args.jigsaw}" if model is not None else "ground truth"
    for i, key in (("garmage", "ssr_garmage_init"), ("rigid", "ssr_rigid_placement")):
        if i in by:
            rep[key] = ssr(by[i])
    rep["ssr_heldout_only"] = {i: ssr([r for r in by[i] if r["split"] == "heldout"]) for i in by} if ds is not None else None
    rep["failures_by_check"] = {i: {c: sum(c in r["failed"] for r in by[i]) for c in
                                    ("penetration", "seams", "slide", "self_intersection", "finite")} for i in by}
    rep["ssr_by_category"] = {i: {c: ssr([r for r in by[i] if r["category"] == c])
                                  for c in sorted({r["category"] for r in by[i]})} for i in by}
    rep["particles_mean"] = float(np.mean([r["particles"] for r in rows]))
    rep["particles_range"] = [int(min(r["particles"] for r in rows)), int(max(r["particles"] for r in rows))]
    rep["seconds_per_drape_mean"] = {i: float(np.mean([r["seconds"] for r in by[i]])) for i in by}
    rep["wall_seconds_total"] = time.perf_counter() - t0
    rep["paper"] = {"ssr_garmage_init": 0.9141, "ssr_rigid_placement": 0.5938}
    if args.out:
        from garmage.io.atomic import atomic_write_json

        atomic_write_json(args.out, {**rep, "rows": rows})


if __name__ == "__main__":
    main()
