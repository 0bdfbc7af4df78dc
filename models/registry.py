"""The trained VAE in the MLflow Model Registry: a pyfunc model, the ``candidate`` / ``champion`` aliases.

``log_vae`` logs one trained :class:`models.vae.GarmageVAE` as an MLflow pyfunc model (weights + config as
artifacts, a tensor signature, explicit ``pip_requirements``, this package and the pure core ``garmage``
(which :mod:`models.train` imports) as ``code_paths``), registers it
as ``garmage-vae`` and calls :func:`promote`:

* every new version gets the alias ``candidate``;
* ``champion`` moves to the new version only when its validation metric is **strictly better** than the
  current champion's — lower is better for distances and errors (``chamfer``, ``rmse``, ``mse``, ``loss``),
  higher for overlaps (``iou``), see :func:`metric_direction`; a tie or a non-finite candidate keeps the
  champion; with no champion yet the first finite candidate becomes champion. The compared value is stored
  on each version as the tags ``selection_metric`` and ``selection_value``, so the rule needs no run lookup.

Loading: ``mlflow.pyfunc.load_model("models:/garmage-vae@champion").predict(images)`` with ``images`` a
``(N, R, R, 4)`` float32 array (the rasterizer's layout) returns the ``(N, R, R, 4)`` float32 reconstruction
(alpha in [0, 1], xyz in [-1, 1], xyz = 0 where alpha < 0.5); ``params={"silhouette_only": True}``
reconstructs from the alpha channel alone. The tracking URI is MLflow's own (``MLFLOW_TRACKING_URI``).
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import mlflow
from mlflow.exceptions import MlflowException
import numpy as np
import torch

from models.vae import GarmageVAE, VAEConfig

__all__ = ["REGISTERED_NAME", "GarmageVAEPyfunc", "RegisteredVersion", "log_vae", "promote", "metric_direction",
           "is_better", "CANDIDATE", "CHAMPION"]

REGISTERED_NAME = "garmage-vae"
CANDIDATE, CHAMPION = "candidate", "champion"
_MODELS_DIR = Path(__file__).resolve().parent
_LOWER = ("chamfer", "rmse", "mse", "mae", "loss", "error", "dist")
_HIGHER = ("iou", "acc", "precision", "recall", "f1")


def metric_direction(name: str) -> str:
    """``"max"`` for overlap/accuracy metrics (name contains ``iou``, ``acc``, ...), ``"min"`` for errors and
    distances (``chamfer``, ``rmse``, ``mse``, ``loss``, ...); anything else is an error (never guessed)."""
    n = name.lower()
    if any(k in n for k in _HIGHER):
        return "max"
    if any(k in n for k in _LOWER):
        return "min"
    raise ValueError(f"metric_direction: cannot tell whether {name!r} is better low or high; "
                     f"name it with one of {_LOWER + _HIGHER}")


def is_better(candidate: float, champion: float | None, direction: str) -> bool:
    """Strictly better; a non-finite candidate never is; a missing/non-finite champion always loses."""
    if candidate is None or not math.isfinite(candidate):
        return False
    if champion is None or not math.isfinite(champion):
        return True
    return candidate < champion if direction == "min" else candidate > champion


class GarmageVAEPyfunc(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper: geometry images ``(N, R, R, 4)`` float32 in, reconstructions of the same shape out."""

    def load_context(self, context: Any) -> None:
        cfg = json.loads(Path(context.artifacts["config"]).read_text())
        self.model = GarmageVAE(VAEConfig.from_dict(cfg["model"]))
        self.model.load_state_dict(torch.load(context.artifacts["weights"], map_location="cpu", weights_only=True))
        self.model.eval()

    def predict(self, context, model_input, params=None):  # no type hints: MLflow would read them as a schema
        """model_input : (N, R, R, 4) float32 -> (N, R, R, 4) float32; params: {"silhouette_only": bool}."""
        x = np.asarray(model_input, dtype=np.float32)
        if x.ndim == 3:
            x = x[None]
        R = self.model.config.resolution
        if x.ndim != 4 or x.shape[1:] != (R, R, 4):
            raise ValueError(f"garmage-vae: expected (N, {R}, {R}, 4) float32 images, got {x.shape}")
        sil = bool((params or {}).get("silhouette_only", False))
        t = torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2)      # (N, 4, R, R)
        outs = [self.model.reconstruct(t[i:i + 64], silhouette_only=sil) for i in range(0, len(t), 64)]
        rec = torch.cat(outs) if outs else torch.zeros(0, 4, R, R)
        return rec.permute(0, 2, 3, 1).contiguous().numpy().astype(np.float32)  # (N, R, R, 4)


