"""What every stage shares: output-folder swap, manifests, content fingerprints."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from garmage.io.atomic import atomic_write_json

MANIFEST = "manifest.json"


@dataclass
class StageReport:
    """What a stage run produced: its output folder, figures (numbers to log) and per-item failures."""

    stage: str
    out: Path
    figures: dict[str, float] = field(default_factory=dict)
    failures: list[tuple[str, str]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures


def one_line(e: BaseException) -> str:
    """The first line of an exception's message (its type name when the message is empty)."""
    msg = str(e).strip().splitlines()
    return msg[0] if msg else type(e).__name__


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def fingerprint(path: str | os.PathLike) -> str:
    """Content hash of a file or folder; a folder with a stage manifest is hashed by its manifest."""
    path = Path(path)
    if not path.exists():
        return "missing"
    if path.is_file():
        return sha256_file(path)
    man = path / MANIFEST
    if man.is_file():
        return "manifest:" + sha256_file(man)
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file() and "/." not in f"/{p.relative_to(path)}"):
        h.update(str(f.relative_to(path)).encode() + b"\0" + sha256_file(f).encode() + b"\n")
    return h.hexdigest()


@contextmanager
def staged_output(out: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; on success it replaces ``out`` whole, on error it goes."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_manifest(folder: Path, stage: str, params: dict[str, Any], figures: dict[str, Any],
                   items: list[dict[str, Any]], failures: list[tuple[str, str]],
                   extra: dict[str, Any] | None = None) -> Path:
    """Write ``folder/manifest.json`` listing every file (SHA-256) plus params, figures and failures."""
    files = {
        str(p.relative_to(folder)): sha256_file(p)
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != MANIFEST
    }
    man = {
        "stage": stage,
        "params": params,
        "figures": figures,
        "items": items,
        "failures": [{"file": f, "error": e} for f, e in failures],
        "files": files,
        **(extra or {}),
    }
    atomic_write_json(folder / MANIFEST, man)
    return folder / MANIFEST


def read_manifest(folder: str | os.PathLike) -> dict[str, Any] | None:
    p = Path(folder) / MANIFEST
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
