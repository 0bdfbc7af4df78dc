"""Peak memory of one pass over a split: the in-RAM panel loader vs streaming from the shards; prints JSON.

    python benchmarks/bench_data.py [--garments 200] [--resolution 128] [--window 256] [--batch 32]

Writes a synthetic sharded dataset (``garmage.shards`` writers: 1-15 panels per garment, random
``(N, R, R, 4) float32`` images, stored uncompressed) to a temporary folder, then runs one pass over its
``train`` split in a fresh subprocess per loader so that ``peak_rss_mb`` (``ru_maxrss``) belongs to one:

* ``in_ram`` — ``load_panels`` of the ``train_vae`` stage (every panel concatenated in memory) and an
  :class:`models.train.EpochBatches` pass building :class:`models.vae.PanelBatch`;
* ``stream`` — :class:`models.data.ShardPanels` (``--window`` panels per window, prefetch on) building the
  same batches.

``base_rss_mb`` is the RSS after the imports (torch), measured in the same subprocess before the pass.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def write_dataset(root: Path, garments: int, R: int, shard_size: int = 16, seed: int = 0) -> int:
    from garmage.shards import ShardWriter, write_index

    g = np.random.default_rng(seed)
    shards, panels = [], 0
    for s in range(-(-garments // shard_size)):
        with ShardWriter(root / "shards" / f"train-{s:05d}.npz", compress_level=0) as w:
            for k in range(s * shard_size, min((s + 1) * shard_size, garments)):
                n = int(g.integers(1, 16))
                panels += n
                w.add({"images": g.random((n, R, R, 4), dtype=np.float32),
                       "bbox": g.random((n, 6)).astype(np.float32)}, gid=f"g{k:05d}")
        shards.append({"file": f"shards/train-{s:05d}.npz", "split": "train", "ids": w.ids})
    write_index(root, shards, resolution=R)
    return panels


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(kind: str, root: str, batch: int, window: int) -> dict:
    import torch

    from models.vae import PanelBatch

    torch.set_num_threads(1)
    base = _rss_mb()
    t0 = time.perf_counter()
    n = 0
    if kind == "in_ram":
        try:
            from stages.train_vae import load_panels
        except ImportError:
            from stages.train_vae import load_panels
        from models.train import EpochBatches

        img, half, _ = load_panels(root, "train")
        timg, thalf = torch.from_numpy(img), torch.from_numpy(half.astype(np.float32))
        data = EpochBatches(len(img), batch, lambda i: PanelBatch(timg[i], thalf[i]), seed=0)
    else:
        from models.data import ShardPanels

        data = ShardPanels(root, "train", batch, lambda a: PanelBatch.from_numpy(a["images"], a["bbox"][:, 3:6]),
                           window=window, seed=0)
    for b in data(0):
        n += len(b)
    return {"kind": kind, "panels_seen": n, "batches": len(data), "seconds": time.perf_counter() - t0,
            "base_rss_mb": base, "peak_rss_mb": _rss_mb()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garments", type=int, default=200)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--window", type=int, default=256)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--child", nargs=2, metavar=("KIND", "ROOT"))
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(a.child[0], a.child[1], a.batch, a.window)))
        return
    with tempfile.TemporaryDirectory(prefix="bench-data-") as tmp:
        panels = write_dataset(Path(tmp), a.garments, a.resolution)
        out = {"garments": a.garments, "panels": panels, "resolution": a.resolution,
               "dataset_mb": sum(p.stat().st_size for p in Path(tmp).rglob("*.npz")) / 2 ** 20,
               "window": a.window, "batch": a.batch, "runs": []}
        for kind in ("in_ram", "stream"):
            p = subprocess.run([sys.executable, __file__, "--child", kind, tmp, "--batch", str(a.batch),
                                "--window", str(a.window)], capture_output=True, text=True, check=True,
                               cwd=ROOT, env={"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1",
                                              "PATH": "/usr/bin:/bin"})
            out["runs"].append(json.loads(p.stdout.strip().splitlines()[-1]))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
