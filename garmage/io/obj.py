"""GarmageSet OBJ garments (``raw/<uuid>.obj``) and the canonical garment files of this project.

The GarmageSet convention, which this module reads and writes:

* millimetres, Y up;
* one ``g <panel>`` group per panel, its ``f`` lines after it;
* ``v``, ``vt`` and ``vn`` share one index: vertex ``k`` has 3D position ``v k``, 2D pattern position
  ``vt k`` (millimetres, *not* normalised texture coordinates) and normal ``vn k``;
* ``l i j`` lines are point-to-point stitches between vertices ``i`` and ``j``.

Indices are written 1-based as the OBJ standard says (``f 1/1/1 2/2/2 3/3/3``, ``l 1 5``). The reader also
accepts negative (relative) indices, ``f v``, ``f v/vt``, ``f v//vn`` and polygon faces (fan-triangulated),
and ``l`` polylines with more than two vertices are read as consecutive pairs. A self-stitch (``l 5 5``) or
a pair stitched twice (in either order) is a FormatError naming its line, as the data model's validation
says (no stitch is dropped silently). When a file's faces use
different ``v`` and ``vt`` indices, vertices are split per ``(v, vt)`` pair so that every panel vertex still
has exactly one 3D and one 2D position.

The canonical garment on disk is such an OBJ plus a JSON sidecar ``<id>.json`` beside it (see
:mod:`garmage.io.sidecar`) with the panel labels, warp directions, design attributes and caption.
"""

from __future__ import annotations

import bisect
import os
import re
from pathlib import Path

import numpy as np

from garmage.garment import Garment, GarmentError, GarmentMeta, Panel
from garmage.io.atomic import atomic_write_text
from garmage.mesh import vertex_normals

MM = 1000.0
# ``(.*)`` keeps trailing blanks / CR; every consumer splits on whitespace, so that is harmless.
_V_RE = re.compile(r"^[ \t]*v[ \t]+(.*)$", re.M)
_VT_RE = re.compile(r"^[ \t]*vt[ \t]+(.*)$", re.M)
_F_RE = re.compile(r"^[ \t]*f[ \t]+(.*)$", re.M)
_G_RE = re.compile(r"^[ \t]*(?:g|o)(?:[ \t]+(.*))?$", re.M)
_L_RE = re.compile(r"^[ \t]*l[ \t]+(.*)$", re.M)


class FormatError(ValueError):
    """A file that cannot be read; the message is one line naming the file and the problem."""


def _fmt_rows(arr: np.ndarray, prefix: str, fmt: str) -> str:
    """Format rows as ``prefix + fmt % row + newline`` in one C-level ``%`` call (much faster than savetxt)."""
    if len(arr) == 0:
        return ""
    line = prefix + fmt + "\n"
    return (line * len(arr)) % tuple(arr.ravel().tolist())


def garment_to_obj(g: Garment) -> str:
    """Serialise a garment in the GarmageSet OBJ convention (millimetres, 1-based indices)."""
    out = [f"# garment {g.id}\n", "# units: millimetres; v/vt/vn share one index; vt = 2D pattern; l = stitch\n"]
    verts = np.concatenate([p.xyz for p in g.panels]) * MM
    uvs = np.concatenate([p.uv for p in g.panels]) * MM
    norms = np.concatenate([vertex_normals(p.xyz, p.faces) for p in g.panels])
    out.append(_fmt_rows(verts, "v ", "%.6f %.6f %.6f"))
    out.append(_fmt_rows(uvs, "vt ", "%.6f %.6f"))
    out.append(_fmt_rows(norms, "vn ", "%.6f %.6f %.6f"))
    off = g.panel_offsets()
    for i, p in enumerate(g.panels):
        out.append(f"g {p.id}\n")
        f = p.faces + off[i] + 1
        trip = np.repeat(f, 3, axis=1)  # v/vt/vn share the index
        out.append(_fmt_rows(trip, "f ", "%d/%d/%d %d/%d/%d %d/%d/%d"))
    if len(g.stitches):
        out.append(_fmt_rows(g.global_stitches() + 1, "l ", "%d %d"))
    return "".join(out)


