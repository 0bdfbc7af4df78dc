"""Pieces that lie on top of or under others: lapels on an open front, patch pockets, hoods, and in-seam
pocket bags hanging inside a garment from the opening of a side seam."""

from __future__ import annotations

import numpy as np

from garmage.synthetic.drafting import Draft, F, R
from garmage.synthetic.panels import PanelSpec, Seam, line
from garmage.synthetic.surfaces import Offset, smoothstep


def lapels(d: Draft, tube, bod, res: dict, rng) -> None:
    """Lapels on an open front: a triangle along the upper front edge, folded back onto the front.

    The lapel is its own panel (label ``collar``) sewn to the front along the front edge above the break
    point; it lies on the front on the tube pushed out by up to 4 mm (0 on the sewn edge).
    """
    fe = res.get("front_edge_L")
    if fe is None:
        return
    P = fe.params[tube.name]
    n = fe.n
    k = max(1, int(n * float(0.45 + 0.2 * rng.random())))
    if n - k < 3:
        return
    upper = Seam("lapel_edge_L", fe.xyz[k:].copy(), {tube.name: P[k:].copy()})
    lower = Seam("fedge_low_L", fe.xyz[: k + 1].copy(), {tube.name: P[: k + 1].copy()})
    e0 = float(P[0, 0])
    h_break, h_top = float(P[k, 1]), float(P[-1, 1])
    width = float(0.30 + 0.15 * rng.random())  # radians at the top
    bump = lambda a, b: 0.004 * smoothstep(np.abs(a - e0) / 0.05)
    surf = Offset("lapel_surface", tube, bump)
    for s in (upper,):
        s.params[surf.name] = s.params[tube.name]
    tip_a = e0 + width
    outer = Seam("lapel_out_L", None, {})
    from garmage.synthetic.panels import sample_curve

    outer = sample_curve("lapel_out_L", surf, line(e0, h_break, tip_a, h_top), d.pd)
    outer.xyz[0] = upper.xyz[0]
    top = sample_curve("lapel_top_L", surf, line(tip_a, h_top, e0, h_top), d.pd)
    top.xyz[-1] = upper.xyz[-1]
    spec = PanelSpec("lapel_L", "collar", surf, [F(outer), F(top), R(upper)])
    m = d.add(spec)
    # the front panel used the whole front edge: re-key its usage into the lower and upper parts
    for mm in d.meshes:
        for j, (key, verts) in enumerate(mm.usages):
            if key in ("fedge_L", "fedge_R"):
                side = key[-1]
                lo_v, up_v = verts[: k + 1], verts[k:]
                mm.usages[j] = (f"fedge_low_{side}", lo_v)
                mm.usages.append((f"lapel_edge_{side}", up_v))
    from garmage.synthetic.drafting import _rkey

    d.add_mirror(m, "lapel_R", {key: _rkey(key) for key, _ in m.usages})
    del lower


def pocket_seam(d: Draft, t, key: str, a0: float, a1: float, h_top: float, h_bot: float) -> Seam:
    """The sewn edge of a patch pocket on surface ``t`` (left side down, bottom, right side up), as an
    interior seam for the host panel; :func:`patch_pocket` then adds the pocket sewn along it."""
    from garmage.synthetic.panels import polyline, sample_curve

    return sample_curve(key, t, polyline([(a0, h_top), (a0, h_bot), (a1, h_bot), (a1, h_top)]), d.pd,
                        min_segments=6)


def patch_pocket(d: Draft, t, sewn: Seam, pid: str, lift: float = 0.004, label: str = "pocket"):
    """A patch pocket on ``t`` lifted off its host by up to ``lift`` metres (0 on the sewn edge, open at the
    top): its outline is the sewn seam and a free top edge. Returns the pocket's mesh."""
    from garmage.synthetic.panels import sample_curve

    P = sewn.params[t.name]
    a0, a1 = float(P[0, 0]), float(P[-1, 0])
    h_top, h_bot = float(P[0, 1]), float(P[:, 1].min())
    wa = 0.25 * abs(a1 - a0)
    wb = 0.25 * abs(h_top - h_bot)

    def bump(a, b):
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        lo, hi = min(a0, a1), max(a0, a1)
        return lift * smoothstep((a - lo) / wa) * smoothstep((hi - a) / wa) * smoothstep((b - h_bot) / wb)

    surf = Offset(f"pocket_{pid}", t, bump)
    sewn.params[surf.name] = P.copy()
    top = sample_curve(f"{sewn.key}_top", surf, line(a1, h_top, a0, h_top), d.pd)
    top.xyz[0], top.xyz[-1] = sewn.xyz[-1], sewn.xyz[0]
    return d.add(PanelSpec(pid, label, surf, [F(sewn), F(top)]))


