"""The ``garmage`` command line.

``garmage ingest``   read a source into canonical garments (the ``ingest`` stage)
``garmage inspect``  print one JSON summary of a garment file of any supported format
``garmage stage``    run one DAG stage as ``dvc repro`` does
``garmage dag``      print the DAG; ``--write`` regenerates ``dvc.yaml``, ``--check`` fails when it differs
``garmage params``   print a profile merged with the params file it extends
``garmage flow``     run the end-to-end Prefect flow once, or serve it on its cron schedule
``garmage stitch``   predict the stitches of Garmage ``.npz`` files with the trained GarmageJigsaw
``garmage generate --pattern F`` the 3D garment of a flat pattern; ``garmage edit`` keep panels, regenerate the rest
``garmage generate`` garments from a prompt / sketch / point cloud: mesh, pattern, stitches, Garmage, preview
``garmage export``   a Garmage ``.npz`` -> garment files (OBJ + sidecar, GLB, GarmentCode JSON, USD)
``garmage drape``    drape any garment in the newton check: draped OBJ/GLB, before/after PNG, verdict
``garmage release``  build / check / register the shipped weights in ``release/``

Commands that need trained models take ``--model``, else this checkout's ``checkpoints/``, else the shipped
``release/`` (:func:`stages.release.resolve_model`), and say on one stderr line which when not given.

Exit codes: 0 success; 1 a batch finished but some inputs failed (each reported on one stderr line, the
good outputs written); 2 bad usage, bad params, an unreadable input, an output folder the command refuses
to replace, or a batch stage past its ``max_failure_fraction`` (one stderr line each, no traceback).
``garmage stage NAME`` (what ``dvc repro`` runs) exits 0 when its failed inputs stay within the stage's
``max_failure_fraction`` (they are still reported and listed in the manifest). A closed stdout (``garmage
inspect X | head``) ends the command quietly with exit 1. Every message is one line: control characters in
file names are escaped (``\n``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from garmage.config import ConfigError
from garmage.io.safe import printable
from stages.common import StageFailed, one_line
from stages.ingest import SOURCES
from stages.params import Params, load_params
from cli.common import _err, _finite, _named, _print_json, _ranged  # noqa: F401  (shared by every command)
from cli.contract import marker, refused, run_owned
from stages.generate import GENERATE_BATCH, MAX_GUIDANCE, MAX_N, MAX_SEED, MAX_STEPS


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``garmage: <command>: <problem>``, exit 2) and no usage dump."""

    def error(self, message: str):  # noqa: D401
        _err(f"{self.prog.removeprefix('garmage').strip() or 'usage'}: {message} (see {self.prog} --help)")
        raise SystemExit(2)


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
    except (FormatError, ValueError, OSError, RecursionError, MemoryError) as e:
        _err(_named(one_line(e), path))
        return 2
    _print_json(garment_summary(g, path, fmt), indent=None if args.compact else 2)
    return 0


def _inspect_garmage(path: Path, args: argparse.Namespace) -> int:
    """A per-garment Garmage export (``<id>.npz``), a shard, or a sharded dataset folder."""
    import zipfile

    from garmage.io.safe import check_regular

    try:
        if not path.is_dir():
            check_regular(path)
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
        _err(msg if printable(path) in msg else f"{printable(path)}: not a readable Garmage file ({msg})")
        return 2
    _print_json({"file": str(path), **info}, indent=None if args.compact else 2)
    return 0


def _garment_files(src: Path) -> list[Path]:
    """A garment file, or the garment files of a folder (``raw/`` of a canonical folder, sidecars skipped)."""
    if not src.is_dir():
        return [src]  # a file, or a FIFO/device the reader refuses with its own line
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
            _err(f"preview: skipped {_named(one_line(e), f)}")
    if not garments:
        _err(f"{src}: no readable garments")
        return 2
    from garmage.render import contact_sheet

    out = contact_sheet(garments, args.out, cols=args.cols)
    _print_json({"out": str(out), "garments": len(garments), "failed": failed})
    return 1 if failed else 0


