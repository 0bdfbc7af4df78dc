"""Flat sewing patterns without 3D: one in-memory form for GarmentCode JSON, GarmageSet OBJ ``vt`` and DXF-AAMA.

A :class:`FlatPattern` is what a pattern-CAD user has: panels as closed 2D outlines in metres (optionally
with a 2D mesh, a label and a warp / grain direction), no 3D positions, no stitches. It is the input of
"raw sewing pattern -> 3D garment" (paper §6, :mod:`models.inpaint`).

Readers (:func:`read_flat_pattern` dispatches on the suffix):

* ``.json`` — a GarmentCode specification, read by :func:`garmage.io.garmentcode.read_garmentcode` (its
  rigid 3D placement is dropped; the meshed 2D panels and the guessed labels are kept);
* ``.obj`` — a GarmageSet OBJ read for its ``vt`` alone (millimetres): ``v`` lines are ignored, so an OBJ
  whose ``v`` are all zero, missing or garbage still reads. Faces give each group's 2D mesh (``f a/b``
  uses ``b``, ``f a`` uses ``a``, as ``v`` and ``vt`` share one index in the convention). A sidecar
  ``<stem>.json`` beside it, when present, supplies labels, warps and the caption;
* ``.dxf`` — a DXF-AAMA / ASTM D6673 file (:mod:`garmage.io.dxf`).

Every problem is a :class:`~garmage.io.obj.FormatError` of one line starting with the file's path.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from garmage.garment import LABELS, Garment
from garmage.io.obj import FormatError
from garmage.mesh import boundary_loops, triangle_areas_2d
from garmage.triangulate import TriangulationError, edge_area_bound, first_crossing, polygon_area, triangulate_loops

__all__ = ["FlatPanel", "FlatPattern", "flat_from_garment", "read_flat_pattern", "read_garmentcode_pattern",
           "read_obj_pattern", "panel_mesh", "PATTERN_SUFFIXES"]

PATTERN_SUFFIXES = (".json", ".obj", ".dxf")
MM = 1000.0


@dataclass(frozen=True, eq=False)
class FlatPanel:
    """One flat panel.

    Parameters
    ----------
    id : str
    outline : (n, 2) float64
        The closed boundary (implicitly closed, counter-clockwise), metres, the pattern's 2D frame.
    label : str
        One of :data:`garmage.garment.LABELS` (``unknown`` when the source has none).
    warp : (2,) float64
        Unit warp (grain) direction in the pattern frame; ``(0, 1)`` = +v.
    uv, faces : (m, 2) float64 and (f, 3) int64, or None
        A 2D triangle mesh of the panel when the source has one (OBJ, GarmentCode); else
        :func:`panel_mesh` triangulates the outline.
    """

    id: str
    outline: np.ndarray
    label: str = "unknown"
    warp: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))
    uv: np.ndarray | None = None
    faces: np.ndarray | None = None

    def __post_init__(self) -> None:
        o = np.asarray(self.outline, np.float64)
        if o.ndim != 2 or o.shape[1] != 2 or len(o) < 3:
            raise ValueError(f"panel {self.id!r}: outline must be (n >= 3, 2), got {o.shape}")
        if not np.isfinite(o).all():
            raise ValueError(f"panel {self.id!r}: outline has non-finite values")
        a = polygon_area(o)
        if abs(a) < 1e-8:
            raise ValueError(f"panel {self.id!r}: outline has zero area")
        object.__setattr__(self, "outline", o if a > 0 else o[::-1].copy())
        w = np.asarray(self.warp, np.float64).reshape(2)
        n = float(np.linalg.norm(w))
        if not np.isfinite(n) or n < 1e-12:
            raise ValueError(f"panel {self.id!r}: warp must be a non-zero 2D direction")
        object.__setattr__(self, "warp", w / n)
        if self.label not in LABELS:
            object.__setattr__(self, "label", "unknown")

    @property
    def area(self) -> float:
        """Area of the outline, m²."""
        return float(polygon_area(self.outline))


@dataclass(frozen=True, eq=False)
class FlatPattern:
    """A flat sewing pattern: panels (2D outlines), an id, and what the source says of the garment."""

    id: str
    panels: tuple[FlatPanel, ...]
    caption: str = ""
    category: str = "unknown"
    source: str = ""

    def __post_init__(self) -> None:
        if not self.panels:
            raise ValueError(f"pattern {self.id!r}: no panels")
        object.__setattr__(self, "panels", tuple(self.panels))

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self.panels]


def _outline_of(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The longest boundary loop of a 2D mesh, (n, 2)."""
    loops = boundary_loops(faces)
    if not loops:
        raise ValueError("mesh has no boundary")
    return np.asarray(uv, np.float64)[loops[0]]


def flat_from_garment(g: Garment, source: str = "") -> FlatPattern:
    """The flat pattern of a garment: each panel's 2D mesh, its outer boundary, label and warp (3D dropped)."""
    panels = tuple(FlatPanel(p.id, _outline_of(p.uv, p.faces), p.label, p.warp, np.asarray(p.uv, np.float64),
                             np.asarray(p.faces, np.int64)) for p in g.panels)
    return FlatPattern(g.id, panels, g.meta.caption, g.meta.category, source or g.meta.source)


