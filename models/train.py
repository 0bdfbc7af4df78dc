"""The one training loop of the project: the VAE, the DiT and the Jigsaw all train through :func:`train`.

A model is trained from four things the caller passes:

* ``model`` — any ``torch.nn.Module``;
* ``loss_fn(model, batch) -> {"loss": scalar tensor, <name>: tensor, ...}`` — the loss knows the model and
  the batch type, the loop knows neither (as DiT's diffusion takes the model as a callable);
* ``data`` — batches of a typed batch dataclass (e.g. :class:`models.vae.PanelBatch`): either a callable
  ``data(epoch) -> iterable`` or a re-iterable (a list, a ``DataLoader``; ``set_epoch(epoch)`` is called
  when it has one). Each epoch's order must be a function of the epoch alone (see :class:`EpochBatches`),
  so that a resumed run sees the same batches;
* ``cfg`` — a frozen :class:`TrainConfig`.

The loop seeds the RNGs with ``cfg.seed`` when it starts a fresh run; the model already exists by then, so
call :func:`seed_everything` before building it for a reproducible initialisation.

Features: deterministic seeding (torch, numpy, random), linear warmup + cosine LR (:func:`lr_at`), AdamW,
gradient clipping, bf16 autocast on CPU, channels-last, EMA of the weights, a validation hook, a tqdm bar
with loss and throughput, metrics to an ``on_metrics(step, dict)`` callback (this module imports no
tracking library), atomic checkpoints (temp file + ``os.replace``) whose resume reproduces the losses of
an uninterrupted run bit for bit (model, optimizer, EMA, every RNG state and the data position are saved),
early stop on a non-finite loss (:class:`NonFiniteLossError`, one line) and on a validation plateau.

Files in ``out_dir``: ``checkpoint.pt`` (resume state), ``model.pt`` (final weights: the EMA weights when
EMA is on) and ``config.json`` (the train config and the caller's ``model_config`` beside the weights).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import random
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

import numpy as np
import torch
from torch import Tensor, nn

__all__ = [
    "TrainConfig", "TrainResult", "NonFiniteLossError", "train", "lr_at", "seed_everything", "EpochBatches",
    "move_batch", "batch_size_of", "atomic_save", "load_weights",
]

PRECISIONS = ("fp32", "bf16")
SCHEDULES = ("cosine", "constant")


class NonFiniteLossError(RuntimeError):
    """The loss (or a named loss term) became NaN/inf; training stopped. The message is one line."""


@dataclass(frozen=True)
class TrainConfig:
    """Arguments of :func:`train`.

    steps : optimizer steps in total (used when ``epochs == 0``).
    epochs : if > 0, train this many passes over ``data`` (it must have a length) instead of ``steps``.
    batch_size : samples per batch — the loop does not batch, the caller builds ``data`` with it; logged.
    lr, weight_decay, betas : AdamW (paper: 5e-4, release: wd 1e-5).
    grad_clip : max global grad norm (0 = off; release: 5).
    warmup_steps : linear warmup from 0 to ``lr``.
    schedule : ``"cosine"`` (to ``min_lr_ratio * lr`` at the last step) or ``"constant"`` after warmup.
    min_lr_ratio : floor of the cosine schedule.
    seed : seeds torch, numpy and random at the start of a fresh run.
    precision : ``"fp32"`` or ``"bf16"`` (autocast on the forward and the loss; weights and optimizer fp32).
    channels_last : model and 4-d batch tensors in channels-last memory format.
    ema_decay : 0 = off; else EMA of the weights (decay warmed up as ``(1 + t) / (10 + t)``), used for
        validation, the final ``model.pt`` and left in ``model`` when the call returns.
    checkpoint_every : steps between checkpoints (0 = only at the end; needs ``out_dir``).
    val_every : steps between validations (0 = only at the end when ``val_fn`` is given).
    early_stop_patience : stop after this many validations without improvement of ``early_stop_metric``
        (0 = off); ``early_stop_mode`` is ``"min"`` or ``"max"``.
    log_every : steps between ``on_metrics`` reports of the training losses.
    progress : show a tqdm bar (stderr).
    max_seconds : wall-clock budget (0 = none); the loop stops after the step that crosses it (a time
        budget is not reproducible). Counted per call, or over the whole run with ``time_schedule``.
    time_schedule : the LR schedule runs on whichever budget binds first: its progress after warmup is
        the larger of the step fraction and ``elapsed / max_seconds`` (elapsed over the whole run, kept in
        the checkpoint), so a run cut by the clock still ends its cosine at ``min_lr_ratio * lr`` instead
        of stopping at a high LR on a slow machine. Off: the schedule spans ``steps`` only (reproducible).
    """

    steps: int = 1000
    epochs: int = 0
    batch_size: int = 32
    lr: float = 5e-4
    weight_decay: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 5.0
    warmup_steps: int = 0
    schedule: str = "cosine"
    min_lr_ratio: float = 0.0
    seed: int = 0
    precision: str = "fp32"
    channels_last: bool = False
    ema_decay: float = 0.0
    checkpoint_every: int = 0
    val_every: int = 0
    early_stop_patience: int = 0
    early_stop_metric: str = "loss"
    early_stop_mode: str = "min"
    log_every: int = 1
    progress: bool = True
    max_seconds: float = 0.0
    time_schedule: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if self.precision not in PRECISIONS:
            raise ValueError(f"TrainConfig.precision: {self.precision!r} is not one of {', '.join(PRECISIONS)}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"TrainConfig.schedule: {self.schedule!r} is not one of {', '.join(SCHEDULES)}")
        if self.early_stop_mode not in ("min", "max"):
            raise ValueError(f"TrainConfig.early_stop_mode: {self.early_stop_mode!r} is not 'min' or 'max'")
        if self.steps < 1 and self.epochs < 1:
            raise ValueError("TrainConfig: steps or epochs must be >= 1")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"TrainConfig.ema_decay must be in [0, 1), got {self.ema_decay}")
        for k in ("warmup_steps", "checkpoint_every", "val_every", "early_stop_patience", "epochs"):
            if getattr(self, k) < 0:
                raise ValueError(f"TrainConfig.{k} must be >= 0, got {getattr(self, k)}")
        if self.log_every < 1:
            raise ValueError("TrainConfig.log_every must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["betas"] = list(self.betas)
        return d


@dataclass
class TrainResult:
    step: int                                   # optimizer steps done
    metrics: dict[str, float]                   # the last training metrics
    val: dict[str, float]                       # the last validation metrics ({} without val_fn)
    best_val: float | None                      # best early_stop_metric seen
    stopped_early: bool
    seconds: float
    out_dir: Path | None
    history: list[dict[str, float]] = field(default_factory=list)  # per-step training metrics (with "step")


#################################################################################
#                                   Helpers                                      #
#################################################################################

def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global RNG and torch."""
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def lr_at(step: int, cfg: TrainConfig, total_steps: int, elapsed: float = 0.0) -> float:
    """Learning rate of optimizer step ``step`` (0-based).

    Warmup: ``lr * (step + 1) / warmup_steps`` for ``step < warmup_steps``; then cosine from ``lr`` at
    ``step = warmup_steps`` to ``min_lr_ratio * lr`` at ``step = total_steps - 1`` (or constant ``lr``).
    With ``cfg.time_schedule`` and a ``max_seconds`` budget the cosine's progress is the larger of that
    step fraction and ``elapsed / max_seconds`` (``elapsed``: training seconds so far).
    """
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    if cfg.schedule == "constant":
        return cfg.lr
    span = max(total_steps - 1 - cfg.warmup_steps, 1)
    t = min(max(step - cfg.warmup_steps, 0) / span, 1.0)
    if cfg.time_schedule and cfg.max_seconds > 0:
        t = max(t, min(elapsed / cfg.max_seconds, 1.0))
    lo = cfg.lr * cfg.min_lr_ratio
    return lo + (cfg.lr - lo) * 0.5 * (1.0 + math.cos(math.pi * t))


