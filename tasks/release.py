"""The shipped weights (``release/``) in the MLflow Model Registry: ``garmagenet`` with the alias ``release``.

:func:`register_release` logs the release's DiT, VAE and GarmageJigsaw folders as the ``garmagenet`` pyfunc
(:func:`tasks.registry.log_garmagenet`, prompt -> garment files) in a run named ``release``, tagged with the
release manifest's SHA-256, code commit and profile, and points the alias ``release`` at that version, so a
consumer loads ``models:/garmagenet@release`` without training. A marker in the state folder
(``release-registered.json``: manifest SHA-256 and tracking URI) makes it happen once per release and store;
``champion`` is untouched unless the release's own metric wins on the same reference (:func:`promote`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from stages.common import sha256_file
from stages.release import MANIFEST, read_release_manifest
from tasks.env import state_dir

ALIAS = "release"


def _marker() -> Path:
    return state_dir() / "release-registered.json"


def register_release(release: str | os.PathLike, *, force: bool = False) -> dict[str, Any] | None:
    """Register ``release`` (checked against its manifest first) as ``garmagenet@release``; None when this
    release is already registered in this tracking store (unless ``force``)."""
    from tasks.tracking import _mlflow, tracking_uri

    root = Path(release)
    if not (root / MANIFEST).is_file():
        raise FileNotFoundError(f"{root / MANIFEST}: missing (not a release folder)")
    digest = sha256_file(root / MANIFEST)
    uri = tracking_uri()
    mark = _marker()
    if not force and mark.is_file():             # registered already: no need to hash the files again
        try:
            seen = json.loads(mark.read_text())
        except (OSError, json.JSONDecodeError):
            seen = {}
        if seen.get("manifest_sha256") == digest and seen.get("tracking_uri") == uri:
            return None
    man = read_release_manifest(root)            # every file against its SHA-256 before it is logged
    mlflow = _mlflow(None)
    from tasks.registry import GARMAGENET_METRIC, GARMAGENET_NAME, log_garmagenet

    gen = (man.get("metrics", {}).get("garment", {}) or {}).get("generated", {}) or {}
    value = float(gen.get("chamfer_mm", float("nan")))
    ref = {"dataset": man.get("dataset_fingerprint", "unknown"), "release": digest[:16]}
    tags = {"release_manifest_sha256": digest, "release_profile": str(man.get("profile", "")),
            "release_code_commit": str(man.get("code_commit", ""))}
    with mlflow.start_run(run_name="release", tags={"stage": "release", **tags}):
        v = log_garmagenet(root / "dit", root / "vae", root / "jigsaw", {GARMAGENET_METRIC: value},
                           reference=ref, tags=tags)
    mlflow.MlflowClient().set_registered_model_alias(GARMAGENET_NAME, ALIAS, v.version)
    from garmage.io.atomic import atomic_write_json

    mark.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(mark, {"manifest_sha256": digest, "tracking_uri": uri, "version": v.version})
    return {"name": GARMAGENET_NAME, "version": v.version, "alias": ALIAS, "model_uri": f"models:/{GARMAGENET_NAME}@{ALIAS}",
            "run_id": v.run_id}
