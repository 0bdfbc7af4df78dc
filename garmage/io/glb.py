"""GarmageSet GLB / glTF garments (the format of the GarmageSet project page samples).

What a GarmageSet GLB holds (measured on ``00005.glb``, 5 cloth pieces, 877 KB binary chunk):

* node tree ``Root > ClothPiece > Fabric_0 > ClothPiece_k > (unnamed node, mesh k, identity matrix)``;
  one glTF mesh per cloth piece, material ``0``, no textures, no stitches, no labels;
* per mesh, every primitive indexes one shared POSITION / NORMAL / TEXCOORD_0 accessor set (float32,
  uint32 indices, triangles). POSITION is in millimetres (the garment spans y = 1217..1487 mm above the
  feet); TEXCOORD_0 is the 2D sewing pattern in millimetres, not normalised texture coordinates;
* primitive 0 and primitive 1 are the two faces of the cloth: separate vertex copies with *identical*
  UVs, the same triangles with opposite winding, offset by exactly 0.5 mm along the normal (the cloth
  thickness), normals opposite. In every piece of the sample the first one faces away from the body;
* the remaining primitives (4 to 8 per piece, 8 to 432 triangles each; more triangles than the surface
  itself on the 2 mm wide straps) are rim strips closing the shell along the piece outline, one per
  outline segment: 6 vertex rows (the middle row duplicated, so each strip is two index-connected halves)
  across a half circle of diameter 0.5 mm. They are *not* degenerate in UV: each strip is unrolled
  isometrically into a 0.77 mm wide band just outside the pattern outline (rim UV area ~ 3D area).
  Their vertices lie within 0.36 mm of the surface vertices; a third coincide with outline vertices of
  one face in position and uv, half in position;
* each surface layer alone is one connected disc (one boundary loop) with no duplicate (position, uv)
  vertices; the duplicates of the file come from the rim strips;
* 2D/3D area: per-triangle ratio medians 0.76 (back band), 0.86-0.88 (front pieces) and 0.94 (straps):
  the draped garment is stretched, anisotropically (per-triangle singular values ~1.37 along u and
  ~0.97 along v on the band), which is strain, not a unit error: in millimetres the ratio is ~1, in any
  other unit it is off by 10^2 or more;
* handedness: the outward-facing layer is clockwise in the raw UVs and the raw v axis points *down* the
  body (dv/dy ~ -0.93 on the body pieces): the exporter applied glTF's ``v' = 1 - v`` flip. With
  ``v = 1 - v'`` the outward-facing layer is counter-clockwise in uv (the pattern seen from the outside
  of the fabric, as CAD tools draw it) and the pieces stand upright.

How :func:`read_glb` turns a mesh into one panel (nothing hard-codes counts, names or primitive order):

1. every node instance of a mesh in the scene is one cloth piece; node transforms (matrix or TRS) are
   composed down the hierarchy and applied to POSITION (winding reversed under a mirroring transform);
   triangle strips and fans are converted to triangles, points and lines are skipped, and so are
   primitives without TEXCOORD_0 (a :class:`FormatError` when no triangle primitive has one);
2. units: POSITION is read as millimetres when the scene is larger than 10 units (metres otherwise, as
   glTF specifies); TEXCOORD_0 takes the unit among mm, cm, inch and m whose median per-triangle
   2D/3D area ratio is closest to 1 (the position unit whenever its ratio is within 1/4..4); a
   :class:`FormatError` is raised when no unit gets within 1/4..4 (normalised texture coordinates);
3. each primitive's triangles are split into *units*: index-connected sets of triangles with the same
   UV winding. A unit whose UV area is under 1 % of its 3D area is a degenerate rim and dropped;
4. **layer selection**: units are visited outward-facing first (the sign of the flux
   ``sum(n_f . (c_f - c))`` of the area-weighted face normals through the piece centroid ``c``), larger
   UV area first; a unit more than half of whose UV area lies inside the UV footprint of the units kept
   so far is a second layer of the cloth and dropped; units covering new UV regions are kept and merged;
5. **rims**: the reference surface is the layer units (kept and dropped), or for a single-layer piece its
   largest unit. With two layers the separation ``t`` is measured (median distance of the dropped
   layer's vertices to the kept layer's; 0.5 mm in the sample) and the reach is ``1.5 t``; without a
   second layer the reach is 0.2 median edge lengths. A kept non-reference unit with at least 90 % of its
   vertices within the reach of reference vertices in 3D is a rim strip and dropped (a genuine second
   region only touches the surface along one edge, its interior vertices are an edge length away);
6. the V flip is decided once per garment by an area/flux-weighted vote of the kept units (outward
   facing and counter-clockwise in uv agree -> no flip; they disagree -> ``v = 1 - v``; no signal ->
   flip, as this exporter does); uv is then converted to metres;
7. kept triangles are welded on (position, uv) rounded to 10 um, triangles with repeated vertices,
   duplicate triangles and zero UV area are dropped, clockwise triangles are reoriented, and the vertices
   are compacted to those referenced; a piece left with under 1 mm^2 is skipped.

Panels are named after the mesh's node, else after a parent that wraps only that node
(``ClothPiece_k``), else the mesh name, else ``mesh_<k>`` (made unique with ``_2``, ``_3``...). Labels are
``unknown``, the garment category ``unknown``, ``meta.source = "glb:<file name>"``, no stitches.
"""