def _floats(bodies: list[str], width: int, path: str, kind: str) -> np.ndarray:
    """Parse ``kind`` lines given without their tag; the first ``width`` numbers of each line count."""
    if not bodies:
        return np.zeros((0, width))
    try:  # fast path: exactly `width` numbers on every line
        flat = np.array(" ".join(bodies).split(), dtype=np.float64)
        if flat.size == len(bodies) * width:
            return flat.reshape(-1, width)
    except ValueError:
        pass
    rows = [b.split()[:width] for b in bodies]
    bad = next((i for i, r in enumerate(rows) if len(r) != width or not _all_float(r)), None)
    if bad is not None:
        raise FormatError(f"{path}: malformed '{kind}' line (needs {width} numbers): "
                          f"{(kind + ' ' + bodies[bad].strip())[:60]!r}")
    return np.array(rows, dtype=np.float64)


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


def _fast_faces(bodies: list[str], nv: int, nvt: int) -> np.ndarray | None:
    """(f, 3, 2) (v, vt) indices when every face is a triangle with positive, in-range, uniform indices.

    ``bodies`` are the ``f`` lines without their tag. Returns None when the fast path does not apply; the
    general parser then handles (or reports) the faces.
    """
    first = bodies[0].split()
    if len(first) != 3:
        return None
    k = first[0].count("/") + 1
    body = " ".join(bodies)
    if "//" in body or "-" in body or k > 3 or body.count("/") != len(bodies) * 3 * (k - 1):
        return None
    try:
        arr = np.array(body.replace("/", " ").split(), dtype=np.int64)
    except (ValueError, OverflowError):
        return None
    if arr.size != len(bodies) * 3 * k:
        return None
    arr = arr.reshape(-1, 3, k) - 1
    v = arr[..., 0]
    t = arr[..., 1] if k >= 2 else v
    if v.min() < 0 or v.max() >= nv or t.min() < 0 or t.max() >= nvt:
        return None
    return np.stack([v, t], axis=-1)


def _fast_pairs(bodies: list[str], nv: int) -> np.ndarray | None:
    """(m, 2) 0-based vertex pairs when every ``l`` line holds exactly two positive in-range indices."""
    if not bodies:
        return np.zeros((0, 2), np.int64)
    body = " ".join(bodies)
    if "/" in body or "-" in body:
        return None
    try:
        arr = np.array(body.split(), dtype=np.int64)
    except (ValueError, OverflowError):
        return None
    if arr.size != 2 * len(bodies) or arr.min() < 1 or arr.max() > nv:
        return None
    return arr.reshape(-1, 2) - 1


def _check_stitch_pairs(pv: np.ndarray, text: str, path: str, line_of) -> None:
    """FormatError naming the ``l`` line of the first self-stitch or repeated stitch (either order).

    ``pv`` : (m, 2) int64 0-based vertex pairs in file order (polylines already split into pairs)."""
    self_ = pv[:, 0] == pv[:, 1]
    srt = np.sort(pv, axis=1)
    _, first, inv = np.unique(srt, axis=0, return_index=True, return_inverse=True)
    dup = first[inv.reshape(-1)] != np.arange(len(pv))
    bad = self_ | dup
    if not bad.any():
        return
    k = int(np.argmax(bad))
    # map pair k back to its l line: pairs per line = tokens - 1
    lines = [(m.start(), len(m.group(1).split())) for m in _L_RE.finditer(text)]
    ends = np.cumsum([max(0, n - 1) for _, n in lines])
    li = int(np.searchsorted(ends, k, side="right"))
    lineno = line_of(lines[min(li, len(lines) - 1)][0])
    i, j = (int(x) + 1 for x in pv[k])
    if self_[k]:
        raise FormatError(f"{path}:{lineno}: stitch joins vertex {i} to itself")
    raise FormatError(f"{path}:{lineno}: duplicate stitch {i} {j} (the same pair is stitched twice)")


