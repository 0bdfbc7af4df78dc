"""Garmage rasterization, sparse pooling, decoding, stitch encoding and the per-garment export."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from garmage.garment import Garment, GarmentMeta, Panel
from garmage.garmage_image import (
    MIN_HALF_EXTENT,
    decode_image,
    decode_panels,
    decode_stitches,
    encode_stitches,
    load_garmage,
    panel_areas,
    panel_frame,
    rasterize_garment,
    rasterize_panel_image,
    roundtrip_errors,
    save_garmage,
    summarize_garmage_file,
    vertex_pixel_coords,
)

REPO = Path(__file__).resolve().parents[1]
GARMENTCODE = sorted((REPO / "garmage" / "data" / "garmentcode").glob("*.json"))
GLB = REPO.parent / "shared" / "data" / "garmageset" / "00005.glb"


def curved_panel(pid, label, size=(0.4, 0.55), n=(13, 17), offset=(0.0, 1.0, 0.12), bulge=0.06, warp_deg=90.0,
                 cut=True, flat=False):
    """A grid panel (optionally with a curved neckline cut), 3D bent into a cylinder-like arc.

    ``warp_deg`` = direction of the warp in the 2D frame (90 = +v); the 2D pattern is built warp-up and
    rotated by ``warp_deg - 90`` so the rasterizer has to undo it.
    """
    w, h = size
    xs, ys = np.meshgrid(np.linspace(0, w, n[0]), np.linspace(0, h, n[1]))
    uv = np.c_[xs.ravel(), ys.ravel()]
    if cut:  # pull the top row down into a concave curve (a neckline)
        top = uv[:, 1] > h - 1e-9
        t = uv[:, 0] / w
        uv[:, 1] -= (uv[:, 1] / h) ** 4 * 0.12 * h * np.sin(np.pi * t) * 1.0
        uv[top, 1] = h - 0.12 * h * np.sin(np.pi * t[top])
    z = 0.0 if flat else bulge * np.sin(np.pi * uv[:, 0] / w)
    xyz = np.c_[uv[:, 0] + offset[0], uv[:, 1] + offset[1], np.zeros(len(uv)) + z + offset[2]]
    idx = np.arange(n[0] * n[1]).reshape(n[1], n[0])
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    th = np.deg2rad(warp_deg - 90.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    uv2 = uv @ rot.T + np.array([0.3, -0.2])
    warp = rot @ np.array([0.0, 1.0])
    return Panel(pid, label, uv2, xyz, faces, warp)


def synthetic_garment():
    """Front (warp rotated 30 degrees in 2D) and back panels stitched along both side edges."""
    n = (13, 17)
    f = curved_panel("front", "body_front", warp_deg=120.0, n=n)
    b = curved_panel("back", "body_back", size=(0.42, 0.6), offset=(0.0, 1.0, -0.12), bulge=-0.05, n=n)
    left = np.arange(n[1] - 1) * n[0]  # the top row moves with the cut; stitch all but the top vertex
    right = left + n[0] - 1
    st = [[[0, int(i)], [1, int(i)]] for i in left] + [[[0, int(i)], [1, int(i)]] for i in right]
    return Garment("synthetic", (f, b), np.array(st), GarmentMeta("tops", {}, "tops, test", "test"))


@pytest.fixture(scope="module")
def garment():
    return synthetic_garment()


@pytest.fixture(scope="module")
def garmage(garment):
    return rasterize_garment(garment)


def test_shapes_and_conventions(garment, garmage):
    assert garmage.images.shape == (2, 256, 256, 4) and garmage.images.dtype == np.float32
    assert garmage.dims.shape == (2, 2) and garmage.bbox.shape == (2, 6)
    assert garmage.stitches.shape == (len(garment.stitches), 2, 2)
    assert np.isfinite(garmage.images).all()
    xyz, a = garmage.images[..., :3], garmage.images[..., 3]
    assert xyz.min() >= -1 - 1e-5 and xyz.max() <= 1 + 1e-5
    assert set(np.unique(np.round(a * 16)).tolist()) <= set(range(17))
    # D = (h, w): extent along warp, then weft; the front's warp is rotated in 2D and must be undone
    f = garment.panels[0]
    np.testing.assert_allclose(garmage.dims[0], [0.55, 0.4], atol=1e-9)
    np.testing.assert_allclose(garmage.dims[1], [0.6, 0.42], atol=1e-9)
    # B: centre + half-extents of the 3D piece
    lo, hi = f.xyz.min(0), f.xyz.max(0)
    np.testing.assert_allclose(garmage.bbox[0, :3], (lo + hi) / 2)
    np.testing.assert_allclose(garmage.bbox[0, 3:], (hi - lo) / 2)
    # warp up: the neckline (concave top) is at the top rows: the top-centre pixel is empty, bottom-centre full
    assert a[0, 0, 128] == 0 and a[0, 255, 128] == 1
    # per-axis normalisation: the panel spans the whole image in both directions
    occ = a[0] > 0
    assert occ[:, 0].any() and occ[:, -1].any() and occ[0].any() and occ[-1].any()


def test_roundtrip_quality_synthetic(garment, garmage):
    e = roundtrip_errors(garment, garmage)
    assert e["chamfer_mm"] <= 2.0, e
    assert e["chamfer_sum_mm"] <= 2.0, e
    assert e["area_err_pct_max"] <= 1.0, e
    assert e["stitch_px_err_max"] <= 1.0, e
    assert e["stitch_vertex_recovery"] == 1.0 and e["stitch_panel_ok"]


@pytest.mark.parametrize("path", GARMENTCODE, ids=[p.stem for p in GARMENTCODE])
def test_roundtrip_quality_garmentcode(path):
    from garmage.io import load_garment

    g = load_garment(path)
    gm = rasterize_garment(g)
    assert np.isfinite(gm.images).all()
    e = roundtrip_errors(g, gm, n_samples=10000, max_points=100000)
    assert e["chamfer_mm"] <= 2.0, e
    assert e["area_err_pct_max"] <= 1.0, e
    assert e["stitch_px_err_max"] <= 1.0, e
    assert e["stitch_vertex_recovery"] >= 0.999, e
    # GarmentCode panels are flat: the floored half-extent keeps the normalised z at 0, decoding exact
    assert (gm.bbox[:, 3:] >= MIN_HALF_EXTENT).all()


def test_glb_sample_rasterizes():
    if not GLB.is_file():
        pytest.skip("shared GLB sample not present")
    from garmage.io import load_garment

    g = load_garment(GLB)
    gm = rasterize_garment(g)
    assert np.isfinite(gm.images).all()
    e = roundtrip_errors(g, gm, n_samples=10000)
    assert e["chamfer_mm"] <= 2.0 and e["area_err_pct_max"] <= 1.0, e


def test_sparse_pooling_matches_reference():
    """Coverage alpha = k/16; boundary blocks = mean of the hi-res boundary pixels (3x3 erosion)."""
    p = curved_panel("p", "body_front", size=(0.3, 0.35), n=(7, 9))
    fr = panel_frame(p.uv, p.xyz, p.warp)
    R, ss = 32, 4
    dense = rasterize_panel_image(p.uv, p.xyz, p.faces, fr, resolution=R * ss, supersample=1)
    pooled = rasterize_panel_image(p.uv, p.xyz, p.faces, fr, resolution=R, supersample=ss)
    occ = dense[..., 3] > 0
    bnd = occ & ~ndimage.binary_erosion(occ, np.ones((3, 3), bool), border_value=0)
    blk = lambda a: a.reshape(R, ss, R, ss, *a.shape[2:]).swapaxes(1, 2).reshape(R, R, ss * ss, *a.shape[2:])
    cnt = blk(occ).sum(-1)
    np.testing.assert_allclose(pooled[..., 3], cnt / 16.0)
    nb = blk(bnd).sum(-1)
    sums = (blk(dense[..., :3]) * blk(bnd)[..., None]).sum(2)
    has = nb > 0
    np.testing.assert_allclose(pooled[has, :3], sums[has] / nb[has, None], atol=1e-5)
    # uniform blocks: the value at the block centre ~ mean of the central 2x2 sub-pixels
    uni = (cnt == 16) & ~has
    cen = blk(dense[..., :3])[:, :, [5, 6, 9, 10]].mean(2)
    np.testing.assert_allclose(pooled[uni, :3], cen[uni], atol=1e-4)
    assert (pooled[cnt == 0] == 0).all()
    binary = rasterize_panel_image(p.uv, p.xyz, p.faces, fr, resolution=R, supersample=ss, alpha="binary")
    np.testing.assert_array_equal(binary[..., 3], (cnt > 0).astype(np.float32))


def test_stitch_encoding_and_decoding(garment, garmage):
    st = encode_stitches(garment, garmage)
    assert st.dtype == np.float32 and st.shape == garment.stitches.shape
    # integer part = panel index, even for vertices on the image's right/bottom edge (q = 1 is clamped)
    np.testing.assert_array_equal(np.floor(st).astype(int)[..., 0], garment.stitches[..., 0])
    np.testing.assert_array_equal(np.floor(st).astype(int)[..., 1], garment.stitches[..., 0])
    dec = decode_stitches(st, garmage, garment)
    np.testing.assert_array_equal(dec.as_vertex_stitches(), garment.stitches)
    q = np.concatenate(vertex_pixel_coords(garment, garmage))[garment.panel_offsets()[garment.stitches[..., 0]]
                                                             + garment.stitches[..., 1]]
    assert np.abs(dec.q - q).max() * 256 < 0.01
    assert (dec.pixel >= 0).all() and (dec.pixel < 256).all()
    # the decoded 3D position is within about a pixel of the vertex
    V = np.stack([[garment.panels[i].xyz[v] for i, v in s] for s in garment.stitches.tolist()])
    assert np.linalg.norm(dec.xyz - V, axis=-1).max() < 0.006


def test_decode_panels_mesh_and_pattern(garment, garmage):
    dec = decode_panels(garmage)
    for i, d in enumerate(dec):
        assert d.faces.max() < len(d.xyz)
        a, b, c = d.uv[d.faces[:, 0]], d.uv[d.faces[:, 1]], d.uv[d.faces[:, 2]]
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        assert (cross > 0).all()  # counter-clockwise in the panel frame
        # pattern_uv undoes centring and warp rotation: decoded 2D lands inside the source's 2D bbox
        uv = d.pattern_uv(panel_frame(garment.panels[i].uv, garment.panels[i].xyz, garment.panels[i].warp))
        lo, hi = garment.panels[i].uv.min(0), garment.panels[i].uv.max(0)
        assert (uv >= lo - 0.01).all() and (uv <= hi + 0.01).all()


def test_tiny_and_degenerate_panels():
    strap = curved_panel("strap", "stripe", size=(0.02, 0.5), n=(3, 26), cut=False)
    tiny = curved_panel("tiny", "pocket", size=(0.005, 0.004), n=(2, 2), cut=False, flat=True)
    flat = curved_panel("flat", "pocket", size=(0.2, 0.15), n=(5, 4), cut=False, flat=True)
    g = Garment("degenerate", (strap, tiny, flat))
    gm = rasterize_garment(g)
    assert np.isfinite(gm.images).all() and np.isfinite(gm.bbox).all() and np.isfinite(gm.dims).all()
    assert (gm.images[:, ..., 3] > 0).sum(axis=(1, 2)).min() > 1000  # per-axis normalisation fills the image
    assert gm.bbox[2, 5] == MIN_HALF_EXTENT and gm.bbox[1, 5] == MIN_HALF_EXTENT
    np.testing.assert_allclose(gm.images[2, ..., 2], 0.0)
    e = roundtrip_errors(g, gm)
    assert e["area_err_pct_max"] < 1.0 and e["chamfer_mm"] < 2.0, e
    for d in decode_panels(gm):
        assert np.isfinite(d.xyz).all()
    # an empty image decodes to nothing, without error
    empty = decode_image(np.zeros((8, 8, 4), np.float32), np.array([0.1, 0.1]), np.r_[0, 0, 0, 1e-3, 1e-3, 1e-3])
    assert len(empty.xyz) == 0 and len(empty.faces) == 0


def test_resolution_and_supersample_params(garment):
    gm = rasterize_garment(garment, resolution=64, supersample=2)
    assert gm.images.shape == (2, 64, 64, 4)
    area = panel_areas(gm)
    true = np.array([p.area_2d for p in garment.panels])
    assert (np.abs(area - true) / true).max() < 0.02


def test_export_and_summary(tmp_path, garmage):
    path = save_garmage(tmp_path / f"{garmage.id}.npz", garmage)
    with np.load(path, allow_pickle=False) as z:
        assert {"dims", "bbox", "images", "labels", "stitches"} <= set(z.files)
        assert z["images"].dtype == np.float32 and z["bbox"].shape == (2, 6)
    back = load_garmage(path)
    np.testing.assert_array_equal(back.images, garmage.images)
    np.testing.assert_array_equal(back.stitches, garmage.stitches)
    assert back.caption == garmage.caption and back.panel_ids == garmage.panel_ids
    s = summarize_garmage_file(path)
    json.dumps(s)
    assert s["panels"] == 2 and s["stitches"] == len(garmage.stitches) and s["finite"]
    assert not list(tmp_path.glob(".*tmp"))
