"""All of ``params.yaml``: one section per stage of the registry, plus tracking and schedule.

``Params`` is assembled from :data:`stages.registry.STAGES` (a field per stage, typed by the stage's params
dataclass), so adding a stage adds its section here without editing this file. Unknown sections or keys
and wrong types are errors naming the file, the section and the key (:mod:`garmage.config`).

A profile (``profiles/*.yaml``) lists only what it changes: ``extends: ../params.yaml`` (relative to the
profile) names the file it overlays, merged key by key (nested mappings merged, anything else replaced).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from garmage.config import ConfigError, section_from_dict, to_dict  # noqa: F401  (to_dict: re-exported)
from stages import registry


@dataclass(frozen=True)
class TrackingConfig:
    """MLflow tracking. ``uri`` empty = ``$MLFLOW_TRACKING_URI`` or SQLite under the state folder."""

    experiment: str = "garmagenet"
    uri: str = ""


@dataclass(frozen=True)
class ScheduleConfig:
    """The served end-to-end deployment: its name and cron schedule (UTC)."""

    name: str = "nightly"
    cron: str = "0 3 * * *"
    timezone: str = "UTC"


def _make_params() -> type:
    fields = []
    for s in registry.STAGES:
        cls = s.config_class()
        fields.append((s.name, cls, field(default_factory=cls)))
    fields += [("tracking", TrackingConfig, field(default_factory=TrackingConfig)),
               ("schedule", ScheduleConfig, field(default_factory=ScheduleConfig))]
    P = dataclasses.make_dataclass("Params", fields, frozen=True)
    P.__module__ = __name__
    P.__doc__ = "All of ``params.yaml``: one field per stage section, plus ``tracking`` and ``schedule``."
    return P


Params = _make_params()


def params_from_dict(data: Mapping[str, Any] | None, source: str = "params") -> Any:
    return section_from_dict(Params, data, source)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def _read_yaml(path: Path, depth: int = 0) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: params file not found")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read ({e})") from None
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    base = data.pop("extends", None)
    if base is None:
        return dict(data)
    if not isinstance(base, str) or depth > 4:
        raise ConfigError(f"{path}: extends: must name one params file (at most 4 levels deep)")
    return _merge(_read_yaml((path.parent / base).resolve(), depth + 1), data)


def load_params(path: str | Path = "params.yaml") -> Any:
    """Load and validate ``params.yaml`` (or a profile that ``extends`` it)."""
    path = Path(path)
    return params_from_dict(_read_yaml(path), str(path))


def merged_yaml(path: str | Path) -> str:
    """A profile merged with what it extends, as YAML (``garmage params PROFILE > params.yaml``)."""
    data = _read_yaml(Path(path))
    params_from_dict(data, str(path))            # validated before it is written anywhere
    return yaml.safe_dump(data, sort_keys=False)
