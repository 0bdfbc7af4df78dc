"""The garment DiT (models/dit.py) and its noise process (models/diffusion.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from models.diffusion import (Diffusion, DiffusionConfig, DiTLoss, TokenBatch, guided_eps, pad_tokens,
                              token_batches, token_range)
from models.dit import (DIT_SIZES, DiTBlock, DiTConfig, GarmentDiT, TokenStats, dit_config, keep_mask,
                        latent_var_threshold)
from models.train import TrainConfig, seed_everything, train

torch.set_num_threads(1)


def _randomised(model: GarmentDiT, seed: int = 0, std: float = 0.1) -> GarmentDiT:
    """Every parameter redrawn (the zero-initialised layers too), so the output depends on everything."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * std)
    return model


def _inputs(B=3, N=32, L=5, C=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, N, 72, generator=g)
    t = torch.randint(0, 1000, (B,), generator=g)
    cond = torch.randn(B, L, C, generator=g)
    cm = torch.ones(B, L, dtype=torch.bool)
    cm[0, 2:] = False
    return x, t, cond, cm


def test_shapes_and_zero_init_output():
    m = GarmentDiT(dit_config("tiny", cond_dim=16))
    x, t, cond, cm = _inputs()
    out = m(x, t, cond, cm)
    assert out.shape == (3, 32, 72) and out.dtype == torch.float32
    assert torch.count_nonzero(out) == 0                       # adaLN-Zero + zero final layer
    assert m(x[:, :7], t, None, None).shape == (3, 7, 72)       # any N, unconditional
    assert m(x, torch.tensor(5), cond, cm).shape == (3, 32, 72)  # scalar t broadcast


def test_sizes_registry():
    rel = dit_config("release")
    assert (rel.hidden, rel.heads, rel.depth, rel.mlp_ratio) == (768, 12, 12, 4.0)
    assert set(DIT_SIZES) >= {"release", "cpu", "tiny"}
    assert DiTConfig.from_dict(rel.to_dict()) == rel
    with pytest.raises(ValueError, match="unknown keys"):
        DiTConfig.from_dict({"width": 3})
    with pytest.raises(ValueError, match="unknown size"):
        dit_config("huge")


