"""Drafting: from a design dict to panels on cloth surfaces around the avatar.

Coordinates on the torso tube: ``theta`` 0 = centre front, +pi/2 = the avatar's left side (+x), pi = centre
back; ``h`` = height. Front pieces span theta in [-pi/2, pi/2], back pieces [pi/2, 3pi/2]. Everything on the
-x side is the exact mirror image of the +x side (seams are sampled on +x and mirrored, the right sleeve and
trouser leg are mirrored meshes), so the garment is symmetric to the last bit.

Garment regions and their panels:

* bodice — front/back (optionally split at centre front for an opening with a button stand, at centre back,
  by princess seams through the bust point, or with side panels), armholes scooped from armpit to shoulder
  point, shoulder seams, necklines (round, crew, V, scoop, square, boat, high) or a strapless top edge; bust
  darts from the waist where the bodice ends at the waist;
* skirt — gores (2 to 12) from the waist or hip line, with a waistband, flare, folds, gathers or pleats, a
  hem band or a ruffle tier;
* sleeves — one- or two-piece, on a surface around the fitted arm axis whose end is the armhole itself
  (cap, short, elbow, three-quarter, long), with cuffs;
* collars — neckband (rib), stand collar, hood (two panels), lapels lying on the fronts;
* trousers — four leg panels (front/back, left/right) meeting at the crotch point, waistband, cuffs;
* patch pockets sewn onto a host panel's interior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from garmage.synthetic import shapes
from garmage.synthetic.body import DH, Body
from garmage.synthetic.panels import (DraftError, Dart, Edge, PanelMesh, PanelSpec, Seam, build_panel,
                                      line, polyline, sample_curve)
from garmage.synthetic.surfaces import Sleeve, Tube, smoothstep

PI = math.pi
HALF = PI / 2
TWO_PI = 2 * PI

#: Ease levels (m) whose dilated body tables are cached; per-row ease is interpolated between them.
_LEVELS = (0.004, 0.007, 0.011, 0.016, 0.023, 0.032, 0.045, 0.062, 0.085)


def fitted(body: Body, which: str, ease_rows: np.ndarray) -> np.ndarray:
    """Body table dilated by a per-row ease (interpolated between cached levels)."""
    L = np.asarray(_LEVELS)
    e = np.clip(np.asarray(ease_rows, np.float64), L[0], L[-1])
    k = np.clip(np.searchsorted(L, e) - 1, 0, len(L) - 2)
    w = ((e - L[k]) / (L[k + 1] - L[k]))[:, None]
    out = np.empty_like(getattr(body, which))
    for j in np.unique(k):
        rows = k == j
        a, b = body.dilated(which, L[j]), body.dilated(which, L[j + 1])
        out[rows] = a[rows] * (1 - w[rows]) + b[rows] * w[rows]
    return out


def mirror_seam(seam: Seam, key: str, params: dict[str, np.ndarray]) -> Seam:
    xyz = seam.xyz * np.array([-1.0, 1.0, 1.0])
    return Seam(key, xyz, {k: np.asarray(v, np.float64) for k, v in params.items()})


def mirror_mesh(m: PanelMesh, new_id: str, keymap: dict[str, str], label: str | None = None) -> PanelMesh:
    spec = PanelSpec(new_id, label or m.spec.label, m.spec.surface, [])
    usages = [(keymap.get(k, k), v) for k, v in m.usages]
    return PanelMesh(spec, m.chart * np.array([-1.0, 1.0]), m.xyz * np.array([-1.0, 1.0, 1.0]),
                     m.faces[:, ::-1].copy(), [], usages, m.segments)


class Draft:
    """Collects panel meshes for one garment."""

    def __init__(self, body: Body, pd: float) -> None:
        self.body, self.pd = body, pd
        self.meshes: list[PanelMesh] = []

    def seam(self, key: str, surf, fn, n: int | None = None, min_segments: int = 1) -> Seam:
        return sample_curve(key, surf, fn, self.pd, n=n, min_segments=min_segments)

    def add(self, spec: PanelSpec) -> PanelMesh:
        m = build_panel(spec, self.pd)
        self.meshes.append(m)
        return m

    def add_mirror(self, m: PanelMesh, new_id: str, keymap: dict[str, str], label: str | None = None) -> PanelMesh:
        mm = mirror_mesh(m, new_id, keymap, label)
        self.meshes.append(mm)
        return mm


def R(seam: Seam) -> Edge:
    return Edge(seam, True)


def F(seam: Seam) -> Edge:
    return Edge(seam, False)


# ============================================================================ torso tube


@dataclass
class TorsoProfile:
    """How the torso tube's radius is made from the body (all heights in metres)."""

    top: float                 # highest row the garment reaches (above: body + small ease)
    bottom: float              # hem height
    ease_upper: float = 0.010  # shoulders to bust
    ease_bust: float = 0.015
    ease_waist: float = 0.012
    ease_hip: float = 0.015
    hang_slope: float = 2.0    # how fast the cloth may come in below the bust (0 = hangs straight)
    hang_from: float | None = None   # default: bust
    hang_to: float | None = None     # default: bottom
    waist: float | None = None       # a waist seam / skirt start: the hang restarts below it
    skirt_slope: float = 0.0         # flare rate (dr/dh) of a skirt below skirt_from
    skirt_from: float | None = None
    skirt_fit_to: float | None = None  # the skirt follows the body + ease down to here (hips)
    fold_count: int = 0
    fold_depth: float = 0.0
    fold_from: float | None = None
    fold_ramp: float = 0.25
    fold_phase: float = 0.0
    fold_sharp: float = 1.0
    fold2: tuple | None = None       # (start height, count, depth): ruffle tier flutes
    bridge: bool = True              # span the profile's hollows between the waist and the shoulders
    straight_below: float | None = None  # a hem band's top: the cloth hangs straight below it


def torso_tube(body: Body, p: TorsoProfile, name: str = "torso") -> Tube:
    hs = body.heights
    b = body
    marks = [(0.0, p.ease_hip), (b.y_crotch, p.ease_hip), (b.y_hip, p.ease_hip), (b.y_waist, p.ease_waist),
             (b.y_bust, p.ease_bust), (b.y_armpit, p.ease_upper), (b.y_shoulder, p.ease_upper * 0.8),
             (b.y_neck, 0.006), (b.y_head_top + 0.1, 0.006)]
    mh, me = zip(*marks)
    e = np.interp(hs, mh, me)
    r = fitted(body, "torso_r", e)
    row = body.row
    bottom = row(max(p.bottom - 0.02, 0.0))
    hang_from = p.hang_from if p.hang_from is not None else b.y_bust
    hang_to = p.hang_to if p.hang_to is not None else (p.waist if p.waist is not None else p.bottom)
    if p.bridge:
        r = shapes.bridge(r, row(b.y_waist), row(b.y_shoulder))
    if p.hang_slope < 50:
        r = shapes.hang(r, row(hang_from), row(max(hang_to - 0.02, 0.0)), p.hang_slope, DH)
    if p.skirt_from is not None:
        sf = row(p.skirt_from)
        fit_to = row(p.skirt_fit_to) if p.skirt_fit_to is not None else sf
        if p.skirt_slope >= 0:
            base = r[fit_to].copy()
            r = shapes.flare(r, fit_to, bottom, p.skirt_slope, DH, base=base)
            if p.skirt_slope > 0 and fit_to != sf:
                # widen smoothly between the waist and the hip line as well
                r = shapes.flare(r, sf, fit_to, p.skirt_slope * 0.5, DH)
        else:
            r = shapes.hang(r, fit_to, bottom, -p.skirt_slope, DH)
    if p.fold_count and p.fold_depth > 0:
        ff = row(p.fold_from if p.fold_from is not None else (p.skirt_from or p.bottom))
        r = shapes.folds(r, ff, bottom, p.fold_count, p.fold_depth, p.fold_phase, p.fold_ramp, DH, p.fold_sharp)
    if p.fold2 is not None:
        h2, n2, d2, ph2 = p.fold2
        r = shapes.folds(r, row(h2), bottom, int(n2), float(d2), ph2, 0.05, DH)
    r = shapes.smooth(r, 1.5, 0.8)
    if p.straight_below is not None:  # a band sewn to the hem hangs straight down from it (developable)
        r = shapes.hang(r, row(p.straight_below), row(max(p.straight_below - 0.12, 0.0)), 0.0, DH)
    r = np.maximum(r, body.dilated("torso_r", 0.0045))
    # symmetric to the bit: average theta and -theta
    T = r.shape[1]
    idx = (-np.arange(T)) % T
    r = 0.5 * (r + r[:, idx])
    return Tube(name, r, np.zeros(len(hs)), body.torso_cz, hs[0], DH)


def h_where_radius(tube: Tube, theta: float, radius: float, lo: float, hi: float) -> float:
    """Height in [lo, hi] where the tube's radius at ``theta`` equals ``radius`` (radius decreasing upwards)."""
    hh = np.linspace(lo, hi, 400)
    rr = tube.radius(np.full(hh.shape, theta), hh)
    above = np.flatnonzero(rr <= radius)
    if len(above) == 0:
        return hi
    k = above[0]
    if k == 0:
        return lo
    r0, r1 = rr[k - 1], rr[k]
    t = (r0 - radius) / max(r0 - r1, 1e-12)
    return float(hh[k - 1] + t * (hh[k] - hh[k - 1]))


