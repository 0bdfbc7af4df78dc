"""The ``rasterize`` stage: canonical garments -> sharded Garmages with their aligned modalities.

Input: a garments folder written by ``ingest`` (``raw/<id>.obj`` + sidecars; optional ``split.json``).
Output (``data/garmages/`` by default)::

    index.json                  shard list (file, split, ids), counts, resolution (see garmage.shards)
    split.json                  {"train": [...], "val": [...], "test": [...]} as used
    shards/<split>-<k>.npz      GarmageRecords: Garmage + boundary points + point cloud + sketches + caption
    previews/<id>.png           for the first ``previews`` garments: xyz tiles, decoded points, point cloud,
                                boundary points (sewing red), sketches — to look at
    manifest.json               params, figures, per-garment items, failures, SHA-256 of every file

The split comes from ``garments_dir/split.json`` when present (``{"train": [ids], ...}`` or ``{id: split}``;
ids it does not list fall back to the hash rule), otherwise it is deterministic by id: ``u = int(sha256(id)
[:8], 16) / 2^32``; ``u < 0.8`` train, ``u < 0.9`` val, else test. Within a split, ids are sorted and cut
into shards of ``shard_size``. Shards are the unit of parallel work (a process pool of ``workers``; each
worker holds one garment at a time and writes its shard itself, so memory stays flat) and the output bytes
do not depend on scheduling. A garment that fails is reported in ``report.failures`` (and the manifest's
``failures``) and skipped; a garment whose id is not its file's stem (a sidecar ``"id"`` edited by hand,
which could make two files one garment) is such a failure. The stage fails, leaving ``out_dir`` as it was,
only when more than ``max_failure_fraction`` of the garments failed; an IndexError/KeyError/TypeError/
AttributeError raised by this project's own code is a bug and is re-raised, never counted.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from garmage.config import ConfigError, to_dict
from stages.common import (StageReport, check_failure_fraction, is_own_bug, one_line, staged_output,
                           write_manifest)


@dataclass(frozen=True)
class RasterizeConfig:
    """Rasterize canonical garments into sharded Garmages (``data/garmages/``).

    resolution : Garmage image size ``R`` (paper 256).
    supersample : rasterize at ``R * supersample`` then sparse-pool (paper 4: 1024 -> 256).
    alpha : ``coverage`` (alpha = covered fraction of each pixel) or ``binary`` (release: touched = 1).
    boundary_spacing : 3D spacing (m) of the resampled boundary points (the particle distance).
    boundary_tol_px : max distance (pixels) from a boundary point to a stitched segment to label it sewing.
    point_cloud_points : points per garment (Poisson-disk).
    point_cloud_inner_density : density of occluded surface relative to visible surface.
    point_cloud_views : virtual cameras of the visibility test.
    sketch_views : line-art views on a circle (the paper renders 24; 0 = no sketches).
    sketch_size : sketch image size in pixels.
    sketch_fov : horizontal field of view of the sketch cameras (degrees).
    shard_size : garments per shard.
    compress_level : deflate level of shard members (0 = stored: fastest; 1 shrinks 2-4x at ~0.3-0.6 s/garment).
    image_dtype : ``float32`` (lossless) or ``float16`` (halves the shards; <= 0.3 mm on a 1 m panel).
    previews : garments (first ids) that get a preview PNG.
    roundtrip_checks : garments (first ids) whose Chamfer round trip is measured (area and stitch errors
        are measured for every garment).
    seed : seed of the point-cloud sampling (per garment: seed + crc of the id).
    workers : processes (0 = one per core).
    max_failure_fraction : the stage fails when more than this fraction of the garments failed (0 = any).
    """

    resolution: int = 256
    supersample: int = 4
    alpha: str = "coverage"
    boundary_spacing: float = 0.01
    boundary_tol_px: float = 2.0
    point_cloud_points: int = 2048
    point_cloud_inner_density: float = 0.25
    point_cloud_views: int = 10
    sketch_views: int = 4
    sketch_size: int = 256
    sketch_fov: float = 40.0
    shard_size: int = 32
    compress_level: int = 0
    image_dtype: str = "float32"
    previews: int = 4
    roundtrip_checks: int = 4
    seed: int = 0
    workers: int = 0
    max_failure_fraction: float = 0.25

    def __post_init__(self) -> None:
        def bad(key: str, msg: str) -> None:
            raise ConfigError(f"rasterize.{key}: {msg}, got {getattr(self, key)!r}")

        if not 0 <= self.max_failure_fraction <= 1:
            bad("max_failure_fraction", "must be in [0, 1]")
        if self.resolution * self.supersample > MAX_RASTER:
            raise ConfigError(f"rasterize: resolution * supersample must be <= {MAX_RASTER} (the raster buffer), "
                              f"got {self.resolution} * {self.supersample}")

        if not 8 <= self.resolution <= 4096:
            bad("resolution", "must be in [8, 4096]")
        if not 1 <= self.supersample <= 16:
            bad("supersample", "must be in [1, 16]")
        if self.alpha not in ("coverage", "binary"):
            bad("alpha", "must be 'coverage' or 'binary'")
        if not self.boundary_spacing > 0:
            bad("boundary_spacing", "must be > 0")
        if not self.boundary_tol_px > 0:
            bad("boundary_tol_px", "must be > 0")
        if self.point_cloud_points < 0:
            bad("point_cloud_points", "must be >= 0")
        if not 0 <= self.point_cloud_inner_density <= 1:
            bad("point_cloud_inner_density", "must be in [0, 1]")
        if self.point_cloud_views < 0:
            bad("point_cloud_views", "must be >= 0")
        if self.sketch_views < 0:
            bad("sketch_views", "must be >= 0")
        if not 16 <= self.sketch_size <= 4096:
            bad("sketch_size", "must be in [16, 4096]")
        if not 5 <= self.sketch_fov <= 120:
            bad("sketch_fov", "must be in [5, 120] degrees")
        if self.shard_size < 1:
            bad("shard_size", "must be >= 1")
        if not 0 <= self.compress_level <= 9:
            bad("compress_level", "must be in [0, 9]")
        if self.image_dtype not in ("float32", "float16"):
            bad("image_dtype", "must be 'float32' or 'float16'")
        if self.previews < 0 or self.roundtrip_checks < 0 or self.workers < 0:
            raise ConfigError("rasterize: previews, roundtrip_checks and workers must be >= 0")



#: The largest raster side (``resolution * supersample``): 8192^2 buffers take ~1 GB; the paper uses 1024.
MAX_RASTER = 8192


# ----------------------------------------------------------------------------------------------------------
# Splits
# ----------------------------------------------------------------------------------------------------------


def hash_split(gid: str) -> str:
    """Deterministic 80/10/10 split of an id: ``int(sha256(id)[:8], 16) / 2^32`` against 0.8 / 0.9."""
    u = int(hashlib.sha256(gid.encode("utf-8")).hexdigest()[:8], 16) / 2**32
    return "train" if u < 0.8 else "val" if u < 0.9 else "test"


def read_split(path: str | os.PathLike) -> dict[str, str]:
    """``split.json`` as ``{id: split}``; accepts ``{"train": [ids], ...}`` or ``{id: split}``."""
    from garmage.garment import id_problem
    from garmage.io.safe import load_json

    d = load_json(path)
    if not isinstance(d, dict):
        raise ValueError(f"{path}: split file must be a JSON object")
    out: dict[str, str] = {}
    for k, v in d.items():
        if isinstance(v, list):
            for gid in v:
                out[str(gid)] = str(k)
        elif isinstance(v, str):
            out[str(k)] = v
        else:
            raise ValueError(f"{path}: entry {k!r} must be a list of ids or a split name")
    bad = sorted({s for s in out.values() if id_problem(s) is not None})
    if bad:  # split names become shard file names
        raise ValueError(f"{path}: split name {bad[0][:60]!r} is not a safe file name")
    return out


def assign_splits(ids: list[str], split_file: Path | None) -> dict[str, str]:
    given = read_split(split_file) if split_file is not None and split_file.is_file() else {}
    return {gid: given.get(gid, hash_split(gid)) for gid in ids}


# ----------------------------------------------------------------------------------------------------------
# One garment
# ----------------------------------------------------------------------------------------------------------


def _seed(cfg: RasterizeConfig, gid: str) -> int:
    import zlib

    return (cfg.seed * 1_000_003 + zlib.crc32(gid.encode("utf-8"))) % (2**31)


def process_garment(g, cfg: RasterizeConfig, timings: dict[str, float] | None = None):
    """Rasterize one :class:`Garment` and build its modalities; returns a :class:`GarmageRecord`."""
    from garmage.garmage_image import Garmage
    from garmage.rasterize import rasterize_garment
    from garmage.modalities.boundary import boundary_points
    from garmage.modalities.pointcloud import sample_point_cloud
    from garmage.modalities.sketch import render_sketches
    from garmage.shards import GarmageRecord

    tm = timings if timings is not None else {}
    gm = rasterize_garment(g, resolution=cfg.resolution, supersample=cfg.supersample, alpha=cfg.alpha, timings=tm)
    t0 = time.perf_counter()
    bp = boundary_points(g, gm, cfg.boundary_spacing, tol_px=cfg.boundary_tol_px)
    t1 = time.perf_counter()
    pc = (sample_point_cloud(g, cfg.point_cloud_points, cfg.point_cloud_inner_density, cfg.point_cloud_views,
                             seed=_seed(cfg, g.id)) if cfg.point_cloud_points > 0 else None)
    t2 = time.perf_counter()
    sk = render_sketches(g, cfg.sketch_views, cfg.sketch_size, cfg.sketch_fov) if cfg.sketch_views > 0 else None
    t3 = time.perf_counter()
    for k, v in (("boundary", t1 - t0), ("point_cloud", t2 - t1), ("sketch", t3 - t2)):
        tm[k] = tm.get(k, 0.0) + v
    if cfg.image_dtype == "float16":
        gm = Garmage(**{**gm.__dict__, "images": gm.images.astype(np.float16)})
    return GarmageRecord(gm, bp, pc, sk)


def _checks(g, rec, full: bool) -> dict[str, Any]:
    """Cheap per-garment quality figures (area and stitch round trip); the Chamfer one when ``full``."""
    from garmage.garmage_image import TOUCHED, Garmage, panel_areas
    from garmage.metrics import roundtrip_errors
    from garmage.stitch_codec import decode_stitches, vertex_pixel_coords
    from garmage.modalities.boundary import partner_stats

    gm = rec.garmage
    if gm.images.dtype != np.float32:
        gm = Garmage(**{**gm.__dict__, "images": gm.images.astype(np.float32)})
    if full:
        out = roundtrip_errors(g, gm, n_samples=10000, max_points=100000)
    else:
        true = np.array([p.area_2d for p in g.panels])
        err = np.abs(panel_areas(gm) - true) / true * 100
        out = {"area_err_pct": float(err.mean()), "area_err_pct_max": float(err.max()), "stitch_px_err_max": 0.0}
        if len(g.stitches):
            dec = decode_stitches(gm.stitches, gm, threshold=TOUCHED)  # ground truth
            src = np.concatenate(vertex_pixel_coords(g, gm))[g.panel_offsets()[g.stitches[..., 0]] + g.stitches[..., 1]]
            out["stitch_px_err_max"] = float(np.abs(dec.q - src).max() * gm.resolution)
    out["finite"] = bool(np.isfinite(gm.images).all())
    if rec.boundary is not None:
        out.update({f"boundary_{k}": v for k, v in partner_stats(rec.boundary).items()})
    return out


def _preview(g, rec, path: Path) -> None:
    import cv2

    from garmage.decode import decode_points
    from garmage.garmage_image import TOUCHED, Garmage
    from garmage.modalities import preview as pv

    gm = rec.garmage
    if gm.images.dtype != np.float32:
        gm = Garmage(**{**gm.__dict__, "images": gm.images.astype(np.float32)})
    rows = [pv.garmage_tiles(gm.images, gm.labels, cols=8, tile=120, threshold=TOUCHED)]  # ground truth
    pts, lab = decode_points(gm, threshold=TOUCHED)
    step = max(1, len(pts) // 60000)
    rows.append(pv.project_points(pts[::step], pv.label_colors(lab[::step]), size=300, views=("front", "side", "top")))
    if rec.point_cloud is not None:
        rows.append(pv.project_points(rec.point_cloud.points, pv.label_colors(rec.point_cloud.panel), size=300,
                                      views=("front", "side", "top"), radius=2))
    if rec.boundary is not None:
        rows.append(pv.boundary_preview(rec.boundary.xyz, rec.boundary.sewing, rec.boundary.partner, size=300))
    if rec.sketches is not None:
        s = pv.sketch_strip(rec.sketches.images)
        if s.shape[0] != 300:
            s = cv2.resize(s, (int(s.shape[1] * 300 / s.shape[0]), 300), interpolation=cv2.INTER_AREA)
        rows.append(s)
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 6), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    img = np.concatenate(rows, 0)
    cv2.putText(img, f"{g.id}: {g.meta.caption[:90]}", (4, img.shape[0] - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                (0, 0, 0), 1, cv2.LINE_AA)
    pv.write_png(path, img)


def _one_line(e: BaseException) -> str:
    from garmage.io.obj import FormatError

    msg = one_line(e)
    return msg if isinstance(e, FormatError) else f"{type(e).__name__}: {msg}"


def _init_worker() -> None:
    """Pool initializer: one thread per worker process for OpenMP users (Open3D), before they load —
    the pool already gives one process per core, more threads would only oversubscribe."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _run_shard(job: dict[str, Any]) -> dict[str, Any]:
    """Worker: rasterize the garments of one shard and write it. Returns items, failures and timings."""
    from garmage.io import checked
    from garmage.io.obj import read_obj
    from garmage.io.safe import child_path
    from garmage.shards import ShardWriter

    cfg = RasterizeConfig(**job["cfg"])
    out = Path(job["out"])
    items, failures = [], []
    timings: dict[str, float] = {}
    writer = ShardWriter(out / job["file"], cfg.compress_level)
    try:
        for path in job["paths"]:
            try:
                g = checked(read_obj(path), path)
                if g.id != Path(path).stem:
                    raise ValueError(f"{path}: garment id {g.id!r} (its sidecar's \"id\") differs from the file "
                                     f"name; a canonical garment is raw/<id>.obj")
                t0 = time.perf_counter()
                rec = process_garment(g, cfg, timings)
                t1 = time.perf_counter()
                slot = writer.add(rec)
                t2 = time.perf_counter()
                timings["write"] = timings.get("write", 0.0) + (t2 - t1)
                figs = _checks(g, rec, g.id in job["check"])
                if g.id in job["preview"]:
                    _preview(g, rec, child_path(out / "previews", g.id, ".png"))
                items.append({
                    "id": g.id, "split": job["split"], "shard": job["file"], "slot": slot,
                    "panels": len(g.panels), "stitches": int(len(g.stitches)), "caption": g.meta.caption,
                    "boundary_points": len(rec.boundary) if rec.boundary is not None else 0,
                    "point_cloud_points": len(rec.point_cloud) if rec.point_cloud is not None else 0,
                    **figs,
                })
            except Exception as e:  # a bad input, unless our own code raised a bug type (then: re-raise)
                if is_own_bug(e):
                    raise
                failures.append((str(path), _one_line(e)))
        if writer.ids:
            info = writer.close()
        else:
            writer.abort()
            info = None
    except BaseException:
        writer.abort()
        raise
    return {"items": items, "failures": failures, "timings": timings, "shard": info}


