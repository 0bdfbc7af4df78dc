"""Prefect flows: the end-to-end pipeline, its scheduled deployment."""

from tasks import env as _env  # noqa: F401  (Prefect/MLflow state under .state/ before Prefect loads)
