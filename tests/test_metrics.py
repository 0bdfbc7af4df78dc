"""Measurements (garmage/metrics.py): Chamfer distance, surface sampling, the rasterize -> decode round trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from garmage_cases import synthetic_garment

from garmage.frames import MIN_HALF_EXTENT
from garmage.metrics import chamfer_distance, roundtrip_errors, sample_mesh_surface
from garmage.rasterize import rasterize_garment

REPO = Path(__file__).resolve().parents[1]
GARMENTCODE = sorted((REPO / "garmage" / "data" / "garmentcode").glob("*.json"))
GLB = REPO.parent / "shared" / "data" / "garmageset" / "00005.glb"


def test_chamfer_and_surface_sampling_known_cases():
    a = np.random.default_rng(0).normal(size=(50, 3))
    assert chamfer_distance(a, a) == 0.0
    assert chamfer_distance(a, a + [0.0, 0.0, 1e-3]) == pytest.approx(1e-3)
    assert chamfer_distance(a, np.zeros((0, 3))) == math.inf and chamfer_distance(a[:0], a[:0]) == 0.0
    # a unit square in z = 0: samples inside it, uniform (mean at the centre), same seed = same points
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    s = sample_mesh_surface(V, F, 20000, seed=3)
    assert s.shape == (20000, 3) and (s[:, 2] == 0).all() and s[:, :2].min() >= 0 and s[:, :2].max() <= 1
    np.testing.assert_allclose(s[:, :2].mean(0), [0.5, 0.5], atol=0.01)
    assert np.array_equal(s, sample_mesh_surface(V, F, 20000, seed=3))


def test_roundtrip_quality_synthetic():
    garment = synthetic_garment()
    e = roundtrip_errors(garment, rasterize_garment(garment))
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