def _shoulder_tip(tube: Tube, x_tip: float, lo: float, hi: float) -> float:
    """Height where the tube at the side (theta = pi/2) comes down over the shoulder to radius ``x_tip``:
    scanning from the neck downwards, the first height whose radius reaches ``x_tip`` (or the widest)."""
    hh = np.linspace(hi, lo, 400)
    rr = tube.radius(np.full(hh.shape, HALF), hh)
    k = np.flatnonzero(rr >= x_tip)
    if len(k) == 0:
        return float(hh[int(np.argmax(rr))])
    k = int(k[0])
    if k == 0:
        return float(hh[0])
    r0, r1 = rr[k - 1], rr[k]
    t = (x_tip - r0) / max(r1 - r0, 1e-12)
    return float(hh[k - 1] + t * (hh[k] - hh[k - 1]))


def up_along(surf, a: np.ndarray, b: np.ndarray, dist: float | np.ndarray, b_max: float) -> np.ndarray:
    """For each (a, b): the b' > b reached by walking ``dist`` metres up the surface along constant a."""
    a = np.atleast_1d(a).astype(float)
    b = np.atleast_1d(b).astype(float)
    dist = np.broadcast_to(np.asarray(dist, float), a.shape)
    steps = 120
    t = np.linspace(0, 1, steps)
    B = b[:, None] + (b_max - b)[:, None] * t[None, :]
    P = surf.eval(np.repeat(a, steps), B.ravel()).reshape(len(a), steps, 3)
    cum = np.concatenate([np.zeros((len(a), 1)), np.cumsum(np.linalg.norm(np.diff(P, axis=1), axis=2), axis=1)], axis=1)
    out = np.empty(len(a))
    for i in range(len(a)):
        out[i] = np.interp(dist[i], cum[i], B[i])
    return out


# ============================================================================ bodice


@dataclass
class BodiceSpec:
    hem: float                  # bottom height of the bodice pieces
    neckline: str = "round"     # round crew v scoop square boat high strapless
    neck_depth: float = 0.07
    back_depth: float = 0.02
    neck_width: float = 0.0     # extra half width at the shoulder (m)
    shoulder: float = 0.0       # shoulder point offset (m, + = wider)
    armhole_drop: float = 0.03
    sleeveless: bool = False
    opening: str = "none"       # none, buttoned (placket), zip (fronts stitched), open (gap)
    open_gap: float = 0.0       # theta gap each side of centre front for "open"
    center_back: bool = False
    princess: bool = False
    side_panels: bool = False
    darts: bool = False
    front_label: str = "body_front"
    back_label: str = "body_back"
    strapless_top: float = 0.0
    hem_splits: tuple = ()      # extra hem split angles (where skirt gores attach)
    pockets: bool = False       # patch pockets on the front hips
    princess_back: bool = False  # armhole princess seams on the back too


