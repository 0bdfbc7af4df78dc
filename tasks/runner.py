"""Run a pure stage and log it: the one path shared by the CLI, ``dvc repro`` and the Prefect flow.

The stage itself (function, params section, inputs, output) comes from :mod:`stages.registry`; this module
adds what orchestration adds: MLflow logging of params, figures, curves and artifacts, and the stage's
registry hook (a trained model logged as a pyfunc and promoted, :mod:`tasks.registry`) inside the stage's
own MLflow run, so one run holds the stage's whole lineage.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

from stages import registry
from stages.common import MANIFEST, StageReport
from stages.params import Params, to_dict
from tasks.tracking import log_stage


def _register_vae(report: StageReport, params: Params, run_id: str) -> dict[str, Any]:
    from tasks.tracking import register_vae

    return register_vae(report, params, run_id)


def _register_generator(report: StageReport, params: Params, run_id: str) -> dict[str, Any]:
    import dataclasses

    from tasks.registry import log_generator

    info = report.info
    v = log_generator(info["dit_dir"], info["vae_dir"], {"mmd_chamfer": report.figures["dit_mmd"]},
                      reference=info.get("reference", {}))
    out = dataclasses.asdict(v)
    gen = (info.get("garment") or {}).get("generated") or {}
    if info.get("jigsaw_dir") and "chamfer_mm" in gen:   # the whole system: prompt -> garment files
        from tasks.registry import GARMAGENET_METRIC, log_garmagenet

        settings = info["garment"].get("settings", {})
        ref = {**info.get("reference", {}), "garment_samples": gen.get("garments", 0),
               "particle_distance": settings.get("particle_distance")}
        out["garmagenet"] = dataclasses.asdict(log_garmagenet(
            info["dit_dir"], info["vae_dir"], info["jigsaw_dir"], {GARMAGENET_METRIC: float(gen["chamfer_mm"])},
            reference=ref))
    return out


#: stage name -> hook(report, params, mlflow run id) run inside the stage's MLflow run after it finished.
def _register_jigsaw(report: StageReport, params: Params, run_id: str) -> dict[str, Any]:
    from tasks.jigsaw_registry import register_jigsaw

    return register_jigsaw(report, params, run_id)


POST_HOOKS: dict[str, Callable[[StageReport, Params, str], dict[str, Any]]] = {
    "train_vae": _register_vae,
    "train_jigsaw": _register_jigsaw,
    "evaluate": _register_generator,
}


def run_stage(name: str, params: Params, out: str | os.PathLike, *, log: bool = True, **kw: Any) -> StageReport:
    """Run stage ``name`` with its section of ``params`` into ``out`` (inputs as keywords, see
    :attr:`stages.registry.StageDef.inputs`) and log params + figures to MLflow."""
    spec = registry.get(name)
    cfg = getattr(params, name)
    call = dict(kw)
    if spec.stateful:
        from tasks.env import state_dir

        call["state_dir"] = state_dir() / "train" / name
    report = spec.function()(cfg, out_dir=Path(out), **call)
    _write_metrics(spec, Path(out), report)
    _place_metrics(spec, Path(out))
    if log:
        logged = {**to_dict(cfg), **{k: str(v) for k, v in kw.items() if v is not None}}
        files = [Path(out) / MANIFEST, *map(Path, report.info.get("artifacts", []))]
        hook = POST_HOOKS.get(name)
        run_id, extra = log_stage(name, logged, report.figures, files, params.tracking,
                                  history=report.info.get("history"), tags=report.info.get("tags"),
                                  inside=(lambda rid: hook(report, params, rid)) if hook else None)
        report.info["mlflow_run_id"] = run_id
        if extra is not None:
            report.info["registered"] = extra
    return report


def _write_metrics(spec: registry.StageDef, out: Path, report: StageReport) -> None:
    """Write the stage's DVC metrics files (``report.info["metrics_files"]``: repository-relative path ->
    JSON object) at the repository root — ``out`` minus the stage's own ``out`` path; beside ``out``
    when the stage was sent elsewhere (``--out``)."""
    import json

    from garmage.io.atomic import atomic_write_json

    files = report.info.get("metrics_files") or {}
    parts = Path(spec.out).parts
    root = out.parents[len(parts) - 1] if out.parts[-len(parts):] == parts else out.parent
    for rel in spec.metrics:
        if rel in files:
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_json(root / rel, json.loads(json.dumps(files[rel], default=float)))
def _place_metrics(spec: registry.StageDef, out: Path) -> None:
    """Copy ``out/<name>`` of each of the stage's DVC metrics files to its repository path: the repository is
    the folder ``out`` sits in as ``spec.out`` (``garmage stage`` / the flow); an ``--out`` elsewhere keeps
    them in ``out`` only."""
    import shutil

    parts, tail = out.resolve().parts, Path(spec.out).parts
    if not spec.metrics or len(parts) < len(tail) or tuple(parts[-len(tail):]) != tail:
        return
    root = Path(*parts[: -len(tail)])
    for m in spec.metrics:
        src = out / Path(m).name
        if src.is_file():
            (root / m).parent.mkdir(parents=True, exist_ok=True)
            tmp = (root / m).with_name(f".{Path(m).name}.tmp")
            shutil.copyfile(src, tmp)
            os.replace(tmp, root / m)


def with_section(params: Params, section: str, **changes: Any) -> Params:
    """``params`` with fields of one section replaced (CLI overrides; ``None`` = keep)."""
    cfg = getattr(params, section)
    fields = {k: v for k, v in changes.items() if v is not None}
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    return dataclasses.replace(params, **{section: dataclasses.replace(cfg, **fields)})
