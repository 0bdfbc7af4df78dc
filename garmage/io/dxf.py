"""DXF-AAMA (ASTM D6673) flat patterns: read any pattern-CAD export, write one for tests and exchange.

The AAMA convention that pattern CAD systems export, as far as this module uses it:

* one ``BLOCK`` per piece, placed in model space by an ``INSERT`` (its transform is applied);
* layer ``1`` holds the piece boundary, layer ``7`` the grain line, layer ``8`` internal lines, layer
  ``11`` internal cut-outs; annotation ``TEXT`` such as ``Piece Name: front``;
* units from the header's ``$INSUNITS`` (1 inch, 2 feet, 4 mm, 5 cm, 6 m), else from an ``Units: METRIC``
  / ``Units: ENGLISH`` annotation (AAMA: millimetres / inches), else millimetres (said in ``source``).

The reader is tolerant: a boundary may be one closed ``LWPOLYLINE`` / ``POLYLINE`` (bulges become arcs) /
``SPLINE`` / ``CIRCLE`` / ``ELLIPSE``, or open pieces of those and ``LINE`` / ``ARC`` chained end to end
(within 0.5 mm) into a loop. Curves are flattened by ``ezdxf.path`` to ``flatten_mm`` (default 0.5 mm)
chord error. Layer ``1`` is used when a piece has entities on it, else every curve of the piece; a
piece's outline is its largest loop (smaller loops, i.e. cut-outs, are dropped). A file without blocks is
read from model space: each outermost closed loop is a piece, and a grain line belongs to the piece that
contains its midpoint. The warp is the grain line's direction, pointing to +y of the drawing (a grain
line carries no arrow); ``(0, 1)`` without one. Labels: a ``Label: <class>`` annotation (what
:func:`write_dxf` adds) when it names one of :data:`garmage.garment.LABELS`, else
:func:`garmage.labels.guess_panel_label` of the piece name.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path
from typing import Iterable

import numpy as np

from garmage.io.flat_pattern import FlatPanel, FlatPattern
from garmage.io.obj import FormatError

__all__ = ["read_dxf", "write_dxf", "UNITS", "ENTITIES"]

#: $INSUNITS code -> metres per drawing unit (the codes pattern files use).
UNITS = {1: 0.0254, 2: 0.3048, 4: 0.001, 5: 0.01, 6: 1.0}
_UNIT_NAMES = {"mm": 4, "cm": 5, "m": 6, "inch": 1}
#: Boundary entity kinds :func:`write_dxf` can write.
ENTITIES = ("polyline", "lwpolyline", "lines", "spline")
_CURVES = ("LINE", "LWPOLYLINE", "POLYLINE", "SPLINE", "ARC", "CIRCLE", "ELLIPSE")
_TEXT_UNITS = re.compile(r"units?\s*[:=]\s*(english|metric|inch(?:es)?|mm|cm|millimet\w*|centimet\w*)", re.I)


# --------------------------------------------------------------------------------------------- writing


def write_dxf(pattern: FlatPattern, path: str | os.PathLike, *, entity: str = "polyline", units: str = "mm",
              spread: bool = True) -> Path:
    """Write ``pattern`` as an AAMA-style DXF (R2000): a block per piece with its boundary on layer 1, a
    grain line on layer 7 (the warp, through the outline's centre, 80 % of its extent), ``Piece Name:``
    and ``Label:`` annotations; ``$INSUNITS`` and a ``Units:`` annotation say the units.

    entity : the boundary's kind, one of :data:`ENTITIES` (``spline``: a degree-1 closed spline through
        the outline points, i.e. exactly the polygon); units : ``mm`` / ``cm`` / ``m`` / ``inch``;
    spread : insert the pieces side by side (else every block at the origin, keeping the coordinates).
    """
    import ezdxf

    if entity not in ENTITIES:
        raise ValueError(f"write_dxf: entity must be one of {ENTITIES}, got {entity!r}")
    if units not in _UNIT_NAMES:
        raise ValueError(f"write_dxf: units must be one of {tuple(_UNIT_NAMES)}, got {units!r}")
    k = 1.0 / UNITS[_UNIT_NAMES[units]]
    doc = ezdxf.new("R2000")
    doc.header["$INSUNITS"] = _UNIT_NAMES[units]
    msp = doc.modelspace()
    msp.add_text(f"Units: {'ENGLISH' if units == 'inch' else 'METRIC'}", dxfattribs={"layer": "1"})
    x = 0.0
    for i, p in enumerate(pattern.panels):
        name = re.sub(r"[^A-Za-z0-9_\-]", "_", p.id) or f"piece_{i}"
        blk = doc.blocks.new(name=f"{name}_{i}")
        o = p.outline * k
        pts = [tuple(map(float, q)) for q in o]
        at = {"layer": "1"}
        if entity == "polyline":
            blk.add_polyline2d(pts, close=True, dxfattribs=at)
        elif entity == "lwpolyline":
            blk.add_lwpolyline(pts, close=True, dxfattribs=at)
        elif entity == "lines":
            for a, b in zip(pts, pts[1:] + pts[:1]):
                blk.add_line(a, b, dxfattribs=at)
        else:
            sp = blk.add_spline(dxfattribs=at)
            sp.dxf.degree = 1
            sp.control_points = pts + pts[:1]
            sp.knots = [0.0] + list(range(len(pts) + 1)) + [float(len(pts))]
        c = 0.5 * (o.min(0) + o.max(0))
        ext = float(np.ptp(o @ p.warp))
        a, b = c - 0.4 * ext * p.warp, c + 0.4 * ext * p.warp
        blk.add_line(tuple(a), tuple(b), dxfattribs={"layer": "7"})
        blk.add_text(f"Piece Name: {p.id}", dxfattribs={"layer": "1", "insert": tuple(c)})
        blk.add_text(f"Label: {p.label}", dxfattribs={"layer": "1", "insert": tuple(c - [0, 20 * k / 1000])})
        dx = (x - float(o[:, 0].min())) if spread else 0.0
        msp.add_blockref(blk.name, (dx, 0.0))
        x += float(np.ptp(o[:, 0])) + 50.0 * k / 1000.0
    path = Path(path)
    from garmage.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        doc.saveas(tmp)
    return path


# --------------------------------------------------------------------------------------------- reading


def _polyline(e, tol: float) -> tuple[np.ndarray, bool] | None:
    """(k, 2) points of a curve entity flattened to chord error ``tol`` (drawing units), and whether closed."""
    from ezdxf import path as ezpath

    try:
        if e.dxftype() == "SPLINE":   # evaluated on the B-spline itself (make_path approximates by Béziers)
            pts = np.array([(v.x, v.y) for v in e.flattening(tol)], np.float64)
            closed = bool(e.closed) or (len(pts) > 2 and np.allclose(pts[0], pts[-1]))
            if closed and np.allclose(pts[0], pts[-1]):
                pts = pts[:-1]
            return (pts, closed) if len(pts) >= 2 and np.isfinite(pts).all() else None
        p = ezpath.make_path(e)
        pts = np.array([(v.x, v.y) for v in p.flattening(tol)], np.float64)
    except Exception:  # noqa: BLE001 — a broken entity is skipped, the piece may still have a boundary
        return None
    if len(pts) < 2 or not np.isfinite(pts).all():
        return None
    closed = bool(p.is_closed) or e.dxftype() == "CIRCLE" or (len(pts) > 2 and np.allclose(pts[0], pts[-1]))
    if closed and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    return pts, closed


def _chain(parts: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """Join open polylines (each (k, 2)) end to end within ``tol`` into closed loops (others dropped)."""
    left = [p for p in parts if len(p) >= 2]
    loops = []
    while left:
        cur = left.pop(0)
        grown = True
        while grown and np.linalg.norm(cur[-1] - cur[0]) > tol:
            grown = False
            for j, q in enumerate(left):
                if np.linalg.norm(q[0] - cur[-1]) <= tol:
                    cur = np.vstack([cur, q[1:]])
                elif np.linalg.norm(q[-1] - cur[-1]) <= tol:
                    cur = np.vstack([cur, q[::-1][1:]])
                else:
                    continue
                left.pop(j)
                grown = True
                break
        if np.linalg.norm(cur[-1] - cur[0]) <= tol and len(cur) >= 4:
            loops.append(cur[:-1])
    return loops


def _loops(entities: list, tol: float, join: float) -> list[np.ndarray]:
    closed, parts = [], []
    for e in entities:
        r = _polyline(e, tol)
        if r is None:
            continue
        (closed if r[1] else parts).append(r[0])
    return [c for c in closed if len(c) >= 3] + _chain(parts, join)


def _area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _inside(pt: np.ndarray, poly: np.ndarray) -> bool:
    from matplotlib.path import Path as MPath

    return bool(MPath(poly).contains_point(tuple(pt)))


def _texts(entities: Iterable) -> list[str]:
    out = []
    for e in entities:
        if e.dxftype() == "TEXT":
            out.append(str(e.dxf.text))
        elif e.dxftype() == "MTEXT":
            out.append(e.plain_text())
    return out


def _annotation(texts: list[str], key: str) -> str | None:
    for t in texts:
        m = re.match(rf"\s*{key}\s*:\s*(.+?)\s*$", t, re.I)
        if m:
            return m.group(1)
    return None


def _grain(entities: list, tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(midpoint, unit direction pointing to +y) of each grain line (layer 7)."""
    out = []
    for e in entities:
        if str(e.dxf.layer) != "7" or e.dxftype() not in _CURVES:
            continue
        r = _polyline(e, tol)
        if r is None:
            continue
        a, b = r[0][0], r[0][-1]
        d = b - a
        n = float(np.linalg.norm(d))
        if n <= 0:
            continue
        d = d / n
        if d[1] < -1e-9 or (abs(d[1]) <= 1e-9 and d[0] < 0):
            d = -d
        out.append((0.5 * (a + b), d))
    return out