@pytest.mark.parametrize("gated", [False, True])
def test_permutation_equivariance(gated):
    m = _randomised(GarmentDiT(dit_config("tiny", cond_dim=16, gated_cross=gated))).eval()
    x, t, cond, cm = _inputs()
    perm = torch.randperm(32, generator=torch.Generator().manual_seed(1))
    out = m(x, t, cond, cm)
    out_p = m(x[:, perm], t, cond, cm)
    assert out.abs().mean() > 1e-2                              # a non-trivial output
    torch.testing.assert_close(out_p, out[:, perm], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("gated", [False, True])
def test_fresh_block_is_identity(gated):
    torch.manual_seed(0)
    m = GarmentDiT(dit_config("tiny", cond_dim=16, gated_cross=gated))
    block: DiTBlock = m.blocks[0]
    h = torch.randn(2, 32, 96)
    c = torch.randn(2, 96)
    ctx = torch.randn(2, 4, 96)
    km = torch.tensor([[True, True, False, True], [True, False, False, False]])
    assert torch.equal(block(h, c, ctx, km), h)


def test_condition_mask_null_token_and_drop():
    m = _randomised(GarmentDiT(dit_config("tiny", cond_dim=16))).eval()
    x, t, cond, cm = _inputs()
    out = m(x, t, cond, cm)
    cond2 = cond.clone()
    cond2[0, 2:] = 1e3                                          # masked tokens of sample 0 changed
    torch.testing.assert_close(m(x, t, cond2, cm), out)
    cond3 = cond.clone()
    cond3[0, 0] += torch.randn(16, generator=torch.Generator().manual_seed(3))  # a real token changed
    assert (m(x, t, cond3, cm)[0] - out[0]).abs().max() > 1e-4
    drop = torch.tensor([True, False, True])
    dropped = m(x, t, cond, cm, drop)
    uncond = m(x, t, None, None)
    torch.testing.assert_close(dropped[drop], uncond[drop])     # dropped = the null token alone
    torch.testing.assert_close(dropped[~drop], out[~drop])
    all_masked = m(x, t, cond, torch.zeros_like(cm))            # no real condition token: no NaN
    assert torch.isfinite(all_masked).all()
    torch.testing.assert_close(all_masked, uncond)


def test_loss_dict_and_gradients():
    torch.manual_seed(0)
    m = GarmentDiT(dit_config("tiny", cond_dim=16))
    x, _, cond, cm = _inputs(B=4)
    batch = TokenBatch(x, torch.ones(4, 32, dtype=torch.bool), cond, torch.ones(4, 5, dtype=torch.bool))
    terms = DiTLoss(DiffusionConfig(cond_drop=0.5, prediction="epsilon"))(m, batch)
    assert {"loss", "latent", "geometry", "cond_dropped"} <= set(terms)
    torch.testing.assert_close(terms["loss"], terms["latent"] + 7.0 * terms["geometry"])
    # a fresh model predicts 0, so each term is the mean square of its standard normal target ≈ 1
    assert 0.8 < float(terms["latent"]) < 1.2 and 0.6 < float(terms["geometry"]) < 1.4
    x0 = DiTLoss(DiffusionConfig(prediction="sample"))(m, batch)
    torch.testing.assert_close(x0["latent"], (x[..., 8:] ** 2).mean())      # target x0, prediction 0
    terms["loss"].backward()
    assert m.final_layer.linear.weight.grad.abs().sum() > 0


def test_loss_weightings_follow_the_snr():
    from models.diffusion import loss_weights

    d = Diffusion(DiffusionConfig())
    a = d.alphas_cumprod.double()
    snr = a / (1 - a)
    assert torch.equal(d.loss_weights, torch.ones(1000))
    w = loss_weights(d.alphas_cumprod, DiffusionConfig(prediction="sample", loss_weighting="min_snr", snr_gamma=5.0))
    assert abs(float(w.mean()) - 1) < 1e-5
    expect = torch.clamp(snr, max=5.0)                      # x0 MSE * min(SNR, 5)
    torch.testing.assert_close(w.double(), expect / expect.mean(), rtol=1e-5, atol=1e-7)
    assert w[-1] < 1e-3 and float(w[:50].std()) < 1e-6     # ~0 at t = 999, flat where SNR > 5
    e = loss_weights(d.alphas_cumprod, DiffusionConfig(prediction="epsilon", loss_weighting="min_snr"))
    expect = torch.clamp(snr, max=5.0) / snr                # eps MSE * min(SNR, 5) / SNR
    torch.testing.assert_close(e.double(), expect / expect.mean(), rtol=1e-5, atol=1e-7)
    v = loss_weights(d.alphas_cumprod, DiffusionConfig(prediction="sample", loss_weighting="truncated_snr"))
    assert float(v.min()) > 0.1 and torch.all(v[1:] <= v[:-1] + 1e-6)   # never ~0, falls with t
    # the loss applies the weight of each sample's timestep (same draws, another loss)
    torch.manual_seed(0)
    m = GarmentDiT(dit_config("tiny", cond_dim=16))
    x, _, cond, cm = _inputs(B=4)
    batch = TokenBatch(x, torch.ones(4, 32, dtype=torch.bool), cond, torch.ones(4, 5, dtype=torch.bool))
    plain = Diffusion(DiffusionConfig()).loss(m, batch, generator=torch.Generator().manual_seed(0))
    weighted = Diffusion(DiffusionConfig(loss_weighting="min_snr")).loss(m, batch, generator=torch.Generator().manual_seed(0))
    assert float(weighted["latent"]) != pytest.approx(float(plain["latent"]), rel=1e-3)
    with pytest.raises(ValueError, match="loss_weighting"):
        DiffusionConfig(loss_weighting="snr")


def test_cfg_scale_one_is_conditional_prediction():
    m = _randomised(GarmentDiT(dit_config("tiny", cond_dim=16))).eval()
    x, t, cond, cm = _inputs()
    with torch.no_grad():
        c = m(x, t, cond, cm)
        u = m(x, t, cond, cm, torch.ones(3, dtype=torch.bool))
        assert torch.equal(guided_eps(m, x, t, cond, cm, 1.0), c)
        assert torch.equal(guided_eps(m, x, t, cond, cm, 0.0), u)
        torch.testing.assert_close(guided_eps(m, x, t, cond, cm, 3.0), u + 3.0 * (c - u), atol=1e-5, rtol=1e-5)
        assert (c - u).abs().max() > 1e-3


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_sampling_is_deterministic(sampler):
    m = _randomised(GarmentDiT(dit_config("tiny", cond_dim=16)), std=0.05).eval()
    d = Diffusion()
    _, _, cond, cm = _inputs()

    def draw(seed):
        return d.sample(m, 3, cond=cond, cond_mask=cm, steps=8, guidance=2.0, sampler=sampler,
                        generator=torch.Generator().manual_seed(seed))

    a, b, c = draw(7), draw(7), draw(8)
    assert a.shape == (3, 32, 72) and torch.isfinite(a).all()
    assert a.numpy().tobytes() == b.numpy().tobytes()
    assert not torch.equal(a, c)


@pytest.mark.parametrize("prediction", ["sample", "epsilon"])
@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_sampler_with_an_oracle_returns_the_data(prediction, sampler):
    """A network that knows the single training garment: DDIM and DDPM must land on it exactly."""
    d = Diffusion(DiffusionConfig(prediction=prediction))
    x0 = torch.randn(1, 32, 72, generator=torch.Generator().manual_seed(0))
    ac = d.alphas_cumprod

    def oracle(x, t, cond=None, cond_mask=None, drop=None):
        a = ac[t].view(-1, 1, 1)
        return x0.expand_as(x) if prediction == "sample" else (x - a.sqrt() * x0) / (1 - a).sqrt()

    out = d.sample(oracle, 2, steps=10, sampler=sampler, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(out, x0.expand(2, -1, -1), atol=1e-4, rtol=0)


def test_inpainting_keeps_known_values():
    m = _randomised(GarmentDiT(dit_config("tiny", cond_dim=16)), std=0.05).eval()
    d = Diffusion()
    g = torch.Generator().manual_seed(0)
    known = torch.randn(2, 32, 72, generator=g)
    # raw pattern -> garment: D (0:2) and Z (8:72) known, B (2:8) generated
    ch = torch.ones(1, 1, 72, dtype=torch.bool)
    ch[..., 2:8] = False
    out = d.sample(m, 2, steps=10, generator=torch.Generator().manual_seed(1), known=known, known_mask=ch)
    assert torch.equal(out[..., ch[0, 0]], known[..., ch[0, 0]])
    assert (out[..., 2:8] - known[..., 2:8]).abs().mean() > 0.1
    # editing: whole panels kept
    pm = torch.zeros(2, 32, 1, dtype=torch.bool)
    pm[:, :5] = True
    out2 = d.sample(m, 2, steps=10, generator=torch.Generator().manual_seed(1), known=known, known_mask=pm)
    assert torch.equal(out2[:, :5], known[:, :5]) and not torch.equal(out2[:, 5:], known[:, 5:])
    with pytest.raises(ValueError, match="go together"):
        d.sample(m, 2, steps=2, known=known)


def test_keep_mask_known_cases():
    raw = torch.zeros(4, 72)
    raw[0, 8:] = torch.linspace(-1, 1, 64)                       # a latent with variance ~0.34: a panel
    raw[1, 8:] = 0.5                                             # constant latent: variance 0, empty
    raw[2, 8:] = 0.02 * torch.tensor([1.0, -1.0]).repeat(32)     # variance 4e-4 < 1e-3: empty
    raw[3, 8:] = 0.04 * torch.tensor([1.0, -1.0]).repeat(32)     # variance 1.6e-3 > 1e-3: a panel
    assert keep_mask(raw).tolist() == [True, False, False, True]
    stats = TokenStats(mean=np.linspace(0.1, 2.0, 72), std=np.linspace(0.5, 1.5, 72))
    tok = stats.normalise(raw)
    assert keep_mask(tok, stats).tolist() == [True, False, False, True]
    empty = torch.from_numpy(stats.empty_token())
    assert not keep_mask(empty[None], stats)[0]                  # the training pad token is dropped
    assert keep_mask(torch.zeros(1, 72), stats)[0]               # normalised zero = the mean panel: kept
    geo = torch.zeros(3, 72)
    geo[0, :2] = torch.tensor([0.5, 0.4]); geo[0, 5:8] = torch.tensor([0.5, 0.5, 0.2])   # vol 0.2, |D|² 0.41
    geo[1, :2] = torch.tensor([0.5, 0.4]); geo[1, 5:8] = torch.tensor([0.2, 0.2, 0.1])   # vol 0.032 < 0.075
    geo[2, :2] = torch.tensor([0.005, 0.005]); geo[2, 5:8] = 0.5                          # |D|² 5e-5 < 1e-4
    assert keep_mask(geo, rule="geometry").tolist() == [True, False, False]
    with pytest.raises(ValueError, match="rule"):
        keep_mask(geo, rule="nope")


def test_split_tokens_matches_encode_layout():
    from stages.encode import TOKEN_LAYOUT as STAGE_LAYOUT

    from models.dit import TOKEN_LAYOUT, split_tokens

    assert TOKEN_LAYOUT == STAGE_LAYOUT
    raw = torch.arange(2 * 72, dtype=torch.float32).reshape(2, 72)
    parts = split_tokens(raw)
    assert parts["latent"].shape == (2, 64) and parts["dims"][1].tolist() == [72.0, 73.0]
    assert parts["bbox_half"][0].tolist() == [5.0, 6.0, 7.0]


def test_token_batches_pad_with_empty_token():
    stats = TokenStats(mean=np.full(72, 2.0), std=np.full(72, 4.0))
    tok = np.ones((5, 32, 72), np.float32)
    mask = np.arange(32)[None] < np.array([3, 5, 7, 9, 11])[:, None]
    padded = pad_tokens(tok, mask, stats)
    assert np.all(padded[~mask] == -0.5) and np.all(padded[mask] == 1.0)
    data = token_batches(tok, mask, 2, stats=stats, cond=np.zeros((5, 3, 8)), seed=0)
    batches = list(data(0))
    assert len(batches) == 2 and batches[0].tokens.shape == (2, 32, 72) and batches[0].cond.shape == (2, 3, 8)
    assert [b.mask.sum().item() for b in data(0)] == [b.mask.sum().item() for b in data(0)]   # per-epoch order fixed


def _set_distance(sample: np.ndarray, proto: np.ndarray) -> float:
    """Mean token distance under the best panel matching (the outputs are a set)."""
    cost = np.linalg.norm(sample[:, None] - proto[None], axis=-1)
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].mean())