def cmd_rasterize(args: argparse.Namespace) -> int:
    """Per-garment export: ``<id>.npz`` (dims, bbox, images, labels, stitches, ...) for each input garment.

    Each garment is written to ``OUT/<id>.npz`` (the id is a checked file-name component, so nothing lands
    outside OUT). A second input with the id of an earlier one is a failure (reported, not written): the
    first one wins, nothing is overwritten silently."""
    from garmage.garmage_image import save_garmage
    from garmage.rasterize import rasterize_garment
    from garmage.io import FormatError, load_garment
    from garmage.io.safe import child_path
    from stages.common import is_own_bug
    from stages.rasterize import MAX_RASTER

    try:
        cfg = _params(args.params).rasterize
    except ConfigError as e:
        _err(one_line(e))
        return 2
    res = args.resolution if args.resolution is not None else cfg.resolution
    ss = args.supersample if args.supersample is not None else cfg.supersample
    if res * ss > MAX_RASTER:
        _err(f"rasterize: --resolution * --supersample must be <= {MAX_RASTER}, got {res} * {ss}")
        return 2
    src = Path(args.input)
    if not os.path.lexists(src):
        _err(f"{src}: no such file or folder")
        return 2
    try:
        files = _garment_files(src)
    except OSError as e:
        _err(f"{src}: cannot list ({e.strerror})")
        return 2
    if not files:
        _err(f"{src}: no garment files")
        return 2
    out = Path(args.out)
    if os.path.lexists(out) and not out.is_dir():
        _err(f"{out}: exists and is not a folder")
        return 2
    failed = written = 0
    seen: dict[str, Path] = {}
    for f in files:
        try:
            g = load_garment(f)
            if g.id in seen:
                raise FormatError(f"{f}: duplicate garment id {g.id!r} (also {seen[g.id]}); not written")
            gm = rasterize_garment(g, resolution=res, supersample=ss, alpha=cfg.alpha)
            save_garmage(child_path(out, g.id, ".npz"), gm)
            seen[g.id] = f
            written += 1
        except Exception as e:  # a bad input, unless our own code raised a bug type
            if is_own_bug(e):
                raise
            failed += 1
            _err(f"rasterize: skipped {_named(one_line(e), f)}")
    _print_json({"out": str(out), "garments": written, "failed": failed, "resolution": res})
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
    except StageFailed as e:
        _report_failures(name, e.failures)
        _err(one_line(e))
        return 2
    except (ConfigError, FormatError, ValueError, FileNotFoundError) as e:
        _err(one_line(e))
        return 2
    _report_failures(name, report.failures, report.warnings)
    fig = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in report.figures.items()
           if not k.startswith(("label_", "category_"))}
    extra = {"registered": report.info["registered"]} if "registered" in report.info else {}
    _print_json({"stage": name, "out": str(dst), **fig, "failures": len(report.failures), **extra})
    return 0  # failures within the stage's max_failure_fraction: reported, listed in the manifest


def _report_failures(name: str, failures, warnings=()) -> None:
    for f, msg in failures:
        _err(f"{name}: skipped {_named(msg, f)}")
    for f, msg in warnings:
        _err(f"{name}: warning: {_named(msg, f)}")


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
                              particle_distance=args.particle_distance,
                              max_failure_fraction=args.max_failure_fraction, max_file_mb=args.max_file_mb,
                              max_coordinate_m=args.max_coordinate_m)
        report = run_stage("ingest", params, args.out, log=not args.no_log)
    except StageFailed as e:
        _report_failures("ingest", e.failures)
        _err(one_line(e))
        return 2
    except (ConfigError, FormatError, ValueError) as e:
        _err(one_line(e))
        return 2
    _report_failures("ingest", report.failures, report.warnings)
    fig = report.figures
    _print_json({
        "stage": "ingest",
        "out": str(args.out),
        "garments": int(fig.get("garments", 0)),
        "failed": len(report.failures),
        "panels_mean": round(fig.get("panels_mean", 0.0), 3),
        "stitches_mean": round(fig.get("stitches_mean", 0.0), 3),
        "seconds": round(fig["seconds"], 3),
    })
    return 1 if report.failures else 0


def cmd_generate(args: argparse.Namespace) -> int:
    """Garments from a prompt, a sketch, a point cloud and/or a flat pattern: ``OUT/<garment>/{garment.obj,
    garment.json, garment.glb, pattern.json, garmage.npz, tokens.npz, preview.png}`` + ``OUT/index.json`` +
    ``OUT/manifest.json`` (a garment that cannot be post-processed is listed with its error; exit 1 then).
    OUT follows :mod:`cli.contract` (checked before any model is loaded); the garments are sampled in
    batches of :data:`stages.generate.GENERATE_BATCH`, each written before the next."""
    if getattr(args, "pattern", None):
        return cmd_generate_pattern(args)
    prompt = None if args.prompt is None else args.prompt.strip()
    if prompt is not None and not prompt:
        _err("generate: --prompt is empty")
        return 2
    if prompt is None and args.sketch is None and args.points is None:
        _err("generate: give --prompt, --sketch and/or --points")
        return 2
    from garmage.io.inputs import check_points_file, check_sketch_file

    try:                                             # the condition files' limits, before any model is loaded
        check_sketch_file(args.sketch) if args.sketch is not None else None
        check_points_file(args.points) if args.points is not None else None
    except ValueError as e:
        _err(f"generate: {one_line(e)}")
        return 2
    if refused(args.out, "generate", (args.sketch, args.points, args.model, args.jigsaw)) or \
            not _resolve_model(args, "generate"):
        return 2
    model = Path(args.model)

    def work(tmp: Path, stdout):
        import torch

        from stages.generate import GarmentGenerator, write_conditioned, write_outputs

        torch.set_num_threads(args.threads) if args.threads else None
        outputs = _garment_outputs(args, "generate")
        if outputs is None:
            return 2, None, {}
        stitcher, export, formats = outputs
        try:
            gen = GarmentGenerator.from_dirs(model / "dit", model / "vae")
            cond = gen.condition(prompt, args.sketch, args.points)      # every input checked before writing
        except (FileNotFoundError, KeyError, ValueError, OSError, ImportError, RuntimeError) as e:
            _err(f"generate: {one_line(e)}")
            return 2, None, {}
        if cond[2]:
            _err(f"generate: the prompt is longer than the DiT takes ({gen.text_length} tokens): truncated")
        with torch.no_grad():
            if args.sketch is None and args.points is None:
                items = write_outputs(tmp, gen, [prompt], args.n, [args.seed], args.steps, args.guidance,
                                      stitcher=stitcher, export=export, formats=formats)
            else:
                items = write_conditioned(tmp, gen, args.n, args.seed, args.steps, args.guidance, prompt=prompt,
                                          sketch=args.sketch, points=args.points, stitcher=stitcher, export=export,
                                          formats=formats)
        return _generated(tmp, args, items, "generate", {"model": str(model)},
                          {"prompt": prompt, "sketch": args.sketch, "points": args.points})

    return run_owned(args.out, "generate", (args.sketch, args.points, args.model, args.jigsaw), work)


