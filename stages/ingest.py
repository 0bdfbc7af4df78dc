"""The ``ingest`` stage: read a garment source into canonical garments.

Output (``data/garments/`` by default) is a GarmageSet-layout folder that the official tools can read::

    raw/<id>.obj       GarmageSet OBJ (mm, one g per panel, shared v/vt/vn index, l = stitch)
    raw/<id>.json      sidecar: labels, warp, category, attributes, caption, source
    captions.csv       uuid,text (no header)
    manifest.json      params, statistics, per-garment summary, failures, SHA-256 of every file

A file that cannot be read is reported (one line each, listed under ``failures`` in the manifest) and
skipped; the others are still written. The stage fails (and leaves ``out_dir`` as it was) only when more
than ``max_failure_fraction`` of the inputs failed. An IndexError/KeyError/TypeError/AttributeError raised
by this project's own code is a bug: it is re-raised, never counted as a bad input. Inputs are read
through :mod:`garmage.io.safe` (regular files only, at most ``max_file_mb``, coordinates within
``max_coordinate_m``). Files are read in parallel by a process pool (``workers``); results are collected in input order so the output
bytes do not depend on scheduling.
"""

from __future__ import annotations

import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from garmage.config import ConfigError, to_dict
from garmage.garment import LABELS
from garmage.io import read_source_file, source_captions_checked, source_files
from garmage.io.atomic import atomic_write_json
from garmage.io.garmageset import write_captions
from garmage.io.obj import FormatError, write_obj
from garmage.io.safe import child_path, read_limits
from garmage.split import stratified_split
from stages.common import (StageReport, check_failure_fraction, is_own_bug, one_line, staged_output,
                           write_manifest)


SOURCES = ("synthetic", "garmageset", "garmentcode", "glb")


@dataclass(frozen=True)
class IngestConfig:
    """Read a garment source into canonical garments (``data/garments/``).

    source : one of ``synthetic`` (the procedural corpus, the embedded default), ``garmageset`` (a ``raw/*.obj`` + ``captions.csv`` folder), ``garmentcode`` (a folder or
        file of GarmentCode JSON specifications), ``glb`` (GarmageSet GLB files).
    input : path of the source folder or file, relative to the repository root.
    edge_spacing : metres between points when discretising GarmentCode edges.
    min_angle : minimum triangle angle (degrees) for constrained Delaunay meshing of GarmentCode panels.
    max_panels : garments with more panels are rejected (the paper pads to 32).
    workers : processes used to read files in parallel (0 = one per core).
    n : garments of the procedural corpus (``source: synthetic``).
    seed : seed of the procedural corpus and of the stratified train/val/test split.
    particle_distance : mesh resolution of the procedural corpus in metres (0 = its CPU default).
    max_file_mb : the largest input file read, MiB (a larger one is a failed input).
    max_coordinate_m : the largest absolute 2D/3D coordinate accepted, metres (a garment is ~2 m across).
    max_failure_fraction : the stage fails when more than this fraction of its inputs failed (0 = any).
    """

    source: str = "synthetic"
    input: str = "garmage/data/garmentcode"
    edge_spacing: float = 0.01
    min_angle: float = 25.0
    max_panels: int = 32
    workers: int = 0
    n: int = 200
    seed: int = 0
    particle_distance: float = 0.0
    max_file_mb: float = 1024.0
    max_coordinate_m: float = 100.0
    max_failure_fraction: float = 0.25

    def __post_init__(self) -> None:
        if not 0 < self.max_file_mb <= 1 << 20:
            raise ConfigError(f"ingest.max_file_mb: must be in (0, 1048576], got {self.max_file_mb}")
        if not 0 < self.max_coordinate_m <= 1e4:
            raise ConfigError(f"ingest.max_coordinate_m: must be in (0, 10000], got {self.max_coordinate_m}")
        if not 0 <= self.max_failure_fraction <= 1:
            raise ConfigError(f"ingest.max_failure_fraction: must be in [0, 1], got {self.max_failure_fraction}")
        if self.n < 1:
            raise ConfigError(f"ingest.n: must be >= 1, got {self.n}")
        if self.particle_distance < 0:
            raise ConfigError(f"ingest.particle_distance: must be >= 0, got {self.particle_distance}")
        if self.source not in SOURCES:
            raise ConfigError(f"ingest.source: {self.source!r} is not one of {', '.join(SOURCES)}")
        if not self.edge_spacing > 0:
            raise ConfigError(f"ingest.edge_spacing: must be > 0, got {self.edge_spacing}")
        if not 0 < self.min_angle < 34:
            raise ConfigError(f"ingest.min_angle: must be in (0, 34) degrees, got {self.min_angle}")
        if not 1 <= self.max_panels <= 256:
            raise ConfigError(f"ingest.max_panels: must be in [1, 256], got {self.max_panels}")
        if self.workers < 0:
            raise ConfigError(f"ingest.workers: must be >= 0, got {self.workers}")




