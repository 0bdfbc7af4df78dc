"""Readers and writers for every garment format the pipeline accepts.

* :mod:`garmage.io.obj` — GarmageSet OBJ (millimetres, ``g`` per panel, shared ``v/vt/vn`` index, ``l``
  stitches) and the canonical garment files (OBJ + JSON sidecar).
* :mod:`garmage.io.garmageset` — GarmageSet folders (``raw/<uuid>.obj`` + ``captions.csv``).
* :mod:`garmage.io.glb` — GLB garments as the GarmageSet project page ships them.
* :mod:`garmage.io.garmentcode` — GarmentCode JSON sewing-pattern specifications.

* :mod:`garmage.io.safe` — what every reader goes through: regular files only (FIFOs and devices refused
  without blocking), a size limit, one-line JSON errors (deep nesting included), safe garment ids,
  glTF buffer URIs confined to the file's folder, coordinates within a physical range.

:func:`iter_source` walks a source and yields ``(path, garment or error)`` so a batch can go on past a bad
file; :func:`load_garment` reads one file of any supported format, chosen by content and extension.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

from garmage.garment import Garment
from garmage.io.obj import FormatError

__all__ = ["FormatError", "checked", "detect_format", "load_garment", "iter_source", "source_files"]


def detect_format(path: str | os.PathLike) -> str:
    """``obj``, ``glb``, ``garmentcode`` or ``sidecar`` for a garment file; raises FormatError otherwise.

    Only regular files within the size limit are opened (:mod:`garmage.io.safe`): a FIFO, a device or a
    folder is refused without blocking."""
    from garmage.io.safe import check_regular, load_json, read_bytes

    path = Path(path)
    check_regular(path)
    ext = path.suffix.lower()
    if ext == ".obj":
        return "obj"
    if ext in (".glb", ".gltf"):
        return "glb"
    if ext == ".json":
        d = load_json(path)
        if isinstance(d, dict) and d.get("format") == "garmage-sidecar":
            return "sidecar"
        return "garmentcode"
    if read_bytes(path)[:4] == b"glTF":
        return "glb"
    raise FormatError(f"{path}: unknown garment format (expected .obj, .glb/.gltf or GarmentCode .json)")


def checked(g: Garment, path: str | os.PathLike) -> Garment:
    """``g`` after the checks every reader shares: coordinates within the physical range of
    :func:`garmage.io.safe.limits` (the id is a safe file name by construction of :class:`Garment`)."""
    from garmage.io.safe import check_coordinates

    return check_coordinates(g, str(path))


def load_garment(path: str | os.PathLike, *, edge_spacing: float = 0.01, min_angle: float = 25.0,
                 max_panels: int = 32) -> Garment:
    """Read one garment file of any supported format."""
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "obj":
        from garmage.io.obj import read_obj

        return checked(read_obj(path, max_panels=max_panels), path)
    if fmt == "sidecar":
        obj = path.with_suffix(".obj")
        if not obj.exists():
            raise FormatError(f"{path}: sidecar without its OBJ {obj.name}")
        from garmage.io.obj import read_obj

        return checked(read_obj(obj, max_panels=max_panels), obj)
    if fmt == "glb":
        from garmage.io.glb import read_glb

        return checked(read_glb(path, max_panels=max_panels), path)
    from garmage.io.garmentcode import read_garmentcode

    return checked(read_garmentcode(path, spacing=edge_spacing, min_angle=min_angle, max_panels=max_panels), path)


_PATTERNS = {"garmageset": ("*.obj",), "glb": ("*.glb", "*.gltf"), "garmentcode": ("*.json",)}


def source_files(source: str, root: str | os.PathLike) -> list[Path]:
    """The garment files a source folder (or single file) holds, sorted."""
    root = Path(root)
    if source not in _PATTERNS:
        raise ValueError(f"unknown source {source!r}; expected one of {', '.join(_PATTERNS)}")
    if not root.exists():
        raise FormatError(f"{root}: no such file or folder")
    if not root.is_dir():
        return [root]  # a file (or a FIFO/device, which the reader refuses with its own line)
    if source == "garmageset":
        from garmage.io.garmageset import garment_files

        return garment_files(root)
    files: list[Path] = []
    for pat in _PATTERNS[source]:
        files.extend(root.rglob(pat))
    return sorted(files)


def read_source_file(source: str, path: str | os.PathLike, captions: dict[str, str] | None = None, *,
                     edge_spacing: float = 0.01, min_angle: float = 25.0, max_panels: int = 32) -> Garment:
    """Read one file of ``source``; GarmageSet captions (``captions.csv``) fill an empty caption."""
    path = Path(path)
    if source == "garmageset":
        from garmage.io.obj import read_obj

        g = read_obj(path, max_panels=max_panels)
        cap = (captions or {}).get(path.stem)
        if cap and not g.meta.caption:
            g = g.with_meta(caption=cap)
        if not g.meta.source:
            g = g.with_meta(source=f"garmageset:{path.name}")
        return checked(g, path)
    if source == "glb":
        from garmage.io.glb import read_glb

        return checked(read_glb(path, max_panels=max_panels), path)
    from garmage.io.garmentcode import read_garmentcode

    return checked(read_garmentcode(path, spacing=edge_spacing, min_angle=min_angle, max_panels=max_panels), path)


def source_captions(source: str, root: str | os.PathLike) -> dict[str, str]:
    """``captions.csv`` of a GarmageSet folder (``{}`` for other sources or when absent); bad lines skipped."""
    return source_captions_checked(source, root)[0]


def source_captions_checked(source: str, root: str | os.PathLike) -> tuple[dict[str, str], list[tuple[str, str]]]:
    """``(captions, problems)`` of a GarmageSet folder's ``captions.csv`` (see
    :func:`garmage.io.garmageset.read_captions_checked`); an unreadable file (a FIFO, over the size
    limit) is one problem, not an error."""
    if source != "garmageset":
        return {}, []
    from garmage.io.garmageset import read_captions_checked

    root = Path(root)
    for cand in (root / "captions.csv", root.parent / "captions.csv", root.parent.parent / "captions.csv"):
        if os.path.lexists(cand):
            try:
                return read_captions_checked(cand)
            except FormatError as e:
                return {}, [(str(cand), str(e))]
    return {}, []


def iter_source(source: str, root: str | os.PathLike, **kw) -> Iterator[tuple[Path, Garment | Exception]]:
    """Yield ``(path, garment)`` per file of the source, or ``(path, error)`` for one that fails."""
    caps = source_captions(source, root)
    for path in source_files(source, root):
        try:
            yield path, read_source_file(source, path, caps, **kw)
        except (FormatError, ValueError, OSError) as e:
            yield path, e
