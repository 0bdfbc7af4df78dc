"""The ``ingest`` stage: read a garment source into canonical garments.

Output (``data/garments/`` by default) is a GarmageSet-layout folder that the official tools can read::

    raw/<id>.obj       GarmageSet OBJ (mm, one g per panel, shared v/vt/vn index, l = stitch)
    raw/<id>.json      sidecar: labels, warp, category, attributes, caption, source
    captions.csv       uuid,text (no header)
    manifest.json      params, statistics, per-garment summary, failures, SHA-256 of every file

A file that cannot be read is reported (one line each) and skipped; the others are still written. Files
are read in parallel by a process pool (``workers``); results are collected in input order so the output
bytes do not depend on scheduling.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from garmage.config import IngestConfig, to_dict
from garmage.garment import LABELS
from garmage.io import read_source_file, source_captions, source_files
from garmage.io.garmageset import write_captions
from garmage.io.obj import FormatError, write_obj
from garmage.stages.common import StageReport, staged_output, write_manifest


def _read_one(args: tuple[str, str, dict[str, str], dict[str, Any]]) -> dict[str, Any]:
    source, path, captions, kw = args
    try:
        g = read_source_file(source, path, captions, **kw)
    except (FormatError, ValueError, OSError) as e:
        return {"file": path, "error": _one_line(e)}
    return {"file": path, "garment": g}


def _one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return msg[0] if msg else type(e).__name__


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


def ingest(cfg: IngestConfig, out: str | os.PathLike, input_path: str | os.PathLike | None = None) -> StageReport:
    """Read ``cfg.source`` at ``input_path`` (default ``cfg.input``) and write canonical garments to ``out``.

    Returns a :class:`StageReport`; ``report.failures`` lists ``(file, one-line error)`` for every file that
    could not be read. Raises :class:`FormatError` only when the source itself is missing or empty.
    """
    t0 = time.perf_counter()
    src = Path(input_path if input_path is not None else cfg.input)
    files = source_files(cfg.source, src)
    if not files:
        raise FormatError(f"{src}: no {cfg.source} garment files found")
    captions = source_captions(cfg.source, src)
    kw = {"edge_spacing": cfg.edge_spacing, "min_angle": cfg.min_angle, "max_panels": cfg.max_panels}
    workers = cfg.workers or (os.cpu_count() or 1)
    workers = max(1, min(workers, len(files)))
    jobs = [(cfg.source, str(f), captions, kw) for f in files]
    items: list[dict[str, Any]] = []
    failures: list[tuple[str, str]] = []
    seen: dict[str, str] = {}
    t_read = time.perf_counter()
    with staged_output(out) as tmp:
        if workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                results = pool.map(_read_one, jobs, chunksize=max(1, len(jobs) // (4 * workers)))
                results = list(results)
        else:
            results = [_read_one(j) for j in jobs]
        t_write = time.perf_counter()
        for r in results:
            if "error" in r:
                failures.append((r["file"], r["error"]))
                continue
            g = r["garment"]
            if g.id in seen:
                failures.append((r["file"], f"{r['file']}: duplicate garment id {g.id!r} (also {seen[g.id]})"))
                continue
            seen[g.id] = r["file"]
            write_obj(g, tmp / "raw" / f"{g.id}.obj")
            items.append(_summary(g))
        write_captions({it["id"]: it["caption"] for it in items}, tmp / "captions.csv")
        figures = corpus_statistics(items)
        figures["failed"] = float(len(failures))
        write_manifest(tmp, "ingest", {"input": str(src), **to_dict(cfg)}, figures, items, failures)
    dt = time.perf_counter() - t0
    timing = {
        "seconds": dt,
        "read_seconds": t_write - t_read,
        "write_seconds": time.perf_counter() - t_write,
        "garments_per_second": len(items) / dt if dt > 0 else 0.0,
        "workers": float(workers),
    }
    return StageReport("ingest", Path(out), {**figures, **timing}, failures, {"items": items})