from __future__ import annotations

import base64
import binascii
import os
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from garmage.garment import MIN_PANEL_AREA, Garment, GarmentError, GarmentMeta, Panel
from garmage.io.obj import FormatError
from garmage.io.safe import confined_path, read_bytes
from garmage.mesh import compact, triangle_areas_2d, triangle_areas_3d

try:  # optional at import time so that the message stays a FormatError if it is missing
    import pygltflib
except ImportError:  # pragma: no cover - pygltflib is a declared dependency
    pygltflib = None

__all__ = ["read_glb"]

_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_UNSUPPORTED_EXT = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression")
_TRIANGLE_MODES = (4, 5, 6)  # TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN
#: Candidate TEXCOORD_0 units, metres per unit, in order of preference.
_UV_UNITS = {"mm": 1e-3, "cm": 1e-2, "inch": 0.0254, "m": 1.0}
#: A scene larger than this (in file units) is in millimetres.
_MM_SCENE_SIZE = 10.0
#: Welding tolerance on positions and uv, metres.
WELD_TOL = 1e-5
#: A unit more than this fraction of whose UV area lies in the kept footprint is a second layer.
LAYER_OVERLAP = 0.5
#: Units with UV area below this fraction of their 3D area are degenerate rims.
DEGENERATE_UV = 0.01
#: A unit is a rim strip when this fraction of its vertices lies within RIM_REACH * thickness of a layer.
RIM_FRACTION = 0.9
RIM_REACH = 1.5
#: Without a measurable thickness (single-layer piece) the reach is this fraction of the median edge.
RIM_EDGE = 0.2


# ---------------------------------------------------------------------------------------------------------
# Reading the file


def _one_line(e: BaseException) -> str:
    s = " ".join(str(e).split())
    return (s[:200] + "...") if len(s) > 200 else s


