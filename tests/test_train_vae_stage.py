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
    from stages.encode import encode
    from stages.train_vae import load_vae, train_vae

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



def _tiny_cfg(steps: int = 40, **train):
    from models.train import TrainConfig

    return VAEStageConfig(size="tiny", threads=1, train=TrainConfig(
        steps=steps, batch_size=4, warmup_steps=4, precision="fp32", progress=False, checkpoint_every=10, **train))


_KILLED_RUN = """
import os, signal, sys
sys.path.insert(0, {repo!r})
from models.train import TrainConfig
from stages.train_vae import VAEStageConfig, train_vae
cfg = VAEStageConfig(size="tiny", threads=1, train=TrainConfig(steps=40, batch_size=4, warmup_steps=4,
                     precision="fp32", progress=False, checkpoint_every=10))
def die(step, m):
    if step == 25:
        os.kill(os.getpid(), signal.SIGKILL)
train_vae(cfg, {src!r}, {out!r}, on_metrics=die, state_dir={state!r})
"""


def test_killed_stage_resumes_to_the_same_weights(tiny_garmages, tmp_path):
    """A stage run SIGKILLed mid-training resumes from its state folder (after the step-20 checkpoint) and
    ends with the weights of an uninterrupted run, bit for bit; then the state checkpoint is gone."""
    import subprocess
    import sys
    from pathlib import Path

    import torch

    from stages.train_vae import train_vae

    root = tiny_garmages
    repo = str(Path(__file__).resolve().parents[1])
    ref = train_vae(_tiny_cfg(), root / "garmages", tmp_path / "ref", state_dir=tmp_path / "ref-state")
    assert ref.figures["steps"] == 40 and not (tmp_path / "ref-state" / "checkpoint.pt").exists()
    state, out = tmp_path / "state", tmp_path / "vae"
    code = _KILLED_RUN.format(repo=repo, src=str(root / "garmages"), out=str(out), state=str(state))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == -9, r.stderr[-2000:]
    assert (state / "checkpoint.pt").is_file() and not out.exists()      # nothing half-written in OUT
    res = train_vae(_tiny_cfg(), root / "garmages", out, state_dir=state)
    man = json.loads((out / "manifest.json").read_text())
    assert man["run"]["resumed_from"] == 20 and res.figures["steps"] == 40
    a = torch.load(out / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "ref" / "model.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not (state / "checkpoint.pt").exists()


def test_checkpoint_of_other_params_is_refused_in_one_line(tiny_garmages, tmp_path):
    from models.train import CheckpointMismatchError
    from stages.train_vae import train_vae

    root, state = tiny_garmages, tmp_path / "state"

    def stop(step, m):
        if step == 12:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_vae(_tiny_cfg(), root / "garmages", tmp_path / "a", on_metrics=stop, state_dir=state)
    assert (state / "checkpoint.pt").is_file()
    with pytest.raises(CheckpointMismatchError) as ei:
        train_vae(_tiny_cfg(lr=1e-2), root / "garmages", tmp_path / "b", state_dir=state)
    assert "\n" not in str(ei.value) and "lr" in str(ei.value)


def test_clock_guard_is_recorded(tiny_garmages, tmp_path):
    from stages.train_vae import train_vae

    said = []
    rep = train_vae(_tiny_cfg(steps=100000, max_seconds=1.0), tiny_garmages / "garmages", tmp_path / "v",
                    warn=said.append)
    man = json.loads((tmp_path / "v" / "manifest.json").read_text())
    assert rep.figures["clock_bound"] == 1.0 and man["run"]["clock_bound"] is True
    assert rep.figures["steps"] < 100000 and any("UNDERTRAINED" in m for m in said)
    assert man["run"]["precision"] in ("fp32", "bf16") and rep.figures["precision_bf16"] == 0.0
