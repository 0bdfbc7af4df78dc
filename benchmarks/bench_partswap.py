"""Where generation loses the garment: replace one generated part at a time by its ground truth, end to end.

For held-out garments (``--split``, the first ``--garments``), each *variant* below builds a Garmage, which
then goes the same way a generated garment goes in ``garmage generate``: post-process (contours, seams,
Delaunay, 3D lift; :func:`garmage.export.reconstruct_garmage`) with the Jigsaw's predicted stitches, into a
garment measured against the garment's source (:func:`garmage.postprocess.metrics.generated_report`:
#Panels, Panel-IoU, seam-graph stitch F1, Chamfer), its one-piece share
(:func:`garmage.postprocess.metrics.one_piece_fraction`, >= 0.95 counts), the share of its vertices inside
the avatar, and the newton drape check (``simulate`` settings of ``--params``; SSR).

Variants (tokens are D ⊕ B ⊕ Z, :data:`models.dit.TOKEN_LAYOUT`; "generated" = the DiT sampling for the
garment's own caption, ``--steps`` DDIM steps, guidance ``--guidance``, seed ``--seed + i``):

* ``gt_garmage`` — the rasterized ground-truth Garmage with its ground-truth stitches (no model at all);
* ``gt_garmage_jigsaw`` — the same Garmage, stitches by the Jigsaw;
* ``gt_tokens`` — ground-truth tokens (D, B; Z = the VAE's encoding) decoded by the VAE: the upper bound of
  the generative chain;
* ``gt_z_noise`` — ``gt_tokens`` with Gaussian noise added to the normalised Z at the generated latents'
  typical distance to their nearest training latent (measured below): is that error alone fatal?
* ``gen_z`` — D, B known (ground truth), Z generated (inpainting, RePaint replacement);
* ``gen_db`` — Z known, D and B generated;
* ``gen_truecount`` — everything generated, the keep rule replaced by the true panel count (the slots of
  largest latent variance);
* ``generated`` — everything generated, the release's variance keep rule (what ``garmage generate`` does);
* ``generated_connect`` — ``generated`` with loose panel groups sewn to their nearest neighbour after the
  Jigsaw (``StitchDecodeConfig.connect_loose = --connect``, :func:`models.matching.connect_loose_panels`);
* ``generated_closed`` — ``generated_connect`` with each panel then translated so its seams meet
  (:func:`garmage.postprocess.close.close_seams`) before measuring and draping;
* ``generated_baseline`` — ``generated`` with the mutual-nearest-neighbour stitches instead of the Jigsaw's.

Also printed: the latent space (nearest-training-latent distance, normalised units, of held-out ground-truth
latents vs generated ones; the latent scale), and the panel counts.

Run: ``PYTHONPATH=. python benchmarks/bench_partswap.py [--model checkpoints] [--garmages data/garmages]
[--garments-dir data/garments] [--split test] [--garments 10] [--no-drape] [--out partswap.json]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the checkout's .state/warp)
from benchmarks._emit import Report

VARIANTS = ("gt_garmage", "gt_garmage_jigsaw", "gt_tokens", "gt_z_noise", "gen_z", "gen_db", "gen_truecount",
            "generated", "generated_connect", "generated_closed", "generated_baseline")


def baseline_stitches(images: np.ndarray, bbox: np.ndarray, max_dist: float, spacing: float = 0.01,
                      smooth_px: int = 2) -> np.ndarray:
    """Mutual-nearest-neighbour stitches (the Jigsaw's baseline) of a Garmage, (M, 2, 2) panel–pixel domain."""
    from types import SimpleNamespace

    from garmage.garmage_image import INSIDE
    from garmage.sewing_metrics import mutual_nearest_stitches
    from garmage.sewing_transfer import extract_smoothed_boundary_points
    from models.jigsaw import _pairs_from_partner, stitches_to_panel_pixel

    g = SimpleNamespace(images=images, bbox=bbox, n_panels=len(images), resolution=images.shape[1])
    bp = extract_smoothed_boundary_points(g, spacing, threshold=INSIDE, smooth_px=smooth_px)
    if len(bp.xyz) < 2:
        return np.zeros((0, 2, 2), np.float32)
    partner = mutual_nearest_stitches(bp.xyz, bp.panel, max_dist)
    pairs, _ = _pairs_from_partner(partner, np.ones(len(partner), np.float32))
    return stitches_to_panel_pixel(pairs, bp.panel, bp.uv).astype(np.float32)


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error" not in r]
    out = {"garments": len(rows), "failed": len(rows) - len(ok)}
    if not ok:
        return out
    mean = lambda k: round(float(np.mean([r[k] for r in ok if r.get(k) is not None])), 4) \
        if any(r.get(k) is not None for r in ok) else None  # noqa: E731
    out.update({
        "one_piece_rate": round(float(np.mean([r["one_piece_fraction"] >= 0.95 for r in ok])) * len(ok) / len(rows), 4),
        "one_piece_fraction": mean("one_piece_fraction"),
        "panel_count_accuracy": mean("panels_correct"), "panel_iou": mean("panel_iou"),
        "stitch_f1": mean("stitch_f1"), "chamfer_mm": mean("chamfer_mm"), "inside_body": mean("inside_body"),
        "panels": mean("panels"), "reference_panels": mean("reference_panels"), "stitches": mean("stitches"),
        "seam_gap_mm_median": (round(float(np.median([r["seam_gap_mm"] for r in ok if r.get("seam_gap_mm") is not None])), 1)
                               if any(r.get("seam_gap_mm") is not None for r in ok) else None),
    })
    dr = [r for r in ok if "drape_success" in r]
    if dr:
        out["ssr"] = round(float(np.sum([r["drape_success"] for r in dr])) / len(rows), 4)   # a failed build fails
        fails: dict[str, int] = {}
        for r in dr:
            for c in r["drape_failed"]:
                fails[c] = fails.get(c, 0) + 1
        out["drape_failures"] = fails
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="checkpoints", help="folder holding dit/, vae/, jigsaw/")
    ap.add_argument("--garmages", default="data/garmages")
    ap.add_argument("--garments-dir", default="data/garments", help="the ingest output (raw/<id>.obj sources)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--garments", type=int, default=10)
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--guidance", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particle-distance", type=float, default=0.01, help="garment mesh (as generate)")
    ap.add_argument("--baseline-dist", type=float, default=0.0,
                    help="mutual-NN baseline distance, m (0 = the round-trip value tuned in metrics/jigsaw.json)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--connect", type=float, default=0.08, help="generated_connect: connect_loose distance, m")
    ap.add_argument("--no-drape", action="store_true")
    ap.add_argument("--params", default="params.yaml", help="its simulate section sets the drape check")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", default="")
    args = ap.parse_args()

    import torch

    from garmage.export import ExportConfig, reconstruct_garmage
    from garmage.io.obj import read_obj
    from garmage.postprocess.close import close_seams, seam_gaps
    from garmage.postprocess.metrics import generated_report, one_piece_fraction
    from garmage.shards import GarmageDataset
    from garmage.simulate.remesh import coarsen
    from garmage.simulate.run import simulate_garment
    from garmage.synthetic.body import get_body
    from models.inpaint import garmage_latents, raw_tokens
    from stages.generate import GarmentGenerator, Stitcher, garmage_of
    from stages.params import load_params

    if args.threads:
        torch.set_num_threads(args.threads)
    variants = [v for v in args.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"bench_partswap: unknown variants {bad}; choose from {VARIANTS}")
    rep = Report()
    model = Path(args.model)
    gen = GarmentGenerator.from_dirs(model / "dit", model / "vae")
    stitcher = Stitcher.from_dir(model / "jigsaw")
    connector = Stitcher(stitcher.model, dataclasses.replace(stitcher.decode, connect_loose=args.connect),
                         stitcher.spacing, stitcher.smooth_px)
    sim = load_params(args.params).simulate if Path(args.params).is_file() else None
    dist = args.baseline_dist
    if not dist:
        try:
            jm = json.loads(Path("metrics/jigsaw.json").read_text())
            dist = float(jm["baseline"]["roundtrip"]["max_dist"])
        except (OSError, KeyError, ValueError, TypeError):
            dist = 0.02
    rep["baseline_dist_m"] = dist
    ds = GarmageDataset(args.garmages)
    ids = ds.ids(args.split)[:args.garments]
    N = int(gen.gen["max_panels"])
    body = get_body()

    # --- the latent space: normalised Z of the training split (nearest-neighbour reference) --------------
    def norm_tokens(G) -> np.ndarray:
        raw = raw_tokens(G.dims, G.bbox, garmage_latents(gen.vae, G.images), N)
        return gen.stats.normalise(raw).float().numpy()                                   # (N, 72)

    train_ids = ds.ids("train")
    rng = np.random.default_rng(0)
    pick = rng.choice(len(train_ids), size=min(200, len(train_ids)), replace=False)
    tz = []
    for k in sorted(pick):
        G = ds.get(train_ids[k]).garmage
        tz.append(norm_tokens(G)[:G.n_panels, 8:])
    train_z = torch.from_numpy(np.concatenate(tz))                                        # (T, 64)

    def nn_dist(z: np.ndarray) -> np.ndarray:
        """RMS per dimension to the nearest training latent (normalised units)."""
        d = torch.cdist(torch.from_numpy(np.asarray(z, np.float32)), train_z).min(1).values
        return (d / np.sqrt(train_z.shape[1])).numpy()

    rep["latent_scale"] = {"train_z_std": round(float(train_z.std()), 4),
                           "train_z_rms": round(float(train_z.pow(2).mean().sqrt()), 4),
                           "train_latents": int(len(train_z))}
    rows: dict[str, list[dict]] = {v: [] for v in variants}
    gt_nn, gen_nn = [], []
    t_all = time.perf_counter()
    for i, gid in enumerate(ids):
        item = ds.get(gid)
        G = item.garmage
        P = G.n_panels
        source = read_obj(Path(args.garments_dir) / "raw" / f"{gid}.obj")
        caption = G.caption or source.meta.caption or G.category
        tok_gt = norm_tokens(G)                                                           # (N, 72)
        gt_nn.append(nn_dist(tok_gt[:P, 8:]))
        cond, cmask, _ = gen.condition(caption)
        seed = args.seed + i
        known = torch.from_numpy(tok_gt)
        empty = torch.zeros(N, dtype=torch.bool)
        empty[P:] = True
        truth_keep = np.zeros((1, N), bool)
        truth_keep[0, :P] = True

        def sample(mask=None):
            with torch.no_grad():
                if mask is None:
                    return gen.sample_tokens(cond, cmask, 1, seed=seed, steps=args.steps, guidance=args.guidance)
                return gen.sample_tokens(cond, cmask, 1, seed=seed, steps=args.steps, guidance=args.guidance,
                                         known=known, known_mask=mask)

        full = sample() if any(v.startswith(("generated", "gen_truecount")) for v in variants) or "gt_z_noise" in variants \
            else None
        garmages: dict[str, tuple] = {}
        if full is not None:
            g_gen = gen.to_garments(full)[0]
            kept = g_gen["keep"]
            z_gen = gen.stats.denormalise(full[0].double()).float().numpy()  # raw; normalised below
            gen_nn.append(nn_dist(full[0].float().numpy()[kept, 8:]))
            garmages["generated"] = g_gen
            garmages["generated_baseline"] = garmages["generated_connect"] = garmages["generated_closed"] = g_gen
            var = torch.from_numpy(z_gen[:, 8:]).var(-1, unbiased=False)
            tk = np.zeros((1, N), bool)
            tk[0, np.argsort(-var.numpy())[:P]] = True
            garmages["gen_truecount"] = gen.to_garments(full, keep=tk)[0]
        with torch.no_grad():
            gt_t = known[None].clone()
        garmages["gt_tokens"] = gen.to_garments(gt_t, keep=truth_keep)[0]
        if "gt_z_noise" in variants:
            sigma = float(np.sqrt(np.mean(np.concatenate(gen_nn) ** 2))) if gen_nn else 0.5
            gnoise = torch.Generator().manual_seed(seed)
            noisy = gt_t.clone()
            noisy[0, :P, 8:] += sigma * torch.randn(P, 64, generator=gnoise)
            garmages["gt_z_noise"] = gen.to_garments(noisy, keep=truth_keep)[0]
        if "gen_z" in variants:                # D, B known; Z generated (empty slots known)
            m = torch.zeros(N, 72, dtype=torch.bool)
            m[:, :8] = True
            m[empty] = True
            garmages["gen_z"] = gen.to_garments(sample(m), keep=truth_keep)[0]
        if "gen_db" in variants:               # Z known; D, B generated
            m = torch.zeros(N, 72, dtype=torch.bool)
            m[:, 8:] = True
            m[empty] = True
            garmages["gen_db"] = gen.to_garments(sample(m), keep=truth_keep)[0]
        for v in variants:
            a = time.perf_counter()
            row: dict = {"id": gid, "caption": caption}
            try:
                if v.startswith("gt_garmage"):
                    gm = G
                    st = G.stitches if v == "gt_garmage" else stitcher.predict(G.images, G.bbox)[0]
                    alpha = "coverage"
                else:
                    gm, _ = garmage_of(garmages[v], f"{v}-{gid}", caption, seed, 0)
                    st = baseline_stitches(gm.images, gm.bbox, dist) if v == "generated_baseline" else \
                        (connector if v in ("generated_connect", "generated_closed") else stitcher).predict(
                            gm.images, gm.bbox)[0]
                    alpha = "soft"
                h = reconstruct_garmage(gm, st, ExportConfig(particle_distance=args.particle_distance,
                                                             alpha=alpha)).garment
                gap0 = float(np.median(seam_gaps(h))) if len(h.stitches) else None
                if v == "generated_closed":
                    h = close_seams(h)
                r = generated_report(h, source, chamfer_samples=5000)
                xyz = np.concatenate([p.xyz for p in h.panels])
                row.update({k: r[k] for k in ("panels_correct", "panel_iou", "stitch_f1", "chamfer_mm", "panels",
                                              "reference_panels")},
                           one_piece_fraction=one_piece_fraction(h), stitches=int(len(h.stitches)),
                           seam_gap_mm=(float(np.median(seam_gaps(h))) * 1e3 if len(h.stitches) else None),
                           seam_gap_before_mm=(gap0 * 1e3 if gap0 is not None else None),
                           inside_body=float(np.mean(body.signed_distance(xyz) < 0)))
                if not args.no_drape and sim is not None:
                    res = simulate_garment(coarsen(h, sim.particle_distance, sim.min_angle), "garmage", body=body,
                                           settings=sim.solver, thresholds=sim.thresholds,
                                           resolve_clearance=sim.resolve_clearance)
                    row.update(drape_success=bool(res.success), drape_failed=list(res.checks["failed"]))
            except (ValueError, RuntimeError, np.linalg.LinAlgError) as e:
                row["error"] = str(e).splitlines()[0][:200]
            row["seconds"] = round(time.perf_counter() - a, 2)
            rows[v].append(row)
            print(json.dumps({"variant": v, **row}, default=float), flush=True)
    rep["latent_nn_rms"] = {
        "heldout_gt": round(float(np.sqrt(np.mean(np.concatenate(gt_nn) ** 2))), 4) if gt_nn else None,
        "generated": round(float(np.sqrt(np.mean(np.concatenate(gen_nn) ** 2))), 4) if gen_nn else None}
    rep["table"] = {v: summarise(rows[v]) for v in variants}
    rep["settings"] = {"model": str(model), "split": args.split, "garments": len(ids), "steps": args.steps,
                       "guidance": args.guidance, "seed": args.seed, "drape": not args.no_drape,
                       "seconds": round(time.perf_counter() - t_all, 1)}
    if args.out:
        Path(args.out).write_text(json.dumps({**rep, "rows": rows}, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
