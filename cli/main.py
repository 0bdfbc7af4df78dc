"""The ``garmage`` command line.

``garmage ingest``   read a source into canonical garments (the ``ingest`` stage)
``garmage inspect``  print one JSON summary of a garment file of any supported format
``garmage stage``    run one DAG stage as ``dvc repro`` does
``garmage dag``      print the DAG; ``--write`` regenerates ``dvc.yaml``, ``--check`` fails when it differs
``garmage params``   print a profile merged with the params file it extends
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

from garmage.config import ConfigError
from stages.common import one_line
from stages.ingest import SOURCES
from stages.params import Params, load_params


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
    if path.suffix.lower() == ".npz" or (path.is_dir() and (path / "index.json").is_file()):
        return _inspect_garmage(path, args)
    try:
        fmt = detect_format(path)
        g = load_garment(path, edge_spacing=args.edge_spacing)
    except (FormatError, ValueError, OSError) as e:
        msg = one_line(e)
        _err(msg if str(path) in msg else f"{path}: {msg}")
        return 2
    print(json.dumps(garment_summary(g, path, fmt), indent=None if args.compact else 2))
    return 0


def _inspect_garmage(path: Path, args: argparse.Namespace) -> int:
    """A per-garment Garmage export (``<id>.npz``), a shard, or a sharded dataset folder."""
    import zipfile

    try:
        if path.is_dir():
            from garmage.shards import summarize_dataset

            info = summarize_dataset(path)
        else:
            with zipfile.ZipFile(path) as z:
                is_shard = "__ids__.npy" in z.namelist()
            if is_shard:
                from garmage.shards import summarize_shard

                info = summarize_shard(path)
            else:
                from garmage.garmage_image import summarize_garmage_file

                info = summarize_garmage_file(path)
    except Exception as e:  # a corrupt archive surfaces as many exception types; report it on one line
        msg = one_line(e)
        _err(msg if str(path) in msg else f"{path}: not a readable Garmage file ({msg})")
        return 2
    print(json.dumps({"file": str(path), **info}, indent=None if args.compact else 2, default=str))
    return 0


def _garment_files(src: Path) -> list[Path]:
    """A garment file, or the garment files of a folder (``raw/`` of a canonical folder, sidecars skipped)."""
    if src.is_file():
        return [src]
    raw = src / "raw"
    base = raw if raw.is_dir() else src
    return sorted(p for p in base.iterdir() if p.suffix.lower() in (".obj", ".glb", ".gltf", ".json")
                  and not (p.suffix == ".json" and p.with_suffix(".obj").exists()))


def cmd_preview(args: argparse.Namespace) -> int:
    from garmage.io import FormatError, load_garment

    src = Path(args.path)
    if not src.exists():
        _err(f"{src}: no such file or folder")
        return 2
    garments, failed = [], 0
    for f in _garment_files(src)[: args.max]:
        try:
            garments.append(load_garment(f))
        except (FormatError, ValueError, OSError) as e:
            failed += 1
            _err(f"preview: skipped {one_line(e)}")
    if not garments:
        _err(f"{src}: no readable garments")
        return 2
    from garmage.render import contact_sheet

    out = contact_sheet(garments, args.out, cols=args.cols)
    print(json.dumps({"out": str(out), "garments": len(garments), "failed": failed}))
    return 1 if failed else 0


def cmd_rasterize(args: argparse.Namespace) -> int:
    """Per-garment export: ``<id>.npz`` (dims, bbox, images, labels, stitches, ...) for each input garment."""
    from garmage.garmage_image import save_garmage
    from garmage.rasterize import rasterize_garment
    from garmage.io import FormatError, load_garment

    try:
        cfg = _params(args.params).rasterize
    except ConfigError as e:
        _err(str(e))
        return 2
    res = args.resolution or cfg.resolution
    ss = args.supersample or cfg.supersample
    src = Path(args.input)
    if not src.exists():
        _err(f"{src}: no such file or folder")
        return 2
    files = _garment_files(src)
    if not files:
        _err(f"{src}: no garment files")
        return 2
    out = Path(args.out)
    failed = written = 0
    for f in files:
        try:
            g = load_garment(f)
            gm = rasterize_garment(g, resolution=res, supersample=ss, alpha=cfg.alpha)
            save_garmage(out / f"{g.id}.npz", gm)
            written += 1
        except (FormatError, ValueError, OSError, RuntimeError) as e:
            failed += 1
            msg = one_line(e)
            _err(f"rasterize: skipped {msg if str(f) in msg else f'{f}: {msg}'}")
    print(json.dumps({"out": str(out), "garments": written, "failed": failed, "resolution": res}))
    return 1 if failed else 0


def cmd_stage(args: argparse.Namespace) -> int:
    """Run one DAG stage as ``dvc repro`` does: params from params.yaml, logged to MLflow."""
    from garmage.io import FormatError
    from stages import registry
    from tasks.runner import run_stage, with_section

    name = args.name
    spec = registry.get(name)
    dst = args.out or spec.out
    try:
        params = _params(args.params)
        if args.device:
            if not hasattr(getattr(params, name), "device"):
                raise ConfigError(f"stage {name}: --device applies to stages with a device param only")
            params = with_section(params, name, device=args.device)
        kw = {k: str(Path(v)) for k, v in spec.resolved_inputs(params, ".").items()}
        if args.input:
            kw[spec.input_key] = args.input
        if args.vae and "vae_dir" in kw:
            kw["vae_dir"] = args.vae
        before = set(sys.modules)
        report = run_stage(name, params, dst, log=not args.no_log, **kw)
        _trace_imports(name, before)
    except (ConfigError, FormatError, ValueError, FileNotFoundError) as e:
        _err(one_line(e))
        return 2
    for f, msg in report.failures:
        _err(f"{name}: skipped {msg if f in msg else f + ': ' + msg}")
    fig = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in report.figures.items()
           if not k.startswith(("label_", "category_"))}
    extra = {"registered": report.info["registered"]} if "registered" in report.info else {}
    print(json.dumps({"stage": name, "out": str(dst), **fig, "failures": len(report.failures), **extra}, default=str))
    return 1 if report.failures else 0


def _trace_imports(stage: str, before: set[str]) -> None:
    """With ``$GARMAGE_TRACE_IMPORTS`` set to a folder, write the repository modules the stage run loaded
    (lazy imports included) to ``<folder>/<stage>.json``; a test compares them with the stage's code deps
    (what the stage module imports before it runs is in its static import closure by construction)."""
    import os

    folder = os.environ.get("GARMAGE_TRACE_IMPORTS")
    if not folder:
        return
    from stages.deps import CODE_PACKAGES

    mods = sorted(m for m in set(sys.modules) - before if m.split(".")[0] in CODE_PACKAGES)
    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / f"{stage}.json").write_text(json.dumps(mods))


def cmd_dag(args: argparse.Namespace) -> int:
    """Print the DAG; write or check ``dvc.yaml`` against the registry."""
    from stages import registry

    path = Path(args.dvc_yaml)
    text = registry.dvc_yaml_text()
    if args.write:
        from garmage.io.atomic import atomic_write_text

        atomic_write_text(path, text)
        print(f"wrote {path}")
        return 0
    if args.check:
        current = path.read_text(encoding="utf-8") if path.is_file() else ""
        if current != text:
            _err(f"{path} differs from stages/registry.py: run `garmage dag --write`")
            return 1
        print(f"{path} matches the registry ({len(registry.STAGES)} stages)")
        return 0
    print(registry.describe())
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    from stages.params import merged_yaml

    try:
        sys.stdout.write(merged_yaml(args.profile))
    except ConfigError as e:
        _err(one_line(e))
        return 2
    return 0


def cmd_ingest(args: argparse.Namespace) -> int:
    from garmage.io import FormatError

    try:
        from tasks.runner import run_stage, with_section

        params = with_section(_params(args.params), "ingest", source=args.source, input=args.input,
                              edge_spacing=args.edge_spacing, workers=args.workers, n=args.n, seed=args.seed,
                              particle_distance=args.particle_distance)
        report = run_stage("ingest", params, args.out, log=not args.no_log)
    except (ConfigError, FormatError, ValueError) as e:
        _err(one_line(e))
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


def cmd_generate(args: argparse.Namespace) -> int:
    """Garments for one prompt: ``OUT/<garment>/{garmage.npz, tokens.npz, preview.png}`` + ``OUT/index.json``."""
    prompt = (args.prompt or "").strip()
    if not prompt:
        _err("generate: --prompt is empty")
        return 2
    if args.n < 1:
        _err(f"generate: --n must be >= 1, got {args.n}")
        return 2
    if not 1 <= args.steps <= 1000:
        _err(f"generate: --steps must be in [1, 1000], got {args.steps}")
        return 2
    if args.guidance < 0:
        _err(f"generate: --guidance must be >= 0, got {args.guidance}")
        return 2
    import torch

    from garmage.io.atomic import atomic_write_json
    from stages.generate import GarmentGenerator, write_outputs

    torch.set_num_threads(args.threads) if args.threads else None
    model = Path(args.model)
    try:
        gen = GarmentGenerator.from_dirs(model / "dit", model / "vae")
        emb = gen.encode([prompt])
    except (FileNotFoundError, KeyError, ValueError, OSError, ImportError) as e:
        _err(f"generate: {one_line(e)}")
        return 2
    if bool(emb.truncated[0]):
        _err(f"generate: the prompt is longer than the text encoder takes ({gen.encoder.max_tokens} tokens): "
             f"truncated")
    out = Path(args.out)
    with torch.no_grad():
        items = write_outputs(out, gen, [prompt], args.n, [args.seed], args.steps, args.guidance)
    atomic_write_json(out / "index.json", {"garments": items, "steps": args.steps, "guidance": args.guidance,
                                           "sampler": "ddim", "model": str(model)})
    print(json.dumps({"out": str(out), "garments": len(items), "panels": [it["panels"] for it in items]}))
    return 0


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
    from stages.registry import STAGES
    ap = argparse.ArgumentParser(prog="garmage", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("ingest", help="read a garment source into canonical garments")
    p.add_argument("--source", choices=SOURCES, help="source format (default: params.yaml ingest.source)")
    p.add_argument("--input", help="source folder or file (default: params.yaml ingest.input)")
    p.add_argument("--out", required=True, help="output folder (GarmageSet layout + sidecars + manifest)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.add_argument("--edge-spacing", type=float, help="GarmentCode edge discretisation, metres")
    p.add_argument("--workers", type=int, help="reader processes (0 = one per core)")
    p.add_argument("--n", type=int, help="synthetic: number of garments")
    p.add_argument("--seed", type=int, help="synthetic: corpus seed (also seeds the split)")
    p.add_argument("--particle-distance", type=float, help="synthetic: mesh resolution in metres")
    p.add_argument("--no-log", action="store_true", help="do not log the run to MLflow")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("preview", help="contact sheet PNG: 3D drape on the avatar + flat pattern per garment")
    p.add_argument("path", help="a garment file, or a folder of garments (canonical raw/ too)")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--max", type=int, default=48, help="at most this many garments (default 48)")
    p.add_argument("--cols", type=int, default=6)
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("inspect", help="print a JSON summary of a garment file")
    p.add_argument("path")
    p.add_argument("--edge-spacing", type=float, default=0.01, help="GarmentCode edge discretisation, m")
    p.add_argument("--compact", action="store_true", help="one-line JSON")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("rasterize", help="export one Garmage .npz per garment (any supported format)")
    p.add_argument("--input", required=True, help="a garment file, or a folder of them (canonical raw/ too)")
    p.add_argument("--out", required=True, help="output folder for <id>.npz")
    p.add_argument("--resolution", type=int, help="image size R (default: params.yaml rasterize.resolution)")
    p.add_argument("--supersample", type=int, help="supersampling factor (default: params.yaml)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.set_defaults(func=cmd_rasterize)

    p = sub.add_parser("stage", help="run one pipeline stage as dvc repro does")
    p.add_argument("name", choices=[spec.name for spec in STAGES])
    p.add_argument("--input", help="override the stage's input folder")
    p.add_argument("--out", help="override the stage's output folder")
    p.add_argument("--vae", help="encode: the trained VAE folder (default: checkpoints/vae)")
    p.add_argument("--device", help="train_vae / encode: cpu, cuda, cuda:N or auto (default: params.yaml)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.add_argument("--no-log", action="store_true", help="do not log the run to MLflow")
    p.set_defaults(func=cmd_stage)

    p = sub.add_parser("dag", help="print the DAG; --write regenerates dvc.yaml, --check compares it")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="write dvc.yaml from stages/registry.py")
    g.add_argument("--check", action="store_true", help="exit 1 when dvc.yaml differs from the registry")
    p.add_argument("--dvc-yaml", default="dvc.yaml", help="path of dvc.yaml (default: ./dvc.yaml)")
    p.set_defaults(func=cmd_dag)

    p = sub.add_parser("params", help="print a profile merged with the params file it extends")
    p.add_argument("profile", help="e.g. profiles/paper.yaml (then: garmage params profiles/paper.yaml > params.yaml)")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("generate", help="garments from a text prompt with the trained DiT + VAE")
    p.add_argument("--prompt", required=True, help='e.g. "dress, a-line, mini length"')
    p.add_argument("--n", type=int, default=4, help="garments to generate (default 4)")
    p.add_argument("--seed", type=int, default=0, help="the same seed gives the same bytes (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--steps", type=int, default=50, help="DDIM steps K (default 50)")
    p.add_argument("--guidance", type=float, default=2.0, help="classifier-free guidance scale (default 2)")
    p.add_argument("--model", default="checkpoints", help="folder holding dit/ and vae/ (default: checkpoints)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    p.set_defaults(func=cmd_generate)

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
