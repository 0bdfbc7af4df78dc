"""The one cached Prefect task every stage runs through.

Its cache key is computed by the flow from what the stage's result depends on: the stage's params section,
the content fingerprints of its inputs (a stage output is fingerprinted by its ``manifest.json``), the
source of the code that computes it, and the output path. Same key -> Prefect returns the persisted
result and the stage does not execute. The flow also checks that the output folder on disk is the one the
key produced (recorded under ``.state/``); a deleted or replaced output forces a refresh.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from prefect import task

from garmage.config import load_params, to_dict
from garmage.stages.common import fingerprint, read_manifest
from tasks.env import state_dir
from tasks.runner import STAGES, run_stage

_CODE_DIRS = ("garmage", "models", "tasks")


def code_fingerprint(repo: Path | None = None) -> str:
    """SHA-256 over the library's Python sources (any code change invalidates every stage's cache)."""
    repo = repo or Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for d in _CODE_DIRS:
        for f in sorted((repo / d).rglob("*.py")):
            h.update(str(f.relative_to(repo)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def stage_key(stage: str, params_section: dict[str, Any], inputs: list[str], out: str, code: str,
              kwargs: dict[str, Any] | None = None) -> str:
    """Cache key of one stage run: params, input content, output path, code and call arguments."""
    payload = {
        "stage": stage,
        "params": params_section,
        "kwargs": kwargs or {},
        "inputs": {str(i): fingerprint(i) for i in inputs},
        "out": str(Path(out).resolve()),
        "code": code,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _key_record(stage: str) -> Path:
    return state_dir() / "prefect" / "stage-keys" / f"{stage}.json"


def output_is_current(stage: str, out: str, key: str) -> bool:
    """True when ``out`` holds exactly what the run with ``key`` wrote."""
    rec = _key_record(stage)
    man = read_manifest(out)
    if man is None or not rec.is_file():
        return False
    try:
        saved = json.loads(rec.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return saved.get("key") == key and saved.get("manifest") == fingerprint(out)


def _record(stage: str, out: str, key: str) -> None:
    from garmage.io.atomic import atomic_write_json

    atomic_write_json(_key_record(stage), {"key": key, "out": str(out), "manifest": fingerprint(out)})


def _cache_key(context: Any, parameters: dict[str, Any]) -> str:
    return f"garmage-{parameters['stage']}-{parameters['cache_key']}"


@task(name="stage", task_run_name="{stage}", cache_key_fn=_cache_key, persist_result=True)
def stage_task(stage: str, cache_key: str, params_path: str, out: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Run ``stage`` (logged to MLflow) and return its figures and failures; cached by ``cache_key``."""
    params = load_params(params_path)
    report = run_stage(stage, params, out, **kwargs)
    _record(stage, out, cache_key)
    section = getattr(params, STAGES[stage][0], None)
    return {
        "stage": stage,
        "out": str(out),
        "params": to_dict(section) if section is not None else {},
        "figures": report.figures,
        "failures": [list(f) for f in report.failures],
        "mlflow_run_id": report.info.get("mlflow_run_id"),
    }
