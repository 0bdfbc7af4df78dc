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
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from garmage.garment import Garment
from garmage.io.atomic import atomic_path
from garmage.mesh import vertex_normals

__all__ = ["garment_to_glb", "write_glb"]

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
