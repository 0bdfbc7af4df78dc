"""The JSON sidecar beside a canonical garment OBJ: what the GarmageSet OBJ itself cannot hold.

``<id>.json``::

    {"format": "garmage-sidecar", "version": 1, "id": "...",
     "category": "dresses", "attributes": {...}, "caption": "dress, a-line, ...", "source": "...",
     "panels": [{"id": "front", "label": "body_front", "warp": [0.0, 1.0]}, ...]}

Panels are matched to the OBJ's groups by id; a sidecar naming a panel the OBJ lacks (or the reverse) is
an error.
"""

from __future__ import annotations

import json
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
    from garmage.io.obj import FormatError

    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise FormatError(f"{path}: not a readable JSON sidecar ({e})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise FormatError(f"{path}: not a garmage sidecar (missing \"format\": \"{FORMAT}\")")
    return d


def apply(g: Garment, d: dict[str, Any], path: str) -> Garment:
    """Return ``g`` with labels, warp directions and metadata from sidecar dict ``d``."""
    from garmage.io.obj import FormatError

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
