"""The trained GarmageJigsaw in the MLflow Model Registry as ``garmage-jigsaw`` (the pattern of
:mod:`tasks.registry`): a models-from-code pyfunc (``tasks/pyfunc/jigsaw_model.py``; weights + config +
decoding as artifacts, explicit ``pip_requirements``, ``models/`` and ``garmage/`` as ``code_paths``).

Every new version is aliased ``candidate``; ``champion`` moves to it only when its **VAE-round-trip AMD**
(``roundtrip_AMD_mm``, lower is better, on the test split) beats the current champion's measured on the same
reference — dataset fingerprint, split, test garments, the VAE's weights (:func:`tasks.registry.promote`).

Loading: ``mlflow.pyfunc.load_model("models:/garmage-jigsaw@champion").predict({"images": imgs, "bbox": bbox})``
-> ``{"stitches": (M, 2, 2) float32, "stitch_prob": (M,) float32}``.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from tasks.registry import RegisteredVersion, _requirements, metric_direction, register_in_run

JIGSAW_PYFUNC = Path(__file__).resolve().parent / "pyfunc" / "jigsaw_model.py"
_REPO = Path(__file__).resolve().parents[1]
REGISTERED_NAME = "garmage-jigsaw"
SELECTION_METRIC = "roundtrip_AMD_mm"

__all__ = ["JIGSAW_PYFUNC", "REGISTERED_NAME", "SELECTION_METRIC", "log_jigsaw", "register_jigsaw"]


def _example() -> dict[str, np.ndarray]:
    R = 16
    img = np.zeros((2, R, R, 4), np.float32)
    img[:, 4:12, 4:12, 3] = 1.0
    yy, xx = np.mgrid[0:R, 0:R] / (R - 1) * 2 - 1
    img[0, ..., 0], img[0, ..., 1] = xx, yy
    img[1, ..., 0], img[1, ..., 1] = xx, yy
    bbox = np.array([[0.0, 1.0, 0.05, 0.2, 0.2, 0.01], [0.0, 1.0, -0.05, 0.2, 0.2, 0.01]])
    return {"images": img, "bbox": bbox}


def log_jigsaw(model, metrics: Mapping[str, float], *, decode: Any = None, selection_metric: str = SELECTION_METRIC,
               name: str = REGISTERED_NAME, reference: Mapping[str, Any] | None = None) -> RegisteredVersion:
    """Log ``model`` (a :class:`models.jigsaw.GarmageJigsaw`) as a pyfunc in the active MLflow run (a new run
    if none), register it as ``name`` and :func:`tasks.registry.promote` it on ``metrics[selection_metric]``."""
    if selection_metric not in metrics:
        raise ValueError(f"log_jigsaw: metrics has no {selection_metric!r} (have {sorted(metrics)})")
    metric_direction(selection_metric)
    from mlflow.models import ModelSignature
    from mlflow.types.schema import ParamSchema, ParamSpec, Schema, TensorSpec

    model = model.cpu().eval()
    dec = dataclasses.asdict(decode) if decode is not None else {}
    # any panel count, any resolution, any stitch count
    signature = ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, -1, -1, 4), "images"),
                       TensorSpec(np.dtype(np.float64), (-1, 6), "bbox")]),
        outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, 2, 2), "stitches"),
                        TensorSpec(np.dtype(np.float32), (-1,), "stitch_prob")]),
        params=ParamSchema([ParamSpec("spacing", "double", 0.01), ParamSpec("threshold", "double", 0.5),
                            ParamSpec("smooth_px", "long", 2)]))
    with tempfile.TemporaryDirectory(prefix="garmage-jigsaw-") as tmp:
        wpath, cpath = Path(tmp) / "model.pt", Path(tmp) / "config.json"
        torch.save({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, wpath)
        cpath.write_text(json.dumps({"model": model.config.to_dict(), "model_class": "GarmageJigsaw",
                                     "decode": dec}, indent=2) + "\n")
        return register_in_run(
            "train_jigsaw", name, metrics, selection_metric, reference,
            log_model=dict(name="jigsaw_model", python_model=str(JIGSAW_PYFUNC),
                           artifacts={"weights": str(wpath), "config": str(cpath)},
                           code_paths=[str(_REPO / "models"), str(_REPO / "garmage")], signature=signature,
                           pip_requirements=_requirements()))


def register_jigsaw(report, params: Any, run_id: str) -> dict[str, Any]:
    """The ``train_jigsaw`` POST_HOOK: log + register + gate on the round-trip AMD (see the module doc)."""
    m = report.info["metrics"]["roundtrip"]["model"]
    decode = report.info.get("decode") or params.train_jigsaw.decode()      # with the tuned min_pair_points
    v = log_jigsaw(report.info["model"], {SELECTION_METRIC: float(m["AMD_mm"])}, decode=decode,
                   reference=report.info.get("reference", {}))
    return dataclasses.asdict(v)
