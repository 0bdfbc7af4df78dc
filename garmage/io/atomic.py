"""Atomic file writes: write to a temporary file in the target folder, then rename over the target.

A crash or an error mid-write never leaves a half-written file, and never destroys the previous version.
Files and folders made here get the permissions any tool would give them under the process umask
(``0o666 & ~umask`` / ``0o777 & ~umask``: 0644 / 0755 under umask 022), not the 0600 / 0700 of
:func:`tempfile.mkstemp` / :func:`tempfile.mkdtemp`.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


def current_umask() -> int:
    """The process umask, read without changing it where ``/proc`` tells (Linux), else by a set/reset."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """``0o666 & ~umask``: the mode of a new file."""
    return 0o666 & ~current_umask()


def dir_mode() -> int:
    """``0o777 & ~umask``: the mode of a new folder."""
    return 0o777 & ~current_umask()


def make_temp_dir(prefix: str, dir: str | os.PathLike) -> Path:
    """:func:`tempfile.mkdtemp` with the umask's folder mode instead of 0700."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=dir))
    os.chmod(tmp, dir_mode())
    return tmp


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, on error removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
    finally:
        os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")
