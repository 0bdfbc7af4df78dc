"""The train_jigsaw stage on a tiny synthetic corpus, and the label transfer onto re-extracted points."""

from __future__ import annotations

import json

import numpy as np
import pytest

from garmage.sewing_transfer import transfer_sewing_labels


def _pts(uv, panel, sewing, partner):
    return {"uv": np.asarray(uv, np.float64), "panel": np.asarray(panel), "sewing": np.asarray(sewing, bool),
            "partner": np.asarray(partner)}


def test_transfer_identity_shift_and_far():
    # two panels of 4 points; 0<->4 and 1<->5 stitched
    uv = np.array([[.1, .1], [.2, .1], [.3, .1], [.4, .1]] * 2)
    panel = np.repeat([0, 1], 4)
    partner = np.array([4, 5, -1, -1, 0, 1, -1, -1])
    src = _pts(uv, panel, partner >= 0, partner)
    sew, par = transfer_sewing_labels(src, src, 32)
    np.testing.assert_array_equal(par, partner)
    # target: reversed order, shifted 1 px, plus one point 10 px away from everything
    order = np.array([3, 2, 1, 0, 7, 6, 5, 4])
    tuv = np.concatenate([uv[order] + 1 / 32, [[.9, .9]]])
    tpanel = np.concatenate([panel[order], [0]])
    sew, par = transfer_sewing_labels(src, {"uv": tuv, "panel": tpanel}, 32, max_px=2.0)
    # target 3 (= source 0) -> target 7 (= source 4)
    assert par.tolist() == [-1, -1, 6, 7, -1, -1, 2, 3, -1]
    assert sew.tolist() == [p >= 0 for p in par]
    sew, par = transfer_sewing_labels(src, {"uv": tuv, "panel": tpanel}, 32, max_px=0.5)
    assert (par == -1).all()


def test_smoothed_extraction_undoes_noise_inflation():
    from types import SimpleNamespace

    from garmage.modalities.boundary import extract_boundary_points
    from garmage.sewing_transfer import extract_smoothed_boundary_points

    R = 64
    img = np.zeros((1, R, R, 4), np.float32)
    img[0, 8:56, 8:56, 3] = 1.0
    yy, xx = np.mgrid[0:R, 0:R] / (R - 1) * 2 - 1
    img[0, ..., 0], img[0, ..., 1] = xx, -yy
    img[0, 30, 30, 3] = 0.0                                        # a one-pixel hole: a 4-pixel loop
    bbox = np.array([[0.0, 1.0, 0.0, 0.25, 0.25, 0.02]])
    clean = SimpleNamespace(images=img, bbox=bbox, n_panels=1, resolution=R)
    a = extract_boundary_points(clean, 0.01, threshold=0.5)
    b = extract_smoothed_boundary_points(clean, 0.01, threshold=0.5, smooth_px=0, min_loop_px=0)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.loop, b.loop)
    noisy = img.copy()
    noisy[..., :3] += np.random.default_rng(0).normal(0, 0.05, noisy[..., :3].shape).astype(np.float32)
    g = SimpleNamespace(images=noisy, bbox=bbox, n_panels=1, resolution=R)
    n_clean = int(np.bincount(a.loop).max())                       # the outer loop: 4 x 0.373 m / 1 cm
    assert abs(n_clean - 150) <= 3
    raw = extract_boundary_points(g, 0.01, threshold=0.5)
    sm = extract_smoothed_boundary_points(g, 0.01, threshold=0.5)
    assert np.bincount(raw.loop).max() > 1.5 * n_clean                  # zig-zag noise inflates the arc length
    assert len(np.unique(sm.loop)) == 1 and abs(len(sm.xyz) - n_clean) < 0.2 * n_clean   # speck dropped


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    from models.train import TrainConfig
    from stages.ingest import IngestConfig, ingest
    from stages.rasterize import RasterizeConfig, rasterize
    from stages.train_vae import VAEStageConfig, train_vae

    root = tmp_path_factory.mktemp("jigsaw")
    ingest(IngestConfig(source="synthetic", n=8, workers=1), root / "data" / "garments")
    rasterize(RasterizeConfig(resolution=32, point_cloud_points=0, sketch_views=0, previews=0, roundtrip_checks=0,
                              workers=1), root / "data" / "garments", root / "data" / "garmages")
    train_vae(VAEStageConfig(size="tiny", threads=1, val_panels=8,
                             train=TrainConfig(steps=30, batch_size=8, warmup_steps=5, precision="fp32",
                                               progress=False)),
              root / "data" / "garmages", root / "checkpoints" / "vae")
    return root


