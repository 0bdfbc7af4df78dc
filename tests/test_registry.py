"""The MLflow model registry (tasks/registry.py): aliases, like-with-like promotion, the pyfunc models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from garmage.synthetic.toy_panels import toy_panel_images
from models.train import seed_everything
from models.vae import GarmageVAE, vae_config


def test_registry_aliases_and_pyfunc(tmp_path: Path, monkeypatch):
    pytest.importorskip("mlflow")
    import mlflow

    from tasks.registry import CANDIDATE, CHAMPION, REGISTERED_NAME, is_better, log_vae, metric_direction

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment(experiment_id=mlflow.create_experiment("vae-test", artifact_location=(tmp_path / "art").as_uri()))
    assert metric_direction("chamfer_mm") == "min" and metric_direction("val/iou") == "max"
    assert is_better(1.0, 2.0, "min") and not is_better(2.0, 2.0, "min") and not is_better(float("nan"), None, "min")
    with pytest.raises(ValueError):
        metric_direction("speed")

    seed_everything(0)
    model = GarmageVAE(vae_config("tiny", 16))
    client = mlflow.MlflowClient()
    ref = {"dataset": "abc", "split": "val"}
    v1 = log_vae(model, {"chamfer_mm": 5.0, "iou": 0.8}, reference=ref)
    assert v1.promoted and v1.champion_version == v1.version
    v2 = log_vae(model, {"chamfer_mm": 7.0, "iou": 0.9}, reference=ref)            # worse chamfer
    assert not v2.promoted
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CANDIDATE).version) == v2.version
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CHAMPION).version) == v1.version
    # better, but measured on another dataset: not like with like, champion stays
    other = log_vae(model, {"chamfer_mm": 1.0, "iou": 0.7}, reference={"dataset": "xyz", "split": "val"})
    assert not other.promoted and other.champion_version == v1.version and "another reference" in other.reason
    v3 = log_vae(model, {"chamfer_mm": 3.0, "iou": 0.7}, reference=ref)            # better chamfer
    assert v3.promoted
    tags = client.get_model_version(REGISTERED_NAME, v3.version).tags
    assert tags["reference.dataset"] == "abc" and tags["reference.resolution"] == "16"
    assert tags["selection_metric"] == "chamfer_mm" and float(tags["selection_value"]) == 3.0
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CHAMPION).version) == v3.version
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CANDIDATE).version) == v3.version

    loaded = mlflow.pyfunc.load_model(f"models:/{REGISTERED_NAME}@{CHAMPION}")
    imgs, _ = toy_panel_images(3, 16, seed=1)
    out = loaded.predict(imgs)
    assert out.shape == (3, 16, 16, 4) and out.dtype == np.float32
    ref = model.reconstruct(torch.from_numpy(imgs).permute(0, 3, 1, 2)).permute(0, 2, 3, 1).numpy()
    assert np.allclose(out, ref, atol=1e-5)
    sil = loaded.predict(imgs, params={"silhouette_only": True})
    assert sil.shape == out.shape
    assert loaded.metadata.signature is not None
