"""The evaluate stage's Chamfer cost: the full matrix against the branch-and-bound nearest search.

On a default run's ``data/garmages``: the held-out reference set (val + test) against ``--sets`` draws of as
many random training garments (the train-copy baseline's sets), ``--points`` per garment, timed both ways
(:func:`garmage.generation_metrics.chamfer_matrix` + ``mmd_cov`` vs
:func:`~garmage.generation_metrics.chamfer_nearest` and its ``mmd_cov``),
the MMD / COV of both (equal), and the share of pairs the search completed; then the category check's
nearest-training-garment search (256 points, rows only).

Run: ``PYTHONPATH=. python benchmarks/bench_chamfer.py [--garmages data/garmages] [--points 2000] [--sets 3]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks._emit import Report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--garmages", default="data/garmages")
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--sets", type=int, default=3)
    args = ap.parse_args()

    from garmage import generation_metrics as gm
    from stages.evaluate import _garments

    train, ref = _garments(args.garmages, ("train",)), _garments(args.garmages, ("val", "test"))
    rng = np.random.default_rng(0)
    R = [gm.panel_points(r["panels"], args.points, rng) for r in ref]
    rep = Report()
    rep["garments"] = {"train": len(train), "reference": len(ref), "points": args.points}
    t_full = t_near = 0.0
    for s in range(args.sets):
        G = [gm.panel_points(train[i]["panels"], args.points, rng) for i in rng.integers(0, len(train), len(ref))]
        t = time.perf_counter()
        full = gm.mmd_cov(gm.chamfer_matrix(G, R))
        t_full += time.perf_counter() - t
        t = time.perf_counter()
        c = gm.chamfer_nearest(G, R)
        near = c.mmd_cov()
        t_near += time.perf_counter() - t
        rep[f"set {s}"] = {"mmd_full": full[0], "mmd_nearest": near[0], "cov_full": full[1], "cov_nearest": near[1],
                           "equal": full == near, "evaluated": round(c.evaluated, 3)}
    rep["mmd_cov seconds per set"] = {"full_matrix": round(t_full / args.sets, 2), "nearest": round(t_near / args.sets, 2)}
    tn = [gm.panel_points(t["panels"], 256, rng) for t in train]
    G = [gm.panel_points(r["panels"], 256, rng) for r in ref]
    t = time.perf_counter()
    a = gm.chamfer_matrix(G, tn).argmin(1)
    t1 = time.perf_counter() - t
    t = time.perf_counter()
    c = gm.chamfer_nearest(G, tn, cols=False)
    t2 = time.perf_counter() - t
    rep["nearest training garment (256 points)"] = {"full_matrix_s": round(t1, 2), "nearest_s": round(t2, 2),
                                                    "equal": bool(np.array_equal(a, c.row_arg)),
                                                    "evaluated": round(c.evaluated, 4)}


if __name__ == "__main__":
    main()
