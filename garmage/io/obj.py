"""GarmageSet OBJ garments (``raw/<uuid>.obj``) and the canonical garment files of this project.

The GarmageSet convention, which this module reads and writes:

* millimetres, Y up;
* one ``g <panel>`` group per panel, its ``f`` lines after it;
* ``v``, ``vt`` and ``vn`` share one index: vertex ``k`` has 3D position ``v k``, 2D pattern position
  ``vt k`` (millimetres, *not* normalised texture coordinates) and normal ``vn k``;
* ``l i j`` lines are point-to-point stitches between vertices ``i`` and ``j``.

Indices are written 1-based as the OBJ standard says (``f 1/1/1 2/2/2 3/3/3``, ``l 1 5``). The reader also
accepts negative (relative) indices, ``f v``, ``f v/vt``, ``f v//vn`` and polygon faces (fan-triangulated),
and ``l`` polylines with more than two vertices are read as consecutive pairs. When a file's faces use
different ``v`` and ``vt`` indices, vertices are split per ``(v, vt)`` pair so that every panel vertex still
has exactly one 3D and one 2D position.

The canonical garment on disk is such an OBJ plus a JSON sidecar ``<id>.json`` beside it (see
:mod:`garmage.io.sidecar`) with the panel labels, warp directions, design attributes and caption.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from garmage.garment import Garment, GarmentError, GarmentMeta, Panel, dedupe_stitches
from garmage.io.atomic import atomic_write_text
from garmage.mesh import vertex_normals

MM = 1000.0


class FormatError(ValueError):
    """A file that cannot be read; the message is one line naming the file and the problem."""


def _fmt_rows(arr: np.ndarray, prefix: str, fmt: str) -> str:
    if len(arr) == 0:
        return ""
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt=fmt, delimiter=" ")
    body = buf.getvalue()
    return "".join(prefix + line + "\n" for line in body.splitlines())


def garment_to_obj(g: Garment) -> str:
    """Serialise a garment in the GarmageSet OBJ convention (millimetres, 1-based indices)."""
    out = [f"# garment {g.id}\n", "# units: millimetres; v/vt/vn share one index; vt = 2D pattern; l = stitch\n"]
    verts = np.concatenate([p.xyz for p in g.panels]) * MM
    uvs = np.concatenate([p.uv for p in g.panels]) * MM
    norms = np.concatenate([vertex_normals(p.xyz, p.faces) for p in g.panels])
    out.append(_fmt_rows(verts, "v ", "%.6f"))
    out.append(_fmt_rows(uvs, "vt ", "%.6f"))
    out.append(_fmt_rows(norms, "vn ", "%.6f"))
    off = g.panel_offsets()
    for i, p in enumerate(g.panels):
        out.append(f"g {p.id}\n")
        f = p.faces + off[i] + 1
        trip = np.repeat(f, 3, axis=1)  # v/vt/vn share the index
        out.append(_fmt_rows(trip, "f ", "%d/%d/%d %d/%d/%d %d/%d/%d"))
    if len(g.stitches):
        out.append(_fmt_rows(g.global_stitches() + 1, "l ", "%d %d"))
    return "".join(out)


def _floats(lines: list[str], width: int, path: str, kind: str) -> np.ndarray:
    if not lines:
        return np.zeros((0, width))
    rows = [ln.split()[1 : 1 + width] for ln in lines]
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError:
        bad = next(i for i, r in enumerate(rows) if len(r) != width or not _all_float(r))
        raise FormatError(f"{path}: malformed '{kind}' line: {lines[bad].strip()[:60]!r}") from None
    if arr.ndim != 2 or arr.shape[1] != width:
        raise FormatError(f"{path}: '{kind}' lines need {width} numbers")
    return arr


def _all_float(r: list[str]) -> bool:
    try:
        [float(x) for x in r]
        return True
    except ValueError:
        return False


def _index(tok: str, n: int, path: str, lineno: int) -> int:
    if tok == "":
        return -1
    try:
        k = int(tok)
    except ValueError:
        raise FormatError(f"{path}:{lineno}: bad index {tok!r}") from None
    if k == 0:
        raise FormatError(f"{path}:{lineno}: index 0 (OBJ indices are 1-based)")
    k = k - 1 if k > 0 else n + k
    if not 0 <= k < n:
        raise FormatError(f"{path}:{lineno}: index {tok} out of range (1..{n})")
    return k


def parse_obj(text: str, path: str, garment_id: str, meta: GarmentMeta | None = None,
              max_panels: int = 32) -> Garment:
    """Parse GarmageSet OBJ text into a :class:`Garment` (panels in file order, labels ``unknown``)."""
    v_lines, vt_lines = [], []
    groups: list[tuple[str, list[tuple[int, str]]]] = []
    l_lines: list[tuple[int, str]] = []
    current: list[tuple[int, str]] | None = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        tag = s.split(None, 1)[0]
        if tag == "v":
            v_lines.append(s)
        elif tag == "vt":
            vt_lines.append(s)
        elif tag == "f":
            if current is None:
                groups.append(("panel_0", []))
                current = groups[-1][1]
            current.append((lineno, s))
        elif tag in ("g", "o"):
            name = s.split(None, 1)[1].strip() if len(s.split(None, 1)) > 1 else f"panel_{len(groups)}"
            existing = [gr for gr in groups if gr[0] == name]
            if existing:
                current = existing[0][1]
            else:
                groups.append((name, []))
                current = groups[-1][1]
        elif tag == "l":
            l_lines.append((lineno, s))
    V = _floats(v_lines, 3, path, "v") / MM
    VT = _floats(vt_lines, 2, path, "vt") / MM if vt_lines else None
    nv = len(V)
    if nv == 0:
        raise FormatError(f"{path}: no vertices")
    if VT is None:
        raise FormatError(f"{path}: no 'vt' lines: a GarmageSet OBJ carries the 2D pattern as vt")
    groups = [gr for gr in groups if gr[1]]
    if not groups:
        raise FormatError(f"{path}: no faces")

    # Per group: faces as (v, vt) index pairs, fan-triangulated.
    panels_pairs: list[np.ndarray] = []
    for name, flines in groups:
        tris = []
        for lineno, s in flines:
            toks = s.split()[1:]
            if len(toks) < 3:
                raise FormatError(f"{path}:{lineno}: face with fewer than 3 vertices")
            pairs = []
            for t in toks:
                parts = t.split("/")
                vi = _index(parts[0], nv, path, lineno)
                ti = _index(parts[1], len(VT), path, lineno) if len(parts) > 1 and parts[1] else vi
                if ti >= len(VT):
                    raise FormatError(f"{path}:{lineno}: vertex {vi + 1} has no vt (vt shares the v index)")
                pairs.append((vi, ti))
            for k in range(1, len(pairs) - 1):
                tris.append((pairs[0], pairs[k], pairs[k + 1]))
        panels_pairs.append(np.asarray(tris, dtype=np.int64))  # (f, 3, 2)

    # Vertices of each panel = distinct (v, vt) pairs it references, in order of first v index.
    owner = np.full(nv, -1, np.int64)
    local = np.full(nv, -1, np.int64)
    panels: list[Panel] = []
    for pi, ((name, _), tri) in enumerate(zip(groups, panels_pairs)):
        flat = tri.reshape(-1, 2)
        key = flat[:, 0] * (len(VT) + 1) + flat[:, 1]
        uniq, inv = np.unique(key, return_inverse=True)
        uv_v, uv_t = uniq // (len(VT) + 1), uniq % (len(VT) + 1)
        faces = inv.reshape(-1, 3)
        shared = owner[uv_v]
        clash = (shared >= 0) & (shared != pi)
        if clash.any():
            raise FormatError(f"{path}: vertex {int(uv_v[clash][0]) + 1} is used by groups "
                              f"{groups[int(shared[clash][0])][0]!r} and {name!r}")
        first = np.ones(len(uv_v), bool)
        first[1:] = uv_v[1:] != uv_v[:-1]
        owner[uv_v] = pi
        local[uv_v[first]] = np.flatnonzero(first)
        panels.append(Panel(id=name, label="unknown", uv=VT[uv_t], xyz=V[uv_v], faces=faces))

    pairs = []
    for lineno, s in l_lines:
        idx = [_index(t.split("/")[0], nv, path, lineno) for t in s.split()[1:]]
        if len(idx) < 2:
            raise FormatError(f"{path}:{lineno}: stitch line needs two vertices")
        pairs.extend(zip(idx[:-1], idx[1:]))
    if pairs:
        pv = np.asarray(pairs, dtype=np.int64)
        if (owner[pv] < 0).any():
            bad = int(pv[owner[pv] < 0][0])
            raise FormatError(f"{path}: stitch names vertex {bad + 1}, which no face uses")
        st = np.stack([owner[pv], local[pv]], axis=-1)  # (m, 2, 2)
    else:
        st = np.zeros((0, 2, 2), np.int64)
    try:
        return Garment(garment_id, tuple(panels), dedupe_stitches(st), meta or GarmentMeta(), max_panels)
    except GarmentError as e:
        raise FormatError(f"{path}: {e}") from None


def read_obj(path: str | os.PathLike, max_panels: int = 32) -> Garment:
    """Read a GarmageSet OBJ; a sidecar ``<stem>.json`` beside it supplies labels, warp and metadata."""
    from garmage.io import sidecar

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror})") from None
    g = parse_obj(text, str(path), path.stem, max_panels=max_panels)
    side = path.with_suffix(".json")
    if side.exists():
        g = sidecar.apply(g, sidecar.read(side), str(side))
    return g


def write_obj(g: Garment, path: str | os.PathLike, with_sidecar: bool = True) -> Path:
    """Write ``g`` as a GarmageSet OBJ (atomically) and, by default, its sidecar ``<stem>.json``."""
    from garmage.io import sidecar

    path = Path(path)
    atomic_write_text(path, garment_to_obj(g))
    if with_sidecar:
        sidecar.write(g, path.with_suffix(".json"))
    return path
