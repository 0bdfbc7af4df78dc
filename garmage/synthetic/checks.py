"""Measured invariants of a synthetic garment and the limits they must satisfy.

:func:`check_invariants` measures, :func:`violations` compares with :data:`LIMITS`:

* ``stitch_gap_max_mm`` — largest 3D distance between the two vertices of a stitch (<= 0.5 mm);
* ``seam_mismatch_max_pct`` — largest relative difference of the 2D lengths of the two sides of a seam
  (<= 2 %). A seam is a maximal run of stitches whose vertices are consecutive boundary vertices on both
  panels; seams shorter than ``3`` segments are compared against an absolute 1.5 mm floor;
* ``area_ratio_median`` / ``_p5`` / ``_p95`` — per-triangle 2D/3D area ratio (median within 1 +- 0.05,
  5th and 95th percentiles within 1 +- 0.25);
* ``min_signed_distance_mm`` — smallest signed distance of any vertex to the avatar (>= 2 mm);
* ``warp_ok`` — every panel's warp is (0, 1).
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
}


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
        # adjacency between stitches
        nbr = {k: [] for k in ks}
        for i, k1 in enumerate(ks):
            a1, b1 = st[k1, 0, 1], st[k1, 1, 1]
            for k2 in ks[i + 1:]:
                a2, b2 = st[k2, 0, 1], st[k2, 1, 1]
                if adj(pa, a1, a2) and adj(pb, b1, b2):
                    nbr[k1].append(k2)
                    nbr[k2].append(k1)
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
                runs.append(_order_run(st, comp, pa, adj))
    return runs


def _order_run(st, comp, pa, adj) -> np.ndarray:
    comp = list(comp)
    if len(comp) <= 2:
        return np.asarray(comp)
    deg = {k: sum(1 for q in comp if q != k and adj(pa, st[k, 0, 1], st[q, 0, 1])) for k in comp}
    ends = [k for k in comp if deg[k] <= 1]
    start = ends[0] if ends else comp[0]
    order, seen = [start], {start}
    while len(order) < len(comp):
        cur = order[-1]
        nx = [q for q in comp if q not in seen and adj(pa, st[cur, 0, 1], st[q, 0, 1])]
        if not nx:
            break
        order.append(nx[0])
        seen.add(nx[0])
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
    ratios = []
    for p in g.panels:
        a2 = triangle_areas_2d(p.uv, p.faces)
        a3 = triangle_areas_3d(p.xyz, p.faces)
        ratios.append(a2 / np.maximum(a3, 1e-15))
    r = np.concatenate(ratios)
    fig["area_ratio_median"] = float(np.median(r))
    fig["area_ratio_median_dev"] = abs(fig["area_ratio_median"] - 1.0)
    fig["area_ratio_p5"] = float(np.percentile(r, 5))
    fig["area_ratio_p95"] = float(np.percentile(r, 95))
    allx = np.concatenate([p.xyz for p in g.panels])
    fig["min_signed_distance_mm"] = float(body.signed_distance(allx).min() * 1000)
    fig["warp_ok"] = float(all(np.allclose(p.warp, [0.0, 1.0]) for p in g.panels))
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
