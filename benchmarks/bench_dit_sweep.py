"""Generation quality against sampling steps and guidance scale: the measurement behind the defaults.

Runs the ``evaluate`` stage (:func:`stages.evaluate.evaluate`, the same protocol as
``metrics/generation.json``) on trained checkpoints for every (steps, guidance) pair of the grid and prints
one JSON line per pair (MMD, COV, JSD of the DiT; category accuracy, length Spearman and sleeve accuracy,
guided), then the whole table. The baselines (train-copy, panel-shuffle, untrained) do not depend on
the pair; they are printed once.

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_dit_sweep.py --dit checkpoints/dit --vae checkpoints/vae \
        --garmages data/garmages [--steps 25,50,100] [--guidance 1,2,4] [--repeats 1] [--threads 1]

Cost: one evaluate run per pair (~1–2 min each on 2 idle cores at the CPU sizes).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._emit import Report  # noqa: E402
from stages.evaluate import EvaluateConfig, evaluate  # noqa: E402

KEYS = ("dit_mmd", "dit_cov", "dit_jsd", "category_accuracy_guided", "length_spearman_guided",
        "sleeve_accuracy_guided")
BASELINES = ("train_copy", "panel_shuffle", "untrained")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dit", default="checkpoints/dit")
    ap.add_argument("--vae", default="checkpoints/vae")
    ap.add_argument("--garmages", default="data/garmages")
    ap.add_argument("--steps", default="25,50,100")
    ap.add_argument("--guidance", default="1,2,4")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rep = Report()
    table = []
    for steps in [int(s) for s in a.steps.split(",")]:
        for g in [float(s) for s in a.guidance.split(",")]:
            cfg = EvaluateConfig(steps=steps, guidance=g, repeats=a.repeats, threads=a.threads, seed=a.seed)
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                r = evaluate(cfg, a.dit, a.vae, a.garmages, Path(tmp) / "out")
            m = r.figures
            if not table:
                rep["baselines"] = {b: {k: round(m[f"{b}_{k}"], 4) for k in ("mmd", "cov", "jsd")} for b in BASELINES}
            row = {"steps": steps, "guidance": g, **{k: round(float(m[k]), 4) for k in KEYS},
                   "generation_s": round(float(m["generation_seconds"]), 1), "wall_s": round(time.perf_counter() - t0, 1)}
            rep[f"steps{steps}_g{g:g}"] = row
            table.append(row)
    rep["table"] = table


if __name__ == "__main__":
    main()
