"""The ``garmage`` command line.

``garmage ingest``   read a source into canonical garments (the ``ingest`` stage; ``dvc repro`` calls it)
``garmage inspect``  print one JSON summary of a garment file of any supported format
``garmage flow``     run the end-to-end Prefect flow once, or serve it on its cron schedule

Exit codes: 0 success; 1 a batch finished but some inputs failed (each reported on one stderr line);
2 bad usage, bad params or an unreadable input (one stderr line, no traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from garmage.config import SOURCES, ConfigError, Params, load_params


def _err(msg: str) -> None:
    print(f"garmage: {msg}", file=sys.stderr)


def _params(path: str | None) -> Params:
    if path is None:
        return load_params("params.yaml") if Path("params.yaml").exists() else Params()
    return load_params(path)


def garment_summary(g, path: Path, fmt: str) -> dict[str, Any]:
    xyz = np.concatenate([p.xyz for p in g.panels])
    return {
        "file": str(path),
        "format": fmt,
        "id": g.id,
        "panels": len(g.panels),
        "vertices": g.n_vertices,
        "faces": g.n_faces,
        "stitches": int(len(g.stitches)),
        "labels": g.labels,
        "panel_ids": [p.id for p in g.panels],
        "caption": g.meta.caption,
        "category": g.meta.category,
        "source": g.meta.source,
        "bbox_min_m": [round(float(x), 6) for x in xyz.min(0)],
        "bbox_max_m": [round(float(x), 6) for x in xyz.max(0)],
        "area_2d_m2": round(sum(p.area_2d for p in g.panels), 6),
        "area_3d_m2": round(sum(p.area_3d for p in g.panels), 6),
    }


def cmd_inspect(args: argparse.Namespace) -> int:
    from garmage.io import FormatError, detect_format, load_garment

    path = Path(args.path)
    try:
        fmt = detect_format(path)
        g = load_garment(path, edge_spacing=args.edge_spacing)
    except (FormatError, ValueError, OSError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        _err(msg if str(path) in msg else f"{path}: {msg}")
        return 2
    print(json.dumps(garment_summary(g, path, fmt), indent=None if args.compact else 2))
    return 0


def cmd_ingest(args: argparse.Namespace) -> int:
    from garmage.io import FormatError

    try:
        from tasks.runner import run_stage, with_ingest

        params = with_ingest(_params(args.params), source=args.source, input=args.input,
                             edge_spacing=args.edge_spacing, workers=args.workers)
        report = run_stage("ingest", params, args.out, log=not args.no_log)
    except (ConfigError, FormatError, ValueError) as e:
        _err(str(e).strip().splitlines()[0])
        return 2
    for f, msg in report.failures:
        _err(f"ingest: skipped {msg if f in msg else f + ': ' + msg}")
    fig = report.figures
    print(json.dumps({
        "stage": "ingest",
        "out": str(args.out),
        "garments": int(fig.get("garments", 0)),
        "failed": len(report.failures),
        "panels_mean": round(fig.get("panels_mean", 0.0), 3),
        "stitches_mean": round(fig.get("stitches_mean", 0.0), 3),
        "seconds": round(fig["seconds"], 3),
    }))
    return 1 if report.failures else 0


def cmd_flow(args: argparse.Namespace) -> int:
    if args.action == "run":
        from flows.pipeline import garmage_pipeline

        result = garmage_pipeline(params_path=args.params or "params.yaml", root=args.root)
        print(json.dumps(result, indent=2))
        return 0
    from flows.deploy import serve

    serve(params_path=args.params or "params.yaml", root=args.root)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="garmage", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("ingest", help="read a garment source into canonical garments")
    p.add_argument("--source", choices=SOURCES, help="source format (default: params.yaml ingest.source)")
    p.add_argument("--input", help="source folder or file (default: params.yaml ingest.input)")
    p.add_argument("--out", required=True, help="output folder (GarmageSet layout + sidecars + manifest)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.add_argument("--edge-spacing", type=float, help="GarmentCode edge discretisation, metres")
    p.add_argument("--workers", type=int, help="reader processes (0 = one per core)")
    p.add_argument("--no-log", action="store_true", help="do not log the run to MLflow")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("inspect", help="print a JSON summary of a garment file")
    p.add_argument("path")
    p.add_argument("--edge-spacing", type=float, default=0.01, help="GarmentCode edge discretisation, m")
    p.add_argument("--compact", action="store_true", help="one-line JSON")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("flow", help="run the end-to-end Prefect flow, or serve it on its schedule")
    p.add_argument("action", choices=("run", "serve"))
    p.add_argument("--params", help="params file (default: params.yaml)")
    p.add_argument("--root", default=".", help="repository root holding data/ (default: .)")
    p.set_defaults(func=cmd_flow)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
