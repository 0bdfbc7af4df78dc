"""Reading untrusted files safely, and turning untrusted names into paths safely.

Every reader of the pipeline goes through :func:`read_bytes` (or :func:`read_text` / :func:`load_json`):

* only regular files are read: a FIFO, a device (``/dev/zero``), a socket or a folder is refused, without
  blocking (``os.stat`` first, then ``open`` with ``O_NONBLOCK`` and an ``fstat`` of the open descriptor, so
  a file swapped for a FIFO between the two checks is still refused);
* at most :attr:`ReadLimits.max_bytes` bytes are read (a larger file is refused, not truncated);
* JSON nested deeper than the parser can take is a one-line :class:`FormatError`, not a RecursionError.

Names that become paths (garment ids, a glTF buffer ``uri``) go through :func:`check_id`,
:func:`child_path` and :func:`confined_path`: one file-name component, never ``..``, never absolute, and
the resolved path lies inside the folder it is meant for.

The limits in force are a context (:func:`read_limits`) so that a stage can set them from its params for
the readers it calls, without threading them through every signature; worker processes set them again.
"""

from __future__ import annotations

import contextvars
import json
import math
import os
import re
import stat
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterator

from garmage.garment import id_problem

__all__ = [
    "ReadLimits", "read_limits", "limits", "check_regular", "read_bytes", "read_text", "load_json",
    "check_id", "id_problem", "child_path", "confined_path", "printable", "check_coordinates",
]


def _format_error(msg: str) -> Exception:
    from garmage.io.obj import FormatError  # the readers' error type (a ValueError)

    return FormatError(msg)


@dataclass(frozen=True)
class ReadLimits:
    """Limits every reader enforces.

    max_bytes : the largest file read, bytes (default 1 GiB; a GarmageSet OBJ of 73 k vertices is ~10 MB).
    max_coordinate_m : the largest absolute 2D or 3D coordinate of a garment, metres (default 100 m: a
        garment is about 2 m across; 1e300 mm is finite but not physical).
    """

    max_bytes: int = 1 << 30
    max_coordinate_m: float = 100.0


_LIMITS: contextvars.ContextVar[ReadLimits] = contextvars.ContextVar("garmage_read_limits", default=ReadLimits())


def limits() -> ReadLimits:
    """The limits in force."""
    return _LIMITS.get()


@contextmanager
def read_limits(**changes: Any) -> Iterator[ReadLimits]:
    """Set limits (``max_bytes``, ``max_coordinate_m``; ``None`` = keep) for the readers called inside."""
    new = replace(limits(), **{k: v for k, v in changes.items() if v is not None})
    token = _LIMITS.set(new)
    try:
        yield new
    finally:
        _LIMITS.reset(token)


# ----------------------------------------------------------------------------------------------------------
# Messages


_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def printable(s: object) -> str:
    """``s`` as text on one line: control characters (newline, CR, ESC, ...) escaped as ``\\n``, ``\\x1b``."""
    def esc(m: re.Match) -> str:
        c = m.group(0)
        return {"\n": "\\n", "\r": "\\r", "\t": "\\t"}.get(c) or (f"\\x{ord(c):02x}" if ord(c) < 256 else f"\\u{ord(c):04x}")

    return _CONTROL.sub(esc, str(s))


# ----------------------------------------------------------------------------------------------------------
# Files


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_regular(path: str | os.PathLike, what: str = "") -> os.stat_result:
    """``os.stat`` of ``path`` (symlinks followed); FormatError unless it is a regular file within the limit."""
    where = f"{path}{what}"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise _format_error(f"{where}: no such file") from None
    except OSError as e:
        raise _format_error(f"{where}: cannot read ({e.strerror or type(e).__name__})") from None
    if not stat.S_ISREG(st.st_mode):
        raise _format_error(f"{where}: is {_kind(st.st_mode)}, expected a regular file")
    mx = limits().max_bytes
    if st.st_size > mx:
        raise _format_error(f"{where}: {st.st_size} bytes exceed the {mx}-byte limit")
    return st


