"""Garmage (+ point stitches) -> the garment files a user gets: mesh, pattern, stitches, Garmage, preview.

:func:`export_garmage` runs the post-processing (:func:`garmage.postprocess.reconstruct`: contours, B-spline
edges, curve-to-curve seams, constrained Delaunay, bilinear 3D lift) and writes, in one folder, the formats
asked for (:data:`FORMATS`)::

    obj   garment.obj + garment.json   GarmageSet OBJ (mm; ``g`` per panel; ``v``/``vt``/``vn`` one index;
                                       ``vt`` = the 2D pattern; ``l i j`` point stitches) + sidecar (labels,
                                       warp, caption) — :func:`garmage.io.obj.write_obj`
    glb   garment.glb                  one mesh per panel, TEXCOORD_0 = the pattern in mm, stitches in the
                                       scene extras — :func:`garmage.io.glb_writer.write_glb`
    json  pattern.json                 GarmentCode-style specification (panels, curved edges, rigid placement,
                                       edge stitches); ``garmage ingest --source garmentcode`` reads it back
    usd   garment.usda                 USD stage (points, ``primvars:st`` pattern, ``garmage:stitches``)
    npz   garmage.npz                  the Garmage itself with the stitches used (+ ``stitch_prob``)
    png   preview.png                  3D mesh on the avatar from the front and the back + the flat pattern
                                       with every seam coloured by its stitch run (both sides)

Pure computation and file writes; no Prefect, MLflow or DVC. The same inputs give the same bytes.
"""

from __future__ import annotations

import dataclasses
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from garmage.garmage_image import INSIDE, TOUCHED, Garmage
from garmage.io.atomic import atomic_path

#: Export formats, in writing order.
FORMATS = ("obj", "glb", "json", "usd", "npz", "png")
#: The files each format writes (names inside the garment folder).
FILE_NAMES = {"obj": ("garment.obj", "garment.json"), "glb": ("garment.glb",), "json": ("pattern.json",),
              "usd": ("garment.usda",), "npz": ("garmage.npz",), "png": ("preview.png",)}
#: What ``garmage generate`` writes per garment.
DEFAULT_FORMATS = ("obj", "glb", "json", "npz", "png")

__all__ = ["FORMATS", "FILE_NAMES", "DEFAULT_FORMATS", "ExportConfig", "ExportResult", "alpha_kind",
           "layout_pattern", "reconstruct_garmage", "export_garmage", "save_npz", "parse_formats", "summary"]


@dataclass(frozen=True)
class ExportConfig:
    """How a Garmage becomes a garment.

    particle_distance : boundary spacing and target triangle edge (m; paper 6 mm, CPU default 10 mm).
    min_angle : constrained-Delaunay quality bound (degrees).
    alpha : ``auto`` (coverage when >= 1 % of the pixels have alpha exactly 0, as the rasterizer writes;
        soft otherwise, as a decoder writes), ``coverage`` or ``soft``: which pixels hold geometry for the
        3D lift (``TOUCHED`` vs ``INSIDE``, :mod:`garmage.garmage_image`).
    corner_angle : corner threshold of the vectorisation (degrees).
    preview_height : pixel height of ``preview.png`` (:func:`garmage.render.raster.garment_preview`).
    """

    particle_distance: float = 0.01
    min_angle: float = 25.0
    alpha: str = "auto"
    corner_angle: float = 30.0
    preview_height: int = 360

    def __post_init__(self) -> None:
        if not 0.001 <= self.particle_distance <= 0.1:
            raise ValueError(f"particle_distance must be in [0.001, 0.1] m, got {self.particle_distance}")
        if not 0 <= self.min_angle <= 34:
            raise ValueError(f"min_angle must be in [0, 34] degrees, got {self.min_angle}")
        if self.alpha not in ("auto", "coverage", "soft"):
            raise ValueError(f"alpha must be auto, coverage or soft, got {self.alpha!r}")


@dataclass(frozen=True, eq=False)
class ExportResult:
    """files : relative names written (in :data:`FORMATS` order); reconstruction : the
    :class:`~garmage.postprocess.Reconstruction`; timings : wall seconds (``postprocess``, one key per
    format) and this process's CPU seconds (``<key>_cpu``)."""

    files: list[str]
    reconstruction: Any
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def garment(self):
        return self.reconstruction.garment