def _process_one(job: dict[str, Any]) -> dict[str, Any]:
    """Worker: read (or generate) one garment and write it to ``job["part"]``; return its summary.

    Garments never travel back to the parent process, so memory stays flat however large the corpus.
    """
    try:
        with read_limits(**job["limits"]):
            if job["source"] == "synthetic":
                from garmage.synthetic import generate_garment

                g = generate_garment(job["index"], job["seed"], **job["kw"])
            else:
                g = read_source_file(job["source"], job["file"], job["captions"], **job["kw"])
    except Exception as e:  # a bad input, unless our own code raised a bug type (then: re-raise)
        if is_own_bug(e):
            raise
        msg = one_line(e)
        return {"file": job["file"], "error": msg if msg.startswith(one_line(job["file"])) else
                f"{one_line(job['file'])}: {type(e).__name__}: {msg}"}
    write_obj(g, job["part"])
    return {"file": job["file"], "summary": _summary(g)}


def _summary(g) -> dict[str, Any]:
    return {
        "id": g.id,
        "panels": len(g.panels),
        "vertices": g.n_vertices,
        "faces": g.n_faces,
        "stitches": int(len(g.stitches)),
        "labels": g.labels,
        "category": g.meta.category,
        "caption": g.meta.caption,
        "source": g.meta.source,
    }


def corpus_statistics(items: list[dict[str, Any]]) -> dict[str, float]:
    """Per-corpus figures: counts, panels/stitches/vertices per garment (mean, std, min, max), labels."""
    fig: dict[str, float] = {"garments": float(len(items))}
    if not items:
        return fig
    for key in ("panels", "stitches", "vertices", "faces"):
        a = np.array([it[key] for it in items], dtype=np.float64)
        fig[f"{key}_mean"] = float(a.mean())
        fig[f"{key}_std"] = float(a.std())
        fig[f"{key}_min"] = float(a.min())
        fig[f"{key}_max"] = float(a.max())
    labels = [lab for it in items for lab in it["labels"]]
    for lab in LABELS:
        n = labels.count(lab)
        if n:
            fig[f"label_{lab}"] = float(n)
    cats = [it["category"] for it in items]
    for c in sorted(set(cats)):
        fig[f"category_{c}"] = float(cats.count(c))
    return fig


def _limits(cfg: IngestConfig) -> dict[str, Any]:
    return {"max_bytes": int(cfg.max_file_mb * (1 << 20)), "max_coordinate_m": cfg.max_coordinate_m}


def _jobs(cfg: IngestConfig, src: Path, parts: Path, warnings: list[tuple[str, str]]) -> list[dict[str, Any]]:
    lim = _limits(cfg)
    if cfg.source == "synthetic":
        kw = {} if cfg.particle_distance <= 0 else {"particle_distance": cfg.particle_distance}
        return [{"source": "synthetic", "file": f"synthetic:{cfg.seed}:{i}", "index": i, "seed": cfg.seed,
                 "kw": kw, "limits": lim, "part": str(parts / f"{i:07d}.obj")} for i in range(cfg.n)]
    files = source_files(cfg.source, src)
    if not files:
        raise FormatError(f"{src}: no {cfg.source} garment files found")
    with read_limits(**lim):
        captions, problems = source_captions_checked(cfg.source, src)
    warnings.extend(problems)
    kw = {"edge_spacing": cfg.edge_spacing, "min_angle": cfg.min_angle, "max_panels": cfg.max_panels}
    return [{"source": cfg.source, "file": str(f), "captions": captions, "kw": kw, "limits": lim,
             "part": str(parts / f"{k:07d}.obj")} for k, f in enumerate(files)]