def move_batch(batch: Any, device: torch.device | str = "cpu", channels_last: bool = False) -> Any:
    """Move a batch dataclass (or tensor) to ``device``; 4-d float tensors go channels-last if asked."""
    def mv(v: Any) -> Any:
        if isinstance(v, Tensor):
            v = v.to(device)
            if channels_last and v.ndim == 4 and v.is_floating_point():
                v = v.contiguous(memory_format=torch.channels_last)
            return v
        return v

    if isinstance(batch, Tensor):
        return mv(batch)
    if dataclasses.is_dataclass(batch) and not isinstance(batch, type):
        return dataclasses.replace(batch, **{f.name: mv(getattr(batch, f.name)) for f in fields(batch)})
    return batch


def batch_size_of(batch: Any) -> int:
    """Samples in a batch: ``len(batch)`` if defined, else the first dimension of its first tensor."""
    try:
        return int(len(batch))
    except TypeError:
        pass
    if isinstance(batch, Tensor):
        return int(batch.shape[0])
    if dataclasses.is_dataclass(batch):
        for f in fields(batch):
            v = getattr(batch, f.name)
            if isinstance(v, Tensor) and v.ndim > 0:
                return int(v.shape[0])
    return 1


# models/ ships alone as the pyfunc model's code_paths (models/registry.py) and so does not import garmage:
# this mirrors garmage.io.atomic.atomic_path.
@contextlib.contextmanager
def _atomic_file(path: str | os.PathLike, mode: str) -> Iterator[Any]:
    """An open temporary file beside ``path``: flushed, fsynced and renamed over ``path`` on success,
    removed on error (``path`` is never half-written and its previous version survives a failure)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file beside ``path``, fsync, then ``os.replace`` (never half-written)."""
    with _atomic_file(path, "wb") as f:
        torch.save(obj, f)


