"""GarmentCode specification reader: the shared sample patterns and small synthetic specs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from garmage.garment import LABELS, Garment
from garmage.io.garmentcode import load_garmentcode, read_garmentcode
from garmage.io.obj import FormatError
from garmage.mesh import signed_areas_2d

PATTERNS = Path(__file__).resolve().parents[2] / "shared" / "data" / "garmentcode" / "patterns"
NAMES = ("dress_pencil", "hoody_mean", "js_mean_all", "shirt_mean")
CATEGORY = {"dress_pencil": "dresses", "hoody_mean": "outerwear", "js_mean_all": "other", "shirt_mean": "tops"}


def _pattern_file(name: str) -> Path:
    f = PATTERNS / f"{name}_specification.json"
    if not f.exists():
        pytest.skip(f"shared GarmentCode pattern {f} not available")
    return f


@pytest.fixture(scope="module")
def shared() -> dict:
    """name -> (spec dict, GarmentCodeMesh at spacing 0.01)."""
    out = {}
    for name in NAMES:
        f = _pattern_file(name)
        out[name] = (json.loads(f.read_text()), load_garmentcode(f, spacing=0.01))
    return out


def _n_edges(spec: dict, panel: str) -> int:
    return len(spec["pattern"]["panels"][panel]["edges"])


def _loop_len(r, spec: dict, panel: str) -> int:
    return sum(len(r.edge_vertices[(panel, k)]) - 1 for k in range(_n_edges(spec, panel)))


def _shoelace(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def _polyline_len(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


# ----------------------------------------------------------------------------------- shared patterns


@pytest.mark.parametrize("name", NAMES)
def test_shared_pattern_loads(shared, name):
    spec, r = shared[name]
    g = r.garment
    pat = spec["pattern"]
    assert isinstance(g, Garment)
    assert g.id == name
    assert g.meta.source == f"garmentcode:{name}_specification.json"
    assert g.meta.category == CATEGORY[name]
    assert len(g.stitches) > 0 and g.stitches.shape[1:] == (2, 2)
    expected_order = pat.get("panel_order") or list(pat["panels"])
    assert [p.id for p in g.panels] == expected_order
    assert g.meta.attributes["panel_names"] == expected_order
    assert set(g.meta.attributes["garmentcode_labels"]) == set(pat["panels"])
    json.dumps(dict(g.meta.attributes))  # the sidecar must be able to store it
    assert all(p.label in LABELS and p.label != "unknown" for p in g.panels)
    assert len(r.seams) == len(pat["stitches"])
    # Roughly 1 cm triangles: thousands of vertices, about twice as many faces.
    assert 5000 < g.n_vertices < 40000
    assert 1.8 < g.n_faces / g.n_vertices < 2.0


@pytest.mark.parametrize("name", NAMES)
def test_stitched_edges_have_equal_counts_and_matching_lengths(shared, name):
    spec, r = shared[name]
    P = {p.id: p for p in r.garment.panels}
    panels = spec["pattern"]["panels"]

    def chord(e):
        v = np.asarray(panels[e[0]]["vertices"], float) / 100.0
        i, j = panels[e[0]]["edges"][e[1]]["endpoints"]
        return float(np.linalg.norm(v[j] - v[i]))

    within_1pct = 0
    for a, b, _ in r.seams:
        ia, ib = r.edge_vertices[a], r.edge_vertices[b]
        assert len(ia) == len(ib) >= 2
        la, lb = _polyline_len(P[a[0]].uv[ia]), _polyline_len(P[b[0]].uv[ib])
        # The discretised polylines are faithful to the exact curve lengths.
        assert la == pytest.approx(r.edge_lengths[a], rel=2e-3)
        assert lb == pytest.approx(r.edge_lengths[b], rel=2e-3)
        ratio, chord_ratio = la / lb, chord(a) / chord(b)
        if abs(math.log(ratio)) < math.log(1.05):
            within_1pct += abs(ratio - 1) < 0.01
            continue
        # The few seams off by more than 5% are off in the corner positions themselves (gathered dress
        # waist 1.3023, front/back side-seam heights, js bust-dart legs): the curves add no mismatch.
        assert abs(chord_ratio - 1) > 0.04, (a, b, ratio)
        assert abs(math.log(ratio / chord_ratio)) < 5e-3, (a, b, ratio, chord_ratio)
    assert within_1pct >= 0.5 * len(r.seams)  # dress_pencil: 12 of 23 (its 9 waist seams are gathered)


def test_curved_seams_match_closely(shared):
    # Sleeve caps (cubic, bulging out) against armholes (cubic, scooped in) and hood necklines (quadratic
    # / straight) against circle necklines only match with the right curve conventions.
    cases = {
        "shirt_mean": [(("left_sleeve_f", 1), ("left_ftorso", 3)), (("left_sleeve_b", 3), ("left_btorso", 4))],
        "js_mean_all": [(("right_sleeve_f", 2), ("right_ftorso", 3)), (("right_sleeve_b", 2), ("right_btorso", 12))],
        "hoody_mean": [(("left_ftorso", 4), ("left_hood", 3)), (("left_btorso", 1), ("left_hood", 4))],
    }
    for name, pairs in cases.items():
        r = shared[name][1]
        for a, b in pairs:
            assert r.edge_lengths[a] == pytest.approx(r.edge_lengths[b], rel=1e-3), (name, a, b)


@pytest.mark.parametrize("name", NAMES)
def test_boundary_is_exactly_the_edge_points(shared, name):
    spec, r = shared[name]
    for p in r.garment.panels:
        n_loop = _loop_len(r, spec, p.id)
        loops = p.boundary
        assert len(loops) == 1, p.id  # one outline, no holes, no pinched vertices
        assert len(loops[0]) == n_loop
        assert sorted(loops[0].tolist()) == list(range(n_loop))  # no Steiner point on the boundary
        # ... and in loop order: consecutive boundary vertices are consecutive loop indices.
        step = (np.roll(loops[0], -1) - loops[0]) % n_loop
        assert set(step.tolist()) <= {1, n_loop - 1}
        for k in range(_n_edges(spec, p.id)):
            idx = r.edge_vertices[(p.id, k)]
            assert idx[-1] == r.edge_vertices[(p.id, (k + 1) % _n_edges(spec, p.id))][0]


@pytest.mark.parametrize("name", NAMES)
def test_faces_ccw_and_area_equals_outline(shared, name):
    spec, r = shared[name]
    for p in r.garment.panels:
        sa = signed_areas_2d(p.uv, p.faces)
        assert (sa > 0).all(), p.id
        outline = abs(_shoelace(p.uv[: _loop_len(r, spec, p.id)]))
        assert abs(sa.sum() - outline) <= 1e-9 * outline, p.id
        assert p.area_3d == pytest.approx(p.area_2d, rel=1e-9)  # rigid placement


@pytest.mark.parametrize("name", NAMES)
def test_rigid_placement(shared, name):
    spec, r = shared[name]
    panels = spec["pattern"]["panels"]
    rng = np.random.default_rng(0)
    for p in r.garment.panels:
        i, j = rng.integers(0, p.n_vertices, (2, 200))
        d2 = np.linalg.norm(p.uv[i] - p.uv[j], axis=1)
        d3 = np.linalg.norm(p.xyz[i] - p.xyz[j], axis=1)
        np.testing.assert_allclose(d3, d2, atol=1e-12)
        # A corner lands at R @ [x, y, 0] + t (cm -> m).
        t = np.asarray(panels[p.id]["translation"]) / 100.0
        v0 = np.asarray(panels[p.id]["vertices"][panels[p.id]["edges"][0]["endpoints"][0]]) / 100.0
        np.testing.assert_allclose(p.uv[0], v0, atol=1e-12)
        if not any(panels[p.id]["rotation"]):
            np.testing.assert_allclose(p.xyz[0], [v0[0] + t[0], v0[1] + t[1], t[2]], atol=1e-12)


def test_placement_around_avatar(shared):
    # The avatar (f_smpl_average_A40.obj) is in metres, feet at y = 0, 1.66 m tall.
    g = shared["shirt_mean"][1].garment
    for p in g.panels:
        assert 0.9 < p.xyz[:, 1].min() and p.xyz[:, 1].max() < 1.45, p.id
        assert np.abs(p.xyz[:, 0]).max() < 0.6
    P = {p.id: p for p in g.panels}
    assert P["left_ftorso"].xyz[:, 2] == pytest.approx(0.25)
    assert P["left_btorso"].xyz[:, 2] == pytest.approx(-0.20)
    assert P["left_ftorso"].xyz[:, 0].min() >= -1e-12 and P["right_ftorso"].xyz[:, 0].max() <= 1e-12
    hood = {p.id: p for p in shared["hoody_mean"][1].garment.panels}["left_hood"]
    assert 1.8 < hood.xyz[:, 1].max() < 1.9  # above the 1.66 m head
    skirt = {p.id: p for p in shared["dress_pencil"][1].garment.panels}["skirt_front"]
    assert 0.1 < skirt.xyz[:, 1].min() < 0.2 and 0.75 < skirt.xyz[:, 1].max() < 0.8


def test_segment_counts_follow_spacing(shared):
    spec, r1 = shared["shirt_mean"]
    r2 = load_garmentcode(_pattern_file("shirt_mean"), spacing=0.02)
    stitched = {e for a, b, _ in r1.seams for e in (a, b)}
    for r, spacing in ((r1, 0.01), (r2, 0.02)):
        for key, length in r.edge_lengths.items():
            n = len(r.edge_vertices[key]) - 1
            own = max(1, math.ceil(length / spacing - 1e-9))
            if key in stitched:
                assert n >= own
            else:
                assert n == own, key
        for a, b, _ in r.seams:
            na = len(r.edge_vertices[a]) - 1
            assert na == max(math.ceil(r.edge_lengths[e] / spacing - 1e-9) for e in (a, b))
    n1 = sum(len(v) - 1 for v in r1.edge_vertices.values())
    n2 = sum(len(v) - 1 for v in r2.edge_vertices.values())
    assert 1.85 < n1 / n2 < 2.05
    assert 3.5 < r1.garment.n_vertices / r2.garment.n_vertices < 4.5


def test_stitch_orientation_rules(shared):
    r = shared["hoody_mean"][1]
    assert all(rev for _, _, rev in r.seams)  # GarmentCode: end of edge 1 to start of edge 2
    by_dist = [(a, b) for (a, b, _), (ds, dr) in zip(r.seams, r.seam_distances) if ds < dr]
    assert by_dist == [(("left_btorso", 1), ("left_hood", 4)), (("right_btorso", 4), ("right_hood", 0))]
    # With the GarmentCode rule the hood's neck corner, the front neck point and the back neck point are the
    # same seam point (front/back joined by the shoulder seam).
    g = r.garment
    idx = {p.id: i for i, p in enumerate(g.panels)}
    hood_corner = (idx["left_hood"], int(r.edge_vertices[("left_hood", 4)][0]))
    back_neck = (idx["left_btorso"], int(r.edge_vertices[("left_btorso", 1)][-1]))
    pairs = {tuple(map(tuple, s)) for s in g.stitches.tolist()}
    assert (hood_corner, back_neck) in pairs or (back_neck, hood_corner) in pairs


# --------------------------------------------------------------------------------- synthetic specs


def _square(size: float = 50.0, curvature: dict | None = None, **extra) -> dict:
    s = size
    edges = [{"endpoints": [0, 1]}, {"endpoints": [1, 2]}, {"endpoints": [2, 3]}, {"endpoints": [3, 0]}]
    if curvature is not None:
        edges[0]["curvature"] = curvature
    return {"translation": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0],
            "vertices": [[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]], "edges": edges, **extra}


def _write(tmp_path: Path, panels: dict, stitches=(), name: str = "test_specification.json",
           units: float = 100, coords: str = "relative", **pattern) -> Path:
    spec = {"pattern": {"panels": panels, "stitches": list(stitches), **pattern},
            "properties": {"units_in_meter": units, "curvature_coords": coords}}
    f = tmp_path / name
    f.write_text(json.dumps(spec))
    return f


def test_square_exact(tmp_path):
    g = read_garmentcode(_write(tmp_path, {"front": _square(50.0)}), spacing=0.1)
    (p,) = g.panels
    assert g.id == "test" and p.id == "front" and p.label == "unknown"
    assert p.area_2d == pytest.approx(0.25, rel=1e-12)
    loop = p.boundary[0]
    assert len(loop) == 20  # 4 edges x ceil(0.5 / 0.1) = 5 segments
    np.testing.assert_allclose(p.uv[:5], [[0, 0], [0.1, 0], [0.2, 0], [0.3, 0], [0.4, 0]], atol=1e-15)
    assert 20 < p.n_vertices < 60 and (signed_areas_2d(p.uv, p.faces) > 0).all()
    assert len(g.stitches) == 0 and g.meta.category == "unknown"
    # Same square in millimetres, clockwise loop: same geometry, faces still counter-clockwise.
    sq = _square(500.0)
    sq["edges"] = [{"endpoints": [0, 3]}, {"endpoints": [3, 2]}, {"endpoints": [2, 1]}, {"endpoints": [1, 0]}]
    g2 = read_garmentcode(_write(tmp_path, {"front": sq}, units=1000, name="b.json"), spacing=0.1)
    (p2,) = g2.panels
    assert p2.area_2d == pytest.approx(0.25, rel=1e-12) and len(p2.boundary[0]) == 20
    assert (signed_areas_2d(p2.uv, p2.faces) > 0).all()
    # Halving the spacing doubles the boundary points.
    g3 = read_garmentcode(_write(tmp_path, {"front": _square(50.0)}, name="c.json"), spacing=0.05)
    assert len(g3.panels[0].boundary[0]) == 40


@pytest.mark.parametrize("coords, params, mid", [
    ("relative", [[0.5, 0.5]], (0.5, 0.25)),      # control (50, 50) cm: bulges left of the edge = inwards
    ("relative", [[0.5, -0.2]], (0.5, -0.10)),    # negative b: right of the edge = outwards
    ("absolute", [[50.0, 50.0]], (0.5, 0.25)),
])
def test_quadratic_bulge(tmp_path, coords, params, mid):
    sq = _square(100.0, {"type": "quadratic", "params": params})
    pts = _edge0_points(tmp_path, sq, coords)
    np.testing.assert_allclose(pts[len(pts) // 2], mid, atol=1e-9)
    # Every point lies on the parabola B(t) = (t, 2 b t (1 - t)), i.e. y = 4 * peak * x * (1 - x).
    np.testing.assert_allclose(pts[:, 1], 4 * mid[1] * pts[:, 0] * (1 - pts[:, 0]), atol=1e-12)
    assert (np.sign(pts[1:-1, 1]) == np.sign(mid[1])).all()
    # Equal arc-length steps.
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert seg.max() / seg.min() < 1.001


def _edge0_points(tmp_path: Path, panel: dict, coords: str = "relative", n: int = 20) -> np.ndarray:
    """Edge 0's points, discretised into exactly ``n`` (even) segments: the middle point is the arc midpoint."""
    f = _write(tmp_path, {"p": panel}, coords=coords)
    length = load_garmentcode(f, spacing=0.5).edge_lengths[("p", 0)]
    r = load_garmentcode(f, spacing=length / n * (1 + 1e-6))
    pts = r.garment.panels[0].uv[r.edge_vertices[("p", 0)]]
    assert len(pts) == n + 1
    return pts


