"""The sharded Garmage dataset: per-garment records in zip shards that stream.

Layout of a dataset folder (``data/garmages/``)::

    index.json                       format, version, resolution, shard list (file, split, ids), counts
    split.json                       {"train": [ids], "val": [ids], "test": [ids]}
    shards/<split>-<k:05d>.npz       up to ``shard_size`` garments each

A shard is a standard ``.npz`` (a zip of ``.npy`` members, readable with ``np.load(..., allow_pickle=False)``)
whose members are named ``<slot:05d>/<array>``, one group per garment, plus ``__ids__`` (a 0-d unicode
array: the JSON list of garment ids by slot). A garment's arrays are those of :meth:`GarmageRecord.arrays`:

* the Garmage: ``dims (N, 2)``, ``bbox (N, 6)``, ``images (N, R, R, 4) float32``, ``labels (N,)``,
  ``stitches (M, 2, 2) float32``, ``uv_center (N, 2)``, ``warp_angle (N,)``, ``meta`` (JSON: id, panel ids,
  caption, category) — see :mod:`garmage.garmage_image`;
* boundary points ``boundary_{xyz, uv, panel, loop, sewing, partner}`` (:mod:`garmage.modalities.boundary`);
* the point cloud ``pc_{points, normals, panel, visible}`` (:mod:`garmage.modalities.pointcloud`);
* sketches ``sketch_images (V, S, S) uint8``, ``sketch_c2w (V, 4, 4)``, ``sketch_fov_x`` ().

Members are deflate-compressed (level ``compress_level``, 0 = stored) and carry a fixed timestamp, so the
same records give the same bytes. Reading a garment decompresses only its members: iterating a shard holds
one garment in memory at a time. Shards are written to a temporary file and renamed when complete.
"""

from __future__ import annotations

import json
import os
import random
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from garmage.garmage_image import Garmage, summarize_garmage
from garmage.io.atomic import atomic_write_json
from garmage.modalities.boundary import BoundaryPoints
from garmage.modalities.pointcloud import PointCloud
from garmage.modalities.sketch import Sketches

FORMAT = "garmage-shards"
VERSION = 1
INDEX = "index.json"
SPLITS = ("train", "val", "test")
_IDS = "__ids__"
_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True, eq=False)
class GarmageRecord:
    """One garment of the dataset: its Garmage and aligned modalities (each optional)."""

    garmage: Garmage
    boundary: BoundaryPoints | None = None
    point_cloud: PointCloud | None = None
    sketches: Sketches | None = None

    @property
    def id(self) -> str:
        return self.garmage.id

    @property
    def caption(self) -> str:
        return self.garmage.caption

    def arrays(self) -> dict[str, np.ndarray]:
        out = dict(self.garmage.arrays())
        for part in (self.boundary, self.point_cloud, self.sketches):
            if part is not None:
                out.update(part.arrays())
        return out

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> "GarmageRecord":
        return cls(
            Garmage.from_arrays(d),
            BoundaryPoints.from_arrays(d) if "boundary_xyz" in d else None,
            PointCloud.from_arrays(d) if "pc_points" in d else None,
            Sketches.from_arrays(d) if "sketch_images" in d else None,
        )


