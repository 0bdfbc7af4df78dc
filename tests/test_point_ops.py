"""models/point_ops.py against brute-force numpy references; grouping never crosses a panel."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.point_ops import ball_query, farthest_point_sample, gather, interpolate, knn, square_distance

torch.set_num_threads(1)


def _sets(seed=0, B=2, N=60):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(B, N, 3, generator=g)
    group = torch.randint(0, 4, (B, N), generator=g)
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[1, 45:] = False                                        # padding at the end of set 1
    group[1, 45:] = -1
    return xyz, group, mask


def test_gather_and_square_distance_match_numpy():
    xyz, _, _ = _sets()
    idx = torch.tensor([[[0, 5], [7, 7]], [[1, 2], [3, 59]]])
    out = gather(xyz, idx)
    assert out.shape == (2, 2, 2, 3)
    assert torch.equal(out[1, 1, 1], xyz[1, 59])
    d = square_distance(xyz, xyz).numpy()
    ref = ((xyz.numpy()[:, :, None] - xyz.numpy()[:, None]) ** 2).sum(-1)
    assert np.abs(d - ref).max() < 1e-5


def test_fps_is_a_valid_farthest_point_order():
    xyz, _, mask = _sets(1)
    S = 20
    idx = farthest_point_sample(xyz, S, mask).numpy()
    x = xyz.numpy()
    for b in range(2):
        n = int(mask[b].sum())
        assert idx[b, 0] == 0 and (idx[b] < n).all() and len(set(idx[b])) == S
        for t in range(1, S):                                    # each pick maximises the distance to the picked
            d = ((x[b, :n, None] - x[b, idx[b, :t]][None]) ** 2).sum(-1).min(1)
            assert d[idx[b, t]] == pytest.approx(d.max(), rel=1e-5, abs=1e-7)


def test_fps_with_groups_covers_every_group_first_and_never_picks_padding():
    xyz, group, mask = _sets(2)
    idx = farthest_point_sample(xyz, 30, mask, group)
    for b in range(2):
        n_groups = len(torch.unique(group[b][mask[b]]))
        first = group[b][idx[b, :n_groups]]
        assert len(torch.unique(first)) == n_groups              # one centroid per panel first
        assert bool(mask[b][idx[b]].all())
    few = farthest_point_sample(xyz[:, :3], 5)                   # more samples than points: repeats, no error
    assert few.shape == (2, 5) and int(few.max()) < 3


def test_ball_query_equals_brute_force_within_the_panel():
    xyz, group, mask = _sets(3)
    centers = xyz[:, :10]
    cg = group[:, :10]
    r, k = 0.35, 8
    idx, valid = ball_query(centers, xyz, r, k, cg, group, mask)
    x, g, m = xyz.numpy(), group.numpy(), mask.numpy()
    for b in range(2):
        for s in range(10):
            d = np.sqrt(((x[b] - x[b, s]) ** 2).sum(-1))
            ok = (d <= r) & (g[b] == g[b, s]) & m[b]
            ref = np.flatnonzero(ok)[np.argsort(d[ok], kind="stable")][:k]
            got = idx[b, s][valid[b, s]].numpy()
            assert set(got.tolist()) == set(ref.tolist())
            assert (g[b, got] == g[b, s]).all() and valid[b, s, 0]
            assert (idx[b, s][~valid[b, s]] == idx[b, s, 0]).all()


def test_knn_equals_brute_force_and_never_crosses_panels():
    xyz, group, mask = _sets(4)
    k = 5
    idx, d2, valid = knn(xyz, xyz, k, group, group, mask)
    x, g, m = xyz.numpy(), group.numpy(), mask.numpy()
    for b in range(2):
        for i in range(int(m[b].sum())):
            d = ((x[b] - x[b, i]) ** 2).sum(-1)
            ok = (g[b] == g[b, i]) & m[b]
            ref = np.sort(d[ok])[:k]
            got = d2[b, i][valid[b, i]].numpy()
            assert np.allclose(np.sort(got), ref, atol=1e-5)
            assert idx[b, i, 0] == i                              # itself first
            assert (g[b, idx[b, i][valid[b, i]].numpy()] == g[b, i]).all()
    # other_groups: the k nearest points of the other panels, brute force
    idx, d2, valid = knn(xyz, xyz, k, group, group, mask, other_groups=True)
    for b in range(2):
        for i in range(int(m[b].sum())):
            d = ((x[b] - x[b, i]) ** 2).sum(-1)
            ok = (g[b] != g[b, i]) & m[b]
            assert np.allclose(d2[b, i].numpy(), np.sort(d[ok])[:k], atol=1e-5)
            assert (g[b, idx[b, i].numpy()] != g[b, i]).all()
    # a panel with 2 points gets 2 valid neighbours out of k
    g2 = torch.tensor([[0, 0, 1, 1, 1, 1, 1]])
    _, _, v2 = knn(xyz[:1, :7], xyz[:1, :7], 4, g2, g2)
    assert v2[0, 0].tolist() == [True, True, False, False]


def test_interpolate_is_exact_at_the_points_and_stays_in_the_panel():
    xyz, group, mask = _sets(5)
    feats = torch.randn(2, 60, 4)
    out = interpolate(xyz, xyz, feats, 3, group, group, mask)
    assert torch.allclose(out[0], feats[0], atol=1e-4)           # a query on a point returns its feature
    # a query in panel 9 (no source there) gets zeros; in panel 0 only panel-0 features
    q = torch.rand(1, 2, 3)
    qg = torch.tensor([[9, 0]])
    o = interpolate(q, xyz[:1], feats[:1], 3, qg, group[:1])
    assert torch.all(o[0, 0] == 0)
    f0 = feats[0][group[0] == 0]
    assert bool(((o[0, 1] >= f0.min(0).values - 1e-5) & (o[0, 1] <= f0.max(0).values + 1e-5)).all())


def test_knn_same_and_other_equals_two_knn_calls():
    from models.point_ops import knn, knn_same_and_other

    g = torch.Generator().manual_seed(7)
    x = torch.rand(2, 90, 3, generator=g)
    grp = torch.randint(0, 4, (2, 90), generator=g)
    mask = torch.ones(2, 90, dtype=torch.bool)
    mask[1, 70:] = False
    for m in (mask, None):
        same, other = knn_same_and_other(x, 6, 5, grp, m)
        for got, want in ((same, knn(x, x, 6, grp, grp, m)), (other, knn(x, x, 5, grp, grp, m, other_groups=True))):
            assert all(torch.equal(a, b) for a, b in zip(got, want))
