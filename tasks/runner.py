"""Run a pure stage and log it: the one path shared by the CLI, ``dvc repro`` and the Prefect flow."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

from garmage.config import Params, to_dict
from garmage.stages.common import MANIFEST, StageReport
from tasks.tracking import log_stage

Stage = Callable[..., StageReport]


def _ingest(params: Params, out: Path, **kw: Any) -> StageReport:
    from garmage.stages.ingest import ingest

    return ingest(params.ingest, out, kw.get("input_path"))


def _rasterize(params: Params, out: Path, **kw: Any) -> StageReport:
    from garmage.stages.rasterize import rasterize

    return rasterize(params.rasterize, kw["garments_dir"], out)


def _train_vae(params: Params, out: Path, **kw: Any) -> StageReport:
    from garmage.stages.train_vae import train_vae

    return train_vae(params.train_vae, kw["garmages_dir"], out)


def _encode(params: Params, out: Path, **kw: Any) -> StageReport:
    from garmage.stages.train_vae import encode

    return encode(params.encode, kw["vae_dir"], kw["garmages_dir"], out)


#: name -> (params section, function(params, out, **kw) -> StageReport); a stage without params names
#: a section that does not exist.
STAGES: dict[str, tuple[str, Stage]] = {
    "ingest": ("ingest", _ingest),
    "rasterize": ("rasterize", _rasterize),
    "train_vae": ("train_vae", _train_vae),
    "encode": ("encode", _encode),
}


def run_stage(name: str, params: Params, out: str | os.PathLike, *, log: bool = True, **kw: Any) -> StageReport:
    """Run stage ``name`` with its section of ``params`` into ``out`` and log params + figures to MLflow."""
    section, fn = STAGES[name]
    report = fn(params, Path(out), **kw)
    if log:
        cfg = getattr(params, section, None)
        logged = {**(to_dict(cfg) if cfg is not None else {}), **{k: str(v) for k, v in kw.items() if v is not None}}
        files = [Path(out) / MANIFEST, *map(Path, report.info.get("artifacts", []))]
        run_id = log_stage(name, logged, report.figures, files, params.tracking,
                           history=report.info.get("history"))
        report.info["mlflow_run_id"] = run_id
        if name == "train_vae":
            from tasks.tracking import register_vae

            report.info["registered"] = register_vae(report, logged, params.tracking)
    return report


def with_section(params: Params, section: str, **changes: Any) -> Params:
    """``params`` with fields of one section replaced (CLI overrides; ``None`` = keep)."""
    cfg = getattr(params, section)
    fields = {**to_dict(cfg), **{k: v for k, v in changes.items() if v is not None}}
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    return dataclasses.replace(params, **{section: type(cfg)(**fields)})