def ingest(cfg: IngestConfig, out_dir: str | os.PathLike, input_path: str | os.PathLike | None = None) -> StageReport:
    """Read ``cfg.source`` at ``input_path`` (default ``cfg.input``), or generate the procedural corpus
    (``source: synthetic``), and write canonical garments plus a stratified ``split.json`` to ``out_dir``.

    Returns a :class:`StageReport`; ``report.failures`` lists ``(file, one-line error)`` for every input that
    could not be read, ``report.warnings`` the skipped ``captions.csv`` lines. Raises :class:`FormatError`
    when the source itself is missing or empty, :class:`~stages.common.OutputError` when ``out_dir`` is a
    file or a folder that is not a previous ingest output, and :class:`~stages.common.StageFailed` when more
    than ``cfg.max_failure_fraction`` of the inputs failed (``out_dir`` is then left as it was).
    """
    t0 = time.perf_counter()
    src = Path(input_path if input_path is not None else cfg.input)
    items: list[dict[str, Any]] = []
    failures: list[tuple[str, str]] = []
    warnings: list[tuple[str, str]] = []
    seen: dict[str, str] = {}
    out = out_dir
    with staged_output(out, "ingest") as tmp:
        parts = tmp / ".parts"
        parts.mkdir()
        (tmp / "raw").mkdir()
        jobs = _jobs(cfg, src, parts, warnings)
        workers = cfg.workers or (os.cpu_count() or 1)
        workers = max(1, min(workers, len(jobs)))
        if workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                results = pool.map(_process_one, jobs, chunksize=max(1, min(16, len(jobs) // (4 * workers))))
                for r, job in zip(results, jobs):
                    _collect(r, job, tmp, seen, items, failures)
        else:
            for job in jobs:
                _collect(_process_one(job), job, tmp, seen, items, failures)
        shutil.rmtree(parts)
        check_failure_fraction("ingest", len(jobs), failures, cfg.max_failure_fraction)
        write_captions({it["id"]: it["caption"] for it in items}, tmp / "captions.csv")
        split = stratified_split([it["id"] for it in items], [it["category"] for it in items], cfg.seed)
        atomic_write_json(tmp / "split.json", {s: [g for g in sorted(split) if split[g] == s]
                                               for s in ("train", "val", "test")})
        for it in items:
            it["split"] = split[it["id"]]
        figures = corpus_statistics(items)
        figures["failed"] = float(len(failures))
        params = {"input": str(src) if cfg.source != "synthetic" else "", **to_dict(cfg)}
        write_manifest(tmp, "ingest", params, figures, items, failures,
                       {"warnings": [{"file": f, "warning": w} for f, w in warnings]})
    dt = time.perf_counter() - t0
    timing = {
        "seconds": dt,
        "garments_per_second": len(items) / dt if dt > 0 else 0.0,
        "workers": float(workers),
    }
    return StageReport("ingest", Path(out), {**figures, **timing}, failures, {"items": items}, warnings)


def _collect(r: dict[str, Any], job: dict[str, Any], tmp: Path, seen: dict[str, str],
             items: list[dict[str, Any]], failures: list[tuple[str, str]]) -> None:
    """Move one worker's output into ``raw/<id>.obj`` (+ sidecar), in input order; reject duplicate ids."""
    if "error" in r:
        failures.append((r["file"], r["error"]))
        return
    summ = r["summary"]
    gid = summ["id"]
    part = Path(job["part"])
    if gid in seen:
        failures.append((r["file"], f"{one_line(r['file'])}: duplicate garment id {gid!r} (also "
                                    f"{one_line(seen[gid])})"))
        part.unlink(missing_ok=True)
        part.with_suffix(".json").unlink(missing_ok=True)
        return
    seen[gid] = r["file"]
    os.replace(part, child_path(tmp / "raw", gid, ".obj"))
    os.replace(part.with_suffix(".json"), child_path(tmp / "raw", gid, ".json"))
    items.append(summ)
