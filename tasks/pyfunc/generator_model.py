"""The ``garmage-generator`` pyfunc model, as MLflow models-from-code: this file is copied into the logged model.

A DataFrame with a ``prompt`` column and a ``seed`` column (optional ``n``, ``steps``, ``guidance``) in; one
row per generated garment out: ``prompt``, ``seed``, ``sample``, ``truncated`` and the Garmage arrays
``dims (P, 2)``, ``bbox (P, 6)``, ``images (P, R, R, 4)``, ``labels (P,)`` (unknown), ``stitches (0, 2, 2)``.
It bundles the DiT (``dit/``: weights, config, token statistics, sampling settings), the VAE decoder
(``vae/``) and the text encoder (``text_encoder/``: the MiniLM folder, loaded offline). Its code
(``models/``, ``garmage/``, ``stages/``) ships as the model's ``code_paths``.
"""

import os
from pathlib import Path
from typing import Any

import mlflow
import numpy as np


class GarmageGeneratorPyfunc(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper of :class:`stages.generate.GarmentGenerator`."""

    def load_context(self, context: Any) -> None:
        from stages.generate import GarmentGenerator, minilm_from_dir

        import json

        a = context.artifacts
        self.gen = GarmentGenerator.from_dirs(a["dit"], a["vae"])
        text = json.loads((Path(a["dit"]) / "text.json").read_text())
        if "text_encoder" in a and os.path.isdir(a["text_encoder"]):
            self.gen._encoder = minilm_from_dir(a["text_encoder"], int(text.get("max_tokens", 64)))

    def predict(self, context, model_input, params=None):  # no type hints: MLflow would read them as a schema
        import pandas as pd
        import torch

        from garmage.garment import LABELS

        df = pd.DataFrame(model_input)
        if "prompt" not in df.columns:
            raise ValueError(f"garmage-generator: the input needs a 'prompt' column (got {list(df.columns)})")
        rows = []
        for _, r in df.iterrows():
            prompt = str(r["prompt"]).strip()
            if not prompt:
                raise ValueError("garmage-generator: empty prompt")
            seed = int(r["seed"]) if "seed" in df.columns and pd.notna(r.get("seed")) else 0
            n = int(r["n"]) if "n" in df.columns and pd.notna(r.get("n")) else 1
            steps = int(r["steps"]) if "steps" in df.columns and pd.notna(r.get("steps")) else 50
            guidance = float(r["guidance"]) if "guidance" in df.columns and pd.notna(r.get("guidance")) else 2.0
            if n < 1:
                raise ValueError(f"garmage-generator: n must be >= 1, got {n}")
            with torch.no_grad():
                gs, trunc = self.gen.generate([prompt] * n, seed=seed, steps=steps, guidance=guidance)
            for k, g in enumerate(gs):
                P = len(g["images"])
                rows.append({"prompt": prompt, "seed": seed, "sample": k, "truncated": bool(trunc[k]),
                             "dims": g["dims"], "bbox": g["bbox"], "images": g["images"],
                             "labels": np.full(P, LABELS.index("unknown"), np.int64),
                             "stitches": np.zeros((0, 2, 2), np.float32)})
        return pd.DataFrame(rows)


mlflow.models.set_model(GarmageGeneratorPyfunc())
