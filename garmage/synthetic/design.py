"""Design dimensions, the sampler of GarmageSet-like designs, and captions built from a design.

A design is a JSON-serialisable dict of attributes. :data:`OPTIONS` lists each attribute's values per
category (after the paper's design dimensions: silhouette, length/hemline, waistline, neckline, collar,
opening, sleeve type and length, darts/pleats/gathers, plus the structural choices that set the panel
count: gores, centre back seam, princess seams, cuffs, bands). :func:`sample_design` draws one from a numpy
Generator; :func:`caption` writes it as a comma-separated caption, category first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Category shares after GarmageSet's, used when no category is forced. "other" is drafted as vests
#: (sleeveless, open or closed fronts, optional hood and pockets).
CATEGORY_WEIGHTS = {"dresses": 0.37, "tops": 0.21, "outerwear": 0.15, "skirts": 0.12, "pants": 0.10, "other": 0.05}

NECKLINES = ("round", "crew", "v", "scoop", "square", "boat", "high")
SLEEVE_LENGTHS = ("sleeveless", "cap", "short", "elbow", "three-quarter", "long")

OPTIONS: dict[str, dict[str, tuple]] = {
    "tops": {
        "silhouette": ("fitted", "regular", "loose", "oversized"),
        "length": ("cropped", "waist", "hip", "tunic"),
        "neckline": NECKLINES,
        "collar": ("none", "rib", "stand", "hood"),
        "opening": ("none", "buttoned", "zip"),
        "sleeve_length": SLEEVE_LENGTHS,
        "sleeve_type": ("set-in", "puff", "bell", "fitted", "bishop"),
    },
    "dresses": {
        "silhouette": ("sheath", "a-line", "fit-and-flare", "circle", "shift"),
        "length": ("mini", "above-knee", "knee", "midi", "maxi"),
        "waistline": ("natural", "empire", "dropped", "none"),
        "neckline": NECKLINES + ("strapless",),
        "collar": ("none", "rib", "stand"),
        "opening": ("none", "buttoned", "zip"),
        "sleeve_length": SLEEVE_LENGTHS,
        "sleeve_type": ("set-in", "puff", "bell", "fitted"),
        "skirt_detail": ("plain", "gathers", "pleats", "flare folds", "ruffle hem"),
    },
    "skirts": {
        "silhouette": ("pencil", "straight", "a-line", "flared", "circle"),
        "length": ("mini", "above-knee", "knee", "midi", "maxi"),
        "waistline": ("high", "natural", "low"),
        "skirt_detail": ("plain", "gathers", "pleats", "flare folds", "ruffle hem", "hem band"),
    },
    "pants": {
        "silhouette": ("skinny", "straight", "wide", "flared"),
        "length": ("shorts", "bermuda", "capri", "ankle", "full"),
        "waistline": ("high", "natural", "low"),
    },
    "outerwear": {
        "silhouette": ("fitted", "regular", "boxy", "oversized"),
        "length": ("waist", "hip", "thigh", "knee"),
        "neckline": ("round", "v", "high"),
        "collar": ("none", "stand", "rib", "lapel", "hood"),
        "opening": ("open", "zip", "buttoned"),
        "sleeve_length": ("three-quarter", "long", "long", "elbow"),
        "sleeve_type": ("set-in", "fitted"),
    },
    "other": {  # vests
        "silhouette": ("fitted", "regular", "boxy"),
        "length": ("waist", "hip", "thigh"),
        "neckline": ("round", "v", "high"),
        "collar": ("none", "stand", "hood"),
        "opening": ("buttoned", "zip", "open"),
    },
}

SINGULAR = {"tops": "top", "dresses": "dress", "skirts": "skirt", "pants": "pants", "outerwear": "jacket",
            "other": "vest"}

#: Chance of a patch pocket pair and of side panels per category.
_POCKETS = {"tops": 0.3, "dresses": 0.4, "skirts": 0.5, "pants": 0.6, "outerwear": 0.7, "other": 0.6}
_SIDE_PANELS = {"tops": 0.55, "dresses": 0.55, "outerwear": 0.6, "other": 0.6}
#: Gore counts drawn (uniformly from the tuple) for skirts and dresses: GarmageSet's panel counts spread
#: wide (13.6 +- 7.9), many-gored skirts make the upper tail.
_GORES = {"skirts": (2, 2, 4, 4, 6, 8, 10, 12, 14, 16), "dresses": (2, 4, 6, 6, 8, 10, 12, 12, 14, 16)}
#: Share of those pockets that are in-seam pockets (two bags per side hanging inside a side seam).
_INSEAM = {"skirts": 0.5, "pants": 0.6, "dresses": 0.5}


def _with_complexity(base: float, cx: float) -> float:
    """Chance of a structural extra whose base chance is ``base`` in a design of complexity ``cx``.

    ``cx`` is drawn once per design (U-shaped on [0, 1]: plain and elaborate designs are both common) and
    scales every extra's chance by ``2.5 cx`` (capped at 1), so the extras come together: a plain design has
    none, an elaborate one most. That spreads the panel counts towards GarmageSet's 13.6 +- 7.9 (independent
    coin flips gave 12.4-13.2 +- 5.2-6.1 on unseen seeds). Over designs a base chance of 0.3 / 0.45 / 0.6 /
    0.85 becomes 0.38 / 0.55 / 0.62 / 0.68. Shaping features (darts, front princess seams) and the gore
    count's floor keep their independent draws: plain pieces distort in the flattening (p95 |area ratio - 1|
    rises)."""
    return min(1.0, 2.5 * base * float(cx))


def sample_category(rng: np.random.Generator) -> str:
    cats = list(CATEGORY_WEIGHTS)
    p = np.array([CATEGORY_WEIGHTS[c] for c in cats])
    return str(cats[int(rng.choice(len(cats), p=p / p.sum()))])


def _pick(rng: np.random.Generator, seq) -> Any:
    return seq[int(rng.integers(len(seq)))]


def sample_design(category: str, rng: np.random.Generator) -> dict[str, Any]:
    """A random design of ``category`` (all choices from ``rng``, in a fixed order)."""
    o = OPTIONS[category]
    a: dict[str, Any] = {"category": category}
    for key, values in o.items():
        a[key] = _pick(rng, values)
    u = rng.random(8)  # structural coin flips, always drawn so the stream does not depend on choices
    if category == "other":
        a["sleeve_length"], a["sleeve_type"] = "sleeveless", "none"
    w = rng.random(2)
    cx, jitter = rng.random(2)  # the design's complexity (see _with_complexity) and the gore pick's jitter
    cx = 0.5 + 0.5 * np.sign(cx - 0.5) * np.sqrt(abs(2.0 * cx - 1.0))  # more plain and more elaborate designs
    p = lambda base: _with_complexity(base, cx)  # noqa: E731
    a["pockets"] = "none"
    pockets = p(_POCKETS[category])
    if w[0] < pockets:  # in-seam pockets (bags in a side seam) where the garment has side seams
        a["pockets"] = "in-seam" if w[0] < _INSEAM.get(category, 0.0) * pockets else "patch"
    if category in _SIDE_PANELS:
        a["side_panels"] = bool(w[1] < p(_SIDE_PANELS[category]))
    if category in ("tops", "dresses", "outerwear", "other"):
        a["center_back_seam"] = bool(u[0] < p(0.75 if category == "outerwear" else 0.6))
        a["darts"] = bool(u[1] < 0.7)  # shaping (darts, front princess seams) keeps its base chance:
        a["princess_seams"] = bool(u[2] < (0.6 if category == "dresses" else 0.5))  # plain pieces distort
        a["cuffs"] = bool(u[3] < p(0.7))
        a["two_piece_sleeves"] = bool(u[4] < p(0.8 if category == "outerwear" else 0.6))
        a["hem_band"] = bool(u[5] < p(0.45 if category != "dresses" else 0.0))
        a["princess_back"] = bool(u[7] < p(0.45))
    if category in ("dresses", "skirts"):
        g = _GORES[category]  # elaborate designs take more gores (never fewer than the uniform pick)
        by_cx = g[int(np.clip((cx + 0.4 * (jitter - 0.5)) * len(g), 0, len(g) - 1))]
        a["gores"] = int(max(_pick(rng, g), by_cx))
        a["waistband"] = bool(u[6] < p(0.6)) if category == "skirts" else False
    if category == "pants":
        a["waistband"] = bool(u[6] < p(0.85))
        a["cuffs"] = bool(u[3] < p(0.45))
    return normalise(a)


def normalise(a: dict[str, Any]) -> dict[str, Any]:
    """Resolve combinations that do not go together (deterministic, so forced designs stay valid)."""
    c = a["category"]
    if a.get("sleeve_length") in ("sleeveless",):
        a["cuffs"] = False
        a["two_piece_sleeves"] = False
        a["sleeve_type"] = "none"
    if a.get("sleeve_length") in ("cap", "short", "elbow") and a.get("sleeve_type") == "bishop":
        a["sleeve_type"] = "set-in"
    if a.get("sleeve_length") not in ("long", "three-quarter"):
        if "cuffs" in a:
            a["cuffs"] = False
    if a.get("neckline") == "strapless":
        a["sleeve_length"] = "sleeveless"
        a["sleeve_type"] = "none"
        a["cuffs"] = False
        a["two_piece_sleeves"] = False
        a["collar"] = "none"
        a["princess_seams"] = False
        a["princess_back"] = False
        a["opening"] = "zip" if a.get("opening") == "buttoned" else a.get("opening", "none")
    if a.get("collar") in ("rib", "stand") and a.get("opening") in ("open",):
        a["collar"] = "none"
    if a.get("collar") in ("rib", "stand") and a.get("neckline") in ("boat", "square"):
        a["collar"] = "none"  # a band cannot rise from a neckline that wide (its rulings would cross)
    if a.get("collar") == "hood" and a.get("neckline") == "strapless":
        a["collar"] = "none"
    if a.get("collar") == "lapel":
        a["opening"] = "open"
    if a.get("collar") in ("rib", "stand", "none") and a.get("opening") == "buttoned" and c != "outerwear":
        pass
    if a.get("princess_seams"):
        a["darts"] = False
    if c == "dresses":
        if a.get("waistline") == "none":
            a["darts"] = False
            if a.get("skirt_detail") in ("gathers", "pleats"):
                a["skirt_detail"] = "plain"
        if a.get("silhouette") == "shift":
            a["waistline"] = "none"
            a["darts"] = False
            a["skirt_detail"] = "plain" if a.get("skirt_detail") != "ruffle hem" else "ruffle hem"
        if a.get("silhouette") in ("sheath",) and a.get("skirt_detail") in ("gathers", "flare folds"):
            a["skirt_detail"] = "plain"
        if a.get("opening") == "open":
            a["opening"] = "none"
    if c == "skirts":
        if a.get("silhouette") == "pencil" and a.get("skirt_detail") in ("gathers", "flare folds", "ruffle hem"):
            a["skirt_detail"] = "plain"
    return a


# ------------------------------------------------------------------------------------------- captions

_LEN = {"mini": "mini length", "above-knee": "above knee length", "knee": "knee length", "midi": "midi length",
        "maxi": "maxi length", "cropped": "cropped", "waist": "waist length", "hip": "hip length",
        "tunic": "tunic length", "thigh": "thigh length", "shorts": "shorts", "bermuda": "bermuda length",
        "capri": "capri length", "ankle": "ankle length", "full": "full length"}


def caption(a: dict[str, Any]) -> str:
    """``dress, a-line, knee length, fitted waist, short puff sleeves, round neck``-style caption."""
    c = a["category"]
    parts = [SINGULAR.get(c, c)]
    if a.get("silhouette"):
        parts.append(a["silhouette"])
    if a.get("length"):
        parts.append(_LEN.get(a["length"], a["length"]))
    wl = a.get("waistline")
    if c == "dresses":
        if wl == "natural":
            parts.append("fitted waist")
        elif wl == "empire":
            parts.append("empire waist")
        elif wl == "dropped":
            parts.append("dropped waist")
    elif wl in ("high", "low"):
        parts.append(f"{wl} waist")
    sl = a.get("sleeve_length")
    if sl:
        if sl == "sleeveless":
            parts.append("sleeveless")
        else:
            st = a.get("sleeve_type", "set-in")
            kind = {"set-in": "", "fitted": "fitted ", "puff": "puff ", "bell": "bell ", "bishop": "bishop "}.get(st, "")
            parts.append(f"{sl} {kind}sleeves".replace("  ", " "))
    nk = a.get("neckline")
    if nk:
        parts.append("strapless" if nk == "strapless" else f"{nk} neck" if nk != "v" else "v-neck")
    col = a.get("collar")
    if col and col != "none":
        parts.append({"rib": "rib collar", "stand": "stand collar", "lapel": "lapels", "hood": "hood"}[col])
    op = a.get("opening")
    if op and op != "none":
        parts.append({"buttoned": "button front", "zip": "zip front", "open": "open front"}[op])
    if a.get("cuffs"):
        parts.append("cuffs")
    det = a.get("skirt_detail")
    if det and det != "plain":
        parts.append(det)
    if a.get("princess_seams"):
        parts.append("princess seams")
    elif a.get("darts"):
        parts.append("darts")
    if a.get("princess_back"):
        parts.append("back princess seams")
    if c in ("skirts", "dresses") and a.get("gores", 2) > 2:
        parts.append(f"{a['gores']} gores")
    if a.get("waistband") and c in ("skirts", "pants"):
        parts.append("waistband")
    if a.get("hem_band"):
        parts.append("hem band")
    if a.get("side_panels"):
        parts.append("side panels")
    if a.get("pockets") in ("patch", "in-seam"):
        parts.append(f"{a['pockets']} pockets")
    return ", ".join(parts)
