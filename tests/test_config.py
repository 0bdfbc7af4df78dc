from pathlib import Path

import pytest

from garmage.config import ConfigError, IngestConfig, Params, load_params, params_from_dict, to_dict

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
    """profiles/paper.yaml: the GPU profile of the same DAG (paper §4.2.1: 256², batch 256, 200 epochs, 5e-4)."""
    p = load_params(REPO / "profiles" / "paper.yaml")
    cpu = load_params(REPO / "params.yaml")
    assert p.rasterize.resolution == 256 and p.rasterize.supersample == 4
    v = p.train_vae
    assert (v.size, v.batch_size, v.epochs, v.lr, v.mask_prob, v.kl_weight) == ("paper", 256, 200, 5e-4, 0.25, 1e-6)
    assert v.max_seconds == 0 and v.device == "auto" and p.encode.device == "auto"
    assert p.ingest.particle_distance == pytest.approx(0.006)
    # the profile holds every section of params.yaml, with the same keys
    assert set(to_dict(p)) == set(to_dict(cpu))
    assert cpu.train_vae.time_schedule and cpu.train_vae.max_seconds <= 340   # + eval + encode <= 6 min