def _generated(tmp: Path, args: argparse.Namespace, items: list[dict[str, Any]], cmd: str, index: dict[str, Any],
               params: dict[str, Any], extra: dict[str, Any] | None = None):
    """``index.json`` of a generating command, its failures on stderr, and ``(rc, stdout JSON, manifest)``
    for :func:`cli.contract.run_owned`."""
    from garmage.io.atomic import atomic_write_json
    from stages.generate import index_items

    atomic_write_json(tmp / "index.json", {"garments": index_items(items), "steps": args.steps,
                                           "guidance": args.guidance, "sampler": "ddim", **index})
    failures = [(it["id"], it["error"]) for it in items if it["error"]]
    for gid, msg in failures:
        _err(f"{cmd}: {gid}: {msg}")
    res = {"out": str(args.out), "garments": len(items), "panels": [it["panels"] for it in items],
           "stitches": [it.get("garment_stitches", 0) for it in items], "failed": len(failures),
           "seconds": [it.get("seconds", {}) for it in items], **(extra or {})}
    man = {"params": {**params, "n": getattr(args, "n", 1), "seed": args.seed, "steps": args.steps,
                      "guidance": args.guidance, "formats": args.formats, "particle_distance": args.particle_distance,
                      "min_angle": args.min_angle, **index},
           "figures": {"garments": len(items), "failed": len(failures)},
           "items": [{"id": it["id"], "panels": it["panels"]} for it in items], "failures": failures}
    return (1 if failures else 0), res, man


def _npz_inputs(src: Path) -> list[Path] | None:
    """A Garmage ``.npz`` or the ``.npz`` files of a folder; None (after one stderr line) when there is none."""
    if not src.exists():
        _err(f"{src}: no such file or folder")
        return None
    files = sorted(src.glob("*.npz")) if src.is_dir() else [src]
    if not files:
        _err(f"{src}: no .npz Garmages")
        return None
    return files


def cmd_export(args: argparse.Namespace) -> int:
    """A Garmage ``.npz`` (or a folder of them) -> garment files: ``OUT/`` (``OUT/<stem>/`` for a folder)
    with the ``--format`` files and ``manifest.json``; stitches from the file, or predicted with ``--stitch``.
    OUT follows :mod:`cli.contract`; every input through :func:`garmage.garmage_image.load_garmage`'s checks."""
    from garmage.export import ExportConfig, parse_formats

    try:
        formats = parse_formats(args.format)
        cfg = ExportConfig(particle_distance=args.particle_distance, min_angle=args.min_angle, alpha=args.alpha)
    except ValueError as e:
        _err(f"export: {one_line(e)}")
        return 2
    src, out = Path(args.input), Path(args.out)
    files = _npz_inputs(src)
    if files is None:
        return 2
    batch = src.is_dir()
    if refused(out, "export", (*files, args.model)):
        return 2
    if args.stitch and args.model is None:
        if not _resolve_model(args, "export", ("jigsaw",)):
            return 2
        args.model = str(Path(args.model) / "jigsaw")

    def work(tmp: Path, stdout):
        from garmage.export import export_garmage, summary
        from garmage.garmage_image import load_garmage
        from stages.common import is_own_bug

        stitcher = None
        if args.stitch:
            from stages.generate import Stitcher

            try:
                stitcher = Stitcher.from_dir(args.model)
            except (OSError, KeyError, ValueError, RuntimeError) as e:
                _err(f"export: {args.model}: cannot load the GarmageJigsaw checkpoint ({one_line(e)})")
                return 2, None, {}
        rows, failures = [], []
        for f in files:
            rel = Path(f.stem) if batch else Path(".")
            try:
                g = load_garmage(f)
                st = prob = None
                if stitcher is not None:
                    st, prob = stitcher.predict(g.images, g.bbox)
                else:
                    with np.load(f, allow_pickle=False) as z:
                        prob = z["stitch_prob"] if "stitch_prob" in z.files else None
                res = export_garmage(g, tmp / rel, stitches=st, stitch_prob=prob, formats=formats, cfg=cfg,
                                     title=g.caption or g.id)
                rows.append({"input": str(f), "out": str(out / rel) if batch else str(out), "files": res.files,
                             "stitches_from": "jigsaw" if stitcher is not None else "file", **summary(res)})
            except Exception as e:  # noqa: BLE001 — a bad input is one line, never a traceback
                if is_own_bug(e):
                    raise
                failures.append((str(f), one_line(e)))
                _err(f"export: {_named(one_line(e), f)}")
        if not batch and failures:
            return 2, None, {}
        man = {"params": {"input": str(src), "format": list(formats), "stitch": bool(args.stitch),
                          "model": args.model if args.stitch else None, "particle_distance": args.particle_distance,
                          "min_angle": args.min_angle, "alpha": args.alpha},
               "figures": {"garments": len(rows), "failed": len(failures)},
               "items": [{"input": r["input"], "files": r["files"]} for r in rows], "failures": failures}
        res = {"out": str(out), "garments": len(rows), "failed": len(failures), "rows": rows} if batch else rows[0]
        return (1 if failures else 0), res, man

    return run_owned(out, "export", (*files, args.model if args.stitch else None), work)


