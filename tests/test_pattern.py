"""Flat-pattern readers (GarmentCode JSON, OBJ vt, DXF), silhouettes, inpainting, editing, rigid placement, CLI."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from garmage_cases import tiny_generator, write_checkpoint
import torch


def _seg_dist(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 2) to the closed polygon (m, 2)."""
    a, b = poly, np.roll(poly, -1, 0)
    ab = b - a
    t = np.clip(((p[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab ** 2).sum(-1), 1e-30)[None], 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - q, axis=-1).min(1)


def outline_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric max point-to-polygon distance between two closed outlines (metres)."""
    return float(max(_seg_dist(a, b).max(), _seg_dist(b, a).max()))


@pytest.fixture
def toy_garment():
    """Three panels with L / R / centre names, a non-trivial outline (a grid with a notch cut by faces)."""
    from conftest import make_grid_panel
    from garmage.garment import Garment, GarmentMeta

    ps = (make_grid_panel("front_L", "body_front", nx=7, ny=6, size=(0.25, 0.5), offset=(0.0, 1.0, 0.12)),
          make_grid_panel("front_R", "body_front", nx=7, ny=6, size=(0.25, 0.5), offset=(-0.25, 1.0, 0.12)),
          make_grid_panel("back", "body_back", nx=8, ny=6, size=(0.5, 0.55), offset=(-0.25, 1.0, -0.1)))
    return Garment("toy", ps, meta=GarmentMeta("tops", {}, "top, boxy, hip length, sleeveless", "test"))


# ----------------------------------------------------------------------------------------------- readers


@pytest.mark.parametrize("entity", ["polyline", "lwpolyline", "lines", "spline"])
@pytest.mark.parametrize("units", ["mm", "inch"])
def test_dxf_write_read_round_trip(toy_garment, tmp_path, entity, units):
    from garmage.io.dxf import read_dxf, write_dxf
    from garmage.io.flat_pattern import flat_from_garment

    pat = flat_from_garment(toy_garment)
    f = write_dxf(pat, tmp_path / "p.dxf", entity=entity, units=units, spread=False)
    back = read_dxf(f)
    assert [p.id for p in back.panels] == ["front_L", "front_R", "back"]
    assert [p.label for p in back.panels] == ["body_front", "body_front", "body_back"]
    for a, b in zip(pat.panels, back.panels):
        assert outline_distance(a.outline, b.outline) < 1e-6
        assert abs(a.area - b.area) < 1e-8
        np.testing.assert_allclose(b.warp, [0.0, 1.0], atol=1e-9)
    assert ("$INSUNITS=1" if units == "inch" else "$INSUNITS=4") in back.source
    spread = read_dxf(write_dxf(pat, tmp_path / "s.dxf", entity=entity, units=units))   # side by side
    for a, b in zip(pat.panels, spread.panels):                                          # same shape, moved
        assert outline_distance(a.outline - a.outline.min(0), b.outline - b.outline.min(0)) < 1e-6


def test_dxf_reader_tolerates_loose_modelspace_entities(tmp_path):
    """No blocks, no $INSUNITS, a 'Units: ENGLISH' note, a rectangle of LINEs (shuffled, reversed) plus a
    circle, a grain line at 90 degrees: two pieces in inches, the rectangle's warp = +x."""
    import ezdxf

    from garmage.io.dxf import read_dxf

    doc = ezdxf.new("R12")
    msp = doc.modelspace()
    msp.add_text("Units: ENGLISH")
    c = [(0, 0), (10, 0), (10, 20), (0, 20)]
    for a, b in [(c[2], c[3]), (c[1], c[0]), (c[1], c[2]), (c[3], c[0])]:
        msp.add_line(a, b, dxfattribs={"layer": "1"})
    msp.add_line((2, 10), (8, 10), dxfattribs={"layer": "7"})
    msp.add_circle((30, 5), 4, dxfattribs={"layer": "1"})
    doc.saveas(tmp_path / "loose.dxf")
    pat = read_dxf(tmp_path / "loose.dxf")
    assert len(pat.panels) == 2 and "ENGLISH" in pat.source
    rect, circ = sorted(pat.panels, key=lambda p: -len(p.outline) if False else p.area)[::-1]
    assert abs(rect.area - 200 * 0.0254 ** 2) < 1e-9
    np.testing.assert_allclose(rect.warp, [1.0, 0.0], atol=1e-9)
    assert abs(circ.area - np.pi * (4 * 0.0254) ** 2) / circ.area < 0.01


def test_obj_vt_only_reader_ignores_v(toy_garment, tmp_path):
    from garmage.io.flat_pattern import read_flat_pattern
    from garmage.io.obj import write_obj

    f = write_obj(toy_garment, tmp_path / "toy.obj")
    text = f.read_text().splitlines()
    f.write_text("\n".join("v 0 0 0" if ln.startswith("v ") else ln for ln in text) + "\n")   # 3D gone
    pat = read_flat_pattern(f)
    assert pat.caption == toy_garment.meta.caption and [p.label for p in pat.panels] == toy_garment.labels
    for a, b in zip(toy_garment.panels, pat.panels):
        np.testing.assert_allclose(np.sort(b.uv, 0), np.sort(a.uv, 0), atol=1e-9)
        assert len(b.faces) == len(a.faces)
        assert abs(b.area - a.area_2d) < 1e-9


def test_garmentcode_json_round_trip(tmp_path):
    """A known pattern written as a GarmentCode spec (cm, straight and curved edges) reads back as its
    outline: corners exact, the quadratic edge's points on the Bezier to 1e-9 m."""
    from garmage.io.flat_pattern import read_flat_pattern

    corners = {"front": [[0, 0], [40, 0], [40, 60], [0, 60]], "back": [[0, 0], [50, 0], [45, 55], [5, 55]]}
    panels = {n: {"vertices": v, "edges": [{"endpoints": [k, (k + 1) % 4]} for k in range(4)],
                  "translation": [0, 100, 10 if n == "front" else -10]} for n, v in corners.items()}
    panels["front"]["edges"][2]["curvature"] = {"type": "quadratic", "params": [[0.5, -0.2]]}
    spec = {"pattern": {"panels": panels, "stitches": [[{"panel": "front", "edge": 1}, {"panel": "back", "edge": 1}]]},
            "properties": {"units_in_meter": 100, "curvature_coords": "relative"}}
    f = tmp_path / "known_specification.json"
    f.write_text(json.dumps(spec))
    pat = read_flat_pattern(f)
    assert [p.id for p in pat.panels] == ["front", "back"] and pat.id == "known"
    back = pat.panels[1].outline
    assert outline_distance(back, np.array(corners["back"], float) / 100) < 1e-12
    assert abs(pat.panels[1].area - 0.5 * (0.5 + 0.4) * 0.55) < 1e-12
    fr = pat.panels[0].outline
    for c in np.array(corners["front"], float) / 100:                       # every corner is an outline point
        assert np.linalg.norm(fr - c, axis=1).min() < 1e-12
    top = fr[(fr[:, 1] > 0.6 + 1e-9)]                                       # the bulge of edge 2 (y > 0.6)
    p0, p2 = np.array([0.4, 0.6]), np.array([0.0, 0.6])
    ctrl = p0 + 0.5 * (p2 - p0) - 0.2 * np.array([-(p2 - p0)[1], (p2 - p0)[0]])
    s = np.linspace(0, 1, 20001)[:, None]
    bez = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * ctrl + s ** 2 * p2
    assert len(top) > 10 and np.sqrt(((top[:, None] - bez[None]) ** 2).sum(-1)).min(1).max() < 2e-5


def test_embedded_garmentcode_samples_read():
    from garmage.io.flat_pattern import read_flat_pattern

    root = Path(__file__).resolve().parents[1] / "garmage" / "data" / "garmentcode"
    pats = [read_flat_pattern(f) for f in sorted(root.glob("*_specification.json"))]
    assert [len(p.panels) for p in pats] == [6, 6, 12, 8]
    assert all(p.area > 1e-3 for pat in pats for p in pat.panels)


@pytest.mark.parametrize("name,content,needle", [
    ("bad.dxf", b"not a dxf at all\n", "not a readable DXF"),
    ("empty.dxf", None, "no closed piece boundary"),
    ("novt.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "no 'vt'"),
    ("flat.obj", b"vt 0 0\nvt 0 0\nvt 0 0\nf 1/1 2/2 3/3\n", "zero 2D area"),
    ("bad.json", b"{\"x\": 1}", "missing 'pattern'"),
    ("p.txt", b"hello", "unknown pattern format"),
    ("missing.obj", "absent", "no such file"),
])
def test_bad_pattern_files_one_line_error(tmp_path, name, content, needle):
    import ezdxf

    from garmage.io.flat_pattern import read_flat_pattern
    from garmage.io.obj import FormatError

    f = tmp_path / name
    if content is None:
        ezdxf.new("R2000").saveas(f)
    elif content != "absent":
        f.write_bytes(content)
    with pytest.raises(FormatError) as e:
        read_flat_pattern(f)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(f)) and needle in msg, msg


# ------------------------------------------------------------------------------------------- silhouettes


def test_pattern_silhouettes_equal_the_rasterizer_alpha(toy_garment):
    from garmage.io.flat_pattern import FlatPanel, FlatPattern, flat_from_garment
    from garmage.pattern_raster import rasterize_pattern
    from garmage.rasterize import rasterize_garment

    gm = rasterize_garment(toy_garment, resolution=16, supersample=2)
    r = rasterize_pattern(flat_from_garment(toy_garment), resolution=16, supersample=2)
    np.testing.assert_array_equal(r.alpha, gm.images[..., 3])
    np.testing.assert_allclose(r.dims, gm.dims, atol=1e-12)
    # an outline alone (triangulated here): the same silhouette up to the outline pixels
    outline_only = FlatPattern("o", tuple(FlatPanel(p.id, p.outline, p.label) for p in flat_from_garment(toy_garment).panels))
    r2 = rasterize_pattern(outline_only, resolution=16, supersample=2)
    assert np.abs(r2.alpha - gm.images[..., 3]).max() < 1e-6


# ----------------------------------------------------------------------------------- tiny generator


@pytest.fixture(scope="module")
def tiny_gen():
    return tiny_generator()


def test_inpainting_keeps_known_tokens_exactly(tiny_gen):
    """DDIM replacement (Diffusion.sample) and RePaint resampling: the known D and Z of a pattern and the
    empty slots after it are exactly the given values at the end; B is generated (differs per seed)."""
    from models.diffusion import Diffusion, DiffusionConfig
    from models.inpaint import KNOWN_PATTERN_CHANNELS, pattern_known, repaint_sample

    g = tiny_gen
    rng = np.random.default_rng(1)
    dims, z = rng.uniform(0.2, 0.6, (4, 2)), torch.from_numpy(rng.normal(0, 1, (4, 64))).float()
    known, mask = pattern_known(dims, z, g.stats, 6)
    assert mask[:4][:, KNOWN_PATTERN_CHANNELS].all() and not mask[:4, 2:8].any() and mask[4:].all()
    outs = []
    for seed in (0, 1):
        t = g.sample_tokens(None, None, 2, seed=seed, steps=6, guidance=1.0, known=known, known_mask=mask)
        assert torch.equal(t[:, mask], known[mask].expand(2, -1))
        outs.append(t)
    assert (outs[0][:, :4, 2:8] - outs[1][:, :4, 2:8]).abs().max() > 1e-3
    d = Diffusion(DiffusionConfig(prediction="sample"))
    r = repaint_sample(d, g.model, known, mask, 2, steps=4, resample=3, generator=torch.Generator().manual_seed(0))
    assert torch.equal(r[:, mask], known[mask].expand(2, -1)) and torch.isfinite(r).all()
    raw = g.stats.denormalise(outs[0][0].double())
    np.testing.assert_allclose(raw[:4, 0:2].numpy(), dims, atol=1e-5)                # D in metres again
    np.testing.assert_allclose(raw[4:].numpy(), 0.0, atol=1e-5)                      # empty slots


def test_pattern_garments_panel_i_is_pattern_panel_i(tiny_gen, toy_garment):
    from garmage.io.flat_pattern import flat_from_garment
    from stages.pattern import pattern_garments

    pat = flat_from_garment(toy_garment)
    res = pattern_garments(tiny_gen, pat, "top, boxy", n=2, seed=0, steps=4)
    assert len(res.garments) == 2 and res.latents.shape == (3, 64)
    for g in res.garments:
        assert g["images"].shape == (3, 16, 16, 4) and g["keep"][:3].all() and not g["keep"][3:].any()
        np.testing.assert_allclose(g["dims"], res.raster.dims, atol=1e-5)
        assert np.isfinite(g["bbox"]).all() and (g["bbox"][:, 3:] > 0).all()
    again = pattern_garments(tiny_gen, pat, "top, boxy", n=2, seed=0, steps=4)
    np.testing.assert_array_equal(again.garments[1]["bbox"], res.garments[1]["bbox"])   # seeded


def test_edit_keeps_marked_panels_within_tolerance(tiny_gen):
    """Kept panels: D and B within 0.01 mm, Z exact, their decoded images identical; the others change."""
    from stages.pattern import edit_garment

    g = tiny_gen
    rng = np.random.default_rng(2)
    tok = torch.from_numpy(rng.normal(0, 1, (6, 72))).float()
    real = np.array([True, True, True, True, False, False])
    tok[~torch.from_numpy(real)] = torch.from_numpy(g.stats.empty_token())
    before = g.to_garments(tok[None], keep=torch.from_numpy(real)[None])[0]
    out, kept = edit_garment(g, tok.numpy(), real, "top, long sleeves", keep=[0, 2], seed=3, steps=5)
    assert kept.tolist() == [True, False, True, False, False, False]
    for s in (0, 2):
        assert np.abs(out["raw"][s, :8] - before["raw"][s, :8]).max() * 1e3 <= 0.01
        np.testing.assert_array_equal(out["tokens"][s], tok[s].numpy())
        i_new, i_old = list(np.flatnonzero(out["keep"])).index(s), list(np.flatnonzero(before["keep"])).index(s)
        np.testing.assert_array_equal(out["images"][i_new], before["images"][i_old])
    assert np.abs(out["tokens"][1] - tok[1].numpy()).max() > 1e-2                    # regenerated
    auto, kept_auto = edit_garment(g, tok.numpy(), real, "top, long sleeves", keep=None, tol=10.0, seed=3, steps=5)
    assert kept_auto[real].all()                   # every panel is "similar" at 10 m: all kept, all exact
    np.testing.assert_array_equal(auto["tokens"][real], tok[real].numpy())
    with pytest.raises(ValueError, match="--keep"):
        edit_garment(g, tok.numpy(), real, "top", keep=[7])


def test_similar_panels_and_matching():
    from models.inpaint import match_panels, similar_panels

    a = np.array([[0.5, 0.4, 0, 1, 0, .2, .3, .05], [0.3, 0.2, .3, 1.2, 0, .1, .1, .05]])
    b = np.array([a[1] + 0.001, a[0] + [0, 0, 0.3, 0, 0, 0, 0, 0]])
    r, c, d = match_panels(a, b)
    assert r.tolist() == [0, 1] and c.tolist() == [1, 0]
    np.testing.assert_allclose(d, [0.3, 0.001 * (np.sqrt(2) + 2 * np.sqrt(3))], atol=1e-12)
    assert similar_panels(a, b, tol=0.05).tolist() == [False, True]


def test_rigid_templates_place_a_flat_panel_exactly():
    """A flat panel rotated into 3D: the template fitted on it places it back to 1e-9 m (bbox too)."""
    from garmage.rigid_placement import fit_templates, place_panel, side_of

    assert [side_of(n) for n in ("sleeve_L", "left_ftorso", "pant_f_r", "back", "collar")] == ["L", "L", "R", "C", "C"]
    uv = np.random.default_rng(0).uniform(0, 0.4, (50, 2))
    R = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)                         # weft -> -z, warp -> +y
    xyz = np.c_[uv, np.zeros(50)] @ R.T + [0.2, 1.1, 0.0]
    t = fit_templates([("side_L", "body_side", uv, xyz, np.array([0.0, 1.0]))])
    p, bb = place_panel(t, "side_L", "body_side", uv, np.array([0.0, 1.0]))
    np.testing.assert_allclose(p, xyz, atol=1e-9)
    np.testing.assert_allclose(bb[:3], 0.5 * (xyz.min(0) + xyz.max(0)), atol=1e-9)
    p2, _ = place_panel(t, "other", "sleeve", uv, np.array([0.0, 1.0]))             # falls back to "*"
    np.testing.assert_allclose(p2, xyz, atol=1e-9)


