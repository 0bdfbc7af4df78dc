"""garmage.simulate (weld, checks, rigid placement, coarse remesh, newton drape) and the simulate stage.

Every test that runs newton lives in this module and shares one process, so warp compiles its kernels
once (30-70 s on a cold ``WARP_CACHE_PATH``, then cached under the checkout's ``.state/warp``); the drapes
are small (coarse meshes, 10-15 frames).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import tasks.env

# The test session's state folder is a fresh temp dir (conftest); warp's kernel cache is content-addressed,
# not state, so the tests share the checkout's (the one tasks.env picks outside the tests): compiled once.
os.environ["WARP_CACHE_PATH"] = str(tasks.env.checkout_root(os.path.dirname(__file__)) / ".state" / "warp")
from scipy.spatial import cKDTree

from garmage.garment import Garment, Panel
from garmage.simulate import DrapeThresholds, SolverSettings, check_drape, simulate_garment, ssr, weld, weld_groups
from garmage.simulate.checks import penetration_depth, self_intersections, winding_number
from garmage.simulate.placement import _signed_distance, rigid_placement
from garmage.simulate.remesh import coarsen
from garmage.synthetic.body import get_body

FAST = SolverSettings(frames=15, substeps=4)


def _square(pid, label, x0, z, n=4, size=0.2, cw=False):
    u, v = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n))
    uv = np.c_[u.ravel(), v.ravel()]
    xyz = np.c_[uv[:, 0] + x0, uv[:, 1] + 1.0, np.full(len(uv), z)]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    if cw:
        faces = faces[:, [0, 2, 1]]
    return Panel(pid, label, uv, xyz, faces)


# ---------------------------------------------------------------------------------------------------------
# pure parts


def test_weld_groups_merges_chains_and_keeps_order():
    g = weld_groups(6, np.array([[4, 1], [1, 3], [5, 5]]))
    assert g.tolist() == [0, 1, 2, 1, 1, 3]
    assert weld_groups(3, np.zeros((0, 2))).tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="out of range"):
        weld_groups(3, np.array([[0, 3]]))


def test_weld_fixes_clockwise_triangles_and_drops_collapsed():
    a, b = _square("a", "body_front", 0.0, 0.2), _square("b", "body_back", 0.2, 0.2, cw=True)
    right = np.arange(3, 16, 4)  # a's right column, b's left column (4 each)
    st = np.stack([np.stack([np.zeros(4, int), right], 1), np.stack([np.ones(4, int), right - 3], 1)], 1)
    g = Garment("t", (a, b), st)
    m = weld(g)
    assert m.n_particles == 32 - 4 and m.flipped == 18 and m.collapsed == 0
    e1, e2 = m.uv[m.uv_faces[:, 1]] - m.uv[m.uv_faces[:, 0]], m.uv[m.uv_faces[:, 2]] - m.uv[m.uv_faces[:, 0]]
    assert (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0).all()  # all counter-clockwise in 2D now
    assert np.allclose(m.particles[m.vertex_particle[right]], a.xyz[right])  # coincident pairs: same place
    # a stitch inside one triangle (vertices 0 and 1 of panel a) collapses the triangles that hold both
    m2 = weld(g, np.array([[0, 1]]))
    assert m2.collapsed == 1 and len(m2.faces) == 35


def _box():
    import trimesh

    return trimesh.creation.box((1.0, 1.0, 1.0))


def test_winding_number_and_penetration_depth_on_a_box():
    b = _box()
    pts = np.array([[0.0, 0.0, 0.0], [0.3, 0.1, -0.2], [0.0, 0.0, 0.9], [2.0, 0.0, 0.0]])
    w = winding_number(pts, b.vertices, b.faces)
    assert np.allclose(w, [1, 1, 0, 0], atol=1e-9)
    d = penetration_depth(pts, b.vertices, b.faces)
    assert np.allclose(d, [0.5, 0.2, 0.0, 0.0], atol=1e-5)


def test_push_out_of_body_moves_inside_points_just_outside_and_keeps_them_apart():
    from garmage.simulate.placement import push_out_of_body

    b = _box()
    grid = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 5), np.linspace(-0.2, 0.2, 5), indexing="ij"), -1).reshape(-1, 2)
    inside = np.c_[grid, np.full(len(grid), 0.45)]              # a patch 5 cm under the top face
    outside = np.array([[0.0, 0.0, 0.8], [2.0, 0.0, 0.0]])
    pts = np.r_[inside, outside]
    out, moved = push_out_of_body(pts, b.vertices, b.faces, clearance=0.005)
    assert moved == len(inside)
    assert np.allclose(out[len(inside):], outside)                # outside points untouched
    assert (winding_number(out, b.vertices, b.faces) < 0.5).all()
    assert np.allclose(out[:len(inside), 2], 0.505, atol=1e-6)    # to the surface + clearance, along +z
    assert np.allclose(out[:len(inside), :2], grid)               # translated, not collapsed
    assert push_out_of_body(outside, b.vertices, b.faces)[1] == 0


def test_self_intersections_counts_crossing_pairs_only():
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],  # triangle 0 in z = 0
                    [0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.6, 0.0],  # 1 pierces 0
                    [5, 5, 5], [6, 5, 5], [5, 6, 5]], float)  # 2 far away
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [0, 1, 5]])  # 3 shares vertices with 0
    assert self_intersections(pos, faces).tolist() == [[0, 1]]
    groups = np.arange(9)
    groups[3] = 0  # 1 now "shares" a welded particle with 0: neighbours, not counted
    assert len(self_intersections(pos, faces, groups)) == 0


def _constructed_checks(pos, start, uv, faces, st, body):
    return check_drape(pos, start, uv, faces, st, body.vertices, body.faces)


def test_checks_on_constructed_positions():
    body = get_body()
    a, b = _square("a", "body_front", -0.1, 0.25), _square("b", "body_back", -0.1, 0.25)
    g = Garment("t", (a, b), np.zeros((0, 2, 2)))
    uv = np.concatenate([a.uv, b.uv])
    faces = np.concatenate([a.faces, b.faces + 16])
    start = np.concatenate([a.xyz, b.xyz + [0, 0, 1e-3]])
    st = np.stack([np.arange(16), np.arange(16) + 16], 1)
    ok = _constructed_checks(start, start, uv, faces, st, body)
    assert ok["success"], ok
    inside = start.copy()
    inside[:, 2] = 0.0  # through the torso
    assert _constructed_checks(inside, start, uv, faces, st, body)["failed"] == ["penetration"]
    opened = start.copy()
    opened[16:, 2] += 0.03
    r = _constructed_checks(opened, start, uv, faces, st, body)
    assert r["failed"] == ["seams"] and r["measures"]["seam_gap_mm"] == pytest.approx(31.0, abs=0.1)
    fell = start - [0, 0.3, 0]
    assert "slide" in _constructed_checks(fell, start, uv, faces, st, body)["failed"]
    nan = start.copy()
    nan[0] = np.nan
    assert _constructed_checks(nan, start, uv, faces, st, body)["failed"] == [
        "penetration", "seams", "slide", "self_intersection", "finite"]
    assert g.n_vertices == 32


@pytest.fixture(scope="module")
def corpus_garment():
    """A corpus dress (drafted at 30 mm), rasterized to a 48 px Garmage and reconstructed at 40 mm with its
    ground-truth stitches — the simulate stage's path, small."""
    from garmage.postprocess.assemble import reconstruct
    from garmage.rasterize import rasterize_garment
    from garmage.synthetic import generate_garment

    g0 = generate_garment(5, 7, particle_distance=0.03)
    G = rasterize_garment(g0, resolution=48)
    return g0, G, reconstruct(G, particle_distance=0.04, min_angle=25).garment