class Bodice:
    """Seams and panels of a bodice on the torso tube; exposes the seams other parts attach to."""

    def __init__(self, d: Draft, tube: Tube, s: BodiceSpec) -> None:
        self.d, self.tube, self.s = d, tube, s
        b = d.body
        self.hem = s.hem
        self.strapless = s.neckline == "strapless"
        if self.strapless:
            self.top = s.strapless_top or (b.y_bust + 0.07)
        else:
            self.h_pit = b.y_armpit - s.armhole_drop
            x_tip = b.x_shoulder + 0.004 + s.shoulder
            self.h_tip = _shoulder_tip(tube, x_tip, b.y_armpit, b.y_neck + 0.05)
            x_ns = 0.066 + s.neck_width
            self.h_ns = h_where_radius(tube, HALF, x_ns, self.h_tip + 0.004, b.y_neck + 0.06)
            self.h_ns = max(self.h_ns, self.h_tip + 0.006)
        self.seams: dict[str, Seam] = {}
        self.pockets = 0
        top_side = self.top if self.strapless else self.h_pit
        #: Half-width (theta) of a side panel at the hem; 0 = none. Only where the panel is short enough
        #: for its apex at the armpit to keep a sound angle.
        self.dl = 0.22 if (s.side_panels and top_side - s.hem < 0.5) else 0.0
        self._make_seams()

    # --------------------------------------------------------------- seams
    def _neck_h(self, theta: np.ndarray, depth: float, kind: str, front: bool) -> np.ndarray:
        x = np.clip(np.abs(theta) / HALF if front else np.abs(theta - PI) / HALF, 0, 1)
        if kind == "v":
            f = 1 - x
        elif kind == "square":
            f = 1 - smoothstep((x - 0.5) / 0.42)  # flat bottom, sides rising well inside the shoulder
        elif kind == "scoop":
            f = (1 - x ** 2.5) ** 1.3
        elif kind == "boat":
            f = (1 - x ** 3)
        else:
            f = 1 - x ** 2
        return self.h_ns - depth * f

    def _make_seams(self) -> None:
        d, t, s, S = self.d, self.tube, self.s, self.seams
        hem = self.hem
        top_side = self.top if self.strapless else self.h_pit
        mir = lambda seam, key, fn: mirror_seam(seam, key, {t.name: fn(seam.params[t.name])})
        neg = lambda p: np.c_[-p[:, 0], p[:, 1]]
        back_m = lambda p: np.c_[TWO_PI - p[:, 0], p[:, 1]]
        # side seams (+x), hem to armpit / top
        dl = self.dl
        S["side_L"] = d.seam("side_L", t, line(HALF - dl, hem, HALF, top_side))
        S["side_R"] = mir(S["side_L"], "side_R", neg)
        if dl:  # side panels: the back's side seam is its own, meeting the front's at the armpit
            S["sideb_L"] = d.seam("sideb_L", t, line(HALF + dl, hem, HALF, top_side))
            S["sideb_R"] = mir(S["sideb_L"], "sideb_R", neg)
        else:
            S["sideb_L"], S["sideb_R"] = S["side_L"], S["side_R"]
        if self.strapless:
            S["top_f"] = d.seam("top_f", t, line(-HALF, self.top, HALF, self.top))
            S["top_b"] = d.seam("top_b", t, line(HALF, self.top, 3 * HALF, self.top))
        else:
            hp, ht = self.h_pit, self.h_tip
            dfr, dbk = 0.36, 0.30

            def arm(delta, sign):
                def fn(u):
                    g = np.sin(PI * np.clip(u, 0, 1)) ** 0.75
                    k = u ** 1.6
                    return HALF + sign * delta * g, hp + (ht - hp) * k
                return fn

            S["arm_f_L"] = d.seam("arm_f_L", t, arm(dfr, -1))          # armpit -> tip, front
            af = S["arm_f_L"]
            S["arm_b_L"] = d.seam("arm_b_L", t, lambda u: arm(dbk, +1)(1 - u))  # tip -> armpit, back
            S["arm_f_R"] = mir(S["arm_f_L"], "arm_f_R", neg)
            S["arm_b_R"] = mir(S["arm_b_L"], "arm_b_R", neg)
            S["sh_L"] = d.seam("sh_L", t, line(HALF, ht, HALF, self.h_ns))
            S["sh_R"] = mir(S["sh_L"], "sh_R", neg)
            del af
            # necklines: front from +x shoulder to -x shoulder; back from +x to -x through pi
            kind = s.neckline
            S["neck_f"] = d.seam("neck_f", t, lambda u: (HALF - PI * u,
                                                          self._neck_h(HALF - PI * u, s.neck_depth, kind, True)))
            S["neck_b1"] = d.seam("neck_b1", t, lambda u: (HALF + HALF * u,
                                                            self._neck_h(HALF + HALF * u, s.back_depth, "round", False)))
            S["neck_b2"] = mir(S["neck_b1"], "neck_b2", back_m)  # -x shoulder (3pi/2) -> centre back (pi)
            _ = self._symmetrise_front_neck()

    def _symmetrise_front_neck(self) -> None:
        """Make the front neckline's -x half the exact mirror of its +x half."""
        sn = self.seams["neck_f"]
        n = sn.n
        if n % 2 == 1:
            half = n // 2
            P = sn.params[self.tube.name]
            X = sn.xyz
            X[half + 1:] = (X[:half][::-1] * [-1, 1, 1])
            X[half, 0] = 0.0
            P[half + 1:] = np.c_[-P[:half][::-1, 0], P[:half][::-1, 1]]
            P[half, 0] = 0.0
        else:  # resample with an odd count
            tname = self.tube.name
            fn = lambda u: (HALF - PI * u, self._neck_h(HALF - PI * u, self.s.neck_depth, self.s.neckline, True))
            self.seams["neck_f"] = sample_curve("neck_f", self.tube, fn, self.d.pd, n=n)
            del tname
            self._symmetrise_front_neck()

    # --------------------------------------------------------------- panels
    def hem_seams(self, key: str, th0: float, th1: float, splits: list[float] = ()) -> list[Seam]:
        pts = [th0] + sorted(splits) + [th1]
        out = []
        for i in range(len(pts) - 1):
            out.append(self.d.seam(f"{key}{i}", self.tube, line(pts[i], self.hem, pts[i + 1], self.hem)))
        return out

    def _hem_edges(self, key: str, th0: float, th1: float, darts: list[float]) -> tuple[list[Edge], list[Seam], list[Dart]]:
        """Hem pieces from th0 to th1 split at gore boundaries and dart mouths, with the dart legs inserted."""
        lo, hi = min(th0, th1), max(th0, th1)
        splits = sorted({round(x, 9) for x in self.s.hem_splits if lo + 0.02 < x < hi - 0.02})
        # a dart mouth next to a gore split moves onto it (a sliver of hem between them would be left)
        darts = [next((q for q in splits if abs(q - x) < 0.08), round(x, 9)) for x in darts if lo + 0.02 < x < hi - 0.02]
        sp = sorted(set(splits) | set(darts))
        hems = self.hem_seams(key, th0, th1, sp)
        edges, dl = [], []
        top = min(self.d.body.y_bust - 0.03, self.hem + 0.13)
        for h in hems:
            edges.append(F(h))
            end = float(h.params[self.tube.name][-1, 0])
            if any(abs(end - x) < 1e-9 for x in darts) and h is not hems[-1]:
                ds = self.d.seam(f"dart_{key}{len(dl)}", self.tube, line(end, self.hem, end, top))
                edges += [Edge(ds, False, -1), Edge(ds, True, 1)]
                dl.append(Dart(ds, 0.025))
        return edges, hems, dl

    def build(self) -> dict[str, object]:
        """Add the bodice panels; returns the free/attachable seams (hem pieces per panel, armholes, neck)."""
        d, t, s, S = self.d, self.tube, self.s, self.seams
        hem = self.hem
        res: dict[str, object] = {"hem_front": [], "hem_back": []}
        dart_th = 0.52
        darts_on = s.darts and not s.princess
        # ---------------------------------------------------------------- front
        split_front = s.opening in ("buttoned", "zip", "open")
        gap = s.open_gap if s.opening == "open" else (0.2 if s.opening == "buttoned" else 0.0)
        if self.strapless:
            upper_L = [F(S["side_L"])]
            upper_R = [R(S["side_R"])]
        if split_front:
            res["front_edges"] = []
            self._split_front(gap, darts_on, dart_th, res)
        else:
            edges, hems, darts = self._hem_edges("hem_f", -HALF + self.dl, HALF - self.dl,
                                                 [-dart_th, dart_th] if darts_on else [])
            res["hem_front"] = [F(h) for h in hems]
            edges += self._upper_front_right() + self._upper_front_left()
            if s.princess:
                self._princess_front(res)
            else:
                inner = [] if darts else (self._pocket_seams(0.15, HALF - 0.12, "L")
                                          + self._pocket_seams(-HALF + 0.12, -0.15, "R"))
                d.add(PanelSpec("front", s.front_label, t, edges, darts, interior=inner))
                self._add_pockets(inner, mirror=False)
        # ---------------------------------------------------------------- back
        if s.princess_back and not self.strapless:
            self._princess_back(res)
        elif s.center_back:
            hedges, hbs, _ = self._hem_edges("hem_bL", HALF + self.dl, PI, [])
            cb = d.seam("cb", t, line(PI, hem, PI, self._cb_top()))
            edges = hedges + [F(cb)] + self._upper_back_left_from_cb() + self._upper_back_left_down()
            m = d.add(PanelSpec("back_L", s.back_label, t, edges))
            keymap = {"side_L": "side_R", "sideb_L": "sideb_R", "arm_b_L": "arm_b_R", "sh_L": "sh_R", "neck_b1": "neck_b2", "cb": "cb",
                      "top_b1": "top_b2"}
            mirrored = []
            for h in hbs:
                keymap[h.key] = h.key.replace("bL", "bR")
                mirrored.append(mirror_seam(h, keymap[h.key], {t.name: np.c_[TWO_PI - h.params[t.name][:, 0],
                                                                            h.params[t.name][:, 1]]}))
            d.add_mirror(m, "back_R", keymap)
            res["hem_back"] = [F(h) for h in hbs] + [R(h) for h in reversed(mirrored)]
        else:
            hedges, hbs, _ = self._hem_edges("hem_b", HALF + self.dl, 3 * HALF - self.dl, [])
            res["hem_back"] = [F(h) for h in hbs]
            edges = hedges + self._upper_back_right() + self._upper_back_left_down_full()
            d.add(PanelSpec("back", s.back_label, t, edges))
        sides_L, sides_R = [], []
        if self.dl:  # side panels between front and back, from the hem to the armpit
            hs = d.seam("hem_sL", t, line(HALF - self.dl, hem, HALF + self.dl, hem))
            m = d.add(PanelSpec("side_L", "body_side", t, [F(hs), F(S["sideb_L"]), R(S["side_L"])]))
            d.add_mirror(m, "side_R", {"hem_sL": "hem_sR", "sideb_L": "sideb_R", "side_L": "side_R"})
            hsR = mirror_seam(hs, "hem_sR", {t.name: np.c_[-hs.params[t.name][:, 0], hs.params[t.name][:, 1]]})
            sides_L, sides_R = [F(hs)], [Edge(hsR.alias(t, (TWO_PI, 0.0)), True)]
            res["side_panels"] = 2
        if s.opening == "open":  # the chain runs from the left front edge round the back to the right one
            res["hem_chain"] = (res["hem_front_L"] + sides_L + res["hem_back"] + sides_R
                                + [Edge(e.seam.alias(t, (TWO_PI, 0.0)), e.reverse) for e in res["hem_front_R"]])
        else:
            res["hem_chain"] = res["hem_front"] + sides_L + res["hem_back"] + sides_R
        if not self.strapless:
            fronts = res.get("armhole_front_pieces", [S["arm_f_L"]])
            backs = res.get("armhole_back_pieces", [S["arm_b_L"]])
            res["armhole_L"] = list(backs) + list(fronts)
            res["armhole_n_back"] = len(backs)
            if s.opening in ("buttoned", "zip", "open"):
                res["neck_chain"] = None
            else:
                res["neck_chain"] = [R(S["neck_b2"].alias(t, (-TWO_PI, 0.0))), R(S["neck_f"]), F(S["neck_b1"])]
        return res

    def _pocket_seams(self, lo: float, hi: float, side: str) -> list[Seam]:
        """The sewn edge of a hip patch pocket between theta ``lo`` and ``hi`` (if it fits above the hem)."""
        if not self.s.pockets:
            return []
        t, b = self.tube, self.d.body
        h_bot = self.hem + 0.06
        h_top = h_bot + 0.15
        c = 0.5 * (lo + hi)
        r = float(t.radius(np.array([c]), np.array([h_top]))[0])
        w = 0.075 / max(r, 0.05)
        if h_top > b.y_waist - 0.03 or c - w < lo or c + w > hi:
            return []
        from garmage.synthetic.extras import pocket_seam

        return [pocket_seam(self.d, t, f"pocket_{side}", c - w, c + w, h_top, h_bot)]

    def _add_pockets(self, sewn: list[Seam], mirror: bool) -> None:
        from garmage.synthetic.extras import patch_pocket

        for sw in sewn:
            m = patch_pocket(self.d, self.tube, sw, sw.key)
            self.pockets += 2 if mirror else 1
            if mirror:
                self.d.add_mirror(m, _rkey(m.spec.id), {k: _rkey(k) for k, _ in m.usages})

    # helpers for outline pieces (theta increasing = towards +x on the front) -----------------
    def _upper_front_right(self) -> list[Edge]:
        S = self.seams
        if self.strapless:
            return [F(S["side_L"]), R(S["top_f"])]
        return [F(S["side_L"]), F(S["arm_f_L"]), F(S["sh_L"]), F(S["neck_f"])]

    def _upper_front_left(self) -> list[Edge]:
        S = self.seams
        if self.strapless:
            return [R(S["side_R"])]
        return [R(S["sh_R"]), R(S["arm_f_R"]), R(S["side_R"])]

    def _upper_back_right(self) -> list[Edge]:
        """Back outline from the -x side seam (theta = 3pi/2) up and over to +x shoulder."""
        S, t = self.seams, self.tube
        al = lambda sm: sm.alias(t, (TWO_PI, 0.0))
        if self.strapless:
            return [F(al(S["sideb_R"])), F(S["top_b"]).__class__(S["top_b"], True)]
        return [F(al(S["sideb_R"])), R(al(S["arm_b_R"])), F(al(S["sh_R"])), F(S["neck_b2"]), R(S["neck_b1"])]

    def _upper_back_left_down_full(self) -> list[Edge]:
        S = self.seams
        if self.strapless:
            return [R(S["sideb_L"])]
        return [R(S["sh_L"]), F(S["arm_b_L"]), R(S["sideb_L"])]

    def _cb_top(self) -> float:
        if self.strapless:
            return self.top
        return float(self.seams["neck_b1"].params[self.tube.name][-1, 1])

    def _upper_back_left_from_cb(self) -> list[Edge]:
        """Left-back (+x) outline: from centre back top along the neckline to the shoulder, down."""
        S = self.seams
        if self.strapless:
            tb = self.d.seam("top_b1", self.tube, line(PI, self.top, HALF, self.top))
            self.seams["top_b1"] = tb
            return [F(tb)]
        return [R(S["neck_b1"])]

    def _upper_back_left_down(self) -> list[Edge]:
        return self._upper_back_left_down_full()

    # --------------------------------------------------------------- split front (opening)
    def _split_front(self, gap: float, darts_on: bool, dart_th: float, res: dict) -> None:
        d, t, S, s = self.d, self.tube, self.seams, self.s
        hem = self.hem
        # front edge of the +x front at theta = gap/2 (open) or 0
        e0 = gap / 2 if s.opening == "open" else (0.0 if s.opening == "zip" else gap / 2)
        neck = S.get("neck_f")
        if self.strapless:
            top_h = self.top
        # the neckline must be split where the front edge meets it
        if not self.strapless:
            P = neck.params[t.name]
            k = int(np.argmin(np.abs(P[:, 0] - e0)))
            k = min(max(k, 1), neck.n - 2)
            if s.opening == "buttoned":  # keep at least two segments of neckline on the button stand
                k = min(k, (neck.n - 3) // 2)
            if s.opening != "zip" and k >= (neck.n - 1) // 2:
                k = max(1, (neck.n - 1) // 2 - 1)
            nL = Seam("neck_fL", neck.xyz[:k + 1].copy(), {t.name: P[:k + 1].copy()})
            S["neck_fL"] = nL
            top_h = float(P[k, 1])
            e0 = float(P[k, 0])
        fe = d.seam("fedge_L", t, line(e0, hem, e0, top_h))
        edges, hems, darts = self._hem_edges("hem_fL", e0, HALF - self.dl, [dart_th] if darts_on else [])
        if self.strapless:
            tf = d.seam("top_fL", t, line(HALF, top_h, e0, top_h))
            S["top_fL"] = tf
            edges += [F(S["side_L"]), F(tf), R(fe)]
        elif not s.princess:
            edges += [F(S["side_L"]), F(S["arm_f_L"]), F(S["sh_L"]), F(S["neck_fL"]), R(fe)]
        if s.princess and not self.strapless:  # an armhole princess seam through the bust point
            af = S["arm_f_L"]
            P = af.params[t.name]
            kk = max(2, min(af.n - 3, int(round(af.n * 0.45))))
            a1 = Seam("arm_f_L1", af.xyz[:kk + 1].copy(), {t.name: P[:kk + 1].copy()})
            a2 = Seam("arm_f_L2", af.xyz[kk:].copy(), {t.name: P[kk:].copy()})
            th_p = 0.55
            ps = d.seam("princ_fL", t, polyline([(th_p, hem), (th_p, d.body.y_bust), (P[kk, 0], P[kk, 1])]))
            hc = d.seam("hem_fL0", t, line(e0, hem, th_p, hem))
            hs = d.seam("hem_fL1", t, line(th_p, hem, HALF - self.dl, hem))
            side = d.add(PanelSpec("front_side_L", s.front_label, t, [F(hs), F(S["side_L"]), F(a1), R(ps)]))
            d.add_mirror(side, "front_side_R", {"hem_fL1": "hem_fR1", "side_L": "side_R", "arm_f_L1": "arm_f_R1",
                                                "princ_fL": "princ_fR"})
            m = d.add(PanelSpec("front_L", s.front_label, t,
                                [F(hc), F(ps), F(a2), F(S["sh_L"]), F(S["neck_fL"]), R(fe)]))
            hems = [hc, hs]
            res["armhole_front_pieces"] = [a1, a2]
            S["arm_f_L"] = None
        else:
            inner = self._pocket_seams(e0 + 0.1, HALF - 0.12, "L") if not darts else []
            m = d.add(PanelSpec("front_L", s.front_label, t, edges, darts, interior=inner))
            self._add_pockets(inner, mirror=True)
        keymap = {k: k.replace("_L", "_R").replace("fL", "fR") for k, _ in m.usages}
        keymap.update({"fedge_L": "fedge_R" if s.opening != "zip" else "fedge_L"})
        d.add_mirror(m, "front_R", keymap)
        hr = [mirror_seam(h, h.key.replace("fL", "fR"), {t.name: np.c_[-h.params[t.name][:, 0], h.params[t.name][:, 1]]})
              for h in hems]
        res["hem_front"] = [R(h) for h in reversed(hr)] + [F(h) for h in hems]
        res["hem_front_R"] = [R(h) for h in reversed(hr)]
        res["hem_front_L"] = [F(h) for h in hems]
        res["front_edge_L"] = fe
        if s.opening == "buttoned":
            # a button stand (stripe) between the fronts
            feR = mirror_seam(fe, "fedge_R", {t.name: np.c_[-fe.params[t.name][:, 0], fe.params[t.name][:, 1]]})
            hs = d.seam("hem_stand", t, line(-e0, hem, e0, hem))
            edges = [F(hs), F(fe)]
            if not self.strapless:
                P = S["neck_f"].params[t.name]
                kk = int(np.argmin(np.abs(P[:, 0] - e0)))
                mid = Seam("neck_stand", S["neck_f"].xyz[kk:S["neck_f"].n - kk].copy(),
                           {t.name: P[kk:S["neck_f"].n - kk].copy()})
                edges += [F(mid)]
                res["neck_stand"] = mid
            else:
                ts = d.seam("top_stand", t, line(e0, top_h, -e0, top_h))
                edges += [F(ts)]
            edges += [R(feR)]
            d.add(PanelSpec("button_stand", "stripe", t, edges))
            res["hem_front"] = res["hem_front"][: len(hr)] + [F(hs)] + res["hem_front"][len(hr):]

    # --------------------------------------------------------------- princess seams
    def _princess_back(self, res: dict) -> None:
        """Back split by armhole princess seams over the shoulder blades: two side backs and a centre back
        (itself split at centre back with ``center_back``)."""
        d, t, S, s = self.d, self.tube, self.seams, self.s
        hem = self.hem
        ab = S["arm_b_L"]  # tip -> armpit
        P = ab.params[t.name]
        k = max(2, min(ab.n - 3, int(round(ab.n * 0.5))))
        a1 = Seam("arm_b_L1", ab.xyz[:k + 1].copy(), {t.name: P[:k + 1].copy()})  # tip -> split
        a2 = Seam("arm_b_L2", ab.xyz[k:].copy(), {t.name: P[k:].copy()})          # split -> armpit
        th_p = PI - 0.55
        top = P[k]
        ps = d.seam("princ_bL", t, polyline([(th_p, hem), (th_p, d.body.y_bust), (top[0], top[1])]))
        back_m = lambda sm, key: mirror_seam(sm, key, {t.name: np.c_[TWO_PI - sm.params[t.name][:, 0],
                                                                    sm.params[t.name][:, 1]]})
        hs_edges, hs, _ = self._hem_edges("hem_bs", HALF + self.dl, th_p, [])
        side = d.add(PanelSpec("back_side_L", s.back_label, t, hs_edges + [F(ps), F(a2), R(S["sideb_L"])]))
        keymap = {h.key: h.key.replace("bs", "bsR") for h in hs}
        keymap.update({"princ_bL": "princ_bR", "arm_b_L2": "arm_b_R2", "sideb_L": "sideb_R", "side_L": "side_R"})
        d.add_mirror(side, "back_side_R", keymap)
        hs_R = [back_m(h, keymap[h.key]) for h in hs]
        psR, a1R = back_m(ps, "princ_bR"), back_m(a1, "arm_b_R1")
        if s.center_back:
            hc_edges, hc, _ = self._hem_edges("hem_bcL", th_p, PI, [])
            cb = d.seam("cb", t, line(PI, hem, PI, self._cb_top()))
            m = d.add(PanelSpec("back_L", s.back_label, t, hc_edges + [F(cb), R(S["neck_b1"]), R(S["sh_L"]), F(a1),
                                                                          R(ps)]))
            km = {h.key: h.key.replace("bcL", "bcR") for h in hc}
            km.update({"cb": "cb", "neck_b1": "neck_b2", "sh_L": "sh_R", "arm_b_L1": "arm_b_R1", "princ_bL": "princ_bR"})
            d.add_mirror(m, "back_R", km)
            hc_R = [back_m(h, km[h.key]) for h in hc]
            centre = [F(h) for h in hc] + [R(h) for h in reversed(hc_R)]
        else:
            hc_edges, hc, _ = self._hem_edges("hem_bc", th_p, TWO_PI - th_p, [])
            sh_R = S["sh_R"].alias(t, (TWO_PI, 0.0))
            edges = hc_edges + [F(psR), R(a1R), F(sh_R), F(S["neck_b2"]), R(S["neck_b1"]), R(S["sh_L"]), F(a1), R(ps)]
            d.add(PanelSpec("back", s.back_label, t, edges))
            centre = [F(h) for h in hc]
        res["hem_back"] = [F(h) for h in hs] + centre + [R(h) for h in reversed(hs_R)]
        res["armhole_back_pieces"] = [a1, a2]

    def _princess_front(self, res: dict) -> None:
        """Front split by armhole princess seams through the bust point: centre front + two side fronts."""
        d, t, S, s = self.d, self.tube, self.seams, self.s
        hem = self.hem
        af = S["arm_f_L"]
        P = af.params[t.name]
        k = max(2, min(af.n - 3, int(round(af.n * 0.45))))
        a1 = Seam("arm_f_L1", af.xyz[:k + 1].copy(), {t.name: P[:k + 1].copy()})
        a2 = Seam("arm_f_L2", af.xyz[k:].copy(), {t.name: P[k:].copy()})
        th_p = 0.55
        top = P[k]
        ps = d.seam("princ_fL", t, polyline([(th_p, hem), (th_p, d.body.y_bust), (top[0], top[1])]))
        h0 = d.seam("hem_fc", t, line(-th_p, hem, th_p, hem))
        h1 = d.seam("hem_fs", t, line(th_p, hem, HALF - self.dl, hem))
        side = d.add(PanelSpec("front_side_L", s.front_label, t, [F(h1), F(S["side_L"]), F(a1), R(ps)]))
        keymap = {"hem_fs": "hem_fs_R", "side_L": "side_R", "arm_f_L1": "arm_f_R1", "princ_fL": "princ_fR"}
        d.add_mirror(side, "front_side_R", keymap)
        mir = lambda sm, key: mirror_seam(sm, key, {t.name: np.c_[-sm.params[t.name][:, 0], sm.params[t.name][:, 1]]})
        psR, a2R = mir(ps, "princ_fR"), mir(a2, "arm_f_R2")
        edges = [F(h0), F(ps), F(a2), F(S["sh_L"]), F(S["neck_f"]), R(S["sh_R"]), R(a2R), R(psR)]
        d.add(PanelSpec("front", s.front_label, t, edges))
        h1R = mir(h1, "hem_fs_R")
        res["hem_front"] = [R(h1R), F(h0), F(h1)]
        S["arm_f_L"] = None  # replaced by two pieces
        res["armhole_front_pieces"] = [a1, a2]


# ============================================================================ skirt


@dataclass
class SkirtSpec:
    top: float
    hem: float
    gores: int = 2
    waistband: float = 0.0       # band width (0 = none)
    hem_band: float = 0.0
    ruffle: float = 0.0          # ruffle tier depth below the hem
    ruffle_folds: int = 0
    front_split: bool = False    # skirt part of an open/buttoned garment: split at centre front
    split_gap: float = 0.0
    pockets: bool = False
    inseam_pockets: bool = False  # pocket bags in the gore seams nearest the sides


def _ep(e: Edge, t: Tube) -> np.ndarray:
    """Parameters of a chain element in chain direction."""
    P = e.seam.params[t.name]
    return P[::-1] if e.reverse else P


def _flip(e: Edge) -> Edge:
    return Edge(e.seam, not e.reverse)


def skirt(d: Draft, tube: Tube, s: SkirtSpec, chain: list[Edge] | None = None) -> dict[str, object]:
    """Gores between ``s.top`` and ``s.hem``. ``chain``: the pieces (in increasing theta) the gores hang from
    (a bodice's hem), otherwise the gores' own top edges (later joined by a waistband)."""
    t = tube
    n = s.gores
    res: dict[str, object] = {}
    if chain is not None:
        groups = _group_chain(chain, t, n)
    else:
        th0 = -HALF if n == 2 else -PI / n
        bounds = [th0 + TWO_PI * k / n for k in range(n + 1)]
        groups = [[F(d.seam(f"sk_top{k}", t, line(bounds[k], s.top, bounds[k + 1], s.top)))] for k in range(n)]
    starts = [float(_ep(g[0], t)[0, 0]) for g in groups]
    ends = [float(_ep(g[-1], t)[-1, 0]) for g in groups]
    tops_h = [float(_ep(g[0], t)[0, 1]) for g in groups]
    closed = abs((ends[-1] - starts[0]) - TWO_PI) < 1e-6
    seam_at: dict[float, Seam] = {}
    hem_h = s.hem

    # in-seam pockets: in the two gore seams nearest the sides (one each side), if they reach the hips
    bounds = sorted({round(a, 7) for a in starts + ends})
    pocket_at: dict[float, float] = {}
    if s.inseam_pockets:
        for sgn in (1.0, -1.0):
            cand = [a for a in bounds if math.cos(a) < 0.45 and math.sin(a) * sgn > 0.85]
            if cand:
                a = min(cand, key=lambda x: abs(math.sin(x) - sgn))
                pocket_at[round(a % TWO_PI, 7)] = sgn
    seam_parts: dict[float, list[Seam]] = {}
    bag_at: dict[float, tuple] = {}

    def side(th: float, top_h: float, key: str) -> Seam:
        kk = round(th, 7)
        if kk not in seam_at:
            seam_at[kk] = d.seam(key, t, line(th, top_h, th, hem_h))
            h_top = top_h - 0.045
            h_bot = h_top - 0.15
            if round(th % TWO_PI, 7) in pocket_at and h_bot > hem_h + 0.06:
                from garmage.synthetic.extras import split_seam

                parts = split_seam(d, t, seam_at[kk], h_top, h_bot, key)
                seam_parts[kk] = list(parts)
                bag_at[kk] = (parts[1], parts[2], pocket_at[round(th % TWO_PI, 7)])
        return seam_at[kk]

    def use(th: float, downward: bool, shift: float = 0.0) -> list[Edge]:
        """The seam at ``th`` as edges: downwards for the gore right of it (its left edge), upwards with the
        opening's other key for the gore left of it (its right edge); ``shift`` aliases the parameters."""
        kk = round(th, 7)
        al = (lambda x: x.alias(t, (shift, 0.0))) if shift else (lambda x: x)
        if kk not in seam_parts:
            return [F(al(seam_at[kk]))] if downward else [R(al(seam_at[kk]))]
        o1, oa, ob, o2 = seam_parts[kk]
        return [F(al(o1)), F(al(oa)), F(al(o2))] if downward else [R(al(o2)), R(al(ob)), R(al(o1))]

    hems, labels = [], []
    for k, g in enumerate(groups):
        a0, a1 = starts[k], ends[k]
        side(a0, tops_h[k], f"sk_side{k}")
        left = use(a0, True)
        if closed and k == len(groups) - 1:
            right = use(starts[0], False, TWO_PI)
        else:
            side(a1, float(_ep(g[-1], t)[-1, 1]), f"sk_side{k + 1}")
            right = use(a1, False)
        hm = d.seam(f"sk_hem{k}", t, line(a0, hem_h, a1, hem_h))
        hems.append(F(hm))
        c = 0.5 * (a0 + a1)
        cc = math.atan2(math.sin(c), math.cos(c))
        lab = "skirt_pant_front" if abs(cc) < 0.9 else ("skirt_pant_back" if abs(abs(cc) - PI) < 0.9
                                                         else "skirt_pant_side")
        labels.append(lab)
        edges = left + [F(hm)] + right + [_flip(e) for e in reversed(g)]
        inner, pockets = [], []
        if s.pockets:  # patch pockets at the front hips, on whichever gore holds them whole
            from garmage.synthetic.extras import pocket_seam

            top_h = min(float(_ep(e, t)[:, 1].min()) for e in g)
            h_top, h_bot = top_h - 0.07, top_h - 0.07 - 0.15
            for lr, c in (("L", 0.78), ("R", -0.78)):
                r = float(t.radius(np.array([c]), np.array([h_top]))[0])
                w = 0.07 / max(r, 0.05)
                if not (a0 + 0.1 < c - w and c + w < a1 - 0.1):
                    c = 0.5 * (a0 + a1) if abs(0.5 * (a0 + a1) - c) < 0.45 else c  # centred on its gore
                if a0 + 0.1 < c - w and c + w < a1 - 0.1 and h_bot > hem_h + 0.06:
                    sw = pocket_seam(d, t, f"pocket_{lr}", c - w, c + w, h_top, h_bot)
                    inner.append(sw)
                    pockets.append((sw, f"pocket_{lr}"))
        d.add(PanelSpec(f"skirt_{k}", lab, t, edges, interior=inner))
        for sw, pid in pockets:
            from garmage.synthetic.extras import patch_pocket

            patch_pocket(d, t, sw, pid)
            res["pockets"] = res.get("pockets", 0) + 1
    for kk, (oa, ob, sgn) in sorted(bag_at.items()):
        from garmage.synthetic.extras import inseam_pocket

        th = float(oa.params[t.name][0, 0])
        hh = float(oa.params[t.name][0, 1])
        r = float(t.radius(np.array([th]), np.array([hh]))[0])
        # the bags lie towards the front: theta decreasing on the +x side, increasing on the -x side
        inseam_pocket(d, t, oa, ob, -sgn, 0.11 / max(r, 0.08), f"pocket_in_{'L' if sgn > 0 else 'R'}")
        res["pockets"] = res.get("pockets", 0) + 2
    res["hems"] = hems
    res["labels"] = labels
    res["tops"] = [e for g in groups for e in g]
    res["closed"] = closed
    if s.waistband > 0 and chain is None:
        band(d, t, res["tops"], s.waistband, "waistband", "waist", closed)
    if s.ruffle > 0:
        hanging_bands(d, t, hems, s.ruffle, "ruffle", "ruffles", closed)
    elif s.hem_band > 0:
        hanging_bands(d, t, hems, s.hem_band, "hem_band", "hem", closed)
    return res


def hanging_bands(d: Draft, t: Tube, chain: list[Edge], depth: float, key: str, label: str, closed: bool) -> None:
    """One band piece per chain piece, hanging ``depth`` below it (hem bands, ruffle tiers on gores)."""
    ends: list[Seam] = []
    for k, e in enumerate(chain):
        P = _ep(e, t)
        a0, h0 = float(P[0, 0]), float(P[0, 1])
        if k == 0 or not ends:
            ends.append(d.seam(f"{key}_end0", t, line(a0, h0, a0, h0 - depth)))
    for k, e in enumerate(chain):
        P = _ep(e, t)
        a1, h1 = float(P[-1, 0]), float(P[-1, 1])
        if closed and k == len(chain) - 1:
            ends.append(ends[0].alias(t, (TWO_PI, 0.0)))
        else:
            ends.append(d.seam(f"{key}_end{k + 1}", t, line(a1, h1, a1, h1 - depth)))
    for k, e in enumerate(chain):
        P = _ep(e, t)
        a0, a1 = float(P[0, 0]), float(P[-1, 0])
        order = np.argsort(P[:, 0], kind="stable")
        hh = P[:, 1] - depth
        fa = lambda u, P=P, order=order, hh=hh, a0=a0, a1=a1: np.interp(a0 + (a1 - a0) * np.asarray(u), P[order, 0], hh[order])
        far = d.seam(f"{key}_far{k}", t, lambda u, fa=fa, a0=a0, a1=a1: (a0 + (a1 - a0) * u, fa(u)))
        d.add(PanelSpec(f"{key}_{k}", label, t, [F(ends[k]), F(far), R(ends[k + 1]), _flip(e)]))


def _group_chain(chain: list[Edge], t: Tube, n: int) -> list[list[Edge]]:
    """Group consecutive chain pieces into about ``n`` gores (at least one piece each)."""
    m = len(chain)
    if n >= m:
        return [[e] for e in chain]
    th = [float(_ep(e, t)[0, 0]) for e in chain]
    total0, total1 = th[0], float(_ep(chain[-1], t)[-1, 0])
    targets = [total0 + (total1 - total0) * k / n for k in range(1, n)]
    cuts = sorted({int(np.argmin([abs(x - tg) for x in th[1:]])) + 1 for tg in targets})
    groups, prev = [], 0
    for c in cuts + [m]:
        if c > prev:
            groups.append(chain[prev:c])
            prev = c
    return groups


class BandSurface:
    """A strip of ``tube`` along a chain of seams: ``a`` = arc length along the chain, ``b`` in [0, 1] from
    the chain (0) to the far edge (1). Charting the strip along its own length keeps narrow bands over
    strongly curved regions (neck, shoulders) regular."""

    period = None

    def __init__(self, name: str, tube: Tube, P: np.ndarray, X: np.ndarray, far: np.ndarray) -> None:
        self.name, self.tube = name, tube
        self.knots = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))]
        self.P, self.far = P, far

    def eval(self, a, b):
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        th = np.interp(a, self.knots, self.P[:, 0])
        hb = np.interp(a, self.knots, self.P[:, 1])
        hf = np.interp(a, self.knots, self.far)
        return self.tube.eval(th, hb + b * (hf - hb))


