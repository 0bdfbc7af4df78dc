"""garmage/export.py and ``garmage export``: Garmage -> garment files; the generated-garment measures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from garmage.garment import Garment, Panel
from garmage.garmage_image import save_garmage
from garmage.rasterize import rasterize_garment

from _toy_garments import toy_garment


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    g = toy_garment()
    G = rasterize_garment(g, resolution=64)
    path = tmp_path_factory.mktemp("exp") / "toy.npz"
    save_garmage(path, G)
    return g, G, path


def test_parse_formats_alpha_kind_and_layout(toy):
    from garmage.export import alpha_kind, layout_pattern, parse_formats

    assert parse_formats("png, obj,glb") == ("obj", "glb", "png")
    for bad in ("obj,fbx", ""):
        with pytest.raises(ValueError, match="format"):
            parse_formats(bad)
    _, G, _ = toy
    assert alpha_kind(G) == "coverage"
    soft = G.images.copy()
    soft[..., 3] = np.clip(soft[..., 3], 1e-4, 1)
    import dataclasses

    assert alpha_kind(dataclasses.replace(G, images=soft)) == "soft"
    dims = np.array([[0.6, 0.4], [0.6, 0.4], [0.2, 0.3]])
    bbox = np.array([[0.1, 1, 0.1, .2, .3, .05], [-0.1, 1, 0.1, .2, .3, .05], [0, 1, -0.1, .2, .1, .05]])
    c = layout_pattern(dims, bbox, gap=0.05)
    assert c[1, 0] < c[0, 0] and c[0, 0] - c[1, 0] == pytest.approx(0.45)          # front row by x, 5 cm apart
    assert c[2, 1] == pytest.approx(-0.6 - 0.05 - 0.1)                                 # back row below it
    lo, hi = c - dims[:, ::-1] / 2, c + dims[:, ::-1] / 2                              # no two panels overlap
    for i in range(3):
        for j in range(i):
            assert (hi[i] <= lo[j]).any() or (hi[j] <= lo[i]).any()


def test_export_cli_all_formats_read_back(toy, tmp_path, capsys):
    from cli.main import main
    from garmage.io import load_garment
    from garmage.io.garmentcode import read_garmentcode
    from garmage.io.glb_writer import read_glb_with_extras
    from garmage.io.usd import read_usd
    from garmage.postprocess.metrics import panel_iou, stitch_f1

    g, G, path = toy
    out = tmp_path / "out"
    assert main(["export", str(path), "--format", "obj,glb,json,usd,npz", "--out", str(out),
                 "--particle-distance", "0.01"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["stitches_from"] == "file" and info["seams"] == 3 and info["seconds"]["postprocess"] < 5
    names = {"garment.obj", "garment.json", "garment.glb", "pattern.json", "garment.usda", "garmage.npz"}
    assert set(info["files"]) == names and {p.name for p in out.iterdir()} == names | {"manifest.json"}
    assert json.loads((out / "manifest.json").read_text())["stage"] == "export"          # OUT owned
    h = load_garment(out / "garment.obj")
    assert [p.id for p in h.panels] == ["front", "back"] and len(h.stitches) == info["stitches"] > 40
    assert min(panel_iou(g, h).values()) > 0.99 and stitch_f1(h, g, tol=0.011)["f1"] > 0.95
    for other in (read_glb_with_extras(out / "garment.glb"), read_usd(out / "garment.usda")):
        assert len(other.panels) == 2 and len(other.stitches) == len(h.stitches)
    spec = read_garmentcode(out / "pattern.json")
    assert spec.id == "out" and len(spec.panels) == 2 and spec.meta.attributes["n_garmentcode_stitches"] >= 3
    z = np.load(out / "garmage.npz")
    np.testing.assert_array_equal(z["stitches"], G.stitches)
    # errors: one line each, exit 2
    for argv in (["export", str(tmp_path / "none.npz"), "--out", str(out)],
                 ["export", str(path), "--format", "fbx", "--out", str(out)],
                 ["export", str(path), "--stitch", "--model", str(tmp_path), "--out", str(out)]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("garmage:"), err


def test_export_cli_with_jigsaw_stitches(toy, tmp_path, capsys):
    from cli.main import main
    from stages.generate import Stitcher
    from test_generation_stages import tiny_jigsaw

    _, G, path = toy
    tiny_jigsaw(tmp_path / "jig")
    assert main(["export", str(path), "--format", "npz", "--stitch", "--model", str(tmp_path / "jig"),
                 "--out", str(tmp_path / "o"), "--particle-distance", "0.02"]) == 0
    assert json.loads(capsys.readouterr().out)["stitches_from"] == "jigsaw"
    z = np.load(tmp_path / "o" / "garmage.npz")
    st, prob = Stitcher.from_dir(tmp_path / "jig").predict(G.images, G.bbox)
    np.testing.assert_array_equal(z["stitches"], st)
    np.testing.assert_array_equal(z["stitch_prob"], prob)


def test_export_real_garmageset_glb(shared_data, tmp_path, capsys):
    """A real GarmageSet garment (00005.glb, no stitches) rasterized, exported, read back."""
    from cli.main import main
    from garmage.io import load_garment
    from garmage.postprocess.metrics import chamfer_mm, panel_iou

    src = shared_data / "garmageset" / "00005.glb"
    assert main(["rasterize", "--input", str(src), "--out", str(tmp_path / "gm"), "--resolution", "64"]) == 0
    npz = next((tmp_path / "gm").glob("*.npz"))
    capsys.readouterr()
    assert main(["export", str(npz), "--format", "obj,glb,json", "--out", str(tmp_path / "x")]) == 0
    info = json.loads(capsys.readouterr().out)
    g, h = load_garment(src), load_garment(tmp_path / "x" / "garment.obj")
    assert len(h.panels) == len(g.panels) == info["panels"] and not info["skipped"]
    assert min(panel_iou(g, h, 256).values()) > 0.95 and chamfer_mm(g, h, 5000)["chamfer_mm"] < 1.0   # 0.964, 0.20 mm
    assert load_garment(tmp_path / "x" / "pattern.json").meta.attributes["n_garmentcode_stitches"] == 0


def _renamed(g: Garment, order, drop=()) -> Garment:
    """``g``'s panels in another order with new ids (as a generated garment has), stitches remapped."""
    keep = [i for i in order if i not in drop]
    new = {old: k for k, old in enumerate(keep)}
    st = np.array([s for s in g.stitches if s[0, 0] in new and s[1, 0] in new]).reshape(-1, 2, 2)
    if len(st):
        st[..., 0] = np.vectorize(new.get)(st[..., 0])
    return Garment("gen", tuple(Panel(f"panel_{k}", "unknown", g.panels[i].uv, g.panels[i].xyz, g.panels[i].faces)
                                for k, i in enumerate(keep)), st)


