"""The ``garmage-generator`` pyfunc model, as MLflow models-from-code: this file is copied into the logged model.

A DataFrame with a ``prompt`` column and a ``seed`` column (optional ``n``, ``steps``, ``guidance``) in; a
multi-condition DiT also takes ``sketch`` (an image file path, or an image array (H, W) / (H, W, 3|4), dark
lines on white, any size) and ``points`` (a .ply/.obj/.xyz/.pcd path, or a (P, 3) array in metres, avatar
frame); any of prompt / sketch / points may be missing or None in a row (at least one given). One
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
        if not {"prompt", "sketch", "points"} & set(df.columns):
            raise ValueError(f"garmage-generator: the input needs a 'prompt', 'sketch' or 'points' column "
                             f"(got {list(df.columns)})")

        def given(r, k):
            v = r.get(k) if k in df.columns else None
            if v is None or (np.ndim(v) == 0 and not isinstance(v, str) and pd.isna(v)):
                return None
            return v

        rows = []
        for _, r in df.iterrows():
            sketch, points = given(r, "sketch"), given(r, "points")
            prompt = given(r, "prompt")
            prompt = None if prompt is None else str(prompt).strip()
            if prompt == "" or (prompt is None and sketch is None and points is None):
                raise ValueError("garmage-generator: a row needs a non-empty prompt, a sketch or points")
            seed = int(r["seed"]) if "seed" in df.columns and pd.notna(r.get("seed")) else 0
            n = int(r["n"]) if "n" in df.columns and pd.notna(r.get("n")) else 1
            steps = int(r["steps"]) if "steps" in df.columns and pd.notna(r.get("steps")) else 50
            guidance = float(r["guidance"]) if "guidance" in df.columns and pd.notna(r.get("guidance")) else 2.0
            if n < 1:
                raise ValueError(f"garmage-generator: n must be >= 1, got {n}")
            with torch.no_grad():
                if sketch is None and points is None:
                    gs, trunc = self.gen.generate([prompt] * n, seed=seed, steps=steps, guidance=guidance)
                else:
                    if isinstance(points, (list, tuple)):
                        points = np.asarray(points, np.float64)
                    gs, t1 = self.gen.generate_from(n, prompt=prompt, sketch=sketch, points=points, seed=seed,
                                                    steps=steps, guidance=guidance)
                    trunc = [t1] * len(gs)
            for k, g in enumerate(gs):
                P = len(g["images"])
                rows.append({"prompt": prompt or "", "seed": seed, "sample": k, "truncated": bool(trunc[k]),
                             "dims": g["dims"], "bbox": g["bbox"], "images": g["images"],
                             "labels": np.full(P, LABELS.index("unknown"), np.int64),
                             "stitches": np.zeros((0, 2, 2), np.float32)})
        return pd.DataFrame(rows)


mlflow.models.set_model(GarmageGeneratorPyfunc())