def parse_obj(text: str, path: str, garment_id: str, meta: GarmentMeta | None = None,
              max_panels: int = 32) -> Garment:
    """Parse GarmageSet OBJ text into a :class:`Garment` (panels in file order, labels ``unknown``)."""
    # Bulk extraction with regular expressions (C speed); per-line Python only on the slow path.
    v_lines = _V_RE.findall(text)
    vt_lines = _VT_RE.findall(text)
    heads = list(_G_RE.finditer(text))
    bounds = [0] + [m.start() for m in heads] + [len(text)]
    names = ["panel_0"] + [(m.group(1) or "").strip() or f"panel_{k + 1}" for k, m in enumerate(heads)]
    order: list[str] = []
    chunks: dict[str, list[tuple[int, str]]] = {}
    for name, a, b in zip(names, bounds[:-1], bounds[1:]):
        if name not in chunks:
            chunks[name] = []
            order.append(name)
        chunks[name].append((a, text[a:b]))
    groups: list[tuple[str, list[str], list[tuple[int, str]]]] = []
    for name in order:
        bodies = [b for _, chunk in chunks[name] for b in _F_RE.findall(chunk)]
        groups.append((name, bodies, chunks[name]))
    l_bodies = _L_RE.findall(text)
    # character offset -> 1-based line number, for messages (built only when needed)
    newlines: list[int] = []

    def line_of(pos: int) -> int:
        if not newlines:
            newlines.extend(m.start() for m in re.finditer("\n", text))
            newlines.append(len(text) + 1)
        return bisect.bisect_left(newlines, pos) + 1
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
    for name, bodies, group_chunks in groups:
        fast = _fast_faces(bodies, nv, len(VT))
        if fast is not None:
            panels_pairs.append(fast)
            continue
        tris = []
        flines = [(a + m.start(), m.group(1)) for a, chunk in group_chunks for m in _F_RE.finditer(chunk)]
        for pos, s in flines:
            lineno = line_of(pos)
            toks = s.split()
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
    for pi, ((name, _, _), tri) in enumerate(zip(groups, panels_pairs)):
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

    pv = _fast_pairs(l_bodies, nv)
    if pv is None:  # general path: polylines, negative indices, or an error to report with its line
        pairs = []
        for m in _L_RE.finditer(text):
            lineno = line_of(m.start())
            idx = [_index(t.split("/")[0], nv, path, lineno) for t in m.group(1).split()]
            if len(idx) < 2:
                raise FormatError(f"{path}:{lineno}: stitch line needs two vertices")
            pairs.extend(zip(idx[:-1], idx[1:]))
        pv = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pv):
        _check_stitch_pairs(pv, text, path, line_of)
        if (owner[pv] < 0).any():
            bad = int(pv[owner[pv] < 0][0])
            raise FormatError(f"{path}: stitch names vertex {bad + 1}, which no face uses")
        st = np.stack([owner[pv], local[pv]], axis=-1)  # (m, 2, 2)
    else:
        st = np.zeros((0, 2, 2), np.int64)
    try:
        return Garment(garment_id, tuple(panels), st, meta or GarmentMeta(), max_panels)
    except GarmentError as e:
        raise FormatError(f"{path}: {e}") from None


def read_obj(path: str | os.PathLike, max_panels: int = 32) -> Garment:
    """Read a GarmageSet OBJ; a sidecar ``<stem>.json`` beside it supplies labels, warp and metadata."""
    from garmage.io import sidecar

    from garmage.io.safe import read_text

    path = Path(path)
    text = read_text(path, errors="replace")
    g = parse_obj(text, str(path), path.stem, max_panels=max_panels)
    side = path.with_suffix(".json")
    if os.path.lexists(side):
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