class RuledBand:
    """A developable strip ``X(a) + b * width * U(a)``: ``a`` = arc length along the chain points ``X``,
    ``b`` in [0, 1], rulings ``U`` pointing at one apex (a cone) or all parallel (a cylinder).

    Consecutive rulings of a cone or cylinder are coplanar, so every quad between two chain points is
    planar and :meth:`develop` (the strip unfolded quad by quad) is an isometry: the band's pattern is its
    exact development, not a compromise of the flattening.
    """

    period = None

    def __init__(self, name: str, X: np.ndarray, U: np.ndarray, width: float) -> None:
        self.name = name
        self.X, self.U, self.width = np.asarray(X, float), np.asarray(U, float), float(width)
        self.knots = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.X, axis=0), axis=1))]
        F = self.X + self.width * self.U
        n = len(self.X)
        x2, f2 = np.zeros((n, 2)), np.zeros((n, 2))
        f2[0] = (0.0, float(np.linalg.norm(F[0] - self.X[0])))

        def place(p, q, lp, lq, side):
            """The 2D point at distances lp from p and lq from q, on the given side of p->q."""
            d = q - p
            L = max(float(np.linalg.norm(d)), 1e-15)
            x = (lp * lp - lq * lq + L * L) / (2 * L)
            y = math.sqrt(max(lp * lp - x * x, 0.0))
            e = d / L
            return p + x * e + side * y * np.array([-e[1], e[0]])

        for i in range(n - 1):  # unfold triangles (X_i, F_i, X_i+1) and (X_i+1, F_i, F_i+1)
            x2[i + 1] = place(x2[i], f2[i], np.linalg.norm(self.X[i + 1] - self.X[i]),
                              np.linalg.norm(self.X[i + 1] - F[i]), -1.0)
            f2[i + 1] = place(x2[i + 1], f2[i], np.linalg.norm(F[i + 1] - self.X[i + 1]),
                              np.linalg.norm(F[i + 1] - F[i]), -1.0)
        # the middle ruling points up (+v: the warp)
        m = n // 2
        r = f2[m] - x2[m]
        ang = math.atan2(r[0], r[1])
        c, s = math.cos(ang), math.sin(ang)
        Rm = np.array([[c, -s], [s, c]])
        self.x2, self.f2 = (x2 - x2[m]) @ Rm.T, (f2 - x2[m]) @ Rm.T

    def eval(self, a, b):
        a = np.asarray(a, np.float64).ravel()
        b = np.asarray(b, np.float64).ravel()
        x = np.stack([np.interp(a, self.knots, self.X[:, k]) for k in range(3)], axis=1)
        u = np.stack([np.interp(a, self.knots, self.U[:, k]) for k in range(3)], axis=1)
        return x + (b * self.width)[:, None] * u

    def develop(self, a, b):
        """``(n, 2)`` pattern coordinates of parameters ``(a, b)`` (bilinear on the unfolded quads)."""
        a = np.asarray(a, np.float64).ravel()
        b = np.asarray(b, np.float64).ravel()
        x = np.stack([np.interp(a, self.knots, self.x2[:, k]) for k in range(2)], axis=1)
        f = np.stack([np.interp(a, self.knots, self.f2[:, k]) for k in range(2)], axis=1)
        return x + b[:, None] * (f - x)


