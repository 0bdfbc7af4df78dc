"""Aligned modalities: boundary points with sewing labels, occlusion-aware point clouds, line-art sketches."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from garmage.garment import Garment, GarmentMeta, Panel
from garmage.rasterize import rasterize_garment
from garmage.modalities import boundary_points, extract_boundary_points, render_sketches, sample_point_cloud
from garmage.modalities.boundary import _loops, boundary_mask, partner_stats
from garmage.modalities.pointcloud import triangle_visibility
from garmage.modalities import preview as pv

REPO = Path(__file__).resolve().parents[1]


def grid_panel(pid, label, w, h, n, origin, axes):
    """Flat grid panel: 2D ``w x h`` metres, 3D = ``origin + u * axes[0] + v * axes[1]``."""
    xs, ys = np.meshgrid(np.linspace(0, w, n[0]), np.linspace(0, h, n[1]))
    uv = np.c_[xs.ravel(), ys.ravel()]
    xyz = np.asarray(origin) + uv[:, :1] * np.asarray(axes[0]) + uv[:, 1:] * np.asarray(axes[1])
    idx = np.arange(n[0] * n[1]).reshape(n[1], n[0])
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return Panel(pid, label, uv, xyz, np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]))


@pytest.fixture(scope="module")
def tube():
    """A 0.4 x 0.5 front and back joined along both sides (vertex stitches); 3D: a flat tube 0.1 m deep."""
    n = (9, 11)
    f = grid_panel("front", "body_front", 0.4, 0.5, n, (0, 1, 0.05), ((1, 0, 0), (0, 1, 0)))
    b = grid_panel("back", "body_back", 0.4, 0.5, n, (0.4, 1, -0.05), ((-1, 0, 0), (0, 1, 0)))
    left = np.arange(n[1]) * n[0]
    right = left + n[0] - 1
    # front's left edge meets back's right edge (x = 0) and vice versa (x = 0.4)
    st = [[[0, int(i)], [1, int(j)]] for i, j in zip(left, right)] + [[[0, int(i)], [1, int(j)]] for i, j in zip(right, left)]
    return Garment("tube", (f, b), np.array(st), GarmentMeta("tops", {}, "tops, tube", "test"))


def test_boundary_pixels_are_alpha_minus_ellipse_erosion(tube):
    gm = rasterize_garment(tube, resolution=64)
    for i in range(gm.n_panels):
        a = gm.images[i, ..., 3]
        cross = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        occ = (a > 0).astype(np.uint8)
        ref = (occ > 0) & (cv2.erode(occ, cross, borderType=cv2.BORDER_CONSTANT, borderValue=0) == 0)
        np.testing.assert_array_equal(boundary_mask(a, threshold=0.0), ref)
        traced = {tuple(p) for lp in _loops(a, 0.0) for p in lp}
        assert traced == {tuple(p) for p in np.argwhere(ref)}


def test_boundary_resampling_uniform_spacing(tube):
    gm = rasterize_garment(tube)
    bp = extract_boundary_points(gm, spacing=0.01, threshold=0.0)
    # perimeter 2 * (0.4 + 0.5) = 1.8 m per panel -> ~180 points per panel
    for i in range(2):
        sel = bp.panel == i
        assert 170 <= sel.sum() <= 185
        p = bp.xyz[sel].astype(np.float64)
        d = np.linalg.norm(np.roll(p, -1, 0) - p, axis=1)
        assert np.median(d) == pytest.approx(0.01, rel=0.05)
        assert d.max() < 0.0125
    assert bp.uv.min() >= 0 and bp.uv.max() <= 1


def test_sewing_labels_and_partners(tube):
    gm = rasterize_garment(tube)
    bp = boundary_points(tube, gm, spacing=0.01)
    x = bp.xyz[:, 0]
    side = (np.abs(x - 0.0) < 0.004) | (np.abs(x - 0.4) < 0.004)
    inner = (np.abs(x - 0.2) < 0.15) & ((np.abs(bp.xyz[:, 1] - 1.0) < 0.004) | (np.abs(bp.xyz[:, 1] - 1.5) < 0.004))
    assert bp.sewing[side].mean() > 0.95
    assert not bp.sewing[inner].any()  # hems are not sewn
    sew = np.flatnonzero(bp.sewing)
    assert (bp.partner[sew] >= 0).all() and (bp.partner[~bp.sewing] == -1).all()
    # the partner lies on the other panel, at the same height and the same seam line
    assert (bp.panel[bp.partner[sew]] != bp.panel[sew]).all()
    d = bp.xyz[bp.partner[sew]] - bp.xyz[sew]
    assert np.abs(d[:, 1]).max() < 0.012 and np.abs(d[:, 0]).max() < 0.01
    st = partner_stats(bp)
    assert st["partner_symmetry"] > 0.9


def test_sewing_labels_garmentcode():
    from garmage.io import load_garment

    g = load_garment(REPO / "garmage" / "data" / "garmentcode" / "shirt_mean_specification.json")
    gm = rasterize_garment(g)
    bp = boundary_points(g, gm)
    st = partner_stats(bp)
    assert 0.4 < st["sewing_fraction"] < 0.95 and st["partner_symmetry"] > 0.95, st
    assert np.isfinite(bp.xyz).all()


def test_no_stitches_no_sewing(tube):
    g = Garment("nost", tube.panels)
    bp = boundary_points(g, rasterize_garment(g, resolution=64))
    assert len(bp) > 0 and not bp.sewing.any() and (bp.partner == -1).all()


def box_with_inner_panel():
    """A closed box of six 0.4 m faces with a small panel inside it (completely occluded)."""
    n = (5, 5)
    s = 0.4
    faces = [
        ("front", (0, 0, s), ((1, 0, 0), (0, 1, 0))), ("back", (s, 0, 0), ((-1, 0, 0), (0, 1, 0))),
        ("left", (0, 0, 0), ((0, 0, 1), (0, 1, 0))), ("right", (s, 0, s), ((0, 0, -1), (0, 1, 0))),
        ("top", (0, s, s), ((1, 0, 0), (0, 0, -1))), ("bottom", (0, 0, 0), ((1, 0, 0), (0, 0, 1))),
    ]
    panels = [grid_panel(pid, "body_side", s, s, n, o, ax) for pid, o, ax in faces]
    panels.append(grid_panel("inner", "pocket", 0.2, 0.2, n, (0.1, 0.1, 0.2), ((1, 0, 0), (0, 1, 0))))
    return Garment("box", tuple(panels))


def test_point_cloud_occlusion_aware_and_deterministic():
    g = box_with_inner_panel()
    V = np.concatenate([p.xyz for p in g.panels])
    F = np.concatenate([p.faces + o for p, o in zip(g.panels, g.panel_offsets()[:-1])])
    vis = triangle_visibility(V, F)
    lab = np.concatenate([np.full(p.n_faces, i) for i, p in enumerate(g.panels)])
    assert vis[lab < 6].all() and not vis[lab == 6].any()
    pc = sample_point_cloud(g, n_points=1000, inner_density=0.25, seed=3)
    assert len(pc) == 1000 and pc.points.dtype == np.float32
    assert set(np.unique(pc.panel).tolist()) == set(range(7))
    dens = np.bincount(pc.panel, minlength=7) / np.array([p.area_3d for p in g.panels])
    assert dens[6] == pytest.approx(0.25 * dens[:6].mean(), rel=0.2)
    assert not pc.visible[pc.panel == 6].any() and pc.visible[pc.panel < 6].all()
    again = sample_point_cloud(g, n_points=1000, inner_density=0.25, seed=3)
    np.testing.assert_array_equal(pc.points, again.points)
    # points lie on their panel's plane (inner panel at z = 0.2)
    assert np.abs(pc.points[pc.panel == 6, 2] - 0.2).max() < 1e-5


def test_sketches(tube):
    sk = render_sketches(tube, n_views=4, size=128)
    assert sk.images.shape == (4, 128, 128) and sk.images.dtype == np.uint8
    assert set(np.unique(sk.images).tolist()) <= {0, 255}
    front = sk.images[0]
    black = (front == 0).mean()
    assert 0.003 < black < 0.2  # lines, not fills
    # the silhouette is drawn: the tube's outline bbox spans most of the frame (it "nearly fills" it)
    rows, cols = np.nonzero(front == 0)
    assert (cols.max() - cols.min()) > 0.5 * 128 or (rows.max() - rows.min()) > 0.5 * 128
    # cameras: rotation orthonormal, view 0 on +z looking at -z, all at the same distance from the centre
    R = sk.c2w[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert sk.c2w[0, 2, 3] > 0.5 and sk.c2w[0, 2, 2] > 0.99
    c = np.array([0.2, 1.25, 0.0])
    dist = np.linalg.norm(sk.c2w[:, :3, 3] - c, axis=1)
    np.testing.assert_allclose(dist, dist[0])
    nerf = sk.nerf()
    json.dumps(nerf)
    assert len(nerf["frames"]) == 4 and nerf["camera_angle_x"] == pytest.approx(np.deg2rad(40))


def test_sketch_seams_drawn():
    """Two coplanar panels side by side: the shared edge is drawn (a seam), the panel interiors are not."""
    n = (5, 5)
    a = grid_panel("a", "body_front", 0.3, 0.4, n, (0, 1, 0), ((1, 0, 0), (0, 1, 0)))
    b = grid_panel("b", "body_front", 0.3, 0.4, n, (0.3, 1, 0), ((1, 0, 0), (0, 1, 0)))
    sk = render_sketches(Garment("two", (a, b)), n_views=1, size=200)
    img = sk.images[0]
    mid_row = img[100]
    cols = np.flatnonzero(mid_row == 0)
    assert len(cols) >= 3  # left silhouette, seam in the middle, right silhouette
    assert np.abs(cols - 100).min() <= 2


def test_preview_images(tmp_path, tube):
    gm = rasterize_garment(tube, resolution=64)
    img = pv.garmage_tiles(gm.images, gm.labels, threshold=0.0)
    assert img.ndim == 3 and img.dtype == np.uint8
    pv.write_png(tmp_path / "t.png", img)
    assert cv2.imread(str(tmp_path / "t.png")).shape == img.shape
