"""The ``train_dit`` stage: the text-conditioned garment DiT on the panel tokens (paper §4.2.2).

Reads ``data/tokens/`` (the ``encode`` stage: normalised 72-d tokens, padding mask, train statistics) and
``data/text/`` (the ``embed_text`` stage: token-level caption embeddings, ``V`` variants per garment),
trains :class:`models.dit.GarmentDiT` with :class:`models.diffusion.DiTLoss` through the shared loop
(:func:`models.train.train`: EMA, resume from ``state_dir``, atomic checkpoints, progress bar, per-step
metrics to the caller) on the ``train`` split — every (garment, caption variant) pair is one sample — and
tracks the loss on the ``val`` split (same noise every time: a fixed generator) at ``train.val_every``
steps and at the end. Writes ``checkpoints/dit/``::

    model.pt        EMA weights (what the loop writes)     config.json  model + stage config
    stats.json      the token statistics (from encode)     text.json    the text encoder config (embed_text)
    generator.json  what sampling needs: diffusion config, clip range, keep-mask threshold, panel slots
    metrics.json    val loss (and its parts), first/last train loss
    history.json    per-logged-step training losses        manifest.json

Multi-condition (``conditions`` lists more than ``text``): ``sketch_dir`` / ``points_dir`` are the
``train_sketch`` / ``train_points`` outputs; their cached tokens join the captions' in one packed context
(:mod:`models.conditions`, a type embedding per condition, ``DiTConfig.cond_segments``), each condition
dropped independently with ``condition_drop`` (and all of them with ``cond_drop``), so any subset works at
sampling. Sample ``(v, g)`` pairs caption variant ``v`` with sketch view / point variant ``v mod V``.
Also writes ``conditions.json`` (the segments) and ``encoders/{sketch,points}/`` (the encoders' weights and
preprocessing, so that the folder alone turns a user's drawing or point cloud into tokens).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from garmage.config import ConfigError, check_device, to_dict
from garmage.io.atomic import atomic_write_json
from models.train_config import TrainConfig
from stages.common import StageReport, staged_output, write_manifest


#: The conditions a DiT can be trained on (``train_dit.conditions``).
CONDITIONS = ("text", "sketch", "points")


def _dit_train_default() -> TrainConfig:
    return TrainConfig(steps=1500, batch_size=32, lr=2e-3, weight_decay=0.0, grad_clip=1.0, warmup_steps=50,
                       precision="auto", seed=0, ema_decay=0.999, log_every=10, val_every=250,
                       progress=False, max_seconds=0.0)


@dataclass(frozen=True)
class DiTStageConfig:
    """Train the garment DiT (``checkpoints/dit/``) through the shared loop.

    size : ``cpu`` (128 wide, 4 deep: the CPU default), ``release`` (768 / 12 / 12, the authors') or ``tiny``.
    prediction : ``sample`` (x0, our default; see :class:`models.diffusion.DiffusionConfig`) or ``epsilon``
        (paper / release).
    loss_weighting, snr_gamma : per-timestep loss weight (``uniform`` = the release, ``min_snr``,
        ``truncated_snr``; see :class:`models.diffusion.DiffusionConfig`) and its γ.
    geometry_weight : weight of the D ⊕ B error against the latent error (release: 7).
    cond_drop : probability of training a sample with the null condition (classifier-free guidance).
    val_garments : at most this many val-split garments in the val loss (0 = all).
    conditions : the conditions of the DiT: ``[text]`` (the text-only DiT) or any non-empty subset of
        ``text``, ``sketch``, ``points`` (one multi-condition DiT).
    condition_drop : multi-condition: the independent dropout probability of each non-text condition
        (sketch, points).
    text_drop : multi-condition: the text condition's independent dropout probability. Lower than
        ``condition_drop`` by default: text is the product's main input and the only one the text checks
        measure, and every dropped caption is a step the text conditioning does not learn from.
    threads, device : torch threads (0 = one per core) and device.
    train : the loop's :class:`models.train.TrainConfig` (release: AdamW 5e-4; here lr 2e-3, clip 1, EMA).
    """

    size: str = "cpu"
    prediction: str = "sample"
    loss_weighting: str = "uniform"
    snr_gamma: float = 5.0
    geometry_weight: float = 7.0
    cond_drop: float = 0.1
    val_garments: int = 0
    conditions: tuple[str, ...] = ("text",)
    condition_drop: float = 0.5
    text_drop: float = 0.5
    threads: int = 0
    device: str = "cpu"
    train: TrainConfig = field(default_factory=_dit_train_default)

    def __post_init__(self) -> None:
        object.__setattr__(self, "conditions", tuple(str(c) for c in self.conditions))
        if (not self.conditions or len(set(self.conditions)) != len(self.conditions)
                or not set(self.conditions) <= set(CONDITIONS)):
            raise ConfigError(f"train_dit.conditions: a non-empty subset of {', '.join(CONDITIONS)} without "
                              f"repeats, got {list(self.conditions)}")
        for k in ("condition_drop", "text_drop"):
            if not 0 <= getattr(self, k) < 1:
                raise ConfigError(f"train_dit.{k}: must be in [0, 1), got {getattr(self, k)}")
        if self.size not in ("cpu", "release", "tiny"):
            raise ConfigError(f"train_dit.size: must be cpu, release or tiny, got {self.size!r}")
        if self.prediction not in ("sample", "epsilon"):
            raise ConfigError(f"train_dit.prediction: must be sample or epsilon, got {self.prediction!r}")
        if not 0 <= self.cond_drop <= 1:
            raise ConfigError(f"train_dit.cond_drop: must be in [0, 1], got {self.cond_drop}")
        if self.loss_weighting not in ("uniform", "min_snr", "truncated_snr"):
            raise ConfigError(f"train_dit.loss_weighting: must be uniform, min_snr or truncated_snr, "
                              f"got {self.loss_weighting!r}")
        if not self.snr_gamma > 0:
            raise ConfigError(f"train_dit.snr_gamma: must be > 0, got {self.snr_gamma}")
        check_device(self.device, "train_dit")

    def drop_probabilities(self) -> dict[str, float]:
        """Each condition's independent dropout probability (multi-condition training)."""
        return {k: self.text_drop if k == "text" else self.condition_drop for k in self.conditions}

    def diffusion(self):
        from models.diffusion import DiffusionConfig

        return DiffusionConfig(geometry_weight=self.geometry_weight, cond_drop=self.cond_drop,
                               prediction=self.prediction, loss_weighting=self.loss_weighting,
                               snr_gamma=self.snr_gamma)


def load_training_set(tokens_dir: str | os.PathLike, text_dir: str | os.PathLike) -> dict[str, Any]:
    """``tokens.npz`` + ``stats.json`` + ``captions.npz`` aligned by garment id.

    Returns ids (G,), split (G,), tokens (G, N, 72), mask (G, N), raw, labels, stats (:class:`TokenStats`),
    cond (V, G, L, C) float32, cond_mask (V, G, L), captions (V, G).
    """
    from models.dit import TokenStats
    from stages.embed_text import load_captions

    tp = Path(tokens_dir) / "tokens.npz"
    if not tp.is_file():
        raise FileNotFoundError(f"{tp}: no tokens (run the encode stage)")
    with np.load(tp, allow_pickle=False) as z:
        tok = {k: z[k] for k in z.files}
    stats = TokenStats.from_json(json.loads((Path(tokens_dir) / "stats.json").read_text()))
    cap = load_captions(text_dir)
    where = {g: i for i, g in enumerate(cap["ids"].tolist())}
    missing = [g for g in tok["ids"].tolist() if g not in where]
    if missing:
        raise ValueError(f"{Path(text_dir) / 'captions.npz'}: no caption for {len(missing)} garment(s), "
                         f"e.g. {missing[0]!r} (re-run embed_text on the same dataset)")
    idx = np.array([where[g] for g in tok["ids"].tolist()], np.int64)
    return {**tok, "stats": stats, "cond": cap["tokens"][:, idx], "cond_mask": cap["mask"][:, idx],
            "captions": cap["captions"][:, idx]}


def _fingerprint_file(p: Path) -> str:
    from stages.common import sha256_file

    return sha256_file(p)[:16]


def condition_sources(conditions: tuple[str, ...], d: dict[str, Any], text_dir: str | os.PathLike,
                      sketch_dir: str | os.PathLike | None, points_dir: str | os.PathLike | None):
    """The segments and per-garment condition arrays of a multi-condition DiT, aligned with ``d["ids"]``.

    Returns ``segments ((name, length, width), ...)`` and name -> ``(tokens (V_k, G, L_k, C_k), mask
    (V_k, G, L_k))``. The text segment is as long as the longest caption (``embed_text``'s length: the
    context length is what a step costs; a longer prompt is cut there and flagged as truncated), sketch /
    points as cached.
    """
    from stages.train_encoders import load_embeddings

    ids = d["ids"].tolist()
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    segs = []
    for name in conditions:
        if name == "text":
            out[name] = (d["cond"], d["cond_mask"])
            segs.append((name, int(d["cond"].shape[2]), int(d["cond"].shape[-1])))
            continue
        folder = sketch_dir if name == "sketch" else points_dir
        if folder is None:
            raise ValueError(f"train_dit: conditions include {name} but no {name}_dir was given")
        e = load_embeddings(folder)
        where = {g: i for i, g in enumerate(e["ids"].tolist())}
        missing = [g for g in ids if g not in where]
        if missing:
            raise ValueError(f"{Path(folder) / 'embeddings.npz'}: no {name} embedding for {len(missing)} garment(s), "
                             f"e.g. {missing[0]!r} (re-run train_{name} on the same dataset)")
        idx = np.array([where[g] for g in ids], np.int64)
        out[name] = (e["tokens"][:, idx], e["mask"][:, idx])
        segs.append((name, int(e["tokens"].shape[2]), int(e["tokens"].shape[3])))
    return tuple(segs), out


def _per_sample(src: dict[str, tuple[np.ndarray, np.ndarray]], rows: np.ndarray, V: int):
    """(variant v, garment rows[j]) samples, variant-major: condition k takes its variant ``v mod V_k``."""
    out = {}
    for k, (tok, m) in src.items():
        vk = tok.shape[0]
        out[k] = (np.concatenate([tok[v % vk, rows] for v in range(V)]),
                  np.concatenate([m[v % vk, rows] for v in range(V)]))
    return out


def train_dit(cfg: DiTStageConfig, tokens_dir: str | os.PathLike, text_dir: str | os.PathLike,
              out_dir: str | os.PathLike, on_metrics: Callable[[int, dict[str, float]], None] | None = None,
              state_dir: str | os.PathLike | None = None,
              warn: Callable[[str], None] | None = None, sketch_dir: str | os.PathLike | None = None,
              points_dir: str | os.PathLike | None = None) -> StageReport:
    """Train the DiT on the train split, tracking the val loss; see the module docstring.

    state_dir : the loop's persistent ``checkpoint.pt`` folder (resume; removed once the outputs are in
        place). warn : the loop's one-line warnings (default stderr).
    """
    import torch

    from garmage.config import resolve_device
    from models.diffusion import DiTLoss, Diffusion, TokenBatch, pad_tokens, token_batches, token_range
    from models.dit import GarmentDiT, dit_config, latent_var_threshold
    from models.train import fingerprint, seed_everything, train
    from stages.train_vae import set_threads

    t0 = time.perf_counter()
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    tc = cfg.train
    d = load_training_set(tokens_dir, text_dir)
    split = d["split"]
    tr = np.flatnonzero(split == "train")
    va = np.flatnonzero(split == "val")
    if len(tr) == 0:
        raise ValueError(f"{tokens_dir}: the train split holds no garments")
    if len(va) == 0:                                   # tiny corpora: the last 10 % of the training garments
        k = max(1, len(tr) // 10) if len(tr) > 1 else 0
        va, tr = (tr[-k:], tr[:-k]) if k else (tr, tr)
    if cfg.val_garments and len(va) > cfg.val_garments:
        va = va[: cfg.val_garments]
    stats, V = d["stats"], d["cond"].shape[0]
    # every (variant, garment) pair is a sample: tokens repeated V times, conditions variant-major
    tok_tr = np.concatenate([d["tokens"][tr]] * V)
    msk_tr = np.concatenate([d["mask"][tr]] * V)
    cond_tr = d["cond"][:, tr].reshape(V * len(tr), *d["cond"].shape[2:])
    cmask_tr = d["cond_mask"][:, tr].reshape(V * len(tr), d["cond_mask"].shape[2])
    bs = min(tc.batch_size, len(tok_tr))
    dcfg = cfg.diffusion()
    multi = cfg.conditions != ("text",)
    if multi:
        from models.conditions import ConditionDropLoss, condition_batches, pack_conditions

        segs, src = condition_sources(cfg.conditions, d, text_dir, sketch_dir, points_dir)
        data = condition_batches(tok_tr, msk_tr, bs, segs, _per_sample(src, tr, V), stats=stats, seed=tc.seed)
        mcfg = dit_config(cfg.size, cond_dim=max(w for *_, w in segs), max_panels=int(d["tokens"].shape[1]),
                          cond_segments=segs)
        vcond, vmask = pack_conditions(segs, {k: (t[0, va].astype(np.float32), m[0, va]) for k, (t, m) in src.items()},
                                       len(va))
    else:
        data = token_batches(tok_tr, msk_tr, bs, stats=stats, cond=cond_tr, cond_mask=cmask_tr, seed=tc.seed)
        mcfg = dit_config(cfg.size, cond_dim=int(d["cond"].shape[-1]), max_panels=int(d["tokens"].shape[1]))
        vcond, vmask = torch.from_numpy(d["cond"][0, va]), torch.from_numpy(d["cond_mask"][0, va])
    seed_everything(tc.seed)
    model = GarmentDiT(mcfg)
    loss = DiTLoss(dcfg)
    if multi:
        loss = ConditionDropLoss(loss, segs, cfg.drop_probabilities())
    diff = Diffusion(dcfg)
    vb = TokenBatch(torch.from_numpy(pad_tokens(d["tokens"][va], d["mask"][va], stats)),
                    torch.from_numpy(d["mask"][va]), vcond, vmask)

    @torch.no_grad()
    def val_fn(m) -> dict[str, float]:
        dev = next(m.parameters()).device
        was = m.training
        m.eval()
        g = torch.Generator().manual_seed(1234)
        parts: dict[str, list[float]] = {"loss": [], "latent": [], "geometry": []}
        for _ in range(4):                             # 4 noise draws per garment: a steadier figure
            b = TokenBatch(vb.tokens.to(dev), vb.mask.to(dev), vb.cond.to(dev), vb.cond_mask.to(dev))
            out = diff.loss(m, b, generator=g)
            for k in parts:
                parts[k].append(float(out[k]))
        m.train(was)
        return {f"val_{k}": float(np.mean(v)) for k, v in parts.items()}

    tcfg = replace(tc, batch_size=bs, early_stop_metric="val_loss")
    fp = fingerprint(mcfg.to_dict(), dataclasses.asdict(dcfg), _fingerprint_file(Path(tokens_dir) / "tokens.npz"),
                     _fingerprint_file(Path(text_dir) / "captions.npz"), sorted(d["ids"][tr].tolist()),
                     *([cfg.drop_probabilities()] + [_fingerprint_file(Path(f) / "embeddings.npz") for f in
                                               (sketch_dir, points_dir) if f is not None] if multi else []))
    said: list[str] = []

    def _warn(msg: str) -> None:
        said.append(msg)
        (warn or (lambda m: print(f"train_dit: {m}", file=sys.stderr, flush=True)))(msg)

    with staged_output(out_dir) as tmp:
        res = train(model, loss, data, tcfg, out_dir=tmp, state_dir=state_dir, resume=state_dir is not None,
                    fingerprint=fp, val_fn=val_fn, on_metrics=on_metrics, warn=_warn, device=device,
                    model_config={"model": mcfg.to_dict(), "model_class": "GarmentDiT", "stage": to_dict(cfg)})
        (tmp / "checkpoint.pt").unlink(missing_ok=True)
        model.cpu().eval()
        val = val_fn(model)                            # the EMA weights model.pt holds
        shutil.copy2(Path(tokens_dir) / "stats.json", tmp / "stats.json")
        shutil.copy2(Path(text_dir) / "encoder.json", tmp / "text.json")
        tr_rows = d["tokens"][tr]
        gen = {"diffusion": dataclasses.asdict(dcfg), "max_panels": int(d["tokens"].shape[1]),
               "token_dim": int(d["tokens"].shape[2]),
               "clip": token_range(pad_tokens(tr_rows, d["mask"][tr], stats)),
               "latent_var": latent_var_threshold(d["raw"][tr], d["mask"][tr]),
               "train_garments": int(len(tr)), "val_garments": int(len(va)), "caption_variants": int(V)}
        atomic_write_json(tmp / "generator.json", gen)
        if multi:
            _write_conditions(tmp, cfg, segs, {"sketch": sketch_dir, "points": points_dir})
        hist = list(res.history)
        atomic_write_json(tmp / "history.json", hist)
        n10 = max(1, len(hist) // 10)
        first = float(np.mean([h["loss"] for h in hist[:n10]])) if hist else float("nan")
        last = float(np.mean([h["loss"] for h in hist[-n10:]])) if hist else float("nan")
        metrics = {**val, "train_loss_first": first, "train_loss_last": last}
        atomic_write_json(tmp / "metrics.json", metrics)
        figures = {**metrics, "train_samples": float(len(tok_tr)), "train_garments": float(len(tr)),
                   "val_garments": float(len(va)), "steps": float(res.step), "planned_steps": float(res.planned_steps),
                   "clock_bound": float(res.clock_bound), "precision_bf16": float(res.precision == "bf16"),
                   "loss_drop_ratio": first / last if last > 0 else float("nan"),
                   "parameters": float(sum(p.numel() for p in model.parameters()))}
        run = {"precision": res.precision, "clock_bound": res.clock_bound, "warnings": res.warnings + [
            m for m in said if m not in res.warnings], "resumed_from": res.resumed_from, "device": str(device)}
        write_manifest(tmp, "train_dit", {"tokens": str(tokens_dir), "text": str(text_dir), **to_dict(cfg)},
                       figures, [], [], extra={"run": run})
    if state_dir is not None:
        (Path(state_dir) / "checkpoint.pt").unlink(missing_ok=True)
    figures.update({"seconds": time.perf_counter() - t0, "train_seconds": res.seconds,
                    "train_samples_per_second": res.step * bs / res.seconds if res.seconds > 0 else 0.0})
    return StageReport("train_dit", Path(out_dir), figures, [], {
        "history": hist, "model": model, "metrics": metrics, "tags": {"precision": res.precision},
        "reference": {"tokens": _fingerprint_file(Path(tokens_dir) / "tokens.npz"), "val_garments": int(len(va))},
    })


def _write_conditions(tmp: Path, cfg: DiTStageConfig, segs, dirs: dict[str, Any]) -> None:
    """``conditions.json`` and ``encoders/<name>/`` (weights + preprocessing of each non-text encoder)."""
    for name in cfg.conditions:
        if name == "text":
            continue
        dst = tmp / "encoders" / name
        dst.mkdir(parents=True, exist_ok=True)
        for f in ("model.pt", "config.json", "encoder.json"):
            if (Path(dirs[name]) / f).is_file():
                shutil.copy2(Path(dirs[name]) / f, dst / f)
    atomic_write_json(tmp / "conditions.json", {"conditions": list(cfg.conditions), "segments": [list(s) for s in segs],
                                               "condition_drop": cfg.drop_probabilities()})


def load_dit(checkpoint_dir: str | os.PathLike):
    """``(model, generator_json, stats, text_json)`` of a ``train_dit`` output folder (model in eval mode)."""
    from models.dit import DiTConfig, GarmentDiT, TokenStats
    from models.train import load_weights

    dd = Path(checkpoint_dir)
    for name in ("model.pt", "config.json", "generator.json", "stats.json", "text.json"):
        if not (dd / name).is_file():
            raise FileNotFoundError(f"{dd / name}: missing (not a train_dit checkpoint folder)")
    conf = json.loads((dd / "config.json").read_text())
    model = load_weights(GarmentDiT(DiTConfig.from_dict(conf["model"]["model"])), dd).eval()
    gen = json.loads((dd / "generator.json").read_text())
    stats = TokenStats.from_json(json.loads((dd / "stats.json").read_text()))
    text = json.loads((dd / "text.json").read_text())
    return model, gen, stats, text