class _File:
    """A loaded glTF with its buffers and decoded accessors (cached)."""

    def __init__(self, path: Path):
        self.path = path
        self.where = str(path)
        data = read_bytes(path)
        if pygltflib is None:  # pragma: no cover
            raise FormatError(f"{path}: reading glTF needs the 'pygltflib' package")
        self.gltf = self._parse(data)
        self._buffers: dict[int, bytes] = {}
        self._accessors: dict[int, np.ndarray] = {}
        required = set(self.gltf.extensionsRequired or [])
        bad = sorted(required.intersection(_UNSUPPORTED_EXT))
        if bad:
            raise FormatError(f"{path}: requires unsupported glTF extension {bad[0]}")

    def _parse(self, data: bytes):
        p = self.where
        if len(data) == 0:
            raise FormatError(f"{p}: empty file")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if data[:4] == b"glTF":
                if len(data) < 20:
                    raise FormatError(f"{p}: truncated GLB ({len(data)} bytes)")
                _, declared = struct.unpack("<II", data[4:12])
                if declared > len(data):
                    raise FormatError(f"{p}: truncated GLB: header says {declared} bytes, file has {len(data)}")
                try:
                    g = pygltflib.GLTF2.load_from_bytes(data)
                except (ValueError, KeyError, TypeError, AttributeError, struct.error, OSError,
                        UnicodeDecodeError) as e:
                    raise FormatError(f"{p}: corrupt GLB ({type(e).__name__}: {_one_line(e)})") from None
            else:
                try:
                    text = data.decode("utf-8-sig")
                except UnicodeDecodeError:
                    raise FormatError(f"{p}: not a glTF file (neither GLB magic 'glTF' nor UTF-8 JSON)") from None
                try:
                    g = pygltflib.GLTF2.from_json(text, infer_missing=True)
                except (ValueError, KeyError, TypeError, AttributeError) as e:
                    raise FormatError(f"{p}: not valid glTF JSON ({type(e).__name__}: {_one_line(e)})") from None
        if g is None or not isinstance(g, pygltflib.GLTF2):
            raise FormatError(f"{p}: GLB without a JSON chunk")
        return g

    # -- buffers and accessors ------------------------------------------------------------------------
    def buffer(self, k: int) -> bytes:
        if k in self._buffers:
            return self._buffers[k]
        p = self.where
        bufs = self.gltf.buffers or []
        if not 0 <= k < len(bufs):
            raise FormatError(f"{p}: buffer {k} does not exist ({len(bufs)} buffers)")
        b = bufs[k]
        uri = b.uri
        if uri is None or uri == "":
            data = self.gltf.binary_blob() if k == 0 else None
            if data is None:
                raise FormatError(f"{p}: buffer {k} has no uri and there is no GLB binary chunk")
        elif uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            try:
                data = base64.b64decode(payload, validate=False) if head.endswith(";base64") else \
                    unquote(payload).encode("latin-1")
            except (binascii.Error, ValueError) as e:
                raise FormatError(f"{p}: buffer {k} has a bad data URI ({_one_line(e)})") from None
        else:
            ext = confined_path(self.path.parent, unquote(uri), f"{p}: buffer {k}")
            try:
                data = read_bytes(ext)
            except FormatError as e:
                why = str(e).removeprefix(f"{ext}: ")
                raise FormatError(f"{p}: buffer {k} file {uri!r} cannot be read ({why})") from None
        length = b.byteLength or 0
        if len(data) < length:
            raise FormatError(f"{p}: truncated: buffer {k} holds {len(data)} of its {length} bytes")
        self._buffers[k] = data
        return data

    def accessor(self, i: int, what: str) -> np.ndarray:
        """Accessor ``i`` as a ``(count, ncomp)`` array: float64 for float / normalized data, else int64."""
        if i in self._accessors:
            return self._accessors[i]
        p = self.where
        accs = self.gltf.accessors or []
        if not isinstance(i, int) or not 0 <= i < len(accs):
            raise FormatError(f"{p}: {what} names accessor {i}, file has {len(accs)}")
        a = accs[i]
        if a.sparse is not None:
            raise FormatError(f"{p}: {what} uses sparse accessor {i}; sparse accessors are unsupported")
        if a.componentType not in _DTYPES or a.type not in _NCOMP:
            raise FormatError(f"{p}: accessor {i} has unknown type {a.type}/{a.componentType}")
        dtype = np.dtype(_DTYPES[a.componentType])
        nc = _NCOMP[a.type]
        count = int(a.count or 0)
        if a.bufferView is None:
            raw = np.zeros((count, nc), dtype)
        else:
            bvs = self.gltf.bufferViews or []
            if not 0 <= a.bufferView < len(bvs):
                raise FormatError(f"{p}: accessor {i} names bufferView {a.bufferView}, file has {len(bvs)}")
            bv = bvs[a.bufferView]
            buf = self.buffer(bv.buffer)
            elem = dtype.itemsize * nc
            stride = bv.byteStride or elem
            aoff, voff = int(a.byteOffset or 0), int(bv.byteOffset or 0)
            need = aoff + ((count - 1) * stride + elem if count else 0)
            if need > bv.byteLength or voff + bv.byteLength > len(buf):
                raise FormatError(f"{p}: truncated or corrupt: accessor {i} reads past the end of its data")
            raw = np.ndarray((count, nc), dtype, buffer=buf, offset=voff + aoff, strides=(stride, dtype.itemsize))
        if a.normalized and a.componentType in _NORM:
            out = raw.astype(np.float64) / _NORM[a.componentType]
            if dtype.kind == "i":
                out = np.maximum(out, -1.0)
        elif dtype.kind == "f":
            out = raw.astype(np.float64)
        else:
            out = raw.astype(np.int64)
        self._accessors[i] = out
        return out


# ---------------------------------------------------------------------------------------------------------
# Scene graph


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = (float(c) for c in q)
    n = x * x + y * y + z * z + w * w
    if n < 1e-20:
        return np.eye(3)
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


def _local_matrix(node) -> np.ndarray:
    """A node's local 4x4 transform (``matrix`` is column-major; else ``T * R * S``)."""
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    r = _quat_matrix(node.rotation) if node.rotation is not None and len(node.rotation) == 4 else np.eye(3)
    s = np.asarray(node.scale, np.float64) if node.scale is not None and len(node.scale) == 3 else np.ones(3)
    m[:3, :3] = r * s[None, :]
    if node.translation is not None and len(node.translation) == 3:
        m[:3, 3] = np.asarray(node.translation, np.float64)
    return m


