"""Orchestration: thin wrappers that run the pure stages of :mod:`stages`, log them to MLflow and
expose them as cached Prefect tasks. No maths here."""

from tasks import env as _env  # noqa: F401  (sets PREFECT_HOME etc. before anything imports Prefect)