def _garment_outputs(args: argparse.Namespace, cmd: str):
    """``(stitcher, export config, formats)`` of the garment files a generating command writes (the Jigsaw of
    ``--jigsaw`` or ``MODEL/jigsaw``); None after one stderr line when an option or the Jigsaw is bad."""
    from garmage.export import ExportConfig, parse_formats
    from stages.generate import Stitcher

    try:
        formats = parse_formats(f"{args.formats},npz")
        export = ExportConfig(particle_distance=args.particle_distance, min_angle=args.min_angle, alpha="soft")
        stitcher = Stitcher.from_dir(Path(args.jigsaw) if args.jigsaw else Path(args.model) / "jigsaw")
    except (FileNotFoundError, KeyError, ValueError, OSError, RuntimeError) as e:
        _err(f"{cmd}: {one_line(e)}")
        return None
    return stitcher, export, formats


def _add_garment_output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jigsaw", help="train_jigsaw output folder (default: MODEL/jigsaw)")
    p.add_argument("--particle-distance", type=_ranged(float, 0.001, 0.1), default=0.01,
                   help="garment mesh: boundary spacing / triangle edge, m, in [0.001, 0.1] (default 0.01; paper 0.006)")
    p.add_argument("--min-angle", type=_ranged(float, 0.0, 34.0), default=25.0, help="Delaunay quality bound, degrees")
    p.add_argument("--formats", default="obj,glb,json,png",
                   help="files per garment, comma-separated from obj,glb,json,usd,png (garmage.npz always)")


def _resolve_model(args: argparse.Namespace, cmd: str, parts: tuple[str, ...] | None = None) -> bool:
    """Set ``args.model`` to the model folder ``cmd`` uses (``--model``, else ``checkpoints/``, else
    ``release/``: :func:`cli.models.model_root`); False after one stderr line when there is none."""
    from cli.models import model_root

    if parts is None:
        parts = ("dit", "vae") + (() if getattr(args, "jigsaw", None) else ("jigsaw",))
    root = model_root(args.model, cmd, parts)
    if root is None:
        return False
    args.model = str(root)
    return True


def _load_generator(model: Path, cmd: str, dit: str | None = None):
    from stages.generate import GarmentGenerator

    try:
        return GarmentGenerator.from_dirs(Path(dit) if dit else model / "dit", model / "vae")
    except (FileNotFoundError, KeyError, ValueError, OSError, ImportError) as e:
        _err(f"{cmd}: {one_line(e)}")
        return None


def cmd_generate_pattern(args: argparse.Namespace) -> int:
    """``generate --pattern F``: the garment of a flat pattern (D, silhouettes known; B generated); OUT as
    :func:`cmd_generate`."""
    from garmage.io.flat_pattern import read_flat_pattern
    from garmage.io.obj import FormatError

    try:
        pattern = read_flat_pattern(args.pattern)
    except (FormatError, OSError, ValueError, RecursionError, MemoryError) as e:
        _err(_named(one_line(e), args.pattern))
        return 2
    if refused(args.out, "generate", (args.pattern, args.model, args.jigsaw)) or not _resolve_model(args, "generate"):
        return 2

    def work(tmp: Path, stdout):
        import torch

        from stages.pattern import write_pattern_outputs

        torch.set_num_threads(args.threads) if args.threads else None
        gen = _load_generator(Path(args.model), "generate", getattr(args, "pattern_dit", None))
        outputs = _garment_outputs(args, "generate") if gen is not None else None
        if outputs is None:
            return 2, None, {}
        stitcher, export, formats = outputs
        prompt = (args.prompt or "").strip() or None
        try:
            items = write_pattern_outputs(tmp, gen, pattern, prompt, args.n, args.seed, args.steps, args.guidance,
                                          stitcher=stitcher, export=export, formats=formats)
        except ValueError as e:
            _err(f"generate: {_named(one_line(e), args.pattern)}")
            return 2, None, {}
        return _generated(tmp, args, items, "generate", {"model": str(args.model), "pattern": str(args.pattern)},
                          {"prompt": prompt, "pattern_dit": getattr(args, "pattern_dit", None)},
                          extra={"pattern": str(args.pattern)})

    return run_owned(args.out, "generate", (args.pattern, args.model, args.jigsaw, getattr(args, "pattern_dit", None)),
                     work)


