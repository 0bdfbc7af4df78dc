"""GarmageSet folders: ``raw/<uuid>.obj`` garments and ``captions.csv`` (``uuid,text``, no header).

This is also the layout of this project's canonical garment folders (``data/garments/``), where each OBJ
additionally has its JSON sidecar beside it (``raw/<uuid>.json``).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from garmage.garment import Garment
from garmage.io.atomic import atomic_write_text
from garmage.io.obj import FormatError, write_obj


def read_captions(path: str | os.PathLike) -> dict[str, str]:
    """``captions.csv`` -> ``{uuid: text}``. Captions contain commas, so only the first comma splits."""
    path = Path(path)
    out: dict[str, str] = {}
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror})") from None
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), 1):
        if not row or not "".join(row).strip():
            continue
        if len(row) < 2:
            raise FormatError(f"{path}:{lineno}: expected 'uuid,text'")
        out[row[0].strip()] = ",".join(row[1:]).strip()
    return out


def write_captions(captions: dict[str, str], path: str | os.PathLike) -> None:
    """Write ``uuid,text`` lines, unquoted as in the release (the reader splits on the first comma)."""
    lines = []
    for k in sorted(captions):
        text = " ".join(str(captions[k]).split())
        lines.append(f"{k},{text}\n")
    atomic_write_text(path, "".join(lines))


def garment_files(root: str | os.PathLike) -> list[Path]:
    """The garment OBJs of a GarmageSet folder (``root/raw/*.obj``, or ``root/*.obj`` when flat)."""
    root = Path(root)
    if root.is_file():
        return [root]
    raw = root / "raw"
    base = raw if raw.is_dir() else root
    return sorted(base.glob("*.obj"))


def write_garmageset(garments: list[Garment], root: str | os.PathLike) -> list[Path]:
    """Write garments as ``root/raw/<id>.obj`` (+ sidecars) and ``root/captions.csv``."""
    root = Path(root)
    paths = [write_obj(g, root / "raw" / f"{g.id}.obj") for g in garments]
    write_captions({g.id: g.meta.caption for g in garments}, root / "captions.csv")
    return paths