def test_train_jigsaw_stage(tiny_corpus, tmp_path):
    from models.train import TrainConfig
    from stages.train_jigsaw import JigsawStageConfig, KINDS, load_jigsaw, train_jigsaw

    root = tiny_corpus
    cfg = JigsawStageConfig(size="tiny", max_points=400, threads=1, val_garments=2, test_garments=2,
                            train_kinds=("clean", "roundtrip"),
                            train=TrainConfig(steps=8, batch_size=2, lr=1e-3, warmup_steps=2, val_every=4,
                                              log_every=1, precision="fp32", progress=False))
    state = tmp_path / "state"
    rep = train_jigsaw(cfg, root / "data" / "garmages", root / "checkpoints" / "vae", tmp_path / "jig",
                       state_dir=state)
    m = json.loads((tmp_path / "jig" / "metrics.json").read_text())
    for kind in KINDS:
        for who in ("model", "baseline"):
            r = m[kind][who]
            assert r["garments"] == m["splits"]["test"] > 0
            for k in ("CP", "CR", "AMD_mm", "AMD_coverage", "tACC_paper", "tP_paper", "panel_f1", "stitch_f1"):
                assert k in r
        assert m[kind]["baseline_max_dist_m"] in cfg.baseline_grid
        assert m[kind]["sewing_fraction"] > 0.05                 # labels survive the round trip
    # the baseline on clean ground truth finds most stitches (seam sides coincide)
    assert m["clean"]["baseline"]["stitch_recall"] > 0.5
    assert set(m["targets"]) == {"AMD_beats_baseline", "tACC_beats_baseline", "CP", "CR", "tP"}
    assert m["train_inputs"]["items"] == 2 * m["splits"]["train"] > 0       # clean + a VAE round trip each
    assert m["selection"]["val_step_best"] in (4, 8) and np.isfinite(m["selection"]["val_loss_best"])
    assert m["inference"]["seconds_per_garment"] > 0 and m["peak_rss_mb"] > 0
    assert rep.info["metrics_files"]["metrics/jigsaw.json"]["tol_m"] == 0.01
    assert rep.figures["roundtrip_model_CP"] == pytest.approx(m["roundtrip"]["model"]["CP"], nan_ok=True) \
        or "roundtrip_model_CP" not in rep.figures
    assert not (state / "checkpoint.pt").exists() and not (state / "best.pt").exists()
    model = load_jigsaw(tmp_path / "jig")
    assert model.config.enc_dim == rep.info["model"].config.enc_dim
    # min_pair_points tuned on val (best panel F1 of the grid), written beside the weights, read back
    from stages.train_jigsaw import decode_config

    tuned = json.loads((tmp_path / "jig" / "decode.json").read_text())
    scores = {int(k): v for k, v in tuned["val_roundtrip_panel_f1"].items()}
    assert tuned["tuned"] and set(scores) == set(cfg.min_pair_grid)
    assert scores[tuned["min_pair_points"]] == max(scores.values())
    assert decode_config(tmp_path / "jig").min_pair_points == tuned["min_pair_points"] == rep.info["decode"].min_pair_points
    # seam_refine chosen on the same val round trips: on exactly when it lowered their AMD
    amd = tuned["val_roundtrip_amd_mm"]
    assert tuned["seam_refine_tuned"] and set(amd) == {"off", "on"}
    assert tuned["seam_refine"] == (amd["on"] < amd["off"])
    assert decode_config(tmp_path / "jig").seam_refine == tuned["seam_refine"] == rep.info["decode"].seam_refine
    # what the errors look like: true vs predicted stitches of one round-trip test garment, logged to MLflow
    import imageio.v3 as iio

    png = tmp_path / "jig" / "seams_roundtrip.png"
    assert rep.info["artifacts"] == [str(png)]
    im = iio.imread(png)
    assert im.ndim == 3 and im.shape[0] > 500 and im.shape[1] > 500 and im[..., :3].std() > 5   # drawn, not blank
