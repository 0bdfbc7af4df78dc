"""Garmage -> garment post-processing: contours, corners, seams, meshing, assembly and metrics."""

from __future__ import annotations

import numpy as np
import pytest

from garmage.frames import PanelFrame
from garmage.rasterize import rasterize_garment
from garmage.garment import Garment, Panel
from garmage.postprocess.assemble import reconstruct
from garmage.postprocess.contours import panel_contours, signed_area
from garmage.postprocess.metrics import (area_ratio_stats, chamfer_mm, panel_iou, panel_pair_iou,
                                         reconstruction_report, stitch_f1)
from garmage.postprocess.mesh import triangulate_panel
from garmage.postprocess.seams import cluster_seams
from garmage.postprocess.vectorize import vectorize_loop

from _toy_garments import toy_garment


@pytest.fixture(scope="module")
def toy():
    g = toy_garment()
    return g, rasterize_garment(g, resolution=64)


def _frame(size=1.0):
    return PanelFrame(0.0, np.zeros(2), np.array([size, size]), np.r_[0, 0, 0, 1, 1, 1.0])


def _disc_alpha(R, r_px, inner_px=0.0, ss=8):
    """Coverage alpha of a disc (or annulus) centred in an R x R image, by ss x ss supersampling."""
    t = (np.arange(R * ss) + 0.5) / ss - R / 2
    d = np.hypot(*np.meshgrid(t, t))
    occ = (d <= r_px) & (d >= inner_px)
    return occ.reshape(R, ss, R, ss).mean(axis=(1, 3))


def test_contour_of_a_disc_is_subpixel_and_ccw():
    R, r = 64, 20.0
    pc = panel_contours(_disc_alpha(R, r), _frame(), threshold=0.5)
    px = 1.0 / R
    area = signed_area(pc.outer)
    assert area > 0 and not pc.holes
    assert abs(area / (np.pi * (r * px) ** 2) - 1) < 3e-3  # marching squares at 0.5 coverage: unbiased
    rad = np.linalg.norm(pc.outer, axis=1) / px
    assert np.abs(rad - r).max() < 0.15  # within 0.15 pixel of the true circle


def test_contour_holes_are_found_and_clockwise():
    pc = panel_contours(_disc_alpha(64, 24.0, 10.0), _frame(), threshold=0.5)
    assert len(pc.holes) == 1 and signed_area(pc.holes[0]) < 0
    assert abs(abs(signed_area(pc.holes[0])) / (np.pi * (10 / 64) ** 2) - 1) < 1e-2
    assert panel_contours(np.zeros((16, 16)), _frame()) is None


def test_corners_square_vs_circle():
    t = np.linspace(0, 1, 100, endpoint=False)[:, None]
    sq = np.concatenate([t * [0.4, 0], [0.4, 0] + t * [0, 0.3], [0.4, 0.3] - t * [0.4, 0], [0, 0.3] - t * [0, 0.3]])
    L = vectorize_loop(sq, step=0.002, window=0.006)
    assert len(L.curves) == 4 and L.corner.all()
    got = L.at(L.corner_params())
    want = np.array([[0, 0], [0.4, 0], [0.4, 0.3], [0, 0.3]])
    assert np.abs(np.sort(got, 0) - np.sort(want, 0)).max() < 0.003
    assert abs(L.length - 1.4) < 1e-3
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    C = vectorize_loop(np.c_[np.cos(th), np.sin(th)] * 0.1, step=0.002, window=0.006)
    assert not C.corner.any() and len(C.curves) == 3  # no corner on an arc; 3 break points added
    pts, _ = C.fine()
    assert np.abs(np.linalg.norm(pts, axis=1) - 0.1).max() < 2e-5  # the B-spline stays on the circle


def test_cluster_seams_partial_reversed_and_dart():
    # loop A (panel 0) and loop B (panel 1), both 1 m long; a reversed seam A[0.1, 0.4] <-> B[0.9, 0.6],
    # then a dart on panel 0: A[0.6, 0.7] <-> A[0.8, 0.7]
    sa = np.linspace(0.1, 0.4, 16)
    sb = 1.0 - sa
    d1 = np.linspace(0.6, 0.69, 6)
    d2 = 1.4 - d1
    panel = np.r_[np.c_[np.zeros(16), np.ones(16)], np.zeros((6, 2))].astype(int)
    s = np.r_[np.c_[sa, sb], np.c_[d2, d1]]
    loop = np.zeros_like(panel)
    seams = cluster_seams(panel, loop, s, {(0, 0): 1.0, (1, 0): 1.0}, min_gap=0.01)
    assert len(seams) == 2
    main = max(seams, key=lambda x: x.n_stitches)
    assert main.n_stitches == 16 and main.reversed
    assert (main.a.start, main.a.end) == pytest.approx((0.1, 0.4)) and (main.b.start, main.b.end) == pytest.approx((0.9, 0.6))
    dart = min(seams, key=lambda x: x.n_stitches)
    assert dart.a.panel == dart.b.panel == 0 and dart.reversed
    assert (dart.a.start, dart.a.end, dart.b.start, dart.b.end) == pytest.approx((0.6, 0.69, 0.8, 0.71))


