"""Sketch and point-cloud encoders (models/sketch_encoder.py, models/point_encoder.py) and the multi-condition
DiT (models/dit.py cond_segments, models/conditions.py): preprocessing, shapes, losses that drop, any subset."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from models.conditions import ConditionDropLoss, pack_conditions
from models.diffusion import Diffusion, DiffusionConfig, DiTLoss, TokenBatch
from models.dit import DiTConfig, GarmentDiT, dit_config
from models.point_encoder import (ORIGIN, PointBatch, PointEncoder, PointEncoderConfig, SegLoss, confusion, miou,
                                  prepare_points, read_points)
from models.sketch_encoder import (DinoSketchEncoder, SketchBatch, SketchEncoder, SketchEncoderConfig, SketchLoss,
                                   load_sketch_encoder, patch_label_targets, prepare_sketch, read_sketch)
from models.train import TrainConfig, seed_everything, train

torch.set_num_threads(1)
SEGS = (("text", 6, 16), ("sketch", 4, 8), ("points", 3, 8))


def _drawing(h: int, w: int, thick: int) -> np.ndarray:
    """A dress-like outline, black on white, (h, w) uint8."""
    img = np.full((h, w), 255, np.uint8)
    s = min(h, w) / 100.0
    pts = (np.array([[40, 10], [60, 10], [65, 40], [80, 90], [20, 90], [35, 40]]) * s).astype(np.int32)
    pts[:, 0] += int((w - 100 * s) / 2)
    cv2.polylines(img, [pts], True, 0, thick)
    cv2.line(img, tuple(pts[5]), tuple(pts[2]), 0, thick)
    return img


def test_prepare_sketch_any_size_and_stroke():
    big, tr = prepare_sketch(_drawing(1200, 900, 14), return_transform=True)
    small = prepare_sketch(_drawing(150, 210, 1))
    for im in (big, small):
        assert im.shape == (128, 128) and im.dtype == np.float32 and set(np.unique(im)) <= {0.0, 1.0}
        rows, cols = np.flatnonzero(im.any(1)), np.flatnonzero(im.any(0))
        side = max(rows[-1] - rows[0], cols[-1] - cols[0]) + 1
        assert abs(side - 0.9 * 128) <= 4                                        # the ink fills 90 % of the frame
        assert abs((rows[0] + rows[-1]) / 2 - 63.5) <= 3 and abs((cols[0] + cols[-1]) / 2 - 63.5) <= 3
    # thinned to ~2 px whatever the stroke: the ink fraction of the 14-px and 1-px drawings agree
    assert abs(big.mean() - small.mean()) < 0.3 * small.mean()
    dil = cv2.dilate(small, np.ones((5, 5), np.uint8))
    assert (big * dil).sum() / big.sum() > 0.9                                   # the same drawing
    s, ox, oy = tr                                                               # the transform maps the input
    assert 0.05 < s < 0.2                                                        # 1200-px image -> 128 px
    rgba = np.dstack([np.repeat(_drawing(200, 200, 2)[..., None], 3, -1), np.full((200, 200), 255, np.uint8)])
    assert prepare_sketch(rgba).sum() > 0
    with pytest.raises(ValueError, match="no dark lines"):
        prepare_sketch(np.full((64, 64), 255, np.uint8))


def test_read_sketch_png_and_errors(tmp_path):
    p = tmp_path / "drawing.png"
    cv2.imwrite(str(p), _drawing(517, 333, 3))
    assert read_sketch(p).shape == (128, 128)
    bad = tmp_path / "not.png"
    bad.write_bytes(b"plain text")
    with pytest.raises(ValueError, match="not.png: not a readable image"):
        read_sketch(bad)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((50, 80), 255, np.uint8))
    with pytest.raises(ValueError, match="blank.png: the image has no dark lines"):
        read_sketch(blank)


def test_patch_label_targets_projection_and_occlusion():
    # camera at z = 2 looking at -z (identity rotation); label 2 on the left (x < 0), label 3 on the right,
    # label 5 hidden right behind the left half
    c2w = np.eye(4)
    c2w[2, 3] = 2.0
    g = np.random.default_rng(0)
    left = np.c_[g.uniform(-0.5, -0.05, 400), g.uniform(-0.5, 0.5, 400), np.zeros(400)]
    right = np.c_[g.uniform(0.05, 0.5, 400), g.uniform(-0.5, 0.5, 400), np.zeros(400)]
    behind = left + [0, 0, -0.3]
    P = np.concatenate([left, right, behind])
    lab = np.r_[np.full(400, 2), np.full(400, 3), np.full(400, 5)]
    T = patch_label_targets(P, lab, c2w, np.deg2rad(60.0), 128, (1.0, 0.0, 0.0), out_size=128, grid=4)
    grid = T.reshape(4, 4, 16)                   # half-width 1.155 m at depth 2: x in +-0.5 -> columns 1, 2
    assert grid[1:3, 1, 2].all() and grid[1:3, 2, 3].all()
    assert not grid[:, :2, 3].any() and not grid[:, 2:, 2].any() and not grid[[0, 3]].any()
    assert not T[:, 5].any()                                                     # occluded by the z-buffer


def _tiny_sketch_cfg():
    return SketchEncoderConfig(size=32, widths=(8, 16), dim=16, grid=8, heads=2)


def test_sketch_encoder_tokens_and_loss_drops():
    seed_everything(0)
    m = SketchEncoder(_tiny_sketch_cfg())
    g = torch.Generator().manual_seed(0)
    imgs = (torch.rand(16, 1, 32, 32, generator=g) > 0.8).float()
    assert m.dense(imgs).shape == (16, 64, 16)                                 # the targets' 8 x 8 patches
    assert m(imgs).shape == (16, 16, 16)                                       # pooled to 4 x 4 for the DiT
    torch.testing.assert_close(m(imgs)[:, 0], m.dense(imgs).reshape(16, 8, 8, 16)[:, :2, :2].mean((1, 2)))
    assert m.encode(imgs[:3, 0].numpy()).shape == (3, 16, 16)
    # learnable targets: a patch is "label 1" where it holds ink, the category is the ink amount's half
    patch = torch.nn.functional.avg_pool2d(imgs, 4).flatten(1).unsqueeze(-1).gt(0.2).float()
    patch = torch.cat([patch, 1 - patch, torch.zeros(16, 64, 14)], -1)
    cat = (imgs.mean((1, 2, 3)) > imgs.mean()).long()
    batch = SketchBatch(imgs, patch, cat, patch.amax(1))
    res = train(m, SketchLoss(), [batch], TrainConfig(steps=40, lr=3e-3, precision="fp32", progress=False,
                                                      log_every=1), warn=lambda s: None)
    first, last = res.history[0]["patch"], res.history[-1]["patch"]
    assert last < 0.6 * first


def test_dinov2_missing_weights_and_a_local_folder(tmp_path):
    with pytest.raises(FileNotFoundError) as e:
        load_sketch_encoder("dinov2", dinov2_weights=tmp_path / "nope")
    assert "nope: DINOv2 weights not found" in str(e.value) and "\n" not in str(e.value)
    said = []
    enc_dir = tmp_path / "trained"
    enc_dir.mkdir()
    m = SketchEncoder(_tiny_sketch_cfg())
    torch.save(m.state_dict(), enc_dir / "model.pt")
    (enc_dir / "config.json").write_text(__import__("json").dumps({"model": m.config.to_dict()}))
    got = load_sketch_encoder("auto", enc_dir, tmp_path / "nope", warn=said.append)
    assert isinstance(got, SketchEncoder) and len(said) == 1 and "using the trained sketch encoder" in said[0]
    # the DINOv2 path itself, on a tiny random Dinov2Model saved to disk (no download)
    from transformers import Dinov2Config, Dinov2Model

    Dinov2Model(Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                             image_size=224, patch_size=14)).save_pretrained(tmp_path / "dino")
    d = load_sketch_encoder("dinov2", dinov2_weights=tmp_path / "dino")
    assert isinstance(d, DinoSketchEncoder) and d.dim == 32
    assert d.encode(np.zeros((2, 128, 128), np.float32)).shape == (2, 16, 32)


def test_prepare_points_normalisation_and_errors():
    g = np.random.default_rng(0)
    P = g.uniform([-0.3, 0.8, -0.2], [0.3, 1.5, 0.2], (3000, 3))
    q = prepare_points(P, 512)
    assert q.shape == (512, 3) and q.dtype == np.float32
    assert np.allclose(q.min(0), P.min(0) - ORIGIN, atol=0.05) and np.allclose(q.max(0), P.max(0) - ORIGIN, atol=0.05)
    assert prepare_points(P[:100], 512).shape == (100, 3)                         # a small cloud is used whole
    with pytest.raises(ValueError, match="millimetres"):
        prepare_points(P * 1000, 512)
    with pytest.raises(ValueError, match="at least 64"):
        prepare_points(P[:10], 512)


def test_read_points_ply_obj_from_other_tools(tmp_path):
    import open3d as o3d
    import trimesh

    P = np.random.default_rng(1).uniform([-0.3, 0.8, -0.2], [0.3, 1.5, 0.2], (700, 3))
    trimesh.PointCloud(P).export(tmp_path / "tm.ply")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    o3d.io.write_point_cloud(str(tmp_path / "o3d.ply"), pc)
    (tmp_path / "cloud.obj").write_text("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in P))
    for name in ("tm.ply", "o3d.ply", "cloud.obj"):
        q = read_points(tmp_path / name, 256)
        assert q.shape == (256, 3)
        assert np.abs(q.max(0) - (P.max(0) - ORIGIN)).max() < 0.05, name
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ValueError, match="bad.ply"):
        read_points(tmp_path / "bad.ply")


def _tiny_point_cfg():
    return PointEncoderConfig(n_points=128, sa1_centres=32, sa1_k=8, sa1_widths=(16, 32), sa2_centres=8,
                              sa2_k=8, sa2_widths=(32, 32), dim=16, n_labels=4)


def test_point_encoder_tokens_and_segmentation_loss_drops():
    seed_everything(0)
    m = PointEncoder(_tiny_point_cfg())
    g = torch.Generator().manual_seed(0)
    x = torch.rand(8, 128, 3, generator=g) - 0.5
    lab = (x[..., 0] > 0).long() + 2 * (x[..., 1] > 0).long()                    # quadrants: 4 labels
    assert m(x).shape == (8, 8, 16) and m.encode(x[0].numpy()).shape == (1, 8, 16)
    res = train(m, SegLoss(), [PointBatch(x, lab)], TrainConfig(steps=60, lr=5e-3, precision="fp32", progress=False,
                                                               log_every=1), warn=lambda s: None)
    assert res.history[-1]["loss"] < 0.5 * res.history[0]["loss"]
    assert res.history[-1]["accuracy"] > 0.8
    with torch.autocast("cpu", dtype=torch.bfloat16):                            # distances stay fp32: finite
        assert torch.isfinite(m.features(x)["logits"].float()).all()


def test_miou_known_confusion():
    truth = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([0, 1, 1, 1, 2, 0])
    m, iou = miou(confusion(pred, truth, 4))
    np.testing.assert_allclose(iou[:3], [1 / 3, 2 / 3, 1 / 2])
    assert np.isnan(iou[3]) and m == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)


def test_multi_condition_config_roundtrip_and_pack():
    c = dit_config("tiny", cond_dim=16, cond_segments=SEGS)
    assert DiTConfig.from_dict(__import__("json").loads(__import__("json").dumps(c.to_dict()))) == c
    assert "cond_segments" not in dit_config("tiny").to_dict()                   # one-condition configs unchanged
    with pytest.raises(ValueError, match="widest"):
        dit_config("tiny", cond_dim=8, cond_segments=SEGS)
    cond, mask = pack_conditions(SEGS, {"sketch": torch.ones(1, 4, 8), "text": (torch.ones(2, 9, 16),
                                                                               torch.ones(2, 9, dtype=torch.bool))}, 2)
    assert cond.shape == (2, 13, 16) and mask.tolist()[0] == [True] * 6 + [True] * 4 + [False] * 3
    assert cond[:, 6:10, 8:].abs().sum() == 0                                    # narrower segment zero-padded
    with pytest.raises(ValueError, match="not among"):
        pack_conditions(SEGS, {"photo": torch.ones(1, 2, 8)}, 1)
    with pytest.raises(ValueError, match="width 8"):
        pack_conditions(SEGS, {"points": torch.ones(1, 3, 16)}, 1)


def _multi_model(seed=0):
    m = GarmentDiT(dit_config("tiny", cond_dim=16, cond_segments=SEGS)).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    return m


def test_any_subset_of_conditions():
    m = _multi_model()
    g = torch.Generator().manual_seed(1)
    x, t = torch.randn(2, 32, 72, generator=g), torch.tensor([10, 500])
    parts = {"text": torch.randn(2, 6, 16, generator=g), "sketch": torch.randn(2, 4, 8, generator=g),
             "points": torch.randn(2, 3, 8, generator=g)}
    full, fm = pack_conditions(SEGS, parts, 2)
    outs = {}
    for subset in ((), ("text",), ("sketch",), ("points",), ("sketch", "points"), ("text", "sketch", "points")):
        cond, mask = pack_conditions(SEGS, {k: parts[k] for k in subset}, 2)
        outs[subset] = m(x, t, cond, mask)
        assert outs[subset].shape == (2, 32, 72) and torch.isfinite(outs[subset]).all()
        # masked segments are ignored whatever they hold: the full tensor with the same mask gives the same
        torch.testing.assert_close(m(x, t, full, mask), outs[subset])
    torch.testing.assert_close(outs[()], m(x, t, None, None))                   # nothing given = unconditional
    assert (outs[("sketch",)] - outs[("points",)]).abs().max() > 1e-4            # each condition matters
    assert (outs[("sketch", "points")] - outs[("sketch",)]).abs().max() > 1e-4
    # sampling with one condition only (a CFG batch of 2n inside)
    cond, mask = pack_conditions(SEGS, {"points": parts["points"][:1]}, 1)
    s = Diffusion(DiffusionConfig()).sample(m, 2, cond=cond, cond_mask=mask, steps=3, guidance=2.0,
                                            generator=torch.Generator().manual_seed(0), n_panels=4)
    assert s.shape == (2, 4, 72) and torch.isfinite(s).all()


def test_condition_dropout_is_independent():
    torch.manual_seed(0)
    m = GarmentDiT(dit_config("tiny", cond_dim=16, cond_segments=SEGS))
    cond, mask = pack_conditions(SEGS, {"text": torch.ones(1, 6, 16), "sketch": torch.ones(1, 4, 8),
                                        "points": torch.ones(1, 3, 8)}, 512)
    seen = []

    def spy(model, batch):
        seen.append(batch.cond_mask)
        return DiTLoss(DiffusionConfig(cond_drop=0.0))(model, batch)

    loss = ConditionDropLoss(spy, SEGS, {"text": 0.2, "sketch": 0.5, "points": 0.5})
    out = loss(m, TokenBatch(torch.zeros(512, 4, 72), torch.ones(512, 4, dtype=torch.bool), cond, mask))
    km = seen[0]
    kept = {n: km[:, a].float().mean().item() for n, a in (("text", 0), ("sketch", 6), ("points", 10))}
    assert abs(kept["text"] - 0.8) < 0.06 and abs(kept["sketch"] - 0.5) < 0.07 and abs(kept["points"] - 0.5) < 0.07
    both = (km[:, 6] & km[:, 10]).float().mean().item()
    assert abs(both - 0.25) < 0.06                                               # independent draws
    assert (km[:, :6].all(1) | ~km[:, :6].any(1)).all()                          # whole segments at once
    assert mask.all() and "kept_sketch" in out and torch.isfinite(out["loss"])
