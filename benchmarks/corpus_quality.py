"""Quality of the procedural corpus on given seeds: the figures of ``garmage.synthetic.checks.quality``.

Prints one JSON object: per-garment p95 |2D/3D area ratio - 1| (median, worst), median ratio, min angle and
min area over all triangles, bad triangles (and the labels of panels holding one), compressed / stretched
area fractions, class counts, panels and seams per garment, categories, caption mismatches, redraws, wall
and CPU seconds per garment, and the worst panels by label.
Run: ``python benchmarks/corpus_quality.py --seeds 1234 98765 4242 --n 40 [--procs 2]``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _one(args):
    from garmage.mesh import triangle_areas_2d, triangle_areas_3d
    from garmage.synthetic import generate_garment
    from garmage.synthetic.checks import caption_mismatches, quality, triangle_quality

    i, seed = args
    t, c = time.perf_counter(), time.process_time()
    g = generate_garment(i, seed)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    q = quality(g)
    per_panel = []
    for p in g.panels:
        a2 = triangle_areas_2d(p.uv, p.faces)
        a3 = triangle_areas_3d(p.xyz, p.faces)
        ang, _ = triangle_quality(p.uv, p.faces)
        r = a2 / np.maximum(a3, 1e-15)
        per_panel.append((p.label, p.id, float(np.percentile(np.abs(r - 1), 95)), float(a2.sum() / a3.sum()),
                          float(ang.min()), float(a2.min() * 1e6)))
    return {"id": g.id, "category": g.meta.category, "caption": g.meta.caption, "labels": g.labels, "q": q,
            "seconds": dt, "cpu_seconds": dc, "redrawn": int(g.meta.attributes.get("redrawn", 0)),
            "mismatch": caption_mismatches(g), "per_panel": per_panel}


def summarise(items: list[dict]) -> dict:
    from garmage.garment import PANEL_CLASSES

    Q = {k: np.array([it["q"][k] for it in items]) for k in items[0]["q"]}
    tri = Q["triangles"].sum()
    lab = Counter(l for it in items for l in it["labels"])
    worst = defaultdict(list)
    for it in items:
        for (l, pid, p95, tot, ang, ar) in it["per_panel"]:
            worst[l].append(p95)
    out = {
        "garments": len(items),
        "ratio_dev_p95_per_garment": {"median": float(np.median(Q["ratio_dev_p95"])),
                                      "worst": float(Q["ratio_dev_p95"].max()),
                                      "above_0.15": int((Q["ratio_dev_p95"] > 0.15).sum())},
        "ratio_median_of_garment_medians": float(np.median(Q["ratio_median"])),
        "min_angle_deg": float(Q["min_angle_deg"].min()),
        "min_area_mm2": float(Q["min_area_mm2"].min()),
        "bad_triangles": int(Q["bad_triangles"].sum()), "triangles": int(tri),
        "compressed_frac_area": float((Q["compressed_frac"] * Q["triangles"]).sum() / tri),
        "stretched_frac_area": float((Q["stretched_frac"] * Q["triangles"]).sum() / tri),
        "panels": {"mean": float(Q["panels"].mean()), "std": float(Q["panels"].std()),
                   "min": int(Q["panels"].min()), "max": int(Q["panels"].max())},
        "seams": {"mean": float(Q["seams"].mean()), "std": float(Q["seams"].std())},
        "vertices": {"mean": float(Q["vertices"].mean()), "std": float(Q["vertices"].std())},
        "categories": dict(Counter(it["category"] for it in items)),
        "class_counts": {c: lab.get(c, 0) for c in PANEL_CLASSES},
        "classes_present": sum(1 for c in PANEL_CLASSES if lab.get(c)),
        "caption_mismatch_garments": sum(1 for it in items if it["mismatch"]),
        "caption_mismatch_examples": [(it["id"], it["mismatch"]) for it in items if it["mismatch"]][:6],
        "redraw_rate": float(np.mean([it["redrawn"] > 0 for it in items])),
        "seconds_per_garment": float(np.mean([it["seconds"] for it in items])),
        # CPU time of the generating process (one core; honest under contention, unlike wall time)
        "cpu_seconds_per_garment": float(np.mean([it.get("cpu_seconds", np.nan) for it in items])),
        "bad_triangles_by_label": dict(Counter(l for it in items for (l, _, _, _, ang, ar) in it["per_panel"]
                                               if ang < 5.0 or ar < 0.5)),
        "p95_by_label": {l: {"median": float(np.median(v)), "max": float(np.max(v)), "n": len(v),
                             "above_0.15": int((np.array(v) > 0.15).sum())} for l, v in sorted(worst.items())},
        "worst_garments": sorted(((it["id"], it["category"], round(it["q"]["ratio_dev_p95"], 3)) for it in items),
                                 key=lambda x: -x[2])[:8],
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1234, 98765, 4242])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--procs", type=int, default=1)
    ap.add_argument("--dump", default="")
    args = ap.parse_args()
    jobs = [(i, s) for s in args.seeds for i in range(args.start, args.start + args.n)]
    if args.procs > 1:
        with ProcessPoolExecutor(args.procs) as ex:
            items = list(ex.map(_one, jobs, chunksize=2))
    else:
        items = [_one(j) for j in jobs]
    if args.dump:
        with open(args.dump, "w") as f:
            json.dump(items, f)
    print(json.dumps(summarise(items), indent=1))


if __name__ == "__main__":
    main()