def test_triangulate_keeps_outline_and_quality():
    th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    outer = np.c_[np.cos(th), np.sin(th)] * 0.2
    hole = (np.c_[np.cos(th[::3]), -np.sin(th[::3])] * 0.05)
    uv, f = triangulate_panel([outer, hole], max_edge=0.02, min_angle=25)
    assert np.array_equal(uv[:80], np.concatenate([outer, hole]))
    a, b, c = uv[f[:, 0]], uv[f[:, 1]], uv[f[:, 2]]
    area = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    assert (area > 0).all()
    assert abs(area.sum() - np.pi * (0.2**2 - 0.05**2)) / (np.pi * 0.2**2) < 0.02
    ang = []
    for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
        u, v = y - x, z - x
        ang.append(np.degrees(np.arccos((u * v).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1))))
    assert np.min(ang) > 24.9


def test_reconstruct_toy_garment(toy):
    g, G = toy
    rec = reconstruct(G, particle_distance=0.01, min_angle=25)
    h = rec.garment
    assert isinstance(h, Garment) and [p.id for p in h.panels] == ["front", "back"]
    assert [p.label for p in h.panels] == ["body_front", "body_back"] and h.meta.category == "tops"
    assert len(h.panels[1].boundary) == 2  # the hole survives
    # two side seams (reversed) and the dart
    assert len(rec.seams) == 3 and all(s.reversed for s in rec.seams)
    assert sum(s.a.panel == s.b.panel == 0 for s in rec.seams) == 1
    # equal point counts: every sub-seam's stitches use distinct vertices on both sides
    st = h.stitches
    assert len(np.unique(st[:, 0], axis=0)) == len(st) and len(np.unique(st[:, 1], axis=0)) == len(st)
    # the stitched vertices coincide in 2D spacing: consecutive stitches ~ particle distance apart
    rep = reconstruction_report(g, h, stitch_tol=0.011)
    assert rep["panel_iou_min"] > 0.99
    assert rep["chamfer_mm"] < 0.5
    assert rep["stitch_f1"]["0.011"]["f1"] > 0.95
    ar = rep["area_ratio"]["panels"]
    assert abs(ar["back"] - 1.0) < 5e-3  # flat back: 2D area = 3D area
    assert set(rec.timings) >= {"contours", "vectorize", "seams", "mesh", "lift", "total"}  # speed: benchmarks/


def test_reconstruct_without_stitches_and_with_external_ones(toy):
    g, G = toy
    h = reconstruct(G, np.zeros((0, 2, 2)), particle_distance=0.02, min_angle=20).garment
    assert len(h.stitches) == 0 and len(h.panels) == 2
    only_dart = G.stitches[-6:]
    r = reconstruct(G, only_dart, particle_distance=0.02, min_angle=20)
    assert len(r.seams) == 1 and r.seams[0].a.panel == r.seams[0].b.panel == 0
    with pytest.raises(ValueError, match="particle_distance"):
        reconstruct(G, particle_distance=0, min_angle=20)


def _square(dx=0.0, scale=1.0):
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * 0.2 + [dx, 0]
    xyz = np.c_[uv * scale, np.zeros(4)]
    return Panel("sq", "unknown", uv, xyz, np.array([[0, 1, 2], [0, 2, 3]]))


def test_metrics_on_known_cases():
    a = _square()
    assert panel_pair_iou(a, a) == pytest.approx(1.0)
    assert panel_pair_iou(a, _square(0.1)) == pytest.approx(1 / 3, abs=0.01)
    ga = Garment("a", (a,))
    gb = Garment("b", (Panel("sq", "unknown", a.uv, a.xyz + [0, 0, 0.001], a.faces),))
    assert panel_iou(ga, Garment("c", (_square(0.1),)))["sq"] == pytest.approx(1 / 3, abs=0.01)
    assert chamfer_mm(ga, gb, n=2000)["chamfer_mm"] == pytest.approx(1.0, abs=1e-3)
    assert area_ratio_stats(Garment("s", (_square(scale=2.0),)))["median"] == pytest.approx(0.25)


