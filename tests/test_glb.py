"""Tests for :mod:`garmage.io.glb`: the shared GarmageSet sample and synthetic GLB / glTF files."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from garmage.io.glb import read_glb
from garmage.io.obj import FormatError
from garmage.mesh import boundary_loops, signed_areas_2d, triangle_areas_2d, triangle_areas_3d

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "garmageset" / "00005.glb"

_CTYPE = {np.dtype("float32"): 5126, np.dtype("uint32"): 5125, np.dtype("uint16"): 5123,
          np.dtype("uint8"): 5121, np.dtype("int16"): 5122}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3"}


# ---------------------------------------------------------------------------------------------------------
# A small glTF builder


class Builder:
    """Accumulate accessors, meshes and nodes; write a GLB or a data-URI .gltf."""

    def __init__(self) -> None:
        self.g = gl.GLTF2(asset=gl.Asset(version="2.0"))
        self.blob = bytearray()

    def view(self, data: bytes, stride: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob += b"\0"
        self.g.bufferViews.append(gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data),
                                                byteStride=stride))
        self.blob += data
        return len(self.g.bufferViews) - 1

    def acc(self, arr: np.ndarray, *, normalized: bool = False, view: int | None = None, offset: int = 0,
            ncomp: int | None = None, ctype: int | None = None, count: int | None = None) -> int:
        arr = np.ascontiguousarray(arr)
        nc = ncomp or (1 if arr.ndim == 1 else arr.shape[1])
        if view is None:
            view = self.view(arr.tobytes())
        a = gl.Accessor(bufferView=view, byteOffset=offset, componentType=ctype or _CTYPE[arr.dtype],
                        count=count if count is not None else len(arr), type=_TYPE[nc], normalized=normalized)
        if nc == 3 and arr.dtype.kind == "f":
            a.min, a.max = arr.min(0).tolist(), arr.max(0).tolist()
        self.g.accessors.append(a)
        return len(self.g.accessors) - 1

    def prim(self, pos: int | None, uv: int | None, idx: int | None, mode: int = 4) -> gl.Primitive:
        return gl.Primitive(attributes=gl.Attributes(POSITION=pos, TEXCOORD_0=uv), indices=idx, mode=mode)

    def mesh(self, prims: list[gl.Primitive], name: str | None = None) -> int:
        self.g.meshes.append(gl.Mesh(name=name, primitives=prims))
        return len(self.g.meshes) - 1

    def node(self, **kw) -> int:
        self.g.nodes.append(gl.Node(**kw))
        return len(self.g.nodes) - 1

    def finish(self, roots: list[int]) -> None:
        self.g.scenes = [gl.Scene(nodes=roots)]
        self.g.scene = 0
        self.g.buffers = [gl.Buffer(byteLength=len(self.blob))]

    def glb(self, path: Path, roots: list[int]) -> Path:
        self.finish(roots)
        self.g.set_binary_blob(bytes(self.blob))
        self.g.save_binary(str(path))
        return path

    def gltf_data_uri(self, path: Path, roots: list[int]) -> Path:
        self.finish(roots)
        payload = base64.b64encode(bytes(self.blob)).decode()
        self.g.buffers[0].uri = "data:application/octet-stream;base64," + payload
        path.write_text(self.g.to_json())
        return path


def sheet(nu: int = 8, nv: int = 10, w: float = 200.0, h: float = 300.0, u0: float = 0.0):
    """A pattern grid (mm, CCW) and its 3D drape on a cylinder of radius 150 mm around the y axis."""
    u, v = np.meshgrid(np.linspace(u0, u0 + w, nu + 1), np.linspace(0.0, h, nv + 1), indexing="xy")
    uv = np.stack([u.ravel(), v.ravel()], 1)
    k = np.arange(nv * (nu + 1)).reshape(nv, nu + 1)[:, :nu].ravel()
    faces = np.concatenate([np.stack([k, k + 1, k + nu + 2], 1), np.stack([k, k + nu + 2, k + nu + 1], 1)])
    return uv, faces


def drape(uv: np.ndarray, radius: float = 150.0) -> np.ndarray:
    """Wrap a pattern (mm) around a vertical cylinder: front faces outward when CCW in uv."""
    a = (uv[:, 0] - 100.0) / radius
    return np.stack([radius * np.sin(a), 1000.0 + uv[:, 1], radius * np.cos(a)], 1)


def two_layer_piece(b: Builder, back_first: bool = True, layers: str = "front+back",
                    rim_width: float = 0.77) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A GarmageSet-like piece: outward front, back 0.5 mm inside (reversed), a rim strip; V flipped.

    ``layers`` picks which surface primitives are written; the rim is always written, its uv unrolled
    ``rim_width`` mm outside the outline (0: degenerate in uv).
    """
    uv, faces = sheet()
    n = len(uv)
    front = drape(uv, 150.0)
    back = drape(uv, 149.5)
    loop = boundary_loops(faces)[0]
    # Rim: front boundary -> back boundary, uv unrolled 0.77 mm outside the outline.
    centre = uv.mean(0)
    out = uv[loop] - centre
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    rim_xyz = np.concatenate([front[loop], back[loop]])
    rim_uv = np.concatenate([uv[loop], uv[loop] + rim_width * out])
    m = len(loop)
    a, c = np.arange(m), (np.arange(m) + 1) % m
    rim_f = np.concatenate([np.stack([a, c, c + m], 1), np.stack([a, c + m, a + m], 1)]) + 2 * n
    pos = np.concatenate([front, back, rim_xyz]).astype(np.float32)
    tex = np.concatenate([uv, uv, rim_uv])
    tex = np.stack([tex[:, 0], 1.0 - tex[:, 1]], 1).astype(np.float32)  # glTF's v' = 1 - v
    pa, ta = b.acc(pos), b.acc(tex)
    fi = b.acc(faces.astype(np.uint32).ravel())
    bi = b.acc((faces[:, [0, 2, 1]] + n).astype(np.uint32).ravel())
    half = len(rim_f) // 2
    r1 = b.acc(rim_f[:half].astype(np.uint32).ravel())
    r2 = b.acc(rim_f[half:].astype(np.uint32).ravel())
    order = [r1, bi, fi, r2] if back_first else [fi, bi, r1, r2]
    order = [i for i in order if (i != fi or "front" in layers) and (i != bi or "back" in layers)]
    return b.mesh([b.prim(pa, ta, i) for i in order], name="0"), uv, faces, front, back