def read_bytes(path: str | os.PathLike, max_bytes: int | None = None, what: str = "") -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (default: :func:`limits`); FormatError otherwise.

    Never blocks on a FIFO and never reads a device: the file is checked with ``os.stat`` before it is
    opened, opened with ``O_NONBLOCK``, and checked again with ``fstat`` on the descriptor."""
    mx = limits().max_bytes if max_bytes is None else int(max_bytes)
    where = f"{path}{what}"
    with read_limits(max_bytes=mx):
        check_regular(path, what)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as e:
        raise _format_error(f"{where}: cannot read ({e.strerror or type(e).__name__})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _format_error(f"{where}: is {_kind(st.st_mode)}, expected a regular file")
        chunks, total = [], 0
        while True:
            b = os.read(fd, min(1 << 24, mx + 1 - total))
            if not b:
                break
            chunks.append(b)
            total += len(b)
            if total > mx:
                raise _format_error(f"{where}: larger than the {mx}-byte limit")
        return b"".join(chunks)
    except OSError as e:
        raise _format_error(f"{where}: cannot read ({e.strerror or type(e).__name__})") from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike, errors: str = "strict", max_bytes: int | None = None) -> str:
    """A regular file as UTF-8 text (BOM dropped); non-UTF-8 bytes are a FormatError naming the file and the
    offset when ``errors="strict"``."""
    data = read_bytes(path, max_bytes)
    try:
        return data.decode("utf-8-sig", errors=errors)
    except UnicodeDecodeError as e:
        raise _format_error(f"{path}: not UTF-8 text (byte {e.start})") from None


def load_json(path: str | os.PathLike, data: bytes | str | None = None) -> Any:
    """Parse a JSON file (or ``data`` read from it); one-line FormatError for bad JSON, bad UTF-8 or nesting
    too deep to parse."""
    if data is None:
        data = read_bytes(path)
    try:
        return json.loads(data)
    except json.JSONDecodeError as e:
        raise _format_error(f"{path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except UnicodeDecodeError as e:
        raise _format_error(f"{path}: not valid JSON (not UTF-8 at byte {e.start})") from None
    except RecursionError:
        raise _format_error(f"{path}: not valid JSON (nested too deeply)") from None
    except ValueError as e:
        raise _format_error(f"{path}: not valid JSON ({printable(e)[:120]})") from None


# ----------------------------------------------------------------------------------------------------------
# Names that become paths

def check_id(gid: object, where: str = "") -> str:
    """``gid`` when it is a safe garment id (see :func:`id_problem`); FormatError otherwise."""
    p = id_problem(gid)
    if p is not None:
        raise _format_error(f"{where}: {p}" if where else p)
    return gid  # type: ignore[return-value]


def child_path(folder: str | os.PathLike, gid: str, suffix: str) -> Path:
    """``folder / (gid + suffix)`` for a checked id; the result is asserted to lie directly in ``folder``."""
    check_id(gid)
    folder = Path(folder)
    p = folder / f"{gid}{suffix}"
    if p.parent != folder or p.name != f"{gid}{suffix}":  # pragma: no cover - guaranteed by check_id
        raise _format_error(f"{folder}: garment id {gid!r} escapes the folder")
    return p


def confined_path(base: str | os.PathLike, ref: str, where: str) -> Path:
    """Resolve a relative reference (a glTF buffer ``uri``, already percent-decoded) inside folder ``base``.

    Absolute paths, URI schemes, NUL bytes and references that resolve (``..`` or symlinks followed)
    outside ``base`` are refused with a FormatError."""
    if not ref or "\0" in ref or os.path.isabs(ref) or re.match(r"^[A-Za-z][A-Za-z0-9+.\-]*:", ref) \
            or ref.startswith("\\"):
        raise _format_error(f"{where}: refers to {printable(ref)[:80]!r}: only relative paths inside the file's "
                            f"folder are read")
    root = Path(base).resolve()
    target = (root / ref).resolve()
    if target != root and root not in target.parents:
        raise _format_error(f"{where}: refers to {printable(ref)[:80]!r}, outside the file's folder")
    return target


# ----------------------------------------------------------------------------------------------------------
# Physical range


def check_coordinates(g: Any, where: str, max_m: float | None = None) -> Any:
    """``g`` when every 2D and 3D coordinate of its panels is within ``max_m`` (default: :func:`limits`)."""
    import numpy as np

    mx = limits().max_coordinate_m if max_m is None else float(max_m)
    for p in g.panels:
        for name, a in (("3D", p.xyz), ("2D", p.uv)):
            m = float(np.abs(a).max()) if a.size else 0.0
            if not m <= mx:
                k = int(np.argmax(np.abs(a).max(axis=1))) if a.size else 0
                val = "non-finite" if not math.isfinite(m) else f"{m:.3g} m"
                raise _format_error(f"{where}: panel {printable(p.id)!r} vertex {k}: {name} coordinate {val} "
                                    f"is outside the physical range (|x| <= {mx:g} m)")
    return g


def unique_name(base: str, used: set[str], sep: str = "-") -> str:
    """``base``, or ``base<sep>2``, ``base<sep>3``, ... — the first not in ``used`` (which it is added to)."""
    name, k = base, 1
    while name in used:
        k += 1
        name = f"{base}{sep}{k}"
    used.add(name)
    return name
