"""``garmage-jigsaw`` in the MLflow registry: candidate on every version, champion on the round-trip AMD."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch


def test_jigsaw_registry_gate_and_pyfunc(tmp_path: Path, monkeypatch):
    pytest.importorskip("mlflow")
    import mlflow

    from models.jigsaw import GarmageJigsaw, StitchDecodeConfig, jigsaw_config
    from stages.train_jigsaw import stitch_garmage
    from tasks.jigsaw_registry import REGISTERED_NAME, SELECTION_METRIC, _example, log_jigsaw
    from tasks.registry import CANDIDATE, CHAMPION, metric_direction

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment(experiment_id=mlflow.create_experiment("jig", artifact_location=(tmp_path / "art").as_uri()))
    assert metric_direction(SELECTION_METRIC) == "min"
    torch.manual_seed(0)
    model = GarmageJigsaw(jigsaw_config("tiny"))
    dec = StitchDecodeConfig(cls_threshold=0.0, min_prob=0.0, max_length=None)
    ref = {"dataset": "abc", "split": "test", "vae": "v1"}
    client = mlflow.MlflowClient()
    v1 = log_jigsaw(model, {SELECTION_METRIC: 9.0}, decode=dec, reference=ref)
    assert v1.promoted
    v2 = log_jigsaw(model, {SELECTION_METRIC: 12.0}, decode=dec, reference=ref)       # worse AMD: candidate only
    assert not v2.promoted
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CANDIDATE).version) == v2.version
    assert str(client.get_model_version_by_alias(REGISTERED_NAME, CHAMPION).version) == v1.version
    v3 = log_jigsaw(model, {SELECTION_METRIC: 4.0}, decode=dec, reference={**ref, "vae": "v2"})  # other VAE
    assert not v3.promoted and "another reference" in v3.reason
    v4 = log_jigsaw(model, {SELECTION_METRIC: 7.5}, decode=dec, reference=ref)
    assert v4.promoted and str(client.get_model_version_by_alias(REGISTERED_NAME, CHAMPION).version) == v4.version

    loaded = mlflow.pyfunc.load_model(f"models:/{REGISTERED_NAME}@{CHAMPION}")
    x = _example()
    out = loaded.predict(x)
    st, prob, n = stitch_garmage(model, x["images"], x["bbox"], dec, threshold=0.5)
    assert n > 2 and out["stitches"].shape == st.shape and out["stitches"].shape[1:] == (2, 2)
    np.testing.assert_allclose(out["stitches"], st, atol=1e-6)
    np.testing.assert_allclose(out["stitch_prob"], prob, atol=1e-5)
    # another resolution and panel count passes the signature
    big = {"images": np.repeat(np.kron(x["images"], np.ones((1, 2, 2, 1), np.float32)), 2, axis=0)[:3],
           "bbox": np.concatenate([x["bbox"], x["bbox"][:1] + [0, 0, 0.1, 0, 0, 0]])}
    out = loaded.predict(big, params={"spacing": 0.02})
    assert out["stitches"].shape[1:] == (2, 2) and (out["stitches"] < 3).all()
    with pytest.raises(Exception):
        loaded.predict({"images": x["images"][..., :3], "bbox": x["bbox"]})


def test_stitch_garmage_bounds_the_points_of_a_huge_garment():
    """A generated garment whose 3D box is 200x too large would give the Jigsaw ~n² memory: its boundary is
    re-extracted at a coarser spacing so that it stays within max_points."""
    from models.jigsaw import GarmageJigsaw, StitchDecodeConfig, jigsaw_config
    from stages.train_jigsaw import stitch_garmage
    from tasks.jigsaw_registry import _example

    torch.manual_seed(0)
    model = GarmageJigsaw(jigsaw_config("tiny"))
    dec = StitchDecodeConfig(cls_threshold=0.0, min_prob=0.0, max_length=None)
    x = _example()
    _, _, n0 = stitch_garmage(model, x["images"], x["bbox"], dec, threshold=0.5)
    bbox = x["bbox"].copy()
    bbox[:, 3:] *= 200.0
    st, _, n = stitch_garmage(model, x["images"], bbox, dec, threshold=0.5, max_points=max(20, n0 // 2))
    assert n0 // 4 <= n <= max(20, n0 // 2) and st.shape[1:] == (2, 2)