# ---------------------------------------------------------------------------------------------------------
# The shared GarmageSet sample


@pytest.fixture(scope="module")
def sample():
    if not SAMPLE.exists():
        pytest.skip(f"sample {SAMPLE} not available")
    return read_glb(SAMPLE)


def test_sample_panels(sample):
    g = sample
    assert g.id == "00005"
    assert g.meta.source == "glb:00005.glb" and g.meta.category == "unknown"
    assert [p.id for p in g.panels] == [f"ClothPiece_{k}" for k in range(5)]
    assert all(p.label == "unknown" for p in g.panels)
    assert g.stitches.shape == (0, 2, 2)
    # One layer per piece: the outward-facing surface primitive, rims and back copy dropped.
    assert [p.n_vertices for p in g.panels] == [1786, 2135, 2134, 114, 114]
    assert [p.n_faces for p in g.panels] == [3432, 4119, 4117, 124, 124]
    assert all(len(p.boundary) == 1 for p in g.panels)


def test_sample_single_surface(sample):
    from scipy.spatial import cKDTree

    for p in sample.panels:
        c = p.xyz[p.faces].mean(axis=1)
        assert not cKDTree(c).query_pairs(1e-3), p.id  # no second layer 0.5 mm away
        key = np.sort(p.faces, axis=1)
        assert len(np.unique(key, axis=0)) == p.n_faces


