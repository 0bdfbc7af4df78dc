"""Pieces that lie on top of others: lapels on an open front (patch pockets could follow the same idea)."""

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