def _ruling_dirs(body: Body, X: np.ndarray, ideal: np.ndarray, width: float, sagittal: bool) -> np.ndarray:
    """Unit rulings of a cone (apex on the vertical body axis, x = 0) or a cylinder (vertical) that
    follow the ideal far edge ``ideal`` best while the far edge keeps clear of the avatar."""
    yc = float(X[:, 1].mean())
    zc = float(np.interp(yc, body.heights, body.torso_cz))
    up = np.sign(float((ideal[:, 1] - X[:, 1]).mean())) or 1.0
    best, best_key = None, None
    for L in (0.12, 0.18, 0.25, 0.35, 0.5, 0.8, np.inf, -0.8, -0.5, -0.35, -0.25):
        if np.isinf(L):
            U = np.tile([0.0, up, 0.0], (len(X), 1))
        else:
            apex = np.array([0.0, yc + up * L, zc])
            U = (apex - X) * np.sign(L)
            if sagittal:
                U[np.abs(X[:, 0]) < 1e-9, 0] = 0.0
            U = U / np.maximum(np.linalg.norm(U, axis=1, keepdims=True), 1e-12)
        far = X + width * U
        dev = float(np.linalg.norm(far - ideal, axis=1).mean())
        sd = float(body.signed_distance(np.r_[far, X + 0.5 * width * U]).min())
        key = (sd < 0.005, dev if sd >= 0.005 else -sd)
        if best_key is None or key < best_key:
            best, best_key = U, key
    return best