def _instances(f: _File) -> list[tuple[int | None, int, np.ndarray]]:
    """``(node, mesh, world matrix)`` for every mesh instance of the scene (all meshes when no node has one)."""
    g = f.gltf
    nodes = g.nodes or []
    meshes = g.meshes or []
    children_of = [list(n.children or []) for n in nodes]
    if g.scenes:
        si = g.scene if g.scene is not None and 0 <= g.scene < len(g.scenes) else 0
        roots = list(g.scenes[si].nodes or [])
    else:
        has_parent = {c for ch in children_of for c in ch}
        roots = [i for i in range(len(nodes)) if i not in has_parent]
    out: list[tuple[int | None, int, np.ndarray]] = []
    seen: set[int] = set()
    stack = [(r, np.eye(4)) for r in reversed(roots)]
    while stack:
        ni, parent = stack.pop()
        if not isinstance(ni, int) or not 0 <= ni < len(nodes):
            raise FormatError(f"{f.where}: scene names node {ni}, file has {len(nodes)}")
        if ni in seen:
            continue  # a node reached twice (cycle or shared child) is read once
        seen.add(ni)
        world = parent @ _local_matrix(nodes[ni])
        if nodes[ni].mesh is not None:
            if not 0 <= nodes[ni].mesh < len(meshes):
                raise FormatError(f"{f.where}: node {ni} names mesh {nodes[ni].mesh}, file has {len(meshes)}")
            out.append((ni, nodes[ni].mesh, world))
        stack.extend((c, world) for c in reversed(children_of[ni]))
    if not out:
        out = [(None, k, np.eye(4)) for k in range(len(meshes))]
    return out


def _piece_name(g, node: int | None, mesh: int) -> str:
    nodes = g.nodes or []
    if node is not None:
        if nodes[node].name:
            return str(nodes[node].name)
        parents = [i for i, n in enumerate(nodes) if node in (n.children or [])]
        if len(parents) == 1 and len(nodes[parents[0]].children or []) == 1 and nodes[parents[0]].name:
            return str(nodes[parents[0]].name)
    name = g.meshes[mesh].name
    return str(name) if name not in (None, "") else f"mesh_{mesh}"


# ---------------------------------------------------------------------------------------------------------
# Geometry helpers (vectorised numpy)


def _triangulate(idx: np.ndarray, mode: int) -> np.ndarray:
    """Indices of a TRIANGLES / TRIANGLE_STRIP / TRIANGLE_FAN primitive -> ``(f, 3)`` triangles."""
    if mode == 4:
        n = len(idx) - len(idx) % 3
        return idx[:n].reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:  # strip: triangle k is (k, k+1+k%2, k+2-k%2)
        return np.stack([idx[k], idx[k + 1 + k % 2], idx[k + 2 - k % 2]], axis=1)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1)  # fan


