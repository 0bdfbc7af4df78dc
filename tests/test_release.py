"""The shipped weights (release/), the model every command resolves, and the one-piece measure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stages.release import REQUIRED, ReleaseError, build_release, check_release, missing_parts, resolve_model


def _fake_model(root: Path, parts=tuple(REQUIRED), payload: bytes = b"w") -> Path:
    for p in parts:
        for f in REQUIRED[p]:
            (root / p).mkdir(parents=True, exist_ok=True)
            (root / p / f).write_bytes(payload + f.encode())
    return root


def test_resolve_model_order_explicit_then_checkpoints_then_release(tmp_path):
    ck, rel = tmp_path / "checkpoints", _fake_model(tmp_path / "release")
    src = resolve_model(None, checkpoints=ck, release=rel)            # no checkpoints: the release
    assert src.kind == "release" and src.path == rel and "release" in src.describe()
    _fake_model(ck, ("vae",))                                         # incomplete checkpoints are passed over
    src = resolve_model(None, checkpoints=ck, release=rel)
    assert src.kind == "release" and "lacks dit/model.pt" in src.describe()
    assert resolve_model(None, ("vae",), checkpoints=ck, release=rel).kind == "checkpoints"
    _fake_model(ck)
    assert resolve_model(None, checkpoints=ck, release=rel).kind == "checkpoints"
    mine = _fake_model(tmp_path / "mine")
    assert resolve_model(str(mine), checkpoints=ck, release=rel).path == mine
    with pytest.raises(FileNotFoundError, match="nope/dit/model.pt: missing"):
        resolve_model(str(tmp_path / "nope"), checkpoints=ck, release=rel)
    with pytest.raises(FileNotFoundError, match="no trained model"):
        resolve_model(None, checkpoints=tmp_path / "x", release=tmp_path / "y")
    assert missing_parts(tmp_path / "y", ("jigsaw",)) == ["jigsaw/model.pt", "jigsaw/config.json"]


def test_build_release_hashes_every_file_and_check_finds_tampering(tmp_path):
    ck = _fake_model(tmp_path / "ck")
    (ck / "dit" / "preview.png").write_bytes(b"png")                 # previews stay out of the release
    (ck / "vae" / "sub").mkdir()
    (ck / "vae" / "sub" / "extra.json").write_text("{}")
    params = tmp_path / "params.yaml"
    params.write_text("ingest:\n  n: 3\n")
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "generation.json").write_text(json.dumps({"dit_mmd": 1.5}))
    out = tmp_path / "release"
    man = build_release(ck, out, params_file=params, profile="profiles/x.yaml", metrics_root=tmp_path)
    assert man["metrics"]["generation"] == {"dit_mmd": 1.5} and man["profile"] == "profiles/x.yaml"
    assert set(man["files"]) == {f"{p}/{f}" for p in REQUIRED for f in REQUIRED[p]} | {"vae/sub/extra.json", "params.yaml"}
    assert man["bytes"] == sum(v["bytes"] for v in man["files"].values())
    assert check_release(out) == []
    (out / "dit" / "stats.json").write_bytes(b"changed")
    (out / "stray.bin").write_bytes(b"x")
    (out / "vae" / "config.json").unlink()
    probs = check_release(out)
    assert "dit/stats.json: SHA-256 differs from the manifest" in probs and "stray.bin: not in the manifest" in probs
    assert "vae/config.json: missing" in probs
    with pytest.raises(ReleaseError, match="release: .*\\(\\+\\d+ more\\)"):
        from stages.release import read_release_manifest

        read_release_manifest(out)
    with pytest.raises(ReleaseError, match="over the 0 MiB cap"):
        build_release(ck, tmp_path / "r2", params_file=params, profile="p", max_bytes=10)
    assert not (tmp_path / "r2").exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("keep")
    from stages.common import OutputError

    with pytest.raises(OutputError):
        build_release(ck, foreign, params_file=params, profile="p")
    assert (foreign / "mine.txt").read_text() == "keep"


def test_one_piece_fraction_counts_faces_and_stitches(two_panel_garment):
    import dataclasses

    from garmage.postprocess.metrics import ONE_PIECE, one_piece_fraction

    g = two_panel_garment
    assert one_piece_fraction(g) == 1.0                               # sewn at both sides: one piece
    loose = dataclasses.replace(g, stitches=np.zeros((0, 2, 2), np.int64))
    assert one_piece_fraction(loose) == pytest.approx(0.5)            # two equal panels, no seam
    one = dataclasses.replace(g, stitches=g.stitches[:1])             # one stitch joins them
    assert one_piece_fraction(one) == 1.0 >= ONE_PIECE


def test_shipped_release_matches_its_manifest_and_generates_one_piece_garments(tmp_path, capfd, monkeypatch):
    """The committed release/ weights: every file's SHA-256, and a small generation from a fresh clone's
    point of view (no checkpoints/: the release is what the command picks) writes one-piece garments."""
    from garmage.io.obj import read_obj
    from garmage.postprocess.metrics import ONE_PIECE, one_piece_fraction
    from stages import release

    man = release.read_release_manifest(release.RELEASE)       # raises on any hash mismatch
    assert man is not None, "release/manifest.json is missing: the shipped weights are part of the repository"
    assert man["bytes"] <= release.MAX_RELEASE_BYTES and man["profile"] == "profiles/release-cpu.yaml"
    assert len(man["code_commit"]) >= 40 and man["dataset_fingerprint"] != "unknown"
    assert check_release(release.RELEASE) == []
    monkeypatch.setattr(release, "CHECKPOINTS", tmp_path / "no-checkpoints")
    monkeypatch.setenv("GARMAGE_REGISTER_RELEASE", "0")
    from cli.main import main

    out = tmp_path / "gen"
    rc = main(["generate", "--prompt", "dress, a-line, knee length, sleeveless", "--n", "2", "--seed", "1",
               "--steps", "20", "--out", str(out), "--formats", "obj"])
    cap = capfd.readouterr()
    assert "shipped release weights" in cap.err
    assert rc in (0, 1)
    objs = sorted(out.glob("*/garment.obj"))
    assert objs, cap.err
    fr = [one_piece_fraction(read_obj(o)) for o in objs]
    assert np.mean(np.asarray(fr) >= ONE_PIECE) >= 0.5, fr


def test_release_registered_once_as_garmagenet_at_release(tmp_path, monkeypatch):
    """``models:/garmagenet@release`` points at the shipped weights after the first use; a second use logs
    nothing (the marker in the state folder); the alias survives another registration of the same release."""
    import mlflow

    from stages.release import RELEASE
    from tasks.release import ALIAS, register_release

    monkeypatch.setenv("GARMAGE_STATE", str(tmp_path / "state"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    info = register_release(RELEASE)
    assert info is not None and info["alias"] == ALIAS and info["model_uri"] == "models:/garmagenet@release"
    client = mlflow.MlflowClient()
    mv = client.get_model_version_by_alias("garmagenet", ALIAS)
    assert str(mv.version) == str(info["version"])
    run = client.get_run(mv.run_id)
    assert run.data.tags["release_profile"] == "profiles/release-cpu.yaml"
    assert register_release(RELEASE) is None                         # once per release and store
    again = register_release(RELEASE, force=True)
    assert str(client.get_model_version_by_alias("garmagenet", ALIAS).version) == str(again["version"]) != str(info["version"])
