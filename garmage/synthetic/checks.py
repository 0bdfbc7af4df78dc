"""Measured invariants of a synthetic garment and the limits they must satisfy.

:func:`check_invariants` measures, :func:`violations` compares with :data:`LIMITS`:

* ``stitch_gap_max_mm`` — largest 3D distance between the two vertices of a stitch (<= 0.5 mm);
* ``seam_mismatch_max_pct`` — largest relative difference of the 2D lengths of the two sides of a seam
  (<= 2 %). A seam is a maximal run of stitches whose vertices are consecutive boundary vertices on both
  panels; seams shorter than ``3`` segments are compared against an absolute 1.5 mm floor;
* ``area_ratio_median`` / ``_p5`` / ``_p95`` — per-triangle 2D/3D area ratio (median within 1 +- 0.05,
  5th and 95th percentiles within 1 +- 0.25);
* ``min_signed_distance_mm`` — smallest signed distance of any vertex to the avatar (>= 2 mm);
* ``warp_ok`` — every panel's warp is (0, 1);
* ``outline_crossings`` — 2D boundary loops that touch or cross themselves (0: every pattern piece is a
  simple polygon, no fold of the flattening);
* ``min_angle_deg`` / ``min_area_mm2`` / ``area_ratio_dev_p95`` — the corpus quality targets of
  :data:`QUALITY_LIMITS` (every 2D triangle's smallest angle >= 5 degrees and area >= 0.5 mm^2, the p95 of
  |2D/3D area ratio - 1| <= 0.15), so the rare draft that breaks them (a pattern outline that pinches to a
  millimetre gap, meshed as a sliver) is redrawn like any other.
"""

from __future__ import annotations

import numpy as np

from garmage.garment import Garment
from garmage.mesh import triangle_areas_2d, triangle_areas_3d

LIMITS = {
    "stitch_gap_max_mm": ("<=", 0.5),
    "seam_mismatch_max_pct": ("<=", 2.0),
    "area_ratio_median_dev": ("<=", 0.05),
    "area_ratio_p5": (">=", 0.75),
    "area_ratio_p95": ("<=", 1.25),
    "min_signed_distance_mm": (">=", 2.0),
    "warp_ok": (">=", 1.0),
    "outline_crossings": ("<=", 0.0),
    "min_angle_deg": (">=", 5.0),
    "min_area_mm2": (">=", 0.5),
    "area_ratio_dev_p95": ("<=", 0.15),
}


def _outline_crossings(panel) -> int:
    """Number of the panel's 2D boundary loops that touch or cross themselves (a folded flattening)."""
    from garmage.triangulate import first_crossing

    return sum(first_crossing(panel.uv[np.asarray(loop)]) is not None for loop in panel.boundary)


def _seam_runs(g: Garment) -> list[np.ndarray]:
    """Split the stitches into seams: runs whose ends are neighbours on their panels' boundary loops."""
    st = g.stitches
    if len(st) == 0:
        return []
    nxt = []
    for p in g.panels:
        m = {}
        for loop in p.boundary:
            for a, b in zip(loop, np.roll(loop, -1)):
                m.setdefault(int(a), set()).add(int(b))
                m.setdefault(int(b), set()).add(int(a))
        nxt.append(m)

    def adj(pi: int, a: int, b: int) -> bool:
        return b in nxt[pi].get(a, ())

    # Group by panel pair, then chain consecutive pairs.
    groups: dict[tuple[int, int], list[int]] = {}
    for k, ((pa, _), (pb, _)) in enumerate(st):
        groups.setdefault((int(pa), int(pb)), []).append(k)
    runs = []
    for (pa, pb), ks in groups.items():
        ks = list(ks)
        used = set()
        # adjacency between stitches: neighbours on both panels' boundaries (found through a vertex index,
        # linear in the group's size; each list in the group's order, as a pairwise scan would give)
        by_a: dict[int, list[int]] = {}
        for k in ks:
            by_a.setdefault(int(st[k, 0, 1]), []).append(k)
        nbr = {}
        for k1 in ks:
            a1, b1 = int(st[k1, 0, 1]), int(st[k1, 1, 1])
            nbr[k1] = sorted({k2 for a2 in nxt[pa].get(a1, ()) for k2 in by_a.get(a2, ())
                              if k2 != k1 and adj(pb, b1, int(st[k2, 1, 1]))})
        for k in ks:
            if k in used:
                continue
            comp, stack = [], [k]
            used.add(k)
            while stack:
                c = stack.pop()
                comp.append(c)
                for q in nbr[c]:
                    if q not in used:
                        used.add(q)
                        stack.append(q)
            if len(comp) >= 2:
                runs.append(_order_run(st, comp, nxt[pa]))
    return runs


