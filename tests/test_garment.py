import numpy as np
import pytest

from conftest import make_grid_panel
from garmage.garment import Garment, GarmentError, GarmentMeta, Panel, dedupe_stitches
from garmage.mesh import boundary_loops


def _panel(**kw):
    p = make_grid_panel("p", "sleeve", nx=3, ny=3)
    args = dict(id=p.id, label=p.label, uv=p.uv, xyz=p.xyz, faces=p.faces, warp=p.warp)
    args.update(kw)
    return Panel(**args)


def _garment(panels, stitches=None, **kw):
    return Garment("gx", tuple(panels), np.zeros((0, 2, 2)) if stitches is None else np.array(stitches), **kw)


def test_valid_garment_counts(two_panel_garment):
    g = two_panel_garment
    assert len(g.panels) == 2 and g.n_vertices == 60 and g.n_faces == 80 and len(g.stitches) == 10
    assert g.labels == ["body_front", "body_back"]
    gs = g.global_stitches()
    assert gs.shape == (10, 2) and gs[0].tolist() == [0, 30]
    assert g.panels[0].area_2d == pytest.approx(0.24, rel=1e-12)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda p: dict(xyz=np.where(np.arange(9)[:, None] == 4, np.nan, p.xyz)), "non-finite 3D coordinate at vertex 4"),
        (lambda p: dict(uv=np.where(np.arange(9)[:, None] == 2, np.inf, p.uv)), "non-finite 2D coordinate at vertex 2"),
        (lambda p: dict(faces=np.vstack([p.faces, [[0, 1, 9]]])), "index 9 out of range"),
        (lambda p: dict(faces=np.vstack([p.faces, [[0, -1, 2]]])), "index -1 out of range"),
        (lambda p: dict(faces=np.vstack([p.faces, [[0, 0, 2]]])), "repeats a vertex index"),
        (lambda p: dict(faces=np.vstack([p.faces, p.faces[:1, ::-1]])), "duplicate face"),
        (lambda p: dict(uv=p.uv * 1e-5), "zero-area panel in 2D"),
        (lambda p: dict(xyz=np.zeros_like(p.xyz)), "zero-area panel in 3D"),
        (lambda p: dict(uv=p.uv[:2], xyz=p.xyz[:2], faces=np.zeros((0, 3), int)), "degenerate panel"),
        (lambda p: dict(label="torso"), "label 'torso' is not one of"),
        (lambda p: dict(warp=[1.0, 1.0]), "warp must be a finite unit 2-vector"),
        (lambda p: dict(uv=p.uv[:, :1]), "uv must be (n, 2)"),
        (lambda p: dict(xyz=p.xyz[:5]), "uv has 9 vertices but xyz has 5"),
    ],
)
def test_panel_validation_errors(change, message):
    base = _panel()
    with pytest.raises(GarmentError) as ei:
        _garment([_panel(**change(base))])
    msg = str(ei.value)
    assert msg.startswith("garment 'gx', panel 'p': ") and message in msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    "stitches, message",
    [
        ([[[0, 0], [2, 0]]], "stitch 0 names panel index 2, garment has 2"),
        ([[[0, 1], [1, 0]], [[0, 0], [1, 9]]], "stitch 1 end 1 names vertex 9, panel has 9"),
        ([[[0, 3], [0, 3]]], "stitch 0 joins a vertex to itself"),
        ([[[0, 1], [1, 2]], [[1, 2], [0, 1]]], "duplicate stitch"),
    ],
)
def test_stitch_validation_errors(stitches, message):
    a, b = _panel(id="a"), _panel(id="b")
    with pytest.raises(GarmentError, match="garment 'gx'") as ei:
        _garment([a, b], stitches)
    assert message in str(ei.value)


def test_garment_level_errors():
    p = _panel()
    with pytest.raises(GarmentError, match="33 panels exceed the maximum of 32"):
        _garment([_panel(id=f"p{i}") for i in range(33)])
    assert len(_garment([_panel(id=f"p{i}") for i in range(33)], max_panels=40).panels) == 33
    with pytest.raises(GarmentError, match="panel 'p': duplicate panel id"):
        _garment([p, p])
    with pytest.raises(GarmentError, match="no panels"):
        _garment([])
    with pytest.raises(GarmentError, match="category 'hats' is not one of"):
        _garment([p], meta=GarmentMeta(category="hats"))


def test_arrays_are_read_only(two_panel_garment):
    with pytest.raises(ValueError):
        two_panel_garment.panels[0].xyz[0, 0] = 1.0
    with pytest.raises(ValueError):
        two_panel_garment.stitches[0, 0, 0] = 1


def test_boundary_loops_grid_with_hole():
    p = make_grid_panel("h", "unknown", nx=5, ny=5)
    # remove the 2 triangles of the centre cell -> a square hole of 4 boundary vertices
    centre = {6, 7, 12, 11}
    keep = [f for f in p.faces.tolist() if not set(f) <= {6, 7, 11, 12}]
    loops = boundary_loops(np.array(keep))
    assert [len(lp) for lp in loops] == [16, 4]
    assert set(loops[1].tolist()) == centre
    # outer loop follows the triangles' orientation (counter-clockwise in uv)
    outer = p.uv[loops[0]]
    area = 0.5 * np.sum(outer[:, 0] * np.roll(outer[:, 1], -1) - np.roll(outer[:, 0], -1) * outer[:, 1])
    assert area == pytest.approx(0.24)


def test_dedupe_stitches_drops_reversed_and_self_pairs():
    st = np.array([[[0, 1], [1, 2]], [[1, 2], [0, 1]], [[0, 5], [0, 5]], [[0, 3], [1, 3]]])
    out = dedupe_stitches(st)
    assert out.tolist() == [[[0, 1], [1, 2]], [[0, 3], [1, 3]]]
