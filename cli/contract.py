"""The output half of the input contract, shared by every command that writes (``generate``, ``edit``,
``export``, ``stitch``): one OUT rule, and an output is never an input of the same call.

OUT rule (the stages' rule, :func:`stages.common.check_replaceable`): OUT is absent, an empty folder, or a
previous output of the same command (its ``manifest.json`` names the command in ``stage``); anything else
— a file, a folder of the user's, another command's output, a place that cannot be written — is refused
with one stderr line and exit 2 *before* any model is loaded or any garment sampled, and is left untouched.
The command writes into a temporary folder beside OUT that replaces OUT whole on success and is removed
on failure (:func:`stages.common.staged_output`), so a failed call leaves no half-written OUT.

``stitch --out F.npz`` (one file): F is absent or a previous ``stitch`` output (the file carries
``written_by = "garmage stitch"``); any other existing file is refused.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from cli.common import _err, _print_json, json_stdout
from stages.common import OutputError, check_replaceable, one_line, staged_output, write_manifest

#: the marker array of a file ``garmage stitch`` wrote (its ``--out`` may then be replaced)
WRITTEN_BY = "written_by"


def _real(p: str | os.PathLike) -> str:
    return os.path.realpath(os.fspath(p))


def input_problem(out: str | os.PathLike, inputs: Sequence[str | os.PathLike | None]) -> str | None:
    """A one-line problem when OUT is one of ``inputs`` or holds one (an output may never be an input)."""
    o = _real(out)
    for i in inputs:
        if i is None:
            continue
        r = _real(i)
        if r == o or r.startswith(o.rstrip(os.sep) + os.sep):
            what = "is" if r == o else "holds"
            return f"{out}: --out {what} an input of this call ({i}); choose another output"
    return None


def _writable(place: Path) -> str | None:
    """None when a file can be created in ``place``'s nearest existing folder, else why not."""
    d = place
    while not d.exists():
        if d.parent == d:
            break
        d = d.parent
    if not d.is_dir():
        return f"{d} is not a folder"
    try:
        fd, tmp = tempfile.mkstemp(prefix=".garmage-probe.", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        return e.strerror or type(e).__name__
    return None


def out_problem(out: str | os.PathLike, cmd: str, inputs: Sequence[str | os.PathLike | None] = ()) -> str | None:
    """Why ``cmd`` may not write the folder ``out`` (the OUT rule of the module docstring), or None."""
    out = Path(out)
    msg = input_problem(out, inputs)
    if msg:
        return msg
    try:
        check_replaceable(out, cmd)
    except OutputError as e:
        return one_line(e)
    why = _writable(out.parent)
    return f"{out}: cannot write here ({why})" if why else None


def file_out_problem(out: str | os.PathLike, cmd: str, inputs: Sequence[str | os.PathLike | None] = ()) -> str | None:
    """Why ``cmd`` may not write the single file ``out``: it is an input, or an existing file ``cmd`` did
    not write (:data:`WRITTEN_BY`), or a place that cannot be written; None when it may."""
    out = Path(out)
    msg = input_problem(out, inputs)
    if msg:
        return msg
    if os.path.lexists(out):
        if out.is_symlink() or not out.is_file():
            return f"{out}: exists and is not a file; refusing to replace it"
        if not written_by(out, cmd):
            return f"{out}: exists and is not a previous {cmd} output; refusing to replace it (choose a new file)"
    why = _writable(out.parent)
    return f"{out}: cannot write here ({why})" if why else None


def written_by(path: Path, cmd: str) -> bool:
    """True when the ``.npz`` ``path`` carries ``written_by = "garmage <cmd>"``."""
    try:
        with zipfile.ZipFile(path) as z:
            if f"{WRITTEN_BY}.npy" not in z.namelist() or z.getinfo(f"{WRITTEN_BY}.npy").file_size > 4096:
                return False
        with np.load(path, allow_pickle=False) as f:
            return str(f[WRITTEN_BY]) == f"garmage {cmd}"
    except (OSError, ValueError, zipfile.BadZipFile, KeyError):
        return False


def marker(cmd: str) -> dict[str, np.ndarray]:
    """The extra array that marks a file as ``cmd``'s output."""
    return {WRITTEN_BY: np.array(f"garmage {cmd}")}


def refused(out: str | os.PathLike, cmd: str, inputs: Sequence[str | os.PathLike | None] = (), *,
            file: bool = False) -> bool:
    """True after one stderr line when ``cmd`` may not write ``out`` (:func:`out_problem`, or
    :func:`file_out_problem` for a single-file output): the early check a command makes before it resolves
    and names its model folder, so that a refused OUT is the call's only line."""
    msg = (file_out_problem if file else out_problem)(out, cmd, inputs)
    if msg:
        _err(f"{cmd}: {msg}")
    return msg is not None


class Refused(Exception):
    """Raised inside :func:`run_owned`'s work after its one stderr line: the call fails (exit 2) and OUT is
    left as it was."""


def run_owned(out: str | os.PathLike, cmd: str, inputs: Sequence[str | os.PathLike | None],
              work: Callable[[Path, Any], tuple[int, Any, dict[str, Any]]]) -> int:
    """Run ``work(tmp, stdout)`` for ``cmd`` writing the folder ``out`` under the OUT rule.

    ``work`` writes into ``tmp`` and returns ``(rc, result, manifest)``: ``result`` is printed as one strict
    JSON line on stdout, ``manifest`` holds :func:`stages.common.write_manifest`'s ``params``, ``figures``,
    ``items`` and ``failures``; rc 2 (or :class:`Refused`) discards ``tmp`` and leaves OUT as it was. While
    ``work`` runs, whatever a library prints goes to stderr (:func:`cli.common.json_stdout`); ``stdout`` is
    the stream for the command's own JSON lines."""
    if refused(out, cmd, inputs):
        return 2
    stack = ExitStack()
    try:
        tmp = stack.enter_context(staged_output(out, cmd))
    except (OutputError, OSError) as e:
        _err(f"{cmd}: {out}: cannot write here ({one_line(e)})")
        return 2
    try:
        with json_stdout() as stdout:
            with stack:                                   # on leaving: tmp replaces OUT, or goes on an error
                rc, result, man = work(tmp, stdout)
                if rc == 2:
                    raise Refused
                write_manifest(tmp, cmd, man.get("params", {}), man.get("figures", {}), man.get("items", []),
                               man.get("failures", []))
            if result is not None:
                _print_json(result, file=stdout)
    except Refused:
        return 2
    return rc
