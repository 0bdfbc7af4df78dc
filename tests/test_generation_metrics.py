"""garmage.generation_metrics on known cases."""

from __future__ import annotations

import numpy as np
import pytest

from garmage import generation_metrics as gm


def test_chamfer_sq_known_shift():
    rng = np.random.default_rng(0)
    a = rng.random((500, 3))
    assert gm.chamfer_sq(a, a) == 0.0
    # two single points 0.1 m apart: 0.01 + 0.01
    assert gm.chamfer_sq(np.zeros((1, 3)), np.array([[0.1, 0, 0]])) == pytest.approx(0.02)
    assert gm.chamfer_sq(np.zeros((0, 3)), a) == float("inf")


def test_mmd_cov_on_a_matrix():
    d = np.array([[1.0, 5.0, 9.0],
                  [2.0, 0.5, 9.0]])          # rows: generated, columns: reference
    mmd, cov = gm.mmd_cov(d)
    assert mmd == pytest.approx((1.0 + 0.5 + 9.0) / 3) and cov == pytest.approx(2 / 3)
    # copies of the reference: MMD 0, COV 1
    rng = np.random.default_rng(1)
    ref = [rng.random((100, 3)) + k for k in range(4)]
    mmd, cov = gm.mmd_cov(gm.chamfer_matrix(ref, ref))
    assert mmd == 0.0 and cov == 1.0
    # every generated garment the same: COV 1/4
    mmd, cov = gm.mmd_cov(gm.chamfer_matrix([ref[0]] * 4, ref))
    assert cov == 0.25 and mmd > 0.5


def test_chamfer_nearest_equals_the_full_matrix_with_fewer_pairs():
    rng = np.random.default_rng(3)
    centres = rng.normal(0, 0.3, (6, 3))                       # clustered "categories", as real garments are
    def cloud():
        c = centres[rng.integers(0, 6)]
        return c + rng.normal(0, 1, (int(rng.integers(50, 300)), 3)) * rng.uniform(0.05, 0.2, 3)
    gen, ref = [cloud() for _ in range(25)], [cloud() for _ in range(30)]
    gen[3] = np.zeros((0, 3))                                  # an empty generated garment: inf everywhere
    M = gm.chamfer_matrix(gen, ref)
    c = gm.chamfer_nearest(gen, ref)
    assert np.array_equal(c.row_min, M.min(1)) and np.array_equal(c.col_min, M.min(0))
    assert np.array_equal(c.row_arg, M.argmin(1)) and c.evaluated < 0.8          # pruned, values bit-identical
    ok = [g for g in gen if len(g)]
    assert gm.mmd_cov_nearest(ok, ref) == gm.mmd_cov(gm.chamfer_matrix(ok, ref))
    rows = gm.chamfer_nearest(ok, ref, cols=False)
    assert np.array_equal(rows.row_arg, gm.chamfer_matrix(ok, ref).argmin(1)) and np.isnan(rows.col_min).all()
    assert rows.evaluated < c.evaluated
    with pytest.raises(ValueError, match="empty"):
        gm.chamfer_nearest([], ref)


def test_occupancy_and_jsd():
    lo, hi = np.zeros(3), np.ones(3)
    g = gm.occupancy([np.array([[0.01, 0.01, 0.01], [0.99, 0.99, 0.99], [2.0, 2.0, 2.0]])], lo, hi, res=4)
    assert g.sum() == 3 and g[0, 0, 0] == 1 and g[3, 3, 3] == 2
    p = np.array([1.0, 0, 0, 0])
    q = np.array([0, 1.0, 0, 0])
    assert gm.jsd(p, p) == 0.0 and gm.jsd(p, q) == pytest.approx(1.0)
    assert gm.jsd([1, 1], [1, 3]) == pytest.approx(0.0487, abs=1e-3)


def test_panel_points_split_evenly_and_shape_figures():
    rng = np.random.default_rng(0)
    pts = gm.panel_points([np.zeros((5, 3)), np.ones((1000, 3)), np.zeros((0, 3))], 100, rng)
    assert pts.shape == (100, 3) and (pts[:, 0] == 0).sum() == 50
    y = np.linspace(0.3, 1.5, 200)
    cloud = np.c_[np.linspace(-0.4, 0.4, 200), y, np.zeros(200)]
    assert gm.hem_height(cloud, 0.0) == pytest.approx(0.3)
    assert gm.arm_span(cloud, 0.0) == pytest.approx(0.8)
    assert gm.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert gm.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
