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
    assert m["selection"]["val_step_best"] in (4, 8) and np.isfinite(m["selection"]["val_loss_best"])
    assert m["inference"]["seconds_per_garment"] > 0 and m["peak_rss_mb"] > 0
    assert rep.info["metrics_files"]["metrics/jigsaw.json"]["tol_m"] == 0.01
    assert rep.figures["roundtrip_model_CP"] == pytest.approx(m["roundtrip"]["model"]["CP"], nan_ok=True) \
        or "roundtrip_model_CP" not in rep.figures
    assert not (state / "checkpoint.pt").exists() and not (state / "best.pt").exists()
    model = load_jigsaw(tmp_path / "jig")
    assert model.config.enc_dim == rep.info["model"].config.enc_dim
