"""USD garments for simulators and DCC tools (``usd-core``, imported lazily): :func:`write_usd`, :func:`read_usd`.

Layout (``.usda`` text or ``.usdc`` binary, chosen by the extension; ``metersPerUnit = 1``, ``upAxis = Y``)::

    /<garment id>            Xform, default prim; customData garmage = {id, category, caption, source}
        garmage:stitches     int2[]  garment-wide 0-based vertex pairs (panels in child order)
        /<panel id>          Mesh: points (m), faceVertexCounts (3s), faceVertexIndices, normals (vertex),
                             orientation rightHanded, doubleSided
            primvars:st          float2[] vertex — the 2D sewing pattern in metres (not normalised)
            garmage:label        string, garmage:warp float2, garmage:panelId string

Panel prim names are the panel ids made valid USD identifiers (``garmage:panelId`` keeps the original).
What a cloth solver needs is all there: 3D positions, the 2D rest shape with the same vertex order, and the
stitched vertex pairs to weld or spring.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from garmage.garment import Garment, GarmentError, GarmentMeta, Panel
from garmage.io.obj import FormatError
from garmage.mesh import vertex_normals

__all__ = ["write_usd", "read_usd"]


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: F401
    except ImportError:  # pragma: no cover - optional dependency
        raise ImportError("USD export needs the 'usd-core' package (pip install usd-core)") from None
    import pxr

    return pxr


def _ident(name: str, used: set[str]) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", name) or "panel"
    if s[0].isdigit():
        s = "_" + s
    from garmage.io.safe import unique_name

    return unique_name(s, used, "_")


def write_usd(g: Garment, path: str | os.PathLike) -> Path:
    """Write ``g`` as a USD stage at ``path`` (``.usda``/``.usdc``/``.usd``; layout: module docstring)."""
    pxr = _pxr()
    Usd, UsdGeom, Sdf, Vt, Gf = pxr.Usd, pxr.UsdGeom, pxr.Sdf, pxr.Vt, pxr.Gf
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    used: set[str] = set()
    root_name = _ident(g.id, used)
    root = UsdGeom.Xform.Define(stage, f"/{root_name}")
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetCustomDataByKey("garmage", {"id": g.id, "category": g.meta.category,
                                                   "caption": g.meta.caption, "source": g.meta.source})
    st = g.global_stitches().astype(np.int32)
    root.GetPrim().CreateAttribute("garmage:stitches", Sdf.ValueTypeNames.Int2Array).Set(Vt.Vec2iArray.FromNumpy(st))
    for p in g.panels:
        m = UsdGeom.Mesh.Define(stage, f"/{root_name}/{_ident(p.id, used)}")
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p.xyz.astype(np.float32)))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(p.n_faces, 3, np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(p.faces.astype(np.int32).reshape(-1)))
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(p.xyz, p.faces).astype(np.float32)))
        m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        m.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        m.CreateDoubleSidedAttr(True)
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = p.xyz.min(0), p.xyz.max(0)
        m.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec2fArray.FromNumpy(p.uv.astype(np.float32)))
        prim = m.GetPrim()
        prim.CreateAttribute("garmage:label", Sdf.ValueTypeNames.String).Set(p.label)
        prim.CreateAttribute("garmage:panelId", Sdf.ValueTypeNames.String).Set(p.id)
        prim.CreateAttribute("garmage:warp", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*p.warp.tolist()))
    stage.GetRootLayer().Save()
    del stage
    os.replace(tmp, path)
    return path


def read_usd(path: str | os.PathLike, max_panels: int = 32) -> Garment:
    """Read a stage written by :func:`write_usd` (float32 precision) back into a :class:`Garment`."""
    pxr = _pxr()
    Usd, UsdGeom = pxr.Usd, pxr.UsdGeom
    path = Path(path)
    stage = Usd.Stage.Open(str(path)) if path.exists() else None
    if stage is None:
        raise FormatError(f"{path}: cannot open as a USD stage")
    root = stage.GetDefaultPrim()
    if not root:
        raise FormatError(f"{path}: no default prim")
    meta = dict(root.GetCustomDataByKey("garmage") or {})
    panels = []
    for child in root.GetChildren():
        if not child.IsA(UsdGeom.Mesh):
            continue
        m = UsdGeom.Mesh(child)
        xyz = np.asarray(m.GetPointsAttr().Get(), np.float64)
        counts = np.asarray(m.GetFaceVertexCountsAttr().Get())
        if (counts != 3).any():
            raise FormatError(f"{path}: mesh {child.GetName()} has non-triangle faces")
        faces = np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
        st = UsdGeom.PrimvarsAPI(m).GetPrimvar("st")
        if not st:
            raise FormatError(f"{path}: mesh {child.GetName()} has no primvars:st (the 2D pattern)")
        uv = np.asarray(st.Get(), np.float64)
        a = child.GetAttribute("garmage:label")
        pid = child.GetAttribute("garmage:panelId")
        w = child.GetAttribute("garmage:warp")
        panels.append(Panel(pid.Get() if pid else child.GetName(), a.Get() if a else "unknown", uv, xyz, faces,
                            np.asarray(w.Get(), np.float64) / max(np.linalg.norm(w.Get()), 1e-12) if w else
                            np.array([0.0, 1.0])))
    sa = root.GetAttribute("garmage:stitches")
    glob = np.asarray(sa.Get(), np.int64).reshape(-1, 2) if sa and sa.Get() is not None else np.zeros((0, 2), np.int64)
    off = np.r_[0, np.cumsum([p.n_vertices for p in panels])]
    pi = np.searchsorted(off, glob, side="right") - 1
    stitches = np.stack([pi, glob - off[pi]], -1) if len(glob) else np.zeros((0, 2, 2), np.int64)
    try:
        return Garment(meta.get("id", path.stem), tuple(panels), stitches,
                       GarmentMeta(category=meta.get("category", "unknown"), caption=meta.get("caption", ""),
                                   source=meta.get("source", "")), max_panels)
    except GarmentError as e:
        raise FormatError(f"{path}: {e}") from None