# ------------------------------------------------------------------------------------------------- CLI


_write_ckpt = write_checkpoint


def test_cli_generate_pattern_and_edit(tiny_gen, toy_garment, tmp_path, capsys):
    from cli.main import main
    from garmage.garmage_image import load_garmage
    from garmage.io.dxf import write_dxf
    from garmage.io.flat_pattern import flat_from_garment

    model = _write_ckpt(tiny_gen, tmp_path / "ckpt")
    f = write_dxf(flat_from_garment(toy_garment), tmp_path / "toy.dxf")
    base = ["generate", "--pattern", str(f), "--n", "1", "--steps", "3", "--model", str(model), "--threads", "1"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["garments"] == 1 and res["panels"] == [3] and res["pattern"] == str(f)
    idx = json.loads((tmp_path / "a" / "index.json").read_text())
    named = lambda files, name: next(f for f in files if f.endswith("/" + name))           # noqa: E731
    gfile = tmp_path / "a" / named(idx["garments"][0]["files"], "garmage.npz")
    gm = load_garmage(gfile)
    assert gm.n_panels == 3 and gm.images.shape[1:] == (16, 16, 4)
    meta = json.loads(str(np.load(gfile)["meta"]))
    assert meta["pattern_panels"] == ["front_L", "front_R", "back"] and meta["prompted"] is False
    assert {p.name for p in gfile.parent.iterdir()} == {"garmage.npz", "tokens.npz", "preview.png", "garment.obj",
                                                        "garment.json", "garment.glb", "pattern.json"}  # stitched, meshed
    # edit the generated garment: keep panels 0 and 2
    argv = ["edit", "--garment", str(gfile), "--prompt", "top, long sleeves", "--keep", "0,2", "--steps", "3",
            "--model", str(model), "--out", str(tmp_path / "e"), "--threads", "1"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["kept"] == [0, 2]
    e_idx = json.loads((tmp_path / "e" / "index.json").read_text())
    t_old = np.load(gfile.parent / "tokens.npz")
    t_new = np.load(tmp_path / "e" / named(e_idx["garments"][0]["files"], "tokens.npz"))
    np.testing.assert_array_equal(t_new["tokens"][[0, 2]], t_old["tokens"][[0, 2]])
    # bad inputs: one stderr line each, exit 2
    bad = tmp_path / "bad.dxf"
    bad.write_text("garbage")
    for argv, who in (([*base[:2], str(bad), *base[3:], "--out", str(tmp_path / "x")], str(bad)),
                      (["edit", "--garment", str(tmp_path / "none.npz"), "--prompt", "x", "--out", str(tmp_path / "y")],
                       "none.npz"),
                      (["edit", "--garment", str(gfile), "--prompt", "x", "--keep", "a,b", "--out", str(tmp_path / "z"),
                        "--model", str(model)], "--keep")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and who in err[0], err


def test_pattern_dit_finetune_loss_drops_and_clean_known_sampling(tiny_gen, toy_garment, tmp_path):
    """The pattern DiT (our addition): the loss of the unknown part (pattern and editing masks, caption
    conditions) on 4 toy garments drops >= 2x in 60 steps; a checkpoint saved with ``pattern_known: clean``
    samples with the pattern's D and Z exact, and edits with the kept panels exact."""
    from dataclasses import replace as dreplace

    from garmage.io.flat_pattern import flat_from_garment
    from garmage.rasterize import rasterize_garment
    from models.train import TrainConfig
    from stages.generate import GarmentGenerator
    from stages.pattern import finetune_known, known_training_data, pattern_garments

    gms = []
    for k in range(4):
        g = dreplace(toy_garment, panels=tuple(dreplace(p, xyz=p.xyz + [0.0, 0.05 * k, 0.0]) for p in toy_garment.panels))
        gm = rasterize_garment(g, resolution=16, supersample=2)
        gms.append((gm.dims, gm.bbox, gm.images))
    cond = torch.randn(4, 2, 3, 8).numpy()                                             # 2 caption variants
    data = known_training_data(tiny_gen, gms, cond, np.ones((4, 2, 3), bool))
    km = data["known_mask"]
    assert data["tokens"].shape == (4, 6, 72) and km[:, :3, 2:8].sum() == 0 and km[:, 3:].all()
    assert data["real"][:, :3].all() and not data["real"][:, 3:].any()
    cfg = TrainConfig(steps=60, lr=3e-3, batch_size=4, warmup_steps=5, ema_decay=0.0, precision="fp32",
                      progress=False, val_every=0, checkpoint_every=0, log_every=5)
    model, res = finetune_known(tiny_gen, data, cfg, edit_prob=0.0)                  # the pattern task alone
    first, last = res.history[0]["loss"], np.mean([h["loss"] for h in res.history[-3:]])
    assert last < first / 2, (first, last)
    _, r2 = finetune_known(tiny_gen, data, dreplace(cfg, steps=4, warmup_steps=1, log_every=1), edit_prob=1.0)
    assert all(np.isfinite(h["loss"]) and h["loss"] > 0 for h in r2.history)        # editing masks + captions
    pg = GarmentGenerator(model, {**tiny_gen.gen, "pattern_known": "clean"}, tiny_gen.stats, tiny_gen.text,
                          tiny_gen.vae, encoder=tiny_gen._encoder)
    res = pattern_garments(pg, flat_from_garment(toy_garment), None, n=1, seed=0, steps=4)
    g = res.garments[0]
    np.testing.assert_allclose(g["raw"][:3, :2], res.raster.dims, atol=1e-5)
    np.testing.assert_allclose(g["raw"][:3, 8:], res.latents, atol=1e-5)
    np.testing.assert_allclose(g["raw"][3:], 0.0, atol=1e-5)
    from stages.pattern import edit_garment

    tok = data["tokens"][0].numpy()
    out, kept = edit_garment(pg, tok, data["real"][0].numpy(), "top, long sleeves", keep=[1], seed=0, steps=4)
    np.testing.assert_array_equal(out["tokens"][1], tok[1])
