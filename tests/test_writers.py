"""Writers of reconstructed garments: GarmageSet OBJ (+ sidecar), GLB and GarmentCode JSON, read back."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from garmage.rasterize import rasterize_garment
from garmage.io import load_garment, read_source_file
from garmage.io.garmentcode import load_garmentcode
from garmage.io.glb import read_glb
from garmage.io.glb_writer import read_glb_with_extras, write_glb
from garmage.io.garmentcode_writer import garment_to_spec, write_garmentcode
from garmage.io.obj import read_obj, write_obj
from garmage.postprocess.assemble import reconstruct

from _toy_garments import toy_garment


@pytest.fixture(scope="module")
def rec():
    g = toy_garment()
    return reconstruct(rasterize_garment(g, resolution=64), particle_distance=0.02, min_angle=25)


def _same_points(a: np.ndarray, b: np.ndarray) -> float:
    return float(cKDTree(b).query(a)[0].max())


def test_obj_roundtrip_trimesh_open3d(rec, tmp_path):
    import open3d as o3d
    import trimesh

    h = rec.garment
    path = write_obj(h, tmp_path / "toy.obj")
    back = read_obj(path)
    assert [p.id for p in back.panels] == [p.id for p in h.panels]
    assert [p.label for p in back.panels] == [p.label for p in h.panels]
    for p, q in zip(h.panels, back.panels):
        assert p.n_vertices == q.n_vertices and np.array_equal(p.faces, q.faces)
        assert np.abs(p.uv - q.uv).max() < 1e-8 and np.abs(p.xyz - q.xyz).max() < 1e-8
    assert np.array_equal(back.stitches, h.stitches)
    tm = trimesh.load(path, process=False, force="mesh")
    assert len(tm.faces) == h.n_faces
    om = o3d.io.read_triangle_mesh(str(path))
    assert len(om.triangles) == h.n_faces and len(om.vertices) >= h.n_vertices


@pytest.mark.parametrize("unit", ["mm", "m"])
def test_glb_roundtrip(rec, tmp_path, unit):
    import pygltflib

    h = rec.garment
    path = write_glb(h, tmp_path / "toy.glb", position_unit=unit)
    back = read_glb(path)
    assert [p.id for p in back.panels] == [p.id for p in h.panels]
    for p, q in zip(h.panels, back.panels):
        assert q.n_vertices == p.n_vertices and q.n_faces == p.n_faces
        assert _same_points(q.uv, p.uv) < 1e-6 and _same_points(q.xyz, p.xyz) < 1e-6  # float32 mm
    ex = pygltflib.GLTF2().load(str(path)).scenes[0].extras["garmage"]
    assert len(ex["stitches"]) == len(h.stitches) and [e["label"] for e in ex["panels"]] == h.labels
    full = read_glb_with_extras(path)  # stitches, labels and metadata back, in the reader's vertex order
    assert full.labels == h.labels and full.meta.category == h.meta.category and len(full.stitches) == len(h.stitches)
    for k in range(len(h.stitches)):
        for e in range(2):
            i, v = h.stitches[k, e]
            j, w = full.stitches[k, e]
            assert i == j and np.abs(full.panels[j].uv[w] - h.panels[i].uv[v]).max() < 1e-6
    with pytest.raises(ValueError, match="position_unit"):
        write_glb(h, tmp_path / "x.glb", position_unit="cm")


def test_garmentcode_roundtrip_from_reconstruction(rec, tmp_path):
    h = rec.garment
    path = write_garmentcode(h, tmp_path / "toy_specification.json", rec)
    spec = json.loads(path.read_text())
    n_st = len(spec["pattern"]["stitches"])
    assert n_st >= 3  # two side seams and the dart (more when corners split a seam)
    m = load_garmentcode(path, spacing=0.02)
    g2 = m.garment
    assert [p.id for p in g2.panels] == [p.id for p in h.panels]
    assert g2.meta.attributes["n_garmentcode_stitches"] == n_st and len(g2.stitches) > 0
    # the hole cannot be written: the front (no hole) keeps its area, the back gains the hole's
    assert g2.panels[0].area_2d == pytest.approx(h.panels[0].area_2d, rel=0.01)
    # rigid placement: the flat back lands where the reconstructed back is
    assert np.abs(g2.panels[1].xyz.mean(0) - h.panels[1].xyz.mean(0)).max() < 0.03
    assert len(read_source_file("garmentcode", path).panels) == 2


def test_garmentcode_from_plain_garment(tmp_path):
    g = toy_garment()
    spec = garment_to_spec(g)
    assert len(spec["pattern"]["panels"]) == 2 and len(spec["pattern"]["stitches"]) >= 3
    path = write_garmentcode(g, tmp_path / "plain_specification.json")
    back = load_garment(path, edge_spacing=0.02)
    assert len(back.panels) == 2 and back.meta.attributes["n_garmentcode_stitches"] == len(spec["pattern"]["stitches"])


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_usd_roundtrip(rec, tmp_path, ext):
    pytest.importorskip("pxr")
    from garmage.io.usd import read_usd, write_usd

    h = rec.garment
    back = read_usd(write_usd(h, tmp_path / f"toy.{ext}"))
    assert [p.id for p in back.panels] == [p.id for p in h.panels] and back.labels == h.labels
    assert np.array_equal(back.stitches, h.stitches) and back.meta.category == h.meta.category
    for p, q in zip(h.panels, back.panels):
        assert np.array_equal(p.faces, q.faces)
        assert np.abs(p.xyz - q.xyz).max() < 1e-6 and np.abs(p.uv - q.uv).max() < 1e-6  # float32
