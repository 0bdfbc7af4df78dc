"""models/matching.py: Sinkhorn marginals (with and without dustbin), Hungarian/argmax decoding and filters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.matching import decode_matches, log_sinkhorn, log_sinkhorn_dustbin

torch.set_num_threads(1)


def test_sinkhorn_rows_and_columns_sum_to_one():
    g = torch.Generator().manual_seed(0)
    s = torch.randn(3, 50, 50, generator=g) * 2.0
    P = log_sinkhorn(s, iters=50).exp()
    assert torch.allclose(P.sum(-1), torch.ones(3, 50), atol=1e-4)
    assert torch.allclose(P.sum(-2), torch.ones(3, 50), atol=1e-4)
    # forbidden entries (the masked diagonal) stay zero
    eye = torch.eye(50, dtype=torch.bool)
    P = log_sinkhorn(s[0].masked_fill(eye, float("-inf")), iters=50).exp()
    assert float(P.diagonal().abs().max()) == 0.0
    assert torch.allclose(P.sum(0), torch.ones(50), atol=1e-4) and torch.allclose(P.sum(1), torch.ones(50), atol=1e-4)


def test_sinkhorn_at_20_iterations_tau_005_is_within_1e4():
    f = torch.nn.functional.normalize(torch.randn(200, 32, generator=torch.Generator().manual_seed(1)), dim=-1)
    s = (f @ f.T / 0.05).masked_fill(torch.eye(200, dtype=torch.bool), -1e4)
    P = log_sinkhorn(s, iters=20).exp()
    assert torch.allclose(P.sum(0), torch.ones(200), atol=1e-4)
    assert torch.allclose(P.sum(1), torch.ones(200), atol=1e-4)


def test_sinkhorn_with_marginals_and_a_known_case():
    # a rectangular problem with marginals of equal totals
    s = torch.randn(4, 6, generator=torch.Generator().manual_seed(2))
    mu, nu = torch.full((4,), 1.5), torch.ones(6)
    P = log_sinkhorn(s, 100, mu.log(), nu.log()).exp()
    assert torch.allclose(P.sum(1), mu, atol=1e-4) and torch.allclose(P.sum(0), nu, atol=1e-4)
    # uniform scores -> the uniform doubly-stochastic matrix
    P = log_sinkhorn(torch.zeros(5, 5), 1).exp()
    assert torch.allclose(P, torch.full((5, 5), 0.2), atol=1e-6)


@pytest.mark.parametrize("dustbin", [False, True])
def test_kernel_and_logsumexp_sinkhorn_agree_values_and_gradients(dustbin):
    f = torch.nn.functional.normalize(torch.randn(300, 16, generator=torch.Generator().manual_seed(4)), dim=-1)
    s0 = (f @ f.T / 0.05).masked_fill(torch.eye(300, dtype=torch.bool), -1e4)
    out, grads = [], []
    for method in ("kernel", "logsumexp"):
        s = s0.clone().requires_grad_(True)
        lp = log_sinkhorn_dustbin(s, 0.3, 20, method) if dustbin else log_sinkhorn(s, 20, method=method)
        (lp.exp() * torch.arange(lp.numel()).reshape(lp.shape).float().sin()).sum().backward()
        out.append(lp.exp().detach())
        grads.append(s.grad)
    assert torch.allclose(out[0], out[1], atol=1e-5)
    assert torch.allclose(grads[0], grads[1], atol=1e-4, rtol=1e-3)
    with pytest.raises(ValueError, match="method"):
        log_sinkhorn(s0, 1, method="exp")


def test_kernel_sinkhorn_falls_back_when_a_sum_underflows():
    s = torch.tensor([[0.0, -200.0], [-200.0, -400.0]])       # column 1 is ~200 nats below row 0's max
    a = log_sinkhorn(s, 30).exp()
    b = log_sinkhorn(s, 30, method="logsumexp").exp()
    assert torch.isfinite(a).all() and torch.allclose(a, b, atol=1e-5)


def test_dustbin_structure():
    n, m = 7, 5
    s = torch.randn(n, m, generator=torch.Generator().manual_seed(3)) * 3
    P = log_sinkhorn_dustbin(s, torch.tensor(0.5), iters=200).exp()
    assert P.shape == (n + 1, m + 1)
    assert torch.allclose(P[:n].sum(1), torch.ones(n), atol=1e-4)      # every real row: matched or dropped
    assert torch.allclose(P[:, :m].sum(0), torch.ones(m), atol=1e-4)   # every real column likewise
    assert float(P[n].sum()) == pytest.approx(m, abs=1e-3)             # marginals [1]*n + [m], [1]*m + [n]
    assert float(P[:, m].sum()) == pytest.approx(n, abs=1e-3)
    assert float(P[:n, m].sum()) >= n - m - 1e-3                       # at least n - m rows are dropped
    # a very low dustbin score: the real block is (nearly) doubly stochastic on a square input
    P = log_sinkhorn_dustbin(torch.randn(6, 6), torch.tensor(-50.0), iters=100).exp()
    assert float(P[:6, 6].max()) < 1e-6
    # a very high dustbin score: everything goes to the dustbin
    P = log_sinkhorn_dustbin(torch.zeros(6, 6), torch.tensor(50.0), iters=100).exp()
    assert float(P[:6, 6].min()) > 0.99
    # gradients flow to the dustbin score
    a = torch.tensor(0.0, requires_grad=True)
    log_sinkhorn_dustbin(s, a, 10)[:n, m].sum().backward()
    assert a.grad is not None and float(a.grad) != 0.0


def _perm_prob(n=6, eps=0.05):
    # partners 0-1, 2-3, 4-5 with probability 1 - eps, the rest spread
    p = np.full((n, n), eps / (n - 2))
    for a, b in ((0, 1), (2, 3), (4, 5)):
        p[a, b] = p[b, a] = 1 - eps
    np.fill_diagonal(p, 0.9)                                           # a tempting diagonal, never chosen
    return p


def test_hungarian_and_argmax_recover_a_clean_matching():
    p = _perm_prob()
    for method in ("hungarian", "argmax"):
        r = decode_matches(p, method=method, min_prob=0.1)
        assert r.partner.tolist() == [1, 0, 3, 2, 5, 4]
        assert np.allclose(r.prob, 0.95)


def test_hungarian_is_one_to_one_where_argmax_is_not():
    p = np.array([[0.0, 0.6, 0.4], [0.6, 0.0, 0.4], [0.55, 0.45, 0.0]])
    assert decode_matches(p, method="argmax", min_prob=0.0).partner.tolist() == [1, 0, 0]
    h = decode_matches(p, method="hungarian", min_prob=0.0).partner
    assert sorted(h.tolist()) == [0, 1, 2] and (h != np.arange(3)).all()


def test_probability_and_length_filters():
    p = _perm_prob()
    p[4, 5] = p[5, 4] = 0.08                                            # a weak pair
    xyz = np.zeros((6, 3))
    xyz[3] = [0.2, 0, 0]                                                # 2-3 is 200 mm long
    r = decode_matches(p, xyz, method="argmax", min_prob=0.11, max_length=0.12)
    assert r.partner[:4].tolist() == [1, 0, -1, -1]
    assert (r.partner[4:] == -1).all() or p[4].max() >= 0.11
    r = decode_matches(p, xyz, method="hungarian", min_prob=0.1, max_length=None)
    assert r.partner.tolist()[:4] == [1, 0, 3, 2] and r.partner[4] == -1 and r.prob[4] == 0.0
    with pytest.raises(ValueError, match="max_length needs xyz"):
        decode_matches(p, method="hungarian", max_length=0.1)
    with pytest.raises(ValueError, match="method"):
        decode_matches(p, method="greedy")


def test_sparse_sinkhorn_equals_the_dense_kernel_sinkhorn_on_its_support():
    from models.matching import log_sinkhorn_sparse

    g = torch.Generator().manual_seed(5)
    x = torch.rand(400, 3, generator=g) * 0.3                                  # points in a 30 cm cube
    f = torch.nn.functional.normalize(torch.randn(400, 16, generator=g), dim=-1)
    s = f @ f.T / 0.05 - torch.cdist(x, x) ** 2 / (2 * 0.01 ** 2)           # the geometric prior: far = -inf-ish
    s = s.masked_fill(torch.eye(400, dtype=torch.bool), -1e4)
    dense = log_sinkhorn(s, 20)
    r, c, lp = log_sinkhorn_sparse(s, 20)
    assert len(r) < 0.5 * 400 * 400                                           # most entries are dropped
    assert torch.allclose(lp, dense[r, c], atol=1e-3)                          # log P on the support
    assert bool(((r[1:] > r[:-1]) | ((r[1:] == r[:-1]) & (c[1:] > c[:-1]))).all())   # unique, row-major
    P = dense.exp()
    P[r, c] = 0.0
    assert float(P.max()) < 1e-20                                              # off the support: negligible


@pytest.mark.parametrize("method", ["hungarian", "argmax"])
def test_sparse_decode_equals_the_dense_decode(method):
    from models.matching import decode_matches_sparse, log_sinkhorn_sparse

    g = torch.Generator().manual_seed(6)
    n = 300
    x = torch.rand(n, 3, generator=g) * 0.3
    x[1::2] = x[0::2] + 0.002 * torch.randn(n // 2, 3, generator=g)           # pairs of nearby points
    f, h = torch.nn.functional.normalize(torch.randn(2, n, 8, generator=g), dim=-1)   # asymmetric: no tied inverse
    s = (f @ h.T / 0.05 - torch.cdist(x, x) ** 2 / (2 * 0.01 ** 2)).masked_fill(torch.eye(n, dtype=torch.bool), -1e4)
    P = log_sinkhorn(s, 20).exp().numpy()
    ref = decode_matches(P, x.numpy(), method=method, min_prob=0.1, max_length=0.12)
    r, c, lp = log_sinkhorn_sparse(s, 20)
    fast = decode_matches_sparse(n, r.numpy(), c.numpy(), lp.numpy(), x.numpy(), method=method, min_prob=0.1,
                                 max_length=0.12)
    assert (ref.partner >= 0).sum() > n // 2                                  # a real decoding problem
    assert np.array_equal(ref.partner, fast.partner)
    assert np.allclose(ref.prob, fast.prob, atol=1e-5)
    # a row whose best entries are all below the floor matches nothing, as min_prob would drop it
    none = decode_matches_sparse(3, np.array([0, 1]), np.array([1, 0]), np.log(np.array([0.9, 0.9])))
    assert none.partner.tolist() == [1, 0, -1]
    with pytest.raises(ValueError, match="row-major"):
        decode_matches_sparse(3, np.array([1, 0]), np.array([0, 1]), np.zeros(2))


def test_sparse_sinkhorn_smaller_support_is_certified_or_falls_back():
    from models.matching import log_sinkhorn_sparse

    g = torch.Generator().manual_seed(6)
    n = 300
    x = torch.rand(n, 3, generator=g) * 0.3
    x[1::2] = x[0::2] + 0.002 * torch.randn(n // 2, 3, generator=g)           # pairs of nearby points
    f, h = torch.nn.functional.normalize(torch.randn(2, n, 8, generator=g), dim=-1)
    s = (f @ h.T / 0.05 - torch.cdist(x, x) ** 2 / (2 * 0.01 ** 2)).masked_fill(torch.eye(n, dtype=torch.bool), -1e4)
    dense = log_sinkhorn(s, 20)
    r0, _, _ = log_sinkhorn_sparse(s, 20)
    for support in (60.0, 3.0):                                                # 3 nats: the check sends it back
        r, c, lp = log_sinkhorn_sparse(s, 20, support, certify=1e-12)
        assert torch.allclose(lp, dense[r, c], atol=1e-3)
        P = dense.exp()
        P[r, c] = 0.0
        assert float(P.max()) < 1e-11
    assert len(log_sinkhorn_sparse(s, 20, 60.0, certify=1e-12)[0]) < len(r0) == len(r)
    with pytest.raises(ValueError, match="certify"):
        log_sinkhorn_sparse(s, 20, 60.0)
    # scores the kernel iteration underflows on: the dense logsumexp fallback, every entry returned
    far = torch.rand(200, 3, generator=g) * 3.0
    s2 = (-torch.cdist(far, far) ** 2 / (2 * 0.01 ** 2)).masked_fill(torch.eye(200, dtype=torch.bool), -1e4)
    r, c, lp = log_sinkhorn_sparse(s2, 20)
    assert len(r) == 200 * 200 and torch.allclose(lp, log_sinkhorn(s2, 20, method="logsumexp").reshape(-1))


def test_drop_weak_panel_pairs_removes_pairs_carried_by_few_points():
    from models.matching import drop_weak_panel_pairs

    # points 0-5 on panel 0, 6-11 on panel 1, 12-13 on panel 2
    panel = np.array([0] * 6 + [1] * 6 + [2] * 2)
    partner = np.full(14, -1)
    for a, b in ((0, 6), (1, 7), (2, 8)):              # a 3-stitch seam 0-1 (6 points), both directions
        partner[a], partner[b] = b, a
    partner[3], partner[12] = 12, 3                    # one stray stitch 0-2 (2 points)
    partner[4], partner[5] = 5, 4                      # a 1-stitch dart on panel 0 (2 points)
    partner[9] = 13                                     # a one-way match 1-2 (2 points)
    out = drop_weak_panel_pairs(partner, panel, 3)
    assert out[[0, 1, 2, 6, 7, 8]].tolist() == [6, 7, 8, 0, 1, 2]
    assert (out[[3, 12, 4, 5, 9]] == -1).all() and (out >= -1).all()
    assert np.array_equal(drop_weak_panel_pairs(partner, panel, 0), partner)
    assert np.array_equal(drop_weak_panel_pairs(partner, panel, 2), partner)      # every pair has >= 2 points
    assert (drop_weak_panel_pairs(partner, panel, 7) == -1).all()
    assert partner[3] == 12                                                         # the input is not modified


def _two_panels_one_seam(rng, jitter: int):
    """Two 0.3 x 0.5 m rectangles (1 cm points, counter-clockwise loops) sewn along their shared edge
    x = 0.3 (so the seam is reversed: A goes up it, B down); true partners and partners shifted by up to
    ``jitter`` points along the loop."""
    def rect(x0, w=0.3, h=0.5, sp=0.01):
        out = []
        for a, b in (((x0, 0), (x0 + w, 0)), ((x0 + w, 0), (x0 + w, h)), ((x0 + w, h), (x0, h)), ((x0, h), (x0, 0))):
            a, b = np.array(a, float), np.array(b, float)
            k = int(round(np.linalg.norm(b - a) / sp))
            out.append(a + (b - a) * (np.arange(k) / k)[:, None])
        p = np.concatenate(out)
        return np.c_[p, np.zeros(len(p))]

    A, B = rect(0.0), rect(0.3) + [0.0, 0.0, 0.002]
    xyz, loop, nA = np.r_[A, B], np.r_[np.zeros(len(A), int), np.ones(len(B), int)], len(A)
    ia = np.flatnonzero(np.isclose(A[:, 0], 0.3) & (A[:, 1] > 0.025) & (A[:, 1] < 0.475))
    ib = nA + np.flatnonzero(np.isclose(B[:, 0], 0.3) & (B[:, 1] > 0.025) & (B[:, 1] < 0.475))
    true = np.full(len(xyz), -1)
    true[ia] = ib[np.abs(xyz[ib, 1][None] - xyz[ia, 1][:, None]).argmin(1)]
    true[ib] = ia[np.abs(xyz[ia, 1][None] - xyz[ib, 1][:, None]).argmin(1)]
    noisy = true.copy()
    for i in np.r_[ia, ib]:
        st, n = (0, nA) if true[i] < nA else (nA, len(B))
        noisy[i] = st + (true[i] - st + rng.integers(-jitter, jitter + 1)) % n
    return xyz, loop, true, noisy


def test_refine_along_seams_pulls_scattered_partners_onto_the_seam_line():
    from models.matching import refine_along_seams

    xyz, loop, true, noisy = _two_panels_one_seam(np.random.default_rng(0), jitter=2)

    def amd(p):
        m = (p >= 0) & (true >= 0)
        return float(np.linalg.norm(xyz[p[m]] - xyz[true[m]], axis=1).mean() * 1e3)

    out = refine_along_seams(noisy, xyz, loop)
    assert amd(noisy) > 8.0 and amd(out) < 1.0                       # ~12 mm of scatter -> ~0
    assert (out >= 0).sum() == (noisy >= 0).sum()                    # partners move, none added or dropped
    assert not (out == np.arange(len(out))).any()
    assert np.array_equal(refine_along_seams(true, xyz, loop), true)  # exact seams stay exact
    # a run too short to fit, and no matches at all, are left alone
    few = np.full(len(true), -1)
    few[np.flatnonzero(true >= 0)[:3]] = noisy[np.flatnonzero(true >= 0)[:3]]
    assert np.array_equal(refine_along_seams(few, xyz, loop), few)
    assert np.array_equal(refine_along_seams(np.full(len(true), -1), xyz, loop), np.full(len(true), -1))


def test_connect_loose_panels_sews_the_nearest_loose_group_within_reach():
    from models.matching import connect_loose_panels

    # three panels side by side along x: 0 and 1 already sewn, 2 loose 3 cm away, 3 loose 40 cm away
    xs = np.arange(10) * 0.01
    pts, pan = [], []
    for p, x0 in enumerate((0.0, 0.0, 0.0, 0.0)):
        for x in xs:
            pts.append([x, 0.1 * p if p < 3 else 0.7, 0.0])
            pan.append(p)
    xyz, pan = np.array(pts), np.array(pan)
    partner = np.full(len(pan), -1)
    partner[:10], partner[10:20] = np.arange(10, 20), np.arange(10)   # 0 <-> 1
    xyz[20:30, 1] = 0.1 + 0.03                                        # panel 2: 3 cm from panel 1
    out = connect_loose_panels(partner, xyz, pan, max_dist=0.05, min_points=4)
    assert (out[:20] == partner[:20]).all()                           # existing matches untouched
    assert (out[20:30] >= 0).sum() == 0                               # panel 1's points are all taken ...
    xyz2 = xyz.copy()
    partner2 = partner.copy()
    partner2[:10] = partner2[10:20] = -1
    partner2[:5], partner2[10:15] = np.arange(10, 15), np.arange(5)   # ... so free half of the seam
    out = connect_loose_panels(partner2, xyz2, pan, max_dist=0.05, min_points=4)
    joined = np.flatnonzero(out[20:30] >= 0) + 20
    assert len(joined) >= 4 and set(pan[out[joined]]) == {1}          # panel 2 sewn to its neighbour 1
    assert (out[out[joined]] == joined).all()                          # symmetric
    assert (out[30:40] < 0).all()                                      # panel 3 is 0.57 m away: left loose
    assert (connect_loose_panels(partner2, xyz2, pan, max_dist=0.0) == partner2).all()