def test_sample_units_and_orientation(sample):
    for p in sample.panels:
        assert (signed_areas_2d(p.uv, p.faces) > 0).all(), p.id
        assert 1.2 < p.xyz[:, 1].min() and p.xyz[:, 1].max() < 1.5  # metres, a top above the waist
        assert np.abs(p.xyz[:, [0, 2]]).max() < 0.2
        assert np.ptp(p.uv, axis=0).max() < 0.4  # pattern in metres
        # 2D/3D area: ~1 up to drape strain (the elastic back band is stretched ~37 % along u).
        a2, a3 = triangle_areas_2d(p.uv, p.faces), triangle_areas_3d(p.xyz, p.faces)
        assert 0.7 < p.area_2d / p.area_3d < 1.0, p.id
        assert 0.7 < np.median(a2 / a3) < 1.0, p.id
        # CCW in uv <=> outward in 3D: the face normals point away from the piece's centre.
        f = p.faces
        n = np.cross(p.xyz[f[:, 1]] - p.xyz[f[:, 0]], p.xyz[f[:, 2]] - p.xyz[f[:, 0]])
        c = p.xyz[f].mean(axis=1)
        assert (n * (c - c.mean(0))).sum() > 0, p.id
    ratios = [p.area_2d / p.area_3d for p in sample.panels]
    np.testing.assert_allclose(ratios, [0.764, 0.870, 0.856, 0.927, 0.914], atol=0.005)
    np.testing.assert_allclose(sum(p.area_2d for p in sample.panels), 0.116841, rtol=1e-4)
    # v = 1 - v' undoes the exporter's flip: the body pieces stand upright (v up = y up).
    for p in sample.panels[:3]:
        top, bottom = p.uv[:, 1].argmax(), p.uv[:, 1].argmin()
        assert p.xyz[top, 1] > p.xyz[bottom, 1]


# ---------------------------------------------------------------------------------------------------------
# Synthetic files


@pytest.mark.parametrize("back_first", [True, False])
@pytest.mark.parametrize("rim_width", [0.77, 0.0])
def test_two_layers_yield_one(tmp_path, back_first, rim_width):
    b = Builder()
    m, uv, faces, front, _ = two_layer_piece(b, back_first, rim_width=rim_width)
    path = b.glb(tmp_path / "two.glb", [b.node(name="Piece", children=[b.node(mesh=m)])])
    g = read_glb(path)
    assert len(g.panels) == 1
    p = g.panels[0]
    assert p.id == "Piece"
    assert p.n_faces == len(faces) and p.n_vertices == len(uv)
    order = np.lexsort(p.uv.T)
    ref = np.lexsort(uv.T)
    np.testing.assert_allclose(p.uv[order], uv[ref] / 1000.0, atol=1e-6)  # v flip undone exactly
    np.testing.assert_allclose(p.xyz[order], front[ref] / 1000.0, atol=1e-6)  # the outer layer
    assert (signed_areas_2d(p.uv, p.faces) > 0).all()
    assert p.area_3d == pytest.approx(p.area_2d, rel=0.01)


@pytest.mark.parametrize("layers", ["front", "back"])
def test_one_layer_with_rim(tmp_path, layers):
    b = Builder()
    m, uv, faces, front, back = two_layer_piece(b, layers=layers)
    p = read_glb(b.glb(tmp_path / "one.glb", [b.node(mesh=m)])).panels[0]
    assert p.id == "0"
    assert p.n_faces == len(faces) and p.n_vertices == len(uv)  # the rim is dropped
    order, ref = np.lexsort(p.uv.T), np.lexsort(uv.T)
    np.testing.assert_allclose(p.uv[order], uv[ref] / 1000.0, atol=1e-6)
    np.testing.assert_allclose(p.xyz[order], (front if layers == "front" else back)[ref] / 1000.0, atol=1e-6)
    assert (signed_areas_2d(p.uv, p.faces) > 0).all()


def test_single_primitive_uint16(tmp_path):
    b = Builder()
    uv, faces = sheet()
    pos = drape(uv).astype(np.float32)
    # No V flip, but clockwise faces: they come out counter-clockwise.
    m = b.mesh([b.prim(b.acc(pos), b.acc(uv.astype(np.float32)),
                       b.acc(faces[:, [0, 2, 1]].astype(np.uint16).ravel()))], name="sleeve")
    assert b.g.accessors[-1].componentType == 5123
    g = read_glb(b.glb(tmp_path / "one.glb", [b.node(mesh=m)]))
    (p,) = g.panels
    assert p.id == "sleeve"
    assert p.n_faces == len(faces) and p.n_vertices == len(uv)
    assert (signed_areas_2d(p.uv, p.faces) > 0).all()
    assert p.area_2d == pytest.approx(0.2 * 0.3, rel=1e-6)


