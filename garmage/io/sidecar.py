"""The JSON sidecar beside a canonical garment OBJ: what the GarmageSet OBJ itself cannot hold.

``<id>.json``::

    {"format": "garmage-sidecar", "version": 1, "id": "...",
     "category": "dresses", "attributes": {...}, "caption": "dress, a-line, ...", "source": "...",
     "panels": [{"id": "front", "label": "body_front", "warp": [0.0, 1.0]}, ...]}

Panels are matched to the OBJ's groups by id; a sidecar naming a panel the OBJ lacks (or the reverse) is
an error.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from garmage.garment import Garment, GarmentError, GarmentMeta, Panel
from garmage.io.atomic import atomic_write_json

FORMAT = "garmage-sidecar"
VERSION = 1


class SidecarError(ValueError):
    pass


def to_dict(g: Garment) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "id": g.id,
        "category": g.meta.category,
        "attributes": dict(g.meta.attributes),
        "caption": g.meta.caption,
        "source": g.meta.source,
        "panels": [{"id": p.id, "label": p.label, "warp": [float(x) for x in p.warp]} for p in g.panels],
    }


def write(g: Garment, path: str | os.PathLike) -> None:
    atomic_write_json(path, to_dict(g))


def read(path: str | os.PathLike) -> dict[str, Any]:
    """Read and schema-check a sidecar (see :func:`check`); FormatError with one line otherwise."""
    from garmage.io.obj import FormatError
    from garmage.io.safe import load_json

    d = load_json(path)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise FormatError(f"{path}: not a garmage sidecar (missing \"format\": \"{FORMAT}\")")
    check(d, str(path))
    return d


def _type(x: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "a number",
            float: "a number", type(None): "null"}.get(type(x), type(x).__name__)


def check(d: dict[str, Any], path: str) -> None:
    """The sidecar schema: FormatError naming the file and the first key of the wrong type.

    ``id``, ``category``, ``caption``, ``source``: strings; ``attributes``: an object; ``version``: 1;
    ``panels``: a list of objects, each with a string ``id``, optionally a string ``label`` and a ``warp``
    of two finite numbers."""
    import math

    from garmage.io.obj import FormatError

    def bad(key: str, want: str, got: Any) -> None:
        raise FormatError(f"{path}: sidecar {key} must be {want}, got {_type(got)}")

    if "version" in d and d["version"] != VERSION:
        raise FormatError(f"{path}: sidecar version {d['version']!r} is not supported (expected {VERSION})")
    for key in ("id", "category", "caption", "source"):
        if key in d and not isinstance(d[key], str):
            bad(f'"{key}"', "a string", d[key])
    if "attributes" in d and not isinstance(d["attributes"], dict):
        bad('"attributes"', "an object", d["attributes"])
    panels = d.get("panels", [])
    if not isinstance(panels, list):
        bad('"panels"', "a list", panels)
    seen: set[str] = set()
    for k, e in enumerate(panels):
        where = f'"panels"[{k}]'
        if not isinstance(e, dict):
            bad(where, "an object", e)
        if "id" not in e:
            raise FormatError(f'{path}: sidecar {where} has no "id"')
        if not isinstance(e["id"], str):
            bad(f'{where}."id"', "a string", e["id"])
        if e["id"] in seen:
            raise FormatError(f'{path}: sidecar {where} repeats panel id {e["id"]!r}')
        seen.add(e["id"])
        if "label" in e and not isinstance(e["label"], str):
            bad(f'{where}."label"', "a string", e["label"])
        if "warp" in e:
            w = e["warp"]
            if not (isinstance(w, list) and len(w) == 2
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                            for x in w)):
                raise FormatError(f'{path}: sidecar {where}."warp" must be a list of two finite numbers')


def apply(g: Garment, d: dict[str, Any], path: str) -> Garment:
    """Return ``g`` with labels, warp directions and metadata from sidecar dict ``d`` (schema-checked)."""
    from garmage.io.obj import FormatError

    check(d, path)
    by_id = {p["id"]: p for p in d.get("panels", [])}
    missing = [p.id for p in g.panels if p.id not in by_id]
    extra = sorted(set(by_id) - {p.id for p in g.panels})
    if missing or extra:
        raise FormatError(f"{path}: sidecar panels do not match the OBJ groups "
                          f"(missing {missing[:3]}, extra {extra[:3]})")
    panels = []
    for p in g.panels:
        e = by_id[p.id]
        panels.append(Panel(p.id, e.get("label", "unknown"), p.uv, p.xyz, p.faces, e.get("warp", [0.0, 1.0])))
    meta = GarmentMeta(
        category=d.get("category", "unknown"),
        attributes=d.get("attributes", {}) or {},
        caption=d.get("caption", "") or "",
        source=d.get("source", "") or "",
    )
    try:
        return Garment(d.get("id", g.id), tuple(panels), g.stitches, meta, g.max_panels)
    except GarmentError as e:
        raise FormatError(f"{path}: {e}") from None