def _order_run(st, comp, nbrs: dict[int, set[int]]) -> np.ndarray:
    """Order a connected run of stitches along its first panel's boundary (``nbrs``: that panel's boundary
    neighbours per vertex): from an end (a stitch with at most one neighbour), each next stitch the first
    unvisited neighbour in ``comp``'s order."""
    comp = list(comp)
    if len(comp) <= 2:
        return np.asarray(comp)
    pos = {k: i for i, k in enumerate(comp)}
    by_a: dict[int, list[int]] = {}
    for k in comp:
        by_a.setdefault(int(st[k, 0, 1]), []).append(k)
    near = {k: [q for a2 in nbrs.get(int(st[k, 0, 1]), ()) for q in by_a.get(a2, ()) if q != k] for k in comp}
    ends = [k for k in comp if len(near[k]) <= 1]
    start = ends[0] if ends else comp[0]
    order, seen = [start], {start}
    while len(order) < len(comp):
        nx = [q for q in near[order[-1]] if q not in seen]
        if not nx:
            break
        q = min(nx, key=pos.__getitem__)
        order.append(q)
        seen.add(q)
    return np.asarray(order)


def check_invariants(garment: Garment, body=None) -> dict[str, float]:
    """Measure the invariants (see the module docstring); ``body`` defaults to the shared avatar."""
    from garmage.synthetic.body import get_body

    body = body or get_body()
    g = garment
    fig: dict[str, float] = {}
    st = g.stitches
    if len(st):
        pa = [g.panels[int(i)] for i in st[:, 0, 0]]
        pb = [g.panels[int(i)] for i in st[:, 1, 0]]
        xa = np.array([p.xyz[int(v)] for p, v in zip(pa, st[:, 0, 1])])
        xb = np.array([p.xyz[int(v)] for p, v in zip(pb, st[:, 1, 1])])
        fig["stitch_gap_max_mm"] = float(np.linalg.norm(xa - xb, axis=1).max() * 1000)
    else:
        fig["stitch_gap_max_mm"] = 0.0
    worst = 0.0
    nseams = 0
    for run in _seam_runs(g):
        if len(run) < 2:
            continue
        nseams += 1
        lens = []
        for e in (0, 1):
            p = g.panels[int(st[run[0], e, 0])]
            uv = p.uv[st[run, e, 1]]
            lens.append(float(np.linalg.norm(np.diff(uv, axis=0), axis=1).sum()))
        l1, l2 = lens
        den = max(l1, l2)
        if len(run) - 1 < 3:
            diff = max(abs(l1 - l2) - 0.0015, 0.0)
        else:
            diff = abs(l1 - l2)
        worst = max(worst, 100.0 * diff / max(den, 1e-9))
    fig["seam_mismatch_max_pct"] = worst
    fig["seams"] = float(nseams)
    ang, ar, r, _ = _per_triangle(g)
    fig["min_angle_deg"] = float(ang.min())
    fig["min_area_mm2"] = float(ar.min() * 1e6)
    fig["area_ratio_dev_p95"] = float(np.percentile(np.abs(r - 1.0), 95))
    fig["area_ratio_median"] = float(np.median(r))
    fig["area_ratio_median_dev"] = abs(fig["area_ratio_median"] - 1.0)
    fig["area_ratio_p5"] = float(np.percentile(r, 5))
    fig["area_ratio_p95"] = float(np.percentile(r, 95))
    allx = np.concatenate([p.xyz for p in g.panels])
    fig["min_signed_distance_mm"] = float(body.signed_distance(allx).min() * 1000)
    fig["warp_ok"] = float(all(np.allclose(p.warp, [0.0, 1.0]) for p in g.panels))
    fig["outline_crossings"] = float(sum(_outline_crossings(p) for p in g.panels))
    fig["panels"] = float(len(g.panels))
    fig["stitches"] = float(len(st))
    fig["vertices"] = float(g.n_vertices)
    return fig


