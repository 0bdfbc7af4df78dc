"""``garmage stitch``: Garmage .npz in -> the same file with predicted stitches; batches; bad inputs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "cli", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def jigsaw_dir(tmp_path_factory):
    """An (untrained) tiny GarmageJigsaw saved as train_jigsaw writes it; the classifier bias set so that
    every point is a sewing point (the CLI's plumbing is under test, not the model)."""
    from models.jigsaw import GarmageJigsaw, jigsaw_config

    torch.manual_seed(0)
    model = GarmageJigsaw(jigsaw_config("tiny"))
    d = tmp_path_factory.mktemp("jig")
    torch.save(model.state_dict(), d / "model.pt")
    (d / "config.json").write_text(json.dumps({"model": {"model": model.config.to_dict(),
                                                         "model_class": "GarmageJigsaw"}}))
    return d


def _garmages(tmp_path: Path, two_panel_garment) -> Path:
    from garmage.garmage_image import save_garmage
    from garmage.rasterize import rasterize_garment

    folder = tmp_path / "in"
    for k, res in enumerate((32, 48)):
        g = rasterize_garment(two_panel_garment, resolution=res, supersample=2)
        save_garmage(folder / f"g{k}.npz", g)
    return folder


def test_stitch_file_folder_and_bad_inputs(tmp_path, jigsaw_dir, two_panel_garment):
    src = _garmages(tmp_path, two_panel_garment)
    r = _cli("stitch", "--input", str(src / "g0.npz"), "--out", str(tmp_path / "one.npz"), "--model", str(jigsaw_dir),
             "--cls-threshold", "0", "--min-prob", "0", "--max-length", "0")
    assert r.returncode == 0, r.stderr
    with np.load(src / "g0.npz") as a, np.load(tmp_path / "one.npz") as b:
        for k in a.files:
            if k != "stitches":
                np.testing.assert_array_equal(a[k], b[k])
        st, prob = b["stitches"], b["stitch_prob"]
        assert st.dtype == np.float32 and st.ndim == 3 and st.shape[1:] == (2, 2) and prob.shape == (len(st),)
        assert len(st) > 10                                      # every point sewing, Hungarian pairs them
        assert ((st >= 0) & (st < a["images"].shape[0])).all()   # panel + uv in [0, N)
        assert ((prob >= 0) & (prob <= 1)).all()
    # a folder, with one bad file: exit 1, the rest written, one stderr line naming it
    (src / "bad.npz").write_bytes(b"not a zip")
    r = _cli("stitch", "--input", str(src), "--out", str(tmp_path / "out"), "--model", str(jigsaw_dir))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "bad.npz" in r.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["g0.npz", "g1.npz", "manifest.json"]
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["stage"] == "stitch"   # OUT owned
    assert json.loads(r.stdout)["garmages"] == 2
    # a single bad file: exit 2, one line
    r = _cli("stitch", "--input", str(src / "bad.npz"), "--out", str(tmp_path / "x.npz"), "--model", str(jigsaw_dir))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "bad.npz" in r.stderr
    r = _cli("stitch", "--input", str(src / "g0.npz"), "--out", str(tmp_path / "x.npz"), "--model", str(tmp_path / "nope"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "nope" in r.stderr


def test_stitch_real_glb_rasterized(tmp_path, jigsaw_dir, shared_data):
    GLB = shared_data / "garmageset" / "00005.glb"
    r = _cli("rasterize", "--input", str(GLB), "--out", str(tmp_path / "gm"), "--resolution", "40", "--supersample", "2")
    assert r.returncode == 0, r.stderr
    f = next((tmp_path / "gm").glob("*.npz"))
    r = _cli("stitch", "--input", str(f), "--out", str(tmp_path / "st.npz"), "--model", str(jigsaw_dir),
             "--cls-threshold", "0")
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / "st.npz") as z:
        assert z["stitches"].shape[1:] == (2, 2) and len(z["stitch_prob"]) == len(z["stitches"]) > 0
        assert (z["stitches"] < z["images"].shape[0]).all()
