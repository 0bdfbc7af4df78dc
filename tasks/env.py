"""Process environment for the orchestration layer: where Prefect and MLflow keep their state.

Everything lives under the repository's ignored ``.state/`` (or ``$GARMAGE_STATE``) unless the user set the
variable already: a Prefect API URL, an MLflow tracking URI, ``PREFECT_HOME`` all win over these defaults.
Imported (and applied) before Prefect itself, by ``tasks/__init__.py`` and ``flows/__init__.py``.
"""

from __future__ import annotations

import os
from pathlib import Path


def state_dir() -> Path:
    return Path(os.environ.get("GARMAGE_STATE", ".state")).resolve()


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


configure()
