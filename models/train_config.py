"""The training loop's arguments, :class:`TrainConfig`: a plain dataclass without torch, so that the stage
configs (and the CLI, which parses them) import no deep-learning library. :mod:`models.train` runs it."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

PRECISIONS = ("auto", "fp32", "bf16")
SCHEDULES = ("cosine", "constant")


@dataclass(frozen=True)
class TrainConfig:
    """Arguments of :func:`train`.

    steps : optimizer steps in total (used when ``epochs == 0``).
    epochs : if > 0, train this many passes over ``data`` (it must have a length) instead of ``steps``:
        ``epochs * len(data) // grad_accum_steps`` optimizer steps.
    batch_size : samples per batch — the loop does not batch, the caller builds ``data`` with it; logged.
    grad_accum_steps : micro-batches per optimizer step (the loss of each is divided by it); one step
        consumes this many batches of ``data``.
    lr, weight_decay, betas : AdamW (paper: 5e-4, release: wd 1e-5).
    grad_clip : max global grad norm (0 = off; release: 5).
    warmup_steps : linear warmup from 0 to ``lr``, capped to ``warmup_fraction`` of the planned steps
        (:func:`warmup_of`) and, when the clock is seen to bind, of the steps it allows.
    warmup_fraction : that cap, in [0, 1] (default 0.05).
    schedule : ``"cosine"`` (to ``min_lr_ratio * lr`` at the last step) or ``"constant"`` after warmup.
    min_lr_ratio : floor of the cosine schedule.
    seed : seeds torch, numpy and random at the start of a fresh run (``seed + rank`` under DDP).
    precision : ``"auto"`` (bf16 where native, else fp32: :func:`resolve_precision`), ``"fp32"`` or
        ``"bf16"`` (autocast on the forward and the loss; weights and optimizer fp32).
    channels_last : model and 4-d batch tensors in channels-last memory format.
    ema_decay : 0 = off; else EMA of the weights (decay warmed up as ``(1 + t) / (10 + t)``), used for
        validation, the final ``model.pt`` and left in ``model`` when the call returns.
    checkpoint_every : steps between checkpoints (0 = only at the end; needs ``state_dir`` or ``out_dir``).
    val_every : steps between validations (0 = only at the end when ``val_fn`` is given).
    early_stop_patience : stop after this many validations without improvement of ``early_stop_metric``
        (0 = off); ``early_stop_mode`` is ``"min"`` or ``"max"``.
    log_every : steps between ``on_metrics`` reports of the training losses.
    progress : show a tqdm bar (stderr).
    max_seconds : wall-clock guard (0 = none); the loop stops after the step that crosses it and reports
        it (:attr:`TrainResult.clock_bound`; a clock-cut run is not reproducible). Counted from the start of
        the first step of a call (the setup is not), per call, or over the whole run with ``time_schedule``.
    time_schedule : the LR schedule runs on whichever budget binds first: its progress after warmup is
        the larger of the step fraction and ``elapsed / max_seconds`` (elapsed over the whole run, kept in
        the checkpoint), so a run cut by the clock still ends its cosine at ``min_lr_ratio * lr`` instead
        of stopping at a high LR on a slow machine. Off: the schedule spans ``steps`` only (reproducible).
    """

    steps: int = 1000
    epochs: int = 0
    batch_size: int = 32
    grad_accum_steps: int = 1
    lr: float = 5e-4
    weight_decay: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 5.0
    warmup_steps: int = 0
    warmup_fraction: float = 0.05
    schedule: str = "cosine"
    min_lr_ratio: float = 0.0
    seed: int = 0
    precision: str = "auto"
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
        if not 0.0 <= self.warmup_fraction <= 1.0:
            raise ValueError(f"TrainConfig.warmup_fraction must be in [0, 1], got {self.warmup_fraction}")
        for k in ("warmup_steps", "checkpoint_every", "val_every", "early_stop_patience", "epochs"):
            if getattr(self, k) < 0:
                raise ValueError(f"TrainConfig.{k} must be >= 0, got {getattr(self, k)}")
        if self.log_every < 1:
            raise ValueError("TrainConfig.log_every must be >= 1")
        if self.grad_accum_steps < 1:
            raise ValueError(f"TrainConfig.grad_accum_steps must be >= 1, got {self.grad_accum_steps}")
        if self.max_seconds < 0:
            raise ValueError(f"TrainConfig.max_seconds must be >= 0, got {self.max_seconds}")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainConfig":
        """From a params section; an unknown key is an error naming it."""
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"TrainConfig: unknown key(s) {', '.join(bad)}")
        return cls(**dict(d))