def _boundary_entities(entities: list) -> list:
    curves = [e for e in entities if e.dxftype() in _CURVES]
    on1 = [e for e in curves if str(e.dxf.layer) == "1"]
    return on1 or [e for e in curves if str(e.dxf.layer) not in ("7", "8", "11")] or curves


def _flatten_inserts(entities: Iterable, depth: int = 0) -> list:
    out = []
    for e in entities:
        if e.dxftype() == "INSERT" and depth < 4:
            out.extend(_flatten_inserts(e.virtual_entities(), depth + 1))
        else:
            out.append(e)
    return out


def _units(doc, texts: list[str]) -> tuple[float, str]:
    code = int(doc.header.get("$INSUNITS", 0) or 0)
    if code in UNITS:
        return UNITS[code], f"$INSUNITS={code}"
    for t in texts:
        m = _TEXT_UNITS.search(t)
        if m:
            w = m.group(1).lower()
            if w.startswith(("english", "inch")):
                return UNITS[1], f"annotation {m.group(0)!r}"
            if w.startswith(("cm", "centimet")):
                return UNITS[5], f"annotation {m.group(0)!r}"
            return UNITS[4], f"annotation {m.group(0)!r}"
    return UNITS[4], "assumed mm (no $INSUNITS, no Units annotation)"


