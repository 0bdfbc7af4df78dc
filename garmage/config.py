"""Typed, frozen configuration: the machinery that turns a YAML mapping into frozen dataclasses.

Each stage declares its own params dataclass beside its stage function (``stages/<name>.py``); the
``Params`` of the whole ``params.yaml`` is assembled from the stage registry (:mod:`stages.params`).
Loading checks every key and type: an unknown key or a wrong type is an error naming the file, the section
and the key, never silently ignored. Nested dataclasses (a training stage's ``train:`` block is the
training loop's own :class:`models.train.TrainConfig`) are checked the same way.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Mapping

import yaml


class ConfigError(ValueError):
    """A bad params file or section; one-line message naming the file, section and key."""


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
    except (ValueError, TypeError) as e:   # a nested config's own check (e.g. TrainConfig's ValueError)
        msg = str(e).strip().splitlines()
        raise ConfigError(f"{where}: {msg[0] if msg else type(e).__name__}") from None



def to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (tuples as lists), e.g. for MLflow params or hashing."""

    def conv(v: Any) -> Any:
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return {k: conv(v) for k, v in dataclasses.asdict(cfg).items()}