@dataclass(frozen=True)
class RegisteredVersion:
    name: str
    version: str
    run_id: str
    model_uri: str                     # runs:/... of the logged model
    metric: str
    value: float
    promoted: bool                     # champion moved to this version
    champion_version: str | None       # the champion after promotion


def _requirements() -> list[str]:
    return [f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}", "scipy",
            f"mlflow=={mlflow.__version__}"]


def promote(version: str, value: float, metric: str, *, name: str = REGISTERED_NAME,
            client: mlflow.MlflowClient | None = None) -> tuple[bool, str | None]:
    """Tag ``version`` with its selection metric, alias it ``candidate`` and move ``champion`` to it when it is
    strictly better than the current champion (see the module docstring). Returns ``(promoted, champion)``."""
    client = client or mlflow.MlflowClient()
    direction = metric_direction(metric)
    client.set_model_version_tag(name, version, "selection_metric", metric)
    client.set_model_version_tag(name, version, "selection_value", repr(float(value)))
    client.set_model_version_tag(name, version, "selection_direction", direction)
    client.set_registered_model_alias(name, CANDIDATE, version)
    try:
        champ = client.get_model_version_by_alias(name, CHAMPION)
    except MlflowException:
        champ = None
    champ_value = None
    if champ is not None:
        if champ.tags.get("selection_metric") not in (None, metric):
            raise ValueError(f"promote: champion v{champ.version} was selected on {champ.tags['selection_metric']!r}, "
                             f"not {metric!r}; compare like with like")
        v = champ.tags.get("selection_value")
        champ_value = float(v) if v is not None else None
    if is_better(float(value), champ_value, direction):
        client.set_registered_model_alias(name, CHAMPION, version)
        return True, str(version)
    return False, None if champ is None else str(champ.version)


def log_vae(model: GarmageVAE, metrics: Mapping[str, float], *, selection_metric: str = "chamfer_mm",
            name: str = REGISTERED_NAME, params: Mapping[str, Any] | None = None, run_name: str = "train_vae",
            tags: Mapping[str, str] | None = None) -> RegisteredVersion:
    """Log ``model`` (+ ``metrics``, ``params``) as a pyfunc model in a new MLflow run (nested if a run is
    active), register it as ``name`` and :func:`promote` it on ``metrics[selection_metric]``."""
    if selection_metric not in metrics:
        raise ValueError(f"log_vae: metrics has no {selection_metric!r} (have {sorted(metrics)})")
    metric_direction(selection_metric)                 # fail before logging anything
    cfg: VAEConfig = model.config
    R = cfg.resolution
    model = model.eval()
    example = np.zeros((1, R, R, 4), np.float32)
    example[0, R // 4:3 * R // 4, R // 4:3 * R // 4, 3] = 1.0
    from mlflow.models import infer_signature

    with torch.no_grad():
        out = GarmageVAEPyfunc()
        out.model = model
        example_out = out.predict(None, example)
    signature = infer_signature(example, example_out, params={"silhouette_only": False})
    with tempfile.TemporaryDirectory(prefix="garmage-vae-") as tmp:
        wpath, cpath = Path(tmp) / "model.pt", Path(tmp) / "config.json"
        torch.save({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, wpath)
        cpath.write_text(json.dumps({"model": cfg.to_dict(), "model_class": "GarmageVAE"}, indent=2) + "\n")
        with mlflow.start_run(run_name=run_name, nested=mlflow.active_run() is not None,
                              tags={"stage": "train_vae", **(tags or {})}) as run:
            flat = {f"vae.{k}": (str(v) if isinstance(v, (list, tuple)) else v) for k, v in cfg.to_dict().items()}
            flat.update({k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in (params or {}).items()})
            mlflow.log_params(flat)
            mlflow.log_metrics({k: float(v) for k, v in metrics.items() if math.isfinite(float(v))})
            info = mlflow.pyfunc.log_model(
                name="model", python_model=GarmageVAEPyfunc(),
                artifacts={"weights": str(wpath), "config": str(cpath)},
                code_paths=[str(_MODELS_DIR), str(_MODELS_DIR.parent / "garmage")], signature=signature, pip_requirements=_requirements(),
                registered_model_name=name,
            )
            run_id = run.info.run_id
    version = str(info.registered_model_version)
    value = float(metrics[selection_metric])
    promoted, champ = promote(version, value, selection_metric, name=name)
    return RegisteredVersion(name=name, version=version, run_id=run_id, model_uri=info.model_uri,
                             metric=selection_metric, value=value, promoted=promoted, champion_version=champ)
