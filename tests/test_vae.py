"""The Garmage VAE (models/vae.py), on synthetic geometry images."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from garmage.synthetic.toy_panels import toy_panel_images
from models.train import EpochBatches, TrainConfig, seed_everything, train
from garmage.decode import image_points
from garmage.metrics import chamfer_distance
from models.vae import (AttnBlock, GarmageVAE, PanelBatch, VAEConfig, VAELoss, VAELossConfig, VAEOutput,
                        DiagonalGaussian, evaluate_reconstruction, geometry_rmse_mm, mask_geometry, mask_iou,
                        vae_config)


def decoded_points(image, half_extent, center=None):
    """(4, R, R) image -> its inside points (the core's image_points at the VAE's threshold, 0.5)."""
    im = np.moveaxis(np.asarray(image), 0, -1)
    return image_points(im, np.r_[np.zeros(3) if center is None else center, half_extent], threshold=0.5)

torch.set_num_threads(1)


# -- architecture --------------------------------------------------------------------------------------

@pytest.mark.parametrize("size,R", [("tiny", 16), ("tiny", 32), ("cpu", 32), ("cpu", 64), ("paper", 64),
                                    ("cpu", 128), ("cpu", 256), ("paper", 256)])
def test_shapes_image_to_64d_latent_and_back(size, R):
    cfg = vae_config(size, R)
    model = GarmageVAE(cfg).eval()
    x = torch.rand(2, 4, R, R)
    with torch.no_grad():
        z = model.latents(x)
        assert z.shape == (2, 64) and cfg.latent_dim == 64
        assert model.decode(z).shape == (2, 4, R, R)
        out = model(x)
        assert isinstance(out, VAEOutput) and out.recon.shape == (2, 4, R, R) and out.z.shape == (2, 1, 8, 8)
        assert model.reconstruct(x).shape == (2, 4, R, R)


def test_paper_size_has_the_release_block_counts():
    assert vae_config("paper", 256).block_out_channels == (16, 32, 32, 64, 64, 128)
    assert vae_config("paper", 64).block_out_channels == (16, 32, 32, 64)
    c = vae_config("paper", 256)
    assert (c.layers_per_block, c.decoder_layers, c.norm_groups, c.mid_attention, c.patch_size) == (2, 3, 8, True, 1)


def test_paper_size_matches_diffusers_autoencoderkl():
    diffusers = pytest.importorskip("diffusers")
    cfg = vae_config("paper", 64)
    n = len(cfg.block_out_channels)
    ref = diffusers.AutoencoderKL(in_channels=4, out_channels=4, down_block_types=["DownEncoderBlock2D"] * n,
                                  up_block_types=["UpDecoderBlock2D"] * n, block_out_channels=list(cfg.block_out_channels),
                                  layers_per_block=2, latent_channels=1, norm_num_groups=8, sample_size=64).eval()
    ours = GarmageVAE(cfg).eval()
    ours.load_state_dict(ref.state_dict())                    # same parameter names and shapes
    x = torch.rand(2, 4, 64, 64)
    with torch.no_grad():
        a = ours.decode(ours.encode(x).mode())
        b = ref.decode(ref.encode(x).latent_dist.mode()).sample
    assert torch.allclose(a, b, atol=1e-4)


def test_config_validation_and_roundtrip():
    with pytest.raises(ValueError, match="resolution"):
        VAEConfig(resolution=100)
    with pytest.raises(ValueError, match="unknown size"):
        vae_config("huge", 64)
    with pytest.raises(ValueError):
        vae_config("cpu", 48)
    c = vae_config("cpu", 64, mid_attention=True)
    assert VAEConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown keys"):
        VAEConfig.from_dict({**c.to_dict(), "extra": 1})


def test_fresh_attention_block_is_identity():
    model = GarmageVAE(vae_config("tiny", 16, mid_attention=True))
    blk = next(m for m in model.modules() if isinstance(m, AttnBlock))
    x = torch.randn(2, 32, 8, 8)
    assert torch.equal(blk(x), x)


def test_posterior_kl_and_sampling():
    params = torch.zeros(3, 2, 8, 8)                          # mean 0, logvar 0 -> N(0, I): KL = 0
    post = DiagonalGaussian(params)
    assert torch.allclose(post.kl(), torch.zeros(3))
    post = DiagonalGaussian(torch.cat([torch.ones(1, 1, 8, 8), torch.zeros(1, 1, 8, 8)], 1))
    assert post.kl().item() == pytest.approx(0.5 * 64)
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert torch.equal(post.sample(g1), post.sample(g2))


# -- masking and loss ----------------------------------------------------------------------------------

def test_geometry_masking_probability_and_content():
    torch.manual_seed(0)
    x = torch.rand(20000, 4, 2, 2) + 0.1
    out, drop = mask_geometry(x, 0.25)
    frac = drop.float().mean().item()
    assert abs(frac - 0.25) < 4 * math.sqrt(0.25 * 0.75 / 20000)
    assert torch.all(out[drop, :3] == 0) and torch.equal(out[drop, 3], x[drop, 3])     # silhouette kept
    assert torch.equal(out[~drop], x[~drop])
    assert not mask_geometry(x, 0.0)[1].any() and mask_geometry(x, 1.0)[1].all()
    # the loss applies it to the encoder input only
    seen = []

    class Spy(torch.nn.Module):
        def forward(self, xin, sample=True):
            seen.append(xin)
            return VAEOutput(torch.zeros_like(xin), DiagonalGaussian(torch.zeros(len(xin), 2, 8, 8)), torch.zeros(1))

    terms = VAELoss(VAELossConfig(mask_prob=1.0))(Spy(), PanelBatch(x[:8]))
    assert torch.all(seen[0][:, :3] == 0) and terms["masked_frac"].item() == 1.0
    assert terms["xyz_mse"].item() > 0                                                 # target keeps the xyz


def test_inside_loss_ignores_xyz_outside_the_panel():
    x = torch.zeros(1, 4, 8, 8)
    x[:, 3, 2:6, 2:6] = 1
    x[:, :3, 2:6, 2:6] = 0.5

    class Fixed(torch.nn.Module):
        def __init__(self, rec):
            super().__init__()
            self.rec = rec

        def forward(self, xin, sample=True):
            return VAEOutput(self.rec, DiagonalGaussian(torch.zeros(1, 2, 8, 8)), torch.zeros(1))

    rec = x.clone()
    rec[:, :3, 0, 0] = 9.0                                   # garbage xyz outside the panel
    inside = VAELoss(VAELossConfig(mask_prob=0.0))(Fixed(rec), PanelBatch(x))
    plain = VAELoss(VAELossConfig(mask_prob=0.0, geometry="all"))(Fixed(rec), PanelBatch(x))
    assert inside["loss"].item() == pytest.approx(0.0) and plain["loss"].item() > 0.5


def test_tiny_vae_training_loss_halves():
    imgs, hs = toy_panel_images(128, 32, seed=0)
    X = torch.from_numpy(imgs).permute(0, 3, 1, 2).contiguous()
    data = EpochBatches(len(X), 16, lambda i: PanelBatch(X[i]), seed=0)
    seed_everything(0)
    model = GarmageVAE(vae_config("tiny", 32))
    r = train(model, VAELoss(), data, TrainConfig(steps=150, lr=2e-3, warmup_steps=10, progress=False, seed=0))
    losses = [h["loss"] for h in r.history]
    first, last = np.mean(losses[:5]), np.mean(losses[-5:])
    assert last <= 0.5 * first, (first, last)
    ev = evaluate_reconstruction(model, X[:16], hs[:16])
    assert ev["iou"] > 0.6 and ev["sil_iou"] > 0.6


# -- metrics -------------------------------------------------------------------------------------------

def test_metrics_on_known_cases():
    t = np.zeros((1, 4, 8, 8), np.float32)
    t[0, 3, :4, :4] = 1                                      # 16 px
    p = np.zeros_like(t)
    p[0, 3, :4, :2] = 1                                      # 8 px, all inside
    assert mask_iou(p, t)[0] == pytest.approx(0.5)
    assert mask_iou(np.zeros_like(t), np.zeros_like(t))[0] == 1.0
    p = t.copy()
    p[0, 0, :4, :4] = 0.1                                    # x off by 0.1 normalised
    s = np.array([[0.5, 1.0, 1.0]], np.float32)              # x half-extent 0.5 m -> 50 mm
    assert geometry_rmse_mm(p, t, s)[0] == pytest.approx(50.0, rel=1e-5)
    assert geometry_rmse_mm(np.moveaxis(p, 1, -1), np.moveaxis(t, 1, -1), s)[0] == pytest.approx(50.0, rel=1e-5)
    pts = decoded_points(t[0], s[0], center=np.array([1.0, 2.0, 3.0]))
    assert pts.shape == (16, 3) and np.allclose(pts, [1.0, 2.0, 3.0])
    a = np.random.default_rng(0).normal(size=(50, 3))
    assert chamfer_distance(a, a) == 0.0
    assert chamfer_distance(a, a + [0.0, 0.0, 1e-3]) == pytest.approx(1e-3)
    assert chamfer_distance(a, np.zeros((0, 3))) == math.inf


def test_sigmoid_alpha_decodes_in_unit_range_and_its_loss_is_zero_at_the_target():
    torch.manual_seed(0)
    model = GarmageVAE(vae_config("tiny", 32, alpha_activation="sigmoid"))
    x = torch.rand(3, 4, 32, 32)
    with torch.no_grad():
        out = model(x)
        a = model.decode(out.z)[:, 3]
    assert torch.all((a > 0) & (a < 1)) and torch.allclose(out.recon[:, 3], torch.sigmoid(out.raw[:, 3]))
    assert torch.allclose(out.recon[:, :3], out.raw[:, :3])
    # the alpha term is the Bernoulli KL: 0 when the logits are exactly logit(target), > 0 otherwise
    t = torch.zeros(1, 4, 8, 8)
    t[0, 3, 2:6, 2:6] = 1.0
    t[0, 3, 2, 2:6] = 0.3                                                    # coverage on the outline
    t[0, :3, 2:6, 2:6] = 0.4

    class Fixed(torch.nn.Module):
        def __init__(self, logit):
            super().__init__()
            self.logit = logit

        def forward(self, xin, sample=True):
            raw = torch.cat([t[:, :3], self.logit], dim=1)
            rec = torch.cat([raw[:, :3], torch.sigmoid(raw[:, 3:])], dim=1)
            return VAEOutput(rec, DiagonalGaussian(torch.zeros(1, 2, 8, 8)), torch.zeros(1), raw)

    exact = torch.logit(t[:, 3:].clamp(1e-6, 1 - 1e-6))
    lossf = VAELoss(VAELossConfig(mask_prob=0.0, kl_weight=0.0))
    assert lossf(Fixed(exact), PanelBatch(t))["loss"].item() == pytest.approx(0.0, abs=1e-4)
    off = lossf(Fixed(exact + 1.0), PanelBatch(t))
    assert off["alpha_loss"].item() > 1e-3 and off["xyz_mse"].item() == pytest.approx(0.0)
    with pytest.raises(ValueError, match="alpha_activation"):
        vae_config("tiny", 32, alpha_activation="relu")


def test_mirror_augmentation_is_the_sagittal_mirror_of_the_panel():
    from models.vae import mirror_panels

    torch.manual_seed(0)
    x = torch.rand(64, 4, 8, 8)
    assert mirror_panels(x, 0.0) is x
    m = mirror_panels(x, 1.0)
    assert torch.equal(m[:, 0], -x[:, 0].flip(-1)) and torch.equal(m[:, 1:], x[:, 1:].flip(-1))
    assert torch.equal(mirror_panels(m, 1.0), x)                             # an involution
    half = mirror_panels(x, 0.5)
    flipped = torch.tensor([torch.equal(half[i], m[i]) for i in range(64)])
    kept = torch.tensor([torch.equal(half[i], x[i]) for i in range(64)])
    assert torch.all(flipped ^ kept) and 16 <= int(flipped.sum()) <= 48
    # the decoded 3D points of the mirrored image are the source points with x negated (about the centre)
    t = torch.zeros(1, 4, 8, 8)
    t[0, 3, 1:5, 2:7] = 1.0
    t[0, 0, 1:5, 2:7] = torch.linspace(-0.9, 0.7, 5)
    t[0, 1, 1:5, 2:7] = torch.linspace(-0.5, 0.5, 4)[:, None]
    s = np.array([0.2, 0.3, 0.1])
    p0 = decoded_points(t[0], s)
    p1 = decoded_points(mirror_panels(t, 1.0)[0], s)
    assert chamfer_distance(p1, p0 * np.array([-1.0, 1.0, 1.0])) == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="mirror_prob"):
        VAELossConfig(mirror_prob=1.5)


def test_toy_panel_images_are_valid_garmages():
    imgs, hs = toy_panel_images(24, 32, seed=5, polygons=True, harmonics=5, ripple=True)
    assert imgs.shape == (24, 32, 32, 4) and hs.shape == (24, 3) and imgs.dtype == np.float32
    inside = imgs[..., 3] >= 0.5
    assert np.all(np.abs(imgs[..., :3]) <= 1 + 1e-5) and np.all(imgs[~inside][:, :3] == 0)
    # bbox-normalised: each channel spans [-1, 1] over the outline
    for i in range(24):
        xyz = imgs[i][inside[i]][:, :3]
        assert np.allclose(xyz.min(0), -1, atol=1e-4) and np.allclose(xyz.max(0), 1, atol=1e-4)
    again, _ = toy_panel_images(24, 32, seed=5, polygons=True, harmonics=5, ripple=True)
    assert np.array_equal(imgs, again)
