"""GarmageJigsaw decoding choices on a trained checkpoint: the weak-pair count, the classifier threshold and the
seam refinement.

For the default run's ``checkpoints/jigsaw`` (no training): the val and test garments as VAE round trips
(the stage's :func:`stages.train_jigsaw.noisy_garment`), predicted once per classifier threshold, then every
``min_pair_points`` of the grid applied, without and with ``seam_refine``
(:func:`stages.train_jigsaw.prediction_counts`, the stage's own counting) — CP, CR, AMD, tACC / tP
(paper-compatible), strict panel precision / recall / F1, stitch F1. The
stage tunes ``min_pair_points`` on the val rows' panel F1 (``train_jigsaw.min_pair_grid``); this shows what
the test rows do across the grid and why no classifier threshold meets CP >= 0.95 and CR >= 0.90 together.

Run: ``PYTHONPATH=. python benchmarks/bench_jigsaw_decode.py --art ART [--kind roundtrip]
[--thresholds 0.5,0.6,0.7,0.8] [--grid 0,2,4,6,8,10,12,16,20,24]`` (``ART`` holds ``data/garmages``,
``checkpoints/vae`` and ``checkpoints/jigsaw`` of a ``dvc repro``).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from benchmarks._emit import Report

COLUMNS = ("CP", "CR", "AMD_mm", "AMD_coverage", "tACC_paper", "tP_paper", "panel_precision", "panel_recall", "panel_f1", "stitch_f1")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--art", default=".", help="folder with data/garmages, checkpoints/vae and checkpoints/jigsaw")
    ap.add_argument("--params", default="params.yaml", help="the train_jigsaw section of these params")
    ap.add_argument("--kind", default="roundtrip", help="clean | roundtrip | silhouette")
    ap.add_argument("--thresholds", default="0.5,0.6,0.7,0.8", help="classifier thresholds")
    ap.add_argument("--grid", default="0,2,4,6,8,10,12,16,20,24", help="min_pair_points values")
    args = ap.parse_args()

    import torch

    from garmage.sewing_metrics import aggregate_sewing_metrics
    from garmage.shards import GarmageDataset
    from models.jigsaw import GarmageJigsaw, jigsaw_config
    from stages import train_jigsaw as tj
    from stages.params import load_params
    from stages.train_vae import load_vae, set_threads

    art = Path(args.art)
    cfg = load_params(args.params).train_jigsaw
    set_threads(cfg.threads)
    ds = GarmageDataset(art / "data/garmages")
    vae = load_vae(art / "checkpoints/vae")
    model = GarmageJigsaw(jigsaw_config(cfg.size, features=cfg.features))
    model.load_state_dict(torch.load(art / "checkpoints/jigsaw/model.pt", map_location="cpu"))
    model.eval()
    splits = {"val": ds.ids("val")[:cfg.val_garments], "test": ds.ids("test")[:cfg.test_garments or None]}
    rep = Report()
    t0 = time.perf_counter()
    for split, ids in splits.items():
        pts = [tj.noisy_garment(vae, g, args.kind, cfg)
               for g in tj.load_split(art / "data/garmages", split, ids, images=True)]
        for thr in (float(x) for x in args.thresholds.split(",")):
            c = replace(cfg, cls_threshold=thr)
            preds = tj.model_predictions(model, pts, c.decode(0), "cpu")
            for k in (int(x) for x in args.grid.split(",")):
                for refine in (False, True):
                    m = aggregate_sewing_metrics(tj.prediction_counts(preds, pts, c, k, refine))
                    rep[f"{split} cls_threshold={thr} min_pair_points={k} seam_refine={int(refine)}"] = {
                        col: round(float(m[col]), 4) for col in COLUMNS if col in m}
    rep["seconds"] = round(time.perf_counter() - t0, 1)


if __name__ == "__main__":
    main()