def test_coarsen_keeps_panels_and_stitches(corpus_garment):
    g0, _, _ = corpus_garment
    c = coarsen(g0, 0.06)
    assert len(c.panels) == len(g0.panels)
    assert 0.15 * g0.n_vertices < c.n_vertices < 0.6 * g0.n_vertices
    assert 0.2 * len(g0.stitches) < len(c.stitches) <= len(g0.stitches)
    for p, q in zip(g0.panels, c.panels):  # same outline area, 3D near the old surface
        assert q.area_2d == pytest.approx(p.area_2d, rel=0.08)
        assert cKDTree(p.xyz).query(q.xyz)[0].max() < 0.04


def test_rigid_placement_is_flat_rigid_and_clear(corpus_garment):
    _, _, g = corpus_garment
    body = get_body()
    xyz = rigid_placement(g, body.vertices, body.faces, clearance=0.02)
    off = g.panel_offsets()
    for k, p in enumerate(g.panels):
        q = xyz[off[k]:off[k + 1]]
        assert np.linalg.svd(q - q.mean(0), compute_uv=False)[-1] < 1e-9  # flat
        i, j = p.faces[:, 0], p.faces[:, 1]
        assert np.allclose(np.linalg.norm(q[i] - q[j], axis=1), np.linalg.norm(p.uv[i] - p.uv[j], axis=1))
    assert _signed_distance(xyz, body.vertices, body.faces).min() > 0.015