def cmd_pattern_dit(args: argparse.Namespace) -> int:
    """``pattern-dit``: fine-tune the DiT into B | clean (D, Z) on a Garmage dataset's train split."""
    import time

    import torch

    from models.train import TrainConfig
    from stages.pattern import dataset_training_data, finetune_known, save_pattern_dit

    torch.set_num_threads(args.threads) if args.threads else None
    gen = _load_generator(Path(args.model), "pattern-dit")
    if gen is None:
        return 2
    try:
        data = dataset_training_data(gen, args.garmages, args.text or None)
    except (OSError, ValueError, KeyError) as e:
        _err(f"pattern-dit: {_named(one_line(e), args.garmages)}")
        return 2
    t = time.perf_counter()
    cfg = TrainConfig(steps=args.steps, max_seconds=args.seconds, lr=args.lr, batch_size=32, warmup_steps=20,
                      ema_decay=0.0, precision="fp32", progress=False, val_every=0, checkpoint_every=0, seed=args.seed)
    model, res = finetune_known(gen, data, cfg, warn=lambda m: _err(f"pattern-dit: {one_line(m)}"))
    info = {"seconds": args.seconds, "steps": args.steps, "lr": args.lr, "garments": int(len(data["tokens"])),
            "text": args.text or None, "edit_prob": 0.5 if args.text else 0.0,
            "from": str(Path(args.model) / "dit"), "dataset": str(args.garmages), "seed": args.seed}
    save_pattern_dit(gen, model, Path(args.model) / "dit", args.out, info)
    print(json.dumps({"out": str(args.out), "garments": info["garments"], "steps": int(res.step),
                      "seconds": round(time.perf_counter() - t, 1)}))
    return 0


def cmd_edit(args: argparse.Namespace) -> int:
    """``edit --garment G.npz --prompt P [--keep 0,3]``: keep panels, regenerate the rest for the new prompt
    (``OUT/<garment>/`` + ``index.json`` + ``manifest.json``; OUT as :func:`cmd_generate`)."""
    prompt = (args.prompt or "").strip()
    if not prompt:
        _err("edit: --prompt is empty")
        return 2
    from garmage.io.garmage_npz import read_garmage_arrays
    from stages.pattern import parse_keep

    try:
        keep = parse_keep(args.keep)
    except ValueError as e:
        _err(f"edit: {one_line(e)}")
        return 2
    src = Path(args.garment)
    try:
        read_garmage_arrays(src)                    # the one Garmage validation, before any model is loaded
    except ValueError as e:
        _err(f"edit: {_named(one_line(e), src)}")
        return 2
    if refused(args.out, "edit", (src, src.parent / "tokens.npz", args.model, args.jigsaw)) or \
            not _resolve_model(args, "edit"):
        return 2

    def work(tmp: Path, stdout):
        import torch

        from stages.pattern import write_edit_outputs

        torch.set_num_threads(args.threads) if args.threads else None
        gen = _load_generator(Path(args.model), "edit")
        outputs = _garment_outputs(args, "edit") if gen is not None else None
        if outputs is None:
            return 2, None, {}
        stitcher, export, formats = outputs
        try:
            item = write_edit_outputs(tmp, gen, src, prompt, keep, args.seed, args.steps, args.guidance, tol=args.tol,
                                      stitcher=stitcher, export=export, formats=formats)
        except (ValueError, OSError, KeyError) as e:
            _err(f"edit: {_named(one_line(e), src)}")
            return 2, None, {}
        rc, _, man = _generated(tmp, args, [item], "edit", {"model": str(args.model)},
                                {"garment": str(src), "prompt": prompt, "keep": args.keep, "tol": args.tol})
        return rc, {"out": str(args.out), "garment": item["id"], "panels": item["panels"],
                    "kept": item["kept_panels"]}, man

    return run_owned(args.out, "edit", (src, src.parent / "tokens.npz", args.model, args.jigsaw), work)


def cmd_warm_up(args: argparse.Namespace) -> int:
    """Compile the drape check's kernels into the state folder's caches (``scripts/setup.sh`` runs it)."""
    import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the state folder)
    from stages.simulate import warm_kernels

    try:
        cfg = _params(args.params).simulate
        seconds = warm_kernels(cfg)
    except (ConfigError, ValueError, RuntimeError, ImportError, OSError) as e:
        _err(f"warm-up: {one_line(e)}")
        return 2
    _print_json({"warm_up_seconds": round(seconds, 1), "warp_cache": os.environ.get("WARP_CACHE_PATH", "")})
    return 0


def cmd_flow(args: argparse.Namespace) -> int:
    if args.action == "run":
        from flows.pipeline import garmage_pipeline

        result = garmage_pipeline(params_path=args.params or "params.yaml", root=args.root)
        _print_json(result, indent=2)
        return 0
    from flows.deploy import serve

    serve(params_path=args.params or "params.yaml", root=args.root)
    return 0


