"""The end-to-end pipeline as a Prefect flow: every stage a cached task, in DAG order.

``garmage flow run`` runs it once; :mod:`flows.deploy` serves it on a cron schedule. Each stage runs through
:func:`tasks.cached.stage_task`; a re-run with nothing changed executes no task, and a params change
re-runs only the stages whose params or inputs changed (a stage's inputs are its upstream outputs,
fingerprinted by their manifests).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from prefect import flow

from garmage.config import Params, load_params, to_dict
from tasks.cached import code_fingerprint, output_is_current, stage_key, stage_task
from tasks.runner import STAGES


@dataclass(frozen=True)
class StageSpec:
    """A stage of the DAG: its name (in :data:`tasks.runner.STAGES`), output folder and inputs."""

    name: str
    out: str
    #: (params, root) -> (input paths the stage reads, extra keyword arguments for the stage function)
    inputs: Callable[[Params, Path], tuple[list[str], dict[str, Any]]]


def _ingest_inputs(params: Params, root: Path) -> tuple[list[str], dict[str, Any]]:
    src = Path(params.ingest.input)
    src = src if src.is_absolute() else root / src
    return [str(src)], {"input_path": str(src)}


def _rasterize_inputs(params: Params, root: Path) -> tuple[list[str], dict[str, Any]]:
    src = str(root / "data" / "garments")
    return [src], {"garments_dir": src}


def _train_vae_inputs(params: Params, root: Path) -> tuple[list[str], dict[str, Any]]:
    src = str(root / "data" / "garmages")
    return [src], {"garmages_dir": src}


def _encode_inputs(params: Params, root: Path) -> tuple[list[str], dict[str, Any]]:
    vae, src = str(root / "checkpoints" / "vae"), str(root / "data" / "garmages")
    return [vae, src], {"vae_dir": vae, "garmages_dir": src}


#: The DAG in execution order; later stages append here (rasterize, train_vae, encode, ...).
PIPELINE: list[StageSpec] = [
    StageSpec("ingest", "data/garments", _ingest_inputs),
    StageSpec("rasterize", "data/garmages", _rasterize_inputs),
    StageSpec("train_vae", "checkpoints/vae", _train_vae_inputs),
    StageSpec("encode", "data/tokens", _encode_inputs),
]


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