def _signed_uv(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def _components(faces: np.ndarray, n: int) -> np.ndarray:
    """Connected component label of every vertex (edges of ``faces``); labels are the smallest vertex id."""
    parent = np.arange(n)
    if len(faces) == 0:
        return parent
    u = np.concatenate([faces[:, 0], faces[:, 1]])
    v = np.concatenate([faces[:, 1], faces[:, 2]])
    while True:
        pu, pv = parent[u], parent[v]
        lo, hi = np.minimum(pu, pv), np.maximum(pu, pv)
        diff = lo != hi
        if not diff.any():
            return parent
        np.minimum.at(parent, hi[diff], lo[diff])  # hook roots onto smaller roots
        while True:  # full path compression
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            parent = pp


def _locate(points: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point-in-triangle pairs ``(point_index, triangle_index)``; ``points (m, 2)``, ``tri (f, 3, 2)``.

    Triangles are bucketed on a uniform grid (cell = half the median triangle extent), each point is
    tested against the triangles of its cell; degenerate triangles contain nothing; edges count as inside.
    """
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(points) == 0 or len(tri) == 0:
        return empty
    A, B, C = (np.ascontiguousarray(tri[:, k]) for k in range(3))
    lo = np.minimum(np.minimum(A, B), C)
    hi = np.maximum(np.maximum(A, B), C)
    ext = hi - lo
    h = 0.5 * float(np.median(np.maximum(ext[:, 0], ext[:, 1])))
    if not np.isfinite(h) or h <= 0:
        return empty
    origin = lo.min(axis=0)
    for _ in range(8):
        i0 = np.floor((lo - origin) / h).astype(np.int64)
        i1 = np.floor((hi - origin) / h).astype(np.int64)
        span = i1 - i0 + 1
        ncell = span[:, 0] * span[:, 1]
        total = int(ncell.sum())
        if total <= 4_000_000:
            break
        h *= np.sqrt(total / 2_000_000)  # a few huge triangles: coarser cells
    ny = int(i1[:, 1].max()) + 1
    tid = np.repeat(np.arange(len(tri)), ncell)
    k = np.arange(total) - np.repeat(np.cumsum(ncell) - ncell, ncell)
    w = span[tid, 0]
    key = (i0[tid, 0] + k % w) * ny + (i0[tid, 1] + k // w)
    order = np.argsort(key, kind="stable")
    key, tid = key[order], tid[order]
    pc = np.floor((points - origin) / h).astype(np.int64)
    ok = (pc[:, 1] >= 0) & (pc[:, 1] < ny) & (pc[:, 0] >= 0)
    pkey = np.where(ok, pc[:, 0] * ny + pc[:, 1], -1)
    start = np.searchsorted(key, pkey, "left")
    cnt = np.where(ok, np.searchsorted(key, pkey, "right") - start, 0)
    pi = np.repeat(np.arange(len(points)), cnt)
    off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    ti = tid[np.repeat(start, cnt) + off]
    px, py = points[pi, 0], points[pi, 1]
    ax, ay, bx, by, cx, cy = A[ti, 0], A[ti, 1], B[ti, 0], B[ti, 1], C[ti, 0], C[ti, 1]
    d = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    s1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    s2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    s3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    sgn = np.sign(d)
    eps = -1e-9 * np.abs(d)
    inside = (d != 0) & (s1 * sgn >= eps) & (s2 * sgn >= eps) & (s3 * sgn >= eps)
    return pi[inside], ti[inside]


def _near(query: np.ndarray, ref: np.ndarray, radius: float) -> np.ndarray:
    """Distance from each query point to its nearest ``ref`` point, ``inf`` when none is within ``radius``.

    Exact within ``radius``: ``ref`` is bucketed on a grid of cell ``radius`` and each query point looks
    at the 27 cells around its own.
    """
    out = np.full(len(query), np.inf)
    if len(query) == 0 or len(ref) == 0 or not radius > 0:
        return out
    origin = np.minimum(query.min(0), ref.min(0))
    extent = float(np.max(np.maximum(query.max(0), ref.max(0)) - origin))
    h = max(float(radius), extent * 1e-6)  # keeps the cell keys within int64
    rc = np.floor((ref - origin) / h).astype(np.int64) + 1
    qc = np.floor((query - origin) / h).astype(np.int64) + 1
    dims = np.maximum(rc.max(0), qc.max(0)) + 2

    def key(c: np.ndarray) -> np.ndarray:
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]

    rk = key(rc)
    order = np.argsort(rk, kind="stable")
    rk, rs = rk[order], ref[order]
    for off in np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3):
        k = key(qc + off)
        start = np.searchsorted(rk, k, "left")
        cnt = np.searchsorted(rk, k, "right") - start
        if not cnt.any():
            continue
        qi = np.repeat(np.arange(len(query)), cnt)
        ri = np.repeat(start, cnt) + np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        d = np.linalg.norm(query[qi] - rs[ri], axis=1)
        np.minimum.at(out, qi, d)
    out[out > radius] = np.inf
    return out


# ---------------------------------------------------------------------------------------------------------
# Pieces


@dataclass
class _Piece:
    """One mesh instance: vertices in file units (world transform applied) and triangles per primitive."""

    name: str
    xyz: np.ndarray
    uv: np.ndarray
    faces: np.ndarray  # (f, 3) into xyz/uv
    prim: np.ndarray  # (f,) primitive index of each face
    keep: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (f,) kept faces
    vote: float = 0.0  # outward flux x uv winding sign of the kept units
    stats: dict = field(default_factory=dict)


def _read_piece(f: _File, node: int | None, mesh_i: int, world: np.ndarray) -> _Piece | None:
    g = f.gltf
    mesh = g.meshes[mesh_i]
    p = f.where
    sources: dict[tuple[int, int], int] = {}
    xyz_parts: list[np.ndarray] = []
    uv_parts: list[np.ndarray] = []
    faces_parts: list[np.ndarray] = []
    prim_parts: list[np.ndarray] = []
    n = 0
    for j, prim in enumerate(mesh.primitives or []):
        what = f"mesh {mesh_i} primitive {j}"
        if prim.extensions and any(e in prim.extensions for e in _UNSUPPORTED_EXT):
            raise FormatError(f"{p}: {what} is compressed ({', '.join(prim.extensions)}), which is unsupported")
        mode = 4 if prim.mode is None else int(prim.mode)
        if mode not in _TRIANGLE_MODES:
            continue  # points / lines carry no cloth surface
        att = prim.attributes
        pos_i = getattr(att, "POSITION", None) if att is not None else None
        uv_i = getattr(att, "TEXCOORD_0", None) if att is not None else None
        if pos_i is None:
            raise FormatError(f"{p}: {what} has no POSITION")
        if uv_i is None:
            continue  # not a pattern piece (e.g. a button); the file fails if nothing has TEXCOORD_0
        key = (int(pos_i), int(uv_i))
        if key not in sources:
            pos = f.accessor(pos_i, f"{what} POSITION")
            uv = f.accessor(uv_i, f"{what} TEXCOORD_0")
            if pos.shape[1] != 3 or uv.shape[1] != 2:
                raise FormatError(f"{p}: {what}: POSITION must be VEC3 and TEXCOORD_0 VEC2")
            if len(pos) != len(uv):
                raise FormatError(f"{p}: {what}: POSITION has {len(pos)} vertices, TEXCOORD_0 {len(uv)}")
            sources[key] = n
            xyz_parts.append(pos @ world[:3, :3].T + world[:3, 3])
            uv_parts.append(uv)
            n += len(pos)
        base = sources[key]
        nv = len(f.accessor(pos_i, what))
        if prim.indices is None:
            idx = np.arange(nv, dtype=np.int64)
        else:
            idx = f.accessor(prim.indices, f"{what} indices")
            if idx.shape[1] != 1 or idx.dtype.kind != "i":
                raise FormatError(f"{p}: {what}: indices must be unsigned integer scalars")
            idx = idx[:, 0]
            if len(idx) and (idx.min() < 0 or idx.max() >= nv):
                raise FormatError(f"{p}: {what}: index {int(idx.max())} out of range (vertex count {nv})")
        tri = _triangulate(idx, mode)
        if np.linalg.det(world[:3, :3]) < 0:
            tri = tri[:, [0, 2, 1]]  # a mirroring transform reverses the front-face winding
        faces_parts.append(tri + base)
        prim_parts.append(np.full(len(tri), j, np.int64))
    if not faces_parts or sum(len(x) for x in faces_parts) == 0:
        return None
    xyz, uv = np.concatenate(xyz_parts), np.concatenate(uv_parts)
    if not (np.isfinite(xyz).all() and np.isfinite(uv).all()):
        raise FormatError(f"{p}: mesh {mesh_i} has non-finite POSITION or TEXCOORD_0 values")
    return _Piece(_piece_name(g, node, mesh_i), xyz, uv, np.concatenate(faces_parts), np.concatenate(prim_parts))


def _select_layers(pc: _Piece, uv_over_xyz: float) -> None:
    """Decide which faces of a piece form its single surface layer (sets ``pc.keep``, ``pc.vote``).

    ``uv_over_xyz`` is (metres per uv unit / metres per position unit)**2, to compare areas.
    """
    faces, xyz, uv = pc.faces, pc.xyz, pc.uv
    sa = _signed_uv(uv, faces)
    a2 = np.abs(sa)
    fn = 0.5 * np.cross(xyz[faces[:, 1]] - xyz[faces[:, 0]], xyz[faces[:, 2]] - xyz[faces[:, 0]])
    a3 = np.linalg.norm(fn, axis=1)
    cf = xyz[faces].mean(axis=1)
    centre = (cf * a3[:, None]).sum(0) / max(a3.sum(), 1e-300)
    flux_f = (fn * (cf - centre)).sum(1)

    # Units: index-connected triangles of one primitive with one UV winding.
    group = pc.prim * 3 + (np.sign(sa).astype(np.int64) + 1)
    gkey = group[:, None] * len(xyz) + faces  # (f, 3) group-local vertex ids
    uniq, inv = np.unique(gkey.reshape(-1), return_inverse=True)
    lab = _components(inv.reshape(-1, 3), len(uniq))
    _, unit = np.unique(lab[inv.reshape(-1, 3)[:, 0]], return_inverse=True)
    unit = unit.reshape(-1)
    nu = int(unit.max()) + 1
    u_a2 = np.bincount(unit, a2, nu)
    u_a3 = np.bincount(unit, a3, nu)
    u_sa = np.bincount(unit, sa, nu)
    u_flux = np.bincount(unit, flux_f, nu)

    degenerate = u_a2 * uv_over_xyz < DEGENERATE_UV * u_a3
    cand = ~degenerate
    # Which faces' UV centroids fall inside which other faces (other units, non-degenerate ones).
    cfaces = np.flatnonzero(cand[unit])
    pi, ti = _locate(uv[faces[cfaces]].mean(axis=1), uv[faces[cfaces]])
    fi, gi = cfaces[pi], cfaces[ti]
    other = unit[fi] != unit[gi]
    fi, gi = fi[other], gi[other]

    order = sorted(np.flatnonzero(cand), key=lambda k: (u_flux[k] <= 0, -u_a2[k]))
    kept = np.zeros(nu, bool)
    dropped = np.zeros(nu, bool)
    twin = np.zeros(nu, bool)
    for k in order:
        sel = unit[fi] == k
        hit = sel & kept[unit[gi]]
        if hit.any():
            cov_faces = np.unique(fi[hit])
            if a2[cov_faces].sum() > LAYER_OVERLAP * u_a2[k]:
                dropped[k] = True
                twin[k] = True
                twin[np.unique(unit[gi[hit]])] = True
                continue
        kept[k] = True

    # Rim strips: kept non-layer units hugging the surface within the cloth thickness.
    rim = degenerate.copy()
    thickness = None
    if twin.any():
        ref = twin  # the surface layers (kept and dropped)
    elif kept.sum() > 1:
        ref = np.zeros(nu, bool)
        ref[int(np.argmax(np.where(kept, u_a2, -1.0)))] = True  # single-layer piece: its largest unit
    else:
        ref = None
    if ref is not None:
        e = xyz[faces[(ref & kept)[unit]]]
        edge = float(np.median(np.linalg.norm(e - np.roll(e, 1, axis=1), axis=2)))
        reach = RIM_EDGE * edge
        if dropped.any():
            vk = np.unique(faces[(ref & kept)[unit]])
            vd = np.unique(faces[dropped[unit]])
            d = _near(xyz[vd], xyz[vk], 0.25 * edge)
            if np.isfinite(d).any():
                thickness = float(np.median(d[np.isfinite(d)]))
                reach = RIM_REACH * thickness  # zero for coincident layers: no rim then
        cands = kept & ~ref
        fsel = np.flatnonzero(cands[unit])
        if len(fsel) and reach > 0:
            vl = np.unique(faces[ref[unit]])
            uvx = np.unique(np.stack([np.repeat(unit[fsel], 3), faces[fsel].reshape(-1)], 1), axis=0)
            vu, vinv = np.unique(uvx[:, 1], return_inverse=True)
            near = np.isfinite(_near(xyz[vu], xyz[vl], reach))[vinv.reshape(-1)]
            frac = np.bincount(uvx[:, 0], near, nu) / np.maximum(np.bincount(uvx[:, 0], None, nu), 1)
            rim |= cands & (frac >= RIM_FRACTION)
    final = kept & ~rim
    pc.keep = final[unit]
    pc.vote = float((u_flux[final] * np.sign(u_sa[final])).sum())
    pc.stats = {
        "units": nu,
        "kept": int(final.sum()),
        "layers_dropped": int(dropped.sum()),
        "rims": int(rim.sum()),
        "thickness": thickness,
    }


def _finish(pc: _Piece, pos_scale: float, uv_scale: float, flip_v: bool) -> Panel | None:
    faces = pc.faces[pc.keep]
    if len(faces) == 0:
        return None
    xyz = pc.xyz * pos_scale
    uv = pc.uv.copy()
    if flip_v:
        uv[:, 1] = 1.0 - uv[:, 1]
    uv *= uv_scale
    # Weld vertices sharing position and uv (rounded to WELD_TOL).
    used, faces = compact(faces, len(xyz))
    xyz, uv = xyz[used], uv[used]
    q = np.round(np.hstack([xyz, uv]) / WELD_TOL).astype(np.int64)
    _, first, inv = np.unique(q, axis=0, return_index=True, return_inverse=True)
    faces = inv.reshape(-1)[faces]
    xyz, uv = xyz[first], uv[first]
    # Clean: repeated vertices, zero UV area, duplicates (first kept); then orient CCW in uv.
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    sa = _signed_uv(uv, faces)
    faces, sa = faces[np.abs(sa) > 1e-12], sa[np.abs(sa) > 1e-12]
    _, firstf = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    firstf.sort()
    faces, sa = faces[firstf], sa[firstf]
    faces = np.where((sa < 0)[:, None], faces[:, [0, 2, 1]], faces)
    if len(faces) == 0:
        return None
    used, faces = compact(faces, len(xyz))
    uv, xyz = uv[used], xyz[used]
    if min(triangle_areas_2d(uv, faces).sum(), triangle_areas_3d(xyz, faces).sum()) < MIN_PANEL_AREA:
        return None  # a sliver under 1 mm^2 is no cloth piece
    return Panel(id=pc.name, label="unknown", uv=uv, xyz=xyz, faces=faces)


def _uv_scale(pieces: list[_Piece], pos_scale: float, where: str) -> float:
    ratios = []
    for pc in pieces:
        f = pc.faces
        a2 = np.abs(_signed_uv(pc.uv, f))
        a3 = triangle_areas_3d(pc.xyz, f)
        ok = (a3 > 0) & (a2 > 0)
        ratios.append(a2[ok] / a3[ok])
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    if len(r) == 0:
        raise FormatError(f"{where}: no triangle has a non-zero area both in 3D and in TEXCOORD_0")
    r0 = float(np.median(r)) / pos_scale**2  # 2D/3D area ratio for uv in metres per unit = 1
    own = min(_UV_UNITS.values(), key=lambda s: abs(s - pos_scale))
    if 0.25 <= r0 * own**2 <= 4:
        return own
    best = min(_UV_UNITS.values(), key=lambda s: abs(np.log(r0 * s * s)))
    if not 0.25 <= r0 * best**2 <= 4:
        raise FormatError(f"{where}: TEXCOORD_0 is not a sewing pattern: the median 2D/3D triangle area "
                          f"ratio is {r0 * pos_scale**2:.3g} in file units and no length unit brings it near 1 "
                          "(normalised texture coordinates?)")
    return best


def read_glb(path: str | os.PathLike, max_panels: int = 32) -> Garment:
    """Read a GarmageSet GLB (or ``.gltf``) garment: one panel per cloth piece, in metres.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.glb`` file (or a ``.gltf`` with embedded, data-URI or external buffers).
    max_panels : int
        Validation limit on the number of panels.

    Returns
    -------
    Garment
        Id = the file stem; panels named after the pieces' nodes, label ``unknown``; category ``unknown``;
        ``meta.source = "glb:<file name>"``; no stitches. Each panel is one surface layer of its piece (see
        the module docstring for the selection rule), ``uv`` is the sewing pattern in metres with
        counter-clockwise triangles, ``xyz`` the draped piece in metres (Y up).

    Raises
    ------
    FormatError
        With a one-line message starting with the file path: unreadable, truncated or corrupt file, no
        meshes, no TEXCOORD_0, sparse accessors or compression extensions, a TEXCOORD_0 that is not a
        sewing pattern, or a garment that fails validation.
    """
    path = Path(path)
    where = str(path)
    try:
        return _read(path, where, max_panels)
    except FormatError:
        raise
    except GarmentError as e:
        raise FormatError(f"{where}: {_one_line(e)}") from None
    except Exception as e:  # corrupt data that slipped past the explicit checks: still one line
        raise FormatError(f"{where}: malformed glTF ({type(e).__name__}: {_one_line(e)})") from None


def _read(path: Path, where: str, max_panels: int) -> Garment:
    f = _File(path)
    if not f.gltf.meshes:
        raise FormatError(f"{where}: no meshes")
    pieces = [pc for pc in (_read_piece(f, n, m, w) for n, m, w in _instances(f)) if pc is not None]
    if not pieces:
        prims = [p for m in f.gltf.meshes for p in m.primitives or []]
        has_tri = any(p.mode is None or p.mode in _TRIANGLE_MODES for p in prims)
        if has_tri:
            raise FormatError(f"{where}: no triangle primitive has TEXCOORD_0 (the 2D sewing pattern)")
        raise FormatError(f"{where}: no triangle primitives (only points or lines)")
    allxyz = np.concatenate([pc.xyz[np.unique(pc.faces)] for pc in pieces])
    size = float(np.linalg.norm(allxyz.max(0) - allxyz.min(0)))
    pos_scale = 1e-3 if size > _MM_SCENE_SIZE else 1.0
    uv_scale = _uv_scale(pieces, pos_scale, where)
    for pc in pieces:
        _select_layers(pc, (uv_scale / pos_scale) ** 2)
    vote = sum(pc.vote for pc in pieces)
    flip_v = not vote > 0
    panels = [pl for pl in (_finish(pc, pos_scale, uv_scale, flip_v) for pc in pieces) if pl is not None]
    if not panels:
        raise FormatError(f"{where}: no cloth surface left after dropping rims and duplicate layers")
    used: set[str] = set()
    named = []
    for pl in panels:
        name, k = pl.id, 1
        while name in used:
            k += 1
            name = f"{pl.id}_{k}"
        used.add(name)
        named.append(pl if name == pl.id else Panel(name, pl.label, pl.uv, pl.xyz, pl.faces, pl.warp))
    meta = GarmentMeta(category="unknown", source=f"glb:{path.name}")
    return Garment(path.stem or "garment", tuple(named), np.zeros((0, 2, 2), np.int64), meta, max_panels)
