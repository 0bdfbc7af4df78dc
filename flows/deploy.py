"""The served deployment: the end-to-end flow on the cron schedule of ``params.yaml: schedule``.

``garmage flow serve`` (or ``python -m flows.deploy``) registers the deployment with the Prefect API
(``$PREFECT_API_URL``, e.g. a ``prefect server start``) and executes its scheduled runs until stopped.
"""

from __future__ import annotations

from pathlib import Path

from prefect.deployments.runner import EntrypointType, RunnerDeployment
from prefect.schedules import Cron

from flows.pipeline import garmage_pipeline
from stages.params import load_params


def build_deployment(params_path: str = "params.yaml", root: str = ".") -> RunnerDeployment:
    root_p = Path(root).resolve()
    pp = Path(params_path)
    pp = pp if pp.is_absolute() else root_p / pp
    sched = load_params(pp).schedule
    return garmage_pipeline.to_deployment(
        name=sched.name,
        schedules=[Cron(sched.cron, timezone=sched.timezone)],
        parameters={"params_path": str(pp), "root": str(root_p)},
        tags=["garmagenet"],
        description="GarmageNet end-to-end pipeline (ingest -> ... -> generate), cached per stage.",
        entrypoint_type=EntrypointType.MODULE_PATH,
    )


def serve(params_path: str = "params.yaml", root: str = ".") -> None:
    from prefect import serve as prefect_serve

    prefect_serve(build_deployment(params_path, root))


if __name__ == "__main__":
    serve()
