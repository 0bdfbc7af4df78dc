"""The Prefect flow against the session's real local server: caching keyed on content and params."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from dataclasses import dataclass

from garmage.io.garmageset import write_garmageset


def _setup_root(tmp_path: Path, garment) -> Path:
    src = tmp_path / "src"
    write_garmageset([garment], src)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"ingest": {"source": "garmageset", "input": str(src), "workers": 1}}))
    return tmp_path


@dataclass(frozen=True)
class CountConfig:
    min_panels: int = 2
    workers: int = 0


def _count_stage(cfg: CountConfig, out_dir: Path, upstream: str):
    """A tiny downstream stage used to test cache propagation: counts garments with >= min_panels."""
    from stages.common import StageReport, read_manifest, staged_output, write_manifest

    items = read_manifest(upstream)["items"]
    n = sum(1 for it in items if it["panels"] >= cfg.min_panels)
    with staged_output(out_dir) as tmp:
        write_manifest(tmp, "count", {"min_panels": cfg.min_panels}, {"count": n}, [], [])
    return StageReport("count", out_dir, {"count": float(n)})


@pytest.fixture
def pipeline(prefect_server, monkeypatch):
    """The flow over a two-stage registry: ingest + the tiny count stage (the cache mechanics are the same
    for every stage; the whole DAG runs in test_deploy)."""
    from flows import pipeline as pl
    from stages import params as sp, registry

    count = registry.StageDef("count", _count_stage, CountConfig, "data/count",
                              inputs={"upstream": "data/garments"})
    monkeypatch.setattr(registry, "STAGES", (registry.get("ingest"), count))
    monkeypatch.setattr(sp, "Params", sp._make_params())
    return pl


def _set(root: Path, section: str, **kv) -> None:
    p = yaml.safe_load((root / "params.yaml").read_text())
    p.setdefault(section, {}).update(kv)
    (root / "params.yaml").write_text(yaml.safe_dump(p))


def test_rerun_executes_nothing_and_params_change_reruns_dependants(tmp_path, two_panel_garment, pipeline, monkeypatch):
    pl = pipeline
    root = _setup_root(tmp_path, two_panel_garment)

    r1 = pl.garmage_pipeline(params_path="params.yaml", root=str(root))
    assert {k: v["status"] for k, v in r1.items()} == {"ingest": "executed", "count": "executed"}
    assert r1["ingest"]["figures"]["garments"] == 1 and r1["count"]["figures"]["count"] == 1
    assert (root / "data" / "garments" / "raw" / "g-001.obj").is_file()

    r2 = pl.garmage_pipeline(params_path="params.yaml", root=str(root))
    assert {k: v["status"] for k, v in r2.items()} == {"ingest": "cached", "count": "cached"}

    # a volatile param (workers) changes nothing; a downstream-only change re-runs only the downstream stage
    _set(root, "count", workers=2)
    r3 = pl.garmage_pipeline(params_path="params.yaml", root=str(root))
    assert {k: v["status"] for k, v in r3.items()} == {"ingest": "cached", "count": "cached"}
    _set(root, "count", min_panels=3)
    r3 = pl.garmage_pipeline(params_path="params.yaml", root=str(root))
    assert {k: v["status"] for k, v in r3.items()} == {"ingest": "cached", "count": "executed"}
    assert r3["count"]["figures"]["count"] == 0

    # an ingest params change re-runs ingest and, since its output changed, what depends on it
    p = yaml.safe_load((root / "params.yaml").read_text())
    p["ingest"]["max_panels"] = 16
    (root / "params.yaml").write_text(yaml.safe_dump(p))
    r4 = pl.garmage_pipeline(params_path="params.yaml", root=str(root))
    assert {k: v["status"] for k, v in r4.items()} == {"ingest": "executed", "count": "executed"}
    man = json.loads((root / "data" / "garments" / "manifest.json").read_text())
    assert man["params"]["max_panels"] == 16


def test_input_content_change_and_deleted_output_rerun(tmp_path, two_panel_garment, pipeline):
    pl = pipeline
    root = _setup_root(tmp_path, two_panel_garment)
    assert pl.garmage_pipeline(root=str(root))["ingest"]["status"] == "executed"
    # same params, different input bytes -> re-run
    cap = root / "src" / "captions.csv"
    cap.write_text("g-001,tops, boxy, cropped\n")
    (root / "src" / "raw" / "g-001.json").write_text(
        (root / "src" / "raw" / "g-001.json").read_text().replace("tops, boxy, sleeveless", ""))
    r = pl.garmage_pipeline(root=str(root))
    assert r["ingest"]["status"] == "executed"
    assert "g-001,tops, boxy, cropped" in (root / "data" / "garments" / "captions.csv").read_text()
    assert pl.garmage_pipeline(root=str(root))["ingest"]["status"] == "cached"
    # the output deleted behind the flow's back -> re-run, not a stale cache hit
    import shutil

    shutil.rmtree(root / "data" / "garments")
    assert pl.garmage_pipeline(root=str(root))["ingest"]["status"] == "executed"
    assert (root / "data" / "garments" / "manifest.json").is_file()


def test_stage_runs_are_logged_to_mlflow(tmp_path, two_panel_garment, pipeline):
    import mlflow

    root = _setup_root(tmp_path, two_panel_garment)
    res = pipeline.garmage_pipeline(root=str(root))
    run = mlflow.get_run(res["ingest"]["mlflow_run_id"])
    assert run.data.params["source"] == "garmageset"
    assert run.data.metrics["garments"] == 1.0 and run.data.metrics["panels_mean"] == 2.0
    assert run.data.tags["stage"] == "ingest"