def test_node_transforms_compose(tmp_path):
    b = Builder()
    uv, faces = sheet()
    pos = drape(uv).astype(np.float32)
    m = b.mesh([b.prim(b.acc(pos), b.acc(uv.astype(np.float32)), b.acc(faces.astype(np.uint32).ravel()))])
    child = b.node(mesh=m, translation=[10.0, 20.0, 30.0], scale=[2.0, 2.0, 2.0])
    # Parent: rotation by 90 degrees about y as a column-major matrix.
    rot = np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]], float)
    parent = b.node(name="P", children=[child], matrix=rot.T.ravel().tolist())
    g = read_glb(b.glb(tmp_path / "t.glb", [parent]))
    p = g.panels[0]
    assert p.id == "P"  # the mesh node is unnamed; its single-child parent names it
    want = (pos.astype(float) * 2.0 + [10.0, 20.0, 30.0]) @ rot[:3, :3].T / 1000.0
    order, ref = np.lexsort(p.uv.T), np.lexsort(uv.T)
    np.testing.assert_allclose(p.xyz[order], want[ref], atol=1e-6)


def test_interleaved_non_indexed_welded(tmp_path):
    b = Builder()
    uv, faces = sheet(4, 5)
    pos = drape(uv)
    inter = np.hstack([pos[faces.ravel()], uv[faces.ravel()]]).astype(np.float32)  # 20-byte stride
    v = b.view(inter.tobytes(), stride=20)
    n = len(inter)
    pa = b.acc(inter[:, :3], view=v, offset=0, ncomp=3, count=n)
    ta = b.acc(inter[:, 3:], view=v, offset=12, ncomp=2, count=n)
    g = read_glb(b.glb(tmp_path / "i.glb", [b.node(mesh=b.mesh([b.prim(pa, ta, None)]))]))
    p = g.panels[0]
    assert p.n_faces == len(faces)
    assert p.n_vertices == len(uv)  # 3 copies per face welded back to the grid
    assert len(p.boundary) == 1


def test_strip_and_quantized_positions(tmp_path):
    b = Builder()
    # A triangle strip along a 2 x 6 vertex ribbon, positions as normalized int16 scaled by the node.
    u = np.repeat(np.arange(6) * 20.0, 2)
    vv = np.tile([0.0, 50.0], 6)
    uv = np.stack([u, vv], 1)
    pos = np.stack([u, 1000.0 + vv, np.zeros(12)], 1)
    q = np.round(pos / 2000.0 * 32767).astype(np.int16)
    pa = b.acc(q, normalized=True)
    m = b.mesh([b.prim(pa, b.acc(uv.astype(np.float32)), b.acc(np.arange(12, dtype=np.uint8)), mode=5),
                b.prim(pa, None, None, mode=1)])  # a line primitive is skipped
    g = read_glb(b.glb(tmp_path / "s.glb", [b.node(mesh=m, scale=[2000.0] * 3)]))
    p = g.panels[0]
    assert p.n_faces == 10 and p.n_vertices == 12
    assert (signed_areas_2d(p.uv, p.faces) > 0).all()
    np.testing.assert_allclose(p.xyz[:, 1].max(), 1.05, atol=1e-4)
    assert p.area_2d == pytest.approx(0.1 * 0.05, rel=1e-6)


def test_two_uv_regions_merged_and_data_uri(tmp_path):
    b = Builder()
    uv1, f1 = sheet(4, 6, w=100.0)
    uv2, f2 = sheet(4, 6, w=100.0, u0=100.0)  # shares the u = 100 mm edge with the first region
    a1 = b.acc(drape(uv1).astype(np.float32)), b.acc(uv1.astype(np.float32))
    a2 = b.acc(drape(uv2).astype(np.float32)), b.acc(uv2.astype(np.float32))
    m = b.mesh([b.prim(*a1, b.acc(f1.astype(np.uint32).ravel())),
                b.prim(*a2, b.acc(f2.astype(np.uint32).ravel()))])
    path = b.gltf_data_uri(tmp_path / "r.gltf", [b.node(mesh=m), b.node(mesh=m, name="copy")])
    g = read_glb(path)
    assert g.id == "r" and [p.id for p in g.panels] == ["mesh_0", "copy"]
    p = g.panels[0]
    assert p.n_faces == len(f1) + len(f2)
    assert p.n_vertices == len(uv1) + len(uv2) - 7  # the shared edge is welded
    assert len(p.boundary) == 1
    assert p.area_2d == pytest.approx(0.2 * 0.3, rel=1e-6)


