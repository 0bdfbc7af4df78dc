"""How VAE quality grows with the budget: the default ``train_vae`` stage at k x its step count; prints JSON.

    python benchmarks/bench_vae_budget.py [--garmages data/garmages] [--scale 1 3] [--params params.yaml]

Runs the stage exactly as ``dvc repro`` does (``params.yaml``'s ``train_vae`` section) with ``train.steps``
multiplied by each ``--scale``, into a temporary folder, and prints each row as it is measured: held-out
figures (mask IoU, Chamfer / RMSE in mm, full and silhouette-only input), steps and seconds. Needs the
default run's Garmages (``dvc repro rasterize``). It answers "what would the targets take" on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from stages.params import load_params
    from stages.train_vae import train_vae

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garmages", default=str(ROOT / "data" / "garmages"))
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    ap.add_argument("--scale", type=float, nargs="+", default=[1.0, 3.0])
    args = ap.parse_args()
    base = load_params(args.params).train_vae
    rows = []
    for k in args.scale:
        cfg = dataclasses.replace(base, train=dataclasses.replace(base.train, steps=int(base.train.steps * k)))
        with tempfile.TemporaryDirectory() as tmp:
            rep = train_vae(cfg, args.garmages, Path(tmp) / "vae")
        f = rep.figures
        row = {"scale": k, "steps": f["steps"], "train_seconds": round(f["train_seconds"], 1),
               **{key: round(f[f"val_{key}"], 4) for key in ("iou", "chamfer_mm", "rmse_mm", "sil_iou", "sil_chamfer_mm",
                                                              "sil_rmse_mm")}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"budget_scaling": rows}))


if __name__ == "__main__":
    main()
