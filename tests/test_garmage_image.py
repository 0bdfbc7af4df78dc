"""The Garmage container (garmage/garmage_image.py): the inside threshold, areas, export, summary."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from garmage_cases import synthetic_garment

from garmage.garmage_image import (INSIDE, TOUCHED, Garmage, frame_of, inside, load_garmage, panel_areas,
                                   save_garmage, summarize_garmage, summarize_garmage_file)
from garmage.rasterize import rasterize_garment


@pytest.fixture(scope="module")
def garmage():
    return rasterize_garment(synthetic_garment(), resolution=64)


def test_inside_is_the_one_threshold_rule():
    a = np.array([0.0, 1e-6, 0.25, 0.5 - 1e-7, 0.5, 1.0], np.float32)
    assert inside(a, TOUCHED).tolist() == [False, True, True, True, True, True]
    assert inside(a, INSIDE).tolist() == [False, False, False, False, True, True]
    assert inside(np.zeros(3), 0.0).sum() == 0                              # empty pixels are never inside
    assert torch.equal(inside(torch.tensor(a), INSIDE), torch.tensor(inside(a, INSIDE)))
    with pytest.raises(ValueError, match="threshold"):
        inside(a, 1.5)


def test_areas_at_each_threshold(garmage):
    g = synthetic_garment()
    true = np.array([p.area_2d for p in g.panels])
    cov, touched, half = (panel_areas(garmage), panel_areas(garmage, threshold=TOUCHED),
                          panel_areas(garmage, threshold=INSIDE))
    assert (np.abs(cov - true) / true).max() < 0.01                        # sum(alpha): coverage area
    assert (touched > cov).all() and (np.abs(half - true) / true).max() < 0.02  # touched: biased outwards
    assert (np.abs(cov - true) < touched - true).all()                      # coverage beats the touched count


def test_export_and_summary(tmp_path, garmage):
    path = save_garmage(tmp_path / f"{garmage.id}.npz", garmage)
    with np.load(path, allow_pickle=False) as z:
        assert {"dims", "bbox", "images", "labels", "stitches"} <= set(z.files)
        assert z["images"].dtype == np.float32 and z["bbox"].shape == (2, 6)
    back = load_garmage(path)
    assert isinstance(back, Garmage)
    np.testing.assert_array_equal(back.images, garmage.images)
    np.testing.assert_array_equal(back.stitches, garmage.stitches)
    assert back.caption == garmage.caption and back.panel_ids == garmage.panel_ids
    np.testing.assert_array_equal(frame_of(back, 1).bbox, garmage.bbox[1])  # re-exported from garmage.frames
    s = summarize_garmage_file(path)
    json.dumps(s)
    assert s["panels"] == 2 and s["stitches"] == len(garmage.stitches) and s["finite"]
    a = garmage.images[..., 3]
    assert [p["occupied_px"] for p in s["panel_list"]] == (a > 0).sum(axis=(1, 2)).tolist()
    s5 = summarize_garmage(garmage, threshold=INSIDE)
    assert [p["occupied_px"] for p in s5["panel_list"]] == (a >= 0.5).sum(axis=(1, 2)).tolist()
    assert not list(tmp_path.glob(".*tmp"))
