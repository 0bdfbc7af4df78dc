"""The rasterize stage: shards, split, previews, manifest, failures, determinism, the dataset reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from garmage.config import ConfigError
from garmage.garment import Garment, GarmentMeta
from garmage.io.obj import write_obj
from garmage.shards import GarmageDataset, GarmageRecord, ShardWriter, iter_shard, summarize_dataset, summarize_shard
from stages.common import read_manifest
from stages.rasterize import RasterizeConfig, hash_split, rasterize

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(resolution=64, supersample=4, point_cloud_points=256, point_cloud_views=4, sketch_views=2,
             sketch_size=64, shard_size=2, previews=3, roundtrip_checks=2, workers=1)


def _garment(i: int) -> Garment:
    from test_modalities import grid_panel

    n = (6, 7)
    w, h = 0.3 + 0.02 * i, 0.5
    f = grid_panel("front", "body_front", w, h, n, (0, 1, 0.05), ((1, 0, 0), (0, 1, 0)))
    b = grid_panel("back", "body_back", w, h, n, (w, 1, -0.05), ((-1, 0, 0), (0, 1, 0)))
    left = np.arange(n[1]) * n[0]
    right = left + n[0] - 1
    st = [[[0, int(a)], [1, int(c)]] for a, c in zip(left, right)]
    return Garment(f"g{i:03d}", (f, b), np.array(st), GarmentMeta("tops", {}, f"tops, number {i}", "test"))


@pytest.fixture(scope="module")
def garments_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("garments")
    for i in range(5):
        write_obj(_garment(i), d / "raw" / f"g{i:03d}.obj")
    from garmage.io import load_garment

    gc = load_garment(REPO / "garmage" / "data" / "garmentcode" / "shirt_mean_specification.json")
    write_obj(gc, d / "raw" / f"{gc.id}.obj")
    (d / "raw" / "broken.obj").write_text("v 0 0\nf 1 2 3\n")
    return d


@pytest.fixture(scope="module")
def run1(garments_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "garmages"
    return rasterize(RasterizeConfig(**SMALL), garments_dir, out)


def test_stage_outputs(run1):
    rep = run1
    assert rep.figures["garments"] == 6 and rep.figures["failed"] == 1
    assert len(rep.failures) == 1 and rep.failures[0][0].endswith("broken.obj")
    assert "\n" not in rep.failures[0][1]
    out = rep.out
    for name in ("index.json", "split.json", "manifest.json"):
        assert (out / name).is_file()
    assert len(list((out / "previews").glob("*.png"))) == 2
    man = read_manifest(out)
    assert man["stage"] == "rasterize" and len(man["items"]) == 6 and len(man["failures"]) == 1
    assert all(f in man["files"] for f in ("index.json", "split.json"))
    fig = rep.figures
    assert fig["area_err_pct_max"] < 2.0 and fig["stitch_px_err_max"] < 1.0 and fig["all_finite"] == 1.0
    assert "chamfer_mm_mean" in fig and fig["chamfer_mm_mean"] < 5.0
    for k in ("raster_seconds", "pooling_seconds", "boundary_seconds", "point_cloud_seconds", "sketch_seconds"):
        assert k in fig
    # the hash split (no split.json given) and the shard layout
    split = json.loads((out / "split.json").read_text())
    ids = sorted(i for s in split.values() for i in s)
    assert len(ids) == 6
    for s, members in split.items():
        assert all(hash_split(g) == s for g in members)
    assert not list(out.rglob("*.tmp"))


def test_dataset_reader_streams_records(run1):
    ds = GarmageDataset(run1.out)
    assert len(ds) == 6
    n = 0
    for rec in ds.iter_records():
        n += 1
        assert rec.garmage.images.shape[1:] == (64, 64, 4)
        assert rec.boundary is not None and len(rec.boundary) > 0
        assert rec.point_cloud is not None and len(rec.point_cloud) == 256
        assert rec.sketches is not None and rec.sketches.images.shape == (2, 64, 64)
        assert rec.caption.startswith("tops") or rec.id == "shirt_mean"
    assert n == 6
    rec = ds.get("g002")
    assert rec.caption == "tops, number 2" and rec.garmage.labels.tolist() == [2, 3]
    assert rec.boundary.sewing.any()
    shuffled = [gid for gid, _ in ds.iter_arrays(shuffle=True, seed=1, names=["dims"])]
    assert sorted(shuffled) == sorted(ds.ids())
    s = summarize_dataset(run1.out)
    json.dumps(s)
    assert s["garments"] == 6
    sh = summarize_shard(run1.out / ds.shards[0]["file"])
    json.dumps(sh)
    assert "images" in sh["arrays"]


def test_stage_deterministic_and_parallel(run1, garments_dir, tmp_path):
    rep = rasterize(RasterizeConfig(**{**SMALL, "workers": 2}), garments_dir, tmp_path / "garmages")
    a, b = read_manifest(run1.out)["files"], read_manifest(rep.out)["files"]
    shards = {k: v for k, v in a.items() if k.startswith("shards/")}
    assert shards and all(b[k] == v for k, v in shards.items())
    assert a["split.json"] == b["split.json"] and a["index.json"] == b["index.json"]


def test_split_file_is_honoured(garments_dir, tmp_path):
    d = tmp_path / "g"
    (d / "raw").mkdir(parents=True)
    for f in (garments_dir / "raw").glob("g00[01].*"):
        (d / "raw" / f.name).write_bytes(f.read_bytes())
    (d / "split.json").write_text(json.dumps({"test": ["g000"], "val": ["g001"]}))
    rep = rasterize(RasterizeConfig(**{**SMALL, "sketch_views": 0, "point_cloud_points": 0}), d, tmp_path / "o")
    split = json.loads((rep.out / "split.json").read_text())
    assert split["test"] == ["g000"] and split["val"] == ["g001"] and split["train"] == []
    ds = GarmageDataset(rep.out)
    assert ds.ids("test") == ["g000"]
    rec = ds.get("g000")
    assert rec.point_cloud is None and rec.sketches is None


def test_shard_writer_atomic(tmp_path):
    from garmage.rasterize import rasterize_garment

    gm = rasterize_garment(_garment(0), resolution=16)
    path = tmp_path / "s.npz"
    with pytest.raises(RuntimeError):
        with ShardWriter(path) as w:
            w.add(GarmageRecord(gm))
            raise RuntimeError("boom")
    assert not path.exists() and not list(tmp_path.iterdir())
    with ShardWriter(path, compress_level=1) as w:
        w.add(GarmageRecord(gm))
    [(gid, arrays)] = list(iter_shard(path))
    assert gid == "g000" and np.array_equal(arrays["images"], gm.images)
    with np.load(path, allow_pickle=False) as z:  # a plain npz
        assert "00000/images" in z.files


def test_config_validation():
    with pytest.raises(ConfigError, match="rasterize.resolution"):
        RasterizeConfig(resolution=2)
    with pytest.raises(ConfigError, match="rasterize.alpha"):
        RasterizeConfig(alpha="soft")
    with pytest.raises(FileNotFoundError):
        rasterize(RasterizeConfig(), Path("/nonexistent-garments"), Path("/tmp/never-written"))
