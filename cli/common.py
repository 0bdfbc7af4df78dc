"""What every ``garmage`` command shares: one-line stderr messages, strict JSON on stdout, ranged options."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from typing import Any

import numpy as np

from garmage.io.safe import printable


def _err(msg: str) -> None:
    """One stderr line ``garmage: msg`` (control characters escaped, so a file name cannot break it)."""
    print(f"garmage: {printable(msg)}", file=sys.stderr)


def _named(msg: str, path: object) -> str:
    """``msg`` when it already names ``path``, else ``path: msg``."""
    where = printable(path)
    return msg if where in msg else f"{where}: {msg}"


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None (JSON has no NaN/Infinity)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, np.generic):
        return _finite(x.item())
    return x


def _print_json(obj: Any, indent: int | None = None, file=None) -> None:
    """Print strict JSON (non-finite numbers become null, never ``Infinity``) to ``file`` (default stdout)."""
    print(json.dumps(_finite(obj), indent=indent, allow_nan=False, default=str), file=file, flush=file is not None)


def _ranged(kind: type, lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    """An argparse type: a finite ``kind`` within ``[lo, hi]`` (``(lo, hi]`` when ``lo_open``)."""
    def parse(text: str):
        try:
            v = kind(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"{printable(text)[:40]!r} is not {'an integer' if kind is int else 'a number'}")
        if isinstance(v, float) and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{v} is outside {left}{lo}, {hi}]")
        return v

    parse.__name__ = kind.__name__
    return parse


@contextlib.contextmanager
def json_stdout():
    """While inside, file descriptor 1 points at stderr, so whatever a library prints (warp's and
    Open3D's banners, even from C) lands there; yields a text stream on the real stdout for the command's
    own JSON lines. stdout stays strict JSON."""
    sys.stdout.flush()
    saved = sys.stdout
    try:
        own_fd = saved.fileno() == 1
    except (AttributeError, OSError, ValueError):
        own_fd = False
    real = os.dup(1)
    os.dup2(2, 1)
    # sys.stdout not on fd 1 (a test's capture, an embedding program): the JSON goes to that stream
    out = os.fdopen(os.dup(real), "w", buffering=1) if own_fd else saved
    sys.stdout = sys.stderr                       # Python-level prints (newton's timings) too
    try:
        yield out
    finally:
        sys.stdout = saved
        out.flush()
        sys.stdout.flush()
        os.dup2(real, 1)
        os.close(real)
        if own_fd:
            out.close()


@contextlib.contextmanager
def output_to(path):
    """While inside, both file descriptors 1 and 2 (and ``sys.stdout`` / ``sys.stderr``) write to ``path``
    (appended): a chatty library step (MLflow's model logging) leaves its log there, not on the terminal."""
    from pathlib import Path

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    py = sys.stdout, sys.stderr
    with open(path, "a", buffering=1) as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        sys.stdout = sys.stderr = log
        try:
            yield
        finally:
            sys.stdout, sys.stderr = py
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