def violations(figures: dict[str, float]) -> list[str]:
    """One line per invariant the figures break (empty = all hold)."""
    out = []
    for key, (op, lim) in LIMITS.items():
        if key not in figures:
            out.append(f"{key}: not measured")
            continue
        v = figures[key]
        ok = v <= lim if op == "<=" else v >= lim
        if not ok:
            out.append(f"{key} = {v:.4g} (must be {op} {lim})")
    return out


# ------------------------------------------------------------------------------------------ quality

#: Quality targets of the corpus (per garment unless stated): every triangle's 2D minimum angle and area,
#: the 95th percentile and the median of |2D/3D area ratio - 1| over the garment's triangles.
QUALITY_LIMITS = {
    "min_angle_deg": LIMITS["min_angle_deg"],
    "min_area_mm2": LIMITS["min_area_mm2"],
    "ratio_dev_p95": LIMITS["area_ratio_dev_p95"],
}


def triangle_quality(uv: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum interior angle (degrees) and area (m^2) of each 2D triangle.

    Parameters
    ----------
    uv : (n, 2) float
        Vertex positions.
    faces : (f, 3) int
        Triangles.

    Returns
    -------
    min_angle : (f,) float
        Smallest of the three angles, in degrees (0 for a degenerate triangle).
    area : (f,) float
        Unsigned area.
    """
    P = uv[faces]  # (f, 3, 2)
    e = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 1], P[:, 0] - P[:, 2]], axis=1)  # (f, 3, 2)
    L = np.linalg.norm(e, axis=2)
    area = triangle_areas_2d(uv, faces)
    # angle at corner k lies between edges k-1 (reversed) and k
    ang = []
    for k in range(3):
        a, b = -e[:, k - 1], e[:, k]
        den = L[:, k - 1] * L[:, k]
        c = np.where(den > 0, (a * b).sum(axis=1) / np.maximum(den, 1e-300), 1.0)
        ang.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return np.min(np.stack(ang, axis=1), axis=1), area


def _bad(ang: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Triangles below the :data:`LIMITS` 2D angle (degrees) or area (m^2)."""
    return (ang < LIMITS["min_angle_deg"][1]) | (area < LIMITS["min_area_mm2"][1] * 1e-6)


def bad_triangle_mask(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(f,)`` bool: the 2D triangles a corpus garment may not hold (angle < 5 degrees or area < 0.5 mm^2)."""
    return _bad(*triangle_quality(uv, faces))


def _per_triangle(g: Garment) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Over all the garment's triangles: 2D minimum angle (degrees), 2D area, 2D/3D area ratio, 3D area."""
    ang, a2, a3 = [], [], []
    for p in g.panels:
        a, s = triangle_quality(p.uv, p.faces)
        ang.append(a)
        a2.append(s)
        a3.append(triangle_areas_3d(p.xyz, p.faces))
    ang, a2, a3 = (np.concatenate(x) for x in (ang, a2, a3))
    return ang, a2, a2 / np.maximum(a3, 1e-15), a3


def quality(garment: Garment) -> dict[str, float]:
    """Mesh and flattening quality of one garment (the figures the corpus is held to).

    Returns a dict with: ``min_angle_deg`` / ``min_area_mm2`` (over all 2D triangles), ``bad_triangles``
    (2D angle < 5 degrees or area < 0.5 mm^2), ``triangles``, ``ratio_median`` (per-triangle 2D/3D area
    ratio), ``ratio_dev_p95`` (95th percentile of |ratio - 1|), ``compressed_frac`` (share of the 3D area
    whose 2D/3D ratio exceeds 1.05: cloth drawn smaller in 3D than its pattern), ``stretched_frac`` (ratio
    below 0.95), ``panels``, ``seams`` (maximal stitched runs, see :func:`check_invariants`), ``vertices``.
    """
    ang, ar, rat, a3s = _per_triangle(garment)
    dev = np.abs(rat - 1.0)
    tot = float(a3s.sum())
    return {
        "min_angle_deg": float(ang.min()),
        "min_area_mm2": float(ar.min() * 1e6),
        "bad_triangles": float(_bad(ang, ar).sum()),
        "triangles": float(len(ang)),
        "ratio_median": float(np.median(rat)),
        "ratio_dev_p95": float(np.percentile(dev, 95)),
        "compressed_frac": float(a3s[rat > 1.05].sum() / tot),
        "stretched_frac": float(a3s[rat < 0.95].sum() / tot),
        "panels": float(len(garment.panels)),
        "seams": float(len(_seam_runs(garment))),
        "vertices": float(garment.n_vertices),
    }


def quality_violations(q: dict[str, float]) -> list[str]:
    """One line per :data:`QUALITY_LIMITS` entry the figures of :func:`quality` break."""
    out = []
    for key, (op, lim) in QUALITY_LIMITS.items():
        v = q[key]
        if not (v <= lim if op == "<=" else v >= lim):
            out.append(f"{key} = {v:.4g} (must be {op} {lim})")
    return out


# ------------------------------------------------------------------------------------------ captions

_SLEEVE_WORDS = ("sleeves",)


def caption_mismatches(garment: Garment) -> list[str]:
    """Claims of the caption that the garment's panels and stitches do not bear out (empty = honest).

    Read from the structure only (labels, panel counts, stitches), not from the design attributes:
    ``N gores`` = the number of skirt panels (``skirt_pant_*`` of a skirt or a dress's skirt), ``cuffs`` /
    ``waistband`` / ``hem band`` / ``ruffle hem`` / ``hood`` / ``pockets`` / ``side panels`` / a collar word /
    ``button front`` / ``sleeves`` <=> panels of class cuff / waist / hem / ruffles / hat / pocket /
    body_side or skirt_pant_side / collar / stripe / sleeve; ``darts`` => a panel stitched to itself;
    ``sleeveless`` / ``strapless`` => no sleeve panel. The first part must name the category.
    """
    from collections import Counter

    g = garment
    parts = [p.strip() for p in g.meta.caption.split(",")]
    lab = Counter(g.labels)
    cat = g.meta.category
    out: list[str] = []
    first = {"tops": "top", "outerwear": "jacket", "pants": "pants", "skirts": "skirt", "dresses": "dress"}
    if cat in first and parts[0] != first[cat]:
        if not (cat == "other" or parts[0] in _OTHER_NAMES):
            out.append(f"caption starts with {parts[0]!r}, category is {cat}")
    if cat == "other" and parts[0] not in _OTHER_NAMES:
        out.append(f"caption of an 'other' garment starts with {parts[0]!r}")
    has = lambda word: any(p == word or p.endswith(" " + word) for p in parts)

    def claim(word_present: bool, n: int, what: str, cls: str) -> None:
        if word_present and n == 0:
            out.append(f"caption says {what!r}, no {cls} panel")
        if not word_present and n > 0:
            out.append(f"{n} {cls} panel(s), caption does not say {what!r}")

    claim(has("cuffs"), lab["cuff"], "cuffs", "cuff")
    claim(has("waistband"), lab["waist"], "waistband", "waist")
    claim(has("hem band"), lab["hem"], "hem band", "hem")
    claim(has("ruffle hem") or has("ruffles"), lab["ruffles"], "ruffle hem", "ruffles")
    claim(has("hood"), lab["hat"], "hood", "hat")
    claim(has("pockets"), lab["pocket"], "pockets", "pocket")
    claim(has("button front") or has("button stand") or has("stripe"), lab["stripe"], "button front", "stripe")
    collar_words = ("rib collar", "stand collar", "lapels", "shirt collar")
    claim(any(has(w) for w in collar_words), lab["collar"], "collar", "collar")
    sides = lab["body_side"] + (lab["skirt_pant_side"] if cat != "skirts" and cat != "dresses" else 0)
    claim(has("side panels"), sides, "side panels", "body_side")
    sleeves = lab["sleeve"]
    said = any(p.endswith("sleeves") for p in parts)
    if said and sleeves == 0:
        out.append("caption says sleeves, no sleeve panel")
    if (has("sleeveless") or has("strapless")) and sleeves:
        out.append(f"caption says sleeveless, {sleeves} sleeve panels")
    if sleeves and not said:
        out.append(f"{sleeves} sleeve panels, caption names no sleeves")
    gores = [p for p in parts if p.endswith(" gores")]
    nsk = sum(lab[c] for c in ("skirt_pant_front", "skirt_pant_back", "skirt_pant_side"))
    if gores:
        n = int(gores[0].split()[0])
        if n != nsk:
            out.append(f"caption says {n} gores, {nsk} skirt panels")
    if has("darts"):
        self_st = any(int(a) == int(b) for (a, _), (b, _) in g.stitches)
        if not self_st:
            out.append("caption says darts, no panel is stitched to itself")
    return out


#: First words of captions of the category "other".
_OTHER_NAMES = ("jumpsuit", "vest", "romper")
