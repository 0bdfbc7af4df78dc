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

#: most garments one predict call returns (its rows' ``n`` summed): the output holds every garment's arrays
MAX_GARMENTS = 256


class GarmageGeneratorPyfunc(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper of :class:`stages.generate.GarmentGenerator`."""

    def load_context(self, context: Any) -> None:
        from garmage.cache_dirs import use_cache_dirs

        use_cache_dirs()                     # numba / torch inductor caches: not the package, not TMPDIR
        import json

        from stages.generate import GarmentGenerator, minilm_from_dir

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

        from stages.generate import batches, row_options

        who = "garmage-generator"
        todo = []                            # every row checked before anything is sampled
        for i, (_, r) in enumerate(df.iterrows()):
            sketch, points = given(r, "sketch"), given(r, "points")
            prompt = given(r, "prompt")
            if prompt is not None and not isinstance(prompt, str):
                raise ValueError(f"{who}: column 'prompt', row {i}: expected text, got {type(prompt).__name__}")
            prompt = None if prompt is None else prompt.strip()
            if prompt == "" or (prompt is None and sketch is None and points is None):
                raise ValueError(f"{who}: row {i}: a row needs a non-empty prompt, a sketch or points")
            for name, v in (("sketch", sketch), ("points", points)):
                if v is not None and not isinstance(v, (str, os.PathLike, np.ndarray, list, tuple)):
                    raise ValueError(f"{who}: column {name!r}, row {i}: expected a file path or an array, "
                                     f"got {type(v).__name__}")
            if isinstance(points, (list, tuple)):
                try:
                    points = np.asarray(points, np.float64)
                except (TypeError, ValueError):
                    raise ValueError(f"{who}: column 'points', row {i}: not a (P, 3) array of numbers") from None
            todo.append((i, prompt, sketch, points, row_options(r, df.columns, who, i)))
        total = sum(o["n"] for *_, o in todo)
        if total > MAX_GARMENTS:
            raise ValueError(f"{who}: {total} garments asked (the rows' n summed), at most {MAX_GARMENTS} per call")
        rows = []
        for i, prompt, sketch, points, o in todo:
            try:
                cond = None if sketch is None and points is None else self.gen.condition(prompt, sketch, points)
            except (ValueError, OSError) as e:
                raise ValueError(f"{who}: row {i}: {e}") from None
            for k0, count, bseed in batches(o["n"], o["seed"]):      # sampled in bounded batches
                with torch.no_grad():
                    if cond is None:
                        gs, trunc = self.gen.generate([prompt] * count, seed=bseed, steps=o["steps"],
                                                      guidance=o["guidance"])
                    else:
                        gs, t1 = self.gen.generate_from(count, cond=cond, seed=bseed, steps=o["steps"],
                                                        guidance=o["guidance"])
                        trunc = [t1] * len(gs)
                for j, g in enumerate(gs):
                    P = len(g["images"])
                    rows.append({"prompt": prompt or "", "seed": o["seed"], "sample": k0 + j,
                                 "truncated": bool(trunc[j]), "dims": g["dims"], "bbox": g["bbox"],
                                 "images": g["images"], "labels": np.full(P, LABELS.index("unknown"), np.int64),
                                 "stitches": np.zeros((0, 2, 2), np.float32)})
        return pd.DataFrame(rows)


mlflow.models.set_model(GarmageGeneratorPyfunc())
