"""Typed, frozen configuration for every stage, loaded from ``params.yaml``.

Each stage has one section in ``params.yaml`` and one frozen dataclass here whose fields are the stage's
arguments. Loading checks every key and type: an unknown key or a wrong type is an error naming the file,
the section and the key, never silently ignored. ``dvc.yaml`` pins the exact keys each stage depends on.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

SOURCES = ("synthetic", "garmageset", "garmentcode", "glb")


class ConfigError(ValueError):
    """A bad params file or section; one-line message naming the file, section and key."""


@dataclass(frozen=True)
class IngestConfig:
    """Read a garment source into canonical garments (``data/garments/``).

    source : one of ``synthetic`` (the procedural corpus, the embedded default), ``garmageset`` (a ``raw/*.obj`` + ``captions.csv`` folder), ``garmentcode`` (a folder or
        file of GarmentCode JSON specifications), ``glb`` (GarmageSet GLB files).
    input : path of the source folder or file, relative to the repository root.
    edge_spacing : metres between points when discretising GarmentCode edges.
    min_angle : minimum triangle angle (degrees) for constrained Delaunay meshing of GarmentCode panels.
    max_panels : garments with more panels are rejected (the paper pads to 32).
    workers : processes used to read files in parallel (0 = one per core).
    n : garments of the procedural corpus (``source: synthetic``).
    seed : seed of the procedural corpus and of the stratified train/val/test split.
    particle_distance : mesh resolution of the procedural corpus in metres (0 = its CPU default).
    """

    source: str = "synthetic"
    input: str = "garmage/data/garmentcode"
    edge_spacing: float = 0.01
    min_angle: float = 25.0
    max_panels: int = 32
    workers: int = 0
    n: int = 200
    seed: int = 0
    particle_distance: float = 0.0

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ConfigError(f"ingest.n: must be >= 1, got {self.n}")
        if self.particle_distance < 0:
            raise ConfigError(f"ingest.particle_distance: must be >= 0, got {self.particle_distance}")
        if self.source not in SOURCES:
            raise ConfigError(f"ingest.source: {self.source!r} is not one of {', '.join(SOURCES)}")
        if not self.edge_spacing > 0:
            raise ConfigError(f"ingest.edge_spacing: must be > 0, got {self.edge_spacing}")
        if not 0 < self.min_angle < 34:
            raise ConfigError(f"ingest.min_angle: must be in (0, 34) degrees, got {self.min_angle}")
        if not 1 <= self.max_panels <= 256:
            raise ConfigError(f"ingest.max_panels: must be in [1, 256], got {self.max_panels}")
        if self.workers < 0:
            raise ConfigError(f"ingest.workers: must be >= 0, got {self.workers}")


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

    def __post_init__(self) -> None:
        def bad(key: str, msg: str) -> None:
            raise ConfigError(f"rasterize.{key}: {msg}, got {getattr(self, key)!r}")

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


@dataclass(frozen=True)
class VAEStageConfig:
    """Train the masked UNet VAE (``checkpoints/vae/``) through the shared loop.

    size : ``cpu`` (fast CPU blocks, the default) or ``paper`` (the authors' AutoencoderKL layout) or ``tiny``.
    steps, batch_size, lr, weight_decay, grad_clip, warmup_steps, precision : the training loop's
        (paper: AdamW 5e-4, batch 256, 200 epochs; release: wd 1e-5, clip 5).
    mask_prob : probability of zeroing a panel's geometry channels (paper 0.25).
    mirror_prob : probability of training on a panel's sagittal mirror image (augmentation; paper: none).
    kl_weight : weight of the KL term (paper 1e-6).
    epochs : if > 0, train this many passes over the training panels instead of ``steps`` (paper: 200).
    max_seconds : wall-clock cap of the training loop (the CPU budget); 0 = none.
    time_schedule : the LR cosine runs on whichever of ``steps`` / ``max_seconds`` binds first, so a slow
        machine still ends the schedule at LR 0 inside the budget (see ``models.train.TrainConfig``).
    val_panels : held-out panels evaluated at the end.
    threads : torch threads (0 = one per core).
    device : ``cpu``, ``cuda`` (``cuda:N``) or ``auto`` (cuda when torch sees a GPU).
    """

    size: str = "cpu"
    steps: int = 1500
    epochs: int = 0
    batch_size: int = 32
    lr: float = 5e-4
    weight_decay: float = 1e-5
    grad_clip: float = 5.0
    warmup_steps: int = 100
    precision: str = "bf16"
    mask_prob: float = 0.25
    mirror_prob: float = 0.0
    kl_weight: float = 1e-6
    seed: int = 0
    max_seconds: float = 300.0
    time_schedule: bool = False
    val_panels: int = 512
    threads: int = 0
    progress: bool = False
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.size not in ("cpu", "paper", "tiny"):
            raise ConfigError(f"train_vae.size: must be cpu, paper or tiny, got {self.size!r}")
        if self.precision not in ("fp32", "bf16"):
            raise ConfigError(f"train_vae.precision: must be fp32 or bf16, got {self.precision!r}")
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigError("train_vae: steps and batch_size must be >= 1")
        if not 0 <= self.mask_prob <= 1:
            raise ConfigError(f"train_vae.mask_prob: must be in [0, 1], got {self.mask_prob}")
        if not 0 <= self.mirror_prob <= 1:
            raise ConfigError(f"train_vae.mirror_prob: must be in [0, 1], got {self.mirror_prob}")
        if self.epochs < 0:
            raise ConfigError(f"train_vae.epochs: must be >= 0, got {self.epochs}")
        check_device(self.device, "train_vae")


@dataclass(frozen=True)
class EncodeConfig:
    """Encode garments into padded 72-d tokens (``data/tokens/``): D (2) + B (6) + Z (64)."""

    max_panels: int = 32
    threads: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        check_device(self.device, "encode")


def check_device(device: str, section: str) -> None:
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto``; anything else is a ConfigError naming the section."""
    import re

    if not re.fullmatch(r"cpu|auto|cuda(:\d+)?", device):
        raise ConfigError(f"{section}.device: must be cpu, cuda, cuda:N or auto, got {device!r}")


def resolve_device(device: str) -> str:
    """The torch device of a config's ``device``: ``auto`` = ``cuda`` when a GPU is visible, else ``cpu``;
    asking for ``cuda`` where torch sees none is a one-line error."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r}: torch sees no CUDA GPU on this machine (use cpu or auto)")
    return device


@dataclass(frozen=True)
class TrackingConfig:
    """MLflow tracking. ``uri`` empty = ``$MLFLOW_TRACKING_URI`` or SQLite under ``.state/mlflow``."""

    experiment: str = "garmagenet"
    uri: str = ""


@dataclass(frozen=True)
class ScheduleConfig:
    """The served end-to-end deployment: its name and cron schedule (UTC)."""

    name: str = "nightly"
    cron: str = "0 3 * * *"
    timezone: str = "UTC"


@dataclass(frozen=True)
class Params:
    """All of ``params.yaml``: one field per section."""

    ingest: IngestConfig = field(default_factory=IngestConfig)
    rasterize: RasterizeConfig = field(default_factory=RasterizeConfig)
    train_vae: VAEStageConfig = field(default_factory=VAEStageConfig)
    encode: EncodeConfig = field(default_factory=EncodeConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)


def _check_type(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        item = args[0] if args else Any
        return tuple(_check_type(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None) and value is None:
                return None
            try:
                return _check_type(value, arg, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: {value!r} does not match {tp}")
    return value


def _join(where: str, key: str) -> str:
    return f"{where}: {key}" if ": " not in where else f"{where}.{key}"


def section_from_dict(cls: type, data: Mapping[str, Any] | None, where: str) -> Any:
    """Build dataclass ``cls`` from ``data``, rejecting unknown keys and wrong types.

    ``where`` names the place for messages: ``"params.yaml"`` or ``"params.yaml: ingest"``.
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for k, v in data.items():
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            kwargs[k] = section_from_dict(tp, v, _join(where, k))
        else:
            kwargs[k] = _check_type(v, tp, _join(where, k))
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{where.split(': ')[0]}: {e}") from None


def params_from_dict(data: Mapping[str, Any] | None, source: str = "params") -> Params:
    return section_from_dict(Params, data, source)


def load_params(path: str | Path = "params.yaml") -> Params:
    """Load and validate ``params.yaml``; a missing file gives the defaults."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: params file not found")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    return params_from_dict(data, str(path))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (tuples as lists), e.g. for MLflow params or hashing."""

    def conv(v: Any) -> Any:
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return {k: conv(v) for k, v in dataclasses.asdict(cfg).items()}
