"""Raw sewing pattern -> garment and progressive editing (paper §6) on held-out garments, with baselines.

Pattern -> garment, on every ``val`` + ``test`` garment of ``data/garmages`` (its flat pattern read from
``data/garments/raw/<id>.obj`` by its ``vt`` alone, so no 3D enters), per method:

* ``pattern`` — D and silhouette Z₀ known, the DiT generates B, no prompt (unconditional branch);
* ``pattern_caption`` — the same, guided by the garment's caption;
* ``pattern_gt_box`` — the decoded silhouette latents placed with the ground-truth B (what a perfect B
  would give: the error left is the VAE's, from the silhouette alone);
* ``rigid`` — GarmentCode-style rigid placement by label (:mod:`garmage.rigid_placement`, templates fitted
  on the training garments);
* ``dit_caption`` / ``dit_uncond`` — the DiT without the pattern (caption-guided / unconditional);
* ``pattern_dit`` / ``pattern_dit_caption`` — our addition: the DiT fine-tuned to denoise the unknown part
  given the known part clean (``--finetune SECONDS`` here on the train split with its captions, or
  ``--pattern-dit DIR`` from ``garmage pattern-dit``), without / with the caption.

Figures: 3D Chamfer (mm; ``garmage.metrics.chamfer_distance`` on 2,000 points per garment spread over its
panels; ground truth = the Garmage's touched pixels), per-panel B error (mm: bbox centre distance and
half-extent distance; pattern and rigid methods have panel ``i`` = pattern panel ``i``, the DiT baselines
are Hungarian-matched on D ⊕ B and also report the panel-count error).

Editing, on the same garments: sleeve edits (a sleeved top / dress / jacket -> "sleeveless", a sleeveless
one -> "long sleeves"; kept = the non-sleeve, non-cuff panels) and length edits (dress / skirt mini or knee
-> "maxi length", midi or maxi -> "mini length"; kept = the panels that are not skirt / hem panels), each
by three keep rules: ``given`` (the label-marked panels), ``similar`` (the paper's rule, D ⊕ B within
``--tol``) and ``regenerate`` (nothing kept: plain generation with the new prompt), and ``given_pattern_dit``
(the label-marked panels, sampled by the fine-tuned DiT with the kept panels clean). Figures: kept panels'
movement (max |Δ D, B| in mm and max decoded-point displacement, mm; the tolerance is 0.01 mm), the
success of the geometric checks of ``stages/evaluate.py`` (sleeve presence by arm span against the
midpoint of the training medians; hem height moved by >= 5 cm the right way) and the category of the
nearest training garment.

The embedded GarmentCode samples (``garmage/data/garmentcode``, no ground-truth 3D): a picture of
GarmentCode's own rigid placement next to ours (with and without a category prompt) and the Chamfer
between them.

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_pattern.py --art DIR --out /tmp/bench_pattern [--limit N]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks._emit import Report  # noqa: E402

SLEEVE_LABELS = ("sleeve", "cuff")
SKIRT_LABELS = ("skirt_pant_front", "skirt_pant_back", "skirt_pant_side", "hem")
CAT_TAG = {"tops": "top", "dresses": "dress", "skirts": "skirt", "pants": "pants", "outerwear": "jacket"}


def gt_panels(arr) -> list[np.ndarray]:
    from garmage.decode import image_points
    from garmage.garmage_image import TOUCHED

    return [image_points(im, bb, threshold=TOUCHED) for im, bb in zip(arr["images"], arr["bbox"])]


def gen_panels(g) -> list[np.ndarray]:
    from garmage.decode import image_points
    from garmage.garmage_image import INSIDE

    return [image_points(im, bb, threshold=INSIDE) for im, bb in zip(g["images"], g["bbox"])]


def cd_mm(a: list[np.ndarray], b: list[np.ndarray], rng) -> float:
    from garmage.generation_metrics import panel_points
    from garmage.metrics import chamfer_distance

    pa, pb = panel_points(a, 2000, rng), panel_points(b, 2000, rng)
    return 1e3 * chamfer_distance(pa if len(pa) else np.zeros((1, 3)), pb if len(pb) else np.zeros((1, 3)))


def box_err(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Mean centre and half-extent distances (mm) of corresponding boxes (P, 6)."""
    return (1e3 * float(np.linalg.norm(pred[:, :3] - gt[:, :3], axis=1).mean()),
            1e3 * float(np.linalg.norm(pred[:, 3:] - gt[:, 3:], axis=1).mean()))


