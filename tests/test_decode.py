"""Decoding Garmages (garmage/decode.py): points, grid meshes, trimesh export; soft alpha of a VAE output."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from garmage_cases import synthetic_garment

from garmage.decode import decode_image, decode_panels, decode_points, decoded_mesh, image_points
from garmage.frames import panel_frame
from garmage.garmage_image import INSIDE, TOUCHED
from garmage.rasterize import rasterize_garment

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def garment():
    return synthetic_garment()


@pytest.fixture(scope="module")
def garmage(garment):
    return rasterize_garment(garment, resolution=128)


def test_decode_panels_mesh_and_pattern(garment, garmage):
    dec = decode_panels(garmage, threshold=TOUCHED)
    for i, d in enumerate(dec):
        assert d.faces.max() < len(d.xyz)
        a, b, c = d.uv[d.faces[:, 0]], d.uv[d.faces[:, 1]], d.uv[d.faces[:, 2]]
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        assert (cross > 0).all()  # counter-clockwise in the panel frame
        # pattern_uv undoes centring and warp rotation: decoded 2D lands inside the source's 2D bbox
        uv = d.pattern_uv(panel_frame(garment.panels[i].uv, garment.panels[i].xyz, garment.panels[i].warp))
        lo, hi = garment.panels[i].uv.min(0), garment.panels[i].uv.max(0)
        assert (uv >= lo - 0.01).all() and (uv <= hi + 0.01).all()
    # the threshold is the caller's: on ground truth, 0.5 drops exactly the outline pixels of coverage < 0.5
    a = garmage.images[..., 3]
    pts0, lab0 = decode_points(garmage, threshold=TOUCHED)
    pts5, _ = decode_points(garmage, threshold=INSIDE)
    assert len(pts0) == int((a > 0).sum()) and len(pts5) == int((a >= 0.5).sum()) < len(pts0)
    assert np.array_equal(np.bincount(lab0), (a > 0).sum(axis=(1, 2)))
    np.testing.assert_array_equal(pts0[lab0 == 1], image_points(garmage.images[1], garmage.bbox[1], threshold=0.0))
    with pytest.raises(TypeError):
        decode_points(garmage)  # no default: every call site says which Garmage it reads
    # an empty image decodes to nothing, without error
    empty = decode_image(np.zeros((8, 8, 4), np.float32), np.array([0.1, 0.1]), np.r_[0, 0, 0, 1e-3, 1e-3, 1e-3],
                         threshold=TOUCHED)
    assert len(empty.xyz) == 0 and len(empty.faces) == 0


def test_decoded_mesh_exports_with_trimesh(tmp_path, garment, garmage):
    import trimesh

    from garmage.mesh import triangle_areas_3d

    m = decoded_mesh(garmage, threshold=INSIDE)
    dec = decode_panels(garmage, threshold=INSIDE)
    assert len(m.vertices) == sum(len(d.xyz) for d in dec) and len(m.faces) == sum(len(d.faces) for d in dec)
    assert np.array_equal(np.bincount(m.metadata["panel"]), [len(d.faces) for d in dec])
    # the grid mesh joins pixel centres: its area is the panels' 3D area less about half a pixel of outline
    true = sum(triangle_areas_3d(p.xyz, p.faces).sum() for p in garment.panels)
    assert 0.95 * true < m.area < true
    path = tmp_path / "decoded.ply"
    m.export(path)
    back = trimesh.load(path, process=False)
    assert back.faces.shape == m.faces.shape and np.allclose(back.vertices, m.vertices, atol=1e-6)


def test_vae_reconstruction_has_soft_alpha_decoded_at_inside():
    """A briefly trained tiny VAE (sigmoid alpha): ``alpha > 0`` is the full square, 0.5 is the panel."""
    from garmage.synthetic.toy_panels import toy_panel_images
    from models.vae import GarmageVAE, PanelBatch, VAELoss, VAELossConfig, mask_iou, vae_config

    imgs, hs = toy_panel_images(4, 32, seed=1)
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).contiguous()
    torch.manual_seed(0)
    model = GarmageVAE(vae_config("tiny", 32))
    assert model.config.alpha_activation == "sigmoid"
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    loss_fn = VAELoss(VAELossConfig(mask_prob=0.0))
    losses = []
    for _ in range(40):
        loss = loss_fn(model, PanelBatch(x))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    rec = model.reconstruct(x).permute(0, 2, 3, 1).numpy()                 # (4, 32, 32, 4), alpha in (0, 1)
    assert rec[..., 3].min() > 0                                            # soft: nowhere exactly 0
    gt = (imgs[..., 3] >= 0.5).sum(axis=(1, 2))
    for i in range(len(rec)):
        bbox = np.r_[0.0, 0.0, 0.0, hs[i]]
        n_touched = len(decode_image(rec[i], np.ones(2), bbox, threshold=TOUCHED).xyz)
        n_inside = len(decode_image(rec[i], np.ones(2), bbox, threshold=INSIDE).xyz)
        assert n_touched == 32 * 32                                         # the full square
        assert abs(n_inside - gt[i]) < 0.25 * gt[i] and n_inside < 0.7 * n_touched
    assert mask_iou(rec, imgs).mean() > 0.8
