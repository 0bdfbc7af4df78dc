"""The ``garmage-vae`` pyfunc model, as MLflow models-from-code: this file is copied into the logged model.

Geometry images ``(N, R, R, 4)`` float32 in, reconstructions of the same shape out (alpha in [0, 1], xyz in
[-1, 1], xyz = 0 outside the panel); ``params={"silhouette_only": True}`` reconstructs from alpha alone.
Its code (``models/``, ``garmage/``) ships as the model's ``code_paths``.
"""

import json
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import torch

from models.vae import GarmageVAE, VAEConfig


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


mlflow.models.set_model(GarmageVAEPyfunc())
