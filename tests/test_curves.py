"""Plane curves (garmage/curves.py): SVG arcs, Bezier arc length, equal-arc-length sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from garmage.curves import Curve, arc_center, bezier


def test_arc_center_svg_conversion():
    c, r, th1, dth = arc_center((1, 0), (0, 1), 1.0, False, True)
    np.testing.assert_allclose(c, (0, 0), atol=1e-12)
    assert (r, th1, dth) == pytest.approx((1.0, 0.0, math.pi / 2))
    c, r, th1, dth = arc_center((1, 0), (0, 1), 1.0, True, True)
    np.testing.assert_allclose(c, (1, 1), atol=1e-12)
    assert dth == pytest.approx(1.5 * math.pi)
    c, r, th1, dth = arc_center((1, 0), (0, 1), 1.0, False, False)
    np.testing.assert_allclose(c, (1, 1), atol=1e-12)
    assert dth == pytest.approx(-math.pi / 2)
    # A radius too small for the chord is scaled up to a half circle (SVG F.6.6).
    c, r, th1, dth = arc_center((0, 0), (2, 0), 0.5, False, True)
    np.testing.assert_allclose(c, (1, 0), atol=1e-12)
    assert (r, abs(dth)) == pytest.approx((1.0, math.pi))


def test_equal_arc_length_sampling():
    # a quarter circle as an arc: n + 1 points, equal chords, endpoints exact
    arc = Curve("arc", np.array([1.0, 0.0]), np.array([0.0, 1.0]), arc=arc_center((1, 0), (0, 1), 1.0, False, True))
    assert arc.length == pytest.approx(math.pi / 2)
    p = arc.sample(8)
    assert p.shape == (9, 2) and np.array_equal(p[0], [1.0, 0.0]) and np.array_equal(p[-1], [0.0, 1.0])
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-12)
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(d, d[0], rtol=1e-12)
    # a cubic Bezier with a fast and a slow end: parameter steps are unequal, arc-length steps equal
    ctrl = np.array([[0.0, 0.0], [0.05, 0.0], [0.3, 1.0], [1.0, 1.0]])
    c = Curve("bezier", ctrl[0], ctrl[-1], ctrl=ctrl)
    dense = bezier(ctrl, np.linspace(0, 1, 200001))
    assert c.length == pytest.approx(np.linalg.norm(np.diff(dense, axis=0), axis=1).sum(), rel=1e-6)
    q = c.sample(20)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    s = cum[[int(np.argmin(np.linalg.norm(dense - x, axis=1))) for x in q]]   # arc length at each sample
    np.testing.assert_allclose(np.diff(s), c.length / 20, rtol=1e-3)
    chord = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert chord.max() / chord.min() > 1.01                  # chords differ where curvature does: not chord-equal
    line = Curve("line", np.zeros(2), np.array([3.0, 4.0]))
    assert line.length == 5.0 and np.allclose(line.sample(5)[1], [0.6, 0.8])
