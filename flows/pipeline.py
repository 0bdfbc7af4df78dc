"""The end-to-end pipeline as a Prefect flow: every stage of :mod:`stages.registry` a cached task.

``garmage flow run`` runs it once; :mod:`flows.deploy` serves it on a cron schedule. Each stage runs through
:func:`tasks.cached.stage_task`, submitted as soon as the stages it reads from are done (``wait_for``), so
independent branches of the DAG run concurrently on the flow's thread-pool task runner. A re-run with
nothing changed executes no task; a change re-runs only the stages whose params, inputs or code changed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow

from stages import registry
from stages.params import load_params
from tasks.cached import output_intact, stage_task, warm_code_fingerprints


@flow(name="garmage-pipeline", log_prints=True)
def garmage_pipeline(params_path: str = "params.yaml", root: str = ".",
                     stages: list[str] | None = None) -> dict[str, Any]:
    """Run the stages of the registry (all, or ``stages`` and what they need); returns per-stage ``status``
    (executed/cached) and figures."""
    root_p = Path(root).resolve()
    pp = Path(params_path)
    pp = pp if pp.is_absolute() else root_p / pp
    params = load_params(pp)
    wanted = set(_with_upstream(stages) if stages else [s.name for s in registry.STAGES])
    warm_code_fingerprints([s.name for s in registry.STAGES if s.name in wanted])
    futures: dict[str, Any] = {}
    for spec in registry.STAGES:
        if spec.name in wanted:
            out = str(root_p / spec.out)
            futures[spec.name] = stage_task.with_options(refresh_cache=not output_intact(spec.name, out)).submit(
                spec.name, str(pp), out, spec.resolved_inputs(params, root_p),
                wait_for=[futures[u] for u in spec.upstream() if u in futures] or None)
    results: dict[str, Any] = {}
    for name, fut in futures.items():
        res = fut.result()
        results[name] = {"status": "cached" if fut.state.name == "Cached" else "executed", **res}
        if res["failures"]:
            print(f"{name}: {len(res['failures'])} input(s) failed: " + "; ".join(m for _, m in res["failures"][:5]))
    return results


def _with_upstream(names: list[str]) -> list[str]:
    need: set[str] = set()
    todo = list(names)
    while todo:
        n = todo.pop()
        if n not in need:
            need.add(n)
            todo.extend(registry.get(n).upstream())
    return [s.name for s in registry.STAGES if s.name in need]