def parse_formats(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"obj,glb"`` or ``["obj", "glb"]`` -> ``("obj", "glb")`` in :data:`FORMATS` order; ValueError naming
    an unknown one."""
    items = [t.strip().lower() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    bad = [t for t in items if t not in FORMATS]
    if not items:
        raise ValueError(f"no export format given (choose from {', '.join(FORMATS)})")
    if bad:
        raise ValueError(f"unknown export format {bad[0]!r} (choose from {', '.join(FORMATS)})")
    return tuple(f for f in FORMATS if f in items)


def alpha_kind(g: Garmage) -> str:
    """``"coverage"`` for a rasterized Garmage (alpha exactly 0 outside its panels), ``"soft"`` for a decoded
    one (alpha nowhere exactly 0): >= 1 % exact zeros decides."""
    a = np.asarray(g.images[..., 3])
    return "coverage" if a.size and float((a == 0).mean()) >= 0.01 else "soft"


def layout_pattern(dims: np.ndarray, bbox: np.ndarray, gap: float = 0.05) -> np.ndarray:
    """A flat sewing-pattern layout for panels that have none (a generated Garmage): panels facing front
    (3D centre z at or above the median) in the first row, the others in the second, each row left to right
    by 3D centre x (as seen from the front), ``gap`` metres apart.

    dims : (N, 2) float — (h, w) m; bbox : (N, 6) float. Returns ``uv_center (N, 2) float64``: the 2D centre
    of each (warp-up) panel in the pattern plane.
    """
    dims, bbox = np.asarray(dims, np.float64).reshape(-1, 2), np.asarray(bbox, np.float64).reshape(-1, 6)
    n = len(dims)
    out = np.zeros((n, 2))
    if n == 0:
        return out
    front = bbox[:, 2] >= np.median(bbox[:, 2])
    y = 0.0
    for row in (np.flatnonzero(front), np.flatnonzero(~front)):
        if not len(row):
            continue
        row = row[np.argsort(bbox[row, 0], kind="stable")]
        h = dims[row, 0].max()
        x = 0.0
        for i in row:
            out[i] = (x + dims[i, 1] / 2.0, y - h / 2.0)
            x += dims[i, 1] + gap
        y -= h + gap
    return out


def reconstruct_garmage(g: Garmage, stitches: np.ndarray | None, cfg: ExportConfig):
    """:func:`garmage.postprocess.reconstruct` with the settings of ``cfg`` (the lift's valid pixels from
    :func:`alpha_kind` when ``cfg.alpha`` is ``auto``)."""
    from garmage.postprocess import reconstruct

    kind = alpha_kind(g) if cfg.alpha == "auto" else cfg.alpha
    return reconstruct(g, stitches, particle_distance=cfg.particle_distance, min_angle=cfg.min_angle,
                       corner_angle=cfg.corner_angle, valid_alpha=TOUCHED if kind == "coverage" else INSIDE)


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = True) -> Path:
    """An ``.npz`` (``np.load``-readable, no pickle) whose bytes depend on the arrays only: members in name
    order with a fixed timestamp (``np.savez`` stamps the current time, so the same arrays would differ)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
            for k in sorted(arrays):
                info = zipfile.ZipInfo(k + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asanyarray(arrays[k]), allow_pickle=False)
    return path


def export_garmage(g: Garmage, out_dir: str | os.PathLike, *, stitches: np.ndarray | None = None,
                   stitch_prob: np.ndarray | None = None, formats: Sequence[str] = DEFAULT_FORMATS,
                   cfg: ExportConfig = ExportConfig(), npz_extra: dict[str, np.ndarray] | None = None,
                   body=None, title: str = "") -> ExportResult:
    """Reconstruct ``g`` with ``stitches`` ((M, 2, 2) panel–pixel domain; default ``g.stitches``) and write
    ``formats`` into ``out_dir`` (file names: :data:`FILE_NAMES`).

    stitch_prob : (M,) float, optional — stored beside the stitches in ``garmage.npz``.
    npz_extra : more arrays for ``garmage.npz`` (e.g. ``meta`` replacing the Garmage's own).
    body : the avatar of the preview (default :func:`garmage.synthetic.body.get_body`).
    Raises ValueError (and its subclasses: GarmentError, MeshError) when the Garmage cannot become a garment;
    nothing of the mesh formats is written then (``garmage.npz`` only when ``npz`` comes first: it does not).
    """
    formats = parse_formats(formats)
    out = Path(out_dir)
    st = np.asarray(g.stitches if stitches is None else stitches, np.float32).reshape(-1, 2, 2)
    t: dict[str, float] = {}
    a, c = time.perf_counter(), time.process_time()
    rec = reconstruct_garmage(g, st, cfg)
    t["postprocess"], t["postprocess_cpu"] = time.perf_counter() - a, time.process_time() - c
    h = rec.garment
    out.mkdir(parents=True, exist_ok=True)
    files: list[str] = []
    for fmt in formats:
        a, c = time.perf_counter(), time.process_time()
        if fmt == "obj":
            from garmage.io.obj import write_obj

            write_obj(h, out / "garment.obj")
        elif fmt == "glb":
            from garmage.io.glb_writer import write_glb

            write_glb(h, out / "garment.glb")
        elif fmt == "json":
            from garmage.io.garmentcode_writer import write_garmentcode

            write_garmentcode(h, out / "pattern.json", rec)
        elif fmt == "usd":
            from garmage.io.usd import write_usd

            write_usd(h, out / "garment.usda")
        elif fmt == "npz":
            arrays = {**dataclasses.replace(g, stitches=st).arrays(), **(npz_extra or {})}
            if stitch_prob is not None:
                arrays["stitch_prob"] = np.asarray(stitch_prob, np.float32).reshape(-1)
            save_npz(out / "garmage.npz", arrays)
        elif fmt == "png":
            from garmage.modalities.preview import write_png
            from garmage.render.raster import garment_preview

            if body is None:
                from garmage.synthetic.body import get_body

                body = get_body()
            write_png(out / "preview.png", garment_preview(h, body, title or h.meta.caption,
                                                           height=cfg.preview_height))
        t[fmt], t[f"{fmt}_cpu"] = time.perf_counter() - a, time.process_time() - c
        files += list(FILE_NAMES[fmt])
    return ExportResult(files, rec, t)


def summary(res: ExportResult) -> dict[str, Any]:
    """JSON-able figures of one export: panels, vertices, faces, stitches, seams, skipped panels, timings."""
    h = res.garment
    return {"panels": len(h.panels), "vertices": int(h.n_vertices), "faces": int(h.n_faces),
            "stitches": int(len(h.stitches)), "seams": len(res.reconstruction.seams),
            "skipped": [[int(i), str(m)] for i, m in res.reconstruction.skipped],
            "seconds": {k: round(float(v), 4) for k, v in res.timings.items()}}