def test_warp_cache_is_the_checkout_state(monkeypatch):
    from garmage.simulate import solver

    monkeypatch.delenv("WARP_CACHE_PATH")
    tasks.env.configure()
    assert os.environ["WARP_CACHE_PATH"] == str(tasks.env.state_dir() / "warp")
    monkeypatch.delenv("WARP_CACHE_PATH")
    monkeypatch.setattr(solver, "_WARP", {})
    with pytest.raises(RuntimeError, match="WARP_CACHE_PATH is not set"):
        solver.load_warp()


# ---------------------------------------------------------------------------------------------------------
# newton drapes (one process: kernels compile once)


@pytest.fixture(scope="module")
def good(corpus_garment):
    return simulate_garment(corpus_garment[2], "garmage", settings=FAST)


def test_good_corpus_garment_passes(good):
    m = good.checks["measures"]
    assert good.success, good.checks
    assert m["max_penetration_mm"] < 10 and m["support_drop_m"] < 0.05 and m["seam_gap_mm"] == 0.0
    assert np.isfinite(good.final).all() and np.abs(good.final - good.start).max() > 1e-3  # it moved
    assert good.mesh.n_particles < good.garment.n_vertices  # seams welded


def test_garment_pushed_into_the_body_fails_penetration(good):
    body = get_body()
    pos = good.final.copy()
    pos[:, [0, 2]] = (pos[:, [0, 2]] - [0.0, body.torso_cz.mean()]) * 0.7 + [0.0, body.torso_cz.mean()]
    r = check_drape(pos, good.start, good.mesh.uv, good.mesh.uv_faces, good.garment.global_stitches(),
                    body.vertices, body.faces, groups=good.mesh.vertex_particle)
    assert "penetration" in r["failed"] and "seams" not in r["failed"] and "slide" not in r["failed"]
    assert r["measures"]["max_penetration_mm"] > 20


def test_open_seam_fails_seams(corpus_garment):
    g = corpus_garment[2]
    st = g.stitches
    pair = st[0, :, 0]  # leave the seam between the first stitch's two panels open
    same = ((st[:, 0, 0] == pair[0]) & (st[:, 1, 0] == pair[1])) | ((st[:, 0, 0] == pair[1]) & (st[:, 1, 0] == pair[0]))
    assert 0 < same.sum() < len(st)
    r = simulate_garment(g, "garmage", settings=FAST, sew=g.global_stitches()[~same])
    assert "seams" in r.checks["failed"]
    assert r.checks["measures"]["seam_gap_mm"] > DrapeThresholds().max_seam_gap_mm


def test_garment_without_a_body_falls_and_fails_slide(corpus_garment):
    r = simulate_garment(corpus_garment[2], "garmage", settings=FAST, with_body=False)
    assert "slide" in r.checks["failed"]
    assert r.checks["measures"]["support_drop_m"] > 0.2  # free fall over 0.25 s: 0.31 m


