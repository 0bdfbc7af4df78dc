"""``garmage drape`` and ``garmage release``, and the model every generating command resolves
(:func:`stages.release.resolve_model`: ``--model``, else ``checkpoints/``, else ``release/``)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Sequence

from cli.common import _err, _print_json, _ranged, json_stdout
from stages.common import OutputError, one_line


def model_root(explicit: str | None, cmd: str, parts: Sequence[str]) -> Path | None:
    """The folder holding ``parts`` for ``cmd`` (one stderr line naming it when it was not given
    explicitly); None after one stderr line when there is none."""
    from stages.release import ReleaseError, resolve_model

    try:
        src = resolve_model(explicit, parts)
        if src.kind == "release":
            from stages.release import read_release_manifest

            read_release_manifest(src.path)              # every shipped file against its SHA-256
    except (FileNotFoundError, ReleaseError) as e:
        _err(f"{cmd}: {one_line(e)}")
        return None
    if src.kind != "explicit":
        _err(src.describe())
        if src.kind == "release":
            _register_release_once(src.path)
    return src.path


def _register_release_once(release: Path) -> None:
    """Log the shipped weights to MLflow as ``garmagenet`` with the alias ``release``, the first time a
    command uses them (a marker in the state folder remembers it); off with ``GARMAGE_REGISTER_RELEASE=0``.
    A failure costs one stderr line, never the command."""
    if os.environ.get("GARMAGE_REGISTER_RELEASE", "1") == "0":
        return
    import logging

    import warnings

    from cli.common import output_to
    from tasks.env import state_dir

    log = state_dir() / "release-register.log"
    quiet = [logging.getLogger(n) for n in ("mlflow", "alembic")]
    levels = [q.level for q in quiet]
    try:
        from tasks.release import register_release

        for q in quiet:
            q.setLevel(logging.ERROR)
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        with output_to(log), warnings.catch_warnings():        # MLflow's chatter goes to the log file
            warnings.simplefilter("ignore")
            info = register_release(release)
    except Exception as e:  # noqa: BLE001 — tracking is optional for inference; said in one line
        from stages.common import is_own_bug

        if is_own_bug(e):
            raise
        _err(f"release: not registered in MLflow ({one_line(e)})")
        return
    finally:
        for q, lv in zip(quiet, levels):
            q.setLevel(lv)
    if info is not None:
        _err(f"release: registered as {info['name']} version {info['version']} (alias {info['alias']}; log {log})")


def cmd_drape(args: argparse.Namespace) -> int:
    """Drape garment files (OBJ / GLB / Garmage npz, or folders of them) in the newton check: per garment
    ``OUT/<name>/{draped.obj, draped.glb, drape.png, verdict.json}``, one stdout JSON line each."""
    import json

    import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the state folder)
    from cli.main import _params
    from garmage.config import ConfigError
    from stages.drape import drape_files, drape_inputs

    try:
        cfg = _params(args.params).simulate
        if args.particle_distance is not None:
            from dataclasses import replace

            cfg = replace(cfg, particle_distance=args.particle_distance)
        files = drape_inputs(args.input)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        _err(f"drape: {one_line(e)}")
        return 2
    if not files:
        _err(f"drape: no garment files (.obj, .glb, .npz) in {', '.join(args.input)}")
        return 2

    def row(r) -> None:
        if r.verdict is None:
            _err(f"drape: {r.error}")
            return
        v = r.verdict
        if not v["stitches"]:
            _err(f"drape: {r.input}: has no stitches (GLB carries none): its panels drape unsewn")
        print(json.dumps({"input": r.input, "out": str(Path(args.out) / r.name), "success": v["success"],
                          "stitches": v["stitches"],
                          "failed": v["failed"], "particles": v["particles"],
                          "one_piece_fraction": round(v["one_piece_fraction"], 4),
                          "seconds": round(v["seconds"].get("total_s", 0.0), 2)}), file=stdout, flush=True)

    try:
        with json_stdout() as stdout:
            rows = drape_files(files, args.out, cfg, init=args.init, on_row=row)
    except OutputError as e:
        _err(f"drape: {one_line(e)}")
        return 2
    bad = sum(r.verdict is None for r in rows)
    if bad == len(rows):
        return 2
    return 1 if bad else 0


def cmd_release(args: argparse.Namespace) -> int:
    from stages.release import RELEASE, ReleaseError, build_release, check_release

    if args.action == "check":
        root = Path(args.release or RELEASE)
        problems = check_release(root)
        for p in problems[:20]:
            _err(f"release: {root}: {p}")
        if problems:
            return 2
        from stages.release import read_release_manifest

        man = read_release_manifest(root, check=False)      # check_release just verified every file
        _print_json({"release": str(root), "files": len(man["files"]), "bytes": man["bytes"],
                     "profile": man.get("profile"), "code_commit": man.get("code_commit"),
                     "dataset_fingerprint": man.get("dataset_fingerprint")})
        return 0
    if args.action == "register":
        from tasks.release import register_release

        root = Path(args.release or RELEASE)
        try:
            info = register_release(root, force=True)
        except (ReleaseError, OSError, ValueError) as e:
            _err(f"release: {one_line(e)}")
            return 2
        _print_json(info)
        return 0
    try:
        man = build_release(args.checkpoints, args.release or RELEASE, params_file=args.params,
                            profile=args.profile, garmages_dir=args.garmages)
    except (ReleaseError, OutputError, OSError) as e:
        _err(f"release: {one_line(e)}")
        return 2
    _print_json({"release": str(args.release or RELEASE), "files": len(man["files"]), "bytes": man["bytes"],
                 "code_commit": man["code_commit"], "dataset_fingerprint": man["dataset_fingerprint"]})
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("drape", help="drape garments (OBJ / GLB / Garmage npz, or folders of them) in the newton "
                                     "check: draped OBJ + GLB, before/after PNG, the checks' verdict")
    p.add_argument("input", nargs="+", help="garment files or folders (a garmage generate output too)")
    p.add_argument("--out", required=True, help="output folder (absent, empty or a previous drape output)")
    p.add_argument("--init", choices=("garmage", "rigid"), default="garmage",
                   help="start from the garment's own 3D (default) or a rigid flat placement around the body")
    p.add_argument("--particle-distance", type=_ranged(float, 0.005, 0.1), default=None,
                   help="the check's remesh spacing, m, in [0.005, 0.1] (default: params.yaml simulate, 0.03)")
    p.add_argument("--params", help="params file whose simulate section sets the solver and thresholds")
    p.set_defaults(func=cmd_drape)

    p = sub.add_parser("release", help="the shipped weights in release/: build them from checkpoints/, check "
                                       "their hashes, register them in MLflow")
    p.add_argument("action", choices=("build", "check", "register"))
    p.add_argument("--release", help="release folder (default: the checkout's release/)")
    p.add_argument("--checkpoints", default="checkpoints", help="build: trained checkpoints (default: checkpoints)")
    p.add_argument("--garmages", default="data/garmages", help="build: the dataset they were trained on")
    p.add_argument("--params", default="params.yaml", help="build: the params file they were trained with")
    p.add_argument("--profile", default="profiles/release-cpu.yaml", help="build: the profile that params file is")
    p.set_defaults(func=cmd_release)