class ShardWriter:
    """Write one shard incrementally; the file appears (atomically) on :meth:`close`.

    Parameters
    ----------
    path : path of the final ``.npz``
    compress_level : int
        Deflate level 1..9, or 0 to store uncompressed.
    """

    def __init__(self, path: str | os.PathLike, compress_level: int = 1) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.level = int(compress_level)
        self.ids: list[str] = []
        self._zf = zipfile.ZipFile(self.tmp, "w", allowZip64=True)

    def _write(self, name: str, arr: np.ndarray) -> None:
        info = zipfile.ZipInfo(name + ".npy", date_time=_EPOCH)
        info.compress_type = zipfile.ZIP_DEFLATED if self.level > 0 else zipfile.ZIP_STORED
        if self.level > 0:
            info._compresslevel = self.level  # read by ZipFile.open(info, "w") (3.11+)
        info.external_attr = 0o644 << 16
        with self._zf.open(info, "w", force_zip64=True) as f:
            np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)

    def add(self, record: GarmageRecord | dict[str, np.ndarray], gid: str | None = None) -> int:
        """Append one garment; returns its slot."""
        arrays = record.arrays() if isinstance(record, GarmageRecord) else record
        gid = record.id if isinstance(record, GarmageRecord) else gid
        if not gid:
            raise ValueError("a garment id is required")
        slot = len(self.ids)
        for k in sorted(arrays):
            self._write(f"{slot:05d}/{k}", arrays[k])
        self.ids.append(gid)
        return slot

    def close(self) -> dict[str, Any]:
        """Finish the shard and rename it into place; returns ``{"file", "ids", "bytes"}``."""
        self._write(_IDS, np.array(json.dumps(self.ids)))
        self._zf.close()
        os.replace(self.tmp, self.path)
        return {"file": self.path.name, "ids": list(self.ids), "bytes": self.path.stat().st_size}

    def abort(self) -> None:
        try:
            self._zf.close()
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def shard_ids(path: str | os.PathLike) -> list[str]:
    """The garment ids of a shard, by slot."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z[_IDS]))


def iter_shard(path: str | os.PathLike, names: Sequence[str] | None = None,
               order: Sequence[int] | None = None) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
    """Yield ``(id, arrays)`` per garment of a shard (``names``: only those arrays; ``order``: slots)."""
    with np.load(path, allow_pickle=False) as z:
        ids = json.loads(str(z[_IDS]))
        groups: dict[int, list[str]] = {}
        for key in z.files:
            if key == _IDS:
                continue
            slot, name = key.split("/", 1)
            if names is None or name in names:
                groups.setdefault(int(slot), []).append(name)
        for slot in (order if order is not None else range(len(ids))):
            yield ids[slot], {n: z[f"{slot:05d}/{n}"] for n in groups.get(slot, [])}


def write_index(root: str | os.PathLike, shards: list[dict[str, Any]], **meta: Any) -> Path:
    """Write ``root/index.json`` for shards listed as ``{"file": "shards/..", "split": .., "ids": [..]}``."""
    root = Path(root)
    counts = {s: sum(len(x["ids"]) for x in shards if x["split"] == s) for s in sorted({x["split"] for x in shards})}
    atomic_write_json(root / INDEX, {"format": FORMAT, "version": VERSION, **meta, "counts": counts,
                                     "garments": sum(counts.values()), "shards": shards})
    return root / INDEX


class GarmageDataset:
    """Read a sharded dataset folder (see the module docstring).

    ``iter_records`` / ``iter_arrays`` stream garments shard by shard (one garment in memory at a time);
    ``get(id)`` reads one garment.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        p = self.root / INDEX
        if not p.is_file():
            raise FileNotFoundError(f"{self.root}: no {INDEX} (not a Garmage dataset)")
        self.index = json.loads(p.read_text())
        if self.index.get("format") != FORMAT:
            raise ValueError(f"{p}: not a {FORMAT} index")
        self._where = {gid: (k, slot) for k, s in enumerate(self.index["shards"]) for slot, gid in enumerate(s["ids"])}

    @property
    def shards(self) -> list[dict[str, Any]]:
        return list(self.index["shards"])

    def ids(self, split: str | None = None) -> list[str]:
        return [g for s in self.index["shards"] if split is None or s["split"] == split for g in s["ids"]]

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, gid: str) -> bool:
        return gid in self._where

    def iter_arrays(self, split: str | None = None, *, names: Sequence[str] | None = None, shuffle: bool = False,
                    seed: int = 0) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
        """Yield ``(id, arrays)``; ``shuffle`` permutes shard order and slots within each shard (seeded)."""
        shards = [s for s in self.index["shards"] if split is None or s["split"] == split]
        rng = random.Random(seed)
        if shuffle:
            rng.shuffle(shards)
        for s in shards:
            order = list(range(len(s["ids"])))
            if shuffle:
                rng.shuffle(order)
            yield from iter_shard(self.root / s["file"], names, order)

    def iter_records(self, split: str | None = None, *, shuffle: bool = False, seed: int = 0) -> Iterator[GarmageRecord]:
        for _, arrays in self.iter_arrays(split, shuffle=shuffle, seed=seed):
            yield GarmageRecord.from_arrays(arrays)

    def get_arrays(self, gid: str, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        k, slot = self._where[gid]
        for _, arrays in iter_shard(self.root / self.index["shards"][k]["file"], names, [slot]):
            return arrays
        raise KeyError(gid)

    def get(self, gid: str) -> GarmageRecord:
        return GarmageRecord.from_arrays(self.get_arrays(gid))


def summarize_shard(path: str | os.PathLike, max_garments: int = 3) -> dict[str, Any]:
    """JSON-able summary of a shard: ids, sizes, array shapes of its first garment, a few garment summaries."""
    path = Path(path)
    ids = shard_ids(path)
    out: dict[str, Any] = {"file": str(path), "bytes": path.stat().st_size, "garments": len(ids), "ids": ids}
    summaries = []
    for k, (gid, arrays) in enumerate(iter_shard(path, order=range(min(max_garments, len(ids))))):
        if k == 0:
            out["arrays"] = {n: [list(a.shape), str(a.dtype)] for n, a in sorted(arrays.items())}
        rec = GarmageRecord.from_arrays(arrays)
        s = summarize_garmage(rec.garmage)
        s.pop("panel_list", None)
        if rec.boundary is not None:
            s["boundary_points"] = len(rec.boundary)
            s["sewing_points"] = int(rec.boundary.sewing.sum())
        if rec.point_cloud is not None:
            s["point_cloud_points"] = len(rec.point_cloud)
        if rec.sketches is not None:
            s["sketch_views"] = int(rec.sketches.images.shape[0])
        summaries.append(s)
    out["first_garments"] = summaries
    return out


def summarize_dataset(root: str | os.PathLike) -> dict[str, Any]:
    """JSON-able summary of a dataset folder from its index (no shard is opened)."""
    ds = GarmageDataset(root)
    idx = ds.index
    return {"root": str(ds.root), "garments": len(ds), "counts": idx.get("counts", {}),
            "shards": len(idx["shards"]), "resolution": idx.get("resolution"),
            "bytes": sum((ds.root / s["file"]).stat().st_size for s in idx["shards"] if (ds.root / s["file"]).exists())}


def chunk(ids: Iterable[str], size: int) -> list[list[str]]:
    """Split ``ids`` into consecutive lists of at most ``size``."""
    ids = list(ids)
    return [ids[i : i + size] for i in range(0, len(ids), max(1, size))]