def test_cubic_midpoint(tmp_path):
    sq = _square(100.0, {"type": "cubic", "params": [[0.25, 0.3], [0.75, 0.3]]})
    pts = _edge0_points(tmp_path, sq)
    # B(1/2) = (P0 + 3 C1 + 3 C2 + P3) / 8 = (0.5, 0.225) m.
    np.testing.assert_allclose(pts[len(pts) // 2], (0.5, 0.225), atol=1e-9)
    np.testing.assert_allclose(pts[:, 0] + pts[::-1, 0], 1.0, atol=1e-6)  # symmetric about x = 0.5


@pytest.mark.parametrize("sweep, side", [(1, -1), (0, 1)])
def test_circle_edge(tmp_path, sweep, side):
    # Chord 100 cm, radius 60 cm: centre 33.17 cm off the chord; sweep=1 (counter-clockwise in y-up) bulges
    # to the right of the edge direction (+x), i.e. to -y, with the centre on the +y side.
    sq = _square(100.0, {"type": "circle", "params": [60.0, 0, sweep]})
    r = load_garmentcode(_write(tmp_path, {"p": sq}), spacing=0.02)
    pts = r.garment.panels[0].uv[r.edge_vertices[("p", 0)]]
    h = math.sqrt(0.6**2 - 0.5**2)
    centre = np.array([0.5, -side * h])
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), 0.6, atol=1e-12)
    np.testing.assert_allclose(pts[len(pts) // 2], (0.5, -side * h + side * 0.6), atol=1e-9)
    arc = 0.6 * 2 * math.asin(0.5 / 0.6)
    assert r.edge_lengths[("p", 0)] == pytest.approx(arc, rel=1e-12)
    assert len(pts) - 1 == math.ceil(arc / 0.02)


def _dart_panel() -> dict:
    v = [[0, 0], [100, 0], [100, 100], [60, 100], [50, 60], [40, 100], [0, 100]]
    return {"translation": [0, 100, 20], "rotation": [0, 30, 0], "vertices": v,
            "edges": [{"endpoints": [i, (i + 1) % 7]} for i in range(7)]}


@pytest.mark.parametrize("orientation", ["garmentcode", "distance"])
def test_dart_pairs_symmetric_about_tip(tmp_path, orientation):
    f = _write(tmp_path, {"skirt_back": _dart_panel()},
               stitches=[[{"panel": "skirt_back", "edge": 3}, {"panel": "skirt_back", "edge": 4}]])
    r = load_garmentcode(f, spacing=0.05, orientation=orientation)
    g = r.garment
    p = g.panels[0]
    n = math.ceil(math.hypot(0.1, 0.4) / 0.05)
    assert len(r.edge_vertices[("skirt_back", 3)]) == n + 1
    assert r.seams[0][2] is True  # reversed: leg 1 runs to the tip, leg 2 away from it
    st = g.stitches
    assert len(st) == n  # n + 1 pairs minus the tip paired with itself
    assert (st[..., 0] == 0).all()
    tip = int(r.edge_vertices[("skirt_back", 3)][-1])
    np.testing.assert_allclose(p.uv[tip], (0.5, 0.6))
    assert tip not in st[..., 1]
    a, b = p.uv[st[:, 0, 1]], p.uv[st[:, 1, 1]]
    np.testing.assert_allclose((a[:, 0] + b[:, 0]) / 2, 0.5, atol=1e-12)  # mirror images about x = 0.5
    np.testing.assert_allclose(a[:, 1], b[:, 1], atol=1e-12)
    assert g.panels[0].label == "skirt_pant_back"


def _two_squares(tag=None) -> list:
    st = [{"panel": "a", "edge": 1}, {"panel": "b", "edge": 3}]
    return [st + [tag]] if tag else [st]


def test_stitch_between_panels_coincides(tmp_path):
    panels = {"a": _square(50.0), "b": {**_square(50.0), "translation": [50.0, 0.0, 0.0]}}
    for orientation in ("garmentcode", "distance"):
        g = read_garmentcode(_write(tmp_path, panels, _two_squares()), spacing=0.1, orientation=orientation)
        X = np.concatenate([p.xyz for p in g.panels])
        gs = g.global_stitches()
        assert len(gs) == 6
        np.testing.assert_allclose(X[gs[:, 0]], X[gs[:, 1]], atol=1e-12)  # seam points coincide
    # GarmentCode's "right_wrong" tag pairs start with start instead: the seam is crossed.
    g = read_garmentcode(_write(tmp_path, panels, _two_squares("right_wrong")), spacing=0.1)
    X = np.concatenate([p.xyz for p in g.panels])
    gs = g.global_stitches()
    d = np.linalg.norm(X[gs[:, 0]] - X[gs[:, 1]], axis=1)
    np.testing.assert_allclose(np.sort(d), [0.1, 0.1, 0.3, 0.3, 0.5, 0.5], atol=1e-12)


def test_panel_order_and_gathered_seam(tmp_path):
    panels = {"a": _square(50.0), "b": _square(100.0)}  # a's edge (50 cm) gathered onto b's (100 cm)
    f = _write(tmp_path, panels, [[{"panel": "a", "edge": 1}, {"panel": "b", "edge": 3}]], panel_order=["b", "a"])
    r = load_garmentcode(f, spacing=0.1)
    assert [p.id for p in r.garment.panels] == ["b", "a"]
    assert len(r.edge_vertices[("a", 1)]) == len(r.edge_vertices[("b", 3)]) == 11
    assert len(r.edge_vertices[("a", 0)]) == 6  # unstitched edges keep their own count
    assert (r.garment.stitches[:, 0, 0] == 1).all() and (r.garment.stitches[:, 1, 0] == 0).all()


# -------------------------------------------------------------------------------------------- errors


def _bad_cases():
    sq = _square(50.0)
    broken_loop = _square(50.0)
    broken_loop["edges"][2] = {"endpoints": [3, 0]}
    bowtie = _square(50.0)
    bowtie["vertices"] = [[0, 0], [50, 50], [50, 0], [0, 50]]

    def stitch(panel_b: str, edge_b: int) -> list:
        return [[{"panel": "front", "edge": 0}, {"panel": panel_b, "edge": edge_b}]]

    return {
        "non_json": ("{not json", "not valid JSON"),
        "not_object": ("[1, 2]", "top level"),
        "no_pattern": ({"properties": {}}, "missing 'pattern'"),
        "no_panels": ({"pattern": {"stitches": []}}, "pattern.panels"),
        "unknown_panel": ({"pattern": {"panels": {"front": sq}, "stitches": stitch("ghost", 1)}},
                          "stitch 0: names unknown panel 'ghost'"),
        "edge_out_of_range": ({"pattern": {"panels": {"front": sq}, "stitches": stitch("front", 7)}},
                              "panel 'front' edge 7 out of range"),
        "self_stitch": ({"pattern": {"panels": {"front": sq}, "stitches": stitch("front", 0)}},
                        "stitch 0: joins panel 'front' edge 0 to itself"),
        "bad_stitch_tag": ({"pattern": {"panels": {"front": sq}, "stitches": [stitch("front", 1)[0] + ["x"]]}},
                           "stitch 0: unknown third entry"),
        "vertex_out_of_range": ({"pattern": {"panels": {"front": {**sq, "edges": sq["edges"][:3] + [
            {"endpoints": [3, 9]}]}}}}, "panel 'front' edge 3: endpoint 9 out of range"),
        "missing_vertices": ({"pattern": {"panels": {"front": {"edges": sq["edges"]}}}},
                             "panel 'front': missing 'vertices'"),
        "bad_curve_type": ({"pattern": {"panels": {"front": _square(50.0, {"type": "spline", "params": []})}}},
                           "panel 'front' edge 0: unknown curvature type"),
        "bad_circle": ({"pattern": {"panels": {"front": _square(50.0, {"type": "circle", "params": [-1, 0, 1]})}}},
                       "panel 'front' edge 0: circle radius"),
        "bad_cubic": ({"pattern": {"panels": {"front": _square(50.0, {"type": "cubic", "params": [[0.5, 0.1]]})}}},
                      "panel 'front' edge 0: cubic curvature params"),
        "broken_loop": ({"pattern": {"panels": {"front": broken_loop}}}, "panel 'front' edge 1"),
        "self_intersecting": ({"pattern": {"panels": {"front": bowtie}}}, "panel 'front': outline is not a simple"),
        "bad_units": ({"pattern": {"panels": {"front": sq}}, "properties": {"units_in_meter": 0}}, "units_in_meter"),
    }


@pytest.mark.parametrize("case", sorted(_bad_cases()))
def test_bad_input_raises_one_line_format_error(tmp_path, case):
    content, needle = _bad_cases()[case]
    f = tmp_path / f"bad_{case}_specification.json"
    f.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(FormatError) as ei:
        read_garmentcode(f, spacing=0.1)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(str(f)) and f.name in msg
    assert needle in msg


def test_missing_file_and_bad_parameters(tmp_path):
    with pytest.raises(FormatError, match="cannot read|no such file"):
        read_garmentcode(tmp_path / "nope.json")
    f = _write(tmp_path, {"front": _square(50.0)})
    with pytest.raises(ValueError, match="spacing"):
        read_garmentcode(f, spacing=0)
    with pytest.raises(ValueError, match="orientation"):
        read_garmentcode(f, orientation="random")
    with pytest.raises(FormatError, match="exceed the maximum"):
        read_garmentcode(_write(tmp_path, {"a": _square(), "b": _square()}, name="two.json"), max_panels=1)