def matched_box_err(g, dims, bbox) -> tuple[float, float, int]:
    from models.inpaint import match_panels

    a = np.c_[g["dims"], g["bbox"]]
    b = np.c_[dims, bbox]
    r, c, _ = match_panels(a, b)
    ce, se = box_err(a[r, 2:], b[c, 2:])
    return ce, se, abs(len(a) - len(b))


def replace_tag(caption: str, pred, new: str) -> str:
    tags = [t.strip() for t in caption.split(",")]
    out, done = [], False
    for t in tags:
        if pred(t):
            if not done:
                out.append(new)
                done = True
        else:
            out.append(t)
    if not done:
        out.insert(min(2, len(out)), new)
    return ", ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--art", default=".", help="folder with checkpoints/ and data/ (default: this checkout)")
    ap.add_argument("--out", default="/tmp/bench_pattern", help="pictures and report.json")
    ap.add_argument("--limit", type=int, default=0, help="held-out garments to use (0 = all val + test)")
    ap.add_argument("--steps", type=int, default=25, help="DDIM steps (evaluate's default, 25)")
    ap.add_argument("--finetune", type=float, default=0.0, help="fine-tune a pattern DiT for this many seconds")
    ap.add_argument("--pattern-dit", help="an existing pattern DiT folder (garmage pattern-dit)")
    ap.add_argument("--finetune-text", action="store_true",
                    help="with --finetune: also train caption conditions and editing masks (data/text)")
    ap.add_argument("--no-edit", action="store_true", help="skip the editing part")
    ap.add_argument("--guidance", type=float, default=2.0)
    ap.add_argument("--tol", type=float, default=0.05, help="similarity of the paper's keep rule, m")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    art, out = Path(args.art), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from garmage import generation_metrics as gm
    from garmage.garmage_image import INSIDE
    from garmage.io.flat_pattern import read_flat_pattern
    from garmage.io.obj import read_obj
    from garmage.metrics import sample_mesh_surface
    from garmage.modalities.preview import palette, project_points, write_png
    from garmage.rigid_placement import fit_templates, place_panel
    from garmage.shards import GarmageDataset
    from models.inpaint import raw_tokens, garmage_latents
    from stages.generate import GarmentGenerator, category_of
    from stages.pattern import edit_garment, pattern_garments

    rep = Report()
    t0 = time.perf_counter()
    gen = GarmentGenerator.from_dirs(art / "checkpoints/dit", art / "checkpoints/vae")
    ds = GarmageDataset(art / "data/garmages")
    raw_dir = art / "data/garments/raw"
    names = ["images", "bbox", "dims", "labels", "meta"]
    train = list(ds.iter_arrays("train", names=names))
    held = list(ds.iter_arrays("val", names=names)) + list(ds.iter_arrays("test", names=names))
    if args.limit:
        held = held[: args.limit]
    tpl = fit_templates((p.id, p.label, p.uv, p.xyz, p.warp) for gid, _ in train for p in read_obj(raw_dir / f"{gid}.obj").panels)
    rep["setup"] = {"train": len(train), "held_out": len(held), "templates": len(tpl.centre),
                    "steps": args.steps, "seconds": round(time.perf_counter() - t0, 1)}
    pgen = None
    if args.pattern_dit:
        pgen = GarmentGenerator.from_dirs(args.pattern_dit, art / "checkpoints/vae")
    elif args.finetune > 0:
        from models.train import TrainConfig
        from stages.pattern import dataset_training_data, finetune_known, save_pattern_dit

        t = time.perf_counter()
        data = dataset_training_data(gen, art / "data/garmages", art / "data/text" if args.finetune_text else None)
        cfg = TrainConfig(steps=100000, max_seconds=args.finetune, lr=1e-3, batch_size=32, warmup_steps=20,
                          ema_decay=0.0, precision="fp32", progress=False, val_every=0, checkpoint_every=0)
        model, res = finetune_known(gen, data, cfg, warn=lambda m: print(json.dumps({"warning": m}), flush=True))
        save_pattern_dit(gen, model, art / "checkpoints/dit", out / "pattern_dit", {"seconds": args.finetune})
        pgen = GarmentGenerator.from_dirs(out / "pattern_dit", art / "checkpoints/vae")
        rep["finetune"] = {"seconds": round(time.perf_counter() - t, 1), "garments": int(len(data["tokens"])), "steps": res.step,
                           "loss_first": float(res.history[0]["loss"]) if getattr(res, "history", None) else None,
                           "loss_last": float(res.history[-1]["loss"]) if getattr(res, "history", None) else None}

    # ------------------------------------------------------------------ pattern -> garment
    rng = np.random.default_rng(0)
    rows: dict[str, dict[str, list[float]]] = {}
    pics = []

    def add(method: str, **kw: float) -> None:
        for k, v in kw.items():
            rows.setdefault(method, {}).setdefault(k, []).append(float(v))

    t_pat = []
    for gi, (gid, arr) in enumerate(held):
        meta = json.loads(str(arr["meta"]))
        cap = meta.get("caption", "")
        pat = read_flat_pattern(raw_dir / f"{gid}.obj")
        P = len(pat.panels)
        gt = gt_panels(arr)
        t = time.perf_counter()
        res = pattern_garments(gen, pat, None, seed=gi, steps=args.steps)
        t_pat.append(time.perf_counter() - t)
        g0 = res.garments[0]
        g1 = pattern_garments(gen, pat, cap, seed=gi, steps=args.steps, guidance=args.guidance).garments[0]
        for name, g in (("pattern", g0), ("pattern_caption", g1)):
            ce, se = box_err(g["bbox"], arr["bbox"])
            add(name, chamfer_mm=cd_mm(gen_panels(g), gt, rng), centre_mm=ce, half_extent_mm=se)
        if pgen is not None:
            gp = pattern_garments(pgen, pat, None, seed=gi, steps=args.steps).garments[0]
            ce, se = box_err(gp["bbox"], arr["bbox"])
            add("pattern_dit", chamfer_mm=cd_mm(gen_panels(gp), gt, rng), centre_mm=ce, half_extent_mm=se)
            gq = pattern_garments(pgen, pat, cap, seed=gi, steps=args.steps, guidance=args.guidance).garments[0]
            ce, se = box_err(gq["bbox"], arr["bbox"])
            add("pattern_dit_caption", chamfer_mm=cd_mm(gen_panels(gq), gt, rng), centre_mm=ce, half_extent_mm=se)
        gb = dict(g0, bbox=np.asarray(arr["bbox"], np.float64))
        add("pattern_gt_box", chamfer_mm=cd_mm(gen_panels(gb), gt, rng), centre_mm=0.0, half_extent_mm=0.0)
        rig_pts, rig_box = [], []
        for p in pat.panels:
            xyz, bb = place_panel(tpl, p.id, p.label, p.uv, p.warp)
            rig_pts.append(sample_mesh_surface(xyz, p.faces, 400, seed=gi))
            rig_box.append(bb)
        ce, se = box_err(np.stack(rig_box), arr["bbox"])
        add("rigid", chamfer_mm=cd_mm(rig_pts, gt, rng), centre_mm=ce, half_extent_mm=se)
        emb = gen.encode([cap])
        with torch.no_grad():
            gd = gen.to_garments(gen.sample_tokens(emb.tokens, emb.mask, 1, seed=gi, steps=args.steps,
                                                   guidance=args.guidance))[0]
            gu = gen.to_garments(gen.sample_tokens(None, None, 1, seed=gi, steps=args.steps, guidance=1.0))[0]
        for name, g in (("dit_caption", gd), ("dit_uncond", gu)):
            ce, se, dn = matched_box_err(g, arr["dims"], arr["bbox"])
            add(name, chamfer_mm=cd_mm(gen_panels(g), gt, rng), centre_mm=ce, half_extent_mm=se, panel_count_error=dn)
        if gi < 6:
            pics.append((gid, [("ground truth", gt), ("pattern", gen_panels(g0)), ("pattern+caption", gen_panels(g1))]
                         + ([("pattern DiT", gen_panels(gp))] if pgen is not None else [])
                         + [("rigid", rig_pts), ("DiT caption", gen_panels(gd))]))
    table = {m: {k: {"mean": float(np.mean(v)), "median": float(np.median(v))} for k, v in r.items()}
             for m, r in rows.items()}
    rep["pattern_to_garment"] = table
    rep["pattern_seconds_per_garment"] = float(np.mean(t_pat))

    def strip(sets, title_w=150, size=190):
        import cv2

        tiles = []
        for title, panels in sets:
            pal = palette(max(len(panels), 1))
            pts = np.concatenate([p for p in panels if len(p)] or [np.zeros((1, 3))])
            col = np.concatenate([np.repeat(pal[i][None], len(p), 0) for i, p in enumerate(panels) if len(p)]
                                 or [np.zeros((1, 3), np.uint8)])
            im = project_points(pts, col, size=size, views=("front",), radius=1)
            cv2.putText(im, title, (4, size - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
            tiles.append(im)
        return np.concatenate(tiles, 1)

    write_png(out / "pattern_heldout.png", np.concatenate([strip(s) for _, s in pics], 0))

    # ------------------------------------------------------------------ editing
    train_pts = [gm.panel_points(gt_panels(a), 256, np.random.default_rng(1)) for _, a in train]
    train_cat = np.array([json.loads(str(a["meta"])).get("category", "unknown") for _, a in train])
    train_cap = [json.loads(str(a["meta"])).get("caption", "") for _, a in train]
    full = [np.concatenate([p for p in gt_panels(a) if len(p)]) for _, a in train]
    spans = {k: [gm.arm_span(p) for p, c, cap in zip(full, train_cat, train_cap) if c in ("tops", "dresses") and k in cap]
             for k in ("sleeveless", "long sleeves")}
    thr = float(0.5 * (np.median(spans["sleeveless"]) + np.median(spans["long sleeves"])))
    from garmage.garment import LABELS

    edits = []
    for gi, (gid, arr) in enumerate([] if args.no_edit else held):
        meta = json.loads(str(arr["meta"]))
        cap, cat = meta.get("caption", ""), meta.get("category", "unknown")
        labs = [LABELS[int(k)] for k in arr["labels"]]
        if cat in ("tops", "dresses", "outerwear"):
            sleeved = any(lab == "sleeve" for lab in labs)
            new = "sleeveless" if sleeved else "long sleeves"
            prompt = replace_tag(cap, lambda t: "sleeve" in t, new)
            keep = [i for i, lab in enumerate(labs) if lab not in SLEEVE_LABELS]
            edits.append((gi, gid, arr, "sleeve", prompt, keep, new))
        if cat in ("dresses", "skirts"):
            m = re.search(r"\b(mini|knee|midi|maxi) length\b", cap)
            if m:
                new = "maxi length" if m.group(1) in ("mini", "knee") else "mini length"
                prompt = replace_tag(cap, lambda t: t.endswith(" length"), new)
                keep = [i for i, lab in enumerate(labs) if lab not in SKIRT_LABELS]
                edits.append((gi, gid, arr, "length", prompt, keep, new))
    er: dict[str, dict[str, list[float]]] = {}
    epics = []
    for gi, gid, arr, kind, prompt, keep, new in edits:
        N = int(gen.gen["max_panels"])
        raw = raw_tokens(arr["dims"], arr["bbox"], garmage_latents(gen.vae, arr["images"]), N)
        tok = gen.stats.normalise(raw).float().numpy()
        real = np.zeros(N, bool)
        real[: len(arr["dims"])] = True
        old = gen.to_garments(torch.from_numpy(tok)[None], keep=torch.from_numpy(real)[None])[0]
        old_pts = np.concatenate([p for p in gen_panels(old) if len(p)])
        for rule in ("given", "similar", "regenerate") + (("given_pattern_dit",) if pgen is not None else ()):
            k = keep if rule.startswith("given") else (None if rule == "similar" else [])
            g, kept = edit_garment(pgen if rule == "given_pattern_dit" else gen, tok, real, prompt, keep=k,
                                   tol=args.tol, seed=gi, steps=args.steps, guidance=args.guidance)
            pts = np.concatenate([p for p in gen_panels(g) if len(p)] or [np.zeros((1, 3))])
            slots_new = np.flatnonzero(g["keep"])
            mv_tok, mv_pts = 0.0, 0.0
            if kept.any():
                mv_tok = 1e3 * float(np.abs(g["raw"][kept, :8] - old["raw"][kept, :8]).max())
                for s in np.flatnonzero(kept):
                    a = gen_panels({"images": old["images"][[list(np.flatnonzero(old["keep"])).index(s)]],
                                    "bbox": old["bbox"][[list(np.flatnonzero(old["keep"])).index(s)]]})[0]
                    b = gen_panels({"images": g["images"][[list(slots_new).index(s)]],
                                    "bbox": g["bbox"][[list(slots_new).index(s)]]})[0]
                    mv_pts = max(mv_pts, 1e3 * float(np.linalg.norm(a - b, axis=1).max()) if len(a) == len(b) and len(a)
                                 else float("inf"))
            if kind == "sleeve":
                ok = (gm.arm_span(pts) > thr) == (new == "long sleeves")
            else:
                dh = gm.hem_height(pts) - gm.hem_height(old_pts)
                ok = dh <= -0.05 if new == "maxi length" else dh >= 0.05
            near = gm.chamfer_matrix([gm.panel_points(gen_panels(g), 256, np.random.default_rng(2))], train_pts).argmin(1)[0]
            key = f"{kind}/{rule}"
            for name, v in (("success", float(ok)), ("category_kept", float(train_cat[near] == category_of(prompt))),
                            ("kept_panels", float(kept.sum())), ("kept_move_token_mm", mv_tok),
                            ("kept_move_points_mm", mv_pts), ("panels", float(len(g["images"])))):
                er.setdefault(key, {}).setdefault(name, []).append(v)
            if rule.startswith("given") and len(epics) < 12:
                epics.append((gid, [("before", gen_panels(old)), (f"{new} ({rule})", gen_panels(g))]))
    rep["editing"] = {k: {n: float(np.mean(v)) if "move" not in n else float(np.max(v)) for n, v in r.items()} | {"cases": len(r["success"])}
                      for k, r in er.items()}
    rep["editing_sleeve_threshold_m"] = thr
    if epics:
        write_png(out / "editing.png", np.concatenate([strip(s) for _, s in epics], 0))

    # ------------------------------------------------------------------ embedded GarmentCode samples
    from garmage.io.garmentcode import read_garmentcode

    gc_rows, gc_pics = {}, []
    for f in sorted((Path(__file__).resolve().parents[1] / "garmage/data/garmentcode").glob("*_specification.json")):
        g = read_garmentcode(f)
        pat = read_flat_pattern(f)
        rigid = [sample_mesh_surface(p.xyz, p.faces, 400, seed=0) for p in g.panels]
        tag = CAT_TAG.get(g.meta.category, "")
        r0 = pattern_garments(gen, pat, None, seed=0, steps=args.steps).garments[0]
        r1 = pattern_garments(gen, pat, tag or None, seed=0, steps=args.steps, guidance=args.guidance).garments[0]
        extra = []
        if pgen is not None:
            r2 = pattern_garments(pgen, pat, None, seed=0, steps=args.steps).garments[0]
            extra = [("pattern DiT", gen_panels(r2))]
        gc_rows[pat.id] = {"panels": len(pat.panels), "category": g.meta.category, "prompt": tag,
                           "chamfer_to_gc_rigid_mm": cd_mm(gen_panels(r0), rigid, rng),
                           "chamfer_to_gc_rigid_mm_prompted": cd_mm(gen_panels(r1), rigid, rng)}
        if extra:
            gc_rows[pat.id]["chamfer_to_gc_rigid_mm_pattern_dit"] = cd_mm(extra[0][1], rigid, rng)
        gc_pics.append([("GarmentCode rigid", rigid), ("pattern", gen_panels(r0)), (f"pattern+'{tag}'", gen_panels(r1))]
                       + extra)
    rep["garmentcode_samples"] = gc_rows
    write_png(out / "pattern_garmentcode.png", np.concatenate([strip(s) for s in gc_pics], 0))
    rep["seconds"] = round(time.perf_counter() - t0, 1)
    (out / "report.json").write_text(json.dumps(dict(rep), indent=2, default=str))


if __name__ == "__main__":
    main()
