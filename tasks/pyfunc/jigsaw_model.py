"""The ``garmage-jigsaw`` pyfunc model, as MLflow models-from-code: this file is copied into the logged model.

Garmage arrays in — ``{"images": (N, R, R, 4) float32, "bbox": (N, 6) float64}`` (any resolution ``R``; the
layout ``garmage rasterize`` writes) — predicted stitches out: ``{"stitches": (M, 2, 2) float32`` in the
panel–pixel domain, ``"stitch_prob": (M,) float32}``. Boundary points are extracted at ``params["spacing"]``
(m, default 0.01), ``params["threshold"]`` (inside threshold, default 0.5) and ``params["smooth_px"]`` (loop
smoothing, default 2; :func:`garmage.sewing_transfer.extract_smoothed_boundary_points`). Its code (``models/``,
``garmage/``) ships as the model's ``code_paths``.
"""

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mlflow
import numpy as np
import torch

from garmage.sewing_transfer import extract_smoothed_boundary_points
from models.jigsaw import GarmageJigsaw, JigsawConfig, StitchDecodeConfig, predict_stitches


class GarmageJigsawPyfunc(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper: one Garmage's ``images`` + ``bbox`` in, ``stitches`` + ``stitch_prob`` out."""

    def load_context(self, context: Any) -> None:
        cfg = json.loads(Path(context.artifacts["config"]).read_text())
        self.model = GarmageJigsaw(JigsawConfig(**cfg["model"]))
        self.model.load_state_dict(torch.load(context.artifacts["weights"], map_location="cpu", weights_only=True))
        self.model.eval()
        self.decode = StitchDecodeConfig(**cfg.get("decode", {}))

    def predict(self, context, model_input, params=None):  # no type hints: MLflow would read them as a schema
        """model_input : {"images": (N, R, R, 4), "bbox": (N, 6)} -> {"stitches": (M, 2, 2), "stitch_prob": (M,)}."""
        params = params or {}
        if not isinstance(model_input, dict) or not {"images", "bbox"} <= set(model_input):
            raise ValueError("garmage-jigsaw: expected a mapping with 'images' (N, R, R, 4) and 'bbox' (N, 6)")
        from garmage.io.garmage_npz import check_garmage_arrays

        check_garmage_arrays({"images": model_input["images"], "bbox": model_input["bbox"]}, "garmage-jigsaw: input",
                             required=("images", "bbox"))        # the one Garmage validation (shapes, limits, finite)
        images = np.asarray(model_input["images"], np.float32)
        bbox = np.asarray(model_input["bbox"], np.float64)
        g = SimpleNamespace(images=images, bbox=bbox, n_panels=len(images), resolution=images.shape[1])
        bp = extract_smoothed_boundary_points(g, float(params.get("spacing", 0.01)),
                                              threshold=float(params.get("threshold", 0.5)),
                                              smooth_px=int(params.get("smooth_px", 2)))
        if len(bp.xyz) < 2:
            return {"stitches": np.zeros((0, 2, 2), np.float32), "stitch_prob": np.zeros(0, np.float32)}
        pred = predict_stitches(self.model, [bp], self.decode, batch_size=1, device="cpu")[0]
        return {"stitches": pred.stitches.astype(np.float32), "stitch_prob": pred.stitch_prob.astype(np.float32)}


mlflow.models.set_model(GarmageJigsawPyfunc())