def test_duplicate_names_made_unique(tmp_path):
    b = Builder()
    uv, faces = sheet(2, 2)
    m = b.mesh([b.prim(b.acc(drape(uv).astype(np.float32)), b.acc(uv.astype(np.float32)),
                       b.acc(faces.astype(np.uint32).ravel()))])
    g = read_glb(b.glb(tmp_path / "d.glb", [b.node(mesh=m, name="A"), b.node(mesh=m, name="A")]))
    assert [p.id for p in g.panels] == ["A", "A_2"]


def _one_primitive(b: Builder, with_uv: bool = True, sparse: bool = False) -> int:
    uv, faces = sheet(2, 2)
    pa = b.acc(drape(uv).astype(np.float32))
    ta = b.acc(uv.astype(np.float32)) if with_uv else None
    if sparse:
        b.g.accessors[pa].sparse = gl.Sparse(
            count=1, indices=gl.AccessorSparseIndices(bufferView=0, componentType=5125),
            values=gl.AccessorSparseValues(bufferView=0))
    return b.mesh([b.prim(pa, ta, b.acc(faces.astype(np.uint32).ravel()))])


def test_no_texcoord_is_format_error(tmp_path):
    b = Builder()
    path = b.glb(tmp_path / "nouv.glb", [b.node(mesh=_one_primitive(b, with_uv=False))])
    with pytest.raises(FormatError, match="TEXCOORD_0") as e:
        read_glb(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_sparse_is_format_error(tmp_path):
    b = Builder()
    path = b.glb(tmp_path / "sp.glb", [b.node(mesh=_one_primitive(b, sparse=True))])
    with pytest.raises(FormatError, match="sparse"):
        read_glb(path)


def test_no_meshes_is_format_error(tmp_path):
    b = Builder()
    path = b.glb(tmp_path / "empty.glb", [b.node(name="Root")])
    with pytest.raises(FormatError, match="no meshes"):
        read_glb(path)


def test_normalised_texcoords_rejected(tmp_path):
    b = Builder()
    uv, faces = sheet()
    m = b.mesh([b.prim(b.acc(drape(uv).astype(np.float32)), b.acc((uv / 1000.0 / 7.0).astype(np.float32)),
                       b.acc(faces.astype(np.uint32).ravel()))])
    with pytest.raises(FormatError, match="not a sewing pattern"):
        read_glb(b.glb(tmp_path / "atlas.glb", [b.node(mesh=m)]))


@pytest.mark.parametrize("make", [
    lambda good: good[: len(good) // 2],  # truncated binary chunk
    lambda good: good[:900],  # truncated JSON chunk
    lambda good: b"glTF" + bytes(range(256)) * 4,  # bad header
    lambda good: bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)),  # garbage
    lambda good: b"",
    lambda good: b'{"asset": {"version": "2.0"}, "meshes": [',  # broken JSON
])
def test_corrupt_files_are_format_errors(tmp_path, make):
    b = Builder()
    good = b.glb(tmp_path / "good.glb", [b.node(mesh=_one_primitive(b))]).read_bytes()
    read_glb(tmp_path / "good.glb")
    path = tmp_path / "bad.glb"
    path.write_bytes(make(good))
    with pytest.raises(FormatError) as e:
        read_glb(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg


def test_missing_file_is_format_error(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_glb(tmp_path / "nope.glb")


def test_gltf_with_external_buffer(tmp_path):
    b = Builder()
    path = tmp_path / "ext.gltf"
    b.finish([b.node(mesh=_one_primitive(b))])
    b.g.buffers[0].uri = "ext data.bin"
    (tmp_path / "ext data.bin").write_bytes(bytes(b.blob))
    path.write_text(b.g.to_json())
    (p,) = read_glb(path).panels
    assert p.n_faces == 8 and p.n_vertices == 9
    (tmp_path / "ext data.bin").unlink()
    with pytest.raises(FormatError, match="ext data.bin") as e:
        read_glb(path)
    assert str(e.value).startswith(str(path))
