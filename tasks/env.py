"""Process environment for the orchestration layer: where Prefect and MLflow keep their state.

The state folder (Prefect home, MLflow store, stage cache records, warp's, numba's and torch inductor's caches)
is, first match wins:

1. ``$GARMAGE_STATE`` when set;
2. ``<checkout>/.state`` (ignored by git) when the current folder is inside a checkout of this project —
   the nearest folder at or above it holding both ``dvc.yaml`` and ``params.yaml``;
3. otherwise a per-user folder: ``$XDG_STATE_HOME/garmagenet``, or ``~/.local/state/garmagenet``.

So running the CLI from an arbitrary folder never litters it with ``.state/``. A Prefect API URL, an
MLflow tracking URI or ``PREFECT_HOME`` the user set already win over these defaults. Nothing is created
here: the folder is made when something is first written to it. Imported (and applied) before Prefect
itself, by ``tasks/__init__.py`` and ``flows/__init__.py``.
"""

from __future__ import annotations

import os
from pathlib import Path


def checkout_root(start: str | os.PathLike | None = None) -> Path | None:
    """The nearest folder at or above ``start`` (default: the current folder) holding ``dvc.yaml`` and
    ``params.yaml`` — a checkout of this pipeline — or None."""
    try:
        here = Path(start if start is not None else os.getcwd()).resolve()
    except OSError:
        return None
    for d in (here, *here.parents):
        if (d / "dvc.yaml").is_file() and (d / "params.yaml").is_file():
            return d
    return None


def user_state_dir() -> Path:
    """``$XDG_STATE_HOME/garmagenet`` (an absolute ``XDG_STATE_HOME`` only, as the XDG spec says), else
    ``~/.local/state/garmagenet``."""
    xdg = os.environ.get("XDG_STATE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "state"
    return base / "garmagenet"


def state_dir() -> Path:
    """The state folder (see the module docstring), absolute."""
    env = os.environ.get("GARMAGE_STATE")
    if env:
        return Path(env).expanduser().resolve()
    root = checkout_root()
    return (root / ".state") if root is not None else user_state_dir()


def configure() -> None:
    st = state_dir()
    os.environ.setdefault("PREFECT_HOME", str(st / "prefect"))
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_RESULTS_PERSIST_BY_DEFAULT", "true")
    os.environ.setdefault("PREFECT_LOCAL_STORAGE_PATH", str(st / "prefect" / "storage"))
    os.environ.setdefault("DO_NOT_TRACK", "1")
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
    os.environ.setdefault("WARP_CACHE_PATH", str(st / "warp"))  # newton/warp kernel cache (garmage.simulate)
    for k, v in cache_env(st).items():                         # numba, torch inductor: never the package or TMPDIR
        os.environ.setdefault(k, v)


def cache_env(st: Path) -> dict[str, str]:
    """The cache folders under the state folder ``st`` that no library may put elsewhere: numba's (else
    ``__pycache__`` inside the installed package) and torch inductor's (else an empty
    ``$TMPDIR/torchinductor_<user>/`` left by every run that imports diffusers)."""
    return {"NUMBA_CACHE_DIR": str(st / "numba"), "TORCHINDUCTOR_CACHE_DIR": str(st / "torchinductor")}


configure()
