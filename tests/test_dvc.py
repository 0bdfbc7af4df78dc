"""``dvc repro`` of the pipeline in a scratch copy of the repository: runs, and a second run does nothing."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent



def _copy_project(dst: Path) -> None:
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    paths = {"dvc.yaml", "params.yaml", params["ingest"]["input"]}
    outs = {o for st in stages.values() for o in st.get("outs", [])}
    for st in stages.values():
        paths.update(d for d in st.get("deps", []) if d not in outs and "${" not in d)
    for rel in sorted(paths):
        src = REPO / rel
        if src.is_dir():
            shutil.copytree(src, dst / rel, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def _run(cmd: list[str], cwd: Path, **extra_env: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", **extra_env)
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{cmd}: {r.stdout}\n{r.stderr}"
    return r


def _check_code_deps(proj: Path, trace: Path) -> None:
    """Every repository module a stage run loaded (traced by `garmage stage`: its lazy imports) is one of
    its dvc.yaml deps; the orchestration layers and the DAG declaration are no stage's computation."""
    sys.path.insert(0, str(REPO))
    from stages.deps import DAG_MODULES, module_file

    stages = yaml.safe_load((proj / "dvc.yaml").read_text())["stages"]
    for name, st in stages.items():
        loaded = json.loads((trace / f"{name}.json").read_text())
        assert name != "rasterize" or any(m.startswith("garmage.modalities") for m in loaded), loaded
        deps = set(st["deps"])
        for m in loaded:
            if m in DAG_MODULES or m.split(".")[0] not in ("garmage", "models", "stages"):
                continue
            rel = str(module_file(m, REPO).relative_to(REPO))
            assert rel in deps, f"stage {name} imported {m} ({rel}) but dvc.yaml does not list it"


def test_dvc_repro_then_noop(tmp_path):
    proj = tmp_path / "proj"
    proj.mkdir()
    _copy_project(proj)
    p = yaml.safe_load((proj / "params.yaml").read_text())
    p["ingest"].update(n=6, workers=1)
    p["rasterize"].update(resolution=32, point_cloud_points=256, sketch_views=1, previews=1)
    p["train_vae"]["size"] = "tiny"
    p["train_vae"]["train"].update(steps=20)
    p["train_jigsaw"].update(size="tiny", max_points=300, val_garments=2, test_garments=2)
    p["train_jigsaw"]["train"].update(steps=4, val_every=2)
    p["embed_text"].update(variants=1)                                   # h-gen: generation stages, tiny
    p["train_dit"]["size"] = "tiny"
    p["train_dit"]["train"].update(steps=20, val_every=0, batch_size=4)
    p["generate"].update(prompts=p["generate"]["prompts"][:2], samples=1, steps=3)
    p["train_sketch"].update(size=32, widths=[8, 16], dim=16)            # h-encoders: condition encoders, tiny
    p["train_sketch"]["train"].update(steps=3, batch_size=4)
    p["train_points"].update(n_points=128, variants=2, sa1_centres=32, sa1_k=8, sa2_centres=8, sa2_k=8, dim=16)
    p["train_points"]["train"].update(steps=3, batch_size=4)
    p["evaluate"].update(points=64, nn_points=32, repeats=1, steps=2, cond_samples=1, garment_samples=2,
                         chamfer_samples=1000, iou_resolution=128)
    p["simulate"].update(max_garments=1, max_generated=1, previews=1, particle_distance=0.04)   # h-sim: tiny drape
    p["simulate"]["solver"].update(frames=4, substeps=2)
    (proj / "params.yaml").write_text(yaml.safe_dump(p))
    _run(["git", "init", "-q"], proj)
    _run([str(BIN / "dvc"), "init", "-q"], proj)
    _run([str(BIN / "dvc"), "config", "core.analytics", "false"], proj)
    trace = tmp_path / "trace"
    r1 = _run([str(BIN / "dvc"), "repro"], proj, GARMAGE_TRACE_IMPORTS=str(trace))
    for st in ("ingest", "rasterize", "train_vae", "encode", "embed_text", "train_sketch", "train_points", "train_dit",
               "generate", "evaluate", "simulate"):
        assert f"Running stage '{st}'" in r1.stdout
    _check_code_deps(proj, trace)
    assert json.loads((proj / "metrics" / "jigsaw.json").read_text())["roundtrip"]["model"]["garments"] >= 1
    assert np.load(proj / "data" / "tokens" / "tokens.npz")["tokens"].shape[1:] == (32, 72)
    gen = json.loads((proj / "metrics" / "generation.json").read_text())              # h-gen: DVC metrics
    assert np.isfinite(gen["dit_mmd"]) and (proj / "outputs" / "generate" / "index.json").is_file()
    garment = json.loads((proj / "metrics" / "garment.json").read_text())             # h-export: garment files
    assert garment["gt"]["garments"] >= 1 and garment["gt"]["panel_iou_mean"] > 0.9
    assert list((proj / "outputs" / "generate").glob("*/garment.obj"))
    sim = json.loads((proj / "metrics" / "simulate.json").read_text())                # h-sim: drape check
    assert sim["garments"] + sim["generated_garments"] >= 1 and sim["particles_mean"] > 0
    idx = json.loads((proj / "data" / "garmages" / "index.json").read_text())
    assert sum(len(s["ids"]) for s in idx["shards"]) == 6
    man = json.loads((proj / "data" / "garments" / "manifest.json").read_text())
    assert len(man["items"]) == 6 and man["failures"] == []
    lock = yaml.safe_load((proj / "dvc.lock").read_text())
    assert lock["stages"]["ingest"]["params"]["params.yaml"]["ingest.source"] == "synthetic"
    mtime = (proj / "data" / "garments" / "manifest.json").stat().st_mtime_ns
    r2 = _run([str(BIN / "dvc"), "repro"], proj)
    assert "Running stage" not in r2.stdout and "up to date" in r2.stdout
    assert (proj / "data" / "garments" / "manifest.json").stat().st_mtime_ns == mtime
    # a params change the stage depends on re-runs it and marks its dependants stale (re-run up to
    # rasterize only: the whole DAG again would double the test's time for nothing new)
    p = yaml.safe_load((proj / "params.yaml").read_text())
    p["ingest"]["particle_distance"] = 0.036
    (proj / "params.yaml").write_text(yaml.safe_dump(p))
    r3 = _run([str(BIN / "dvc"), "repro", "rasterize"], proj)
    assert "Running stage 'ingest'" in r3.stdout and "Running stage 'rasterize'" in r3.stdout
    assert "Running stage 'train_vae'" not in r3.stdout
    stale = _run([str(BIN / "dvc"), "status"], proj).stdout
    assert "train_vae:" in stale and "simulate:" in stale and "ingest:" not in stale
    man3 = json.loads((proj / "data" / "garments" / "manifest.json").read_text())
    assert man3["figures"]["vertices_mean"] < man["figures"]["vertices_mean"] / 2  # twice the spacing