def band(d: Draft, t: Tube, chain: list[Edge], width: float, key: str, label: str, closed: bool,
         panel_id: str | None = None, end_keys: tuple[str, str] | None = None, far_key: str | None = None,
         sagittal_ends: bool = False) -> Seam:
    """A band along a chain (increasing theta): ``width`` > 0 above it (along the surface), < 0 below.

    A band rising from the chain (collars, waistbands) is a :class:`RuledBand` (developable: a cone or a
    cylinder fitted to the surface above the chain); a band hanging below (hem bands) lies on ``t``.
    ``end_keys`` / ``far_key`` name the end and far seams (default ``{key}_end``, ``{key}_end1``,
    ``{key}_far``); ``sagittal_ends`` puts the end seams exactly on the plane x = 0 (mirrored halves).
    """
    P = np.concatenate([_ep(e, t)[:-1] for e in chain] + [_ep(chain[-1], t)[-1:]])
    xs = [(e.seam.xyz[::-1] if e.reverse else e.seam.xyz) for e in chain]
    X = np.concatenate([x[:-1] for x in xs] + [xs[-1][-1:]])
    hh = P[:, 1]
    if width > 0:
        far = up_along(t, P[:, 0], hh, width, float(hh.max()) + 2.5 * width + 0.05)
    else:
        far = hh + width
    if closed:  # the chain's ends are one point: smooth periodically
        core = far[:-1]
        far = np.convolve(np.r_[core[-1:], core, core[:1]], np.ones(3) / 3, mode="valid")
        far = np.r_[far, far[:1]]
    else:
        far = np.convolve(np.r_[far[:1], far, far[-1:]], np.ones(3) / 3, mode="valid")  # no kinks
    if width > 0:
        ideal = t.eval(P[:, 0], far)
        U = _ruling_dirs(d.body, X, ideal, width, sagittal_ends)
        bs = RuledBand(f"band_{key}", X, U, width)
    else:
        bs = BandSurface(f"band_{key}", t, P, X, far)
    k0 = 0
    for e in chain:  # parameters of the chain seams on the band: (arc length, 0)
        n = e.seam.n
        kn = bs.knots[k0:k0 + n]
        e.seam.params[bs.name] = np.c_[kn[::-1] if e.reverse else kn, np.zeros(n)]
        k0 += n - 1
    S = float(bs.knots[-1])
    k_end0, k_end1 = end_keys or (f"{key}_end", f"{key}_end1")
    top = d.seam(far_key or f"{key}_far", bs, line(0.0, 1.0, S, 1.0))
    e0 = d.seam(k_end0, bs, line(0.0, 0.0, 0.0, 1.0))
    if closed:
        e1 = Seam(e0.key, e0.xyz, {bs.name: e0.params[bs.name] + np.array([S, 0.0])})
    else:
        e1 = d.seam(k_end1, bs, line(S, 0.0, S, 1.0))
    if sagittal_ends:
        for sm in (e0, e1):
            sm.xyz[:, 0] = 0.0
        top.xyz[0, 0] = top.xyz[-1, 0] = 0.0
    edges = [F(e0), F(top), R(e1)] + [_flip(e) for e in reversed(chain)]
    d.add(PanelSpec(panel_id or key, label, bs, edges))
    return top


