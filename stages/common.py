"""What every stage shares: output-folder swap, manifests, content fingerprints."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import threading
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
    warnings: list[tuple[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failures


def one_line(e: BaseException | str) -> str:
    """An exception's message on one line: control characters (a newline in a file name, ...) escaped,
    at most 500 characters; its type name when the message is empty."""
    from garmage.io.safe import printable

    msg = printable(str(e).strip())
    if not msg:
        return type(e).__name__
    return msg if len(msg) <= 500 else msg[:497] + "..."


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


class OutputError(ValueError):
    """An output path the stage refuses to replace (a file, or a folder that is not its own output)."""


class StageFailed(ValueError):
    """A batch stage whose failed inputs exceed its ``max_failure_fraction``: nothing was replaced.

    ``failures`` lists ``(file, one-line error)`` for every failed input, so the caller can report them."""

    def __init__(self, msg: str, failures: list[tuple[str, str]]):
        super().__init__(msg)
        self.failures = failures


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_STALE = re.compile(r"^\.(?P<name>.+)\.(?:(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp|old-(?P<oldpid>\d+))$")


def remove_stale(out: Path) -> list[Path]:
    """Remove ``.<name>.<pid>.*.tmp`` and ``.<name>.old-<pid>`` folders beside ``out`` whose process is gone
    (left by a run that was killed with SIGKILL); returns what was removed."""
    removed = []
    try:
        entries = list(os.scandir(out.parent))
    except OSError:
        return removed
    for e in entries:
        m = _STALE.match(e.name)
        if not m or m.group("name") != out.name or not e.is_dir(follow_symlinks=False):
            continue
        pid = int(m.group("pid") or m.group("oldpid"))
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(e.path, ignore_errors=True)
            removed.append(Path(e.path))
    return removed


def check_replaceable(out: Path, stage: str | None) -> None:
    """OutputError unless ``out`` is absent, an empty folder, or a previous output of ``stage`` (a folder
    whose ``manifest.json`` names that stage; any stage's manifest when ``stage`` is None)."""
    if not os.path.lexists(out):
        return
    if out.is_symlink() or not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder; refusing to replace it")
    try:
        empty = next(os.scandir(out), None) is None
    except OSError as e:
        raise OutputError(f"{out}: cannot list ({e.strerror})") from None
    if empty:
        return
    man = read_manifest(out)
    owner = man.get("stage") if isinstance(man, dict) else None
    if owner is None or (stage is not None and owner != stage):
        what = f"a previous {owner!r} output" if owner else "holds no manifest.json"
        raise OutputError(f"{out}: not empty and {what}, not a previous {stage or 'stage'} output; "
                          f"refusing to replace it (choose an empty or new folder)")


@contextmanager
def _terminate_as_exit() -> Iterator[None]:
    """While inside, SIGTERM (and SIGHUP) raise SystemExit in the main thread instead of killing the process
    outright, so ``finally`` clauses (the temp folder's removal) run. Elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise SystemExit(128 + signum)

    saved = {}
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) in (signal.SIG_DFL, None):
            saved[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)


@contextmanager
def staged_output(out: str | os.PathLike, stage: str | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; on success it replaces ``out`` whole, on error it goes.

    ``out`` must be absent, an empty folder or a previous output of ``stage`` (:func:`check_replaceable`):
    an unrelated folder or a file is refused with :class:`OutputError` before anything is written. The
    temp folder (``.<name>.<pid>.<random>.tmp``) is removed on any exception, on SIGINT and on SIGTERM; one
    left by a SIGKILL is removed by the next run. Folders get the umask's mode (0755 under umask 022)."""
    from garmage.io.atomic import dir_mode, make_temp_dir

    out = Path(out)
    check_replaceable(out, stage)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(out)
    with _terminate_as_exit():
        tmp = make_temp_dir(f".{out.name}.{os.getpid()}.", out.parent)
        try:
            yield tmp
            check_replaceable(out, stage)  # nothing appeared behind our back meanwhile
            old = None
            if os.path.lexists(out):
                old = out.parent / f".{out.name}.old-{os.getpid()}"
                shutil.rmtree(old, ignore_errors=True)
                os.replace(out, old)
            os.replace(tmp, out)
            os.chmod(out, dir_mode())
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ----------------------------------------------------------------------------------------------------------
# Bad inputs versus our own bugs

_REPO = Path(__file__).resolve().parents[1]
_OWN = tuple(str(_REPO / pkg) + os.sep for pkg in ("garmage", "models", "stages", "tasks", "flows", "cli"))
#: Exception types that, raised by our own code, are bugs rather than bad inputs.
BUG_TYPES = (LookupError, TypeError, AttributeError, NameError, AssertionError, UnboundLocalError)


def is_own_bug(e: BaseException) -> bool:
    """True for an IndexError/KeyError/TypeError/AttributeError/... whose innermost frame is in this
    project's code: a bug to re-raise, not a bad input to count. The same types raised inside a third-party
    library (numpy, pygltflib, ...) on a malformed file count as bad inputs."""
    if not isinstance(e, BUG_TYPES):
        return False
    tb, last = e.__traceback__, None
    while tb is not None:
        last, tb = tb, tb.tb_next
    if last is None:
        return True
    return os.path.abspath(last.tb_frame.f_code.co_filename).startswith(_OWN)


def check_failure_fraction(stage: str, total: int, failures: list[tuple[str, str]], max_fraction: float) -> None:
    """:class:`StageFailed` when more than ``max_fraction`` of ``total`` inputs failed (or all did)."""
    if not failures:
        return
    frac = len(failures) / max(total, 1)
    if frac > max_fraction:
        raise StageFailed(f"{stage}: {len(failures)} of {total} inputs failed ({frac:.0%}), more than "
                          f"max_failure_fraction {max_fraction:g}; output not replaced", failures)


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
