"""The condition-encoder stages: ``train_sketch`` and ``train_points`` (paper §4.2.3), each with its cached embeddings.

Both read ``data/garmages/`` (the sketches / point clouds the rasterize stage aligned with every garment),
train their encoder on the ``train`` split through the shared loop (:func:`models.train.train`: EMA,
resume from ``state_dir``, atomic checkpoints), measure it on ``val`` and ``test``, and encode every garment
of every split once, as ``embed_text`` does for the captions (the DiT trains on the cache; generation
encodes a user's file with the same weights). Two stages, not one, so that they run side by side in the
flow and a change to one does not retrain the other.

``checkpoints/sketch/`` (``train_sketch``)::

    model.pt, config.json   the SketchEncoder (the loop's files; absent with ``encoder: dinov2``)
    encoder.json            kind (trained | dinov2), dinov2 folder, preprocessing (size, fill, line_px), dim, tokens
    embeddings.npz          ids (G,), split (G,), tokens (V, G, 64, C) float16 (V = sketch views), mask (V, G, 64)
    metrics.json            val/test patch-label F1, category accuracy, label-set F1; history.json; manifest.json

``checkpoints/points/`` (``train_points``)::

    model.pt, config.json   the PointEncoder
    encoder.json            n_points, origin, dim, tokens
    embeddings.npz          ids, split, tokens (V, G, 32, C) float16 (V = random-density FPS variants;
                            variant 0 = the whole cloud, the inference path), mask (V, G, 32)
    metrics.json            val/test mIoU and per-label IoU of the segmentation; history.json; manifest.json
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_path, atomic_write_json
from models.train_config import TrainConfig
from stages.common import StageReport, staged_output, write_manifest


def _sketch_train_default() -> TrainConfig:
    return TrainConfig(steps=250, batch_size=32, lr=2e-3, weight_decay=1e-4, grad_clip=1.0, warmup_steps=20,
                       precision="auto", seed=0, ema_decay=0.99, log_every=10, progress=False, max_seconds=300.0)


def _points_train_default() -> TrainConfig:
    return TrainConfig(steps=200, batch_size=16, lr=2e-3, weight_decay=1e-4, grad_clip=1.0, warmup_steps=20,
                       precision="auto", seed=0, ema_decay=0.99, log_every=10, progress=False, max_seconds=300.0)


@dataclass(frozen=True)
class SketchStageConfig:
    """Train the sketch encoder (``checkpoints/sketch/``) and cache every garment's sketch tokens.

    encoder : ``trained`` (the default: :class:`models.sketch_encoder.SketchEncoder` trained here),
        ``dinov2`` (frozen DINOv2 from ``dinov2_weights``; missing = one-line error) or ``auto`` (DINOv2
        when its folder exists, else ``trained``, said in one line).
    dinov2_weights : a transformers ``Dinov2Model`` folder on disk.
    size, widths, dim, grid, token_grid : the encoder (:class:`models.sketch_encoder.SketchEncoderConfig`):
        dense ``grid`` x ``grid`` targets, ``token_grid`` x ``token_grid`` condition tokens.
    flip : also train on the mirrored sketches (labels have no left/right).
    train : the loop's :class:`models.train.TrainConfig`.
    """

    encoder: str = "trained"
    dinov2_weights: str = ""
    size: int = 128
    widths: tuple[int, ...] = (16, 32, 64, 128)
    dim: int = 128
    grid: int = 8
    token_grid: int = 4
    flip: bool = True
    threads: int = 0
    device: str = "cpu"
    train: TrainConfig = field(default_factory=_sketch_train_default)

    def __post_init__(self) -> None:
        from models.sketch_encoder import SKETCH_ENCODERS

        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        if self.encoder not in SKETCH_ENCODERS:
            raise ConfigError(f"train_sketch.encoder: must be one of {', '.join(SKETCH_ENCODERS)}, got {self.encoder!r}")
        try:
            self.model_config()
        except ValueError as e:
            raise ConfigError(f"train_sketch: {e}") from None
        check_device(self.device, "train_sketch")

    def model_config(self):
        from models.sketch_encoder import SketchEncoderConfig

        return SketchEncoderConfig(size=self.size, widths=self.widths, dim=self.dim, grid=self.grid,
                                   token_grid=self.token_grid)


@dataclass(frozen=True)
class PointStageConfig:
    """Train the point-cloud encoder (``checkpoints/points/``) for panel-label segmentation; cache its tokens.

    n_points : points per cloud (FPS). variants : cached embeddings per garment (variant 0 = the whole
    cloud; others keep a random 50-100 % of it first: the paper's varying sampling density). mirror :
    also train on x-mirrored clouds. sa1_centres, sa1_k, sa2_centres, sa2_k, dim : the encoder.
    """

    n_points: int = 512
    variants: int = 4
    mirror: bool = True
    sa1_centres: int = 128
    sa1_k: int = 16
    sa2_centres: int = 32
    sa2_k: int = 16
    dim: int = 128
    threads: int = 0
    device: str = "cpu"
    train: TrainConfig = field(default_factory=_points_train_default)

    def __post_init__(self) -> None:
        if self.variants < 1:
            raise ConfigError(f"train_points.variants: must be >= 1, got {self.variants}")
        try:
            self.model_config()
        except ValueError as e:
            raise ConfigError(f"train_points: {e}") from None
        check_device(self.device, "train_points")

    def model_config(self):
        from models.point_encoder import PointEncoderConfig

        return PointEncoderConfig(n_points=self.n_points, sa1_centres=self.sa1_centres, sa1_k=self.sa1_k,
                                  sa2_centres=self.sa2_centres, sa2_k=self.sa2_k, dim=self.dim)


#################################################################################
#                                    Helpers                                     #
#################################################################################

def _read(garmages_dir: str | os.PathLike, names: list[str]) -> list[tuple[str, str, dict[str, np.ndarray]]]:
    """``(id, split, arrays)`` of every garment, splits in the order train, val, test."""
    from garmage.shards import SPLITS, GarmageDataset

    ds = GarmageDataset(garmages_dir)
    return [(gid, split, arr) for split in SPLITS for gid, arr in ds.iter_arrays(split, names=names)]


def _category(meta: np.ndarray) -> int:
    from garmage.garment import CATEGORIES

    c = json.loads(str(meta)).get("category", "unknown")
    return CATEGORIES.index(c) if c in CATEGORIES else CATEGORIES.index("unknown")


@dataclass
class _Start:
    """What both stages set up first: the clock, the device, the one-line warnings, the garments."""

    t0: float
    device: Any
    said: list[str]
    warn: Callable[[str], None]
    recs: list[tuple[str, str, dict[str, np.ndarray]]]


def _start(stage: str, cfg: Any, garmages_dir: str | os.PathLike, names: list[str],
           warn: Callable[[str], None] | None) -> _Start:
    from garmage.config import resolve_device
    from stages.train_vae import set_threads

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    said: list[str] = []

    def _w(msg: str) -> None:
        said.append(msg)
        (warn or (lambda m: print(f"{stage}: {m}", file=sys.stderr, flush=True)))(msg)

    recs = _read(garmages_dir, names)
    if not recs:
        raise ValueError(f"{garmages_dir}: no garments")
    return _Start(t0, resolve_device(cfg.device), said, _w, recs)


def _save_embeddings(path: Path, ids: list[str], splits: list[str], tokens: np.ndarray) -> None:
    with atomic_path(path) as p:
        with open(p, "wb") as f:
            np.savez(f, ids=np.array(ids), split=np.array(splits), tokens=tokens.astype(np.float16),
                     mask=np.ones(tokens.shape[:3], bool))


def load_embeddings(folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """``embeddings.npz`` of a ``train_sketch`` / ``train_points`` output (tokens stay float16)."""
    p = Path(folder) / "embeddings.npz"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no condition embeddings (run train_sketch / train_points)")
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _loop_figures(res, hist: list[dict[str, float]]) -> dict[str, float]:
    n10 = max(1, len(hist) // 10)
    first = float(np.mean([h["loss"] for h in hist[:n10]])) if hist else float("nan")
    last = float(np.mean([h["loss"] for h in hist[-n10:]])) if hist else float("nan")
    return {"train_loss_first": first, "train_loss_last": last, "steps": float(res.step),
            "planned_steps": float(res.planned_steps), "clock_bound": float(res.clock_bound),
            "precision_bf16": float(res.precision == "bf16"), "train_seconds": float(res.seconds)}


#################################################################################
#                                   train_sketch                                 #
#################################################################################

def sketch_dataset(records, size: int = 128, fill: float = 0.9, line_px: int = 2, grid: int = 8
                   ) -> dict[str, np.ndarray]:
    """Prepared sketches and targets of ``_read`` records: images (G, V, S, S) uint8, patch (G, V, grid², 16)
    bool, category (G,), presence (G, 16) bool."""
    from garmage.garment import LABELS
    from models.sketch_encoder import patch_label_targets, prepare_sketch

    nl = len(LABELS)
    imgs, patch, cats, pres = [], [], [], []
    for gid, _, a in records:
        sk = a["sketch_images"]
        if sk.ndim != 3 or len(sk) == 0:
            raise ValueError(f"{gid}: no sketches in the Garmage dataset (rasterize.sketch_views must be >= 1)")
        lab = np.asarray(a["labels"])[np.asarray(a["pc_panel"])] if len(a.get("pc_points", ())) else np.zeros(0, int)
        gi, gp = [], []
        for v in range(len(sk)):
            im, tr = prepare_sketch(sk[v], size, fill, line_px, return_transform=True)
            gi.append(im.astype(np.uint8))
            gp.append(patch_label_targets(a["pc_points"], lab, a["sketch_c2w"][v], float(a["sketch_fov_x"]),
                                          sk.shape[-1], tr, size, grid, nl) if len(lab) else
                      np.zeros((grid * grid, nl), bool))
        imgs.append(np.stack(gi)), patch.append(np.stack(gp))
        cats.append(_category(a["meta"]))
        p = np.zeros(nl, bool)
        p[np.asarray(a["labels"])] = True
        pres.append(p)
    return {"images": np.stack(imgs), "patch": np.stack(patch), "category": np.array(cats, np.int64),
            "presence": np.stack(pres)}


def _flip_patch(patch: np.ndarray, grid: int) -> np.ndarray:
    s = patch.shape
    return patch.reshape(*s[:-2], grid, grid, s[-1])[..., ::-1, :].reshape(s)


@dataclass(frozen=True)
class _SketchScore:
    patch_f1: float
    category_accuracy: float
    presence_f1: float


def _score_sketch(model, images: np.ndarray, patch: np.ndarray, cats: np.ndarray, pres: np.ndarray) -> _SketchScore:
    import torch

    if len(images) == 0:
        return _SketchScore(float("nan"), float("nan"), float("nan"))
    with torch.no_grad():
        x = torch.from_numpy(images.astype(np.float32)).unsqueeze(1)
        tok = torch.cat([model.dense(x[i:i + 64]) for i in range(0, len(x), 64)])
        out = model.heads(tok)
    pp, pt = out["patch"].cpu().numpy() > 0, patch
    qq, qt = out["presence"].cpu().numpy() > 0, pres

    def f1(p, t):
        tp = (p & t).sum()
        return float(2 * tp / max(p.sum() + t.sum(), 1))

    return _SketchScore(f1(pp, pt), float((out["category"].argmax(-1).cpu().numpy() == cats).mean()), f1(qq, qt))


def train_sketch(cfg: SketchStageConfig, garmages_dir: str | os.PathLike, out_dir: str | os.PathLike,
                 on_metrics: Callable[[int, dict[str, float]], None] | None = None,
                 state_dir: str | os.PathLike | None = None,
                 warn: Callable[[str], None] | None = None) -> StageReport:
    """Train (or, for DINOv2, load) the sketch encoder and cache every garment's tokens; see the module docstring."""
    import torch

    from models.sketch_encoder import SketchBatch, SketchEncoder, SketchLoss, load_sketch_encoder
    from models.train import EpochBatches, fingerprint, seed_everything, train
    from stages.train_vae import dataset_fingerprint

    st = _start("train_sketch", cfg, garmages_dir, ["sketch_images", "sketch_c2w", "sketch_fov_x", "pc_points",
                                                    "pc_panel", "labels", "meta"], warn)
    t0, device, said, _warn, recs = st.t0, st.device, st.said, st.warn, st.recs
    mc = cfg.model_config()
    ids, splits = [r[0] for r in recs], np.array([r[1] for r in recs])
    data = sketch_dataset(recs, mc.size, mc.fill, mc.line_px, mc.grid)
    t_prep = time.perf_counter() - t0
    G, V = data["images"].shape[:2]
    kind = cfg.encoder
    model = None
    if kind in ("dinov2", "auto"):
        try:
            model = load_sketch_encoder("dinov2", dinov2_weights=cfg.dinov2_weights, grid=mc.token_grid).to(device)
            kind = "dinov2"
        except FileNotFoundError as e:
            if kind == "dinov2":
                raise
            _warn(f"{e}; using the trained sketch encoder")
            kind = "trained"
    tr = np.flatnonzero(splits == "train")
    if len(tr) == 0:
        raise ValueError(f"{garmages_dir}: the train split holds no garments")
    res, hist = None, []
    with staged_output(out_dir) as tmp:
        if kind == "trained":
            img = data["images"][tr].reshape(-1, mc.size, mc.size)
            pat = data["patch"][tr].reshape(-1, mc.grid ** 2, data["patch"].shape[-1])
            cat = np.repeat(data["category"][tr], V)
            pre = np.repeat(data["presence"][tr], V, axis=0)
            if cfg.flip:
                img = np.concatenate([img, img[:, :, ::-1]])
                pat = np.concatenate([pat, _flip_patch(pat, mc.grid)])
                cat, pre = np.concatenate([cat, cat]), np.concatenate([pre, pre])
            T_img = torch.from_numpy(np.ascontiguousarray(img))
            T_pat, T_cat, T_pre = torch.from_numpy(pat), torch.from_numpy(cat), torch.from_numpy(pre)

            def make(idx: np.ndarray) -> SketchBatch:
                i = torch.from_numpy(idx)
                return SketchBatch(T_img[i].float().unsqueeze(1), T_pat[i].float(), T_cat[i], T_pre[i].float())

            tc = cfg.train
            bs = min(tc.batch_size, len(img))
            batches = EpochBatches(len(img), bs, make, seed=tc.seed)
            seed_everything(tc.seed)
            model = SketchEncoder(mc)
            fp = fingerprint(mc.to_dict(), dataset_fingerprint(garmages_dir), cfg.flip)
            res = train(model, SketchLoss(), batches, replace(tc, batch_size=bs), out_dir=tmp, state_dir=state_dir,
                        resume=state_dir is not None, fingerprint=fp, on_metrics=on_metrics, warn=_warn,
                        device=device, model_config=mc.to_dict())
            (tmp / "checkpoint.pt").unlink(missing_ok=True)
            hist = list(res.history)
        model = model.cpu().eval()
        t1 = time.perf_counter()
        tokens = np.stack([model.encode(data["images"][:, v].astype(np.float32)) for v in range(V)])  # (V, G, L, C)
        embed_s = time.perf_counter() - t1
        _save_embeddings(tmp / "embeddings.npz", ids, splits.tolist(), tokens)
        metrics: dict[str, float] = {}
        if kind == "trained":
            for split in ("val", "test"):
                k = np.flatnonzero(splits == split)
                s = _score_sketch(model, data["images"][k].reshape(-1, mc.size, mc.size),
                                  data["patch"][k].reshape(-1, mc.grid ** 2, data["patch"].shape[-1]),
                                  np.repeat(data["category"][k], V), np.repeat(data["presence"][k], V, axis=0))
                metrics.update({f"{split}_{n}": v for n, v in dataclasses.asdict(s).items()})
            atomic_write_json(tmp / "history.json", hist)
        enc = {"encoder": kind, "dinov2_weights": cfg.dinov2_weights if kind == "dinov2" else "",
               "size": mc.size, "fill": mc.fill, "line_px": mc.line_px, "grid": mc.token_grid, "dim": int(tokens.shape[-1]),
               "tokens": int(tokens.shape[2]), "views": int(V)}
        atomic_write_json(tmp / "encoder.json", enc)
        atomic_write_json(tmp / "metrics.json", metrics)
        figures = {**metrics, "garments": float(G), "views": float(V), "train_images": float(len(tr) * V * (2 if cfg.flip else 1)),
                   "prepare_seconds": t_prep, "embed_seconds": embed_s, "dim": float(tokens.shape[-1]),
                   "parameters": float(sum(p.numel() for p in model.parameters()))}
        if res is not None:
            figures.update(_loop_figures(res, hist))
        write_manifest(tmp, "train_sketch", {"input": str(garmages_dir), **to_dict(cfg)}, figures, [], [],
                       extra={"run": {"encoder": kind, "warnings": said,
                                      "precision": res.precision if res else "fp32"}})
    if state_dir is not None:
        (Path(state_dir) / "checkpoint.pt").unlink(missing_ok=True)
    figures["seconds"] = time.perf_counter() - t0
    return StageReport("train_sketch", Path(out_dir), figures, [], {"history": hist, "metrics": metrics})


#################################################################################
#                                   train_points                                 #
#################################################################################

def point_variants(clouds: list[np.ndarray], n_points: int, variants: int, seed: int) -> np.ndarray:
    """(G, V, n, 3) normalised FPS subsets of every garment's cloud (batched FPS over garments of equal size).
    Variant 0 is :func:`models.point_encoder.prepare_points` of the whole cloud (the inference path);
    variant ``v > 0`` first keeps a random 50-100 % of the points (the paper's varying densities)."""
    import torch

    from models.point_encoder import prepare_points
    from models.point_ops import farthest_point_sample

    q = np.stack([prepare_points(c, len(c), name="pc_points") for c in clouds])  # (G, P, 3) normalised
    G, P, _ = q.shape
    rng = np.random.default_rng(seed)
    out = []
    for v in range(variants):
        mask = np.ones((G, P), bool)
        if v > 0:
            keep = rng.uniform(0.5, 1.0, G)
            mask = rng.random((G, P)) < keep[:, None]
            mask[np.arange(G), rng.integers(0, P, G)] = True
        order = np.argsort(~mask, axis=1, kind="stable") if v > 0 else np.tile(np.arange(P), (G, 1))
        qs = np.take_along_axis(q, order[..., None], 1)                             # kept points first
        ms = np.take_along_axis(mask, order, 1)
        idx = farthest_point_sample(torch.from_numpy(qs), min(n_points, P), torch.from_numpy(ms)).numpy()
        out.append(np.take_along_axis(qs, idx[..., None], 1))                       # (G, n, 3)
    return np.stack(out, 1)


def train_points(cfg: PointStageConfig, garmages_dir: str | os.PathLike, out_dir: str | os.PathLike,
                 on_metrics: Callable[[int, dict[str, float]], None] | None = None,
                 state_dir: str | os.PathLike | None = None,
                 warn: Callable[[str], None] | None = None) -> StageReport:
    """Train the point encoder for per-point panel labels, report mIoU, cache tokens; see the module docstring."""
    import torch

    from garmage.garment import LABELS
    from models.point_encoder import ORIGIN, PointBatch, PointEncoder, SegLoss, confusion, miou
    from models.train import EpochBatches, fingerprint, seed_everything, train
    from stages.train_vae import dataset_fingerprint

    st = _start("train_points", cfg, garmages_dir, ["pc_points", "pc_panel", "labels"], warn)
    t0, device, said, _warn, recs = st.t0, st.device, st.said, st.warn, st.recs
    mc = cfg.model_config()
    ids, splits = [r[0] for r in recs], np.array([r[1] for r in recs])
    from scipy.spatial import cKDTree

    clouds = [np.asarray(a["pc_points"]) for _, _, a in recs]
    for (gid, _, _), c in zip(recs, clouds):
        if len(c) < cfg.n_points or len(c) != len(clouds[0]):
            raise ValueError(f"{gid}: {len(c)} cloud points; every garment needs the same count, at least "
                             f"train_points.n_points {cfg.n_points} (rasterize.point_cloud_points)")
    pts_a = point_variants(clouds, cfg.n_points, cfg.variants, seed=cfg.train.seed)  # (G, V, n, 3)
    labs = []
    for (_, _, a), c, v in zip(recs, clouds, pts_a):
        lab = np.asarray(a["labels"])[np.asarray(a["pc_panel"])]
        # labels of the chosen points: their original point's (the subsets are points of the cloud)
        labs.append(lab[cKDTree(c - ORIGIN).query(v.reshape(-1, 3))[1]].reshape(v.shape[:2]))
    lab_a = np.stack(labs)                                                      # (G, V, n)
    t_prep = time.perf_counter() - t0
    tr = np.flatnonzero(splits == "train")
    if len(tr) == 0:
        raise ValueError(f"{garmages_dir}: the train split holds no garments")
    X = pts_a[tr].reshape(-1, *pts_a.shape[2:])
    Y = lab_a[tr].reshape(-1, lab_a.shape[2])
    if cfg.mirror:
        X = np.concatenate([X, X * np.array([-1.0, 1.0, 1.0], np.float32)])
        Y = np.concatenate([Y, Y])
    TX, TY = torch.from_numpy(np.ascontiguousarray(X)), torch.from_numpy(Y.astype(np.int64))

    def make(idx: np.ndarray) -> PointBatch:
        i = torch.from_numpy(idx)
        return PointBatch(TX[i], TY[i])

    tc = cfg.train
    bs = min(tc.batch_size, len(X))
    batches = EpochBatches(len(X), bs, make, seed=tc.seed)
    seed_everything(tc.seed)
    model = PointEncoder(mc)
    fp = fingerprint(mc.to_dict(), dataset_fingerprint(garmages_dir), cfg.variants, cfg.mirror)
    with staged_output(out_dir) as tmp:
        freq = np.bincount(Y.ravel(), minlength=len(LABELS)).astype(np.float64)
        weight = np.where(freq > 0, (freq.sum() / np.maximum(freq, 1)) ** 0.5, 0.0)  # rare labels count more
        weight = weight / weight[freq > 0].mean()
        res = train(model, SegLoss(torch.tensor(weight, dtype=torch.float32)), batches, replace(tc, batch_size=bs), out_dir=tmp, state_dir=state_dir,
                    resume=state_dir is not None, fingerprint=fp, on_metrics=on_metrics, warn=_warn, device=device,
                    model_config=mc.to_dict())
        (tmp / "checkpoint.pt").unlink(missing_ok=True)
        hist = list(res.history)
        model = model.cpu().eval()
        nl = len(LABELS)
        metrics: dict[str, Any] = {}
        t1 = time.perf_counter()
        toks, pred0 = [], []
        with torch.no_grad():
            for v in range(pts_a.shape[1]):
                chunks = [torch.from_numpy(np.ascontiguousarray(pts_a[i:i + 32, v])) for i in range(0, len(pts_a), 32)]
                if v == 0:                                     # the whole cloud: tokens and the segmentation
                    fs = [model.features(c) for c in chunks]
                    toks.append(np.concatenate([f["tokens"].numpy() for f in fs]))
                    pred0 = np.concatenate([f["logits"].argmax(-1).numpy() for f in fs])   # (G, n)
                else:
                    toks.append(np.concatenate([model(c).numpy() for c in chunks]))
        tokens = np.stack(toks)                                                 # (V, G, S2, dim)
        embed_s = time.perf_counter() - t1
        per_class: dict[str, dict[str, float]] = {}
        for split in ("val", "test"):
            k = np.flatnonzero(splits == split)
            m, iou = miou(confusion(pred0[k], lab_a[k, 0], nl)) if len(k) else (float("nan"), np.full(nl, np.nan))
            acc = float((pred0[k] == lab_a[k, 0]).mean()) if len(k) else float("nan")
            metrics[f"{split}_miou"], metrics[f"{split}_accuracy"] = m, acc
            per_class[split] = {LABELS[i]: float(v) for i, v in enumerate(iou) if np.isfinite(v)}
        _save_embeddings(tmp / "embeddings.npz", ids, splits.tolist(), tokens)
        atomic_write_json(tmp / "history.json", hist)
        atomic_write_json(tmp / "metrics.json", {**metrics, "per_label_iou": per_class})
        atomic_write_json(tmp / "encoder.json", {"encoder": "pointnet2", "n_points": cfg.n_points,
                                                 "origin": ORIGIN.tolist(), "dim": int(tokens.shape[-1]),
                                                 "tokens": int(tokens.shape[2]), "variants": int(tokens.shape[0])})
        figures = {**metrics, **_loop_figures(res, hist), "garments": float(len(ids)), "train_clouds": float(len(X)),
                   "prepare_seconds": t_prep, "embed_seconds": embed_s,
                   "parameters": float(sum(p.numel() for p in model.parameters()))}
        write_manifest(tmp, "train_points", {"input": str(garmages_dir), **to_dict(cfg)}, figures, [], [],
                       extra={"run": {"warnings": said, "precision": res.precision}})
    if state_dir is not None:
        (Path(state_dir) / "checkpoint.pt").unlink(missing_ok=True)
    figures["seconds"] = time.perf_counter() - t0
    return StageReport("train_points", Path(out_dir), figures, [], {"history": hist, "metrics": metrics,
                                                                    "per_label_iou": per_class})
