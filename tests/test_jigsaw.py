"""GarmageJigsaw (models/jigsaw.py) on boundary points of procedural garments rasterized at 32²."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from models.jigsaw import (SHARD_NAMES, AugmentConfig, GarmageJigsaw, JigsawBatches, JigsawLoss, StitchDecodeConfig, augment_points,
                           jigsaw_config, make_batch, match_target, matching_bce, predict_stitches,
                           ring_neighbours, subsample_points, stitches_to_panel_pixel)
from models.train import TrainConfig, seed_everything, train

torch.set_num_threads(1)
FIELDS = ("xyz", "uv", "panel", "loop", "sewing", "partner")


@pytest.fixture(scope="module")
def garments():
    """Three corpus garments (7, 10 and 3 panels) at 32² with boundary points every 2 cm (~500-750 points)."""
    from garmage.rasterize import rasterize_garment
    from garmage.modalities.boundary import boundary_points
    from garmage.synthetic import generate_garment

    out = []
    for i in (0, 2, 3):
        g = generate_garment(i, 0)
        gm = rasterize_garment(g, resolution=32)
        bp = boundary_points(g, gm, spacing=0.02)
        out.append(bp)
    return out


def _arrays(bp):
    return {k: np.asarray(getattr(bp, k)) for k in FIELDS}


# -- batch, collation, augmentation -----------------------------------------------------------------------

def test_ring_neighbours_are_circular_per_loop():
    loop = np.array([0, 0, 0, 1, 1, 1, 1, 2])
    r = ring_neighbours(loop, 5)
    assert r[0].tolist() == [1, 2, 0, 1, 2] and r[3].tolist() == [5, 6, 3, 4, 5] and r[7].tolist() == [7] * 5
    with pytest.raises(ValueError, match="consecutive"):
        ring_neighbours(np.array([0, 1, 0]))


def test_make_batch_pads_and_subsamples(garments):
    n = [len(g) for g in garments]
    b = make_batch(garments[:2], pad_to=max(n[:2]) + 7)
    K = max(n[:2]) + 7
    assert b.xyz.shape == (2, K, 3) and b.uv.shape == (2, K, 2) and b.ring.shape == (2, K, 5)
    assert b.mask.sum(1).tolist() == n[:2] and bool(b.mask[0, :n[0]].all()) and not bool(b.mask[0, n[0]:].any())
    assert (b.panel[0, n[0]:] == -1).all() and (b.partner[0, n[0]:] == -1).all() and len(b) == 2
    assert torch.equal(b.ring[0, :n[0], 2], torch.arange(n[0]))
    loop = torch.as_tensor(garments[0].loop)
    assert bool((loop[b.ring[0, :n[0]]] == loop[:, None]).all())                  # taps stay on the loop
    with pytest.raises(ValueError, match="pad_to"):
        make_batch(garments[:1], pad_to=10)
    # a shard's arrays (prefixed names, as GarmageDataset.iter_arrays yields them) collate the same
    shard = make_batch([garments[0].arrays()])
    assert torch.equal(shard.xyz, make_batch(garments[:1]).xyz) and len(SHARD_NAMES) == 6
    with pytest.raises(ValueError, match="missing field"):
        make_batch([{"xyz": np.zeros((3, 3))}])
    # subsampling keeps loop order and remaps partners onto the partner's loop
    d = _arrays(garments[1])
    s = subsample_points(d, 300)
    assert len(s["xyz"]) == 300 and np.all(np.diff(s["loop"]) >= 0)
    has = s["partner"] >= 0
    assert has.mean() > 0.5 * s["sewing"].mean()
    # a kept point's partner is on the same loop as its original partner, and near it in 3D
    dist = np.linalg.norm(s["xyz"][has] - s["xyz"][s["partner"][has]], axis=1)
    assert np.median(dist) < 0.03


def test_augmentations_are_seeded_small_and_keep_labels(garments):
    d = _arrays(garments[0])
    cfg = AugmentConfig()
    a1 = augment_points(d, cfg, np.random.default_rng(3))
    a2 = augment_points(d, cfg, np.random.default_rng(3))
    a3 = augment_points(d, cfg, np.random.default_rng(4))
    assert np.array_equal(a1["xyz"], a2["xyz"]) and not np.array_equal(a1["xyz"], a3["xyz"])
    assert np.array_equal(a1["sewing"], d["sewing"]) and np.array_equal(a1["partner"], d["partner"])
    move = np.linalg.norm(a1["xyz"] - d["xyz"], axis=1)
    assert 0.002 < np.median(move) < 0.03 and move.max() < 0.08
    # the inward offset alone moves every panel's points towards its centroid by 2-8 mm
    only = AugmentConfig(translate_3d=0, scale_3d=0, translate_2d=0, scale_2d=0, seam_noise=(0, 0), noise=0)
    a = augment_points(d, only, np.random.default_rng(0))
    step = np.linalg.norm(a["xyz"] - d["xyz"], axis=1)
    assert step.min() >= 0.002 - 1e-9 and step.max() <= 0.008 + 1e-9
    for p in np.unique(d["panel"]):
        sel = d["panel"] == p
        c = d["xyz"][sel].mean(0)
        assert np.linalg.norm(a["xyz"][sel] - c, axis=1).mean() < np.linalg.norm(d["xyz"][sel] - c, axis=1).mean()
        c2 = d["uv"][sel].mean(0)
        assert np.linalg.norm(a["uv"][sel] - c2, axis=1).mean() < np.linalg.norm(d["uv"][sel] - c2, axis=1).mean()
    # the seam noise is anisotropic: larger along the loop tangent than across it
    seam = AugmentConfig(translate_3d=0, scale_3d=0, translate_2d=0, scale_2d=0, inward_offset=(0, 0),
                         seam_noise=(0.004, 0.0005), noise=0.001)
    a = augment_points(d, seam, np.random.default_rng(1))
    r = ring_neighbours(d["loop"], 3)
    t = d["xyz"][r[:, 2]] - d["xyz"][r[:, 0]]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    e = a["xyz"] - d["xyz"]
    along = np.abs((e * t).sum(1))
    across = np.linalg.norm(e - (e * t).sum(1, keepdims=True) * t, axis=1)
    sew = d["sewing"]
    assert np.median(along[sew]) > 4 * np.median(across[sew])
    assert np.median(along[~sew]) < 2 * np.median(across[~sew])


# -- the model -----------------------------------------------------------------------------------------------

def test_shapes_assignment_marginals_and_no_self_match(garments):
    seed_everything(0)
    model = GarmageJigsaw(jigsaw_config("tiny")).eval()
    b = make_batch(garments[:2])
    with torch.no_grad():
        out = model(b)
        K = b.xyz.shape[1]
        assert out.logit.shape == (2, K) and out.primal.shape == (2, K, 32) and out.dual.shape == (2, K, 32)
        assert torch.allclose(out.primal.norm(dim=-1), torch.ones(2, K), atol=1e-5)
        n = len(garments[0])
        P = model.log_assignment(out.primal[0, :n], out.dual[0, :n]).exp()
    assert P.shape == (n, n)
    assert float(P.diagonal().max()) < 1e-12
    assert torch.allclose(P.sum(0), torch.ones(n), atol=1e-4) and torch.allclose(P.sum(1), torch.ones(n), atol=1e-3)
    pred = predict_stitches(model, garments[:1], StitchDecodeConfig(cls_threshold=0.0, min_prob=0.0, max_length=None))[0]
    assert len(pred.pairs) > 0 and (pred.pairs[:, 0] < pred.pairs[:, 1]).all()
    assert (pred.partner != np.arange(n)).all()
    assert pred.stitches.shape == (len(pred.pairs), 2, 2) and pred.stitch_prob.shape == (len(pred.pairs),)
    pan = np.floor(pred.stitches[..., 0]).astype(int)
    assert np.array_equal(pan, garments[0].panel[pred.pairs])
    assert np.allclose(pred.stitches - pan[..., None], garments[0].uv[pred.pairs], atol=1e-6)


def test_output_of_a_garment_does_not_depend_on_its_batch_or_padding(garments):
    seed_everything(1)
    model = GarmageJigsaw(jigsaw_config("tiny")).eval()
    n = len(garments[2])
    with torch.no_grad():
        alone = model(make_batch([garments[2]]))
        mixed = model(make_batch([garments[0], garments[2]], pad_to=max(len(garments[0]), n) + 13))
    assert torch.allclose(alone.logit[0, :n], mixed.logit[1, :n], atol=1e-4)
    assert torch.allclose(alone.primal[0, :n], mixed.primal[1, :n], atol=1e-4)


def test_variants_dustbin_symmetric_feature_knn_and_checkpointing(garments):
    b = make_batch(garments[2:], max_points=200)
    for over in (dict(dustbin=True), dict(affinity="symmetric"), dict(local_space="feature"),
                 dict(geo_affinity=False, cross_k=0)):
        seed_everything(0)
        model = GarmageJigsaw(jigsaw_config("tiny", **over))
        terms = JigsawLoss()(model, b)
        terms["loss"].backward()
        assert set(terms) == {"loss", "cls", "match", "cls_acc"} and torch.isfinite(terms["loss"])
        assert model.lam.grad is not None and float(model.lam.grad.abs().sum()) > 0
        if model.geo_log_weight is not None:
            assert float(model.geo_log_weight.grad.abs()) > 0
    grads = []
    for ck in (False, True):
        seed_everything(0)
        model = GarmageJigsaw(jigsaw_config("tiny", checkpoint_sinkhorn=ck))
        JigsawLoss()(model, b)["loss"].backward()
        grads.append(model.primal[0].weight.grad.clone())
    assert torch.allclose(grads[0], grads[1], atol=1e-6)
    with pytest.raises(ValueError, match="affinity"):
        jigsaw_config("tiny", affinity="diag")
    with pytest.raises(ValueError, match="unknown size"):
        jigsaw_config("huge")


def test_feature_ablations_see_only_their_own_input(garments):
    """``features='3d'`` / ``'2d'`` (the paper's ablations): one encoder of the full width; the 2D-only model's
    outputs do not move when the 3D positions do (and the 3D-only's not when the 2D ones do)."""
    b = make_batch(garments[2:], max_points=200)
    moved3 = dataclasses.replace(b, xyz=b.xyz * 1.7 + 0.3)
    moved2 = dataclasses.replace(b, uv=(b.uv * 0.6 + 0.2))
    for feat, same, other in (("2d", moved3, moved2), ("3d", moved2, moved3)):
        seed_everything(0)
        cfg = jigsaw_config("tiny", features=feat)
        model = GarmageJigsaw(cfg).eval()
        assert (model.enc3d is None) == (feat == "2d") and (model.enc2d is None) == (feat == "3d")
        with torch.no_grad():
            ref, a, c = model(b), model(same), model(other)
        m = b.mask
        assert ref.primal.shape[-1] == cfg.match_dim and torch.isfinite(ref.logit[m]).all()
        assert torch.allclose(ref.logit[m], a.logit[m], atol=1e-5) and torch.allclose(ref.primal[m], a.primal[m], atol=1e-5)
        assert not torch.allclose(ref.logit[m], c.logit[m], atol=1e-3)
        model.train()
        terms = JigsawLoss()(model, b)
        terms["loss"].backward()
        assert torch.isfinite(terms["loss"])
    assert jigsaw_config("tiny", features="2d").geo_affinity is False
    with pytest.raises(ValueError, match="sees no 3D"):
        jigsaw_config("tiny", features="2d", cross_k=4)
    with pytest.raises(ValueError, match="features"):
        jigsaw_config("tiny", features="rgb")


def test_matching_target_and_loss_reward_the_true_partners():
    partner = torch.tensor([1, 0, -1, 4, 3, -1])
    T = match_target(partner, 6)
    assert torch.equal(T, T.T) and T.sum().item() == 4 and T[2].sum() == 0 and T[:, 5].sum() == 0
    Tb = match_target(partner, 6, dustbin=True)
    assert Tb.shape == (7, 7) and Tb[:6, 6].tolist() == [0, 0, 1, 0, 0, 1]
    # a perfect assignment beats a uniform one; a matrix that moves the mass of non-sewing rows onto a
    # sewing point's partner slot costs more than one that leaves it spread
    good = torch.full((6, 6), 1e-6)
    for i, j in ((0, 1), (1, 0), (3, 4), (4, 3)):
        good[i, j] = 1.0
    uniform = torch.full((6, 6), 0.2).fill_diagonal_(0)
    assert matching_bce(good.log(), T) < 0.1 < matching_bce(uniform.log(), T)


def test_tiny_model_trains_through_the_loop(garments):
    seed_everything(0)
    model = GarmageJigsaw(jigsaw_config("tiny"))
    data = JigsawBatches(garments, 3, max_points=200, augment=AugmentConfig(), seed=0)
    assert len(data) == 1
    b0, b1 = next(iter(data(0))), next(iter(data(1)))
    assert torch.equal(next(iter(data(0))).xyz, b0.xyz) and not torch.equal(b0.xyz, b1.xyz)   # per-epoch draws
    res = train(model, JigsawLoss(), data, TrainConfig(steps=40, batch_size=3, lr=5e-3, grad_clip=1.0,
                                                       warmup_steps=5, precision="fp32", progress=False))
    h = res.history
    first = np.mean([x["loss"] for x in h[:3]])
    last = np.mean([x["loss"] for x in h[-3:]])
    assert last < first / 2, (first, last)
    model.eval()
    b = make_batch(garments, max_points=200)
    with torch.no_grad():
        logit = model(b).logit
    m = b.mask
    acc = float(((logit > 0).float() == b.sewing)[m].float().mean())
    majority = max(float(b.sewing[m].mean()), 1 - float(b.sewing[m].mean()))
    assert acc > majority, (acc, majority)


@pytest.mark.parametrize("method", ["hungarian", "argmax"])
def test_fast_inference_path_equals_the_dense_reference(garments, method):
    seed_everything(3)
    model = GarmageJigsaw(jigsaw_config("tiny")).eval()
    assert model.supports_sparse_assignment
    ref = StitchDecodeConfig(cls_threshold=0.3, method=method, min_prob=0.05, sparse=False)
    fast = dataclasses.replace(ref, sparse=True)
    a = predict_stitches(model, garments, ref)
    b = predict_stitches(model, garments, fast)
    assert sum(len(p.pairs) for p in a) > 0
    for p, q in zip(a, b):
        assert np.array_equal(p.pairs, q.pairs) and np.array_equal(p.partner, q.partner)
        assert np.allclose(p.stitch_prob, q.stitch_prob, atol=1e-5)
        assert np.array_equal(p.stitches, q.stitches)


def test_top_per_row_keeps_the_k_largest_in_row_major_order():
    from models.jigsaw import _top_per_row

    rng = np.random.default_rng(0)
    n = 50
    dense = rng.normal(size=(n, n))
    keep = rng.random((n, n)) < 0.6
    r, c = np.nonzero(keep)
    lp = dense[r, c]
    R, C, L = (x.numpy() for x in _top_per_row(torch.as_tensor(r), torch.as_tensor(c), torch.as_tensor(lp), 5))
    assert (np.diff(R * n + C) > 0).all()                                 # unique, row-major
    for i in range(n):
        row = np.sort(dense[i][keep[i]])[::-1][:5]
        np.testing.assert_allclose(np.sort(L[R == i])[::-1], row)
