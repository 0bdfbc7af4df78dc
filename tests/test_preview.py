"""Contact sheets (garmage.render): size of the PNG and something drawn in every cell."""

from __future__ import annotations

import numpy as np

from garmage.render import contact_sheet
from garmage.synthetic import generate_garment


def test_contact_sheet_renders_every_cell(tmp_path):
    gs = [generate_garment(i, 2, category=c) for i, c in enumerate(("skirts", "tops", "pants", "dresses"))]
    out = contact_sheet(gs, tmp_path / "sheet.png", cols=2, dpi=60)
    assert out.exists() and not list(tmp_path.glob(".*.tmp"))
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    # 2 x 2 cells of 4.2 x 2.3 inches at 60 dpi
    assert img.shape[0] == round(2 * 2.3 * 60) and img.shape[1] == round(2 * 4.2 * 60)
    rgb = img[..., :3]
    h, w = rgb.shape[0] // 2, rgb.shape[1] // 2
    for r in range(2):
        for c in range(2):
            cell = rgb[r * h:(r + 1) * h, c * w:(c + 1) * w]
            nonwhite = (cell < 0.95).any(axis=-1)
            assert nonwhite.mean() > 0.05, (r, c)
            # coloured pixels (garment panels), not only the grey avatar
            sat = cell.max(axis=-1) - cell.min(axis=-1)
            assert (sat > 0.2).mean() > 0.005, (r, c)
