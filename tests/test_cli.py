"""The ``garmage`` console script: inspect on every shared sample, ingest batches, one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from stages.ingest import IngestConfig
from garmage.io.obj import write_obj

REPO = Path(__file__).resolve().parents[1]
GARMAGE = str(Path(sys.executable).with_name("garmage"))
EMBEDDED = REPO / "garmage" / "data" / "garmentcode"


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([GARMAGE, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def _shared_samples(shared: Path) -> list[Path]:
    return [shared / "garmageset" / "00005.glb", *sorted((shared / "garmentcode" / "patterns").glob("*.json"))]


def test_inspect_every_shared_sample(shared_data, tmp_path, two_panel_garment):
    obj = write_obj(two_panel_garment, tmp_path / "g-001.obj")
    samples = _shared_samples(shared_data) + [obj]
    assert len(samples) == 6
    for path in samples:
        r = run("inspect", str(path))
        assert r.returncode == 0, r.stderr
        info = json.loads(r.stdout)
        for key in ("panels", "vertices", "faces", "stitches", "labels", "caption"):
            assert key in info
        assert info["panels"] == len(info["labels"]) > 0 and info["faces"] > info["panels"]
        if path.suffix == ".glb":
            assert info["format"] == "glb" and info["panels"] == 5 and info["stitches"] == 0
            assert 1.2 < info["bbox_min_m"][1] < info["bbox_max_m"][1] < 1.5
        elif path.suffix == ".json":
            assert info["format"] == "garmentcode" and info["stitches"] > 50
        else:
            assert info["caption"] == "tops, boxy, sleeveless" and info["stitches"] == 10


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("broken.obj", "v 1 2\nf 1 2 3\n", "malformed 'v' line"),
        ("broken.glb", "glTF but not really", "broken.glb"),
        ("broken.json", "{\"pattern\": 3}", "broken.json"),
        ("notes.txt", "hello", "unknown garment format"),
    ],
)
def test_inspect_bad_file_is_one_line_exit_2(tmp_path, name, content, message):
    p = tmp_path / name
    p.write_text(content)
    r = run("inspect", str(p))
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert str(p) in lines[0] and message in lines[0]


def test_inspect_missing_file(tmp_path):
    r = run("inspect", str(tmp_path / "nope.obj"))
    assert r.returncode == 2 and r.stderr.strip() == f"garmage: {tmp_path / 'nope.obj'}: no such file"


def test_ingest_garmentcode_goes_past_a_bad_file(tmp_path):
    src = tmp_path / "patterns"
    shutil.copytree(EMBEDDED, src)
    (src / "zz_broken_specification.json").write_text('{"pattern": {"panels": {}, "stitches": [[{"panel": "x", "edge": 0}]]}}')
    out = tmp_path / "garments"
    r = run("ingest", "--source", "garmentcode", "--input", str(src), "--out", str(out), cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "zz_broken_specification.json" in err[0] and "Traceback" not in r.stderr
    summary = json.loads(r.stdout)
    assert summary["garments"] == 4 and summary["failed"] == 1
    man = json.loads((out / "manifest.json").read_text())
    assert sorted(it["id"] for it in man["items"]) == ["dress_pencil", "hoody_mean", "js_mean_all", "shirt_mean"]
    assert man["failures"][0]["file"].endswith("zz_broken_specification.json")
    assert sorted(p.name for p in (out / "raw").iterdir()) == sorted(
        f"{i}.{e}" for i in ("dress_pencil", "hoody_mean", "js_mean_all", "shirt_mean") for e in ("json", "obj"))
    # every written file is listed with its hash; the canonical garment reads back with its stitches
    assert set(man["files"]) == {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
    r2 = run("inspect", str(out / "raw" / "shirt_mean.obj"))
    info = json.loads(r2.stdout)
    assert info["stitches"] == next(it["stitches"] for it in man["items"] if it["id"] == "shirt_mean") > 300
    assert "sleeve" in info["labels"] and info["source"] == "garmentcode:shirt_mean_specification.json"


def test_ingest_glb_and_bad_source(tmp_path, shared_data):
    out = tmp_path / "g"
    r = run("ingest", "--source", "glb", "--input", str(shared_data / "garmageset"), "--out", str(out), "--no-log")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["garments"] == 1 and (out / "raw" / "00005.obj").is_file()
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    # a missing source fails with one line and leaves what was written untouched
    r = run("ingest", "--source", "glb", "--input", str(tmp_path / "missing"), "--out", str(out), "--no-log")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "missing" in r.stderr
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    r = run("ingest", "--source", "fbx", "--input", "x", "--out", str(out))
    assert r.returncode == 2


def test_crash_mid_ingest_keeps_previous_output(tmp_path, monkeypatch):
    from stages import ingest as stage

    out = tmp_path / "garments"
    cfg = IngestConfig(source="garmentcode", input=str(EMBEDDED), workers=1)
    stage.ingest(cfg, out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    calls = {"n": 0}
    real = stage.write_obj

    def flaky(g, path, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return real(g, path, **kw)

    monkeypatch.setattr(stage, "write_obj", flaky)
    with pytest.raises(OSError, match="disk full"):
        stage.ingest(cfg, out)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["garments"]  # no temp folder left behind


def test_ingest_is_deterministic(tmp_path):
    from stages.ingest import ingest

    a, b = tmp_path / "a", tmp_path / "b"
    ingest(IngestConfig(source="garmentcode", input=str(EMBEDDED), workers=2), a)
    ingest(IngestConfig(source="garmentcode", input=str(EMBEDDED), workers=1), b)
    fa = {p.relative_to(a): p.read_bytes() for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()}
    assert fa.keys() == fb.keys()
    diff = [k for k in fa if fa[k] != fb[k]]
    assert diff == [Path("manifest.json")]  # only the recorded worker count differs
    ma, mb = json.loads(fa[Path("manifest.json")]), json.loads(fb[Path("manifest.json")])
    assert ma["files"] == mb["files"] and ma["items"] == mb["items"]


def test_rasterize_export_and_inspect_npz(tmp_path):
    import numpy as np

    out = tmp_path / "gm"
    src = tmp_path / "in"
    shutil.copytree(EMBEDDED, src)
    (src / "yy_bad_specification.json").write_text("[1, 2]")
    r = run("rasterize", "--input", str(src), "--out", str(out), "--resolution", "32", "--supersample", "2")
    assert r.returncode == 1 and "yy_bad_specification.json" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert json.loads(r.stdout)["garments"] == 4
    with np.load(out / "shirt_mean.npz", allow_pickle=False) as z:
        assert z["images"].shape == (8, 32, 32, 4) and z["images"].dtype == np.float32
        assert z["dims"].shape == (8, 2) and z["bbox"].shape == (8, 6) and z["labels"].shape == (8,)
        assert z["stitches"].shape[1:] == (2, 2) and len(z["stitches"]) > 300
    info = json.loads(run("inspect", str(out / "shirt_mean.npz")).stdout)
    assert info["panels"] == 8 and info["resolution"] == 32 and info["finite"] is True
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    r = run("inspect", str(tmp_path / "junk.npz"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "junk.npz" in r.stderr


def test_ingest_synthetic_is_byte_identical_across_workers(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out, w in ((a, "1"), (b, "2")):
        r = run("ingest", "--source", "synthetic", "--n", "4", "--seed", "3", "--workers", w, "--out", str(out),
                "--no-log")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["garments"] == 4
    fa = {p.relative_to(a): p.read_bytes() for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()}
    assert sorted(str(k) for k in fa if k.suffix == ".obj") == [f"raw/syn-0003-00000{i}.obj" for i in range(4)]
    assert [k for k in fa if fa[k] != fb.get(k)] == [Path("manifest.json")]  # only the worker count differs
    split = json.loads((a / "split.json").read_text())
    assert sorted(sum(split.values(), [])) == [f"syn-0003-00000{i}" for i in range(4)]
    info = json.loads(run("inspect", str(a / "raw" / "syn-0003-000000.obj")).stdout)
    assert info["source"] == "synthetic:v1" and len(info["caption"].split(", ")) >= 3
    assert info["panels"] >= 3 and info["stitches"] > 0


def test_stage_device_flag_is_checked_in_one_line(tmp_path):
    import torch

    bad = run("stage", "train_vae", "--device", "tpu", "--no-log", "--out", str(tmp_path / "v"), cwd=REPO)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "train_vae.device: must be cpu, cuda, cuda:N or auto" in bad.stderr
    wrong = run("stage", "ingest", "--device", "cuda", "--no-log", "--out", str(tmp_path / "g"), cwd=REPO)
    assert wrong.returncode == 2 and "--device applies to stages with a device param only" in wrong.stderr
    if not torch.cuda.is_available():
        r = run("stage", "train_vae", "--device", "cuda", "--no-log", "--out", str(tmp_path / "v"), cwd=REPO)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
        assert "torch sees no CUDA GPU" in r.stderr and not (tmp_path / "v").exists()
