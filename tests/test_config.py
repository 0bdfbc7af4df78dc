from pathlib import Path

import pytest

from garmage.config import ConfigError
from stages.ingest import IngestConfig
from stages.params import Params, load_params, params_from_dict, to_dict

REPO = Path(__file__).resolve().parents[1]


def test_repo_params_load_into_frozen_dataclasses():
    p = load_params(REPO / "params.yaml")
    assert isinstance(p, Params) and isinstance(p.ingest, IngestConfig)
    assert p.ingest.source == "synthetic" and p.ingest.max_panels == 32 and p.ingest.n >= 100
    assert (REPO / p.ingest.input).is_dir()
    with pytest.raises(Exception):
        p.ingest.source = "glb"  # frozen


def test_missing_sections_take_defaults_and_ints_widen_to_float():
    p = params_from_dict({"ingest": {"edge_spacing": 1}})
    assert p.ingest.edge_spacing == 1.0 and isinstance(p.ingest.edge_spacing, float)
    assert p.schedule.cron == "0 3 * * *"
    assert to_dict(p.ingest)["edge_spacing"] == 1.0


@pytest.mark.parametrize(
    "data, message",
    [
        ({"ingest": {"sorce": "glb"}}, "params.yaml: ingest: unknown key 'sorce'"),
        ({"ingets": {}}, "params.yaml: unknown key 'ingets'"),
        ({"ingest": {"max_panels": "many"}}, "params.yaml: ingest.max_panels: expected an integer"),
        ({"ingest": {"max_panels": 2.5}}, "ingest.max_panels: expected an integer"),
        ({"ingest": {"edge_spacing": True}}, "ingest.edge_spacing: expected a number"),
        ({"ingest": {"source": "fbx"}}, "params.yaml: ingest.source: 'fbx' is not one of"),
        ({"ingest": {"edge_spacing": -0.1}}, "ingest.edge_spacing: must be > 0"),
        ({"ingest": []}, "params.yaml: ingest: expected a mapping"),
    ],
)
def test_bad_params_fail_with_one_line(data, message):
    with pytest.raises(ConfigError) as ei:
        params_from_dict(data, "params.yaml")
    assert message in str(ei.value) and "\n" not in str(ei.value)


def test_load_params_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("ingest: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_params(bad)
    unk = tmp_path / "unk.yaml"
    unk.write_text("ingest:\n  source: glb\n  colour: red\n")
    with pytest.raises(ConfigError, match="unk.yaml: ingest: unknown key 'colour'"):
        load_params(unk)


def test_device_is_validated_and_cuda_without_a_gpu_is_one_line(tmp_path):
    from garmage.config import resolve_device

    with pytest.raises(ConfigError, match=r"params.yaml: train_vae.device: must be cpu, cuda, cuda:N or auto"):
        params_from_dict({"train_vae": {"device": "tpu"}}, "params.yaml")
    assert params_from_dict({"encode": {"device": "cuda:1"}}).encode.device == "cuda:1"
    assert resolve_device("cpu") == "cpu"
    import torch

    if not torch.cuda.is_available():
        assert resolve_device("auto") == "cpu"
        with pytest.raises(ConfigError, match="torch sees no CUDA GPU") as ei:
            resolve_device("cuda")
        assert "\n" not in str(ei.value)


def test_paper_profile_is_the_papers_setting():
    """profiles/paper.yaml: the GPU profile of the same DAG (paper §4.2.1: 256², batch 256, 200 epochs, 5e-4),
    listing only what it changes (it extends params.yaml)."""
    import yaml

    p = load_params(REPO / "profiles" / "paper.yaml")
    cpu = load_params(REPO / "params.yaml")
    assert p.rasterize.resolution == 256 and p.rasterize.supersample == 4
    v, t = p.train_vae, p.train_vae.train
    assert (v.size, t.batch_size, t.epochs, t.lr, v.mask_prob, v.kl_weight) == ("paper", 256, 200, 5e-4, 0.25, 1e-6)
    assert t.max_seconds == 0 and v.device == "auto" and p.encode.device == "auto"
    assert p.ingest.particle_distance == pytest.approx(0.006)
    # the untouched values come from params.yaml
    assert p.train_vae.train.weight_decay == cpu.train_vae.train.weight_decay and p.schedule == cpu.schedule
    raw = yaml.safe_load((REPO / "profiles" / "paper.yaml").read_text())
    assert raw["extends"] == "../params.yaml" and "schedule" not in raw and "tracking" not in raw
    # every key the profile lists changes something
    base = yaml.safe_load((REPO / "params.yaml").read_text())

    def same(over, under, where=""):
        for k, val in over.items():
            if isinstance(val, dict):
                same(val, under[k], f"{where}{k}.")
            else:
                assert under.get(k) != val, f"profile repeats {where}{k}"

    same({k: x for k, x in raw.items() if k != "extends"}, base)


def test_nested_train_block_is_the_loops_config():
    from models.train import TrainConfig

    p = params_from_dict({"train_vae": {"train": {"steps": 7, "lr": 1}}}, "params.yaml")
    assert isinstance(p.train_vae.train, TrainConfig) and p.train_vae.train.steps == 7 and p.train_vae.train.lr == 1.0
    with pytest.raises(ConfigError, match=r"params.yaml: train_vae.train: unknown key 'stpes'"):
        params_from_dict({"train_vae": {"train": {"stpes": 7}}}, "params.yaml")
    with pytest.raises(ConfigError, match=r"train_vae.train.*precision") as ei:
        params_from_dict({"train_vae": {"train": {"precision": "fp8"}}}, "params.yaml")
    assert "\n" not in str(ei.value)


def test_dvc_yaml_is_generated_from_the_registry():
    """`garmage dag --check` passes on the committed dvc.yaml and fails on an edited one."""
    import subprocess
    import sys

    from stages import registry

    assert (REPO / "dvc.yaml").read_text() == registry.dvc_yaml_text()
    r = subprocess.run([sys.executable, "-m", "cli", "dag", "--check"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_dag_check_fails_on_a_stale_file(tmp_path):
    import subprocess
    import sys

    stale = tmp_path / "dvc.yaml"
    stale.write_text((REPO / "dvc.yaml").read_text().replace("- stages/ingest.py\n", ""))
    r = subprocess.run([sys.executable, "-m", "cli", "dag", "--check", "--dvc-yaml", str(stale)], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 1 and "differs from stages/registry.py" in r.stderr


def test_stage_code_deps_are_the_import_closure():
    from stages import registry
    from stages.deps import import_closure

    deps = {s.name: set(registry.stage_code_files(s)) for s in registry.STAGES}
    # what the landed dvc.yaml missed: the split, the IO package, the data model, the mesh helpers
    assert {"garmage/split.py", "stages/ingest.py", "garmage/synthetic/body.py"} <= deps["ingest"]
    assert {"garmage/io/obj.py", "garmage/garment.py", "garmage/mesh.py", "garmage/shards.py"} <= deps["rasterize"]
    assert {"models/vae.py", "models/train.py", "stages/train_vae.py"} <= deps["train_vae"]
    assert "stages/train_vae.py" in deps["encode"]               # encode loads the VAE through it
    # a change to the DAG declaration or to orchestration code is no stage's code dependency
    for d in deps.values():
        assert not any(f.startswith(("tasks/", "flows/", "cli/")) for f in d)
        assert "stages/registry.py" not in d and "stages/params.py" not in d
    assert "models.vae" not in import_closure("stages.ingest")
