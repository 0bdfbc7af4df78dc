"""The one cached Prefect task every stage runs through.

Its cache key is computed by the flow from what the stage's result depends on: the params of the stage's
section that change results (``workers``, ``threads``, ``progress``, ``device`` do not), the content
fingerprints of its inputs (a stage output is fingerprinted by its ``manifest.json``), the source of the
code that computes it — the import closure of the stage function (:mod:`stages.deps`), the same files
``dvc.yaml`` lists — and the output path. Same key -> Prefect returns the persisted
result and the stage does not execute. The flow also checks that the output folder on disk is the one the
key produced (recorded under ``.state/``); a deleted or replaced output forces a refresh.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from prefect import task

from stages import registry
from stages.common import fingerprint, read_manifest
from stages.deps import code_fingerprint as _closure_fingerprint
from stages.params import load_params, to_dict
from tasks.env import state_dir
from tasks.runner import run_stage


def code_fingerprint(stage: str) -> str:
    """SHA-256 over the import closure of ``stage``'s function (a change elsewhere keeps its cache)."""
    return _closure_fingerprint(registry.get(stage).module)


def warm_code_fingerprints(stages: list[str]) -> None:
    """Parse every stage's import closure now, on the calling thread, before any stage thread runs: the
    tasks' key functions then only hash files and never build an AST beside a stage that compiles code."""
    for s in stages:
        code_fingerprint(s)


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




def _record(stage: str, out: str, key: str) -> None:
    from garmage.io.atomic import atomic_write_json

    atomic_write_json(_key_record(stage), {"key": key, "out": str(out), "manifest": fingerprint(out)})


def key_of_run(stage: str, params_path: str, out: str, kwargs: dict[str, Any]) -> str:
    """The cache key of running ``stage`` now: evaluated when the task starts, i.e. after its upstream
    stages rewrote their outputs, so the input fingerprints are those of the data it will read."""
    spec = registry.get(stage)
    params = load_params(params_path)
    return stage_key(stage, spec.result_params(getattr(params, stage)), list(kwargs.values()), out,
                     code_fingerprint(stage), kwargs)


def output_intact(stage: str, out: str) -> bool:
    """True when ``out`` is still what the last run of ``stage`` recorded (not deleted or replaced behind
    the flow's back). Independent of the key, so the flow can decide ``refresh_cache`` when it submits."""
    rec = _key_record(stage)
    if read_manifest(out) is None or not rec.is_file():
        return False
    try:
        saved = json.loads(rec.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return saved.get("out") == str(out) and saved.get("manifest") == fingerprint(out)


def _cache_key(context: Any, parameters: dict[str, Any]) -> str:
    """Evaluated when the task starts (after its upstream tasks finished), from the data it will read."""
    stage, out = parameters["stage"], parameters["out"]
    return f"garmage-{stage}-{key_of_run(stage, parameters['params_path'], out, parameters['kwargs'])}"


@task(name="stage", task_run_name="{stage}", cache_key_fn=_cache_key, persist_result=True)
def stage_task(stage: str, params_path: str, out: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Run ``stage`` (logged to MLflow) and return its figures and failures; cached by :func:`_cache_key`."""
    key = key_of_run(stage, params_path, out, kwargs)
    params = load_params(params_path)
    report = run_stage(stage, params, out, **kwargs)
    _record(stage, out, key)
    return {
        "stage": stage,
        "out": str(out),
        "params": to_dict(getattr(params, stage)),
        "figures": report.figures,
        "failures": [list(f) for f in report.failures],
        "mlflow_run_id": report.info.get("mlflow_run_id"),
        "registered": report.info.get("registered"),
    }
