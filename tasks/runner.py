"""Run a pure stage and log it: the one path shared by the CLI, ``dvc repro`` and the Prefect flow."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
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


@dataclass(frozen=True)
class StageSpec:
    """A stage of the DAG: its name (in :data:`tasks.runner.STAGES`), output folder and inputs."""

    name: str
    out: str
    #: (params, root) -> (input paths the stage reads, extra keyword arguments for the stage function)
    inputs: Callable[[Params, Path], tuple[list[str], dict[str, Any]]]
    #: the keyword argument that ``garmage stage NAME --input PATH`` replaces
    input_key: str = ""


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


#: The DAG in execution order, with the paths dvc.yaml names; the Prefect flow and ``garmage stage`` use it.
PIPELINE: list[StageSpec] = [
    StageSpec("ingest", "data/garments", _ingest_inputs, "input_path"),
    StageSpec("rasterize", "data/garmages", _rasterize_inputs, "garments_dir"),
    StageSpec("train_vae", "checkpoints/vae", _train_vae_inputs, "garmages_dir"),
    StageSpec("encode", "data/tokens", _encode_inputs, "garmages_dir"),
]