def cmd_stitch(args: argparse.Namespace) -> int:
    """``--input`` a Garmage ``.npz`` (or a folder of them) -> the same file(s) under ``--out`` with predicted
    ``stitches (M, 2, 2)`` (panel–pixel domain) and ``stitch_prob (M,)``; stored stitches are ignored.
    A folder OUT follows :mod:`cli.contract`; a file OUT is new or a previous stitch output, never the input."""
    import dataclasses
    import time

    from garmage.garmage_image import load_garmage, save_garmage
    from stages.train_jigsaw import load_jigsaw, stitch_garmage

    src, out = Path(args.input), Path(args.out)
    files = _npz_inputs(src)
    if files is None:
        return 2
    batch = src.is_dir()
    if refused(out, "stitch", (src, args.model), file=not batch):
        return 2
    if args.model is None:
        if not _resolve_model(args, "stitch", ("jigsaw",)):
            return 2
        args.model = str(Path(args.model) / "jigsaw")
    mdir = Path(args.model)
    if not batch and refused(out, "stitch", (src, mdir), file=True):
        return 2

    def work(dst_root: Path, stdout):
        try:
            model = load_jigsaw(mdir)
        except (OSError, KeyError, ValueError, RuntimeError, json.JSONDecodeError) as e:
            _err(f"{mdir}: cannot load the GarmageJigsaw checkpoint ({one_line(e)})")
            return 2, None, {}
        from models.jigsaw import StitchDecodeConfig
        from stages.train_jigsaw import decode_config

        k = args.min_pair_points if args.min_pair_points is not None else decode_config(mdir).min_pair_points
        decode = StitchDecodeConfig(cls_threshold=args.cls_threshold, method=args.method, min_prob=args.min_prob,
                                    max_length=args.max_length or None, min_pair_points=k)
        failures, written, stitches, seconds = [], 0, 0, []
        for f in files:
            dst = dst_root / f.name if batch else out
            try:
                g = load_garmage(f)
                t = time.perf_counter()
                st, prob, _ = stitch_garmage(model, g.images, g.bbox, decode, spacing=args.spacing,
                                             threshold=args.threshold, smooth_px=args.smooth_px, device=args.device)
                seconds.append(time.perf_counter() - t)
                save_garmage(dst, dataclasses.replace(g, stitches=st), extra={"stitch_prob": prob, **marker("stitch")})
                written += 1
                stitches += len(st)
            except Exception as e:  # noqa: BLE001 — any unreadable input is one line, never a traceback
                msg = one_line(e)
                failures.append((str(f), msg))
                _err(f"stitch: {msg if str(f) in msg else f'{f}: {msg}'}")
        if not batch and failures:
            return 2, None, {}
        res = {"out": str(out), "garmages": written, "failed": len(failures), "stitches": stitches,
               "seconds_per_garmage": round(float(np.mean(seconds)), 4) if seconds else None}
        man = {"params": {"input": str(src), "model": str(mdir), "spacing": args.spacing, "threshold": args.threshold,
                          "smooth_px": args.smooth_px, "cls_threshold": args.cls_threshold, "method": args.method,
                          "min_prob": args.min_prob, "max_length": args.max_length, "min_pair_points": k},
               "figures": {"garmages": written, "failed": len(failures), "stitches": stitches}, "failures": failures}
        return (1 if failures else 0), res, man

    if batch:
        return run_owned(out, "stitch", (src, mdir), work)
    from cli.common import json_stdout

    with json_stdout() as stdout:
        rc, res, _ = work(out.parent, stdout)
        if res is not None:
            _print_json(res, file=stdout)
    return rc


_MODEL_HELP = ("folder holding dit/, vae/ and jigsaw/ (default: this checkout's trained checkpoints/ when complete, "
               "else the shipped release/; the choice is printed on stderr)")


def _add_sampling_args(p: argparse.ArgumentParser) -> None:
    """--steps, --guidance, --model, the garment-output options and --threads of generate / edit."""
    p.add_argument("--steps", type=_ranged(int, 1, MAX_STEPS), default=50, help=f"DDIM steps K in [1, {MAX_STEPS}] (default 50)")
    p.add_argument("--guidance", type=_ranged(float, 0.0, MAX_GUIDANCE), default=2.0,
                   help=f"classifier-free guidance scale, in [0, {MAX_GUIDANCE:g}] (default 2)")
    p.add_argument("--model", default=None, help=_MODEL_HELP)
    _add_garment_output_args(p)
    p.add_argument("--threads", type=_ranged(int, 0, 1024), default=0, help="torch threads (0 = torch default)")


