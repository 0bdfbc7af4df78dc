"""Streaming panels from the Garmage shards (models/data.py): deterministic epochs, resume, rank split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from garmage.shards import ShardWriter, write_index
from models.data import ShardPanels, panel_counts
from models.train import TrainConfig, train
from models.vae import PanelBatch

torch.set_num_threads(1)


def write_dataset(root: Path, garments: int = 14, shard_size: int = 5, R: int = 4, seed: int = 0,
                  split: str = "train") -> dict[tuple[str, int], float]:
    """Synthetic shards: garment ``g<k>`` has 1..6 panels; pixel (0, 0, 0) of panel j holds ``k * 100 + j``.
    Returns that code per (id, panel)."""
    g = np.random.default_rng(seed)
    codes, shards = {}, []
    for s in range(-(-garments // shard_size)):
        with ShardWriter(root / "shards" / f"{split}-{s:05d}.npz", compress_level=1) as w:
            for k in range(s * shard_size, min((s + 1) * shard_size, garments)):
                n = int(g.integers(1, 7))
                img = g.random((n, R, R, 4)).astype(np.float32)
                img[:, 0, 0, 0] = k * 100 + np.arange(n)
                bbox = np.tile(np.arange(6, dtype=np.float32), (n, 1)) + k
                w.add({"images": img, "bbox": bbox, "labels": np.arange(n)}, gid=f"g{k}")
                codes.update({(f"g{k}", j): float(k * 100 + j) for j in range(n)})
        shards.append({"file": f"shards/{split}-{s:05d}.npz", "split": split, "ids": w.ids})
    write_index(root, shards, resolution=R)
    return codes


def codes_of(batches) -> list[list[float]]:
    return [b["images"][:, 0, 0, 0].tolist() for b in batches]


def test_epochs_are_deterministic_cover_every_panel_and_len_is_exact(tmp_path: Path, monkeypatch):
    codes = write_dataset(tmp_path)
    import models.data as md

    loads = []
    real = md.iter_shard
    monkeypatch.setattr(md, "iter_shard", lambda *a, **k: (loads.append(a[0]), real(*a, **k))[1])
    ds = ShardPanels(tmp_path, "train", batch_size=4, window=8, seed=3)
    assert loads == [] and ds.n_panels == len(codes)                     # len() reads no image
    assert sum(int(c.sum()) for c in ds.counts) == len(codes)
    e0 = list(ds(0))
    P = len(codes)
    assert len(e0) == len(ds) == 2 * (P // 8) + (P % 8) // 4              # windows of 2 batches, last one short
    flat = [c for b in codes_of(e0) for c in b]
    assert len(set(flat)) == len(flat) and set(flat) <= set(codes.values())
    assert len(flat) == 4 * len(ds) > P - 4                              # only the last window's remainder
    for b in e0:                                                         # each panel keeps its own arrays
        assert b["images"].shape == (4, 4, 4, 4) and b["bbox"].shape == (4, 6)
        k = np.array([int(i[1:]) for i in b["id"]])
        assert np.array_equal(b["images"][:, 0, 0, 0], k * 100 + b["panel"])
        assert np.array_equal(b["bbox"][:, 0], k.astype(np.float32))
    assert codes_of(ShardPanels(tmp_path, "train", 4, window=8, seed=3)(0)) == codes_of(e0)   # same (seed, epoch)
    assert codes_of(ds(1)) != codes_of(e0)                               # another epoch, another order
    assert codes_of(ds.iter_from(1, 3)) == codes_of(ds(1))[3:]           # resume mid-epoch
    ordered = ShardPanels(tmp_path, "train", 4, window=8, shuffle=False, drop_last=False)
    flat = [c for b in codes_of(ordered(0)) for c in b]
    assert flat == sorted(codes.values()) and len(ordered) == 2 * (P // 8) + -(-(P % 8) // 4)


def test_rank_split_reads_only_its_windows(tmp_path: Path):
    codes = write_dataset(tmp_path, garments=20)
    loaded = {0: 0, 1: 0}
    parts = []
    for r in range(2):
        ds = ShardPanels(tmp_path, "train", 3, window=6, seed=1, rank=r, world_size=2, prefetch=False)
        real = ds._load
        ds._load = lambda refs, r=r, real=real: (loaded.__setitem__(r, loaded[r] + len(refs[0])), real(refs))[1]
        parts.append(list(ds(2)))
    sizes = ds._window_sizes()
    # each rank reads its own windows only, and none past its (equalised) last batch
    assert [loaded[r] for r in range(2)] == [3 * len(ds)] * 2 and 2 * 3 * len(ds) < sum(sizes)
    assert len(parts[0]) == len(parts[1]) == len(ShardPanels(tmp_path, "train", 3, window=6, rank=1, world_size=2))
    a, b = ({c for bb in codes_of(p) for c in bb} for p in parts)
    assert not a & b and len(a) + len(b) >= len(codes) - 2 * 6 - 3
    with pytest.raises(ValueError):
        ShardPanels(tmp_path, "train", 3, rank=2, world_size=2)


def test_panel_counts_from_headers_and_bad_input(tmp_path: Path):
    codes = write_dataset(tmp_path, garments=5, shard_size=5)
    n = panel_counts(tmp_path / "shards" / "train-00000.npz", 5)
    assert n.tolist() == [sum(1 for (g, _) in codes if g == f"g{k}") for k in range(5)]
    with pytest.raises(ValueError, match="holds no panels"):
        ShardPanels(tmp_path, "val")
    sub = ShardPanels(tmp_path, "train", 1, ids=["g1", "g3"], shuffle=False)        # a subset of garments
    assert [b["id"][0] for b in sub(0)] == ["g1"] * int(n[1]) + ["g3"] * int(n[3])
    with pytest.raises(ValueError, match="has no 'sketch' array"):
        panel_counts(tmp_path / "shards" / "train-00000.npz", 5, member="sketch")


def test_train_on_streamed_panels_resumes_exactly(tmp_path: Path):
    write_dataset(tmp_path / "d", garments=12, R=4)

    def make(a):
        return PanelBatch.from_numpy(a["images"], a["bbox"][:, 3:6])

    data = ShardPanels(tmp_path / "d", "train", 4, make, window=8, seed=0)
    lin = lambda: torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(64, 64))  # noqa: E731

    def loss(m, b):
        x = b.images.flatten(1) / 1000.0
        return {"loss": ((m(b.images / 1000.0) - x) ** 2).mean()}

    assert len(data) < 12
    cfg = TrainConfig(steps=3 * len(data) + 2, lr=1e-2, checkpoint_every=12, progress=False, precision="fp32")
    torch.manual_seed(0)
    full = train(lin(), loss, data, cfg, out_dir=tmp_path / "a")

    class Stop(Exception):
        pass

    def stop(s, m):
        if s == 15:                                                      # after a checkpoint in epoch 1
            raise Stop

    torch.manual_seed(0)
    with pytest.raises(Stop):
        train(lin(), loss, data, cfg, out_dir=tmp_path / "b", on_metrics=stop)
    res = train(lin(), loss, data, cfg, out_dir=tmp_path / "b")
    assert res.resumed_from == 12 and [h["loss"] for h in res.history] == [h["loss"] for h in full.history]
    a = torch.load(tmp_path / "a" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "model.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
