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
