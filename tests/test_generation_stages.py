"""embed_text, train_dit, generate and evaluate on a tiny dataset: loss drops, files, determinism, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from garmage_cases import tiny_jigsaw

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


@pytest.fixture(scope="module")
def tiny_dit(tiny_tokens):
    """A tiny DiT trained for 150 steps: ``root/ckpt/{dit,vae,jigsaw}`` (the Jigsaw untrained)."""
    import shutil

    from stages.train_dit import train_dit

    root = tiny_tokens
    rep = train_dit(_dit_cfg(), root / "tokens", root / "text", root / "ckpt" / "dit")
    shutil.copytree(root / "vae", root / "ckpt" / "vae")
    tiny_jigsaw(root / "ckpt" / "jigsaw")
    return root, rep


def test_train_dit_loss_drops_and_checkpoint_loads(tiny_dit):
    from stages.train_dit import load_dit

    root, rep = tiny_dit
    f = rep.figures
    assert f["steps"] == 150 and f["loss_drop_ratio"] >= 2.0, f
    assert np.isfinite(f["val_loss"]) and f["val_loss"] < f["train_loss_first"], f
    out = root / "ckpt" / "dit"
    for name in ("model.pt", "config.json", "generator.json", "stats.json", "text.json", "metrics.json"):
        assert (out / name).is_file(), name
    assert not (out / "checkpoint.pt").exists()
    model, gen, stats, text = load_dit(out)
    assert gen["max_panels"] == 4 and gen["clip"] > 0 and gen["latent_var"] > 0
    assert model.config.cond_dim == 384 and text["encoder"] == "minilm"


def test_generate_stage_writes_garment_files_index_and_previews(tiny_dit, tmp_path):
    import open3d as o3d
    import trimesh

    from garmage.garment import LABELS
    from garmage.garmage_image import load_garmage
    from garmage.io import load_garment
    from garmage.io.glb_writer import read_glb_with_extras
    from stages.generate import GenerateConfig, Stitcher, generate
    from stages.ingest import IngestConfig, ingest

    root, _ = tiny_dit
    cfg = GenerateConfig(prompts=("dress, a-line, mini length", "top, loose, long sleeves"), samples=1, steps=5,
                         threads=1, particle_distance=0.02)
    rep = generate(cfg, root / "ckpt" / "dit", root / "ckpt" / "vae", root / "ckpt" / "jigsaw", tmp_path / "gen")
    idx = json.loads((tmp_path / "gen" / "index.json").read_text())
    assert rep.figures["garments"] == 2 and len(idx["garments"]) == 2 and idx["jigsaw"].endswith("jigsaw")
    assert rep.figures["postprocess_failures"] == len(rep.failures) == sum(bool(it["error"]) for it in idx["garments"])
    it = next(x for x in idx["garments"] if not x["error"])
    assert idx["garments"][0]["prompt"] == "dress, a-line, mini length" and idx["garments"][1]["seed"] == 1
    d = tmp_path / "gen" / it["id"]
    names = {"garment.obj", "garment.json", "garment.glb", "pattern.json", "garmage.npz", "tokens.npz", "preview.png"}
    assert {f.split("/")[-1] for f in it["files"]} == names and all((tmp_path / "gen" / f).is_file() for f in it["files"])
    # the Garmage with the Jigsaw's stitches (the same as predicting them again), laid out flat
    gm = load_garmage(d / "garmage.npz")
    z = np.load(d / "garmage.npz")
    assert set(z.files) >= {"dims", "bbox", "images", "labels", "stitches", "stitch_prob", "meta"}
    assert 1 <= gm.n_panels <= 4 and gm.images.shape[1:] == (16, 16, 4) and (gm.labels == LABELS.index("unknown")).all()
    st, prob = Stitcher.from_dir(root / "ckpt" / "jigsaw").predict(gm.images, gm.bbox)
    np.testing.assert_array_equal(gm.stitches, st)
    assert len(st) == it["stitches"] == len(z["stitch_prob"])
    assert gm.category == ("dresses" if it["prompt"].startswith("dress") else "tops")
    if gm.n_panels > 1:
        assert len(np.unique(gm.uv_center, axis=0)) == gm.n_panels          # panels do not overlap in 2D
    meta = json.loads(str(z["meta"]))
    assert meta["prompt"] == it["prompt"] and meta["seed"] == it["seed"] and meta["caption"] == it["prompt"]
    # garment.obj opens in trimesh and Open3D and reads back through our GarmageSet reader
    h = load_garment(d / "garment.obj")
    assert len(h.panels) == it["panels"] - len(it["skipped_panels"]) and len(h.stitches) == it["garment_stitches"]
    assert h.n_vertices == it["vertices"] and h.meta.caption == it["prompt"]
    tm = trimesh.load(d / "garment.obj", force="mesh", process=False)
    om = o3d.io.read_triangle_mesh(str(d / "garment.obj"))
    assert len(tm.vertices) == len(om.vertices) == h.n_vertices and len(tm.faces) == len(om.triangles) == h.n_faces
    from scipy.spatial import cKDTree

    V = np.concatenate([p.xyz for p in h.panels])                           # Open3D reorders: same point set
    assert cKDTree(V).query(np.asarray(om.vertices) / 1000.0)[0].max() < 1e-6
    assert cKDTree(np.asarray(om.vertices) / 1000.0).query(V)[0].max() < 1e-6
    rep2 = ingest(IngestConfig(source="garmageset", input=str(d), workers=1), tmp_path / "ing")
    assert rep2.figures["garments"] == 1 and not rep2.failures
    gl = read_glb_with_extras(d / "garment.glb")
    assert len(gl.panels) == len(h.panels) and len(gl.stitches) == len(h.stitches)
    rep3 = ingest(IngestConfig(source="garmentcode", input=str(d / "pattern.json"), workers=1), tmp_path / "gc")
    assert rep3.figures["garments"] == 1 and rep3.figures["panels_mean"] == len(h.panels)
    from PIL import Image

    im = Image.open(d / "preview.png")
    assert im.size[0] >= 500 and im.size[1] >= 250


def test_generate_cli_same_seed_same_bytes_and_bad_input(tiny_dit, tmp_path, capsys):
    from cli.main import main

    root, _ = tiny_dit
    model = str(root / "ckpt")
    base = ["generate", "--prompt", "dress, a-line, mini length", "--n", "2", "--steps", "4", "--model", model,
            "--particle-distance", "0.02", "--formats", "obj,glb,json,png"]
    assert main([*base, "--seed", "3", "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--seed", "3", "--out", str(tmp_path / "b")]) == 0
    assert main([*base, "--seed", "4", "--out", str(tmp_path / "c")]) == 0
    a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    idx = json.loads((tmp_path / "a" / "index.json").read_text())["garments"]
    assert len(a) == 2 + sum(len(it["files"]) for it in idx) and len(idx) == 2       # + index.json, manifest.json
    assert json.loads((tmp_path / "a" / "manifest.json").read_text())["stage"] == "generate"
    assert any(p.name == "garment.obj" for p in a)
    for rel in a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    ga = np.load(next((tmp_path / "a").rglob("tokens.npz")))["tokens"]
    gc = np.load(next((tmp_path / "c").rglob("tokens.npz")))["tokens"]
    assert np.abs(ga - gc).max() > 1e-3                                    # another seed, another garment
    capsys.readouterr()
    for bad in (["--prompt", "  "], ["--n", "0"], ["--model", str(tmp_path / "nothing")], ["--formats", "obj,fbx"]):
        argv = [*base, "--out", str(tmp_path / "x"), "--seed", "0"]
        k = argv.index(bad[0])
        argv[k + 1] = bad[1]
        assert main(argv) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("garmage: generate:"), err
    long = ", ".join(["dress"] + [f"tag{i} long words here" for i in range(40)])
    argv = [*base, "--out", str(tmp_path / "long"), "--seed", "0"]
    argv[argv.index("--prompt") + 1] = long
    assert main(argv) in (0, 1)
    err = capsys.readouterr().err.strip().splitlines()
    assert "truncated" in err[0]


def test_evaluate_stage_writes_metrics(tiny_dit, tmp_path):
    from stages.evaluate import EvaluateConfig, evaluate

    root, _ = tiny_dit
    mp = tmp_path / "ev" / "generation.json"
    cfg = EvaluateConfig(points=64, nn_points=32, repeats=2, steps=2, cond_samples=1, threads=1, garment_samples=2,
                         particle_distance=0.02, iou_resolution=128, chamfer_samples=1000)
    rep = evaluate(cfg, root / "ckpt" / "dit", root / "ckpt" / "vae", root / "garmages", tmp_path / "ev",
                   jigsaw_dir=root / "ckpt" / "jigsaw", garments_dir=root / "garments")
    m = json.loads(mp.read_text())
    for meth in ("dit", "train_copy", "panel_shuffle", "untrained"):
        assert np.isfinite(m[f"{meth}_mmd"]) and m[f"{meth}_mmd"] >= 0 and m[f"{meth}_mmd_std"] >= 0
        assert 0 <= m[f"{meth}_cov"] <= 100 and 0 <= m[f"{meth}_jsd"] <= 1
    for lab in ("guided", "unguided"):
        assert 0 <= m[f"category_accuracy_{lab}"] <= 1 and 0 < m[f"category_chance_{lab}"] <= 1
    assert m["category_accuracy_std_guided"] >= 0 and m["category_accuracy_std_unguided"] == 0   # 2 repeats vs 1
    assert 0 <= m["category_accuracy_reference"] <= 1                            # the check's own ceiling
    report = json.loads((tmp_path / "ev" / "report.json").read_text())
    assert report["conditioning"]["reference"]["category_accuracy_reference"] == m["category_accuracy_reference"]
    assert set(report["targets"]) >= {"beats_panel_shuffle", "beats_untrained", "cov_within_10_of_train_copy"}
    assert report["reference"]["warnings"] and m["reference_garments"] < 64     # the tiny set says so
    assert rep.figures["seconds"] > 0
    # garment metrics: ground-truth Garmages + GT stitches rebuild their sources (16 px rectangles)
    gm = json.loads((tmp_path / "ev" / "garment.json").read_text())
    gt = gm["gt"]
    assert gt["garments"] + sum(f["kind"] == "gt" for f in gm["failed"]) == 2 == gm["settings"]["garments"]
    assert gt["panel_iou_mean"] > 0.95 and gt["chamfer_mm_mean"] < 2.0 and 0 <= gt["stitch_f1_20mm"] <= 1
    assert abs(gt["area_ratio_median"] - gt["source_area_ratio_median"]) < 0.03        # the drape's stretch kept
    gen = gm["generated"]
    assert 0 <= gen["panel_count_accuracy"] <= 1 and 0 < gen["panel_iou"] <= 1 and gen["chamfer_mm"] > 0
    assert gm["paper"]["generated"]["chamfer_mm"] == 53.94 and "seam graph" in gm["settings"]["stitch_rule"]
    assert rep.figures["garment_gt_panel_iou_mean"] == pytest.approx(gt["panel_iou_mean"])


def test_generator_pyfunc_champion_gate(tiny_dit, tmp_path, monkeypatch):
    """garmage-generator: logged from code, champion moves only on a better MMD of the same reference."""
    import mlflow
    import pandas as pd

    from tasks.registry import CHAMPION, GENERATOR_NAME, log_generator

    root, _ = tiny_dit
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment(experiment_id=mlflow.create_experiment("gen", artifact_location=(tmp_path / "art").as_uri()))
    ref = {"dataset": "abc", "garments": 40}
    dit, vae = root / "ckpt" / "dit", root / "ckpt" / "vae"
    v1 = log_generator(dit, vae, {"mmd_chamfer": 5.0}, reference=ref)
    v2 = log_generator(dit, vae, {"mmd_chamfer": 6.0}, reference=ref)
    v3 = log_generator(dit, vae, {"mmd_chamfer": 1.0}, reference={"dataset": "other", "garments": 40})
    assert v1.promoted and not v2.promoted and not v3.promoted and v3.champion_version == v1.version
    m = mlflow.pyfunc.load_model(f"models:/{GENERATOR_NAME}@{CHAMPION}")
    out = m.predict(pd.DataFrame({"prompt": ["dress, a-line, mini length", "top, loose"], "seed": [0, 1],
                                  "n": [2, 1], "steps": [3, 3]}))
    assert len(out) == 3 and list(out["sample"]) == [0, 1, 0]
    imgs = out["images"].iloc[0]
    assert imgs.ndim == 4 and imgs.shape[1:] == (16, 16, 4) and out["bbox"].iloc[0].shape == (len(imgs), 6)
    again = m.predict(pd.DataFrame({"prompt": ["dress, a-line, mini length"], "seed": [0], "n": [2], "steps": [3]}))
    assert np.array_equal(again["images"].iloc[1], out["images"].iloc[1])          # same seed, same garment


def test_garmagenet_pyfunc_champion_gate_and_files(tiny_dit, tmp_path, monkeypatch):
    """garmagenet: prompt -> base64 garment files; champion moves only on a lower generated-garment Chamfer."""
    import base64

    import mlflow
    import pandas as pd
    import trimesh

    from garmage.io.obj import parse_obj
    from tasks.registry import CHAMPION, GARMAGENET_METRIC, GARMAGENET_NAME, log_garmagenet

    root, _ = tiny_dit
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment(experiment_id=mlflow.create_experiment("gn", artifact_location=(tmp_path / "art").as_uri()))
    ck = root / "ckpt"
    ref = {"dataset": "abc", "garment_samples": 6}
    v1 = log_garmagenet(ck / "dit", ck / "vae", ck / "jigsaw", {GARMAGENET_METRIC: 60.0}, reference=ref)
    v2 = log_garmagenet(ck / "dit", ck / "vae", ck / "jigsaw", {GARMAGENET_METRIC: 70.0}, reference=ref)
    assert v1.promoted and not v2.promoted and v2.champion_version == v1.version
    m = mlflow.pyfunc.load_model(f"models:/{GARMAGENET_NAME}@{CHAMPION}")
    q = pd.DataFrame({"prompt": ["dress, a-line, mini length"], "seed": [0], "n": [2], "steps": [3]})
    out = m.predict(q, params={"particle_distance": 0.02, "preview": False})
    assert len(out) == 2 and list(out["sample"]) == [0, 1]
    ok = out[out["error"] == ""]
    assert len(ok) >= 1 and (ok["preview_png"] == "").all()
    row = ok.iloc[0]
    obj = base64.b64decode(row["garment_obj"])
    g = parse_obj(obj.decode(), "garment.obj", "garment")
    assert len(g.panels) >= 1 and len(g.stitches) == row["stitches"]
    (tmp_path / "g.obj").write_bytes(obj)
    assert len(trimesh.load(tmp_path / "g.obj", force="mesh", process=False).vertices) == g.n_vertices
    assert base64.b64decode(row["garment_glb"])[:4] == b"glTF"
    assert "pattern" in json.loads(base64.b64decode(row["pattern_json"]))
    again = m.predict(q, params={"particle_distance": 0.02, "preview": False})
    assert again["garment_obj"].iloc[0] == out["garment_obj"].iloc[0]               # same seed, same bytes


def test_sleeve_class_of_captions():
    from stages.evaluate import sleeve_class

    assert sleeve_class("dress, a-line, mini length, sleeveless") == "sleeveless"
    assert sleeve_class("top, fitted, long puff sleeves, round neck") == "long sleeves"
    assert sleeve_class("jacket, boxy, long sleeves") == "long sleeves"
    assert sleeve_class("top, loose, three-quarter sleeves") == ""
    assert sleeve_class("dress, long length, short sleeves") == ""     # "long" of the length is not a sleeve
    assert sleeve_class("skirt, a-line, mini length") == ""
