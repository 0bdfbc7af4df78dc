"""Rasterization and sparse pooling (garmage/rasterize.py, garmage/raster_kernels.py); thread safety."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from garmage_cases import curved_panel, synthetic_garment
from scipy import ndimage

from garmage.decode import decode_panels
from garmage.frames import MIN_HALF_EXTENT, panel_frame
from garmage.garment import Garment
from garmage.garmage_image import panel_areas
from garmage.metrics import roundtrip_errors
from garmage.rasterize import rasterize_garment, rasterize_panel_image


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
    for d in decode_panels(gm, threshold=0.0):
        assert np.isfinite(d.xyz).all()


def test_resolution_and_supersample_params(garment):
    gm = rasterize_garment(garment, resolution=64, supersample=2)
    assert gm.images.shape == (2, 64, 64, 4)
    area = panel_areas(gm)
    true = np.array([p.area_2d for p in garment.panels])
    assert (np.abs(area - true) / true).max() < 0.02
    with pytest.raises(ValueError, match="alpha must be one of"):
        rasterize_garment(garment, resolution=8, alpha="soft")


def test_threads_give_the_bytes_of_one_thread():
    """4 threads rasterizing and sampling point clouds at once == one thread, byte for byte (no shared
    scratch buffer in the rasterizer; Open3D's global RNG is seeded and drawn under one lock)."""
    from garmage.modalities.pointcloud import sample_point_cloud

    garments = [synthetic_garment(),
                Garment("strap", (curved_panel("s", "stripe", size=(0.03, 0.5), n=(3, 26), cut=False),)),
                Garment("big", (curved_panel("b", "body_back", size=(0.5, 0.7), n=(21, 29), warp_deg=45.0),)),
                Garment("tiny", (curved_panel("t", "pocket", size=(0.1, 0.08), n=(4, 3), cut=False),))]
    jobs = [(g, res, seed) for g in garments for res, seed in ((128, 1), (256, 2))]  # 8 jobs, 2 buffer sizes

    def run(job):
        g, res, seed = job
        gm = rasterize_garment(g, resolution=res, supersample=4)
        pc = sample_point_cloud(g, 300, n_views=4, seed=seed)
        return gm.images.tobytes() + gm.stitches.tobytes(), pc.points.tobytes() + pc.panel.tobytes()

    one = [run(j) for j in jobs]
    with ThreadPoolExecutor(max_workers=4) as ex:
        many = list(ex.map(run, jobs * 3))
    for k, (img, pts) in enumerate(many):
        assert img == one[k % len(jobs)][0], f"rasterize job {k % len(jobs)} differs in a thread"
        assert pts == one[k % len(jobs)][1], f"point-cloud job {k % len(jobs)} differs in a thread"