def test_stitch_f1_rule(toy):
    g, _ = toy
    assert stitch_f1(g, g)["f1"] == 1.0
    half = Garment("h", g.panels, g.stitches[::2])
    r = stitch_f1(half, g, tol=1e-6)
    assert r["precision"] == 1.0 and r["recall"] == pytest.approx(len(half.stitches) / len(g.stitches))
    flipped = Garment("f", g.panels, g.stitches[:, ::-1])  # end order does not matter
    assert stitch_f1(flipped, g, tol=1e-6)["f1"] == 1.0


def test_reconstruct_noisy_garmage_and_jigsaw_like_stitches(toy):
    """Generated Garmages are soft and noisy and predicted stitches jitter and miss: still a valid garment."""
    from scipy.ndimage import gaussian_filter

    from garmage.garmage_image import Garmage
    from garmage.postprocess import garment_from_garmage

    g, G = toy
    rng = np.random.default_rng(0)
    img = G.images.copy()
    img[..., 3] = np.clip(gaussian_filter(img[..., 3], (0, 0.7, 0.7)) + rng.normal(0, 0.08, img.shape[:3]), 0, 1)
    img[..., :3] += rng.normal(0, 0.01, img[..., :3].shape)
    noisy = Garmage(**{**G.__dict__, "images": img.astype(np.float32)})
    keep = rng.random(len(G.stitches)) > 0.2
    pan = np.floor(G.stitches[keep])  # jitter inside each end's own panel (the panel-pixel domain clamps)
    st = pan + np.clip(G.stitches[keep] - pan + rng.normal(0, 0.5 / G.resolution, pan.shape), 0, 1 - 2**-16)
    h = garment_from_garmage(noisy, st, particle_distance=0.01, min_angle=25, valid_alpha=0.5)
    assert [len(p.boundary) for p in h.panels] == [1, 2]  # speckle islands and holes of noise dropped
    assert min(panel_iou(g, h).values()) > 0.99
    assert stitch_f1(h, g, tol=0.02)["f1"] > 0.9


def test_empty_panel_is_skipped_and_its_stitches_dropped(toy):
    from garmage.garmage_image import Garmage

    g, G = toy
    img = G.images.copy()
    img[0, ..., 3] = 0.0  # the front vanished
    r = reconstruct(Garmage(**{**G.__dict__, "images": img}), particle_distance=0.02, min_angle=20)
    assert [p.id for p in r.garment.panels] == ["back"] and len(r.garment.stitches) == 0
    assert r.skipped and r.skipped[0][0] == 0 and list(r.source_index) == [1]


def test_a_panel_kilometres_wide_is_skipped_not_meshed(toy):
    """A diverged generator's panel (dims x 2000) is refused by the triangle budget in well under a second;
    the rest of the garment is rebuilt."""
    import time

    from garmage.garmage_image import Garmage

    g, G = toy
    dims = G.dims.copy()
    dims[0] *= 2000.0
    t0 = time.perf_counter()
    r = reconstruct(Garmage(**{**G.__dict__, "dims": dims}), particle_distance=0.01, min_angle=20)
    assert time.perf_counter() - t0 < 20.0
    assert [p.id for p in r.garment.panels] == ["back"]
    assert r.skipped[0][0] == 0 and "over the limit" in r.skipped[0][1]


def test_close_seams_translates_panels_so_stitches_meet_and_ignores_a_stray_stitch(two_panel_garment):
    import dataclasses

    from garmage.garment import Panel
    from garmage.postprocess.close import close_seams, panel_translations, seam_gaps

    g = two_panel_garment
    f, b = g.panels
    closed = Panel(b.id, b.label, b.uv, f.xyz.copy(), b.faces, b.warp)            # the sides meet exactly
    shift = np.array([0.04, -0.03, 0.02])
    moved = dataclasses.replace(g, panels=(f, Panel(b.id, b.label, b.uv, closed.xyz + shift, b.faces, b.warp)))
    before = np.median(seam_gaps(moved))
    c = close_seams(moved)
    after = np.median(seam_gaps(c))
    assert before == pytest.approx(np.linalg.norm(shift)) and after < 0.1 * before   # the 5.4 cm gap closes
    t = panel_translations(moved)
    assert np.allclose(t[1] - t[0], -shift, atol=0.01)         # the relative move undoes the offset
    assert [p.uv.tobytes() for p in c.panels] == [p.uv.tobytes() for p in moved.panels]   # pattern kept
    # one stray stitch far off does not drag the panel: the robust weight discounts it
    stray = np.concatenate([moved.stitches, [[[0, 0], [1, 29]]]])
    t2 = panel_translations(dataclasses.replace(moved, stitches=stray))
    assert np.allclose(t2[1] - t2[0], -shift, atol=0.015)
    lone = dataclasses.replace(g, stitches=np.zeros((0, 2, 2), np.int64))
    assert close_seams(lone) is lone                           # no seam: nothing moves
