"""MLflow tracking, wired once: every stage run logs its params and figures here.

Tracking URI: ``$MLFLOW_TRACKING_URI`` if set, else ``params.yaml: tracking.uri`` if set, else SQLite at
``.state/mlflow/mlflow.db`` with artifacts under ``.state/mlflow/artifacts``.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from stages.params import TrackingConfig
from tasks.env import state_dir


def tracking_uri(cfg: TrackingConfig | None = None) -> str:
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    if cfg is not None and cfg.uri:
        return cfg.uri
    db = state_dir() / "mlflow" / "mlflow.db"
    db.parent.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{db}"


def _mlflow(cfg: TrackingConfig | None):
    logging.getLogger("alembic").setLevel(logging.WARNING)
    logging.getLogger("mlflow").setLevel(logging.WARNING)
    import mlflow

    uri = tracking_uri(cfg)
    mlflow.set_tracking_uri(uri)
    name = (cfg or TrackingConfig()).experiment
    exp = mlflow.get_experiment_by_name(name)
    if exp is None:
        art = None
        if uri.startswith("sqlite:"):
            art = (state_dir() / "mlflow" / "artifacts").as_uri()
        try:
            mlflow.create_experiment(name, artifact_location=art)
        except Exception:  # created concurrently by another process
            pass
    mlflow.set_experiment(name)
    return mlflow


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def log_stage(stage: str, params: Mapping[str, Any], figures: Mapping[str, float],
              artifacts: Iterable[str | os.PathLike] = (), cfg: TrackingConfig | None = None,
              tags: Mapping[str, str] | None = None, history: list[dict[str, float]] | None = None,
              inside: Any = None) -> tuple[str, Any]:
    """Log one stage run (params, numeric figures, files, per-step curves) as an MLflow run.

    ``inside(run_id)``, if given, runs while that run is active (a model logged there belongs to the
    stage's own run). Returns ``(run_id, inside's result or None)``."""
    mlflow = _mlflow(cfg)
    with mlflow.start_run(run_name=stage, tags={"stage": stage, **(tags or {})}) as run:
        flat = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in _flatten(params).items()}
        if flat:
            mlflow.log_params(flat)
        nums = {k: float(v) for k, v in figures.items() if isinstance(v, (int, float))}
        if nums:
            mlflow.log_metrics(nums)
        if history:
            from mlflow.entities import Metric

            now = int(time.time() * 1000)
            rows = [Metric(f"train/{k}", float(v), now, int(h["step"]))
                    for h in history for k, v in h.items() if k != "step" and isinstance(v, (int, float))]
            client = mlflow.tracking.MlflowClient()
            for i in range(0, len(rows), 1000):
                client.log_batch(run.info.run_id, metrics=rows[i:i + 1000])
        for a in artifacts:
            p = Path(a)
            if p.is_file():
                mlflow.log_artifact(str(p))
        extra = inside(run.info.run_id) if inside is not None else None
        return run.info.run_id, extra


def register_vae(report, params: Any, run_id: str) -> dict[str, Any]:
    """Log the trained VAE (in the active stage run) as the pyfunc model ``garmage-vae``; ``candidate`` moves
    to the new version, ``champion`` only when its validation Chamfer beats the current champion's on the
    same reference (dataset fingerprint, resolution, split, metric)."""
    import dataclasses

    from tasks.registry import log_vae

    v = log_vae(report.info["model"], report.info["metrics"], selection_metric="chamfer_mm",
                reference=report.info.get("reference", {}))
    return dataclasses.asdict(v)
