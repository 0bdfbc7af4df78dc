"""Panel frames (garmage/frames.py): warp rotation, normalisation, pixel coordinates and their inverse."""

from __future__ import annotations

import numpy as np
from garmage_cases import curved_panel

from garmage.frames import MIN_HALF_EXTENT, panel_frame, warp_rotation


def test_frame_normalises_and_inverts():
    p = curved_panel("p", "body_front", size=(0.3, 0.5), warp_deg=150.0, flat=True)
    fr = panel_frame(p.uv, p.xyz, p.warp)
    np.testing.assert_allclose(fr.dims, [0.5, 0.3], atol=1e-9)             # (h, w): warp then weft
    w = np.array([np.cos(np.deg2rad(150.0)), np.sin(np.deg2rad(150.0))])
    c, s = np.cos(warp_rotation(w)), np.sin(warp_rotation(w))
    np.testing.assert_allclose(np.array([[c, -s], [s, c]]) @ w, [0.0, 1.0], atol=1e-12)
    n = fr.normalise_uv(p.uv)
    np.testing.assert_allclose(n.min(0), -1.0, atol=1e-12)
    np.testing.assert_allclose(n.max(0), 1.0, atol=1e-12)
    q = fr.pixel_coords(p.uv)
    assert q.min() >= -1e-12 and q.max() <= 1 + 1e-12
    # the neckline cut (top of the warp-up panel) is at small rows: q_row = (1 - p_v) / 2
    top = np.argmax(n[:, 1])
    assert q[top, 1] < 1e-12
    # panel-frame metres back to the pattern frame
    local = n * fr.dims[::-1] / 2
    np.testing.assert_allclose(fr.pattern_uv(local), p.uv, atol=1e-12)
    assert fr.bbox[5] == MIN_HALF_EXTENT and np.allclose(fr.normalise_xyz(p.xyz)[:, 2], 0.0)
