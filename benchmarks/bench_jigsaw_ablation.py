"""GarmageJigsaw's input-feature ablation (paper Table "Ablation study on sewing relationship recovery").

Trains the default run's Jigsaw three times — ``features`` = ``both`` (3D + 2D encoders, the paper's model),
``3d`` and ``2d`` (one encoder of the same total width; ``2d`` sees no 3D at all, so the 3D-distance
affinity term and the cross-panel neighbours are off for it) — with the ``train_jigsaw`` stage itself
(:func:`stages.train_jigsaw.train_jigsaw`: the same steps, augmentations, val selection and evaluation), and
prints, for each input kind (clean Garmages, VAE round trips, silhouette-only round trips), the model rows
and the mutual-nearest-neighbour baseline: CP, CR, AMD (mm) and its coverage, tACC / tP (paper-compatible),
panel F1 (strict) and point-level stitch F1 at the stage's 3D tolerance. The stitch decoder's 120 mm length
filter (post-processing, not an input feature) stays on for every variant.

Run: ``PYTHONPATH=. python benchmarks/bench_jigsaw_ablation.py --art ART [--features both,3d,2d]
[--test-garments 0] [--steps 60] [--out DIR]`` (``ART`` holds ``data/garmages`` and ``checkpoints/vae``
of a ``dvc repro``; ``--test-garments 0`` = the whole test split, the default run uses 10).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from benchmarks._emit import Report

COLUMNS = ("CP", "CR", "AMD_mm", "AMD_coverage", "tACC_paper", "tP_paper", "panel_f1", "stitch_f1")


def row(m: dict) -> dict:
    """The table's columns of :func:`garmage.sewing_metrics.aggregate_sewing_metrics` (nan: undefined)."""
    return {k: (round(float(m[k]), 4) if k in m else None) for k in COLUMNS}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--art", default=".", help="folder with data/garmages and checkpoints/vae")
    ap.add_argument("--params", default="params.yaml", help="the train_jigsaw section of these params is the base")
    ap.add_argument("--features", default="both,3d,2d")
    ap.add_argument("--test-garments", type=int, default=-1, help="-1 = as params; 0 = the whole test split")
    ap.add_argument("--steps", type=int, default=0, help="training steps (0 = as params)")
    ap.add_argument("--train-kinds", default="", help="comma-separated training input kinds (default: as params)")
    ap.add_argument("--out", default="", help="keep each variant's checkpoint folder and report.json here")
    args = ap.parse_args()

    from stages.params import load_params
    from stages.train_jigsaw import KINDS, train_jigsaw

    base = load_params(args.params).train_jigsaw
    if args.test_garments >= 0:
        base = replace(base, test_garments=args.test_garments)
    if args.steps:
        base = replace(base, train=replace(base.train, steps=args.steps))
    if args.train_kinds:
        base = replace(base, train_kinds=tuple(args.train_kinds.split(",")))
    base = replace(base, train=replace(base.train, max_seconds=1e9))      # step-bound: equal training
    art = Path(args.art)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_jigsaw_ablation-"))
    out.mkdir(parents=True, exist_ok=True)
    rep = Report()
    table: dict[str, dict] = {}
    for feat in [f for f in args.features.split(",") if f]:
        t0 = time.perf_counter()
        r = train_jigsaw(replace(base, features=feat), art / "data/garmages", art / "checkpoints/vae", out / feat)
        met = r.info["metrics"]
        for kind in KINDS:
            table.setdefault(kind, {})[feat] = row(met[kind]["model"])
            table[kind]["baseline"] = {**row(met[kind]["baseline"]), "max_dist_m": met[kind]["baseline_max_dist_m"]}
        rep[feat] = {"seconds": round(time.perf_counter() - t0, 1), "steps": r.figures["steps"],
                     "val_loss_best": round(r.figures["val_loss_best"], 4),
                     "parameters": int(sum(p.numel() for p in r.info["model"].parameters())),
                     **{kind: table[kind][feat] for kind in KINDS}}
    rep["baseline"] = {kind: table[kind]["baseline"] for kind in KINDS}
    (out / "report.json").write_text(json.dumps(table, indent=1))
    print(json.dumps({"table": table, "out": str(out)}))


if __name__ == "__main__":
    main()
