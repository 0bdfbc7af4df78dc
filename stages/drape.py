"""``garmage drape``: any garment — generated or a user's — through the newton drape check.

Inputs: a GarmageSet OBJ (``g`` per panel, ``vt`` the pattern, ``l`` stitches; sidecar optional), a GLB, a
Garmage ``.npz`` (its stitches; :func:`garmage.export.reconstruct_garmage`), or a folder of them (its
``*.obj``, ``*.glb``, ``*.npz`` and, for a ``garmage generate`` output, ``*/garment.obj``, else
``*/garmage.npz``). Each garment is remeshed at the check's coarse ``particle_distance``, draped from its
own 3D (``init garmage``; or a rigid flat placement, ``init rigid``) with the ``simulate`` stage's solver
settings and thresholds (``params.yaml`` ``simulate``), and judged by the five checks
(:func:`garmage.simulate.checks.check_drape`). Writes ``OUT/`` (absent, empty or a previous ``drape``
output; replaced whole only when every garment has been tried)::

    index.json                    one row per garment: input, name, success, failed checks, one-piece share
    <name>/draped.obj (+ .json)   the garment at the end of the drape (GarmageSet OBJ, mm; ``vt`` the pattern)
    <name>/draped.glb             the same as GLB
    <name>/drape.png              before / after on the avatar
    <name>/verdict.json           the checks' verdict, measures, particles, seconds
    manifest.json

A file that cannot be read or draped is listed with its error (``index.json`` ``failures``) and the batch
goes on.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from garmage.io.atomic import atomic_write_json
from stages.common import OutputError, is_own_bug, one_line, staged_output, write_manifest

SUFFIXES = (".obj", ".glb", ".npz")


@dataclass(frozen=True)
class DrapeRow:
    input: str
    name: str
    verdict: dict[str, Any] | None = None
    error: str = ""
    files: list[str] = field(default_factory=list)


def drape_inputs(paths: list[str | os.PathLike]) -> list[Path]:
    """The garment files of ``paths`` (files as given; a folder's own garment files, then its
    ``*/garment.obj`` or ``*/garmage.npz``); FileNotFoundError (one line) for a path that is not there."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            own = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in SUFFIXES)
            sub = []
            for d in sorted(x for x in p.iterdir() if x.is_dir()):
                for name in ("garment.obj", "garmage.npz"):
                    if (d / name).is_file():
                        sub.append(d / name)
                        break
            files += own + sub
        elif p.is_file() or (p.exists() and not p.is_dir()):
            files.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    return files


def _name_of(path: Path, taken: set[str]) -> str:
    base = path.parent.name if path.name in ("garment.obj", "garmage.npz") and path.parent.name else path.stem
    from garmage.io.safe import unique_name

    return unique_name(re.sub(r"[^A-Za-z0-9._-]+", "-", base).strip("-.") or "garment", taken)


def load_for_drape(path: Path, particle_distance: float, min_angle: float):
    """The garment of one input file, meshed at the check's ``particle_distance`` (ValueError/OSError on a
    bad file, naming it)."""
    from garmage.simulate.remesh import coarsen

    suf = path.suffix.lower()
    if suf == ".npz":
        from garmage.export import ExportConfig, reconstruct_garmage
        from garmage.garmage_image import load_garmage

        g = load_garmage(path)
        return reconstruct_garmage(g, None, ExportConfig(particle_distance=particle_distance, min_angle=min_angle)).garment
    if suf == ".obj":
        from garmage.io.obj import read_obj

        return coarsen(read_obj(path), particle_distance, min_angle)
    if suf == ".glb":
        from garmage.io.glb import read_glb

        return coarsen(read_glb(path), particle_distance, min_angle)
    raise ValueError(f"{path}: not a garment file ({', '.join(SUFFIXES)})")


def drape_files(files: list[Path], out: str | os.PathLike, cfg, *, init: str = "garmage",
                on_row: Callable[[DrapeRow], None] | None = None) -> list[DrapeRow]:
    """Drape every file of ``files`` into ``out`` (see the module docstring) with the checks of ``cfg`` (a
    :class:`stages.simulate.SimulateConfig`-like object: ``solver``, ``thresholds``, ``particle_distance``,
    ``min_angle``, ``clearance``, ``resolve_clearance``); ``on_row`` is called as each garment finishes."""
    from garmage.io.glb_writer import write_glb
    from garmage.io.obj import write_obj
    from garmage.postprocess.metrics import one_piece_fraction
    from garmage.render.contact import contact_sheet
    from garmage.simulate.run import simulate_garment
    from garmage.synthetic.body import get_body

    out = Path(out).absolute()
    for f in files:                                       # an output may never be an input of the same call
        fa = Path(f).absolute()
        if fa == out or out in fa.parents:
            raise OutputError(f"{f}: lies inside --out {out}; choose another output folder")
    body = get_body()
    rows: list[DrapeRow] = []
    taken: set[str] = set()
    with staged_output(out, "drape") as tmp:
        for f in files:
            name = _name_of(f, taken)
            try:
                g = load_for_drape(f, cfg.particle_distance, cfg.min_angle)
                piece = one_piece_fraction(g)
                r = simulate_garment(g, init, body=body, settings=cfg.solver, thresholds=cfg.thresholds,
                                     clearance=cfg.clearance, resolve_clearance=cfg.resolve_clearance)
            except Exception as e:  # noqa: BLE001 — a bad garment is one line; our own bugs are re-raised
                if is_own_bug(e):
                    raise
                msg = one_line(e)
                row = DrapeRow(str(f), name, error=msg if str(f) in msg else f"{f}: {msg}")
            else:
                d = tmp / name
                d.mkdir()
                final = r.draped_garment("final")
                write_obj(final, d / "draped.obj")
                write_glb(final, d / "draped.glb")
                cap = lambda which: (f"{name}: {'before' if which == 'start' else 'after'} "  # noqa: E731
                                     f"({'PASS' if r.success else 'FAIL ' + ','.join(r.checks['failed'])})")
                contact_sheet([r.draped_garment(w).with_meta(caption=cap(w)) for w in ("start", "final")],
                              d / "drape.png", cols=2)
                verdict = {**r.summary(), "input": str(f), "stitches": int(len(g.stitches)),
                           "one_piece_fraction": piece}
                atomic_write_json(d / "verdict.json", json.loads(json.dumps(verdict, default=float)))
                row = DrapeRow(str(f), name, verdict,
                               files=[f"{name}/{x}" for x in ("draped.obj", "draped.json", "draped.glb", "drape.png",
                                                              "verdict.json") if (d / x).is_file()])
            rows.append(row)
            if on_row is not None:
                on_row(row)
        ok = [r for r in rows if r.verdict is not None]
        index = {
            "garments": [{"input": r.input, "name": r.name, "success": r.verdict["success"],
                          "failed": r.verdict["failed"], "one_piece_fraction": r.verdict["one_piece_fraction"],
                          "files": r.files} for r in ok],
            "failures": [{"input": r.input, "error": r.error} for r in rows if r.verdict is None],
            "ssr": (sum(r.verdict["success"] for r in ok) / len(ok)) if ok else None,
            "init": init, "particle_distance": cfg.particle_distance,
        }
        atomic_write_json(tmp / "index.json", index)
        write_manifest(tmp, "drape", {"init": init, "particle_distance": cfg.particle_distance,
                                      "resolve_clearance": cfg.resolve_clearance},
                       {"garments": float(len(ok)), "ssr": float(index["ssr"] or 0.0)},
                       [{"input": r.input, "name": r.name} for r in ok],
                       [(r.input, r.error) for r in rows if r.verdict is None])
    return rows