def test_tiny_dit_learns_two_conditioned_clusters():
    """Two garment types (6 vs 11 panels around two different mean tokens) told apart by their condition
    tokens only; a tiny DiT trained through the shared loop must halve its loss, sample each type nearer
    its own prototype set than the other's, and give the 11-panel type more panels."""
    rng = np.random.default_rng(0)
    stats = TokenStats(mean=np.full(72, 1.5), std=np.ones(72))              # empty token: -1.5 everywhere
    protos = (rng.normal(size=(2, 1, 72)) + 0.3 * rng.normal(size=(2, 32, 72))).astype(np.float32)
    counts = np.array([6, 11])
    n = 256
    cls = np.arange(n) % 2
    tok = protos[cls] + 0.05 * rng.normal(size=(n, 32, 72)).astype(np.float32)
    mask = np.arange(32)[None] < counts[cls][:, None]
    cemb = rng.normal(size=(2, 2, 8)).astype(np.float32)
    data = token_batches(tok, mask, 32, stats=stats, cond=cemb[cls], seed=0)
    proto_sets = pad_tokens(protos, np.arange(32)[None] < counts[:, None], stats)

    seed_everything(0)
    model = GarmentDiT(dit_config("tiny", cond_dim=8))
    dcfg = DiffusionConfig(cond_drop=0.1)                    # x0-prediction, the default
    res = train(model, DiTLoss(dcfg), data,
                TrainConfig(steps=300, batch_size=32, lr=3e-3, warmup_steps=20, grad_clip=1.0, progress=False))
    losses = [h["loss"] for h in res.history]
    first, last = np.mean(losses[:30]), np.mean(losses[-30:])
    assert first / last >= 2.0, (first, last)

    model.eval()
    k = 6
    cond = torch.from_numpy(np.repeat(cemb, k, axis=0))                      # (2k, 2, 8): k of each class
    out = Diffusion(dcfg).sample(model, 2 * k, cond=cond, steps=25, guidance=2.0,
                                 clip=token_range(pad_tokens(tok, mask, stats)),
                                 generator=torch.Generator().manual_seed(0)).numpy()
    own = np.array([_set_distance(out[i], proto_sets[i // k]) for i in range(2 * k)])
    other = np.array([_set_distance(out[i], proto_sets[1 - i // k]) for i in range(2 * k)])
    assert (own < other).all(), (own, other)
    assert own.mean() < 0.6 * other.mean(), (own.mean(), other.mean())
    thr = latent_var_threshold(stats.denormalise(torch.from_numpy(tok)).numpy(), mask)
    n_out = keep_mask(torch.from_numpy(out), stats, latent_var=thr).sum(1).numpy()
    assert n_out[k:].mean() - n_out[:k].mean() > 2.0, n_out


def test_token_std_floors_channels_that_do_not_vary():
    from stages.encode import STD_FLOOR, TOKEN_LAYOUT, token_std

    rng = np.random.default_rng(0)
    rows = rng.normal(0, 1, (200, 72))
    rows[:, 0:2] = [0.6, 0.4]                    # every panel the same 2D size: std 0
    rows[:, 2:5] = rng.normal(0, 0.3, (200, 3))
    mean = rows.mean(0)
    s = token_std(rows, mean)
    assert np.allclose(s[2:], rows.std(0)[2:])  # real spreads are untouched
    lo, hi = TOKEN_LAYOUT["dims"]
    assert np.allclose(s[lo:hi], STD_FLOOR * np.sqrt(np.mean(mean[lo:hi] ** 2)))
    assert np.abs(-mean / s).max() < np.sqrt(2) / STD_FLOOR   # the empty token stays within ~28 units