def load_weights(model: nn.Module, out_dir: str | os.PathLike) -> nn.Module:
    """Load ``out_dir/model.pt`` (written by :func:`train`) into ``model``."""
    model.load_state_dict(torch.load(Path(out_dir) / "model.pt", map_location="cpu", weights_only=True))
    return model


class EpochBatches:
    """A deterministic per-epoch batcher: ``EpochBatches(n, batch_size, make_batch, seed)(epoch)``.

    Yields ``make_batch(indices)`` for a permutation of ``range(n)`` drawn from ``(seed, epoch)`` (or in
    order with ``shuffle=False``); ``drop_last`` drops the short final batch. ``len()`` = batches per epoch.
    """

    def __init__(self, n: int, batch_size: int, make_batch: Callable[[np.ndarray], Any], seed: int = 0,
                 shuffle: bool = True, drop_last: bool = True):
        if n < 1 or batch_size < 1:
            raise ValueError("EpochBatches: n and batch_size must be >= 1")
        self.n, self.batch_size, self.make_batch = n, batch_size, make_batch
        self.seed, self.shuffle, self.drop_last = seed, shuffle, drop_last

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __call__(self, epoch: int) -> Iterator[Any]:
        order = (np.random.default_rng([self.seed, epoch]).permutation(self.n) if self.shuffle
                 else np.arange(self.n))
        for b in range(len(self)):
            yield self.make_batch(order[b * self.batch_size:(b + 1) * self.batch_size])


def _epoch_iter(data: Any, epoch: int) -> Iterator[Any]:
    if callable(data) and not hasattr(data, "__iter__"):
        return iter(data(epoch))
    if hasattr(data, "set_epoch"):
        data.set_epoch(epoch)
    elif hasattr(getattr(data, "sampler", None), "set_epoch"):
        data.sampler.set_epoch(epoch)
    return iter(data)


def _data_len(data: Any) -> int:
    try:
        return len(data)
    except TypeError as e:
        raise ValueError("TrainConfig.epochs > 0 needs data with a length (batches per epoch)") from e


def _rng_state() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(s: Mapping[str, Any]) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])


