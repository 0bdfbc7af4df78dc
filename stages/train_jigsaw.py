"""The ``train_jigsaw`` stage: GarmageJigsaw (paper §5) on the boundary points of the train split, evaluated
where it matters — on held-out Garmages as noisy as generated ones.

Training: :class:`models.jigsaw.GarmageJigsaw` through the shared loop (:func:`models.train.train`) on the
``train`` split's boundary points (``boundary_*`` arrays of ``data/garmages/``), augmented
(:class:`models.jigsaw.AugmentConfig`); every ``train.val_every`` steps the loss on ``val`` garments
(no augmentation) is measured and the weights with the lowest one are kept (val-based checkpoint selection).

Evaluation on the ``test`` split, three input kinds:

* ``clean`` — the stored boundary points of the ground-truth Garmages and their labels;
* ``roundtrip`` — every panel encoded and decoded by the trained VAE (``checkpoints/vae``: the geometry the
  DiT hands over), boundary points re-extracted from the decoded images at the ``INSIDE`` threshold and the
  ground truth carried over by nearest position along each loop (:mod:`garmage.sewing_transfer`);
* ``silhouette`` — the same from a silhouette-only encoding (the raw-pattern case; bbox as stored).

Each with the model and the geometric baseline (mutual 3D nearest neighbours across panels,
:func:`garmage.sewing_metrics.mutual_nearest_stitches`, its distance threshold tuned on the ``val`` split of
the same kind for stitch F1). Metrics (:mod:`garmage.sewing_metrics`): CP, CR, AMD (+ coverage), tACC/tP
paper-compatible and strict panel P/R/F1, point-level stitch P/R/F1 at ``tol`` (3D). Inference time per
garment (clean inputs, prediction + decoding) and peak memory are measured.

Outputs ``checkpoints/jigsaw/``::

    model.pt  config.json  metrics.json (as metrics/jigsaw.json)  history.json  manifest.json

and ``report.info["metrics_files"] = {"metrics/jigsaw.json": ...}`` (the runner writes it at the repository
root, the DVC metrics file).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_write_json
from models.train_config import TrainConfig
from stages.common import StageReport, staged_output, write_manifest

KINDS = ("clean", "roundtrip", "silhouette")
METRICS_FILE = "metrics/jigsaw.json"


def _jigsaw_train_default() -> TrainConfig:
    return TrainConfig(steps=60, batch_size=2, lr=1e-3, weight_decay=1e-5, grad_clip=1.0, warmup_steps=20,
                       min_lr_ratio=0.02, precision="auto", seed=0, log_every=5, val_every=20,
                       progress=False, max_seconds=150.0)


@dataclass(frozen=True)
class JigsawStageConfig:
    """Train GarmageJigsaw (``checkpoints/jigsaw/``) and evaluate it on clean and VAE-round-trip Garmages.

    size : ``cpu`` (default), ``release`` (the authors' sizes) or ``tiny`` (tests).
    features : ``both`` (the paper's 3D + 2D encoders), ``3d`` or ``2d`` (the paper's ablations, one encoder;
        ``2d`` sees no 3D: :class:`models.jigsaw.JigsawConfig`); ``benchmarks/bench_jigsaw_ablation.py``.
    max_points : training garments are evenly subsampled to this many boundary points (inference: all).
    train_kinds : the input kinds each training garment is given as (``clean``, ``roundtrip``,
        ``silhouette``: see :data:`KINDS`); round trips go through the ``vae_dir`` VAE once before training,
        ground truth carried over as in the evaluation (not in the paper: its GarmageSet Garmages are the
        only inputs; the DiT hands the Jigsaw decoded geometry, which a model trained on clean points misses).
    augment : train with :class:`models.jigsaw.AugmentConfig` (paper §5.2) or on the raw points.
    val_garments : val garments of the selection loss (and of the baseline's threshold tuning).
    test_garments : test garments evaluated (0 = all).
    spacing : 3D spacing (m) of the boundary points re-extracted from round-trip Garmages (as rasterize).
    smooth_px : half-window (boundary pixels) of the loop smoothing before that resampling
        (:func:`garmage.sewing_transfer.extract_smoothed_boundary_points`; 0 = off).
    transfer_max_px : farthest a ground-truth label travels onto a re-extracted point (pixels).
    tol : 3D tolerance (m) of the point-level stitch P/R/F1.
    cls_threshold, match_method, min_prob, max_length : :class:`models.jigsaw.StitchDecodeConfig`
        (``max_length`` 0 = off).
    min_pair_points : panel pairs matched through fewer distinct points lose their matches
        (:func:`models.matching.drop_weak_panel_pairs`); ``-1`` = tuned on the val round trips from
        ``min_pair_grid`` (best pooled strict panel F1, ties: the smaller), then used for every input kind
        and written to ``decode.json`` beside the weights, which inference (``Stitcher``, ``garmage stitch``,
        the pyfunc) reads.
    seam_refine : partners moved onto the line their seam's run of matches fits
        (:func:`models.matching.refine_along_seams`, after the weak pairs are dropped): ``1`` on, ``0`` off,
        ``-1`` = on when it lowers the val round trips' AMD (written to ``decode.json`` as well).
    baseline_grid : candidate distance thresholds (m) of the mutual-NN baseline, tuned on val.
    threads : torch threads (0 = one per core).
    device : ``cpu``, ``cuda`` (``cuda:N``) or ``auto``.
    train : the loop's :class:`models.train.TrainConfig` (``val_every`` = selection interval).
    """

    size: str = "cpu"
    features: str = "both"
    max_points: int = 1000
    train_kinds: tuple[str, ...] = ("clean",)
    augment: bool = True
    val_garments: int = 12
    test_garments: int = 0
    spacing: float = 0.01
    smooth_px: int = 2
    transfer_max_px: float = 3.0
    tol: float = 0.01
    cls_threshold: float = 0.5
    match_method: str = "hungarian"
    min_prob: float = 0.1
    max_length: float = 0.12
    min_pair_points: int = -1
    min_pair_grid: tuple[int, ...] = (0, 2, 4, 6, 8, 10, 12, 16, 20, 24)
    seam_refine: int = -1
    baseline_grid: tuple[float, ...] = (0.002, 0.004, 0.006, 0.008, 0.01, 0.015, 0.02, 0.03, 0.05, 0.08, 0.12)
    threads: int = 0
    device: str = "cpu"
    train: TrainConfig = field(default_factory=_jigsaw_train_default)

    def __post_init__(self) -> None:
        from models.jigsaw import FEATURES, JIGSAW_SIZES
        from models.matching import MATCH_METHODS

        if self.size not in JIGSAW_SIZES:
            raise ConfigError(f"train_jigsaw.size: must be one of {', '.join(JIGSAW_SIZES)}, got {self.size!r}")
        if not self.train_kinds or set(self.train_kinds) - set(KINDS):
            raise ConfigError(f"train_jigsaw.train_kinds: a non-empty subset of {', '.join(KINDS)}, got {self.train_kinds}")
        if self.features not in FEATURES:
            raise ConfigError(f"train_jigsaw.features: must be one of {', '.join(FEATURES)}, got {self.features!r}")
        if self.match_method not in MATCH_METHODS:
            raise ConfigError(f"train_jigsaw.match_method: must be one of {', '.join(MATCH_METHODS)}, "
                              f"got {self.match_method!r}")
        for k in ("spacing", "tol", "transfer_max_px"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"train_jigsaw.{k}: must be > 0, got {getattr(self, k)}")
        if self.max_points < 16:
            raise ConfigError(f"train_jigsaw.max_points: must be >= 16, got {self.max_points}")
        if self.min_pair_points < -1 or not self.min_pair_grid or min(self.min_pair_grid) < 0:
            raise ConfigError("train_jigsaw.min_pair_points: -1 (tuned from min_pair_grid, counts >= 0) or a count >= 0")
        if self.seam_refine not in (-1, 0, 1):
            raise ConfigError(f"train_jigsaw.seam_refine: -1 (chosen on val), 0 (off) or 1 (on), got {self.seam_refine}")
        if not self.baseline_grid or min(self.baseline_grid) <= 0:
            raise ConfigError("train_jigsaw.baseline_grid: needs positive distances (m)")
        check_device(self.device, "train_jigsaw")

    def decode(self, min_pair_points: int | None = None, seam_refine: bool | None = None):
        """The decoding of these params (``min_pair_points`` / ``seam_refine`` given, or this config's when
        it is not tuned)."""
        from models.jigsaw import StitchDecodeConfig

        k = self.min_pair_points if min_pair_points is None else min_pair_points
        r = self.seam_refine == 1 if seam_refine is None else bool(seam_refine)
        return StitchDecodeConfig(cls_threshold=self.cls_threshold, method=self.match_method,
                                  min_prob=self.min_prob, max_length=self.max_length or None,
                                  min_pair_points=max(int(k), 0), seam_refine=r)


# ----------------------------------------------------------------------------------------------- data

def _points(arr: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.asarray(arr[f"boundary_{k}"]) for k in ("xyz", "uv", "panel", "loop", "sewing", "partner")}


def load_split(garmages_dir: str | os.PathLike, split: str, ids: list[str] | None = None,
               images: bool = False) -> list[dict[str, Any]]:
    """Garments of a split: ``{"id", "points": {xyz, uv, panel, loop, sewing, partner}, "images"?, "bbox"?}``."""
    from garmage.shards import GarmageDataset
    from models.jigsaw import SHARD_NAMES

    names = list(SHARD_NAMES) + (["images", "bbox"] if images else [])
    keep = set(ids) if ids is not None else None
    out = []
    for gid, arr in GarmageDataset(garmages_dir).iter_arrays(split, names=names):
        if keep is not None and gid not in keep:
            continue
        g: dict[str, Any] = {"id": gid, "points": _points(arr)}
        if images:
            g["images"] = np.asarray(arr["images"], np.float32)
            g["bbox"] = np.asarray(arr["bbox"], np.float64)
        out.append(g)
    return out


def roundtrip_points(vae, images: np.ndarray, bbox: np.ndarray, *, silhouette_only: bool, spacing: float,
                     smooth_px: int = 2):
    """Boundary points re-extracted (at ``INSIDE``, loops smoothed over ``smooth_px``) from the VAE
    reconstruction of one garment's panels.

    images : (P, R, R, 4) float32; bbox : (P, 6) float64. Returns unlabelled ``BoundaryPoints``."""
    import torch

    from garmage.garmage_image import INSIDE
    from garmage.sewing_transfer import extract_smoothed_boundary_points

    x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))
    with torch.no_grad():
        rec = vae.reconstruct(x, silhouette_only=silhouette_only).numpy().transpose(0, 2, 3, 1)
    g = SimpleNamespace(images=np.ascontiguousarray(rec), bbox=bbox, n_panels=len(rec), resolution=rec.shape[1])
    return extract_smoothed_boundary_points(g, spacing, threshold=INSIDE, smooth_px=smooth_px)


def noisy_garment(vae, g: dict[str, Any], kind: str, cfg: JigsawStageConfig) -> dict[str, np.ndarray]:
    """The points of garment ``g`` for input ``kind`` with ground truth (carried over on round trips)."""
    from garmage.sewing_transfer import transfer_sewing_labels

    if kind == "clean":
        return g["points"]
    bp = roundtrip_points(vae, g["images"], g["bbox"], silhouette_only=kind == "silhouette", spacing=cfg.spacing,
                          smooth_px=cfg.smooth_px)
    sew, partner = transfer_sewing_labels(g["points"], bp, g["images"].shape[1], max_px=cfg.transfer_max_px)
    return {"xyz": bp.xyz, "uv": bp.uv, "panel": bp.panel, "loop": bp.loop, "sewing": sew, "partner": partner,
            "n_panels": np.int64(len(g["images"]))}


# ----------------------------------------------------------------------------------------------- evaluation

def _counts(pred_sewing, pred_partner, pts: dict[str, np.ndarray], tol: float) -> dict[str, float]:
    from garmage.sewing_metrics import garment_sewing_counts

    n_panels = int(pts["n_panels"]) if "n_panels" in pts else None
    return garment_sewing_counts(pred_sewing, pred_partner, pts["sewing"], pts["partner"], pts["xyz"],
                                 pts["panel"], n_panels, tol=tol)


def baseline_counts(garments: list[dict[str, np.ndarray]], max_dist: float, tol: float) -> list[dict[str, float]]:
    from garmage.sewing_metrics import mutual_nearest_stitches

    rows = []
    for p in garments:
        partner = mutual_nearest_stitches(p["xyz"], p["panel"], max_dist) if len(p["xyz"]) else np.zeros(0, np.int64)
        rows.append(_counts(partner >= 0, partner, p, tol))
    return rows


def tune_baseline(garments: list[dict[str, np.ndarray]], grid: tuple[float, ...], tol: float) -> tuple[float, float]:
    """The grid distance with the best pooled stitch F1 on ``garments`` (ties: the smaller); ``(d, f1)``."""
    from garmage.sewing_metrics import aggregate_sewing_metrics

    best = (float(grid[0]), -1.0)
    for d in sorted(grid):
        f1 = aggregate_sewing_metrics(baseline_counts(garments, d, tol))["stitch_f1"]
        f1 = f1 if math.isfinite(f1) else 0.0
        if f1 > best[1]:
            best = (float(d), f1)
    return best


def model_predictions(model, garments: list[dict[str, np.ndarray]], decode, device: str,
                      timings: list[tuple[int, float]] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(sewing probability (n,), partner (n,))`` per garment (one garment per forward; ``timings`` gets
    ``(points, seconds)`` of each call, prediction + decoding)."""
    from models.jigsaw import predict_stitches

    out = []
    for p in garments:
        n = len(p["xyz"])
        if n < 2:
            out.append((np.zeros(n, np.float32), np.full(n, -1, np.int64)))
            continue
        t = time.perf_counter()
        pred = predict_stitches(model, [p], decode, batch_size=1, device=device)[0]
        if str(device).startswith("cuda"):
            import torch
            torch.cuda.synchronize()
        if timings is not None:
            timings.append((n, time.perf_counter() - t))
        out.append((pred.sewing_prob, pred.partner))
    return out


def prediction_counts(preds: list[tuple[np.ndarray, np.ndarray]], garments: list[dict[str, np.ndarray]],
                      cfg: JigsawStageConfig, min_pair_points: int = 0, seam_refine: bool = False
                      ) -> list[dict[str, float]]:
    """Per-garment counts of :func:`model_predictions` (weak panel pairs dropped at ``min_pair_points``,
    then, with ``seam_refine``, partners refined along their seams) — the decoding's own order."""
    from models.matching import drop_weak_panel_pairs, refine_along_seams

    rows = []
    for (sp, partner), p in zip(preds, garments):
        q = drop_weak_panel_pairs(partner, p["panel"], min_pair_points)
        if seam_refine:
            q = refine_along_seams(q, p["xyz"], p["loop"])
        rows.append(_counts(sp >= cfg.cls_threshold, q, p, cfg.tol))
    return rows


def tune_seam_refine(preds: list[tuple[np.ndarray, np.ndarray]], garments: list[dict[str, np.ndarray]],
                     cfg: JigsawStageConfig, min_pair_points: int) -> tuple[bool, dict[str, float]]:
    """Whether refining partners along their seams lowers the pooled AMD of ``preds`` on ``garments`` (it
    moves partners, never adds or drops one, so the AMD's coverage is the same both ways);
    ``(on, {"off": AMD_mm, "on": AMD_mm})``."""
    from garmage.sewing_metrics import aggregate_sewing_metrics

    amd = {name: aggregate_sewing_metrics(prediction_counts(preds, garments, cfg, min_pair_points, on))["AMD_mm"]
           for name, on in (("off", False), ("on", True))}
    return bool(math.isfinite(amd["on"]) and (not math.isfinite(amd["off"]) or amd["on"] < amd["off"])), amd


def tune_min_pair_points(preds: list[tuple[np.ndarray, np.ndarray]], garments: list[dict[str, np.ndarray]],
                         cfg: JigsawStageConfig) -> tuple[int, dict[int, float]]:
    """The ``min_pair_grid`` count with the best pooled strict panel F1 of ``preds`` on ``garments`` (ties:
    the smaller); ``(count, {count: panel F1})``."""
    from garmage.sewing_metrics import aggregate_sewing_metrics

    scores: dict[int, float] = {}
    for k in sorted(set(int(x) for x in cfg.min_pair_grid)):
        f1 = aggregate_sewing_metrics(prediction_counts(preds, garments, cfg, k))["panel_f1"]
        scores[k] = f1 if math.isfinite(f1) else 0.0
    best = max(scores, key=lambda k: (scores[k], -k))
    return best, scores


def _finite(d: dict[str, float]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and math.isfinite(float(v))}


def targets(res: dict[str, Any]) -> dict[str, Any]:
    """The issue's targets on VAE round trips: model beats the baseline on AMD and tACC; CP >= 0.95,
    CR >= 0.90, tP >= 0.95. ``{name: {"value", "target", "met"}}``."""
    m, b = res["roundtrip"]["model"], res["roundtrip"]["baseline"]

    def row(v, target, met):
        return {"value": v, "target": target, "met": bool(met)}

    nan = float("nan")
    return {
        "AMD_beats_baseline": row(m.get("AMD_mm", nan), f"< baseline {b.get('AMD_mm', nan):.3f}",
                                  m.get("AMD_mm", math.inf) < b.get("AMD_mm", -math.inf)),
        "tACC_beats_baseline": row(m.get("tACC_paper", nan), f"> baseline {b.get('tACC_paper', nan):.4f}",
                                   m.get("tACC_paper", -math.inf) > b.get("tACC_paper", math.inf)),
        "CP": row(m.get("CP", nan), ">= 0.95", m.get("CP", 0.0) >= 0.95),
        "CR": row(m.get("CR", nan), ">= 0.90", m.get("CR", 0.0) >= 0.90),
        "tP": row(m.get("tP_paper", nan), ">= 0.95", m.get("tP_paper", 0.0) >= 0.95),
    }


# ----------------------------------------------------------------------------------------------- stage

def train_jigsaw(cfg: JigsawStageConfig, garmages_dir: str | os.PathLike, vae_dir: str | os.PathLike,
                 out_dir: str | os.PathLike, on_metrics: Callable[[int, dict[str, float]], None] | None = None,
                 state_dir: str | os.PathLike | None = None,
                 warn: Callable[[str], None] | None = None) -> StageReport:
    """Train on train, select on val, evaluate on test (three input kinds × model / baseline); see the
    module docstring. ``state_dir``: the loop's ``checkpoint.pt`` and the selected weights ``best.pt``
    (resume); removed once the outputs are in place."""
    import torch

    from garmage.config import resolve_device
    from garmage.sewing_metrics import aggregate_sewing_metrics
    from garmage.shards import GarmageDataset
    from models.jigsaw import AugmentConfig, GarmageJigsaw, JigsawBatches, JigsawLoss, jigsaw_config, make_batch
    from models.train import fingerprint, seed_everything, train
    from stages.train_vae import dataset_fingerprint, load_vae, set_threads

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    tc = cfg.train
    ds = GarmageDataset(garmages_dir)
    train_ids, val_ids, test_ids = ds.ids("train"), ds.ids("val"), ds.ids("test")
    if not train_ids:
        raise ValueError(f"{garmages_dir}: the train split holds no garments")
    val_split, test_split = "val", "test"
    if not val_ids:                         # tiny corpora: the last training garments stand in
        k = max(1, len(train_ids) // 5) if len(train_ids) > 1 else 0
        val_ids, train_ids = (train_ids[-k:], train_ids[:-k]) if k else (train_ids, train_ids)
        val_split = "train"
    if not test_ids:
        test_ids, test_split = val_ids, val_split
    val_ids = val_ids[:cfg.val_garments]
    if cfg.test_garments:
        test_ids = test_ids[:cfg.test_garments]
    noisy = [k for k in cfg.train_kinds if k != "clean"]
    train_full = load_split(garmages_dir, "train", train_ids, images=bool(noisy))
    train_g = [g["points"] for g in train_full] if "clean" in cfg.train_kinds else []
    t_prep = time.perf_counter()
    vae = load_vae(vae_dir)                     # the training round trips' and the evaluation's
    if noisy:                                   # round trips of the training garments through the VAE, once
        train_g += [noisy_garment(vae, g, kind, cfg) for kind in noisy for g in train_full]
    for g in train_full:
        g.pop("images", None)
    prep_s = time.perf_counter() - t_prep
    val_g = load_split(garmages_dir, val_split, val_ids, images=True)
    test_g = load_split(garmages_dir, test_split, test_ids, images=True)
    bs = min(tc.batch_size, len(train_g))
    data = JigsawBatches(train_g, bs, max_points=cfg.max_points, augment=AugmentConfig() if cfg.augment else None,
                         seed=tc.seed)
    mcfg = jigsaw_config(cfg.size, features=cfg.features)
    seed_everything(tc.seed)
    model = GarmageJigsaw(mcfg)
    loss = JigsawLoss()
    tcfg = replace(tc, batch_size=bs)
    fp = fingerprint(mcfg.to_dict(), dataset_fingerprint(garmages_dir), sorted(train_ids), cfg.max_points,
                     cfg.augment, sorted(val_ids), list(cfg.train_kinds), _vae_fingerprint(vae_dir) if noisy else "")
    said: list[str] = []

    def _warn(msg: str) -> None:
        said.append(msg)
        (warn or (lambda m: print(f"train_jigsaw: {m}", file=sys.stderr, flush=True)))(msg)

    # --- val-based selection: the weights of the lowest val loss (kept in state_dir for a resume)
    best_path = Path(state_dir) / "best.pt" if state_dir is not None else None
    best: dict[str, Any] = {"loss": math.inf, "step": -1, "state": None}
    if best_path is not None and best_path.is_file():
        saved = torch.load(best_path, map_location="cpu", weights_only=False)
        if saved.get("fingerprint") == fp:
            best.update(loss=saved["loss"], step=saved["step"], state=saved["state"])
    val_batches = [make_batch([g["points"] for g in val_g[i:i + bs]], max_points=cfg.max_points,
                              ring_width=mcfg.loop_kernel) for i in range(0, len(val_g), bs)]
    step_box = {"step": 0}

    def on_m(step: int, m: dict[str, float]) -> None:
        step_box["step"] = step
        if on_metrics is not None:
            on_metrics(step, m)

    def val_fn(m) -> dict[str, float]:
        dev = next(m.parameters()).device
        tot = []
        for b in val_batches:
            b = type(b)(**{f.name: getattr(b, f.name).to(dev) for f in dataclasses.fields(b)})
            tot.append(float(loss(m, b)["loss"]))
        v = float(np.mean(tot)) if tot else math.inf
        if v < best["loss"]:
            best.update(loss=v, step=step_box["step"],
                        state={k: t.detach().cpu().clone() for k, t in m.state_dict().items()})
            if best_path is not None:
                best_path.parent.mkdir(parents=True, exist_ok=True)
                torch.save({"fingerprint": fp, **best}, best_path)
        return {"loss": v}

    with staged_output(out_dir) as tmp:
        res = train(model, loss, data, tcfg, out_dir=tmp, state_dir=state_dir, resume=state_dir is not None,
                    fingerprint=fp, val_fn=val_fn if val_batches else None, on_metrics=on_m, warn=_warn,
                    device=device, model_config={"model": mcfg.to_dict(), "model_class": "GarmageJigsaw",
                                                 "stage": to_dict(cfg)})
        (tmp / "checkpoint.pt").unlink(missing_ok=True)
        final_step = res.step
        if best["state"] is not None:
            model.load_state_dict(best["state"])
            torch.save({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, tmp / "model.pt")
        model.eval()
        train_s = time.perf_counter() - t0

        # --- evaluation: 3 kinds x (model, baseline) on test; baseline threshold tuned on val per kind
        t_eval = time.perf_counter()
        results: dict[str, Any] = {}
        timings: list[tuple[int, float]] = []
        val_by_kind = {kind: [noisy_garment(vae, g, kind, cfg) for g in val_g] for kind in KINDS}
        min_pair, pair_scores = max(cfg.min_pair_points, 0), {}
        refine, refine_amd = cfg.seam_refine == 1, {}
        if (cfg.min_pair_points < 0 or cfg.seam_refine < 0) and val_g:   # on the val round trips (the DiT's geometry)
            vp = val_by_kind["roundtrip"]
            vpred = model_predictions(model, vp, cfg.decode(0, False), device)
            if cfg.min_pair_points < 0:
                min_pair, pair_scores = tune_min_pair_points(vpred, vp, cfg)
            if cfg.seam_refine < 0:
                refine, refine_amd = tune_seam_refine(vpred, vp, cfg, min_pair)
        decode = cfg.decode(min_pair, refine)
        atomic_write_json(tmp / "decode.json", {"min_pair_points": int(min_pair),
                                                "tuned": cfg.min_pair_points < 0 and bool(val_g),
                                                "val_roundtrip_panel_f1": {str(k): v for k, v in pair_scores.items()},
                                                "seam_refine": bool(refine),
                                                "seam_refine_tuned": cfg.seam_refine < 0 and bool(val_g),
                                                "val_roundtrip_amd_mm": refine_amd})
        for kind in KINDS:
            val_pts = val_by_kind[kind]
            test_pts = [noisy_garment(vae, g, kind, cfg) for g in test_g]
            d, f1_val = tune_baseline(val_pts, cfg.baseline_grid, cfg.tol)
            base = aggregate_sewing_metrics(baseline_counts(test_pts, d, cfg.tol))
            preds = model_predictions(model, test_pts, decode, device, timings if kind == "clean" else None)
            mod = aggregate_sewing_metrics(prediction_counts(preds, test_pts, cfg))
            if kind == "roundtrip" and test_pts:      # what the errors look like, on the first test garment
                from garmage.render.seams import seam_comparison

                p0 = test_pts[0]
                seam_comparison(p0["xyz"], p0["panel"], p0["partner"], preds[0][1], tmp / "seams_roundtrip.png",
                                tol=cfg.tol, title=f"{test_g[0]['id']}: VAE round trip, true vs predicted stitches")
            results[kind] = {"model": mod, "baseline": base, "baseline_max_dist_m": d,
                             "baseline_val_stitch_f1": f1_val,
                             "points_per_garment": float(np.mean([len(p["xyz"]) for p in test_pts])),
                             "sewing_fraction": float(np.mean(np.concatenate([p["sewing"] for p in test_pts])))}
        eval_s = time.perf_counter() - t_eval
        model.cpu()
        pts_n = np.array([n for n, _ in timings], np.float64)
        secs = np.array([s for _, s in timings], np.float64)
        peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        inference = {  # clean inputs
            "seconds_per_garment": float(secs.mean()) if len(secs) else float("nan"),
            "seconds_per_garment_max": float(secs.max()) if len(secs) else float("nan"),
            "points_per_garment": float(pts_n.mean()) if len(pts_n) else float("nan"),
            "seconds_per_1000_points": float((secs / np.maximum(pts_n, 1)).mean() * 1000) if len(secs) else float("nan"),
            "device": str(device), "threads": int(torch.get_num_threads()),
        }
        if str(device).startswith("cuda"):
            inference["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2 ** 20
        report_json = {
            "tol_m": cfg.tol, "splits": {"train": len(train_full), "val": len(val_g), "test": len(test_g),
                                         "val_split": val_split, "test_split": test_split},
            **results,
            "selection": {"val_loss_best": best["loss"], "val_step_best": best["step"], "final_step": final_step},
            "decode": {"min_pair_points": int(min_pair), "val_roundtrip_panel_f1": pair_scores,
                       "seam_refine": bool(refine), "val_roundtrip_amd_mm": refine_amd},
            "targets": targets(results), "inference": inference,
            "peak_rss_mb": peak_rss, "train_seconds": train_s, "eval_seconds": eval_s,
            "train_inputs": {"kinds": list(cfg.train_kinds), "items": len(train_g), "prepare_seconds": prep_s},
        }
        atomic_write_json(tmp / "metrics.json", json.loads(json.dumps(report_json, default=float)))
        hist = list(res.history)
        atomic_write_json(tmp / "history.json", hist)
        first = float(np.mean([h["loss"] for h in hist[: max(1, len(hist) // 10)]])) if hist else float("nan")
        last = float(np.mean([h["loss"] for h in hist[-max(1, len(hist) // 10):]])) if hist else float("nan")
        figures: dict[str, float] = {
            "train_garments": float(len(train_full)), "train_items": float(len(train_g)), "val_garments": float(len(val_g)),
            "test_garments": float(len(test_g)), "steps": float(res.step), "planned_steps": float(res.planned_steps),
            "clock_bound": float(res.clock_bound), "loss_first": first, "loss_last": last,
            "val_loss_best": best["loss"], "val_step_best": float(best["step"]),
            "min_pair_points": float(min_pair), "seam_refine": float(refine), "peak_rss_mb": peak_rss, **{f"inference_{k}": v for k, v in inference.items()
                                        if isinstance(v, float)},
        }
        for kind in KINDS:
            for who in ("model", "baseline"):
                figures.update({f"{kind}_{who}_{k}": v for k, v in results[kind][who].items()})
            figures[f"{kind}_baseline_max_dist_m"] = results[kind]["baseline_max_dist_m"]
        figures = _finite(figures)
        run = {"precision": res.precision, "clock_bound": res.clock_bound, "resumed_from": res.resumed_from,
               "warnings": res.warnings + [m for m in said if m not in res.warnings], "device": str(device)}
        write_manifest(tmp, "train_jigsaw", {"input": str(garmages_dir), "vae": str(vae_dir), **to_dict(cfg)},
                       figures, [], [], extra={"run": run})
    if state_dir is not None:
        for f in ("checkpoint.pt", "best.pt"):
            (Path(state_dir) / f).unlink(missing_ok=True)
    figures.update({"seconds": time.perf_counter() - t0, "train_seconds": train_s, "eval_seconds": eval_s})
    ref_kind = "roundtrip"
    return StageReport("train_jigsaw", Path(out_dir), figures, [], {
        "history": hist, "model": model, "metrics": results, "tags": {"precision": res.precision},
        "decode": decode,
        "artifacts": [str(p) for p in [Path(out_dir) / "seams_roundtrip.png"] if p.is_file()],
        "metrics_files": {METRICS_FILE: json.loads((Path(out_dir) / "metrics.json").read_text())},
        "selection": {"metric": f"{ref_kind}_AMD_mm", "value": results[ref_kind]["model"]["AMD_mm"]},
        "reference": {"dataset": dataset_fingerprint(garmages_dir), "split": test_split,
                      "test_garments": len(test_g), "vae": _vae_fingerprint(vae_dir), "kind": ref_kind},
    })


def _vae_fingerprint(vae_dir: str | os.PathLike) -> str:
    from stages.common import sha256_file

    p = Path(vae_dir) / "model.pt"
    return sha256_file(p)[:16] if p.is_file() else "missing"


def load_jigsaw(checkpoint_dir: str | os.PathLike):
    """The GarmageJigsaw of a ``train_jigsaw`` output folder, in eval mode."""
    from models.jigsaw import GarmageJigsaw, JigsawConfig
    from models.train import load_weights

    d = Path(checkpoint_dir)
    conf = json.loads((d / "config.json").read_text())
    model = GarmageJigsaw(JigsawConfig(**conf["model"]["model"]))
    return load_weights(model, d).eval()


#: Boundary points one garment may give the Jigsaw at inference. The release trains on 2,500; a real garment
#: at 1 cm has ~1,000-4,000. More (a generated garment whose 3D box is metres wide, or a speckled alpha) is
#: re-extracted at a coarser spacing: the model's global attention and the Sinkhorn support grow as n²
#: (near-uniform scores keep every entry: ~60 B each), so 5,000 points bound one garment at ~1.5 GB.
MAX_INFERENCE_POINTS = 5000


def decode_config(checkpoint_dir: str | os.PathLike):
    """The :class:`models.jigsaw.StitchDecodeConfig` a ``train_jigsaw`` folder was evaluated with: the stage's
    thresholds from ``config.json`` and the tuned ``min_pair_points`` from ``decode.json`` (absent in folders
    of older versions: 0)."""
    d = Path(checkpoint_dir)
    st = json.loads((d / "config.json").read_text()).get("model", {}).get("stage", {})
    tuned = json.loads((d / "decode.json").read_text()) if (d / "decode.json").is_file() else {}
    keys = ("cls_threshold", "match_method", "min_prob", "max_length")
    cfg = JigsawStageConfig(**{k: st[k] for k in keys if k in st})
    return cfg.decode(int(tuned.get("min_pair_points", max(int(st.get("min_pair_points", 0)), 0))),
                      bool(tuned.get("seam_refine", int(st.get("seam_refine", 0)) == 1)))


def stitch_garmage(model, images: np.ndarray, bbox: np.ndarray, decode=None, *, spacing: float = 0.01,
                   threshold: float | None = None, smooth_px: int = 2, device: str = "cpu",
                   max_points: int = MAX_INFERENCE_POINTS) -> tuple[np.ndarray, np.ndarray, int]:
    """Predict the stitches of one Garmage (any resolution; its stored stitches are not read).

    images : (N, R, R, 4) float32 — normalised xyz + alpha; bbox : (N, 6) float64 — centre, half-extent.
    threshold : inside threshold of the boundary extraction (default ``INSIDE = 0.5``: generated and
        ground-truth Garmages alike).
    smooth_px : loop smoothing before resampling (:func:`garmage.sewing_transfer.extract_smoothed_boundary_points`).
    max_points : more boundary points than this at ``spacing`` are re-extracted at the spacing that gives
        about ``max_points`` (:data:`MAX_INFERENCE_POINTS`).
    Returns ``stitches (M, 2, 2) float32`` (panel–pixel domain), ``stitch_prob (M,) float32`` and the
    number of boundary points.
    """
    from garmage.garmage_image import INSIDE
    from garmage.sewing_transfer import extract_smoothed_boundary_points
    from models.jigsaw import StitchDecodeConfig, predict_stitches

    images = np.asarray(images, np.float32)
    bbox = np.asarray(bbox, np.float64)
    if images.ndim != 4 or images.shape[-1] != 4 or images.shape[1] != images.shape[2]:
        raise ValueError(f"images must be (N, R, R, 4), got {images.shape}")
    if bbox.shape != (len(images), 6):
        raise ValueError(f"bbox must be ({len(images)}, 6), got {bbox.shape}")
    if not (np.isfinite(images).all() and np.isfinite(bbox).all()):
        raise ValueError("images or bbox hold non-finite values")
    g = SimpleNamespace(images=images, bbox=bbox, n_panels=len(images), resolution=images.shape[1])
    thr = INSIDE if threshold is None else threshold
    bp = extract_smoothed_boundary_points(g, spacing, threshold=thr, smooth_px=smooth_px)
    for _ in range(4):   # arc length scales with the spacing, so one re-extraction nearly always suffices
        if len(bp.xyz) <= max_points:
            break
        spacing *= 1.05 * len(bp.xyz) / max_points
        bp = extract_smoothed_boundary_points(g, spacing, threshold=thr, smooth_px=smooth_px)
    if len(bp.xyz) > max_points:
        raise ValueError(f"{len(bp.xyz)} boundary points at a {spacing:.3g} m spacing, over max_points={max_points}")
    n = len(bp.xyz)
    if n < 2:
        return np.zeros((0, 2, 2), np.float32), np.zeros(0, np.float32), n
    pred = predict_stitches(model, [bp], decode or StitchDecodeConfig(), batch_size=1, device=device)[0]
    return pred.stitches.astype(np.float32), pred.stitch_prob.astype(np.float32), n
