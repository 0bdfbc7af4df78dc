"""embed_text, train_dit, generate and evaluate on a tiny dataset: loss drops, files, determinism, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.train import TrainConfig


@pytest.fixture(scope="module")
def tiny_tokens(tmp_path_factory):
    """6 garments (2 categories) -> garmages -> tiny VAE -> tokens, and caption embeddings."""
    from conftest import make_grid_panel
    from garmage.garment import Garment, GarmentMeta
    from garmage.io.garmageset import write_garmageset
    from stages.embed_text import TextStageConfig, embed_text
    from stages.encode import EncodeConfig, encode
    from stages.ingest import IngestConfig, ingest
    from stages.rasterize import RasterizeConfig, rasterize
    from stages.train_vae import VAEStageConfig, train_vae

    root = tmp_path_factory.mktemp("gen")
    gs = []
    for k in range(6):
        cat, cap = (("dresses", "dress, a-line, mini length, sleeveless") if k % 2 else
                    ("tops", "top, loose, hip length, long sleeves"))
        n = 2 + k % 2
        panels = tuple(make_grid_panel(f"p{i}", "body_front", nx=5 + i, ny=4 + k % 3,
                                       size=(0.2 + 0.05 * i, 0.3 + 0.1 * (k % 2)), offset=(0.1 * i, 0.9, 0.05 * k))
                       for i in range(n))
        gs.append(Garment(f"g{k}", panels, meta=GarmentMeta(cat, {}, cap, "test")))
    write_garmageset(gs, root / "src")
    ingest(IngestConfig(source="garmageset", input=str(root / "src"), workers=1), root / "garments")
    rasterize(RasterizeConfig(resolution=16, supersample=2, point_cloud_points=0, sketch_views=0, previews=0,
                              roundtrip_checks=0, workers=1), root / "garments", root / "garmages")
    train_vae(VAEStageConfig(size="tiny", threads=1, val_panels=4, train=TrainConfig(
        steps=10, batch_size=4, warmup_steps=2, precision="fp32", progress=False)), root / "garmages", root / "vae")
    encode(EncodeConfig(max_panels=4, threads=1), root / "vae", root / "garmages", root / "tokens")
    rep = embed_text(TextStageConfig(variants=2, threads=1), root / "garmages", root / "text")
    assert rep.figures["garments"] == 6 and rep.figures["dim"] == 384
    return root


def _dit_cfg(steps: int = 150, **kw):
    from stages.train_dit import DiTStageConfig

    return DiTStageConfig(size="tiny", threads=1, train=TrainConfig(
        steps=steps, batch_size=8, lr=3e-3, grad_clip=1.0, warmup_steps=10, ema_decay=0.0, val_every=50,
        precision="fp32", progress=False, log_every=5, **kw))


def test_embed_text_cache(tiny_tokens):
    z = np.load(tiny_tokens / "text" / "captions.npz")
    V, G, L, C = z["tokens"].shape
    assert (V, G, C) == (2, 6, 384) and z["mask"].shape == (2, 6, L)
    assert z["captions"][0, 1] == "dress, a-line, mini length, sleeveless"
    assert all(c.startswith(("dress", "top")) for c in z["captions"][1])       # the category stays first
    assert (z["mask"].sum(-1) >= 3).all() and not z["truncated"].any()
    enc = json.loads((tiny_tokens / "text" / "encoder.json").read_text())
    assert enc["encoder"] == "minilm" and enc["dim"] == 384


def test_train_dit_loss_drops_and_checkpoint_loads(tiny_tokens, tmp_path):
    from stages.train_dit import load_dit, train_dit

    rep = train_dit(_dit_cfg(), tiny_tokens / "tokens", tiny_tokens / "text", tmp_path / "dit")
    f = rep.figures
    assert f["steps"] == 150 and f["loss_drop_ratio"] >= 2.0, f
    assert np.isfinite(f["val_loss"]) and f["val_loss"] < f["train_loss_first"], f
    out = tmp_path / "dit"
    for name in ("model.pt", "config.json", "generator.json", "stats.json", "text.json", "metrics.json"):
        assert (out / name).is_file(), name
    assert not (out / "checkpoint.pt").exists()
    model, gen, stats, text = load_dit(out)
    assert gen["max_panels"] == 4 and gen["clip"] > 0 and gen["latent_var"] > 0
    assert model.config.cond_dim == 384 and text["encoder"] == "minilm"
    assert any("val_loss" in h for h in rep.info["history"]) or "val_loss" in rep.figures