# ============================================================================ sleeves


@dataclass
class SleeveSpec:
    length: float          # axial end (m from the shoulder joint)
    ease: float = 0.02
    taper: float = 0.0     # extra radius lost per metre towards the hem (fitted)
    flare: float = 0.0     # extra radius gained per metre (bell)
    puff: float = 0.0      # extra radius of a puff over the upper sleeve
    droop: float = 0.6     # share of the extra radius hanging below the arm
    two_piece: bool = False
    cuff: float = 0.0      # cuff width (m)
    cuff_ease: float = 0.012
    folds: int = 0
    fold_depth: float = 0.0


def sleeve(d: Draft, tube: Tube, bod: Bodice, s: SleeveSpec, armhole: list[Seam], n_back: int = 1) -> None:
    """Left sleeve on its own surface, mirrored to the right; ``armhole`` seams: the ``n_back`` back pieces
    (tip -> pit), then the front pieces (pit -> tip)."""
    b = d.body
    # loop with increasing phi: armpit -> back -> tip -> front -> armpit
    backs, fronts = armhole[:n_back], armhole[n_back:]
    pieces = [p.reversed_copy(p.key) for p in reversed(backs)] + [f.reversed_copy(f.key) for f in reversed(fronts)]
    # pieces run: back (pit->tip), then front pieces from tip -> pit
    loop = np.concatenate([p.xyz[:-1] for p in pieces])
    stations = b.arm_t
    A, T = b.arm_r.shape
    tt = stations[:, None]
    base = fitted(b, "arm_r", np.full(A, s.ease))
    # the deltoid region: never thinner than at 6 cm
    k6 = int(np.searchsorted(stations, 0.07))
    base[:k6] = np.maximum(base[:k6], base[k6])
    extra = s.flare * np.clip(tt - 0.1, 0, None) - s.taper * np.clip(tt - 0.1, 0, None)
    puff = s.puff * np.exp(-((tt - 0.10) / 0.07) ** 2)
    r = np.maximum(base + extra + puff, b.dilated("arm_r", 0.006))
    if s.folds and s.fold_depth > 0:
        th = np.arange(T) * TWO_PI / T
        r = r + s.fold_depth * np.clip((tt - 0.04) / 0.15, 0, 1) * 0.5 * (1 - np.cos(s.folds * th))[None, :]
    r = shapes.smooth(r, 1.0, 1.0)
    add = (r - b.arm_r).mean(axis=1)
    c = b.arm_c.copy()
    c[:, 0] += s.droop * np.clip(add - s.ease, 0, None)
    t_end = min(s.length, b.arm_len - 0.005)
    sl = Sleeve("sleeve", loop, b.arm_origin, b.arm_dir, b.arm_e1, b.arm_e2, stations, r, c, t_end)
    # parameters of the armhole seams on the sleeve
    phis = np.r_[sl.loop_phi, sl.loop_phi[0] + TWO_PI]
    k = 0
    cap_edges = []
    for p in pieces:
        m = p.n
        ph = phis[k:k + m]
        orig = [sm for sm in armhole if sm.key == p.key][0]
        orig.params["sleeve"] = np.c_[ph[::-1], np.zeros(m)]  # original orientation is reversed
        cap_edges.append(R(orig))
        k += m - 1
    phi0 = sl.loop_phi[0]
    phi_tip = phis[sum(p.n - 1 for p in pieces[:n_back])]
    tau_c = None
    if s.cuff > 0:
        ta = sl.loop_t
        tau_c = lambda ph: 1.0 - s.cuff / np.maximum(t_end - np.interp(ph, np.r_[sl.loop_phi, phi0 + TWO_PI],
                                                                          np.r_[ta, ta[0]]), 0.05)
    hem_tau = (lambda ph: tau_c(ph)) if tau_c else (lambda ph: np.ones_like(ph))
    ua_top = float(hem_tau(np.array([phi0]))[0])
    ua = d.seam("ua_L", sl, line(phi0 + TWO_PI, 0.0, phi0 + TWO_PI, ua_top))
    ua0 = ua.alias(sl, (-TWO_PI, 0.0))
    label = "sleeve"
    if s.two_piece:
        top_tau = float(hem_tau(np.array([phi_tip]))[0])
        st = d.seam("stop_L", sl, line(phi_tip, 0.0, phi_tip, top_tau))
        hb = d.seam("shem_b_L", sl, lambda u: (phi0 + (phi_tip - phi0) * u, hem_tau(phi0 + (phi_tip - phi0) * u)))
        hf = d.seam("shem_f_L", sl, lambda u: (phi_tip + (phi0 + TWO_PI - phi_tip) * u,
                                                hem_tau(phi_tip + (phi0 + TWO_PI - phi_tip) * u)))
        mb = d.add(PanelSpec("sleeve_back_L", label, sl, cap_edges[:n_back] + [F(st), R(hb), R(ua0)]))
        mf = d.add(PanelSpec("sleeve_front_L", label, sl, cap_edges[n_back:] + [F(ua), R(hf), R(st)]))
        hems = [hb, hf]
        made = [mb, mf]
    else:
        hm = d.seam("shem_L", sl, lambda u: (phi0 + TWO_PI * u, hem_tau(phi0 + TWO_PI * u)))
        ms = d.add(PanelSpec("sleeve_L", label, sl, cap_edges + [F(ua), R(hm), R(ua0)]))
        hems = [hm]
        made = [ms]
    cuffm = None
    if s.cuff > 0:
        # cuff on a slightly tighter copy? same surface keeps the seam exact
        far = d.seam("cuff_far_L", sl, lambda u: (phi0 + TWO_PI * u, np.ones_like(u)))
        ce = d.seam("cuff_end_L", sl, line(phi0, float(hem_tau(np.array([phi0]))[0]), phi0, 1.0))
        ce1 = ce.alias(sl, (TWO_PI, 0.0))
        cuffm = d.add(PanelSpec("cuff_L", "cuff", sl, [F(ce), F(far), R(ce1)] + [R(h) for h in reversed(hems)]))
        made.append(cuffm)
    # mirror everything to the right arm
    for m in made:
        keymap = {k: _rkey(k) for k, _ in m.usages}
        d.add_mirror(m, _rkey(m.spec.id), keymap)


def _rkey(k: str) -> str:
    if k.endswith("_L"):
        return k[:-2] + "_R"
    if "_L" in k:
        return k.replace("_L", "_R")
    return k + "_R"


# ============================================================================ collars


def neckband(d: Draft, t: Tube, chain: list[Edge], width: float, label: str = "collar") -> Seam:
    """Band around the neck (rib collar, stand collar) rising ``width`` along the surface."""
    return band(d, t, chain, width, "collar", label, True)


# ============================================================================ trousers


@dataclass
class PantsSpec:
    waist: float
    hem: float
    ease_hip: float = 0.012
    ease_leg: float = 0.02
    slope: float = 0.08          # how fast the leg may narrow downwards (0 = straight from the thigh)
    flare: float = 0.0           # widening below the knee
    waistband: float = 0.04
    cuff: float = 0.0
    crotch_drop_max: float = 0.16
    crotch_clearance: float = 0.004
    pockets: bool = False        # patch pockets on the back legs
    inseam_pockets: bool = False  # pocket bags in the outseams
    smooth_rows: float = 7.0


def crotch_height(body: Body, s: PantsSpec) -> float:
    """The trousers' crotch point: the highest height below the body's crotch where the thighs dilated by
    ``s.crotch_clearance`` no longer reach the sagittal plane (at most ``s.crotch_drop_max`` below it)."""
    hs = body.heights
    tight = body.dilated("leg_r", s.crotch_clearance)
    xt = (body.leg_c[:, 0][:, None] + tight * np.sin(body.thetas)[None, :]).min(axis=1)
    zone = np.flatnonzero((hs < body.y_crotch) & (hs > body.y_crotch - s.crotch_drop_max) & (xt < 0.0))
    if len(zone) == 0:
        return body.y_crotch - 0.02
    return float(min(hs[zone.min()], body.y_crotch - 0.02))


