"""The one training loop of the project: the VAE, the DiT and the Jigsaw all train through :func:`train`.

A model is trained from four things the caller passes:

* ``model`` — any ``torch.nn.Module`` (or one already wrapped in ``DistributedDataParallel``);
* ``loss_fn(model, batch) -> {"loss": scalar tensor, <name>: tensor, ...}`` — the loss knows the model and
  the batch type, the loop knows neither (as DiT's diffusion takes the model as a callable). Under
  ``torch.distributed`` the loss gets the DDP wrapper: call it (its ``forward``), reach other attributes
  through ``model.module``;
* ``data`` — batches (a tensor, a dataclass such as :class:`models.vae.PanelBatch`, or tuples/lists/dicts
  of those, nested): either a callable ``data(epoch) -> iterable`` or a re-iterable (a list, a
  ``DataLoader``; ``set_epoch(epoch)`` is called when it has one). Each epoch's order must be a function of
  the epoch alone (see :class:`EpochBatches`, :class:`models.data.ShardPanels`), so that a resumed run sees
  the same batches; a ``data.iter_from(epoch, start)`` method, when present, resumes mid-epoch without
  building the skipped batches;
* ``cfg`` — a frozen :class:`TrainConfig`.

The loop seeds the RNGs with ``cfg.seed`` (``+ rank`` under DDP) when it starts a fresh run; the model
already exists by then, so call :func:`seed_everything` before building it for a reproducible
initialisation.

Features: deterministic seeding (torch, numpy, random), linear warmup + cosine LR (:func:`lr_at`), AdamW,
gradient clipping, gradient accumulation, bf16 autocast where it is native (:func:`resolve_precision`),
channels-last, EMA of the weights, a validation hook, a tqdm bar with loss and throughput, metrics to an
``on_metrics(step, dict)`` callback (this module imports no tracking library), atomic checkpoints in a
persistent state folder whose resume reproduces an uninterrupted run bit for bit (model, optimizer, EMA,
every RNG state — CUDA's too — and the data position are saved; loaded with ``weights_only=True``), a
refusal to resume a checkpoint written under another config (:class:`CheckpointMismatchError`), early
stop on a non-finite loss (:class:`NonFiniteLossError`, one line) and on a validation plateau, and
``torch.distributed`` (DDP) when a process group is initialised.

Reproducibility: the run is step-bound — the same config, data and seed give the same weights on the same
machine. ``max_seconds`` is a guard: when the clock stops a run before its planned steps the loop says so
in one line (``warn``) and records it (:attr:`TrainResult.clock_bound`); below half the planned steps the
line is loud. The warmup never exceeds ``warmup_fraction`` of the planned steps, and when the first timed
steps show the clock will bind, of the steps the clock will allow.

Files: ``state_dir/checkpoint.pt`` (resume state; ``state_dir`` defaults to ``out_dir``), and in
``out_dir``: ``model.pt`` (final weights: the EMA weights when EMA is on) and ``config.json`` (the train
config, the resolved values — precision, warmup, planned steps, world size — and the caller's
``model_config`` beside the weights).

Distributed (``torchrun``): call ``torch.distributed.init_process_group`` before :func:`train`; the loop
wraps the model in DDP, averages gradients (``no_sync`` between accumulated micro-batches), seeds rank
``r`` with ``cfg.seed + r``, and only rank 0 writes files, calls ``on_metrics``/``warn`` and shows a bar.
Every rank reads the checkpoint (``state_dir`` must be on a filesystem all ranks see); it holds every
rank's RNG state. Data sharding is the caller's: give each rank its part, e.g.
``EpochBatches(n, bs, make_batch, seed, rank=dist.get_rank(), world_size=dist.get_world_size())`` or
``ShardPanels(..., rank=, world_size=)`` — every rank must yield the same number of batches per epoch.
The clock, the early-stop decision and the warmup estimate are rank 0's, broadcast to all ranks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import pickle
import random
import time
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from garmage.io.atomic import atomic_path, atomic_write_text
from models.train_config import PRECISIONS, SCHEDULES, TrainConfig  # noqa: F401  (re-exported)

__all__ = [
    "TrainConfig", "TrainResult", "NonFiniteLossError", "CheckpointMismatchError", "TrainWarning", "train",
    "lr_at", "warmup_of", "resolve_precision", "native_bf16", "seed_everything", "EpochBatches", "move_batch",
    "batch_size_of", "atomic_save", "load_weights", "load_checkpoint", "fingerprint", "RESUME_EXEMPT",
]

CHECKPOINT_FORMAT = 2
#: TrainConfig fields that cannot change the weights a run ends with: a checkpoint written under other
#: values of these resumes. ``max_seconds`` is exempt too unless ``time_schedule`` is on (then it sets the
#: LR); a clock-cut run can thus be resumed with a larger budget.
RESUME_EXEMPT = ("progress", "log_every", "checkpoint_every")
_PROBE_STEPS = 20           # timed steps (after the first) that estimate the steps the clock allows, or fewer
_PROBE_FRACTION = 0.02      # (at least 3) once they took this fraction of max_seconds: 3 steps alone were too
                            # few (a busy start estimated 112 steps for a VAE run that then made 1363)
_CLOCK_BINDS = 0.8          # the warmup is capped when the estimate is below this fraction of the plan


class NonFiniteLossError(RuntimeError):
    """The loss (or a named loss term) became NaN/inf; training stopped. The message is one line."""


class CheckpointMismatchError(ValueError):
    """A checkpoint was written under another config / fingerprint / precision / world size (one line)."""


class TrainWarning(UserWarning):
    """What the loop reports through ``warnings`` when the caller passes no ``warn`` callback."""


@dataclass
class TrainResult:
    step: int                                   # optimizer steps done (over the whole run, resumes included)
    metrics: dict[str, float]                   # the last training metrics
    val: dict[str, float]                       # the last validation metrics ({} without val_fn)
    best_val: float | None                      # best early_stop_metric seen
    stopped_early: bool                         # stopped by the clock or by the validation plateau
    seconds: float                              # this call's wall time
    out_dir: Path | None
    history: list[dict[str, float]] = field(default_factory=list)  # per-logged-step training metrics (with
    #                                             "step"), over the whole run: a resumed run's history
    #                                             continues the checkpointed one
    precision: str = "fp32"                     # the resolved precision ("fp32" or "bf16")
    planned_steps: int = 0                      # the steps the config asks for
    clock_bound: bool = False                   # max_seconds stopped the run before planned_steps
    warmup_steps: int = 0                       # the warmup actually used (after the caps)
    warnings: list[str] = field(default_factory=list)  # the lines passed to ``warn``
    resumed_from: int | None = None             # the checkpoint step this call resumed from (None = fresh)
    world_size: int = 1


#################################################################################
#                                   Helpers                                      #
#################################################################################

def seed_everything(seed: int) -> None:
    """Seed python ``random``, numpy's global RNG and torch (CPU and every CUDA device)."""
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def native_bf16(device: torch.device | str) -> bool:
    """Whether bf16 matmuls/convolutions run natively on ``device``: CUDA with bf16 support
    (``torch.cuda.is_bf16_supported()``), or a CPU where oneDNN has bf16 kernels
    (``torch.ops.mkldnn._is_mkldnn_bf16_supported()``: AVX-512 BF16 / AMX). Elsewhere bf16 is emulated
    (measured 14x slower than fp32 on an AVX2 EPYC). ``GARMAGE_NATIVE_BF16=0`` in the environment reports
    bf16 unavailable (to measure the fp32 path on a machine that has bf16)."""
    if os.environ.get("GARMAGE_NATIVE_BF16", "").strip() == "0":
        return False
    dev = torch.device(device)
    try:
        if dev.type == "cuda":
            return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
        if dev.type == "cpu":
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False
    return False


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """``"fp32"`` or ``"bf16"``: ``"auto"`` is bf16 where :func:`native_bf16` holds, else fp32; the
    explicit values are returned as they are."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: {precision!r} is not one of {', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def warmup_of(cfg: TrainConfig, total_steps: int) -> int:
    """The warmup of a run of ``total_steps``: ``min(warmup_steps, floor(warmup_fraction * total_steps))``."""
    return int(min(cfg.warmup_steps, math.floor(cfg.warmup_fraction * total_steps + 1e-9)))


def lr_at(step: int, cfg: TrainConfig, total_steps: int, elapsed: float = 0.0, warmup: int | None = None) -> float:
    """Learning rate of optimizer step ``step`` (0-based).

    Warmup ``W`` (``warmup``, default :func:`warmup_of`): ``lr * (step + 1) / W`` for ``step < W``; then
    cosine from ``lr`` at ``step = W`` to ``min_lr_ratio * lr`` at ``step = total_steps - 1`` (or constant
    ``lr``). With ``cfg.time_schedule`` and a ``max_seconds`` budget the cosine's progress is the larger of
    that step fraction and ``elapsed / max_seconds`` (``elapsed``: training seconds so far).
    """
    W = warmup_of(cfg, total_steps) if warmup is None else int(warmup)
    if step < W:
        return cfg.lr * (step + 1) / W
    if cfg.schedule == "constant":
        return cfg.lr
    span = max(total_steps - 1 - W, 1)
    t = min(max(step - W, 0) / span, 1.0)
    if cfg.time_schedule and cfg.max_seconds > 0:
        t = max(t, min(elapsed / cfg.max_seconds, 1.0))
    lo = cfg.lr * cfg.min_lr_ratio
    return lo + (cfg.lr - lo) * 0.5 * (1.0 + math.cos(math.pi * t))


def move_batch(batch: Any, device: torch.device | str = "cpu", channels_last: bool = False) -> Any:
    """Move every tensor of a batch to ``device``: a tensor, a dataclass, a tuple (named too), list or dict,
    nested; other values are kept. 4-d float tensors go channels-last if asked. Non-blocking copies to
    CUDA (effective from pinned memory)."""
    dev = torch.device(device)

    def mv(v: Any) -> Any:
        if isinstance(v, Tensor):
            v = v.to(dev, non_blocking=dev.type == "cuda")
            if channels_last and v.ndim == 4 and v.is_floating_point():
                v = v.contiguous(memory_format=torch.channels_last)
            return v
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return dataclasses.replace(v, **{f.name: mv(getattr(v, f.name)) for f in fields(v) if f.init})
        if isinstance(v, tuple):
            items = [mv(x) for x in v]
            return type(v)(*items) if hasattr(v, "_fields") else tuple(items)
        if isinstance(v, list):
            return [mv(x) for x in v]
        if isinstance(v, Mapping):
            moved = {k: mv(x) for k, x in v.items()}
            try:
                return type(v)(moved)
            except TypeError:
                return moved
        return v

    return mv(batch)


def batch_size_of(batch: Any) -> int:
    """Samples in a batch: ``len(batch)`` if a dataclass defines it, else the first dimension of its first
    tensor (searched depth-first through dataclass fields, tuples, lists and dict values); 1 if none."""
    if dataclasses.is_dataclass(batch) and not isinstance(batch, type):
        try:
            return int(len(batch))
        except TypeError:
            pass
        children: list[Any] = [getattr(batch, f.name) for f in fields(batch)]
    elif isinstance(batch, Tensor):
        return int(batch.shape[0]) if batch.ndim > 0 else 1
    elif isinstance(batch, (tuple, list)):
        children = list(batch)
    elif isinstance(batch, Mapping):
        children = list(batch.values())
    else:
        try:
            return int(len(batch))
        except TypeError:
            return 1
    for c in children:
        if isinstance(c, Tensor) and c.ndim > 0:
            return int(c.shape[0])
        if (dataclasses.is_dataclass(c) and not isinstance(c, type)) or isinstance(c, (tuple, list, Mapping)):
            return batch_size_of(c)
    return 1


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file beside ``path``, fsync, then rename over ``path``
    (:func:`garmage.io.atomic.atomic_path`: never half-written, the previous version survives a failure)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())


def load_weights(model: nn.Module, out_dir: str | os.PathLike) -> nn.Module:
    """Load ``out_dir/model.pt`` (written by :func:`train`) into ``model``."""
    model.load_state_dict(torch.load(Path(out_dir) / "model.pt", map_location="cpu", weights_only=True))
    return model


def load_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict[str, Any]:
    """A checkpoint of :func:`train`, loaded with ``weights_only=True``; one that cannot be (an older loop's,
    or a foreign pickle) raises :class:`CheckpointMismatchError` naming the file."""
    path = Path(path)
    try:
        st = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, ValueError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointMismatchError(f"{path}: not a loadable checkpoint of this loop (weights_only=True: {msg}); "
                                      f"delete it to start afresh") from None
    if not isinstance(st, dict) or st.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointMismatchError(f"{path}: not a format-{CHECKPOINT_FORMAT} checkpoint of models.train; "
                                      f"delete it to start afresh")
    return st


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    return obj


def fingerprint(*parts: Any) -> str:
    """A short stable hash (16 hex) of JSON-able parts (dataclasses via ``to_dict``/``asdict``; paths and
    other objects by ``str``): e.g. ``fingerprint(model_cfg, loss_cfg, data_hash)`` for :func:`train`."""
    text = json.dumps([_jsonable(p) for p in parts], sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


class EpochBatches:
    """A deterministic per-epoch batcher: ``EpochBatches(n, batch_size, make_batch, seed)(epoch)``.

    Yields ``make_batch(indices)`` for a permutation of ``range(n)`` drawn from ``(seed, epoch)`` (or in
    order with ``shuffle=False``); ``drop_last`` drops the short final batch. ``len()`` = batches per epoch
    (of this rank). ``rank`` / ``world_size`` split the epoch for DDP: every rank draws the same
    permutation and takes batches ``rank, rank + world_size, ...``, truncated so that all ranks yield
    ``len()`` batches.
    """

    def __init__(self, n: int, batch_size: int, make_batch: Callable[[np.ndarray], Any], seed: int = 0,
                 shuffle: bool = True, drop_last: bool = True, rank: int = 0, world_size: int = 1):
        if n < 1 or batch_size < 1:
            raise ValueError("EpochBatches: n and batch_size must be >= 1")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"EpochBatches: rank {rank} is not in [0, world_size={world_size})")
        self.n, self.batch_size, self.make_batch = n, batch_size, make_batch
        self.seed, self.shuffle, self.drop_last = seed, shuffle, drop_last
        self.rank, self.world_size = rank, world_size

    def _global_len(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __len__(self) -> int:
        return self._global_len() // self.world_size

    def __call__(self, epoch: int) -> Iterator[Any]:
        return self.iter_from(epoch, 0)

    def iter_from(self, epoch: int, start: int) -> Iterator[Any]:
        """The batches of ``epoch`` from its ``start``-th on (a resume skips without building batches)."""
        order = (np.random.default_rng([self.seed, epoch]).permutation(self.n) if self.shuffle
                 else np.arange(self.n))
        for j in range(start, len(self)):
            b = j * self.world_size + self.rank
            yield self.make_batch(order[b * self.batch_size:(b + 1) * self.batch_size])


def _epoch_iter(data: Any, epoch: int, start: int = 0) -> Iterator[Any]:
    if hasattr(data, "iter_from"):
        return iter(data.iter_from(epoch, start))
    if callable(data) and not hasattr(data, "__iter__"):
        it = iter(data(epoch))
    else:
        if hasattr(data, "set_epoch"):
            data.set_epoch(epoch)
        elif hasattr(getattr(data, "sampler", None), "set_epoch"):
            data.sampler.set_epoch(epoch)
        it = iter(data)
    for _ in range(start):                         # fast-forward to the saved position in this epoch
        next(it)
    return it


def _data_len(data: Any) -> int:
    try:
        return len(data)
    except TypeError as e:
        raise ValueError("TrainConfig.epochs > 0 needs data with a length (batches per epoch)") from e


def _rng_state(device: torch.device) -> dict[str, Any]:
    """Every RNG state as tensors and plain values (loadable with ``weights_only=True``)."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    version, py_state, gauss_next = random.getstate()
    s: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(np.asarray(keys, np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": {"version": int(version), "state": torch.tensor(py_state, dtype=torch.int64),
                   "gauss_next": gauss_next},
    }
    if device.type == "cuda" or (torch.cuda.is_available() and torch.cuda.is_initialized()):
        s["cuda"] = [t.cpu() for t in torch.cuda.get_rng_state_all()]
    return s