# ----------------------------------------------------------------------------------------------------------
# The stage
# ----------------------------------------------------------------------------------------------------------


def _figures(items: list[dict[str, Any]], failures: list) -> dict[str, float]:
    """Deterministic figures (what goes into the manifest; timings go only into the report)."""
    fig: dict[str, float] = {"garments": float(len(items)), "failed": float(len(failures))}
    if items:
        def arr(k):
            return np.array([it[k] for it in items if k in it], np.float64)

        fig["panels_mean"] = float(arr("panels").mean())
        fig["area_err_pct_max"] = float(arr("area_err_pct_max").max())
        fig["area_err_pct_mean"] = float(arr("area_err_pct").mean())
        fig["stitch_px_err_max"] = float(arr("stitch_px_err_max").max())
        ch = arr("chamfer_mm")
        if len(ch):
            fig["chamfer_mm_mean"] = float(ch.mean())
            fig["chamfer_mm_max"] = float(ch.max())
        fig["boundary_points_mean"] = float(arr("boundary_points").mean())
        sf = arr("boundary_sewing_fraction")
        if len(sf):
            fig["sewing_fraction_mean"] = float(sf.mean())
        fig["all_finite"] = float(all(it.get("finite", True) for it in items))
    return fig


def rasterize(cfg: RasterizeConfig, garments_dir: str | os.PathLike, out_dir: str | os.PathLike) -> StageReport:
    """Rasterize every ``garments_dir/raw/*.obj`` into a sharded dataset at ``out_dir``.

    Returns a :class:`StageReport` (figures: counts, quality, time split; ``failures``: ``(file, error)``).
    Raises :class:`FileNotFoundError` when ``garments_dir/raw`` holds no garment.
    """
    from garmage.shards import chunk, write_index

    t0 = time.perf_counter()
    src = Path(garments_dir)
    files = sorted((src / "raw").glob("*.obj"))
    if not files:
        raise FileNotFoundError(f"{src / 'raw'}: no garment .obj files")
    by_id = {f.stem: f for f in files}
    splits = assign_splits(sorted(by_id), src / "split.json")
    order = sorted(by_id)
    preview = set(order[: cfg.previews])
    check = set(order[: cfg.roundtrip_checks])
    jobs = []
    with staged_output(out_dir, "rasterize") as tmp:
        for split in sorted(set(splits.values()), key=lambda s: (s not in ("train", "val", "test"), s)):
            ids = [g for g in order if splits[g] == split]
            for k, part in enumerate(chunk(ids, cfg.shard_size)):
                jobs.append({"cfg": to_dict(cfg), "out": str(tmp), "file": f"shards/{split}-{k:05d}.npz",
                             "split": split, "paths": [str(by_id[g]) for g in part],
                             "preview": sorted(preview & set(part)), "check": sorted(check & set(part))})
        workers = cfg.workers or (os.cpu_count() or 1)
        workers = max(1, min(workers, len(jobs)))
        if workers > 1:
            # spawn, not fork: no inherited Open3D/TBB thread state from the parent (a script calling this
            # needs the usual `if __name__ == "__main__":` guard)
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
                results = list(pool.map(_run_shard, jobs))
        else:
            results = [_run_shard(j) for j in jobs]
        items: list[dict[str, Any]] = []
        failures: list[tuple[str, str]] = []
        timings: dict[str, float] = {}
        shards = []
        for job, r in zip(jobs, results):
            items += r["items"]
            failures += r["failures"]
            for k, v in r["timings"].items():
                timings[k] = timings.get(k, 0.0) + v
            if r["shard"] is not None:
                shards.append({"file": job["file"], "split": job["split"], "ids": r["shard"]["ids"],
                               "bytes": r["shard"]["bytes"]})
        check_failure_fraction("rasterize", len(files), failures, cfg.max_failure_fraction)
        done = {it["id"] for it in items}
        from garmage.io.atomic import atomic_write_json

        split_out = {s: [g for g in order if splits[g] == s and g in done] for s in ("train", "val", "test")}
        for s in sorted(set(splits.values()) - set(split_out)):
            split_out[s] = [g for g in order if splits[g] == s and g in done]
        atomic_write_json(tmp / "split.json", split_out)
        write_index(tmp, shards, resolution=cfg.resolution, supersample=cfg.supersample, alpha=cfg.alpha,
                    image_dtype=cfg.image_dtype, boundary_spacing=cfg.boundary_spacing)
        figures = _figures(items, failures)
        write_manifest(tmp, "rasterize", {"input": str(src), **to_dict(cfg)}, figures, items, failures)
    dt = time.perf_counter() - t0
    previews = sorted(Path(out_dir).glob("previews/*.png"))
    figures = {**figures, **{f"{k}_seconds": float(v) for k, v in sorted(timings.items())}}
    figures.update({"seconds": dt, "garments_per_second": len(items) / dt if dt > 0 else 0.0,
                    "workers": float(workers)})
    return StageReport("rasterize", Path(out_dir), figures, failures,
                       {"items": items, "shards": shards, "artifacts": [str(p) for p in previews]})