def test_generated_report_known_cases():
    from garmage.postprocess.metrics import generated_report, match_panels

    g = toy_garment()
    same = _renamed(g, [1, 0])
    ia, ib = match_panels(same, g)
    assert sorted(zip(ia.tolist(), ib.tolist())) == [(0, 1), (1, 0)]                   # matched by 3D box
    r = generated_report(same, g, iou_resolution=128, chamfer_samples=2000)
    assert r["panels_correct"] == 1.0 and r["panel_iou"] > 0.99 and r["panel_iou_strict"] > 0.99
    assert r["stitch_f1"] == 1.0 and r["stitch_f1_3d"] == 1.0 and r["chamfer_mm"] < 0.5
    one = _renamed(g, [0], drop=[1])                                                   # the back is missing
    r = generated_report(one, g, iou_resolution=128, chamfer_samples=2000)
    assert r["panels_correct"] == 0.0 and r["panel_iou"] > 0.99 and r["panel_iou_strict"] == pytest.approx(
        r["panel_iou"] / 2)
    # front-front (the dart) found, front-back side seams missed: precision 1, recall 1/2
    assert r["stitch_precision"] == 1.0 and r["stitch_recall"] == 0.5 and r["stitch_f1"] == pytest.approx(2 / 3)
    moved = Garment("m", tuple(Panel(p.id, p.label, p.uv, p.xyz + [0, 0, 0.05], p.faces) for p in same.panels),
                    same.stitches)
    r = generated_report(moved, g, iou_resolution=128, chamfer_samples=2000, tol_3d=0.03)
    assert r["stitch_f1"] == 1.0 and r["stitch_f1_3d"] == 0.0 and 30 < r["chamfer_mm"] <= 50.0
