"""Per-category drafting: a design dict -> panel meshes (see :mod:`garmage.synthetic.drafting`).

All lengths and eases are read from the measured avatar (landmark heights) and the design; the only
randomness is the design itself (and its small continuous jitter, drawn from the same Generator).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from garmage.synthetic.body import Body
from garmage.synthetic.drafting import (HALF, PI, TWO_PI, Bodice, BodiceSpec, Draft, Edge, F, PantsSpec, R,
                                     SkirtSpec, SleeveSpec, TorsoProfile, band, mirror_seam, pants,
                                     skirt, sleeve, torso_tube)

_FIT = {  # ease_upper, ease_bust, ease_waist, ease_hip, hang slope below the bust
    "fitted": (0.008, 0.012, 0.010, 0.014, 1.6),
    "regular": (0.012, 0.020, 0.024, 0.024, 0.35),
    "loose": (0.018, 0.032, 0.040, 0.040, 0.12),
    "oversized": (0.030, 0.052, 0.060, 0.060, 0.0),
    "boxy": (0.026, 0.045, 0.050, 0.050, 0.0),
}
_DRESS_LEN = {"mini": 0.64, "above-knee": 0.54, "knee": 0.46, "midi": 0.31, "maxi": 0.12}
_TOP_LEN = {"cropped": 0.06, "waist": -0.01}
_SLEEVE_T = {"cap": 0.075, "short": 0.16, "elbow": 0.27, "three-quarter": 0.36, "long": 10.0}
_SKIRT_SLOPE = {"pencil": -0.09, "straight": 0.0, "a-line": 0.17, "flared": 0.3, "circle": 0.45,
                "sheath": -0.08, "fit-and-flare": 0.3, "shift": 0.05}


def _j(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(lo + (hi - lo) * rng.random())


def _heights(b: Body, a: dict[str, Any]) -> float:
    c, L = a["category"], a.get("length")
    if c == "tops":
        if L in _TOP_LEN:
            return b.y_waist + _TOP_LEN[L]
        return b.y_hip + 0.05 if L == "hip" else b.y_crotch - 0.04
    if c in ("outerwear", "other"):
        return {"waist": b.y_waist - 0.02, "hip": b.y_hip + 0.03, "thigh": b.y_crotch - 0.11,
                "knee": b.y_knee + 0.05}[L]
    return _DRESS_LEN[L]


def _waist(b: Body, a: dict[str, Any]) -> float:
    w = a.get("waistline", "natural")
    if a["category"] == "dresses":
        return {"natural": b.y_waist - 0.005, "empire": b.y_bust - 0.075, "dropped": b.y_hip + 0.06}.get(w, b.y_waist)
    return {"high": b.y_waist + 0.035, "natural": b.y_waist - 0.01, "low": b.y_waist - 0.065}[w]


def _multiple(n: int, target: int) -> int:
    """The multiple of the gore count ``n`` closest to ``target`` (folds sit symmetric in every gore)."""
    return max(n, int(round(target / n)) * n)


def _skirt_folds(a: dict[str, Any], slope: float, rng, gores: int, phase: float) -> dict[str, float]:
    """Fold (flute) parameters: a multiple of the gore count, troughs on the gore seams, so every gore is
    symmetric and the two sides of each seam flatten to the same length."""
    det = a.get("skirt_detail", "plain")
    if det == "gathers":
        return dict(fold_count=_multiple(gores, int(rng.integers(20, 30))), fold_depth=_j(rng, 0.010, 0.016),
                    fold_ramp=0.12, fold_phase=phase)
    if det == "pleats":
        return dict(fold_count=_multiple(gores, int(rng.integers(10, 18))), fold_depth=_j(rng, 0.010, 0.016),
                    fold_ramp=0.08, fold_sharp=3.0, fold_phase=phase)
    if slope >= 0.25 or det == "flare folds":
        depth = min(0.07, 0.035 + 0.08 * max(slope, 0.2))
        return dict(fold_count=_multiple(gores, int(rng.integers(7, 13))), fold_depth=_j(rng, 0.7, 1.0) * depth,
                    fold_ramp=0.35, fold_phase=phase)
    return {}


def _neck_params(a: dict[str, Any], rng) -> dict[str, float]:
    nk = a.get("neckline", "round")
    depth = {"round": 0.075, "crew": 0.05, "v": 0.16, "scoop": 0.13, "square": 0.11, "boat": 0.03,
             "high": 0.025, "strapless": 0.0}[nk]
    width = {"boat": 0.055, "scoop": 0.03, "square": 0.025, "v": 0.012, "high": -0.006}.get(nk, 0.0)
    if a.get("collar") == "stand":
        depth = min(depth, 0.05)
    return dict(neck_depth=depth * _j(rng, 0.9, 1.1), neck_width=width, back_depth=_j(rng, 0.015, 0.03))


def _sleeve_spec(b: Body, a: dict[str, Any], rng, outer: bool = False) -> SleeveSpec:
    L = _SLEEVE_T[a["sleeve_length"]]
    st = a.get("sleeve_type", "set-in")
    ease = _j(rng, 0.018, 0.028) + (0.012 if outer else 0.0)
    sp = SleeveSpec(length=min(L, b.arm_len - 0.012), ease=ease, two_piece=bool(a.get("two_piece_sleeves")))
    if st == "fitted":
        sp.ease, sp.taper = 0.011 + (0.01 if outer else 0.0), 0.02
    elif st == "puff":
        sp.puff, sp.folds, sp.fold_depth = _j(rng, 0.004, 0.008), int(rng.integers(9, 14)), 0.006
    elif st == "bell":
        sp.flare = _j(rng, 0.12, 0.22)
        sp.folds, sp.fold_depth = int(rng.integers(6, 9)), 0.012
    elif st == "bishop":
        sp.flare = _j(rng, 0.08, 0.14)
    if a.get("cuffs"):
        sp.cuff = _j(rng, 0.04, 0.065)
    return sp


def _neck_chain(res: dict, bod: Bodice, t) -> tuple[list[Edge], bool] | None:
    """The neckline as a chain of increasing theta, and whether it is a closed loop."""
    if res.get("neck_chain"):
        return res["neck_chain"], True
    S = bod.seams
    if "neck_fL" not in S:
        return None
    nL = S["neck_fL"]
    nR = mirror_seam(nL, "neck_fR", {t.name: np.c_[-nL.params[t.name][:, 0] + TWO_PI, nL.params[t.name][:, 1]]})
    return [R(nL), F(S["neck_b1"]), R(S["neck_b2"]), F(nR)], False


def _upper(d: Draft, b: Body, a: dict[str, Any], rng, tube, hem: float, outer: bool,
           hem_splits=()) -> tuple[Bodice, dict]:
    """Bodice + sleeves + collar (shared by tops, dresses and outerwear)."""
    opening = a.get("opening", "none")
    nk = a.get("neckline", "round")
    spec = BodiceSpec(hem=hem, neckline=nk, **(_neck_params(a, rng) if nk != "strapless" else {}),
                      armhole_drop=_j(rng, 0.045, 0.065) if outer else _j(rng, 0.025, 0.045),
                      sleeveless=a.get("sleeve_length") == "sleeveless", opening=opening,
                      open_gap=_j(rng, 0.05, 0.12), center_back=bool(a.get("center_back_seam")),
                      princess=bool(a.get("princess_seams")), darts=bool(a.get("darts")),
                      shoulder=_j(rng, -0.01, 0.006) + (0.012 if outer else 0.0), hem_splits=tuple(hem_splits),
                      side_panels=bool(a.get("side_panels")), pockets=a.get("pockets") == "patch",
                      princess_back=bool(a.get("princess_back")))
    if a.get("sleeve_length") == "sleeveless" and nk != "strapless":
        spec.shoulder -= _j(rng, 0.01, 0.04)
        spec.armhole_drop = _j(rng, 0.02, 0.035)
    bod = Bodice(d, tube, spec)
    res = bod.build()
    a["side_panels"] = bool(res.get("side_panels"))  # what was built (captions say only that)
    if a.get("sleeve_length") not in (None, "sleeveless") and nk != "strapless":
        sleeve(d, tube, bod, _sleeve_spec(b, a, rng, outer), res["armhole_L"], res.get("armhole_n_back", 1))
    col = a.get("collar", "none")
    if col != "none" and (nk == "strapless" or (col in ("rib", "stand") and _neck_chain(res, bod, tube) is None)):
        a["collar"] = "none"
    if col == "hood" and nk != "strapless":
        from garmage.synthetic.extras import hood

        hood(d, tube, bod, rng)
    if col in ("rib", "stand") and nk != "strapless":
        nc = _neck_chain(res, bod, tube)
        if nc is not None:
            chain, closed = nc
            w = _j(rng, 0.018, 0.028) if col == "rib" else _j(rng, 0.035, 0.05)
            band(d, tube, chain, w, "collar", "collar", closed)
    return bod, res


def build_tops(d: Draft, a: dict[str, Any], rng) -> None:
    b = d.body
    hem = _heights(b, a)
    eu, eb, ew, eh, slope = _FIT[a.get("silhouette", "regular")]
    prof = TorsoProfile(top=b.y_neck, bottom=hem - 0.08, ease_upper=eu, ease_bust=eb, ease_waist=ew,
                        ease_hip=eh, hang_slope=slope, hang_to=hem - 0.08,
                        straight_below=hem if a.get("hem_band") else None)
    tube = torso_tube(b, prof)
    darts = a.get("darts") and hem > b.y_waist - 0.02
    a["darts"] = bool(darts)
    bod, res = _upper(d, b, a, rng, tube, hem, outer=False)
    a["pockets"] = "patch" if bod.pockets else "none"
    if a.get("hem_band"):
        hb = _j(rng, 0.04, 0.07)
        if hem - hb < b.y_crotch + 0.02:
            a["hem_band"] = False  # a band hanging below the crotch would have to bridge the legs
        else:
            band(d, tube, res["hem_chain"], -hb, "hem_band", "hem", a.get("opening") != "open")


def build_outerwear(d: Draft, a: dict[str, Any], rng) -> None:
    b = d.body
    hem = _heights(b, a)
    eu, eb, ew, eh, slope = _FIT[a.get("silhouette", "regular")]
    bump = 0.012
    prof = TorsoProfile(top=b.y_neck, bottom=hem - 0.08, ease_upper=eu + bump, ease_bust=eb + bump,
                        ease_waist=ew + bump, ease_hip=eh + bump, hang_slope=slope, hang_to=hem - 0.08,
                        straight_below=hem if a.get("hem_band") else None)
    if hem < b.y_hip:  # long coats flare a little below the hip
        prof.skirt_from, prof.skirt_fit_to, prof.skirt_slope = b.y_hip, b.y_hip, _j(rng, 0.03, 0.12)
    tube = torso_tube(b, prof)
    a["darts"] = False
    bod, res = _upper(d, b, a, rng, tube, hem, outer=True)
    a["pockets"] = "patch" if bod.pockets else "none"
    if a.get("collar") == "lapel":
        from garmage.synthetic.extras import lapels

        lapels(d, tube, bod, res, rng)
    if a.get("hem_band"):
        band(d, tube, res["hem_chain"], -_j(rng, 0.04, 0.06), "hem_band", "hem", a.get("opening") != "open")


def build_dresses(d: Draft, a: dict[str, Any], rng) -> None:
    b = d.body
    hem = _heights(b, a)
    sil = a.get("silhouette", "a-line")
    slope = _SKIRT_SLOPE.get(sil, 0.2) * _j(rng, 0.85, 1.15)
    wl = a.get("waistline", "natural")
    waist = _waist(b, a) if wl != "none" else None
    det = a.get("skirt_detail", "plain")
    ruffle = _j(rng, 0.08, 0.14) if det == "ruffle hem" else 0.0
    bottom = hem - ruffle - 0.03
    if sil == "shift":
        eu, eb, ew, eh, hs = _FIT["regular"]
    else:
        eu, eb, ew, eh, hs = _FIT["fitted"]
    prof = TorsoProfile(top=b.y_neck, bottom=bottom, ease_upper=eu, ease_bust=eb, ease_waist=ew, ease_hip=eh,
                        hang_slope=hs, hang_to=waist if waist else hem)
    start = waist if waist is not None else (b.y_waist if sil != "shift" else b.y_bust)
    prof.skirt_from = start
    prof.skirt_fit_to = b.y_hip if (slope < 0.3 and start > b.y_hip) else start
    prof.skirt_slope = slope
    gores = int(a.get("gores", 2))
    gores = max(2, gores - gores % 2)
    folds = _skirt_folds(a, slope, rng, gores, -HALF)
    for k, v in folds.items():
        setattr(prof, k, v)
    prof.fold_from = start if det in ("gathers", "pleats") else min(start, b.y_hip)
    if ruffle:
        prof.fold2 = (hem, _multiple(gores, int(rng.integers(16, 26))), _j(rng, 0.015, 0.025), -HALF)
    tube = torso_tube(b, prof)
    if waist is None:
        # one-piece dress: bodice pieces run to the hem (no skirt gores); a flared one is a princess-line
        # dress (a one-piece back over the flare would not flatten within bounds)
        a["gores"] = 0
        if slope >= 0.1 or folds:
            a["center_back_seam"] = True
            if a.get("neckline") != "strapless":
                a["princess_seams"] = a["princess_back"] = True
                a["darts"] = False
        bod, res = _upper(d, b, a, rng, tube, hem, outer=False)
        a["pockets"] = "patch" if bod.pockets else "none"
        if ruffle:
            from garmage.synthetic.drafting import hanging_bands

            hanging_bands(d, tube, res["hem_chain"], ruffle, "ruffle", "ruffles", True)
        return
    gores = max(2, gores - gores % 2)
    half = gores // 2
    splits = [-HALF + PI * k / half for k in range(1, half)] + [HALF + PI * k / half for k in range(1, half)]
    bod, res = _upper(d, b, a, rng, tube, waist, outer=False, hem_splits=splits)
    sk = SkirtSpec(top=waist, hem=hem, gores=gores, ruffle=ruffle, pockets=a.get("pockets") == "patch",
                   inseam_pockets=a.get("pockets") == "in-seam")
    r = skirt(d, tube, sk, chain=res["hem_chain"])
    a["gores"] = len(r["labels"])
    a["pockets"] = _built_pockets(d) if (r.get("pockets", 0) or bod.pockets) else "none"


def build_skirts(d: Draft, a: dict[str, Any], rng) -> None:
    b = d.body
    hem = _heights(b, a)
    top = _waist(b, a)
    sil = a.get("silhouette", "a-line")
    slope = _SKIRT_SLOPE[sil] * _j(rng, 0.85, 1.15)
    det = a.get("skirt_detail", "plain")
    ruffle = _j(rng, 0.08, 0.15) if det == "ruffle hem" else 0.0
    hb = _j(rng, 0.05, 0.09) if det == "hem band" else 0.0
    bottom = hem - ruffle - hb - 0.03
    wb = _j(rng, 0.03, 0.05) if a.get("waistband") else 0.0
    prof = TorsoProfile(top=top + wb, bottom=bottom, ease_waist=0.008, ease_hip=_j(rng, 0.012, 0.02),
                        hang_slope=99.0)
    prof.skirt_from = top
    prof.skirt_fit_to = b.y_hip if slope < 0.3 else top
    prof.skirt_slope = slope
    n = int(a.get("gores", 2))
    th0 = -HALF if n == 2 else -PI / n
    for k, v in _skirt_folds(a, slope, rng, n, th0).items():
        setattr(prof, k, v)
    prof.fold_from = top if det in ("gathers", "pleats") else min(top, b.y_hip)
    if ruffle:
        prof.fold2 = (hem, _multiple(n, int(rng.integers(16, 26))), _j(rng, 0.015, 0.025), th0)
    tube = torso_tube(b, prof)
    sk = SkirtSpec(top=top, hem=hem, gores=int(a.get("gores", 2)), waistband=wb, ruffle=ruffle, hem_band=hb,
                   pockets=a.get("pockets") == "patch", inseam_pockets=a.get("pockets") == "in-seam")
    r = skirt(d, tube, sk)
    a["gores"] = len(r["labels"])
    a["pockets"] = _built_pockets(d)


def build_pants(d: Draft, a: dict[str, Any], rng) -> None:
    b = d.body
    sil = a.get("silhouette", "straight")
    hem = {"shorts": b.y_crotch - 0.13, "bermuda": b.y_knee + 0.08, "capri": 0.30, "ankle": 0.14,
           "full": 0.105}[a["length"]]
    slope, flare, ease = {"skinny": (1.5, 0.0, 0.008), "straight": (0.10, 0.0, 0.018),
                          "wide": (0.0, 0.06, 0.03), "flared": (0.25, 0.14, 0.012)}[sil]
    if hem > b.y_knee and flare:
        flare = 0.0
    s = PantsSpec(waist=_waist(b, a), hem=hem, ease_hip=_j(rng, 0.01, 0.018), ease_leg=ease * _j(rng, 0.9, 1.2),
                  slope=slope, flare=flare, waistband=_j(rng, 0.03, 0.045) if a.get("waistband") else 0.0,
                  cuff=_j(rng, 0.03, 0.05) if a.get("cuffs") else 0.0, pockets=a.get("pockets") == "patch",
                  inseam_pockets=a.get("pockets") == "in-seam")
    pants(d, s)
    a["pockets"] = _built_pockets(d)


def _built_pockets(d: Draft) -> str:
    """What the drafted panels hold: "in-seam" (pocket bags), "patch" or "none" (captions say only that)."""
    ids = [m.spec.id for m in d.meshes if m.spec.label == "pocket"]
    if any(i.startswith("pocket_in") for i in ids):
        return "in-seam"
    return "patch" if ids else "none"


def build_other(d: Draft, a: dict[str, Any], rng) -> None:
    """Vests: an outerwear bodice without sleeves (buttoned, zipped or open front)."""
    a["sleeve_length"], a["sleeve_type"], a["cuffs"], a["two_piece_sleeves"] = "sleeveless", "none", False, False
    build_outerwear(d, a, rng)


BUILDERS = {"other": build_other, "tops": build_tops, "outerwear": build_outerwear, "dresses": build_dresses, "skirts": build_skirts,
            "pants": build_pants}