def panel_mesh(p: FlatPanel, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """``(uv (m, 2), faces (f, 3))`` of a panel: its own mesh, else a constrained Delaunay triangulation of
    the outline (Triangle, no Steiner points on the boundary, interior triangles about ``spacing`` wide)."""
    if p.uv is not None and p.faces is not None:
        return p.uv, p.faces
    tri = triangulate_loops([p.outline], min_angle=20.0, max_area=edge_area_bound(spacing),
                            where=f"panel {p.id!r}")
    return tri.vertices, tri.faces


# ----------------------------------------------------------------------------------------------- readers


def read_garmentcode_pattern(path: str | os.PathLike, spacing: float = 0.01) -> FlatPattern:
    """A GarmentCode specification as a flat pattern (its rigid placement dropped)."""
    from garmage.io.garmentcode import read_garmentcode

    g = read_garmentcode(path, spacing=spacing)
    return flat_from_garment(g, source=f"garmentcode:{Path(path).name}")


_GROUP = re.compile(r"^[ \t]*(?:g|o)(?:[ \t]+(.*))?$")


def read_obj_pattern(path: str | os.PathLike) -> FlatPattern:
    """A GarmageSet OBJ read for its 2D pattern (``vt``, millimetres) alone; see the module docstring."""
    from garmage.io import sidecar
    from garmage.io.safe import read_text

    path = Path(path)
    text = read_text(path, errors="replace")
    if not re.search(r"^[ \t]*vt[ \t]", text, re.M):
        raise FormatError(f"{path}: no 'vt' lines: the 2D pattern of a GarmageSet OBJ is its vt")
    vt: list[str] = []
    groups: dict[str, list[list[int]]] = {}
    order: list[str] = []
    cur = "panel_0"
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s.startswith("vt ") or s.startswith("vt\t"):
            vt.append(s[2:])
        elif s.startswith(("g ", "o ", "g\t", "o\t")) or s in ("g", "o"):
            m = _GROUP.match(line)
            cur = ((m.group(1) if m else None) or "").strip() or f"panel_{len(order) + 1}"
        elif s.startswith("f ") or s.startswith("f\t"):
            toks = s.split()[1:]
            if len(toks) < 3:
                raise FormatError(f"{path}:{lineno}: face with fewer than 3 vertices")
            try:
                idx = [int(t.split("/")[1] if len(t.split("/")) > 1 and t.split("/")[1] else t.split("/")[0])
                       for t in toks]
            except ValueError:
                raise FormatError(f"{path}:{lineno}: face index is not an integer") from None
            idx = [i - 1 if i > 0 else len(vt) + i for i in idx]
            if any(not 0 <= i < len(vt) for i in idx):
                raise FormatError(f"{path}:{lineno}: face names a vt that is not defined before it")
            if cur not in groups:
                groups[cur] = []
                order.append(cur)
            groups[cur].extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    if not vt:
        raise FormatError(f"{path}: no 'vt' lines: the 2D pattern of a GarmageSet OBJ is its vt")
    try:
        VT = np.array([[float(x) for x in b.split()[:2]] for b in vt], np.float64) / MM
    except (ValueError, IndexError):
        raise FormatError(f"{path}: a 'vt' line is not two numbers") from None
    if not np.isfinite(VT).all():
        raise FormatError(f"{path}: non-finite 'vt' values")
    if not order:
        raise FormatError(f"{path}: no faces")
    side = path.with_suffix(".json")
    meta = sidecar.read(side) if side.is_file() else {}
    by_id = {e["id"]: e for e in meta.get("panels", [])}
    panels = []
    for name in order:
        tri = np.asarray(groups[name], np.int64)
        used, faces = np.unique(tri, return_inverse=True)
        faces = faces.reshape(-1, 3)
        uv = VT[used]
        ok = triangle_areas_2d(uv, faces) > 1e-12
        if not ok.any():
            raise FormatError(f"{path}: group {name!r} has zero 2D area (are its vt all equal?)")
        faces = faces[ok]
        e = by_id.get(name, {})
        try:
            panels.append(FlatPanel(name, _outline_of(uv, faces), e.get("label", "unknown"),
                                    e.get("warp", [0.0, 1.0]), uv, faces))
        except ValueError as err:
            raise FormatError(f"{path}: group {name!r}: {err}") from None
    return FlatPattern(path.stem, tuple(panels), meta.get("caption", "") or "", meta.get("category", "unknown"),
                       f"obj:{path.name}")


def read_flat_pattern(path: str | os.PathLike, spacing: float = 0.01) -> FlatPattern:
    """Read a flat pattern from a GarmentCode ``.json``, a GarmageSet ``.obj`` (``vt`` only) or a ``.dxf``.

    Raises :class:`FormatError` (one line naming the file) for a missing, unreadable or malformed file.
    """
    from garmage.io.safe import check_regular

    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    check_regular(path)
    ext = path.suffix.lower()
    try:
        if ext == ".json":
            from garmage.io.safe import load_json

            d = load_json(path)
            if isinstance(d, dict) and d.get("format") == "garmage-sidecar":
                raise FormatError(f"{path}: a garmage sidecar, not a pattern (pass the .obj beside it)")
            return read_garmentcode_pattern(path, spacing)
        if ext == ".obj":
            return read_obj_pattern(path)
        if ext == ".dxf":
            from garmage.io.dxf import read_dxf

            return read_dxf(path)
    except FormatError:
        raise
    except (ValueError, TriangulationError, OSError) as e:
        msg = " ".join(str(e).split())
        raise FormatError(msg if str(path) in msg else f"{path}: {msg}") from None
    raise FormatError(f"{path}: unknown pattern format {ext!r} (expected {', '.join(PATTERN_SUFFIXES)})")


def check_simple(p: FlatPanel, where: str) -> None:
    """Raise ValueError when a panel's outline crosses itself."""
    if first_crossing(p.outline) is not None:
        raise ValueError(f"{where}: panel {p.id!r} outline is not a simple polygon")


def with_labels(pat: FlatPattern, labels: Sequence[str]) -> FlatPattern:
    """The pattern with new panel labels (same order)."""
    return replace(pat, panels=tuple(replace(p, label=lab) for p, lab in zip(pat.panels, labels)))
