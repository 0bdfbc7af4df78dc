"""The ``evaluate`` stage: generated garments against a held-out reference set, and the conditioning checks.

Protocol (the release's, :mod:`garmage.generation_metrics`): ``points`` surface points per decoded garment
split evenly across its panels; Chamfer (squared distances) MMD (reported ×1e-3, i.e. in 1e-3 m²) and
COV (%); JSD on a ``grid³`` occupancy grid over the reference box. The reference set is every ``val`` +
``test`` garment of ``data/garmages/`` (ground-truth Garmages); each candidate set has as many garments as
the reference and is drawn ``repeats`` times (mean ± std):

* ``dit`` — the trained DiT, one garment per reference caption (seed ``seed + repeat``), decoded by the VAE;
* ``train_copy`` — random training garments;
* ``panel_shuffle`` — a random count (a random training garment's) of random training panels;
* ``untrained`` — the same DiT architecture, freshly initialised, sampled the same way (one draw: a sanity
  floor ~15x the DiT's MMD, so its std is 0).

Conditioning, with guidance (``guidance``) and without (``1``): category accuracy (the category of the
generated garment's nearest training garment by Chamfer equals the prompt's; guided: mean ± std over the
``repeats`` sample sets; chance = the accuracy of guessing from the training categories' frequencies;
``category_accuracy_reference`` = the same rule applied to the real held-out garments, the check's own
ceiling: jackets look like tops, skirts like short pants), length ordering (Spearman of hem height against
mini > knee > midi > maxi over dress and skirt prompts) and sleeve presence (sleeveless vs long sleeves
classified by arm span, threshold = the midpoint of the medians of the training tops and dresses of each
class, :func:`sleeve_class`: any long style counts as long sleeves; ``sleeve_accuracy_reference`` = the
held-out tops and dresses of either class classified by their arm span).

Sketch and point-cloud conditions (a multi-condition DiT): :mod:`stages.evaluate_conditions` — per
condition the same MMD / COV / JSD and the Chamfer (mm) of each generated garment to the garment its
sketch / points came from, against the unconditional DiT and nearest-neighbour retrieval by the same
encoder (``conditions`` in the report, ``cond_<condition>_<metric>`` in ``generation.json``).

Garments (``garment.json`` -> ``metrics/garment.json``), on ``garment_samples`` held-out (val + test)
garments spread evenly over the reference set, each turned into a simulation-ready garment
(:func:`garmage.export.reconstruct_garmage`, ``particle_distance``) three ways and measured against its
source garment in ``data/garments`` (:mod:`garmage.postprocess.metrics`):

* ``gt`` — the ground-truth Garmage with its ground-truth stitches: Panel-IoU vs the source pattern
  (same panel ids; target >= 0.97), mesh Chamfer vs the source 3D (mm), curve-seam Stitch-F1 (a stitch
  matches when it joins the same panel pair and both ends lie within ``stitch_tol`` — and ``2 *
  stitch_tol`` — metres in the pattern, either end order), the 2D/3D area-ratio distribution pooled over
  all triangles (median, p95 of ``|ratio - 1|``; GarmageSet: 0.996 / 0.062) beside the source's;
* ``roundtrip`` — every panel through the VAE (encode + decode), stitches predicted by the Jigsaw
  (``checkpoints/jigsaw``): the same measures;
* ``generated`` — the DiT's garment for the reference caption (the first MMD repeat's sample), Jigsaw
  stitches: #Panels accuracy, Panel-IoU over panels matched by 3D box (and strict), seam-graph Stitch-F1
  and a 3D point-stitch F1 (``stitch_tol_3d``), Chamfer to the source (mm) —
  :func:`garmage.postprocess.metrics.generated_report`; the paper's GarmageSet row beside them
  (0.88 / 0.23 / 0.78 / 53.94 mm, line-art-conditioned, Chamfer after a drape).

A garment that fails post-processing counts in ``failures`` and is left out of the means.

Writes ``outputs/evaluate/``: ``generation.json`` (the flat metrics; the runner copies it to the DVC
metrics file ``metrics/generation.json`` of the registry entry), ``garment.json`` (-> ``metrics/garment.json``),
``report.json`` (everything, nested) and ``manifest.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_write_json
from stages.common import StageReport, staged_output, write_manifest

LENGTHS = ("mini", "knee", "midi", "maxi")


@dataclass(frozen=True)
class EvaluateConfig:
    """Generation metrics (``metrics/generation.json``).

    points : points per garment (release: 2,000). grid : JSD occupancy grid (release: 28).
    nn_points : points per garment for the nearest-training-garment search of the category accuracy.
    pattern_garments : held-out garments of the raw-pattern -> garment check (report ``pattern``; 0 = off).
    garment_samples : held-out garments of ``garment.json`` (0 = none); particle_distance : their mesh (m);
    iou_resolution, chamfer_samples : Panel-IoU grid and Chamfer samples; stitch_tol : curve-seam Stitch-F1
    tolerance in the pattern (m); stitch_tol_3d : point-stitch tolerance of generated garments (m).
    repeats : candidate sets drawn per method. steps, guidance : sampling of the DiT.
    cond_samples : garments per prompt of the length and sleeve checks. min_reference : fewer reference
    garments than this is said in the report (the split decides how many there are).
    condition_garments : reference garments whose sketch / point cloud condition a generated garment in the
    sketch and point-cloud fidelity checks (0 = all; the MMD / COV / JSD there use the whole reference).
    """

    points: int = 2000
    grid: int = 28
    nn_points: int = 256
    repeats: int = 3
    steps: int = 25
    guidance: float = 2.0
    cond_samples: int = 4
    min_reference: int = 64
    condition_garments: int = 20
    pattern_garments: int = 16
    garment_samples: int = 6
    particle_distance: float = 0.01
    iou_resolution: int = 256
    chamfer_samples: int = 5000
    stitch_tol: float = 0.01
    stitch_tol_3d: float = 0.03
    seed: int = 0
    threads: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        for k in ("points", "grid", "nn_points", "repeats", "steps", "cond_samples", "iou_resolution",
                  "chamfer_samples"):
            if getattr(self, k) < 1:
                raise ConfigError(f"evaluate.{k}: must be >= 1, got {getattr(self, k)}")
        if self.garment_samples < 0:
            raise ConfigError(f"evaluate.garment_samples: must be >= 0, got {self.garment_samples}")
        if not 0.001 <= self.particle_distance <= 0.1:
            raise ConfigError(f"evaluate.particle_distance: must be in [0.001, 0.1] m, got {self.particle_distance}")
        for k in ("stitch_tol", "stitch_tol_3d"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"evaluate.{k}: must be > 0 m, got {getattr(self, k)}")
        check_device(self.device, "evaluate")


def sleeve_class(caption: str) -> str:
    """``"sleeveless"``, ``"long sleeves"`` (any long style: long fitted / puff / bell / bishop sleeves) or
    ``""`` from a caption's tags — the two classes of the sleeve check's threshold."""
    from models.text import split_tags

    tags = split_tags(caption)
    if "sleeveless" in tags:
        return "sleeveless"
    if any(t.startswith("long ") and t.endswith("sleeves") for t in tags):
        return "long sleeves"
    return ""


def _sleeve_spans(garments: list[dict[str, Any]]) -> list[tuple[str, float]]:
    """``(sleeve_class, arm span m)`` of the tops and dresses (of :func:`_garments`) whose caption has a
    sleeve class: the training ones set the sleeve threshold, the held-out ones its ceiling."""
    from garmage.generation_metrics import arm_span

    out = []
    for g in garments:
        c = sleeve_class(g["caption"])
        if c and g["category"] in ("tops", "dresses"):
            out.append((c, arm_span(np.concatenate([p for p in g["panels"] if len(p)] or [np.zeros((0, 3))]))))
    return out


def _garments(garmages_dir: str | os.PathLike, splits: tuple[str, ...]) -> list[dict[str, Any]]:
    """Ground-truth garments of some splits: per-panel points (TOUCHED pixels), category, caption."""
    from garmage.decode import image_points
    from garmage.garmage_image import TOUCHED
    from garmage.shards import GarmageDataset

    ds = GarmageDataset(garmages_dir)
    out = []
    for split in splits:
        for gid, arr in ds.iter_arrays(split, names=["images", "bbox", "meta"]):
            meta = json.loads(str(arr["meta"]))
            panels = [image_points(im, bb, threshold=TOUCHED) for im, bb in zip(arr["images"], arr["bbox"])]
            out.append({"id": gid, "panels": panels, "category": meta.get("category", "unknown"),
                        "caption": meta.get("caption", "")})
    return out


def _generated_panels(g: dict[str, np.ndarray]) -> list[np.ndarray]:
    from garmage.decode import image_points
    from garmage.garmage_image import INSIDE

    return [image_points(im, bb, threshold=INSIDE) for im, bb in zip(g["images"], g["bbox"])]


PAPER_GENERATED = {"panel_iou": 0.88, "panel_count_accuracy": 0.23, "stitch_f1": 0.78, "chamfer_mm": 53.94}
PAPER_AREA_RATIO = {"median": 0.996, "p95_abs_dev": 0.062}


def _pooled(rows: list[dict[str, Any]], ratios: list[np.ndarray], src_ratios: list[np.ndarray],
            tols: tuple[float, ...]) -> dict[str, Any]:
    """Means over garments of :func:`garmage.postprocess.metrics.reconstruction_report` rows + the pooled
    per-triangle area ratios."""
    if not rows:
        return {"garments": 0}
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    q = np.concatenate(src_ratios) if src_ratios else np.zeros(0)
    out: dict[str, Any] = {
        "garments": len(rows),
        "panel_iou_mean": float(np.mean([x["panel_iou_mean"] for x in rows])),
        "panel_iou_min": float(np.min([x["panel_iou_min"] for x in rows])),
        "chamfer_mm_mean": float(np.mean([x["chamfer_mm"] for x in rows])),
        "chamfer_mm_median": float(np.median([x["chamfer_mm"] for x in rows])),
        "area_ratio_median": float(np.median(r)) if len(r) else float("nan"),
        "area_ratio_p95_abs_dev": float(np.percentile(np.abs(r - 1), 95)) if len(r) else float("nan"),
        "source_area_ratio_median": float(np.median(q)) if len(q) else float("nan"),
        "source_area_ratio_p95_abs_dev": float(np.percentile(np.abs(q - 1), 95)) if len(q) else float("nan"),
        "stitches_mean": float(np.mean([x["stitches"] for x in rows])),
        "vertices_mean": float(np.mean([x["vertices"] for x in rows])),
    }
    for t in tols:
        k = f"{t:g}"
        for m in ("f1", "precision", "recall"):
            out[f"stitch_{m}_{round(t * 1000)}mm"] = float(np.mean([x["stitch_f1"][k][m] for x in rows]))
    return out


def garment_metrics(cfg: EvaluateConfig, gen, stitcher, garmages_dir: str | os.PathLike,
                    garments_dir: str | os.PathLike, ref: list[dict[str, Any]],
                    generated: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """``garment.json``: ground-truth, VAE-round-trip and generated garments vs their sources (module doc).

    ref : the reference garments (``_garments``: id, caption, category); generated : the DiT's garment for
    each reference caption, same order."""
    import torch

    from garmage.export import ExportConfig, reconstruct_garmage
    from garmage.io.obj import read_obj
    from garmage.postprocess.metrics import area_ratios, generated_report, reconstruction_report
    from garmage.shards import GarmageDataset
    from stages.common import one_line
    from stages.generate import garmage_of

    t0 = time.perf_counter()
    ds = GarmageDataset(garmages_dir)
    n = min(cfg.garment_samples, len(ref))
    pick = sorted(set(np.linspace(0, len(ref) - 1, n).round().astype(int).tolist())) if n else []
    tols = (cfg.stitch_tol, 2 * cfg.stitch_tol)
    rows: dict[str, list] = {"gt": [], "roundtrip": [], "generated": []}
    ratios: dict[str, list] = {"gt": [], "roundtrip": []}
    src_ratios: list[np.ndarray] = []
    failures: list[dict[str, str]] = []
    seconds: dict[str, list[float]] = {"gt": [], "roundtrip": [], "generated": [], "jigsaw": []}
    per: list[dict[str, Any]] = []
    for k in pick:
        gid = ref[k]["id"]
        src_path = Path(garments_dir) / "raw" / f"{gid}.obj"
        G = ds.get(gid).garmage
        source = read_obj(src_path)
        src_ratios.append(area_ratios(source))
        item: dict[str, Any] = {"id": gid}
        x = torch.from_numpy(np.ascontiguousarray(G.images.transpose(0, 3, 1, 2)))
        with torch.no_grad():
            rt = gen.vae.reconstruct(x).numpy().transpose(0, 2, 3, 1)
        a = time.perf_counter()
        st_rt, _ = stitcher.predict(np.ascontiguousarray(rt, np.float32), G.bbox)
        seconds["jigsaw"].append(time.perf_counter() - a)
        gm, _ = garmage_of(generated[k], f"gen-{gid}", ref[k]["caption"] or ref[k]["category"], cfg.seed, 0)
        a = time.perf_counter()
        st_gen, _ = stitcher.predict(gm.images, gm.bbox)
        seconds["jigsaw"].append(time.perf_counter() - a)
        jobs = {"gt": (G, G.stitches, "coverage"),
                "roundtrip": (dataclasses.replace(G, images=np.ascontiguousarray(rt, np.float32)), st_rt, "soft"),
                "generated": (gm, st_gen, "soft")}
        for kind, (garmage, st, alpha) in jobs.items():
            a = time.perf_counter()
            try:
                h = reconstruct_garmage(garmage, st, ExportConfig(particle_distance=cfg.particle_distance,
                                                                  alpha=alpha)).garment
            except (ValueError, RuntimeError, np.linalg.LinAlgError) as e:
                failures.append({"id": gid, "kind": kind, "error": one_line(e)})
                continue
            seconds[kind].append(time.perf_counter() - a)
            if kind == "generated":
                r = generated_report(h, source, iou_resolution=cfg.iou_resolution, tol_3d=cfg.stitch_tol_3d,
                                     chamfer_samples=cfg.chamfer_samples)
            else:
                r = reconstruction_report(source, h, iou_resolution=cfg.iou_resolution, stitch_tol=tols,
                                          chamfer_samples=cfg.chamfer_samples)
                ratios[kind].append(area_ratios(h))
                r.pop("panel_iou")
                for key in ("area_ratio", "area_ratio_source"):
                    r[key].pop("panels")
            rows[kind].append(r)
            item[kind] = r
        per.append(item)
    gen_rows = rows["generated"]
    generated_summary: dict[str, Any] = {"garments": len(gen_rows)}
    if gen_rows:
        generated_summary.update({
            "panel_count_accuracy": float(np.mean([r["panels_correct"] for r in gen_rows])),
            "panel_iou": float(np.mean([r["panel_iou"] for r in gen_rows])),
            "panel_iou_strict": float(np.mean([r["panel_iou_strict"] for r in gen_rows])),
            "stitch_f1": float(np.mean([r["stitch_f1"] for r in gen_rows])),
            "stitch_f1_3d": float(np.mean([r["stitch_f1_3d"] for r in gen_rows])),
            "chamfer_mm": float(np.mean([r["chamfer_mm"] for r in gen_rows])),
            "panels_mean": float(np.mean([r["panels"] for r in gen_rows])),
            "reference_panels_mean": float(np.mean([r["reference_panels"] for r in gen_rows])),
        })
    return {
        "gt": _pooled(rows["gt"], ratios["gt"], src_ratios, tols),
        "roundtrip": _pooled(rows["roundtrip"], ratios["roundtrip"], src_ratios, tols),
        "generated": generated_summary,
        "paper": {"generated": PAPER_GENERATED, "garmageset_area_ratio": PAPER_AREA_RATIO},
        "targets": {"gt_panel_iou_0.97": bool(rows["gt"]) and
                    float(np.mean([x["panel_iou_mean"] for x in rows["gt"]])) >= 0.97},
        "failures": len(failures), "failed": failures,
        "seconds_per_garment": {k: float(np.mean(v)) if v else float("nan") for k, v in seconds.items()},
        "seconds": time.perf_counter() - t0,
        "settings": {"garments": len(pick), "particle_distance": cfg.particle_distance,
                     "iou_resolution": cfg.iou_resolution, "chamfer_samples": cfg.chamfer_samples,
                     "stitch_tol_m": list(tols), "stitch_tol_3d_m": cfg.stitch_tol_3d,
                     "stitch_rule": "curve-seam: same panel pair, both ends within tol in the pattern (either order); "
                                    "generated: seam graph (stitched panel pairs after 3D-box Hungarian matching)"},
        "garments": per,
    }


def evaluate(cfg: EvaluateConfig, dit_dir: str | os.PathLike, vae_dir: str | os.PathLike,
             garmages_dir: str | os.PathLike, out_dir: str | os.PathLike, jigsaw_dir: str | os.PathLike | None = None,
             garments_dir: str | os.PathLike | None = None) -> StageReport:
    """Score the DiT against the baselines and check its conditioning, and (with ``jigsaw_dir`` and
    ``garments_dir``) the garments it leads to; see the module docstring."""
    import torch

    from garmage import generation_metrics as gm
    from models.dit import GarmentDiT
    from stages.generate import GarmentGenerator, category_of
    from stages.train_vae import set_threads

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    gen = GarmentGenerator.from_dirs(dit_dir, vae_dir)
    torch.manual_seed(cfg.seed)
    untrained = GarmentDiT(gen.model.config).eval()
    train = _garments(garmages_dir, ("train",))
    ref = _garments(garmages_dir, ("val", "test"))
    if not ref:
        ref = train[-max(1, len(train) // 10):]
    if not train:
        raise ValueError(f"{garmages_dir}: no training garments")
    n = len(ref)
    rng = np.random.default_rng(cfg.seed)
    P = cfg.points
    ref_pts = [gm.panel_points(r["panels"], P, rng) for r in ref]
    allref = np.concatenate(ref_pts)
    lo, hi = allref.min(0), allref.max(0)
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    ref_occ = gm.occupancy(ref_pts, lo, hi, cfg.grid)
    captions = [r["caption"] or r["category"] for r in ref]
    all_panels = [p for t in train for p in t["panels"] if len(p)]
    t_gen = 0.0
    embedded: dict[tuple[str, ...], Any] = {}      # the same captions are sampled from several times

    def sample(model, prompts, seed, guidance):
        nonlocal t_gen
        t = time.perf_counter()
        key = tuple(prompts)
        if key not in embedded:
            embedded[key] = gen.encode(prompts)
        emb = embedded[key]
        with torch.no_grad():
            toks = gen.sample_tokens(emb.tokens, emb.mask, len(prompts), seed=seed, steps=cfg.steps,
                                     guidance=guidance, model=model)
            gs = gen.to_garments(toks)
        t_gen += time.perf_counter() - t
        return gs

    sets: dict[str, list[list[np.ndarray]]] = {"dit": [], "train_copy": [], "panel_shuffle": [], "untrained": []}
    dit_reps: list[list[dict[str, np.ndarray]]] = []
    for r in range(cfg.repeats):
        rr = np.random.default_rng([cfg.seed, r])
        gs = sample(gen.model, captions, cfg.seed + r, cfg.guidance)
        dit_reps.append(gs)
        sets["dit"].append([gm.panel_points(_generated_panels(g), P, rr) for g in gs])
        if r == 0:   # the untrained DiT is a sanity floor (MMD ~15x the DiT's): one draw, no std
            sets["untrained"].append([gm.panel_points(_generated_panels(g), P, rr)
                                      for g in sample(untrained, captions, cfg.seed + r, cfg.guidance)])
        sets["train_copy"].append([gm.panel_points(train[i]["panels"], P, rr) for i in rr.integers(0, len(train), n)])
        counts = [len(train[i]["panels"]) for i in rr.integers(0, len(train), n)]
        sets["panel_shuffle"].append([gm.panel_points([all_panels[j] for j in rr.integers(0, len(all_panels), k)], P, rr)
                                      for k in counts])
    t_metric = time.perf_counter()
    table: dict[str, dict[str, float]] = {}
    for name, reps in sets.items():
        vals = {"mmd": [], "cov": [], "jsd": []}
        for cand in reps:
            ok = [c if len(c) else np.zeros((1, 3)) for c in cand]      # an empty garment: one point at 0
            mmd, cov = gm.mmd_cov_nearest(ok, ref_pts)
            vals["mmd"].append(mmd * 1e3)
            vals["cov"].append(cov * 100)
            vals["jsd"].append(gm.jsd(gm.occupancy(ok, lo, hi, cfg.grid), ref_occ))
        table[name] = {f"{k}{s}": float(f(v)) for k, v in vals.items() for s, f in (("", np.mean), ("_std", np.std))}
    metric_s = time.perf_counter() - t_metric

    # -- conditioning ------------------------------------------------------------------------------
    nn_rng = np.random.default_rng(cfg.seed + 7)
    train_nn = [gm.panel_points(t["panels"], cfg.nn_points, nn_rng) for t in train]
    train_cat = np.array([t["category"] for t in train])
    prompt_cat = np.array([category_of(c) if category_of(c) != "unknown" else r["category"]
                           for c, r in zip(captions, ref)])
    cats, freq = np.unique(train_cat, return_counts=True)
    q = dict(zip(cats, freq / freq.sum()))
    chance = float(np.mean([q.get(c, 0.0) for c in prompt_cat]))
    train_sl = _sleeve_spans(train)
    spans = {k: [a for c, a in train_sl if c == k] for k in ("sleeveless", "long sleeves")}
    have_sleeves = all(len(v) for v in spans.values())
    thr = float(0.5 * (np.median(spans["sleeveless"]) + np.median(spans["long sleeves"]))) if have_sleeves else float("nan")

    def category_accuracy(garments: list[list[np.ndarray]]) -> float:
        pts = [gm.panel_points(g, cfg.nn_points, nn_rng) for g in garments]
        nearest = gm.chamfer_nearest([p if len(p) else np.zeros((1, 3)) for p in pts], train_nn, cols=False).row_arg
        return float(np.mean(train_cat[nearest] == prompt_cat))

    # the checks' own ceiling: the real held-out garments classified by the same rules
    ceiling = {"category_accuracy_reference": category_accuracy([r["panels"] for r in ref])}
    ref_sl = _sleeve_spans(ref)
    ceiling["sleeve_accuracy_reference"] = (float(np.mean([(a > thr) == (c == "long sleeves") for c, a in ref_sl]))
                                            if ref_sl and have_sleeves else float("nan"))
    cond: dict[str, dict[str, float]] = {}
    for label, gscale in (("guided", cfg.guidance), ("unguided", 1.0)):
        reps = dit_reps if gscale == cfg.guidance else [sample(gen.model, captions, cfg.seed, gscale)]
        accs = [category_accuracy([_generated_panels(g) for g in gs]) for gs in reps]
        acc = float(np.mean(accs))
        lp = [f"{c}, a-line, {L} length" for c in ("dress", "skirt") for L in LENGTHS]
        lg = sample(gen.model, [p for p in lp for _ in range(cfg.cond_samples)], cfg.seed + 100, gscale)
        hem = [gm.hem_height(np.concatenate(_generated_panels(g) or [np.zeros((0, 3))])) for g in lg]
        order = [3 - LENGTHS.index(L) for c in ("dress", "skirt") for L in LENGTHS for _ in range(cfg.cond_samples)]
        rho_all = gm.spearman(order, hem)
        per = np.array(hem).reshape(2, len(LENGTHS), cfg.cond_samples)
        rho_med = float(np.nanmean([gm.spearman([3, 2, 1, 0], np.nanmedian(per[c], 1)) for c in range(2)]))
        sp = [f"{c}, {s}" for c in ("top, regular, hip length", "dress, sheath, knee length")
              for s in ("sleeveless", "long sleeves")]
        sg = sample(gen.model, [p for p in sp for _ in range(cfg.cond_samples)], cfg.seed + 200, gscale)
        span = np.array([gm.arm_span(np.concatenate(_generated_panels(g) or [np.zeros((0, 3))])) for g in sg])
        truth = np.array([s == "long sleeves" for c in range(2) for s in ("sleeveless", "long sleeves")
                          for _ in range(cfg.cond_samples)])
        sleeve_acc = float(np.mean((span > thr) == truth)) if have_sleeves else float("nan")
        cond[label] = {"category_accuracy": acc, "category_accuracy_std": float(np.std(accs)),
                       "category_chance": chance, "length_spearman": rho_all,
                       "length_spearman_medians": rho_med, "sleeve_accuracy": sleeve_acc,
                       "hem_height_m": {L: float(np.nanmean(per[:, i])) for i, L in enumerate(LENGTHS)},
                       "arm_span_m": {"sleeveless": float(np.nanmean(span[~truth])),
                                      "long_sleeves": float(np.nanmean(span[truth]))}}
    # -- sketch / point-cloud conditions (a multi-condition DiT; stages/evaluate_conditions.py) --------
    from stages.evaluate_conditions import evaluate_conditions

    phase_s: dict[str, float] = {}
    t_phase = time.perf_counter()
    conditions = evaluate_conditions(gen, garmages_dir, ref, train, ref_pts, (lo, hi), ref_occ, points=P,
                                     grid=cfg.grid, steps=cfg.steps, guidance=cfg.guidance, seed=cfg.seed,
                                     garments=cfg.condition_garments)
    phase_s["conditions"] = time.perf_counter() - t_phase
    d, c_, u, tc = table["dit"], table["panel_shuffle"], table["untrained"], table["train_copy"]
    targets = {
        "beats_panel_shuffle": bool(d["mmd"] < c_["mmd"] and d["cov"] > c_["cov"] and d["jsd"] < c_["jsd"]),
        "beats_untrained": bool(d["mmd"] < u["mmd"] and d["cov"] > u["cov"] and d["jsd"] < u["jsd"]),
        "cov_within_10_of_train_copy": bool(d["cov"] >= tc["cov"] - 10.0),
        "category_accuracy_0.85": bool(cond["guided"]["category_accuracy"] >= 0.85),
        "length_spearman_0.8": bool(cond["guided"]["length_spearman"] >= 0.8),
        "sleeve_accuracy_0.85": bool(cond["guided"]["sleeve_accuracy"] >= 0.85),
    }
    metrics = {
        **{f"{m}_{k}": v for m, row in table.items() for k, v in row.items()},
        **{f"{k}_{lab}": v for lab, row in cond.items() for k, v in row.items() if isinstance(v, float)},
        **ceiling,
        "reference_garments": float(n), "points": float(P), "repeats": float(cfg.repeats),
        "targets_met": float(sum(targets.values())), "targets": float(len(targets)),
        **{f"cond_{c}_{k}": v for c, row in conditions.items() if isinstance(row, dict)
           for k, v in row.items() if isinstance(v, float)},
    }
    if cfg.pattern_garments:   # raw sewing pattern -> garment (stages.pattern.pattern_metrics): report["pattern"]
        from stages.pattern import pattern_metrics

        t_phase = time.perf_counter()
        pm = pattern_metrics(gen, garmages_dir, limit=cfg.pattern_garments, steps=cfg.steps, seed=cfg.seed,
                             points=P)
        metrics.update(pm)
        phase_s["pattern"] = time.perf_counter() - t_phase
    said = []
    if n < cfg.min_reference:
        said.append(f"the reference set (val + test) holds {n} garments, fewer than {cfg.min_reference}")
    report = {"methods": table, "conditioning": {**cond, "reference": ceiling}, "conditions": conditions, "targets": targets,
              "pattern": {k: v for k, v in metrics.items() if k.startswith("pattern_")}, "reference": {
        "garments": n, "splits": ["val", "test"], "dataset": str(garmages_dir),
        "sleeve_threshold_m": thr, "warnings": said}, "config": to_dict(cfg)}
    garment = None
    if jigsaw_dir is not None and garments_dir is not None and cfg.garment_samples:
        from stages.generate import Stitcher

        garment = garment_metrics(cfg, gen, Stitcher.from_dir(jigsaw_dir), garmages_dir, garments_dir, ref, dit_reps[0])
        report["garment"] = {k: v for k, v in garment.items() if k != "garments"}
    with staged_output(out_dir) as tmp:
        atomic_write_json(tmp / "report.json", report)
        atomic_write_json(tmp / "generation.json", metrics)      # the runner copies it to metrics/
        if garment is not None:
            atomic_write_json(tmp / "garment.json", json.loads(json.dumps(garment, default=float)))
        write_manifest(tmp, "evaluate", {"dit": str(dit_dir), "vae": str(vae_dir), "input": str(garmages_dir),
                                         **to_dict(cfg)}, metrics, [], [], extra={"warnings": said})
    figures = {k: v for k, v in metrics.items()}
    figures.update({"seconds": time.perf_counter() - t0, "generation_seconds": t_gen, "metric_seconds": metric_s,
                    **{f"{k}_seconds": v for k, v in phase_s.items()}})
    if garment is not None:
        for kind in ("gt", "roundtrip", "generated"):
            figures.update({f"garment_{kind}_{k}": float(v) for k, v in garment[kind].items()
                            if isinstance(v, (int, float)) and np.isfinite(v)})
        figures["garment_seconds"] = garment["seconds"]
    from stages.train_vae import dataset_fingerprint

    ref_key = {"dataset": dataset_fingerprint(garmages_dir), "splits": "val+test", "garments": n, "points": P,
               "repeats": cfg.repeats, "grid": cfg.grid, "steps": cfg.steps, "guidance": cfg.guidance, "seed": cfg.seed}
    return StageReport("evaluate", Path(out_dir), figures, [], {
        "report": report, "dit_dir": str(dit_dir), "vae_dir": str(vae_dir), "reference": ref_key,
        "jigsaw_dir": str(jigsaw_dir) if jigsaw_dir is not None else None, "garment": garment})