def leg_tube(body: Body, s: PantsSpec) -> Tube:
    hs = body.heights
    marks = [(0.0, s.ease_leg), (body.y_knee, s.ease_leg), (body.y_crotch - 0.05, s.ease_leg * 0.8 + 0.004),
             (body.y_crotch, s.ease_hip), (body.y_waist, s.ease_hip * 0.8), (body.y_head_top, 0.006)]
    mh, me = zip(*marks)
    r = fitted(body, "leg_r", np.interp(hs, mh, me))
    row = body.row
    crotch = row(body.y_crotch - 0.03)
    bottom = row(max(s.hem - 0.02, 0.0))
    r = shapes.hang(r, crotch, bottom, s.slope, DH)
    if s.flare > 0:
        r = shapes.flare(r, row(body.y_knee), bottom, s.flare, DH)
    r = shapes.smooth(r, s.smooth_rows, 1.5)
    r = np.maximum(r, body.dilated("leg_r", 0.0045))
    r = shapes.smooth(r, 2.0, 0.8)
    r = np.maximum(r, body.dilated("leg_r", 0.0045))
    # The crotch. Where the thighs touch (below the body's crotch) the two legs' cloth cannot pass between
    # them: each leg's section is closed by the sagittal plane there (the wall, a seam line on x = 0). At
    # the inner side the cloth hugs the thigh at ``crotch_clearance`` (the ease grows away from it), so the
    # wall shrinks continuously to the crotch point where the thighs have separated by twice that: the
    # crotch seam ends in a round U instead of a long fork. Below it the cloth keeps off the plane by half
    # of the thigh's remaining gap.
    th = body.thetas
    sn = np.sin(th)
    cx = body.leg_c[:, 0]
    tight = body.dilated("leg_r", s.crotch_clearance)
    xt = (cx[:, None] + tight * sn[None, :]).min(axis=1)  # innermost x of the tight section per row
    h_c = crotch_height(body, s)
    w = np.clip((body.y_crotch + 0.02 - hs) / 0.03, 0.0, 1.0) * np.clip((hs - (h_c - 0.12)) / 0.06, 0.0, 1.0)
    w = smoothstep(w)
    inner = np.clip(-sn, 0.0, None)  # 1 at the innermost direction, 0 on the front/back/outer half
    hug = tight + 0.06 * (1.0 - inner)[None, :] ** 1.5
    r = np.where(sn[None, :] < 0, np.minimum(r, hug + (1.0 - w)[:, None] * 1.0), r)
    gap = 0.5 * np.clip(xt, 0.0, None)
    rows = hs < h_c
    neg = sn < -1e-6
    lim = np.where(neg[None, :], (gap[:, None] - cx[:, None]) / np.where(neg, sn, -1.0)[None, :], np.inf)
    r = np.where(rows[:, None] & neg[None, :], np.minimum(r, np.maximum(lim, 0.01)), r)
    return Tube("leg", r, body.leg_c[:, 0], body.leg_c[:, 1], hs[0], DH, clip_sagittal=True)


def pants(d: Draft, s: PantsSpec) -> dict[str, object]:
    b = d.body
    t = leg_tube(b, s)
    hh = np.arange(s.hem, s.waist + s.waistband + 0.03, 0.0025)
    tf, tb = t.wall(hh)
    has = (tb - tf) > TWO_PI - 1e-9 - 0.0  # placeholder
    # wall length per height (angles between tf and tb going through the -x side)
    wall_len = (tf + TWO_PI) - tb  # >0 where a wall exists: tf+2pi is the front end, tb the back end
    exist = wall_len > 1e-4
    if not exist.any():
        raise DraftError("trousers: the leg surface never meets the sagittal plane")
    # the crotch point: the lowest height of a contiguous wall up to the waist
    k = len(hh) - 1
    while k > 0 and exist[k - 1]:
        k -= 1
    h_i = float(hh[k])
    th_i = 0.5 * (tf[k] + tb[k] - TWO_PI)
    del has
    up = hh >= h_i
    f_front = lambda h: np.interp(h, hh[up], np.r_[th_i, tf[up][1:]])
    f_back = lambda h: np.interp(h, hh[up], np.r_[th_i + TWO_PI, tb[up][1:]])
    # inseam: straight down the inner side, blending into the crotch point over 8 cm
    f_in = lambda h: -HALF + (th_i + HALF) * smoothstep(1.0 - (h_i - np.asarray(h, float)) / 0.08)
    hw, hem = s.waist, s.hem
    out = d.seam("outseam", t, line(HALF, hem, HALF, hw))
    wf = d.seam("pwaist_f", t, lambda u: (HALF + (f_front(hw) - HALF) * u, np.full_like(u, hw)))
    wb = d.seam("pwaist_b", t, lambda u: (HALF + (f_back(hw) - HALF) * u, np.full_like(u, hw)))
    cf = d.seam("cf", t, lambda u: (f_front(hw - (hw - h_i) * u), hw - (hw - h_i) * u))
    cb = d.seam("cbk", t, lambda u: (f_back(hw - (hw - h_i) * u), hw - (hw - h_i) * u))
    for sm in (cf, cb):
        sm.xyz[:, 0] = 0.0
    ins = d.seam("ins_L", t, lambda u: (f_in(h_i - (h_i - hem) * u), h_i - (h_i - hem) * u))
    ins.xyz[0] = cf.xyz[-1]
    cb.xyz[-1] = cf.xyz[-1]
    th_hem = float(f_in(hem))
    hf = d.seam("phem_f_L", t, line(th_hem, hem, HALF, hem))
    hb = d.seam("phem_b_L", t, line(HALF, hem, th_hem + TWO_PI, hem))
    insb = ins.alias(t, (TWO_PI, 0.0))
    out_f, out_b = [F(out)], [R(out)]
    bags = None
    if s.inseam_pockets:  # pocket bags in the outseam below the waist, lying inside the front leg
        h_top = hw - 0.05
        h_bot = h_top - 0.16
        if h_bot > max(h_i, hem) + 0.05:
            from garmage.synthetic.extras import split_seam

            o1, oa, ob, o2 = split_seam(d, t, out, h_top, h_bot, "outseam")
            out_f, out_b = [F(o1), F(oa), F(o2)], [R(o2), R(ob), R(o1)]
            bags = (oa, ob)
    mf = d.add(PanelSpec("pant_front_L", "skirt_pant_front", t, [F(hf)] + out_f + [F(wf), F(cf), F(ins)]))
    inner, pk = [], None
    if s.pockets:  # a patch pocket on the seat of each back leg
        from garmage.synthetic.extras import pocket_seam

        h_top = hw - 0.05
        h_bot = h_top - 0.14
        c_b = float(f_back(h_bot))
        r = float(t.radius(np.array([HALF + 1.0]), np.array([h_top]))[0])
        w = 0.065 / max(r, 0.05)
        c = HALF + 0.55 * (c_b - HALF)
        if h_bot > max(h_i, hem) + 0.04 and HALF + 0.15 < c - w and c + w < c_b - 0.2:
            pk = pocket_seam(d, t, "pocket_L", c - w, c + w, h_top, h_bot)
            inner.append(pk)
    mb = d.add(PanelSpec("pant_back_L", "skirt_pant_back", t, [F(hb), R(insb), R(cb), R(wb)] + out_b,
                         interior=inner))
    made = [mf, mb]
    if bags is not None:
        from garmage.synthetic.extras import inseam_pocket

        r = float(t.radius(np.array([HALF]), np.array([hw - 0.1]))[0])
        made += inseam_pocket(d, t, bags[0], bags[1], -1.0, 0.11 / max(r, 0.08), "pocket_in_L")
    if pk is not None:
        from garmage.synthetic.extras import patch_pocket

        made.append(patch_pocket(d, t, pk, "pocket_L"))
    if s.waistband > 0:  # a developable band from centre front round the side to centre back
        band(d, t, [R(wf), F(wb)], s.waistband, "pwb", "waist", False, panel_id="waistband_L",
             end_keys=("pwb_cf", "pwb_cb"), far_key="pwb_top_L", sagittal_ends=True)
        made.append(d.meshes[-1])
    if s.cuff > 0:
        h2 = hem - s.cuff
        cfl = d.seam("pcuff_f_L", t, line(float(f_in(h2)), h2, HALF, h2))
        cbl = d.seam("pcuff_b_L", t, line(HALF, h2, float(f_in(h2)) + TWO_PI, h2))
        co = d.seam("pcuff_out_L", t, line(HALF, h2, HALF, hem))
        ci = d.seam("pcuff_in_L", t, lambda u: (f_in(hem - (hem - h2) * u), hem - (hem - h2) * u))
        made.append(d.add(PanelSpec("cuff_f_L", "cuff", t, [F(cfl), F(co), R(hf), F(ci)])))
        made.append(d.add(PanelSpec("cuff_b_L", "cuff", t, [F(cbl), R(ci.alias(t, (TWO_PI, 0.0))), R(hb), R(co)])))
    for m in made:
        keymap = {}
        for k2, _ in m.usages:
            keymap[k2] = k2 if k2 in ("cf", "cbk", "pwb_cf", "pwb_cb") else _rkey(k2)
        d.add_mirror(m, _rkey(m.spec.id), keymap)
    return {"tube": t, "crotch": h_i}