class _EMA:
    """Exponential moving average of a model's floating-point parameters and buffers."""

    def __init__(self, model: nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        """After optimizer step ``step`` (1-based): decay ``min(decay, (1 + step) / (10 + step))``, so the
        random init does not linger in the average of a short run."""
        d = min(self.decay, (1.0 + step) / (10.0 + step))
        for k, v in model.state_dict().items():
            s = self.shadow[k]
            if v.is_floating_point():
                s.lerp_(v.detach(), 1.0 - d)
            else:
                s.copy_(v)

    @contextlib.contextmanager
    def swapped_in(self, model: nn.Module) -> Iterator[None]:
        backup = {k: v.detach().clone() for k, v in model.state_dict().items()}
        model.load_state_dict(self.shadow)
        try:
            yield
        finally:
            model.load_state_dict(backup)


def _finite_or_raise(step: int, terms: Mapping[str, Tensor], ckpt: Path | None) -> None:
    bad = {k: float(v.detach().float().mean()) for k, v in terms.items()
           if isinstance(v, Tensor) and not bool(torch.isfinite(v.detach()).all())}
    if bad:
        where = f"; last checkpoint {ckpt}" if ckpt is not None and ckpt.exists() else ""
        vals = ", ".join(f"{k}={v}" for k, v in sorted(bad.items()))
        raise NonFiniteLossError(f"non-finite loss at step {step + 1}: {vals}; stopped before the update{where}")


#################################################################################
#                                   The loop                                     #
#################################################################################

def train(model: nn.Module, loss_fn: Callable[[nn.Module, Any], Mapping[str, Tensor]], data: Any,
          cfg: TrainConfig, *, out_dir: str | os.PathLike | None = None, resume: bool = True,
          val_fn: Callable[[nn.Module], Mapping[str, float]] | None = None,
          on_metrics: Callable[[int, dict[str, float]], None] | None = None,
          model_config: Any = None, optimizer: torch.optim.Optimizer | None = None,
          device: torch.device | str = "cpu") -> TrainResult:
    """Train ``model`` with ``loss_fn`` on ``data`` under ``cfg``; see the module docstring.

    out_dir : where ``checkpoint.pt``, ``model.pt`` and ``config.json`` go (None = nothing written).
    resume : continue from ``out_dir/checkpoint.pt`` when it exists (same ``cfg`` expected).
    val_fn : ``val_fn(model) -> {name: float}``, run in eval mode under ``no_grad`` with the EMA weights
        if on, every ``val_every`` steps and at the end; its random draws never touch the training RNG.
    on_metrics : called with ``(step, {name: float})`` — training terms every ``log_every`` steps (plus
        ``lr``, ``grad_norm``, ``samples_per_s``) and validation metrics prefixed ``val/``.
    model_config : a dataclass (or dict) written to ``config.json`` as ``"model"``.
    optimizer : overrides the AdamW built from ``cfg`` (its LR is still set by the schedule, as
        ``lr_at(step) / cfg.lr`` times each group's initial LR).

    Raises :class:`NonFiniteLossError` when any loss term is NaN/inf (no update is applied for that step).
    """
    t_start = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    ckpt_path = out / "checkpoint.pt" if out is not None else None
    total = cfg.epochs * _data_len(data) if cfg.epochs > 0 else cfg.steps

    model.to(device)
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    if optimizer is None:
        decay, no_decay = [], []
        for n_, p in model.named_parameters():
            if p.requires_grad:
                (no_decay if p.ndim <= 1 else decay).append(p)
        # fused AdamW (one kernel for all parameters; CPU and CUDA): 2-7 % faster steps on the CPU VAE
        fused = torch.device(device).type in ("cpu", "cuda")
        optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                                       {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr, betas=cfg.betas,
                                      fused=fused or None)
    base_lrs = [g.get("initial_lr", g["lr"]) for g in optimizer.param_groups]
    for g, b in zip(optimizer.param_groups, base_lrs):
        g["initial_lr"] = b
    ema = _EMA(model, cfg.ema_decay) if cfg.ema_decay > 0 else None

    step, epoch, in_epoch = 0, 0, 0
    prior_seconds = 0.0                            # training seconds of earlier calls (time_schedule)
    best: float | None = None
    bad_vals = 0
    if ckpt_path is not None and resume and ckpt_path.exists():
        st = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(st["model"])
        optimizer.load_state_dict(st["optimizer"])
        if ema is not None and st.get("ema") is not None:
            ema.shadow = {k: v.to(device) for k, v in st["ema"].items()}
        step, epoch, in_epoch = st["step"], st["epoch"], st["in_epoch"]
        best, bad_vals = st.get("best"), st.get("bad_vals", 0)
        prior_seconds = float(st.get("elapsed", 0.0))
        rng_state = st["rng"]
    else:
        seed_everything(cfg.seed)
        rng_state = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        mc = (model_config.to_dict() if hasattr(model_config, "to_dict") else
              dataclasses.asdict(model_config) if dataclasses.is_dataclass(model_config) else model_config)
        with _atomic_file(out / "config.json", "w") as f:
            f.write(json.dumps({"train": cfg.to_dict(), "model": mc, "model_class": type(model).__name__},
                               indent=2, default=str) + "\n")

    def elapsed() -> float:
        return prior_seconds + time.perf_counter() - t_start

    def save_checkpoint() -> None:
        if ckpt_path is None:
            return
        atomic_save({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                     "ema": None if ema is None else ema.shadow, "step": step, "epoch": epoch,
                     "in_epoch": in_epoch, "best": best, "bad_vals": bad_vals, "rng": _rng_state(),
                     "elapsed": elapsed(),
                     "train_config": cfg.to_dict()}, ckpt_path)

    def validate() -> dict[str, float]:
        if val_fn is None:
            return {}
        was = model.training
        model.eval()
        with torch.random.fork_rng(devices=[]), torch.no_grad():
            np_state, py_state = np.random.get_state(), random.getstate()
            try:
                with (ema.swapped_in(model) if ema is not None else contextlib.nullcontext()):
                    res = {k: float(v) for k, v in val_fn(model).items()}
            finally:
                np.random.set_state(np_state)
                random.setstate(py_state)
        model.train(was)
        return res

    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, initial=step, desc=type(model).__name__, dynamic_ncols=True, leave=False)

    autocast = (lambda: torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)) \
        if cfg.precision == "bf16" else contextlib.nullcontext
    metrics: dict[str, float] = {}
    val: dict[str, float] = {}
    history: list[dict[str, float]] = []
    stopped = False
    last_val_step = -1
    model.train()
    it = _epoch_iter(data, epoch)
    for _ in range(in_epoch):                      # fast-forward to the saved position in this epoch
        next(it)
    if rng_state is not None:                      # after the fast-forward: data draws are replayed first
        _set_rng_state(rng_state)
    t_last, n_last = time.perf_counter(), 0
    try:
        while step < total and not stopped:
            try:
                batch = next(it)
            except StopIteration:
                epoch, in_epoch = epoch + 1, 0
                it = _epoch_iter(data, epoch)
                try:
                    batch = next(it)
                except StopIteration:
                    raise ValueError(f"train: data yielded no batches in epoch {epoch}") from None
            in_epoch += 1
            batch = move_batch(batch, device, cfg.channels_last)
            lr_scale = lr_at(step, cfg, total, elapsed()) / cfg.lr if cfg.lr > 0 else 0.0
            for g, b in zip(optimizer.param_groups, base_lrs):
                g["lr"] = b * lr_scale

            with autocast():
                terms = loss_fn(model, batch)
            _finite_or_raise(step, terms, ckpt_path)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            gn = (torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip) if cfg.grad_clip > 0 else
                  torch.linalg.vector_norm(torch.stack([p.grad.detach().norm() for p in model.parameters()
                                                        if p.grad is not None])))
            if not bool(torch.isfinite(gn)):
                raise NonFiniteLossError(f"non-finite gradient norm at step {step + 1}: grad_norm={float(gn)}; "
                                         f"stopped before the update")
            optimizer.step()
            step += 1
            if ema is not None:
                ema.update(model, step)
            n_last += batch_size_of(batch)

            if ckpt_path is not None and cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                save_checkpoint()
            if step % cfg.log_every == 0 or step == total:
                now = time.perf_counter()
                metrics = {k: float(v.detach().float().mean()) for k, v in terms.items() if isinstance(v, Tensor)}
                metrics.update(lr=optimizer.param_groups[0]["lr"], grad_norm=float(gn),
                               samples_per_s=n_last / max(now - t_last, 1e-9), epoch=float(epoch))
                t_last, n_last = now, 0
                history.append({"step": float(step), **metrics})
                if on_metrics is not None:
                    on_metrics(step, dict(metrics))
                if bar is not None:
                    bar.set_postfix(loss=f"{metrics['loss']:.4g}", sps=f"{metrics['samples_per_s']:.1f}")
            if bar is not None:
                bar.update(1)
            if cfg.max_seconds and (elapsed() if cfg.time_schedule else time.perf_counter() - t_start) \
                    >= cfg.max_seconds:
                stopped = True
            if val_fn is not None and ((cfg.val_every and step % cfg.val_every == 0) or step == total):
                val = validate()
                last_val_step = step
                if on_metrics is not None:
                    on_metrics(step, {f"val/{k}": v for k, v in val.items()})
                if cfg.early_stop_patience and cfg.early_stop_metric in val:
                    v = val[cfg.early_stop_metric]
                    better = best is None or (v < best if cfg.early_stop_mode == "min" else v > best)
                    best, bad_vals = (v, 0) if better else (best, bad_vals + 1)
                    if bad_vals >= cfg.early_stop_patience:
                        stopped = True
        if val_fn is not None and last_val_step != step:    # stopped by time/patience between validations
            val = validate()
            last_val_step = step
            if on_metrics is not None:
                on_metrics(step, {f"val/{k}": v for k, v in val.items()})
    finally:
        if bar is not None:
            bar.close()

    if ckpt_path is not None:
        save_checkpoint()
        weights = ema.shadow if ema is not None else model.state_dict()
        atomic_save({k: v.detach().cpu().contiguous() for k, v in weights.items()}, out / "model.pt")
    if ema is not None:                            # the caller gets the weights that model.pt holds
        model.load_state_dict(ema.shadow)
    return TrainResult(step=step, metrics=metrics, val=val, best_val=best, stopped_early=stopped,
                       seconds=time.perf_counter() - t_start, out_dir=out, history=history)
