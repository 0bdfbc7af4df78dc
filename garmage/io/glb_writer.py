"""Write a :class:`~garmage.garment.Garment` as a GLB in the GarmageSet layout (what :mod:`garmage.io.glb` reads).

Layout: one glTF mesh per panel (one triangle primitive, uint32 indices, float32 ``POSITION``, ``NORMAL``,
``TEXCOORD_0``), one node per panel named after the panel id, all under a root node named after the garment;
one double-sided material. ``TEXCOORD_0`` is the 2D sewing pattern in millimetres stored as the GarmageSet
exporter does, ``(u, 1 - v)`` (glTF's V flip); ``POSITION`` is in millimetres (``position_unit="mm"``, the
GarmageSet layout) or metres (``"m"``, the glTF unit, for DCC tools). Our reader undoes the flip by its
orientation vote, so a garment whose triangles (counter-clockwise in uv) face away from the body reads back
with the same uv; for the opposite convention it reads back mirrored (``v -> 1 mm - v``).

What glTF has no place for — stitches, labels, warp, category, caption — goes in the scene's ``extras``
under ``"garmage"`` (``stitches`` as garment-wide 0-based vertex pairs in panel order); glTF viewers ignore it.
:func:`read_glb_with_extras` reads such a file with :func:`garmage.io.glb.read_glb` (which welds and reorders
vertices) and puts labels, warp, metadata and stitches back, each written vertex matched to the read vertex
at the same ``(xyz, uv)``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from garmage.garment import Garment
from garmage.io.atomic import atomic_path
from garmage.mesh import vertex_normals

__all__ = ["garment_to_glb", "write_glb", "read_glb_with_extras"]

_SCALE = {"mm": 1000.0, "m": 1.0}


def garment_to_glb(g: Garment, *, position_unit: str = "mm") -> bytes:
    """Serialise ``g`` as GLB bytes (layout: module docstring)."""
    import pygltflib as gl

    if position_unit not in _SCALE:
        raise ValueError(f"position_unit must be one of {sorted(_SCALE)}, got {position_unit!r}")
    s = _SCALE[position_unit]
    blob = bytearray()
    views, accessors, meshes, nodes = [], [], [], []

    def add(arr: np.ndarray, target: int | None, ctype: int, atype: str, minmax: bool = False) -> int:
        while len(blob) % 4:
            blob.append(0)
        data = np.ascontiguousarray(arr).tobytes()
        views.append(gl.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        acc = gl.Accessor(bufferView=len(views) - 1, componentType=ctype, count=int(arr.shape[0]), type=atype)
        if minmax:
            acc.min = arr.min(0).astype(float).tolist()
            acc.max = arr.max(0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    for p in g.panels:
        pos = (p.xyz * s).astype(np.float32)
        nrm = vertex_normals(p.xyz, p.faces).astype(np.float32)
        uv = np.c_[p.uv[:, 0] * 1000.0, 1.0 - p.uv[:, 1] * 1000.0].astype(np.float32)
        idx = p.faces.astype(np.uint32).reshape(-1)
        a_pos = add(pos, gl.ARRAY_BUFFER, gl.FLOAT, gl.VEC3, True)
        a_nrm = add(nrm, gl.ARRAY_BUFFER, gl.FLOAT, gl.VEC3)
        a_uv = add(uv, gl.ARRAY_BUFFER, gl.FLOAT, gl.VEC2)
        a_idx = add(idx, gl.ELEMENT_ARRAY_BUFFER, gl.UNSIGNED_INT, gl.SCALAR, False)
        accessors[a_idx].min, accessors[a_idx].max = [int(idx.min())], [int(idx.max())]
        prim = gl.Primitive(attributes=gl.Attributes(POSITION=a_pos, NORMAL=a_nrm, TEXCOORD_0=a_uv),
                            indices=a_idx, material=0, mode=gl.TRIANGLES)
        meshes.append(gl.Mesh(name=p.id, primitives=[prim]))
        nodes.append(gl.Node(name=p.id, mesh=len(meshes) - 1))
    nodes.append(gl.Node(name=g.id, children=list(range(len(g.panels)))))
    extras = {"garmage": {
        "id": g.id, "category": g.meta.category, "caption": g.meta.caption, "source": g.meta.source,
        "position_unit": position_unit, "uv_unit": "mm", "uv_v_flipped": True,
        "panels": [{"id": p.id, "label": p.label, "warp": [float(x) for x in p.warp]} for p in g.panels],
        "stitches": g.global_stitches().tolist(),
    }}
    gltf = gl.GLTF2(
        asset=gl.Asset(version="2.0", generator="garmagenet-pipeline glb_writer"),
        scene=0, scenes=[gl.Scene(name=g.id, nodes=[len(nodes) - 1], extras=extras)],
        nodes=nodes, meshes=meshes,
        materials=[gl.Material(name="cloth", doubleSided=True,
                               pbrMetallicRoughness=gl.PbrMetallicRoughness(baseColorFactor=[0.8, 0.8, 0.8, 1.0],
                                                                           metallicFactor=0.0, roughnessFactor=0.9))],
        accessors=accessors, bufferViews=views, buffers=[gl.Buffer(byteLength=len(blob))],
    )
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())


def write_glb(g: Garment, path: str | os.PathLike, *, position_unit: str = "mm") -> Path:
    """Write ``g`` to ``path`` (atomically) as a GLB (layout: module docstring)."""
    path = Path(path)
    data = garment_to_glb(g, position_unit=position_unit)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return path


def read_glb_with_extras(path: str | os.PathLike, max_panels: int = 32) -> Garment:
    """:func:`garmage.io.glb.read_glb` plus what :func:`write_glb` stored in the scene extras.

    Without ``extras.garmage`` (any other GLB) this is plain :func:`~garmage.io.glb.read_glb`.
    """
    import pygltflib as gl
    from scipy.spatial import cKDTree

    from garmage.garment import GarmentError, GarmentMeta, Panel
    from garmage.io.glb import read_glb
    from garmage.io.obj import FormatError

    path = Path(path)
    g = read_glb(path, max_panels=max_panels)
    f = gl.GLTF2().load(str(path))
    scene = f.scenes[f.scene or 0] if f.scenes else None
    ex = (scene.extras or {}).get("garmage") if scene is not None and isinstance(scene.extras, dict) else None
    if not ex:
        return g
    info = {e["id"]: e for e in ex.get("panels", [])}
    panels, remap = [], []
    for mesh in f.meshes:  # written order: one mesh per panel, named by id
        q = next((p for p in g.panels if p.id == mesh.name), None)
        if q is None:
            raise FormatError(f"{path}: extras name panel {mesh.name!r}, which the file does not hold")
        acc = f.accessors[mesh.primitives[0].attributes.POSITION]
        bv = f.bufferViews[acc.bufferView]
        blob = f.binary_blob()
        pos = np.frombuffer(blob, "<f4", acc.count * 3, (bv.byteOffset or 0) + (acc.byteOffset or 0)).reshape(-1, 3)
        scale = 1e-3 if ex.get("position_unit", "mm") == "mm" else 1.0
        d, k = cKDTree(q.xyz).query(pos.astype(np.float64) * scale)
        if len(d) and d.max() > 1e-5:
            raise FormatError(f"{path}: panel {q.id!r}: written vertices do not match the read ones")
        remap.append(k)
        e = info.get(q.id, {})
        panels.append(Panel(q.id, e.get("label", q.label), q.uv, q.xyz, q.faces, e.get("warp", q.warp)))
    off = np.r_[0, np.cumsum([len(k) for k in remap])]
    glob = np.asarray(ex.get("stitches", []), np.int64).reshape(-1, 2)
    pi = np.searchsorted(off, glob, side="right") - 1
    st = np.zeros((0, 2, 2), np.int64)
    if len(glob):
        local = glob - off[pi]
        v = np.stack([remap[i][j] for i, j in zip(pi.ravel(), local.ravel())]).reshape(local.shape)
        st = np.stack([pi, v], -1)
    meta = GarmentMeta(category=ex.get("category", "unknown"), caption=ex.get("caption", ""),
                       source=ex.get("source", "") or g.meta.source)
    try:
        return Garment(ex.get("id", g.id), tuple(panels), st, meta, max_panels)
    except GarmentError as e:
        raise FormatError(f"{path}: {e}") from None
