"""The procedural corpus (garmage.synthetic): invariants over a generated set, the issue's example designs,
determinism, label coverage, captions, statistics, splits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from garmage.garment import CATEGORIES, PANEL_CLASSES, Garment
from garmage.io.obj import read_obj, write_obj
from garmage.synthetic import (DEFAULT_PARTICLE_DISTANCE, category_for, check_invariants, draft,
                               generate_garment, stratified_split, violations)

SEED = 3
CATS = ("tops", "outerwear", "pants", "skirts", "dresses", "other")
PER_CATEGORY = 6
FIRST = {"tops": "top", "outerwear": "jacket", "pants": "pants", "skirts": "skirt", "dresses": "dress",
         "other": "vest"}


@pytest.fixture(scope="module")
def corpus() -> list[Garment]:
    """36 garments at the default resolution, 6 per category (indices 0..35, category forced round-robin)."""
    return [generate_garment(i, SEED, category=CATS[i % len(CATS)]) for i in range(PER_CATEGORY * len(CATS))]


@pytest.fixture(scope="module")
def figures(corpus) -> list[dict[str, float]]:
    return [check_invariants(g) for g in corpus]


def test_all_invariants_hold(corpus, figures):
    bad = {g.id: violations(f) for g, f in zip(corpus, figures) if violations(f)}
    assert not bad, json.dumps(bad, indent=1)


def test_invariant_figures_are_measured(figures):
    for f in figures:
        assert f["stitch_gap_max_mm"] <= 0.5
        assert f["seam_mismatch_max_pct"] <= 2.0
        assert abs(f["area_ratio_median"] - 1) <= 0.05
        assert 0.75 <= f["area_ratio_p5"] and f["area_ratio_p95"] <= 1.25
        assert f["min_signed_distance_mm"] >= 2.0
        assert f["seams"] >= min(3.0, f["panels"]) and f["stitches"] > 0  # a 2-piece skirt has 2 seams
        assert f["outline_crossings"] == 0  # no pattern piece folds over itself
        assert f["min_angle_deg"] >= 5.0 and f["min_area_mm2"] >= 0.5 and f["area_ratio_dev_p95"] <= 0.15


def test_violations_reports_broken_limits():
    f = {"stitch_gap_max_mm": 3.0, "seam_mismatch_max_pct": 0.1, "area_ratio_median_dev": 0.0,
         "area_ratio_p5": 0.9, "area_ratio_p95": 1.1, "min_signed_distance_mm": -1.0, "warp_ok": 1.0,
         "outline_crossings": 0.0, "min_angle_deg": 20.0, "min_area_mm2": 30.0, "area_ratio_dev_p95": 0.05}
    v = violations(f)
    assert len(v) == 2 and any("stitch_gap" in x for x in v) and any("signed_distance" in x for x in v)
    assert any("outline_crossings" in x for x in violations(dict(f, outline_crossings=1.0)))
    # the quality targets are invariants too: a sliver or a distorted flattening makes the draft redrawn
    assert [x.split(" =")[0] for x in violations(dict(f, stitch_gap_max_mm=0.1, min_signed_distance_mm=3.0,
                                                      min_angle_deg=2.3, min_area_mm2=0.4,
                                                      area_ratio_dev_p95=0.2))] == [
        "min_angle_deg", "min_area_mm2", "area_ratio_dev_p95"]


def test_metadata_captions_and_warp(corpus):
    for i, g in enumerate(corpus):
        assert g.id == f"syn-{SEED:04d}-{i:06d}"
        assert g.meta.category in CATS and g.meta.category in CATEGORIES
        assert g.meta.source == "synthetic:v1"
        json.dumps(g.meta.attributes)  # JSON-serialisable
        parts = [p.strip() for p in g.meta.caption.split(",")]
        assert parts[0] == FIRST[g.meta.category]
        assert len(parts) >= 3 and all(parts)
        for p in g.panels:
            assert p.label in PANEL_CLASSES
            assert np.allclose(p.warp, [0.0, 1.0])


def test_panel_statistics(corpus):
    n = np.array([len(g.panels) for g in corpus])
    assert n.mean() >= 10.0, f"panels per garment {n.mean():.2f} +- {n.std():.2f}"
    assert n.std() >= 3.0 and n.max() <= 32
    assert len({g.meta.category for g in corpus}) == 6


def test_garments_validate_and_round_trip(corpus, tmp_path):
    g = corpus[4]
    path = write_obj(g, tmp_path / f"{g.id}.obj")
    back = read_obj(path)
    assert back.labels == g.labels and back.meta.caption == g.meta.caption
    assert np.array_equal(back.stitches, g.stitches)
    assert np.allclose(back.panels[0].uv, g.panels[0].uv, atol=1e-8)
    Garment(g.id, g.panels, g.stitches, g.meta)  # validation by construction


def test_byte_identical_determinism(tmp_path):
    a = generate_garment(11, 5)
    b = generate_garment(11, 5)
    pa, pb = write_obj(a, tmp_path / "a" / "g.obj"), write_obj(b, tmp_path / "b" / "g.obj")
    assert pa.read_bytes() == pb.read_bytes()
    assert pa.with_suffix(".json").read_bytes() == pb.with_suffix(".json").read_bytes()
    c = generate_garment(12, 5)
    assert c.meta.attributes != a.meta.attributes or c.n_vertices != a.n_vertices


def test_category_for_matches_generation():
    for i in range(2):
        assert generate_garment(i, 9).meta.category == category_for(i, 9)
    cats = [category_for(i, 1) for i in range(400)]
    assert set(cats) == set(CATS)


# ------------------------------------------------------------------------------- the examples


def _stitch_partners(g: Garment, panel_id: str) -> set[str]:
    k = [p.id for p in g.panels].index(panel_id)
    out = set()
    for (pa, _), (pb, _) in g.stitches:
        if pa == k and pb != k:
            out.add(g.panels[pb].id)
        if pb == k and pa != k:
            out.add(g.panels[pa].id)
    return out


def _ok(g: Garment) -> None:
    assert not violations(check_invariants(g)), violations(check_invariants(g))


def test_six_gore_flared_midi_skirt():
    g = draft("skirts", {"silhouette": "flared", "length": "midi", "gores": 6, "waistband": True,
                         "skirt_detail": "plain", "waistline": "natural"})
    skirt = [p for p in g.panels if p.label.startswith("skirt_pant")]
    assert len(skirt) == 6
    assert [p.label for p in g.panels].count("waist") == 1
    assert _stitch_partners(g, "waistband") >= {p.id for p in skirt}  # many-to-one: band across 6 gores
    assert "6 gores" in g.meta.caption and g.meta.caption.startswith("skirt, flared, midi length")
    _ok(g)


def test_straight_trousers_with_waistband():
    g = draft("pants", {"silhouette": "straight", "length": "full", "waistband": True, "cuffs": False})
    labels = g.labels
    assert labels.count("skirt_pant_front") == 2 and labels.count("skirt_pant_back") == 2
    assert labels.count("waist") == 2
    # each waistband half spans a front and a back panel; the halves meet at centre front and back
    assert _stitch_partners(g, "waistband_L") == {"pant_front_L", "pant_back_L", "waistband_R"}
    assert "pant_front_R" in _stitch_partners(g, "pant_front_L")  # crotch seam
    _ok(g)


def test_tshirt_set_in_short_sleeves_rib_collar():
    g = draft("tops", {"silhouette": "regular", "length": "hip", "sleeve_length": "short", "sleeve_type": "set-in",
                       "collar": "rib", "neckline": "crew", "opening": "none", "two_piece_sleeves": False,
                       "princess_seams": False, "hem_band": False})
    assert g.labels.count("sleeve") == 2 and g.labels.count("collar") == 1
    front = [p.id for p in g.panels if p.label == "body_front"]
    back = [p.id for p in g.panels if p.label == "body_back"]
    assert set(front + back) <= _stitch_partners(g, "collar")  # the collar sits across front and back
    assert {"front"} <= _stitch_partners(g, "sleeve_L") and (set(back) & _stitch_partners(g, "sleeve_L"))
    assert "short sleeves" in g.meta.caption and "rib collar" in g.meta.caption
    _ok(g)


def test_long_sleeve_shirt_cuffs_stand_collar():
    g = draft("tops", {"sleeve_length": "long", "cuffs": True, "collar": "stand", "opening": "buttoned",
                       "neckline": "round", "sleeve_type": "set-in"})
    assert g.labels.count("cuff") == 2 and g.labels.count("collar") == 1 and g.labels.count("stripe") == 1
    assert g.labels.count("body_front") >= 2  # left and right fronts either side of the button stand
    assert any("sleeve" in pid for pid in _stitch_partners(g, "cuff_L"))
    assert "cuffs" in g.meta.caption and "stand collar" in g.meta.caption
    _ok(g)


def test_dress_fitted_bodice_waist_seam_gathered_skirt():
    g = draft("dresses", {"silhouette": "fit-and-flare", "waistline": "natural", "skirt_detail": "gathers",
                          "length": "knee", "sleeve_length": "short", "sleeve_type": "puff", "neckline": "round",
                          "gores": 4, "opening": "none", "collar": "none"})
    skirts = [p.id for p in g.panels if p.label.startswith("skirt_pant")]
    bodice = [p.id for p in g.panels if p.label in ("body_front", "body_back")]
    assert len(skirts) == 4 and bodice
    waist_partners = set().union(*[_stitch_partners(g, s) for s in skirts])
    assert set(bodice) <= waist_partners  # the waist seam joins every bodice piece to the skirt
    assert g.meta.attributes["skirt_detail"] == "gathers"
    assert g.meta.caption.startswith("dress, fit-and-flare, knee length, fitted waist, short puff sleeves")
    _ok(g)


def test_open_front_jacket_with_lapels():
    g = draft("outerwear", {"collar": "lapel", "opening": "open", "length": "hip", "sleeve_length": "long"})
    lapels = [p for p in g.panels if p.id.startswith("lapel")]
    assert len(lapels) == 2 and all(p.label == "collar" for p in lapels)
    assert _stitch_partners(g, "lapel_L") == {"front_L"}
    assert "open front" in g.meta.caption and "lapels" in g.meta.caption
    _ok(g)


def test_darts_are_stitched_within_their_panel():
    g = draft("dresses", {"silhouette": "a-line", "waistline": "natural", "darts": True, "princess_seams": False,
                          "opening": "none", "gores": 2, "skirt_detail": "plain"})
    k = [p.id for p in g.panels].index("front")
    inner = [(a, b) for (pa, a), (pb, b) in g.stitches if pa == k and pb == k]
    assert len(inner) >= 4  # two darts, both legs paired
    _ok(g)


def test_design_validation():
    with pytest.raises(ValueError):
        draft("skirts", {"silhouette": "balloon"})
    with pytest.raises(ValueError):
        draft("skirts", {"no_such_key": 1})
    with pytest.raises(ValueError):
        draft("hats", {})


# ------------------------------------------------------------------------------- coverage and splits


def test_label_coverage_over_built_garments():
    """All 15 classes and all 6 categories over 100 sampled garments, >= 11 panels on average (at a coarse
    7 cm particle distance and without the invariant check, for speed: the panel structure and labels do
    not depend on the mesh resolution)."""
    labels, n, cats = set(), [], set()
    for i in range(100):
        g = draft(category_for(i, 101), garment_id=f"cov-{i}", seed=101, index=i, particle_distance=0.07,
                  validate=False)
        labels.update(g.labels)
        n.append(len(g.panels))
        cats.add(g.meta.category)
    assert labels >= set(PANEL_CLASSES), sorted(set(PANEL_CLASSES) - labels)
    assert cats == set(CATS)
    # GarmageSet: 13.6 +- 7.9; independent coin flips per extra gave 12.5 +- 6.2 here
    assert np.mean(n) >= 11.0 and np.std(n) >= 6.5 and max(n) <= 32, (np.mean(n), np.std(n), max(n))
    assert np.percentile(n, 5) <= 5 and np.percentile(n, 95) >= 25, np.percentile(n, [5, 95])


def test_design_extras_come_together():
    """One complexity draw per design couples the structural extras (plain and elaborate designs), while
    each extra keeps a share near its base chance."""
    from garmage.synthetic.design import sample_design

    rng = np.random.default_rng(7)
    keys = ("cuffs", "two_piece_sleeves", "center_back_seam", "princess_back", "side_panels")
    X = np.array([[bool(d[k]) for k in keys] + [d["pockets"] != "none"]
                  for d in (sample_design("outerwear", rng) for _ in range(600))], float)
    C = np.corrcoef(X.T)[np.triu_indices(X.shape[1], 1)]
    assert C.mean() > 0.2, C.round(2)  # independent flips: ~0 (cuffs/two-piece follow sleeves only)
    assert 0.4 < X[:, 2].mean() < 0.85  # centre back seam, base chance 0.75


def test_stratified_split():
    ids = [f"g{i}" for i in range(300)]
    cats = [CATS[i % 5] if i % 7 else "dresses" for i in range(300)]
    s1 = stratified_split(ids, cats, seed=4)
    assert s1 == stratified_split(list(reversed(ids)), list(reversed(cats)), seed=4)
    assert set(s1.values()) == {"train", "val", "test"}
    for c in set(cats):
        members = [i for i, cc in zip(ids, cats) if cc == c]
        n = len(members)
        counts = {k: sum(1 for m in members if s1[m] == k) for k in ("train", "val", "test")}
        assert abs(counts["train"] - 0.8 * n) <= 1 and abs(counts["val"] - 0.1 * n) <= 1
    assert stratified_split(ids, cats, seed=5) != s1
    with pytest.raises(ValueError):
        stratified_split(ids, cats[:-1], seed=0)


def test_default_particle_distance():
    assert 0.01 <= DEFAULT_PARTICLE_DISTANCE <= 0.02


# ------------------------------------------------------------------------------- quality and new panel kinds


def test_triangle_quality_on_known_triangles():
    from garmage.synthetic.checks import triangle_quality

    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2], [0.0, 1.0], [1.0, 1e-3]])
    ang, area = triangle_quality(uv, np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))
    assert np.allclose(ang[:2], [60.0, 45.0]) and ang[2] < 0.1
    assert np.allclose(area, [np.sqrt(3) / 4, 0.5, 5e-4])


def test_captions_match_structure(corpus):
    from garmage.synthetic.checks import caption_mismatches

    bad = {g.id: caption_mismatches(g) for g in corpus if caption_mismatches(g)}
    assert not bad, bad


def test_caption_checker_catches_claims_the_garment_lacks():
    from dataclasses import replace

    from garmage.synthetic.checks import caption_mismatches

    g = draft("skirts", {"gores": 4, "waistband": True, "skirt_detail": "plain", "pockets": "none"})
    assert caption_mismatches(g) == [] and "4 gores" in g.meta.caption
    lie = lambda c: Garment(g.id, g.panels, g.stitches, replace(g.meta, caption=c))
    assert any("6 gores" in m for m in caption_mismatches(lie(g.meta.caption.replace("4 gores", "6 gores"))))
    assert caption_mismatches(lie(g.meta.caption + ", patch pockets"))
    assert caption_mismatches(lie(g.meta.caption.replace(", waistband", "")))


def _quality(g):
    from garmage.synthetic.checks import quality

    return quality(g)


def test_ruled_collars_and_waistbands_flatten_exactly():
    """Collars and waistbands are developable (cone or cylinder): their pattern is their development, so
    the 2D/3D area ratio stays within a few percent (the landed bands reached 0.03-5). Open collars (button
    fronts) still reach ~0.15 where the outline is made length-true (see the report)."""
    from garmage.mesh import triangle_areas_2d, triangle_areas_3d

    for cat, des, label in (("tops", {"collar": "rib", "opening": "none", "neckline": "round"}, "collar"),
                            ("skirts", {"waistband": True, "gores": 6}, "waist"),
                            ("pants", {"waistband": True, "length": "shorts"}, "waist")):
        g = draft(cat, des, seed=4711)
        bands = [p for p in g.panels if p.label == label]
        assert bands
        for p in bands:
            r = triangle_areas_2d(p.uv, p.faces) / triangle_areas_3d(p.xyz, p.faces)
            assert np.percentile(np.abs(r - 1), 95) < 0.05, (cat, p.id)
        _ok(g)


def test_side_panels():
    g = draft("tops", {"side_panels": True, "length": "waist", "opening": "none", "princess_seams": False,
                       "sleeve_length": "short"}, seed=4712)
    sides = [p.id for p in g.panels if p.label == "body_side"]
    assert sides == ["side_L", "side_R"] and "side panels" in g.meta.caption
    partners = _stitch_partners(g, "side_L")
    assert {"front", "back"} & partners and any(p.label == "body_back" for p in g.panels if p.id in partners)
    _ok(g)


def test_patch_pockets_on_skirt_pants_and_jacket():
    for cat, des in (("skirts", {"gores": 2, "pockets": "patch", "length": "knee"}),
                     ("pants", {"pockets": "patch", "length": "full"}),
                     ("outerwear", {"pockets": "patch", "length": "thigh", "opening": "zip", "princess_seams": False})):
        g = draft(cat, des, seed=4713)
        pockets = [p.id for p in g.panels if p.label == "pocket"]
        assert len(pockets) == 2 and "patch pockets" in g.meta.caption, (cat, g.labels)
        for pid in pockets:
            hosts = _stitch_partners(g, pid)
            assert len(hosts) == 1 and g.panels[[p.id for p in g.panels].index(hosts.pop())].label != "pocket"
        _ok(g)


def test_hood_and_vest():
    g = draft("other", {"collar": "hood", "opening": "zip", "length": "hip"}, seed=4714)
    assert g.meta.category == "other" and g.meta.caption.startswith("vest") and "hood" in g.meta.caption
    assert g.labels.count("hat") == 2 and "sleeve" not in g.labels and "sleeveless" in g.meta.caption
    assert "hood_R" in _stitch_partners(g, "hood_L")  # the centre back seam
    assert any(g.panels[[p.id for p in g.panels].index(q)].label == "body_back" for q in _stitch_partners(g, "hood_L"))
    _ok(g)


QUALITY_SEED = 8642  # used by no other test or benchmark


def test_quality_targets_on_unseen_seed():
    """Per-garment p95 |2D/3D area ratio - 1| <= 0.15, median ratio ~1 and no sliver triangle (2D angle < 5
    degrees or area < 0.5 mm^2) on one garment per non-trouser category drawn by the design sampler
    (trousers: the next test)."""
    from garmage.synthetic.checks import quality

    p95 = []
    for i, c in enumerate(("tops", "outerwear", "skirts", "dresses", "other")):
        q = quality(generate_garment(i, QUALITY_SEED, category=c))
        p95.append(q["ratio_dev_p95"])
        assert q["ratio_dev_p95"] <= 0.15, (c, q)
        assert abs(q["ratio_median"] - 1) <= 0.02, (c, q)
        assert q["bad_triangles"] == 0 and q["min_angle_deg"] >= 5.0 and q["min_area_mm2"] >= 0.5, (c, q)
    assert np.median(p95) <= 0.11, p95


def test_quality_targets_on_trousers():
    """The crotch closes in a round U (no sliver fork): trousers meet every quality target."""
    from garmage.synthetic.checks import quality, quality_violations

    q = quality(generate_garment(5, QUALITY_SEED, category="pants"))
    assert not quality_violations(q), q
    assert q["bad_triangles"] == 0 and q["ratio_dev_p95"] <= 0.13, q


def test_inseam_pockets_hang_in_the_side_seams():
    """In-seam pockets: two bags per side, one sewn to each side of the seam's opening, the bags sewn to
    each other; the host panels are no longer stitched to each other along the opening."""
    for cat, des in (("pants", {"pockets": "in-seam", "length": "full"}),
                     ("skirts", {"pockets": "in-seam", "gores": 2, "length": "knee"})):
        g = draft(cat, des, seed=4716)
        ids = [p.id for p in g.panels]
        bags = sorted(p.id for p in g.panels if p.label == "pocket")
        assert bags == ["pocket_in_L_a", "pocket_in_L_b", "pocket_in_R_a", "pocket_in_R_b"], (cat, bags)
        assert "in-seam pockets" in g.meta.caption and "patch" not in g.meta.caption
        for side in "LR":
            a, b = _stitch_partners(g, f"pocket_in_{side}_a"), _stitch_partners(g, f"pocket_in_{side}_b")
            assert f"pocket_in_{side}_b" in a and f"pocket_in_{side}_a" in b
            host_a = [q for q in a if not q.startswith("pocket")]
            host_b = [q for q in b if not q.startswith("pocket")]
            assert len(host_a) == 1 and len(host_b) == 1 and host_a != host_b, (host_a, host_b)
            # the bags lie inside the garment: closer to the body than the host cloth over them
            from scipy.spatial import cKDTree

            from garmage.synthetic.body import get_body

            bag = g.panels[ids.index(f"pocket_in_{side}_a")].xyz
            host = np.concatenate([g.panels[ids.index(h)].xyz for h in host_a + host_b])
            _, k = cKDTree(host).query(bag)
            sd = get_body().signed_distance(np.r_[bag, host[k]])
            assert np.median(sd[:len(bag)]) < np.median(sd[len(bag):]) - 0.001, cat
        _ok(g)


def test_quality_gate_leaves_no_slivers():
    """Darted and many-gored designs used to leave sliver triangles (dart tips closed by the flattening,
    a dart mouth 0.5 mm from a gore split); every triangle now has a 2D angle >= 5 deg and area >= 0.5 mm^2."""
    from garmage.synthetic.checks import quality

    g = draft("dresses", {"darts": True, "princess_seams": False, "waistline": "dropped", "gores": 12,
                          "silhouette": "sheath", "length": "knee", "sleeve_length": "sleeveless",
                          "neckline": "scoop", "opening": "none"}, seed=4717)
    assert g.meta.attributes["darts"] and any(int(a) == int(b) for (a, _), (b, _) in g.stitches)
    q = quality(g)
    assert q["bad_triangles"] == 0 and q["min_angle_deg"] >= 5.0 and q["min_area_mm2"] >= 0.5, q
    _ok(g)
