"""The scheduled deployment: valid, and one scheduled run executes on the session's real Prefect server."""

from __future__ import annotations

import asyncio
from pathlib import Path

import yaml

from garmage.io.garmageset import write_garmageset


def test_deployment_definition_is_valid(tmp_path):
    from flows.deploy import build_deployment

    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"schedule": {"name": "weekly", "cron": "15 4 * * 1"}}))
    d = build_deployment("params.yaml", str(tmp_path))
    assert d.name == "weekly"
    assert d.entrypoint == "flows.pipeline.garmage_pipeline"
    assert len(d.schedules) == 1
    sched = d.schedules[0].schedule
    assert sched.cron == "15 4 * * 1" and sched.timezone == "UTC"
    assert d.parameters == {"params_path": str(tmp_path / "params.yaml"), "root": str(tmp_path.resolve())}


def test_scheduled_run_executes_on_local_server(tmp_path, two_panel_garment, prefect_server):
    from prefect import get_client
    from prefect.client.schemas.objects import StateType
    from prefect.deployments import run_deployment
    from prefect.runner import Runner

    from flows.deploy import build_deployment

    src = tmp_path / "src"
    write_garmageset([two_panel_garment], src)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({
        "ingest": {"source": "garmageset", "input": str(src), "workers": 1},
        "rasterize": {"resolution": 32, "point_cloud_points": 256, "sketch_views": 1, "workers": 1},
        "train_vae": {"size": "tiny", "threads": 1, "train": {"steps": 10}},
        "train_jigsaw": {"size": "tiny", "threads": 1, "max_points": 300, "train": {"steps": 4, "val_every": 2}},
        "embed_text": {"variants": 1, "threads": 1},                      # h-gen: generation stages, tiny
        "train_dit": {"size": "tiny", "threads": 1, "train": {"steps": 10, "val_every": 0, "batch_size": 2}},
        "train_sketch": {"size": 32, "widths": [8, 16], "dim": 16, "train": {"steps": 2, "batch_size": 2}},  # h-encoders
        "train_points": {"n_points": 128, "variants": 1, "sa1_centres": 32, "sa1_k": 8, "sa2_centres": 8, "sa2_k": 8,
                         "dim": 16, "train": {"steps": 2, "batch_size": 2}},
        "generate": {"prompts": ["dress, mini length"], "samples": 1, "steps": 2, "threads": 1},
        "evaluate": {"points": 32, "nn_points": 16, "repeats": 1, "steps": 2, "cond_samples": 1, "threads": 1},
        "simulate": {"max_garments": 0, "max_generated": 0, "previews": 0},  # the stage runs, no drape: the
        # schedule is what this test checks (newton's first kernel build here raced the flow under load);
        # test_dvc and test_simulate drape
        "schedule": {"name": "ci-nightly", "cron": "0 3 * * *"},
    }))
    d = build_deployment("params.yaml", str(tmp_path))

    async def go():
        runner = Runner(name="test-runner", query_seconds=1, pause_on_shutdown=False)
        dep_id = await runner.aadd_deployment(d)
        async with get_client() as client:
            dep = await client.read_deployment(dep_id)
            assert dep.schedules and dep.schedules[0].schedule.cron == "0 3 * * *"
        fr = await run_deployment(f"garmage-pipeline/{d.name}", timeout=0)  # a run in Scheduled state
        await runner.start(run_once=True)
        async with get_client() as client:
            return await client.read_flow_run(fr.id)

    run = asyncio.run(go())
    assert run.state.type == StateType.COMPLETED, run.state
    assert (tmp_path / "data" / "garments" / "raw" / "g-001.obj").is_file()
    assert (tmp_path / "data" / "tokens" / "tokens.npz").is_file()  # the whole DAG ran