def read_dxf(path: str | os.PathLike, flatten_mm: float = 0.5) -> FlatPattern:
    """Read a DXF(-AAMA) pattern into a :class:`FlatPattern` (metres); see the module docstring.

    Raises :class:`FormatError` of one line naming the file: not a DXF, no closed boundary, a piece
    without a closed outline.
    """
    import ezdxf
    from ezdxf import recover

    from garmage.io.safe import read_bytes
    from garmage.labels import guess_panel_label

    path = Path(path)
    raw = read_bytes(path)
    try:
        doc, _ = recover.read(io.BytesIO(raw))
    except (ezdxf.DXFStructureError, ezdxf.DXFError, UnicodeDecodeError, ValueError) as e:
        raise FormatError(f"{path}: not a readable DXF ({' '.join(str(e).split()) or type(e).__name__})") from None
    msp = doc.modelspace()
    all_texts = _texts(msp) + [t for b in doc.blocks for t in _texts(b)]
    scale, how = _units(doc, all_texts)
    tol = flatten_mm * 1e-3 / scale
    join = 0.5e-3 / scale
    pieces: list[tuple[str, np.ndarray, np.ndarray, str | None]] = []   # name, outline, warp, label
    inserts = [e for e in msp if e.dxftype() == "INSERT"]
    for ins in inserts:
        ents = _flatten_inserts(ins.virtual_entities())
        loops = _loops(_boundary_entities(ents), tol, join)
        if not loops:
            continue
        outline = max(loops, key=lambda p: abs(_area(p)))
        texts = _texts(ents)
        name = _annotation(texts, "piece name") or str(ins.dxf.name)
        g = _grain(ents, tol)
        pieces.append((name, outline, g[0][1] if g else np.array([0.0, 1.0]), _annotation(texts, "label")))
    if not pieces:                                                  # no blocks: pieces straight in model space
        ents = [e for e in msp if e.dxftype() != "INSERT"]
        loops = sorted(_loops(_boundary_entities(ents), tol, join), key=lambda p: -abs(_area(p)))
        outer: list[np.ndarray] = []
        for lp in loops:
            if not any(_inside(lp.mean(0), o) for o in outer):
                outer.append(lp)
        grains = _grain(ents, tol)
        for k, lp in enumerate(outer):
            w = next((d for m, d in grains if _inside(m, lp)), np.array([0.0, 1.0]))
            pieces.append((f"piece_{k}", lp, w, None))
    if not pieces:
        raise FormatError(f"{path}: no closed piece boundary (layer 1 or any closed curve) in the DXF")
    from garmage.garment import LABELS

    panels, seen = [], {}
    for name, outline, warp, lab in pieces:
        n = seen.get(name, 0)
        seen[name] = n + 1
        pid = name if n == 0 else f"{name}_{n}"
        label = lab if lab in LABELS else guess_panel_label(name)
        try:
            panels.append(FlatPanel(pid, outline * scale, label, warp))
        except ValueError as e:
            raise FormatError(f"{path}: {e}") from None
    from garmage.labels import guess_category

    return FlatPattern(path.stem, tuple(panels), "", guess_category(path.stem, [p.label for p in panels]),
                       f"dxf:{path.name} ({how})")