def _set_rng_state(s: Mapping[str, Any]) -> None:
    torch.set_rng_state(s["torch"].cpu())
    n = s["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = s["python"]
    random.setstate((p["version"], tuple(int(x) for x in p["state"].tolist()), p["gauss_next"]))
    if "cuda" in s and torch.cuda.is_available():
        states = s["cuda"][: torch.cuda.device_count()]
        torch.cuda.set_rng_state_all([t.cpu() for t in states])


def _config_diff(saved: Mapping[str, Any], cfg: TrainConfig) -> list[str]:
    """``"field: saved -> now"`` for each TrainConfig field that differs and is not resume-exempt."""
    now = cfg.to_dict()
    exempt = set(RESUME_EXEMPT)
    if not cfg.time_schedule and not saved.get("time_schedule", False):
        exempt.add("max_seconds")
    keys = sorted((set(now) | set(saved)) - exempt)
    norm = lambda v: list(v) if isinstance(v, (tuple, list)) else v  # noqa: E731
    return [f"{k}: {saved.get(k, '<absent>')!r} -> {now.get(k, '<absent>')!r}" for k in keys
            if norm(saved.get(k, "<absent>")) != norm(now.get(k, "<absent>"))]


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


def _default_warn(msg: str) -> None:
    warnings.warn(msg, TrainWarning, stacklevel=4)


class _Dist:
    """The ``torch.distributed`` context of a call (a no-op shell when no process group is initialised)."""

    def __init__(self) -> None:
        import torch.distributed as dist

        self.dist = dist
        self.on = bool(dist.is_available() and dist.is_initialized())
        self.rank = dist.get_rank() if self.on else 0
        self.world = dist.get_world_size() if self.on else 1
        self.on = self.on and self.world > 1
        self.lead = self.rank == 0

    def bcast(self, values: list[float], device: torch.device) -> list[float]:
        """Rank 0's ``values`` on every rank."""
        if not self.on:
            return values
        dev = device if self.dist.get_backend() == "nccl" else torch.device("cpu")
        t = torch.tensor(values, dtype=torch.float64, device=dev)
        self.dist.broadcast(t, src=0)
        return [float(x) for x in t.cpu()]

    def all_true(self, flag: bool, device: torch.device) -> bool:
        if not self.on:
            return flag
        dev = device if self.dist.get_backend() == "nccl" else torch.device("cpu")
        t = torch.tensor([1 if flag else 0], dtype=torch.int32, device=dev)
        self.dist.all_reduce(t, op=self.dist.ReduceOp.MIN)
        return bool(t.item())

    def gather(self, obj: Any) -> list[Any]:
        if not self.on:
            return [obj]
        out: list[Any] = [None] * self.world
        self.dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.on:
            self.dist.barrier()


#################################################################################
#                                   The loop                                     #
#################################################################################

def train(model: nn.Module, loss_fn: Callable[[nn.Module, Any], Mapping[str, Tensor]], data: Any,
          cfg: TrainConfig, *, out_dir: str | os.PathLike | None = None,
          state_dir: str | os.PathLike | None = None, resume: bool = True, fingerprint: str | None = None,
          val_fn: Callable[[nn.Module], Mapping[str, float]] | None = None,
          on_metrics: Callable[[int, dict[str, float]], None] | None = None,
          warn: Callable[[str], None] | None = None,
          model_config: Any = None, optimizer: torch.optim.Optimizer | None = None,
          device: torch.device | str = "cpu") -> TrainResult:
    """Train ``model`` with ``loss_fn`` on ``data`` under ``cfg``; see the module docstring.

    out_dir : where ``model.pt`` and ``config.json`` go (None = neither is written).
    state_dir : the persistent folder of ``checkpoint.pt`` (default: ``out_dir``; None and no ``out_dir``
        = no checkpoint). A stage passes a folder outside its output, e.g. ``.state/train/<stage>/``.
    resume : continue from ``state_dir/checkpoint.pt`` when it exists. It must have been written under the
        same config (but for :data:`RESUME_EXEMPT`), ``fingerprint``, resolved precision and world size,
        else :class:`CheckpointMismatchError` (one line). A finished run's checkpoint resumes to no step
        and rewrites ``model.pt``.
    fingerprint : the caller's identity of what else decides the weights (model config, loss config,
        data), e.g. :func:`fingerprint` of them; stored in the checkpoint and compared on resume.
    val_fn : ``val_fn(model) -> {name: float}``, run in eval mode under ``no_grad`` with the EMA weights
        if on, every ``val_every`` steps and at the end; its random draws never touch the training RNG.
        Under DDP it runs on every rank with the unwrapped model; rank 0's values decide early stopping.
    on_metrics : called with ``(step, {name: float})`` — training terms every ``log_every`` steps (the mean
        over the accumulated micro-batches, plus ``lr``, ``grad_norm``, ``samples_per_s``, ``epoch``) and
        validation metrics prefixed ``val/``. Rank 0 only; its local values.
    warn : called with one line when the run needs the caller's attention (the clock bound; an emulated
        bf16; a warmup cut by the clock); default ``warnings.warn(.., TrainWarning)``. Rank 0 only. The
        lines are also in :attr:`TrainResult.warnings`.
    model_config : a dataclass (or dict) written to ``config.json`` as ``"model"``.
    optimizer : overrides the AdamW built from ``cfg`` (its LR is still set by the schedule, as
        ``lr_at(step) / cfg.lr`` times each group's initial LR).

    Raises :class:`NonFiniteLossError` when any loss term is NaN/inf (no update is applied for that step).
    """
    from torch.nn.parallel import DistributedDataParallel as DDP

    t_start = time.perf_counter()
    device = torch.device(device)
    dd = _Dist()
    out = Path(out_dir) if out_dir is not None else None
    state = Path(state_dir) if state_dir is not None else out
    ckpt_path = state / "checkpoint.pt" if state is not None else None
    accum = cfg.grad_accum_steps
    total = cfg.epochs * _data_len(data) // accum if cfg.epochs > 0 else cfg.steps
    if total < 1:
        raise ValueError(f"train: epochs={cfg.epochs} x {_data_len(data)} batches / grad_accum_steps={accum} "
                         f"is less than one step")
    precision = resolve_precision(cfg.precision, device)
    said: list[str] = []

    def say(msg: str) -> None:
        said.append(msg)
        if dd.lead:
            (warn or _default_warn)(msg)

    if precision == "bf16" and not native_bf16(device):
        say(f"train: precision bf16 is not native on this {device.type}: it runs emulated (up to 14x slower "
            f"than fp32); precision: auto picks fp32 here")

    core = model.module if isinstance(model, DDP) else model
    core.to(device)
    if cfg.channels_last:
        core.to(memory_format=torch.channels_last)
    if optimizer is None:
        decay, no_decay = [], []
        for _, p in core.named_parameters():
            if p.requires_grad:
                (no_decay if p.ndim <= 1 else decay).append(p)
        # fused AdamW (one kernel for all parameters; CPU and CUDA): 2-7 % faster steps on the CPU VAE
        fused = device.type in ("cpu", "cuda")
        optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                                       {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr, betas=cfg.betas,
                                      fused=fused or None)
    base_lrs = [g.get("initial_lr", g["lr"]) for g in optimizer.param_groups]
    for g, b in zip(optimizer.param_groups, base_lrs):
        g["initial_lr"] = b
    ema = _EMA(core, cfg.ema_decay) if cfg.ema_decay > 0 else None

    step, epoch, in_epoch = 0, 0, 0
    prior_seconds = 0.0                            # training seconds of earlier calls (time_schedule)
    best: float | None = None
    bad_vals = 0
    warmup = warmup_of(cfg, total)
    probe_done = False                             # the clock estimate of the warmup cap was made
    history: list[dict[str, float]] = []
    resumed_from: int | None = None
    rng_state = None
    found = ckpt_path is not None and resume and ckpt_path.exists()
    if dd.on:
        found = bool(dd.bcast([float(found)], device)[0])
    if found:
        st = load_checkpoint(ckpt_path)
        diffs = _config_diff(st.get("train_config", {}), cfg)
        for k, now in (("fingerprint", fingerprint), ("precision (resolved)", precision),
                       ("world_size", dd.world)):
            was = st.get(k.split(" ")[0])
            if was != now:
                diffs.append(f"{k}: {was!r} -> {now!r}")
        if diffs:
            more = f" (+{len(diffs) - 4} more)" if len(diffs) > 4 else ""
            raise CheckpointMismatchError(f"{ckpt_path}: refusing to resume a checkpoint written under another "
                                          f"config: {'; '.join(diffs[:4])}{more}; delete it or pass resume=False")
        core.load_state_dict(st["model"])
        optimizer.load_state_dict(st["optimizer"])
        if ema is not None and st.get("ema") is not None:
            ema.shadow = {k: v.to(device) for k, v in st["ema"].items()}
        step, epoch, in_epoch = int(st["step"]), int(st["epoch"]), int(st["in_epoch"])
        best, bad_vals = st.get("best"), int(st.get("bad_vals", 0))
        prior_seconds = float(st.get("elapsed", 0.0))
        warmup, probe_done = int(st["warmup"]), bool(st["probe_done"])
        history = list(st.get("history", []))
        said[:0] = [w for w in st.get("warnings", []) if w not in said]
        rng_state = st["rng"][dd.rank]
        resumed_from = step
    else:
        seed_everything(cfg.seed + dd.rank)
    net: nn.Module = core
    ddp: DDP | None = model if isinstance(model, DDP) else None
    if dd.on and ddp is None:
        ddp = DDP(core, device_ids=[device.index] if device.type == "cuda" and device.index is not None else None)
    if ddp is not None:
        net = ddp
    lead_out = out if dd.lead else None
    lead_ckpt = ckpt_path if dd.lead else None

    def write_config() -> None:
        if lead_out is None:
            return
        mc = _jsonable(model_config)
        resolved = {"precision": precision, "warmup_steps": warmup, "planned_steps": total,
                    "world_size": dd.world, "device": str(device)}
        atomic_write_text(lead_out / "config.json", json.dumps(
            {"train": cfg.to_dict(), "resolved": resolved, "model": mc, "model_class": type(core).__name__},
            indent=2, default=str) + "\n")

    write_config()

    # the clock of max_seconds / time_schedule runs from here: the setup above (the optimizer's first
    # construction imports torch._dynamo: seconds on a busy CPU, the checkpoint load) is not training
    t_train = time.perf_counter()

    def elapsed() -> float:
        return prior_seconds + time.perf_counter() - t_train

    def clock() -> float:                          # the seconds max_seconds is compared with
        return elapsed() if cfg.time_schedule else time.perf_counter() - t_train

    def save_checkpoint() -> None:
        if ckpt_path is None:
            return
        rngs = dd.gather(_rng_state(device))      # a collective: every rank takes part
        if lead_ckpt is None:
            return
        atomic_save({"format": CHECKPOINT_FORMAT, "model": core.state_dict(), "optimizer": optimizer.state_dict(),
                     "ema": None if ema is None else ema.shadow, "step": step, "epoch": epoch,
                     "in_epoch": in_epoch, "best": best, "bad_vals": bad_vals, "rng": rngs,
                     "elapsed": elapsed(), "warmup": warmup, "probe_done": probe_done,
                     "history": history, "warnings": list(said),
                     "train_config": cfg.to_dict(), "fingerprint": fingerprint, "precision": precision,
                     "world_size": dd.world}, lead_ckpt)

    def validate() -> dict[str, float]:
        if val_fn is None:
            return {}
        was = core.training
        core.eval()
        with torch.random.fork_rng(devices=[]), torch.no_grad():
            np_state, py_state = np.random.get_state(), random.getstate()
            try:
                with (ema.swapped_in(core) if ema is not None else contextlib.nullcontext()):
                    res = {k: float(v) for k, v in val_fn(core).items()}
            finally:
                np.random.set_state(np_state)
                random.setstate(py_state)
        core.train(was)
        return res

    bar = None
    if cfg.progress and dd.lead:
        from tqdm.auto import tqdm
        bar = tqdm(total=total, initial=step, desc=type(core).__name__, dynamic_ncols=True, leave=False)

    autocast = (lambda: torch.autocast(device_type=device.type, dtype=torch.bfloat16)) \
        if precision == "bf16" else contextlib.nullcontext
    metrics: dict[str, float] = {}
    val: dict[str, float] = {}
    stopped = clock_bound = False
    last_val_step = -1
    start_step = step
    probe: tuple[int, float] | None = None         # (step, time) where the clock probe starts
    net.train()
    it = _epoch_iter(data, epoch, in_epoch)
    if rng_state is not None:                      # after the fast-forward: data draws are replayed first
        _set_rng_state(rng_state)

    def next_batch() -> Any:
        nonlocal it, epoch, in_epoch
        try:
            b = next(it)
        except StopIteration:
            epoch, in_epoch = epoch + 1, 0
            it = _epoch_iter(data, epoch)
            try:
                b = next(it)
            except StopIteration:
                raise ValueError(f"train: data yielded no batches in epoch {epoch}") from None
        in_epoch += 1
        return b

    t_last, n_last = time.perf_counter(), 0
    try:
        while step < total and not stopped:
            sched_elapsed = elapsed()
            if dd.on and cfg.time_schedule and cfg.max_seconds > 0:
                sched_elapsed = dd.bcast([sched_elapsed], device)[0]
            lr_scale = lr_at(step, cfg, total, sched_elapsed, warmup) / cfg.lr if cfg.lr > 0 else 0.0
            for g, b in zip(optimizer.param_groups, base_lrs):
                g["lr"] = b * lr_scale

            optimizer.zero_grad(set_to_none=True)
            micro: list[dict[str, Tensor]] = []
            for m in range(accum):
                batch = move_batch(next_batch(), device, cfg.channels_last)
                sync = ddp.no_sync() if ddp is not None and m < accum - 1 else contextlib.nullcontext()
                with sync:
                    with autocast():
                        terms = loss_fn(net, batch)
                    if dd.on:                      # every rank stops together, before any collective hangs
                        ok = dd.all_true(all(bool(torch.isfinite(v.detach()).all()) for v in terms.values()
                                             if isinstance(v, Tensor)), device)
                        if not ok:
                            raise NonFiniteLossError(f"non-finite loss at step {step + 1} on some rank; "
                                                     f"stopped before the update")
                    _finite_or_raise(step, terms, lead_ckpt)
                    (terms["loss"] / accum if accum > 1 else terms["loss"]).backward()
                micro.append({k: v.detach() for k, v in terms.items() if isinstance(v, Tensor)})
                n_last += batch_size_of(batch)
            params = [p for p in core.parameters() if p.grad is not None]
            gn = (torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip) if cfg.grad_clip > 0 else
                  torch.linalg.vector_norm(torch.stack([p.grad.detach().norm() for p in params])))
            if not bool(torch.isfinite(gn)):
                raise NonFiniteLossError(f"non-finite gradient norm at step {step + 1}: grad_norm={float(gn)}; "
                                         f"stopped before the update")
            optimizer.step()
            step += 1
            if ema is not None:
                ema.update(core, step)

            if step % cfg.log_every == 0 or step == total:
                now = time.perf_counter()
                metrics = {k: float(sum(float(t[k].float().mean()) for t in micro) / len(micro))
                           for k in micro[0]} if accum > 1 else \
                    {k: float(v.float().mean()) for k, v in micro[0].items()}
                metrics.update(lr=optimizer.param_groups[0]["lr"], grad_norm=float(gn),
                               samples_per_s=n_last / max(now - t_last, 1e-9), epoch=float(epoch))
                t_last, n_last = now, 0
                history.append({"step": float(step), **metrics})
            if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                save_checkpoint()
            if history and history[-1]["step"] == step:
                if on_metrics is not None and dd.lead:
                    on_metrics(step, dict(metrics))
                if bar is not None:
                    bar.set_postfix(loss=f"{metrics['loss']:.4g}", sps=f"{metrics['samples_per_s']:.1f}")
            if bar is not None:
                bar.update(1)

            if cfg.max_seconds > 0 and not probe_done and step < warmup:
                # after a few timed steps (the first is not: allocation, autotuning), estimate the steps
                # the clock allows; when it binds, cap the warmup to warmup_fraction of that estimate
                now = time.perf_counter()
                if probe is None:
                    probe = (step, now)
                elif step - probe[0] >= _PROBE_STEPS or (
                        step - probe[0] >= 3 and now - probe[1] >= _PROBE_FRACTION * cfg.max_seconds):
                    rate = (now - probe[1]) / (step - probe[0])
                    est = step + max(cfg.max_seconds - clock(), 0.0) / max(rate, 1e-12)
                    est = dd.bcast([est], device)[0]
                    probe_done = True
                    if est < _CLOCK_BINDS * total:
                        cap = max(int(math.floor(cfg.warmup_fraction * est)), step)
                        if cap < warmup:
                            say(f"train: the clock (max_seconds={cfg.max_seconds:g}) will stop this run after "
                                f"~{est:.0f} of {total} planned steps; warmup cut from {warmup} to {cap} steps")
                            warmup = cap
            crossed = bool(cfg.max_seconds) and clock() >= cfg.max_seconds
            if val_fn is not None and ((cfg.val_every and step % cfg.val_every == 0) or step == total):
                val = validate()
                last_val_step = step
                if on_metrics is not None and dd.lead:
                    on_metrics(step, {f"val/{k}": v for k, v in val.items()})
                if cfg.early_stop_patience and cfg.early_stop_metric in val:
                    v = val[cfg.early_stop_metric]
                    better = best is None or (v < best if cfg.early_stop_mode == "min" else v > best)
                    best, bad_vals = (v, 0) if better else (best, bad_vals + 1)
            plateau = bool(cfg.early_stop_patience) and bad_vals >= cfg.early_stop_patience
            if dd.on:                              # rank 0's clock and patience decide for every rank
                crossed, plateau = (bool(x) for x in dd.bcast([float(crossed), float(plateau)], device))
            if (crossed or plateau) and step < total:
                stopped = True
                clock_bound = crossed and not plateau
            elif crossed or plateau:
                stopped = True
        if val_fn is not None and last_val_step != step:    # stopped by time/patience between validations
            val = validate()
            last_val_step = step
            if on_metrics is not None and dd.lead:
                on_metrics(step, {f"val/{k}": v for k, v in val.items()})
    finally:
        if bar is not None:
            bar.close()

    if clock_bound:
        pct = 100.0 * step / total
        if step < total / 2:
            say(f"UNDERTRAINED: train: only {step} of {total} planned steps ran ({pct:.0f} %) before the clock "
                f"(max_seconds={cfg.max_seconds:g}) stopped the run; the weights depend on this machine's speed "
                f"and are not reproducible: lower steps or raise max_seconds")
        else:
            say(f"train: the clock bound: max_seconds={cfg.max_seconds:g} stopped the run after {step} of {total} "
                f"planned steps ({pct:.0f} %); the weights depend on this machine's speed")
    save_checkpoint()
    write_config()
    if lead_out is not None:
        weights = ema.shadow if ema is not None else core.state_dict()
        atomic_save({k: v.detach().cpu().contiguous() for k, v in weights.items()}, lead_out / "model.pt")
    dd.barrier()                                   # rank 0's files exist when any rank returns
    if ema is not None:                            # the caller gets the weights that model.pt holds
        core.load_state_dict(ema.shadow)
    return TrainResult(step=step, metrics=metrics, val=val, best_val=best, stopped_early=stopped,
                       seconds=time.perf_counter() - t_start, out_dir=out, history=history,
                       precision=precision, planned_steps=total, clock_bound=clock_bound, warmup_steps=warmup,
                       warnings=said, resumed_from=resumed_from, world_size=dd.world)
