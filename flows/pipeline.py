"""The end-to-end pipeline as a Prefect flow: every stage a cached task, in DAG order.

``garmage flow run`` runs it once; :mod:`flows.deploy` serves it on a cron schedule. Each stage runs through
:func:`tasks.cached.stage_task`; a re-run with nothing changed executes no task, and a params change
re-runs only the stages whose params or inputs changed (a stage's inputs are its upstream outputs,
fingerprinted by their manifests).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow

from garmage.config import load_params, to_dict
from tasks.cached import code_fingerprint, output_is_current, stage_key, stage_task
from tasks.runner import PIPELINE, STAGES, StageSpec  # noqa: F401  (StageSpec: for extending PIPELINE)


@flow(name="garmage-pipeline", log_prints=True)
def garmage_pipeline(params_path: str = "params.yaml", root: str = ".") -> dict[str, Any]:
    """Run every stage of :data:`PIPELINE`; returns per-stage ``status`` (executed/cached) and figures."""
    root_p = Path(root).resolve()
    pp = Path(params_path)
    pp = pp if pp.is_absolute() else root_p / pp
    params = load_params(pp)
    code = code_fingerprint()
    results: dict[str, Any] = {}
    for spec in PIPELINE:
        inputs, kwargs = spec.inputs(params, root_p)
        out = str(root_p / spec.out)
        section = getattr(params, STAGES[spec.name][0], None)
        key = stage_key(spec.name, to_dict(section) if section is not None else {}, inputs, out, code, kwargs)
        refresh = not output_is_current(spec.name, out, key)
        state = stage_task.with_options(refresh_cache=refresh)(
            spec.name, key, str(pp), out, kwargs, return_state=True
        )
        res = state.result()
        results[spec.name] = {"status": "cached" if state.name == "Cached" else "executed", **res}
        if res["failures"]:
            print(f"{spec.name}: {len(res['failures'])} input(s) failed: " + "; ".join(m for _, m in res["failures"][:5]))
    return results