def test_warm_kernels_drapes_one_frame_per_init(good, monkeypatch, tmp_path, capsys):
    """``garmage warm-up`` (setup runs it): one single-frame drape per configured init, the stage's settings."""
    from cli.main import main
    from garmage.simulate import run
    from stages.simulate import SimulateConfig, warm_kernels

    seen, real = [], run.simulate_garment

    def spy(g, init, **kw):
        seen.append((init, kw["settings"].frames, kw["settings"].substeps))
        return real(g, init, **kw)

    monkeypatch.setattr(run, "simulate_garment", spy)
    cfg = SimulateConfig(solver=SolverSettings(frames=30, substeps=3))
    assert 0 < warm_kernels(cfg) < 60          # the kernels are warm in this process
    assert seen == [("garmage", 1, 3), ("rigid", 1, 3)]
    bad = tmp_path / "p.yaml"
    bad.write_text("simulate: {max_seconds: -1}\n")
    assert main(["warm-up", "--params", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "max_seconds" in err[0], err


HAND_OBJ_PANEL = """g {name}
{v}
{vt}
{f}
"""


def _hand_obj() -> str:
    """A tube top by hand (GarmageSet OBJ: mm, v/vt share indices, 'l i j' stitches): front and back
    rectangles 3 x 4 vertices around the bust, sewn at both sides."""
    lines, off = [], 0
    for name, z in (("front", 160.0), ("back", -110.0)):
        v, vt, f = [], [], []
        for r in range(4):
            for c in range(3):
                x, y = -180.0 + 180.0 * c, 1150.0 + 60.0 * r
                v.append(f"v {x:.1f} {y:.1f} {z:.1f}")
                vt.append(f"vt {180.0 * c + (0 if name == 'front' else 500):.1f} {60.0 * r:.1f}")
        for r in range(3):
            for c in range(2):
                a = off + r * 3 + c + 1
                f.append(f"f {a}/{a} {a + 1}/{a + 1} {a + 4}/{a + 4}")
                f.append(f"f {a}/{a} {a + 4}/{a + 4} {a + 3}/{a + 3}")
        lines.append(HAND_OBJ_PANEL.format(name=name, v="\n".join(v), vt="\n".join(vt), f="\n".join(f)))
        off += 12
    for r in range(4):
        lines.append(f"l {r * 3 + 1} {12 + r * 3 + 1}\n")
        lines.append(f"l {r * 3 + 3} {12 + r * 3 + 3}\n")
    return "".join(lines)


def test_simulate_stage_writes_ssr_and_previews(tmp_path, corpus_garment):
    from garmage.garmage_image import Garmage
    from garmage.io.obj import read_obj
    from garmage.shards import GarmageRecord, ShardWriter, write_index
    from stages.registry import get
    from stages.simulate import SimulateConfig, simulate

    _, G, _ = corpus_garment
    data = tmp_path / "garmages"
    with ShardWriter(data / "shards" / "test-00000.npz") as w:
        w.add(GarmageRecord(Garmage(**{**G.__dict__, "id": "held-1"})))
    write_index(data, [{"file": "shards/test-00000.npz", "split": "test", "ids": ["held-1"]}])
    gen = tmp_path / "generate" / "g0"
    gen.mkdir(parents=True)
    (gen / "garment.obj").write_text(_hand_obj())
    hand = read_obj(gen / "garment.obj")
    assert [p.n_vertices for p in hand.panels] == [12, 12] and len(hand.stitches) == 8
    cfg = SimulateConfig(max_garments=1, max_generated=1, previews=1, particle_distance=0.04,
                         solver=SolverSettings(frames=8, substeps=3))
    rep = simulate(cfg, data, tmp_path / "generate", tmp_path / "out")
    m = json.loads((tmp_path / "out" / "simulate.json").read_text())
    assert m["garments"] == 1 and m["generated_garments"] == 1
    assert 0 < m["warm_up_seconds"] < m["wall_seconds"]         # compilation paid once, before the share's estimate
    assert set(m["ssr"]) == {"garmage", "rigid"} and all(0.0 <= v <= 1.0 for v in m["ssr"].values())
    rows = m["per_garment"]
    assert [(r["source"], r["init"]) for r in rows] == [("heldout", "garmage"), ("heldout", "rigid"),
                                                        ("generated", "garmage")]
    assert rows[0]["particles"] == rows[1]["particles"] > 100
    coarse = coarsen(hand, 0.04)
    assert rows[2]["particles"] == weld(coarse).n_particles < coarse.n_vertices  # read, coarsened, sewn
    assert (tmp_path / "out" / "previews" / "held-1.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "previews" / "generated-g0.png").stat().st_size > 10_000   # before/after drape
    assert sorted(Path(a).name for a in rep.info["artifacts"]) == ["generated-g0.png", "held-1.png"]  # -> MLflow
    assert rep.info["metrics_files"]["metrics/simulate.json"]["ssr"] == m["ssr"]
    assert get("simulate").upstream() == ["rasterize", "generate"]
    assert ssr(rows) == np.mean([r["success"] for r in rows])
    # no generated garments: the stage runs on the held-out split alone
    simulate(SimulateConfig(max_garments=0, max_generated=1, previews=0), data, tmp_path / "none", tmp_path / "o2")
    assert json.loads((tmp_path / "o2" / "simulate.json").read_text())["generated_garments"] == 0


# ---------------------------------------------------------------------------------------------------------
# garmage drape: any garment file through the same check (in-process, so the kernels stay compiled)


def _drape_params(tmp_path: Path) -> Path:
    p = tmp_path / "drape-params.yaml"
    p.write_text("simulate:\n  particle_distance: 0.04\n  solver:\n    frames: 8\n    substeps: 3\n")
    return p


def test_drape_cli_writes_draped_files_verdicts_and_keeps_the_contract(tmp_path, corpus_garment, capfd):
    from cli.main import main
    from garmage.garmage_image import save_garmage
    from garmage.io.obj import read_obj, write_obj

    g0, G, rec = corpus_garment
    src = tmp_path / "in"
    src.mkdir()
    write_obj(rec, src / "dress.obj")
    save_garmage(src / "dress-garmage.npz", G)
    (src / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    gen = src / "gen-0"                                        # a garmage generate output's layout
    gen.mkdir()
    (gen / "garment.obj").write_text(_hand_obj())
    params = _drape_params(tmp_path)
    out = tmp_path / "out"
    rc = main(["drape", str(src), "--out", str(out), "--params", str(params)])
    cap = capfd.readouterr()
    assert rc == 1                                             # one bad file: the batch goes on, exit 1
    lines = [json.loads(x) for x in cap.out.strip().splitlines()]   # stdout: strict JSON, one line per garment
    assert [Path(x["input"]).name for x in lines] == ["dress-garmage.npz", "dress.obj", "garment.obj"]
    errs = [x for x in cap.err.splitlines() if x.startswith("garmage:")]
    assert len([e for e in errs if "broken.obj" in e]) == 1
    idx = json.loads((out / "index.json").read_text())
    assert [f["input"] for f in idx["failures"]] == [str(src / "broken.obj")]
    names = [r["name"] for r in idx["garments"]]
    assert names == ["dress-garmage", "dress", "gen-0"]
    for r in idx["garments"]:
        d = out / r["name"]
        v = json.loads((d / "verdict.json").read_text())
        assert set(v["measures"]) >= {"max_penetration_mm", "seam_gap_mm", "support_drop_m"}
        assert v["success"] == r["success"] and 0.0 < v["one_piece_fraction"] <= 1.0
        assert (d / "drape.png").stat().st_size > 10_000 and (d / "draped.glb").stat().st_size > 1000
        back = read_obj(d / "draped.obj")                      # the draped garment reads back, sewn
        assert back.n_vertices >= 20 and len(back.stitches) > 0
    dress = json.loads((out / "dress" / "verdict.json").read_text())
    assert dress["one_piece_fraction"] >= 0.95 and dress["stitches"] > 0
    assert idx["ssr"] == np.mean([r["success"] for r in idx["garments"]])
    # OUT is ours: a rerun replaces it; a foreign folder or an input inside OUT is refused, untouched
    assert main(["drape", str(src / "dress.obj"), "--out", str(out), "--params", str(params)]) == 0
    assert [r["name"] for r in json.loads((out / "index.json").read_text())["garments"]] == ["dress"]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    capfd.readouterr()
    assert main(["drape", str(src / "dress.obj"), "--out", str(mine), "--params", str(params)]) == 2
    cap = capfd.readouterr()
    assert cap.out == "" and len(cap.err.strip().splitlines()) == 1 and "refusing" in cap.err
    assert (mine / "notes.txt").read_text() == "keep me" and len(list(mine.iterdir())) == 1
    assert main(["drape", str(out / "dress" / "draped.obj"), "--out", str(out), "--params", str(params)]) == 2
    assert "inside --out" in capfd.readouterr().err and (out / "dress" / "draped.obj").is_file()
    assert main(["drape", str(tmp_path / "nope.obj"), "--out", str(tmp_path / "o3")]) == 2
    assert "no such file" in capfd.readouterr().err and not (tmp_path / "o3").exists()
