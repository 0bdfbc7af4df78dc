"""The ``garmagenet`` pyfunc model, as MLflow models-from-code: prompt in, simulation-ready garment files out.

Input: a DataFrame with a ``prompt`` column; optional ``seed`` (default 0), ``n`` (garments per prompt,
default 1), ``steps`` (DDIM, default 50) and ``guidance`` (default 2). Output: one row per garment with
``prompt``, ``seed``, ``sample``, ``id``, ``panels``, ``stitches`` (point stitches of the mesh), ``error``
(``""`` when post-processing succeeded) and the files as **bytes, base64-encoded ASCII strings** (a
DataFrame cell that survives every MLflow serving path): ``garment_obj``, ``garment_json`` (the OBJ's
sidecar), ``garment_glb``, ``pattern_json`` (GarmentCode-style specification), ``garmage_npz`` (the
Garmage with the predicted stitches) and ``preview_png``. ``base64.b64decode(row["garment_obj"])`` gives
the file's bytes; a file that was not written (failed post-processing) is ``""``.
``params={"particle_distance": 0.01, "preview": True}`` change the mesh resolution and skip the preview.

It bundles the champion generator's DiT (``dit/``), the VAE (``vae/``), the GarmageJigsaw (``jigsaw/``) and
the text encoder (``text_encoder/``, loaded offline); its code (``models/``, ``garmage/``, ``stages/``)
ships as the model's ``code_paths``. The same row gives the same bytes.
"""

import base64
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import mlflow

#: most garments one predict call returns (its rows' ``n`` summed; each row's files are base64 in memory)
MAX_GARMENTS = 64
#: output column -> file name inside a garment folder
FILE_COLUMNS = {"garment_obj": "garment.obj", "garment_json": "garment.json", "garment_glb": "garment.glb",
                "pattern_json": "pattern.json", "garmage_npz": "garmage.npz", "preview_png": "preview.png"}


class GarmageNetPyfunc(mlflow.pyfunc.PythonModel):
    """pyfunc of the whole system: :class:`stages.generate.GarmentGenerator` + :class:`stages.generate.Stitcher`
    + :func:`garmage.export.export_garmage`."""

    def load_context(self, context: Any) -> None:
        from garmage.cache_dirs import use_cache_dirs

        use_cache_dirs()                     # numba / torch inductor caches: not the package, not TMPDIR
        from stages.generate import GarmentGenerator, Stitcher, minilm_from_dir

        a = context.artifacts
        self.gen = GarmentGenerator.from_dirs(a["dit"], a["vae"])
        self.stitcher = Stitcher.from_dir(a["jigsaw"])
        text = json.loads((Path(a["dit"]) / "text.json").read_text())
        if "text_encoder" in a and os.path.isdir(a["text_encoder"]):
            self.gen._encoder = minilm_from_dir(a["text_encoder"], int(text.get("max_tokens", 64)))

    def predict(self, context, model_input, params=None):  # no type hints: MLflow would read them as a schema
        import pandas as pd
        import torch

        from garmage.export import ExportConfig
        from stages.generate import write_outputs

        params = params or {}
        df = pd.DataFrame(model_input)
        if "prompt" not in df.columns:
            raise ValueError(f"garmagenet: the input needs a 'prompt' column (got {list(df.columns)})")
        export = ExportConfig(particle_distance=float(params.get("particle_distance", 0.01)), alpha="soft")
        formats = ("obj", "glb", "json", "npz") + (("png",) if params.get("preview", True) else ())

        from stages.generate import row_options

        todo = []                            # every row checked before anything is sampled
        for i, (_, r) in enumerate(df.iterrows()):
            prompt = r["prompt"]
            if not isinstance(prompt, str) or not prompt.strip():
                raise ValueError(f"garmagenet: column 'prompt', row {i}: expected a non-empty prompt, got {prompt!r:.40}")
            todo.append((prompt.strip(), row_options(r, df.columns, "garmagenet", i)))
        total = sum(o["n"] for _, o in todo)
        if total > MAX_GARMENTS:
            raise ValueError(f"garmagenet: {total} garments asked (the rows' n summed), at most {MAX_GARMENTS} per call")
        rows = []
        for prompt, o in todo:
            seed = o["seed"]
            with tempfile.TemporaryDirectory(prefix="garmagenet-") as tmp, torch.no_grad():
                items = write_outputs(Path(tmp), self.gen, [prompt], o["n"], [seed], o["steps"], o["guidance"],
                                      stitcher=self.stitcher, export=export, formats=formats)
                for it in items:
                    d = Path(tmp) / it["id"]
                    row = {"prompt": prompt, "seed": seed, "sample": it["sample"], "id": it["id"],
                           "panels": it["panels"], "stitches": int(it.get("garment_stitches", 0)),
                           "error": it["error"]}
                    for c, name in FILE_COLUMNS.items():
                        f = d / name
                        row[c] = base64.b64encode(f.read_bytes()).decode("ascii") if f.is_file() else ""
                    rows.append(row)
        return pd.DataFrame(rows)


mlflow.models.set_model(GarmageNetPyfunc())
