"""How far the conditioning checks can go: their noise over sampling seeds, their ceiling on real garments,
and how much of the DiT's JSD is penetration of the body (the README's "How far the conditioning checks
can go").

For every ``--dit`` folder and guidance scale: the evaluate stage's category accuracy (nearest training
garment by Chamfer, ``nn_points`` points) and sleeve accuracy (arm span vs the training threshold, 4 samples
per sleeve prompt) on each of ``--seeds``, their mean. Once: the category rule applied to the real held-out
garments over 3 point draws × ``--ceiling-points``, and the sleeve rule on the held-out tops/dresses.
With ``--body``: the share of the DiT's surface points inside the avatar (Open3D signed distance) and the
JSD / MMD / COV of the same samples after pushing those points out to 5 mm (not what the stage reports).

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_conditioning.py --dit checkpoints/dit [--dit other/dit] \
        [--guidance 2,3] [--seeds 0,1,2,3] [--ceiling-points 256,512,1000,2000] [--body]

Cost (2 AVX2 cores, the default corpus): ~25 s per seed and guidance, ~1 min per ceiling point count.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._emit import Report  # noqa: E402

SLEEVE_PROMPTS = [f"{c}, {s}" for c in ("top, regular, hip length", "dress, sheath, knee length")
                  for s in ("sleeveless", "long sleeves")]


def main() -> None:
    import torch

    from garmage import generation_metrics as gm
    from stages.evaluate import _garments, _generated_panels, _sleeve_spans
    from stages.generate import GarmentGenerator, category_of

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dit", action="append", default=None)
    ap.add_argument("--vae", default="checkpoints/vae")
    ap.add_argument("--garmages", default="data/garmages")
    ap.add_argument("--guidance", default="2")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--nn-points", type=int, default=256)
    ap.add_argument("--ceiling-points", default="256")
    ap.add_argument("--body", action="store_true")
    a = ap.parse_args()
    rep = Report()
    train, ref = _garments(a.garmages, ("train",)), _garments(a.garmages, ("val", "test"))
    caps = [r["caption"] or r["category"] for r in ref]
    train_cat = np.array([t["category"] for t in train])
    ref_cat = np.array([r["category"] for r in ref])
    prompt_cat = np.array([category_of(c) if category_of(c) != "unknown" else k for c, k in zip(caps, ref_cat)])
    sl = _sleeve_spans(train)
    thr = 0.5 * (np.median([s for c, s in sl if c == "sleeveless"]) + np.median([s for c, s in sl if c != "sleeveless"]))
    rep["sleeve_threshold_m"] = round(float(thr), 4)
    rep["sleeve_accuracy_reference"] = float(np.mean([(s > thr) == (c == "long sleeves") for c, s in _sleeve_spans(ref)]))
    for P in [int(p) for p in a.ceiling_points.split(",")]:
        accs = []
        for s in range(3):
            rng = np.random.default_rng(s)
            tn = [gm.panel_points(t["panels"], P, rng) for t in train]
            rp = [gm.panel_points(r["panels"], P, rng) for r in ref]
            accs.append(float(np.mean(train_cat[gm.chamfer_matrix(rp, tn).argmin(1)] == ref_cat)))
        rep[f"category_accuracy_reference_{P}pts"] = [round(x, 3) for x in accs]
    nn_rng = np.random.default_rng(7)
    train_nn = [gm.panel_points(t["panels"], a.nn_points, nn_rng) for t in train]
    truth = np.array([p.endswith("long sleeves") for p in SLEEVE_PROMPTS for _ in range(4)])
    for dit in a.dit or ["checkpoints/dit"]:
        gen = GarmentGenerator.from_dirs(dit, a.vae)

        def sample(prompts, seed, g):
            emb = gen.encode(prompts)
            with torch.no_grad():
                return gen.to_garments(gen.sample_tokens(emb.tokens, emb.mask, len(prompts), seed=seed, steps=25,
                                                         guidance=g))

        for g in [float(x) for x in a.guidance.split(",")]:
            ca, sa = [], []
            for seed in [int(s) for s in a.seeds.split(",")]:
                pts = [gm.panel_points(_generated_panels(x), a.nn_points, nn_rng) for x in sample(caps, seed, g)]
                nearest = gm.chamfer_matrix([p if len(p) else np.zeros((1, 3)) for p in pts], train_nn).argmin(1)
                ca.append(float(np.mean(train_cat[nearest] == prompt_cat)))
                sg = sample([p for p in SLEEVE_PROMPTS for _ in range(4)], 200 + seed, g)
                span = np.array([gm.arm_span(np.concatenate(_generated_panels(x) or [np.zeros((1, 3))])) for x in sg])
                sa.append(float(np.mean((span > thr) == truth)))
            rep[f"{dit}_g{g:g}"] = {"category": [round(x, 3) for x in ca], "category_mean": round(float(np.mean(ca)), 3),
                                    "sleeve": [round(x, 3) for x in sa], "sleeve_mean": round(float(np.mean(sa)), 3)}
        if a.body:
            from garmage.synthetic.body import get_body

            body = get_body()
            rng = np.random.default_rng(0)
            ref_pts = [gm.panel_points(r["panels"], 2000, rng) for r in ref]
            allref = np.concatenate(ref_pts)
            lo, hi = allref.min(0), allref.max(0)
            lo, hi = lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)
            R = gm.occupancy(ref_pts, lo, hi, 28)
            panels = [_generated_panels(x) for x in sample(caps, 0, float(a.guidance.split(",")[0]))]

            def push(p, off=0.005):
                sd, cp = body.signed_distance(p, with_closest=True)
                bad = sd < off
                v = p[bad] - cp[bad]
                d = np.where(sd[bad, None] < 0, -v, v) / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
                q = p.copy()
                q[bad] = cp[bad] + d * off
                return q

            for name, fix in (("raw", False), ("pushed_out_5mm", True)):
                sets = [gm.panel_points([push(p) for p in g] if fix else g, 2000, np.random.default_rng(1))
                        for g in panels]
                allp = np.concatenate(sets)
                mmd, cov = gm.mmd_cov(gm.chamfer_matrix(sets, ref_pts))
                rep[f"{dit}_{name}"] = {"inside_body": round(float(np.mean(body.signed_distance(allp) < 0)), 3),
                                        "jsd": round(gm.jsd(gm.occupancy(sets, lo, hi, 28), R), 3),
                                        "mmd": round(mmd * 1e3, 2), "cov": round(cov * 100, 1)}
            ref_all = np.concatenate(ref_pts)
            rep["reference_inside_body"] = round(float(np.mean(body.signed_distance(ref_all) < 0)), 3)


if __name__ == "__main__":
    main()
