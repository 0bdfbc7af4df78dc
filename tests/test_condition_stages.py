"""train_sketch, train_points, the multi-condition train_dit and sketch / point-cloud generation (API, CLI)
on a tiny dataset with sketches and point clouds."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from garmage_cases import tiny_jigsaw

from models.train import TrainConfig


def _loop(steps: int, bs: int = 4) -> TrainConfig:
    return TrainConfig(steps=steps, batch_size=bs, lr=3e-3, warmup_steps=2, precision="fp32", progress=False,
                       log_every=1)


@pytest.fixture(scope="module")
def tiny_multi(tmp_path_factory):
    """6 garments with 2 sketch views and 256-point clouds -> VAE, tokens, text, both encoders, a multi DiT."""
    import shutil

    from conftest import make_grid_panel
    from garmage.garment import Garment, GarmentMeta
    from garmage.io.garmageset import write_garmageset
    from stages.embed_text import TextStageConfig, embed_text
    from stages.encode import EncodeConfig, encode
    from stages.ingest import IngestConfig, ingest
    from stages.rasterize import RasterizeConfig, rasterize
    from stages.train_dit import DiTStageConfig, train_dit
    from stages.train_encoders import PointStageConfig, SketchStageConfig, train_points, train_sketch
    from stages.train_vae import VAEStageConfig, train_vae

    root = tmp_path_factory.mktemp("cond")
    gs = []
    for k in range(6):
        cat, cap, lab = (("dresses", "dress, a-line, mini length", "skirt_pant_front") if k % 2 else
                         ("tops", "top, loose, long sleeves", "body_front"))
        panels = tuple(make_grid_panel(f"p{i}", lab if i == 0 else "sleeve", nx=5 + i, ny=4 + k % 3,
                                       size=(0.2 + 0.05 * i, 0.3 + 0.1 * (k % 2)), offset=(0.25 * i, 0.9, 0.05 * k))
                       for i in range(2 + k % 2))
        gs.append(Garment(f"g{k}", panels, meta=GarmentMeta(cat, {}, cap, "test")))
    write_garmageset(gs, root / "src")
    ingest(IngestConfig(source="garmageset", input=str(root / "src"), workers=1), root / "garments")
    rasterize(RasterizeConfig(resolution=16, supersample=2, point_cloud_points=256, point_cloud_views=4,
                              sketch_views=2, sketch_size=64, previews=0, roundtrip_checks=0, workers=1),
              root / "garments", root / "garmages")
    train_vae(VAEStageConfig(size="tiny", threads=1, val_panels=4, train=TrainConfig(
        steps=5, batch_size=4, warmup_steps=1, precision="fp32", progress=False)), root / "garmages", root / "vae")
    encode(EncodeConfig(max_panels=4, threads=1), root / "vae", root / "garmages", root / "tokens")
    embed_text(TextStageConfig(variants=2, threads=1), root / "garmages", root / "text")
    sk = train_sketch(SketchStageConfig(size=32, widths=(8, 16), dim=16, grid=8, threads=1, train=_loop(30)),
                      root / "garmages", root / "sketch", warn=lambda m: None)
    pt = train_points(PointStageConfig(n_points=128, variants=2, sa1_centres=32, sa1_k=8, sa2_centres=8, sa2_k=8,
                                       dim=16, threads=1, train=_loop(30)), root / "garmages", root / "points",
                      warn=lambda m: None)
    dit = train_dit(DiTStageConfig(size="tiny", threads=1, conditions=("text", "sketch", "points"), text_drop=0.2,
                                   train=_loop(40, 8)), root / "tokens", root / "text", root / "ckpt" / "dit",
                    sketch_dir=root / "sketch", points_dir=root / "points", warn=lambda m: None)
    shutil.copytree(root / "vae", root / "ckpt" / "vae")
    tiny_jigsaw(root / "ckpt" / "jigsaw")                         # generate stitches its garments
    return root, sk, pt, dit


def test_encoder_stages_losses_drop_and_cache(tiny_multi):
    from stages.train_encoders import load_embeddings

    root, sk, pt, _ = tiny_multi
    for rep in (sk, pt):
        f = rep.figures
        assert f["steps"] == 30 and f["train_loss_last"] < 0.8 * f["train_loss_first"], f
    e = load_embeddings(root / "sketch")
    assert e["tokens"].shape == (2, 6, 16, 16) and e["tokens"].dtype == np.float16 and e["mask"].all()
    p = load_embeddings(root / "points")
    assert p["tokens"].shape == (2, 6, 8, 16)
    assert not np.allclose(p["tokens"][0], p["tokens"][1])                    # density variants differ
    m = json.loads((root / "points" / "metrics.json").read_text())
    assert 0 <= m["test_miou"] <= 1 and "per_label_iou" in m
    assert json.loads((root / "sketch" / "encoder.json").read_text())["encoder"] == "trained"


def test_multi_dit_folder_and_any_subset(tiny_multi, tmp_path):
    import trimesh

    from stages.generate import GarmentGenerator

    root, _, _, dit = tiny_multi
    d = root / "ckpt" / "dit"
    conds = json.loads((d / "conditions.json").read_text())
    assert conds["conditions"] == ["text", "sketch", "points"]
    assert conds["condition_drop"] == {"text": 0.2, "sketch": 0.5, "points": 0.5}    # text_drop: its own
    assert [s[0] for s in conds["segments"]] == ["text", "sketch", "points"] and conds["segments"][1][1:] == [16, 16]
    for f in ("sketch/model.pt", "sketch/encoder.json", "points/model.pt", "points/encoder.json"):
        assert (d / "encoders" / f).is_file(), f
    assert dit.figures["steps"] == 40 and np.isfinite(dit.figures["val_loss"])
    gen = GarmentGenerator.from_dirs(d, root / "ckpt" / "vae")
    png = tmp_path / "hand.png"
    img = np.full((300, 420), 255, np.uint8)
    cv2.rectangle(img, (100, 40), (300, 260), 0, 6)
    cv2.line(img, (200, 40), (200, 260), 0, 6)
    cv2.imwrite(str(png), img)
    ply = tmp_path / "scan.ply"
    trimesh.PointCloud(np.random.default_rng(0).uniform([-0.3, 0.8, -0.1], [0.3, 1.4, 0.1], (900, 3))).export(ply)
    outs = {}
    for kw in ({}, {"prompt": "dress, mini length"}, {"sketch": png}, {"points": ply}, {"sketch": png, "points": ply},
               {"prompt": "top", "sketch": img, "points": np.asarray(trimesh.load(ply).vertices)}):
        gs, trunc = gen.generate_from(2, seed=0, steps=3, **kw)
        assert len(gs) == 2 and not trunc and all(len(g["images"]) >= 1 for g in gs)
        outs[tuple(kw)] = gs[0]["tokens"]
    assert np.abs(outs[("sketch",)] - outs[()]).max() > 1e-4                   # the condition reaches the DiT
    # the text-only callers still work on a multi-condition DiT (evaluate, the generate stage, the pyfunc)
    emb = gen.encode(["dress"])
    assert emb.tokens.shape[1] == sum(s[1] for s in conds["segments"])
    with pytest.raises(ValueError, match="no dark lines"):
        gen.generate_from(1, sketch=np.full((40, 40), 255, np.uint8))


def test_generate_cli_sketch_and_points(tiny_multi, tmp_path, capsys):
    import open3d as o3d

    from cli.main import main

    root, _, _, _ = tiny_multi
    png = tmp_path / "s.png"
    img = np.full((640, 480, 3), 255, np.uint8)
    cv2.ellipse(img, (240, 320), (150, 250), 0, 0, 360, (0, 0, 0), 9)
    cv2.imwrite(str(png), img)
    ply = tmp_path / "p.ply"
    P = np.random.default_rng(2).uniform([-0.2, 0.7, -0.1], [0.2, 1.3, 0.1], (500, 3))
    o3d.io.write_point_cloud(str(ply), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)))
    base = ["generate", "--n", "1", "--steps", "3", "--model", str(root / "ckpt")]
    assert main([*base, "--sketch", str(png), "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--points", str(ply), "--prompt", "dress", "--out", str(tmp_path / "b")]) == 0
    idx = json.loads((tmp_path / "b" / "index.json").read_text())
    assert idx["garments"][0]["points"] == str(ply) and idx["garments"][0]["prompt"] == "dress"
    ia = json.loads((tmp_path / "a" / "index.json").read_text())["garments"][0]
    assert ia["sketch"] == str(png) and ia["prompt"] == "" and all((tmp_path / "a" / f).is_file() for f in ia["files"])
    capsys.readouterr()
    (tmp_path / "mm.xyz").write_text("\n".join(f"{x} {y} {z}" for x, y, z in P * 1000))
    for bad, msg in (([], "give --prompt"), (["--points", str(tmp_path / "mm.xyz")], "millimetres"),
                     (["--sketch", str(tmp_path / "none.png")], "no such sketch")):
        assert main([*base, *bad, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and "\n" not in err, err


def test_pyfunc_rows_with_sketch_array_and_points_path(tiny_multi, tmp_path):
    import importlib.util

    import pandas as pd
    import trimesh

    from stages.generate import GarmentGenerator

    from pathlib import Path

    root, _, _, _ = tiny_multi
    spec = importlib.util.spec_from_file_location(
        "generator_model", Path(__file__).resolve().parents[1] / "tasks" / "pyfunc" / "generator_model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    py = mod.GarmageGeneratorPyfunc()
    py.gen = GarmentGenerator.from_dirs(root / "ckpt" / "dit", root / "ckpt" / "vae")
    img = np.full((90, 70, 3), 255, np.uint8)
    cv2.rectangle(img, (10, 10), (60, 80), (0, 0, 0), 2)
    ply = tmp_path / "c.ply"
    trimesh.PointCloud(np.random.default_rng(0).uniform([-0.3, 0.8, -0.1], [0.3, 1.4, 0.1], (300, 3))).export(ply)
    df = pd.DataFrame({"prompt": [None, "dress"], "sketch": pd.Series([img, None], dtype=object),
                       "points": [None, str(ply)], "seed": [0, 1], "steps": [2, 2]})
    out = py.predict(None, df)
    assert len(out) == 2 and list(out["prompt"]) == ["", "dress"]
    assert all(r.ndim == 4 and r.shape[-1] == 4 for r in out["images"])
    with pytest.raises(ValueError, match="non-empty prompt, a sketch or points"):
        py.predict(None, pd.DataFrame({"prompt": [None], "sketch": [None]}))


def test_evaluate_reports_condition_fidelity(tiny_multi, tmp_path):
    from stages.evaluate import EvaluateConfig, evaluate

    root, _, _, _ = tiny_multi
    rep = evaluate(EvaluateConfig(points=64, nn_points=16, repeats=1, steps=2, cond_samples=1, threads=1,
                                  condition_garments=1), root / "ckpt" / "dit", root / "ckpt" / "vae",
                   root / "garmages", tmp_path / "ev")
    c = rep.info["report"]["conditions"]
    flat = json.loads((tmp_path / "ev" / "generation.json").read_text())
    for name in ("sketch", "points"):
        assert c[name]["garments"] == 1.0
        for k in ("chamfer_mm_generated", "chamfer_mm_unconditional", "chamfer_mm_retrieval", "mmd", "cov", "jsd"):
            assert np.isfinite(c[name][k]) and flat[f"cond_{name}_{k}"] == c[name][k], (name, k)
        assert 0 < c[name]["chamfer_mm_generated"] < 5000