def build_parser() -> argparse.ArgumentParser:
    from stages.registry import STAGES
    ap = _Parser(prog="garmage", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    frac = _ranged(float, 0.0, 1.0)

    p = sub.add_parser("ingest", help="read a garment source into canonical garments")
    p.add_argument("--source", choices=SOURCES, help="source format (default: params.yaml ingest.source)")
    p.add_argument("--input", help="source folder or file (default: params.yaml ingest.input)")
    p.add_argument("--out", required=True, help="output folder (GarmageSet layout + sidecars + manifest)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.add_argument("--edge-spacing", type=_ranged(float, 0.0, 1.0, lo_open=True),
                   help="GarmentCode edge discretisation, metres, in (0, 1]")
    p.add_argument("--workers", type=_ranged(int, 0, 1024), help="reader processes (0 = one per core)")
    p.add_argument("--n", type=_ranged(int, 1, 10_000_000), help="synthetic: number of garments")
    p.add_argument("--seed", type=_ranged(int, 0, 2**32 - 1), help="synthetic: corpus seed (also seeds the split)")
    p.add_argument("--particle-distance", type=_ranged(float, 0.0, 1.0),
                   help="synthetic: mesh resolution in metres, in [0, 1] (0 = default)")
    p.add_argument("--max-failure-fraction", type=frac,
                   help="fail (output untouched) when more than this fraction of inputs fail, in [0, 1]")
    p.add_argument("--max-file-mb", type=_ranged(float, 0.0, 1 << 20, lo_open=True),
                   help="largest input file read, MiB (default: params.yaml ingest.max_file_mb)")
    p.add_argument("--max-coordinate-m", type=_ranged(float, 0.0, 1e4, lo_open=True),
                   help="largest absolute coordinate accepted, metres (default: params.yaml)")
    p.add_argument("--no-log", action="store_true", help="do not log the run to MLflow")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("preview", help="contact sheet PNG: 3D drape on the avatar + flat pattern per garment")
    p.add_argument("path", help="a garment file, or a folder of garments (canonical raw/ too)")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--max", type=_ranged(int, 1, 10_000), default=48, help="at most this many garments (default 48)")
    p.add_argument("--cols", type=_ranged(int, 1, 100), default=6)
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("inspect", help="print a JSON summary of a garment file")
    p.add_argument("path")
    p.add_argument("--edge-spacing", type=_ranged(float, 0.0, 1.0, lo_open=True), default=0.01,
                   help="GarmentCode edge discretisation, m, in (0, 1]")
    p.add_argument("--compact", action="store_true", help="one-line JSON")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("rasterize", help="export one Garmage .npz per garment (any supported format)")
    p.add_argument("--input", required=True, help="a garment file, or a folder of them (canonical raw/ too)")
    p.add_argument("--out", required=True, help="output folder for <id>.npz")
    p.add_argument("--resolution", type=_ranged(int, 8, 4096),
                   help="image size R in [8, 4096] (default: params.yaml rasterize.resolution)")
    p.add_argument("--supersample", type=_ranged(int, 1, 16),
                   help="supersampling factor in [1, 16] (default: params.yaml); R * supersample <= 8192")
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

    p = sub.add_parser("generate", help="garments from a prompt, a line-art sketch, a point cloud and/or a flat "
                                        "pattern (DiT + VAE)")
    p.add_argument("--prompt", help='e.g. "dress, a-line, mini length"')
    p.add_argument("--sketch", help="a line drawing (PNG/JPEG, any size, dark lines on white)")
    p.add_argument("--points", help="a point cloud (.ply/.obj/.xyz/.pcd) in metres, avatar frame (Y up, feet at 0)")
    p.add_argument("--pattern", help="a flat sewing pattern (GarmentCode .json, GarmageSet .obj vt, DXF-AAMA .dxf): "
                                     "its D and silhouettes are kept, the DiT places the panels in 3D")
    p.add_argument("--pattern-dit", help="with --pattern: a pattern DiT folder (garmage pattern-dit) instead of MODEL/dit")
    p.add_argument("--n", type=_ranged(int, 1, MAX_N), default=4,
                   help=f"garments to generate, in [1, {MAX_N}] (default 4; sampled {GENERATE_BATCH} at a time)")
    p.add_argument("--seed", type=_ranged(int, 0, MAX_SEED), default=0,
                   help="in [0, 2**32 - 1]; the same seed gives the same bytes (default 0)")
    p.add_argument("--out", required=True, help="output folder: new, empty, or a previous generate output")
    _add_sampling_args(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("edit", help="edit a garment towards a new prompt, keeping some panels (inpainting)")
    p.add_argument("--garment", required=True, help="a Garmage .npz (a garmage generate output's garmage.npz, or "
                                                    "any Garmage at the VAE's resolution)")
    p.add_argument("--prompt", required=True, help="the new prompt")
    p.add_argument("--keep", help="panel indices to keep, e.g. 0,3,4 (default: the panels similar in D and B "
                                  "to a fresh sample for the prompt)")
    p.add_argument("--tol", type=_ranged(float, 0.0, 10.0), default=0.05,
                   help="similarity of the default keep rule, m, in [0, 10] (default 0.05)")
    p.add_argument("--seed", type=_ranged(int, 0, MAX_SEED), default=0, help="in [0, 2**32 - 1] (default 0)")
    p.add_argument("--out", required=True, help="output folder: new, empty, or a previous edit output")
    _add_sampling_args(p)
    p.set_defaults(func=cmd_edit)

    p = sub.add_parser("pattern-dit", help="fine-tune the DiT for generate --pattern and edit: unknown part given "
                                           "the known part clean")
    p.add_argument("--garmages", default="data/garmages", help="Garmage dataset (its train split)")
    p.add_argument("--text", default="", help="embed_text output, e.g. data/text: also train caption conditions and "
                                              "editing masks (default: the pattern task alone, which measured "
                                              "better at a few-minute budget: benchmarks/bench_pattern.py)")
    p.add_argument("--model", default="checkpoints", help="folder holding dit/ and vae/ (default: checkpoints)")
    p.add_argument("--out", required=True, help="output folder (e.g. checkpoints/pattern_dit)")
    p.add_argument("--seconds", type=float, default=150.0, help="wall-clock budget (default 150)")
    p.add_argument("--steps", type=int, default=3000, help="at most this many steps (default 3000)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    p.set_defaults(func=cmd_pattern_dit)

    p = sub.add_parser("export", help="a Garmage .npz -> garment files (OBJ + sidecar, GLB, GarmentCode JSON, USD)")
    p.add_argument("input", help="a Garmage .npz (garmage rasterize / generate / stitch), or a folder of them")
    p.add_argument("--format", default="obj",
                   help="comma-separated: obj (garment.obj + sidecar), glb, json (pattern.json), usd (garment.usda), "
                        "npz (garmage.npz), png (preview.png); default obj")
    p.add_argument("--out", required=True, help="output folder: new, empty, or a previous export output "
                                                "(OUT/<stem>/ per file when the input is a folder)")
    p.add_argument("--stitch", action="store_true", help="predict the stitches with the GarmageJigsaw (default: "
                                                          "the file's own stitches)")
    p.add_argument("--model", default=None, help="with --stitch: the train_jigsaw folder (default: checkpoints/jigsaw, "
                                                 "else the shipped release/jigsaw)")
    p.add_argument("--particle-distance", type=_ranged(float, 0.001, 0.1), default=0.01,
                   help="boundary spacing / triangle edge, m, in [0.001, 0.1] (default 0.01; paper 0.006)")
    p.add_argument("--min-angle", type=_ranged(float, 0.0, 34.0), default=25.0, help="Delaunay quality bound, degrees")
    p.add_argument("--alpha", choices=("auto", "coverage", "soft"), default="auto",
                   help="which pixels hold geometry: coverage (rasterized), soft (decoded), auto (by content)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("warm-up", help="compile the drape check's warp/newton and numba kernels once (setup runs it)")
    p.add_argument("--params", help="params file (default: ./params.yaml if present)")
    p.set_defaults(func=cmd_warm_up)

    p = sub.add_parser("flow", help="run the end-to-end Prefect flow, or serve it on its schedule")
    p.add_argument("action", choices=("run", "serve"))
    p.add_argument("--params", help="params file (default: params.yaml)")
    p.add_argument("--root", default=".", help="repository root holding data/ (default: .)")
    p.set_defaults(func=cmd_flow)

    p = sub.add_parser("stitch", help="predict stitches of Garmage .npz files (GarmageJigsaw)")
    p.add_argument("--input", required=True, help="a Garmage .npz (as garmage rasterize writes), or a folder of them")
    p.add_argument("--out", required=True, help="output .npz: new or a previous stitch output, never the input (a "
                                                "folder when --input is one: new, empty, or a previous stitch output)")
    p.add_argument("--model", default=None, help="train_jigsaw output folder (default: checkpoints/jigsaw, else the "
                                                 "shipped release/jigsaw)")
    p.add_argument("--spacing", type=_ranged(float, 0.001, 0.5), default=0.01,
                   help="3D spacing of the boundary points, m, in [0.001, 0.5] (default 0.01)")
    p.add_argument("--threshold", type=frac, default=0.5, help="inside threshold of the boundary, in [0, 1] (default 0.5)")
    p.add_argument("--smooth-px", type=_ranged(int, 0, 64), default=2,
                   help="loop smoothing half-window, boundary pixels, in [0, 64] (0 = off)")
    p.add_argument("--cls-threshold", type=frac, default=0.5, help="sewing-point probability threshold, in [0, 1]")
    p.add_argument("--method", default="hungarian", choices=("hungarian", "argmax"))
    p.add_argument("--min-prob", type=frac, default=0.1, help="smallest stitch probability kept, in [0, 1]")
    p.add_argument("--max-length", type=_ranged(float, 0.0, 10.0), default=0.12,
                   help="longest stitch kept, m, in [0, 10] (0 = off)")
    p.add_argument("--min-pair-points", type=_ranged(int, 0, 1000), default=None,
                   help="drop panel pairs matched through fewer points (default: the model's tuned value, decode.json)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.set_defaults(func=cmd_stitch)

    from cli.models import add_parsers

    add_parsers(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns its exit code (argparse errors: 2). A closed stdout (``| head``) ends it
    quietly with 1, Ctrl-C with 130, each with at most one stderr line and no traceback."""
    import tasks.env  # noqa: F401  (numba's, torch inductor's and warp's caches in the state folder, first)

    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # --help (0) or a usage error (2, already reported on one line)
            return int(e.code or 0) if isinstance(e.code, int) else 2
        rc = int(args.func(args))
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        _quiet_stdout()
        return 1
    except KeyboardInterrupt:
        _err("interrupted")
        return 130


def _quiet_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


if __name__ == "__main__":
    sys.exit(main())