def hood(d: Draft, tube, bod, rng, lift: float = 0.008) -> int:
    """A hood, worn down: two panels (label ``hat``) sewn to the back neckline and to each other at centre
    back, lying over the upper back (lifted up to ``lift`` off the bodice, 0 on the neck seam). The side
    edge runs close under the neckline first so the hood stays clear of the sleeve caps. Returns 2."""
    from garmage.synthetic.drafting import HALF, PI, _rkey
    from garmage.synthetic.panels import polyline, sample_curve

    S = bod.seams
    nb = S["neck_b1"]  # side neck point (theta = pi/2) -> centre back (pi)
    P = nb.params[tube.name]
    h_ns, h_cb = float(P[0, 1]), float(P[-1, 1])
    order = np.argsort(P[:, 0])
    neck_h = lambda a: np.interp(a, P[order, 0], P[order, 1])
    depth = float(0.24 + 0.08 * rng.random())
    th_s = HALF + float(0.8 + 0.15 * rng.random())

    def bump(a, b):
        return lift * smoothstep((neck_h(np.asarray(a, float)) - np.asarray(b, float)) / 0.04)

    surf = Offset("hood_surface", tube, bump)
    nb.params[surf.name] = P.copy()
    cb = sample_curve("hood_cb", surf, line(PI, h_cb, PI, h_cb - depth), d.pd)
    cb.xyz[:, 0] = 0.0
    cb.xyz[0] = nb.xyz[-1]
    low = sample_curve("hood_low_L", surf, line(PI, h_cb - depth, th_s, h_cb - 0.8 * depth), d.pd)
    low.xyz[0] = cb.xyz[-1]
    side = sample_curve("hood_side_L", surf, polyline([(th_s, h_cb - 0.8 * depth),
                                                        (HALF + 0.45, h_ns - 0.07), (HALF, h_ns)]), d.pd)
    side.xyz[0], side.xyz[-1] = low.xyz[-1], nb.xyz[0]
    m = d.add(PanelSpec("hood_L", "hat", surf, [F(nb), F(cb), F(low), F(side)]))
    keymap = {k: ("hood_cb" if k == "hood_cb" else "neck_b2" if k == "neck_b1" else _rkey(k)) for k, _ in m.usages}
    d.add_mirror(m, "hood_R", keymap)
    return 2


def split_seam(d: Draft, t, seam: Seam, h_top: float, h_bot: float, key: str) -> tuple[Seam, Seam, Seam, Seam]:
    """Split a vertical seam of ``t`` (constant ``a``, running up or down) at the heights ``h_top > h_bot``
    for an in-seam pocket: ``(first, opening_a, opening_b, last)`` in the seam's direction, each resampled
    at the particle distance. The two openings are the same points under two keys: each side of
    the host seam is sewn to its own pocket bag there instead of to the other side."""
    from garmage.synthetic.panels import sample_curve

    P = seam.params[t.name]
    a = float(P[0, 0])
    b0, b1 = float(P[0, 1]), float(P[-1, 1])
    sgn = 1.0 if b0 > b1 else -1.0  # +1: the seam runs downwards
    hi, lo = (h_top, h_bot) if sgn > 0 else (h_bot, h_top)
    up = sample_curve(f"{key}_up", t, line(a, b0, a, hi), d.pd)
    op = sample_curve(f"{key}_open_a", t, line(a, hi, a, lo), d.pd, min_segments=4)
    dn = sample_curve(f"{key}_dn", t, line(a, lo, a, b1), d.pd)
    up.xyz[0], dn.xyz[-1] = seam.xyz[0], seam.xyz[-1]
    ob = Seam(f"{key}_open_b", op.xyz, {k: v.copy() for k, v in op.params.items()})
    return up, op, ob, dn


def inseam_pocket(d: Draft, t, op_a: Seam, op_b: Seam, toward: float, width: float, pid: str,
                  depth: tuple[float, float] = (0.006, 0.003)) -> list:
    """An in-seam pocket: two bags (label ``pocket``) hanging inside the garment from the opening of a
    vertical seam of ``t``, towards ``a`` decreasing (``toward = -1``) or increasing (+1) by ``width``
    (parameter units). Bag A is sewn to ``op_a`` (one side of the host seam), bag B to ``op_b`` (the other
    side), and the bags to each other round their free edge. Each lies on ``t`` pushed inwards (towards
    the body) by up to ``depth`` metres (A deeper than B; 0 on the outline, so the shared edge coincides).
    Returns the two meshes."""
    from garmage.synthetic.panels import polyline, sample_curve

    P = op_a.params[t.name]
    a0 = float(P[0, 0])
    h0, h1 = float(P[0, 1]), float(P[-1, 1])
    hi, lo = max(h0, h1), min(h0, h1)
    a1 = a0 + toward * width
    la, ha = min(a0, a1), max(a0, a1)
    wa, wb = 0.3 * abs(a1 - a0), 0.3 * (hi - lo)

    def bump_fn(lift):
        def bump(a, b):
            a = np.asarray(a, float)
            b = np.asarray(b, float)
            return -lift * smoothstep((a - la) / wa) * smoothstep((ha - a) / wa) * smoothstep((b - lo) / wb) \
                * smoothstep((hi - b) / wb)
        return bump

    sa = Offset(f"bag_{pid}_a", t, bump_fn(depth[0]))
    sb = Offset(f"bag_{pid}_b", t, bump_fn(depth[1]))
    # the free edge: from the opening's end round the bag back to its start (a rounded U)
    r = 0.35
    pts = [(a0, h1), (a0 + (a1 - a0) * (1 - r), h1), (a1, h1 + (h0 - h1) * r * 0.5),
           (a1, h0 - (h0 - h1) * r * 0.5), (a0 + (a1 - a0) * (1 - r), h0), (a0, h0)]
    free = sample_curve(f"{pid}_bag", sa, polyline(pts), d.pd, min_segments=6)
    free.xyz[0], free.xyz[-1] = op_a.xyz[-1], op_a.xyz[0]
    free.params[sb.name] = free.params[sa.name].copy()
    op_a.params[sa.name] = op_a.params[t.name].copy()
    op_b.params[sb.name] = op_b.params[t.name].copy()
    ma = d.add(PanelSpec(f"{pid}_a", "pocket", sa, [F(op_a), F(free)]))
    mb = d.add(PanelSpec(f"{pid}_b", "pocket", sb, [F(op_b), F(free)]))
    return [ma, mb]
