"""GarmageSet folders: ``raw/<uuid>.obj`` garments and ``captions.csv`` (``uuid,text``, no header).

This is also the layout of this project's canonical garment folders (``data/garments/``), where each OBJ
additionally has its JSON sidecar beside it (``raw/<uuid>.json``).
"""

from __future__ import annotations

import os
from pathlib import Path
from garmage.garment import Garment
from garmage.io.atomic import atomic_write_text
from garmage.io.obj import FormatError, write_obj


#: The longest caption kept, characters (a longer line is reported and skipped; CLIP reads 77 tokens).
MAX_CAPTION = 16384


def read_captions(path: str | os.PathLike) -> dict[str, str]:
    """``captions.csv`` -> ``{uuid: text}``; bad lines are skipped (see :func:`read_captions_checked`)."""
    return read_captions_checked(path)[0]


def read_captions_checked(path: str | os.PathLike) -> tuple[dict[str, str], list[tuple[str, str]]]:
    """``captions.csv`` -> ``({uuid: text}, problems)``.

    One ``uuid,text`` per line, no header; captions contain commas, so only the first comma splits, and a
    text wrapped in double quotes is unquoted (``""`` = ``"``). A line that is not UTF-8, has no comma, an
    empty or unsafe uuid, or a caption over :data:`MAX_CAPTION` characters is skipped and reported as
    ``("path:line", "path:line: problem")``; blank lines are ignored. Raises FormatError only when the file
    itself cannot be read (not a regular file, over the size limit).
    """
    from garmage.garment import id_problem
    from garmage.io.safe import printable, read_bytes

    path = Path(path)
    data = read_bytes(path)
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    out: dict[str, str] = {}
    problems: list[tuple[str, str]] = []
    for lineno, raw in enumerate(data.split(b"\n"), 1):
        where = f"{path}:{lineno}"

        def bad(msg: str) -> None:
            problems.append((where, f"{where}: {msg}"))

        try:
            line = raw.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError as e:
            bad(f"not UTF-8 (byte {e.start} of the line); line skipped")
            continue
        if not line.strip():
            continue
        uuid, comma, text = line.partition(",")
        uuid, text = uuid.strip(), text.strip()
        if not comma:
            bad("expected 'uuid,text' (no comma); line skipped")
            continue
        if len(text) >= 2 and text[0] == text[-1] == '"':
            text = text[1:-1].replace('""', '"').strip()
        if id_problem(uuid) is not None:
            bad(f"uuid {printable(uuid)[:60]!r} is not a garment id; line skipped")
            continue
        if len(text) > MAX_CAPTION:
            bad(f"caption of {len(text)} characters exceeds {MAX_CAPTION}; line skipped")
            continue
        out[uuid] = text
    return out, problems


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
