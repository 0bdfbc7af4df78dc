"""The train_vae and encode stages on a tiny Garmage dataset: loss drops, metrics, tokens, registry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stages.encode import EncodeConfig
from stages.ingest import IngestConfig
from stages.rasterize import RasterizeConfig
from stages.train_vae import VAEStageConfig
from garmage.io.garmageset import write_garmageset


@pytest.fixture(scope="module")
def tiny_garmages(tmp_path_factory):
    from conftest import make_grid_panel
    from garmage.garment import Garment, GarmentMeta
    from stages.ingest import ingest
    from stages.rasterize import rasterize

    root = tmp_path_factory.mktemp("vae")
    gs = []
    for k in range(6):
        panels = tuple(make_grid_panel(f"p{i}", "body_front", nx=5 + i, ny=4 + k % 3, size=(0.2 + 0.05 * i, 0.3 + 0.04 * k),
                                       offset=(0.1 * i, 0.9, 0.05 * k)) for i in range(3))
        gs.append(Garment(f"g{k}", panels, meta=GarmentMeta("tops", {}, "tops, test", "test")))
    write_garmageset(gs, root / "src")
    ingest(IngestConfig(source="garmageset", input=str(root / "src"), workers=1), root / "garments")
    rasterize(RasterizeConfig(resolution=32, supersample=2, point_cloud_points=0, sketch_views=0, previews=0,
                              roundtrip_checks=0, workers=1), root / "garments", root / "garmages")
    return root


def test_train_vae_loss_drops_and_metrics_written(tiny_garmages):
    from stages.train_vae import encode, load_vae, train_vae

    root = tiny_garmages
    from models.train import TrainConfig

    cfg = VAEStageConfig(size="tiny", threads=1, train=TrainConfig(steps=120, batch_size=8, warmup_steps=10,
                                                                   precision="fp32", progress=False))
    rep = train_vae(cfg, root / "garmages", root / "vae")
    f = rep.figures
    assert f["steps"] == 120 and f["loss_drop_ratio"] >= 2.0, f
    for k in ("val_iou", "val_rmse_mm", "val_chamfer_mm", "val_sil_iou", "val_sil_chamfer_mm"):
        assert np.isfinite(f[k])
    assert 0.0 <= f["val_iou"] <= 1.0
    m = json.loads((root / "vae" / "metrics.json").read_text())
    assert m["iou"] == pytest.approx(f["val_iou"])
    assert (root / "vae" / "model.pt").is_file() and not (root / "vae" / "checkpoint.pt").exists()
    assert (root / "vae" / "previews" / "recon_silhouette.png").is_file()
    model = load_vae(root / "vae")
    assert model.config.resolution == 32

    rep = encode(EncodeConfig(max_panels=8, threads=1), root / "vae", root / "garmages", root / "tokens")
    z = np.load(root / "tokens" / "tokens.npz")
    assert z["tokens"].shape == (6, 8, 72) and z["mask"].shape == (6, 8)
    assert z["mask"].sum() == 18 and (z["tokens"][~z["mask"]] == 0).all()
    stats = json.loads((root / "tokens" / "stats.json").read_text())
    assert len(stats["mean"]) == 72 and stats["layout"]["latent"] == [8, 72]
    train = z["split"] == "train"
    rows = z["tokens"][train][z["mask"][train]]
    assert np.abs(rows.mean(0)).max() < 1e-4  # normalised on the train split
    raw = z["raw"][z["mask"]]
    assert np.allclose(raw[:, 0:2] > 0, True)  # D = (h, w) in metres, positive

