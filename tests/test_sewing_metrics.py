"""garmage/sewing_metrics.py on hand-built garments with exact expected values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from garmage.sewing_metrics import (aggregate_sewing_metrics, garment_sewing_counts, mutual_nearest_stitches,
                                    panel_adjacency, sewing_metrics, stitch_pairs)


def _garment():
    """Three panels on a line: panel 0 = points 0-3, panel 1 = 4-7, panel 2 = 8-9 (x in metres).

    True stitches: 0-4, 1-5 (panels 0/1), 2-3 (a dart on panel 0); points 6-9 unstitched.
    """
    xyz = np.zeros((10, 3))
    xyz[:, 0] = np.arange(10) * 0.1
    panel = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
    tp = np.full(10, -1)
    tp[[0, 4, 1, 5, 2, 3]] = [4, 0, 5, 1, 3, 2]
    return xyz, panel, tp, tp >= 0


def test_stitch_pairs_and_adjacency():
    xyz, panel, tp, _ = _garment()
    assert stitch_pairs(tp).tolist() == [[0, 4], [1, 5], [2, 3]]
    assert stitch_pairs(np.array([1, 1, -1])).tolist() == [[0, 1]]          # self-pair dropped
    A = panel_adjacency(tp, panel, 3)
    assert A.tolist() == [[True, True, False], [True, False, False], [False, False, False]]
    assert panel_adjacency(tp, panel, 3, min_stitches=2).tolist() == [[False, True, False], [True, False, False],
                                                                       [False, False, False]]


def test_perfect_prediction():
    xyz, panel, tp, ts = _garment()
    m = sewing_metrics(ts, tp, ts, tp, xyz, panel, 3)
    for k in ("CP", "CR", "cls_acc", "AMD_coverage", "tACC_paper", "tP_paper", "panel_precision", "panel_recall",
              "stitch_precision", "stitch_recall", "stitch_f1"):
        assert m[k] == 1.0, k
    assert m["AMD_mm"] == 0.0 and m["paper_skipped"] == 0.0


def test_known_errors_give_exact_values():
    xyz, panel, tp, ts = _garment()
    ps = ts.copy()
    ps[[3, 6]] = [False, True]                 # a missed sewing point (3) and a false one (6)
    pp = np.full(10, -1)
    pp[[0, 4, 1, 5, 2, 6]] = [4, 0, 6, 1, 8, 2]   # 1 -> 6 (true 5, 100 mm off), 2 -> 8 (true 3, 500 mm), 6 -> 2
    m = sewing_metrics(ps, pp, ts, tp, xyz, panel, 3, tol=0.01)
    # classifier: TP = {0,1,2,4,5}, FP = {6}, FN = {3}, TN = {7,8,9}
    assert m["CP"] == pytest.approx(5 / 6) and m["CR"] == pytest.approx(5 / 6) and m["cls_acc"] == pytest.approx(0.8)
    # AMD over points with both: 0 (0), 4 (0), 1 (|x6 - x5| = 100 mm), 5 (0), 2 (|x8 - x3| = 500 mm)
    assert m["AMD_mm"] == pytest.approx(600 / 5) and m["AMD_coverage"] == pytest.approx(5 / 6)
    # predicted stitches {0,4} {1,5} {1,6} {2,8} {2,6}: panel pairs (0,1), (0,2); true (0,0), (0,1)
    Ap = [[0, 1, 1], [1, 0, 0], [1, 0, 0]]
    At = [[1, 1, 0], [1, 0, 0], [0, 0, 0]]
    assert m["tACC_paper"] == pytest.approx((np.array(Ap) == np.array(At)).mean())   # 6 / 9
    assert m["tACC_paper"] == pytest.approx(6 / 9) and m["tP_paper"] == pytest.approx(2 / 4)
    assert m["panel_precision"] == pytest.approx(1 / 2) and m["panel_recall"] == pytest.approx(1 / 2)
    # point stitches at 10 mm: predicted 0-4 and 1-5 correct of 5; true 0-4, 1-5 found of 3
    assert m["stitch_precision"] == pytest.approx(2 / 5) and m["stitch_recall"] == pytest.approx(2 / 3)
    assert m["stitch_f1"] == pytest.approx(2 * 0.4 * (2 / 3) / (0.4 + 2 / 3))
    # at 150 mm: {1,6} ~ {1,5} (ends 0 and 100 mm) and {2,6} ~ {1,5} (100 and 100 mm) count too; {2,8} does not
    m2 = sewing_metrics(ps, pp, ts, tp, xyz, panel, 3, tol=0.15)
    assert m2["stitch_precision"] == pytest.approx(4 / 5)


def test_paper_variant_skips_a_garment_missing_a_panel_and_strict_does_not():
    xyz, panel, tp, ts = _garment()
    good = garment_sewing_counts(ts, tp, ts, tp, xyz, panel, 3)
    # the same garment declared with 4 panels: panel 3 has no point -> skipped in tACC/tP, counted in strict
    pp = np.full(10, -1)
    pp[[6, 7]] = [7, 6]                         # a wrong stitch within panel 1
    bad = garment_sewing_counts(ts, pp, ts, tp, xyz, panel, 4)
    assert bad["skipped"] == 1.0 and math.isnan(bad["tacc_paper"])
    m = aggregate_sewing_metrics([good, bad])
    assert m["tACC_paper"] == 1.0 and m["paper_skipped"] == 1.0 and m["garments"] == 2.0
    # strict: true panel pairs (0,0), (0,1) in both garments -> 4; predicted: 2 right + (1,1) wrong
    assert m["panel_precision"] == pytest.approx(2 / 3) and m["panel_recall"] == pytest.approx(2 / 4)
    # no predicted entry at all: tP undefined for that garment (nan), tACC still counted
    none = garment_sewing_counts(np.zeros(10, bool), np.full(10, -1), ts, tp, xyz, panel, 3)
    assert math.isnan(none["tp_paper"]) and none["tacc_paper"] == pytest.approx(6 / 9)
    assert aggregate_sewing_metrics([none])["CP"] != aggregate_sewing_metrics([none])["CP"]   # nan: no positive


def test_mutual_nearest_baseline():
    # two panels facing each other 2 mm apart along x, a third far away
    x = np.arange(5) * 0.01
    xyz = np.concatenate([np.c_[x, np.zeros(5), np.zeros(5)], np.c_[x, np.full(5, 0.002), np.zeros(5)],
                          [[1.0, 1.0, 1.0]]])
    panel = np.array([0] * 5 + [1] * 5 + [2])
    p = mutual_nearest_stitches(xyz, panel, 0.005)
    assert p.tolist() == [5, 6, 7, 8, 9, 0, 1, 2, 3, 4, -1]
    assert (mutual_nearest_stitches(xyz, panel, 0.001) == -1).all()      # threshold below the gap
    # non-mutual: point 10 moved next to point 4: 4's nearest is 9 (2 mm) but 10's nearest is 4 (not mutual)
    xyz[10] = [0.04, -0.003, 0.0]
    p = mutual_nearest_stitches(xyz, panel, 0.005)
    assert p[10] == -1 and p[4] == 9 and p[9] == 4
    with pytest.raises(ValueError, match="different lengths"):
        garment_sewing_counts(np.zeros(3, bool), np.full(3, -1), np.zeros(3, bool), np.full(3, -1), xyz, panel)
