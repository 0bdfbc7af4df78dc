"""Point stitches -> curve-to-curve seams, and the seam-aware resampling of every outline (paper §5.3).

Locating. Each stitch end (a 2D point of a panel in its pattern frame, e.g. decoded from the Garmage's
panel–pixel stitches) is projected onto the nearest fine point of that panel's vectorised loops
(:class:`~garmage.postprocess.vectorize.Loop`), giving ``(loop, s)`` with ``s`` the loop arc length; ends
farther than ``max_dist`` from every loop are dropped.

Clustering rule (one seam = a run of stitches that advance together on both sides). Stitches are grouped
by the unordered pair of loops they join (a dart or a same-loop seam has both ends on one loop; its ends are
ordered by ``s``). In a group, stitches sorted by ``s_a`` are chained while consecutive ones are at most
``gap`` apart on side A *and* on side B (B measured cyclically) and B keeps one direction (steps of zero
are gathers, allowed: many-to-one); ``gap = gap_factor`` times the group's median A step (3.5: two
missing stitches in a row still chain), at least ``min_gap``. The first and last chains join across the
loop start when they meet there. A chain of at least ``min_stitches`` stitches is a seam ``A[a0, a1] <-> B[b0, b1]`` (``a0 < a1``; ``b1 < b0`` = reversed
orientation), mapping A to B linearly in arc length. Seam ends within ``snap`` of a loop corner are moved
onto it.

Overlaps. A stretch of outline belongs to at most one seam side: seams are accepted longest first (most
stitches), and a later seam is trimmed to the longest part of its parameter range that is free on both
sides (dropped when under ``min_gap``). Multi-layer seams (three panels on one edge) therefore keep only
their strongest pair.

Resampling. Every seam is split into sub-seams at the corners of both of its sides (a corner of one side
maps to the other through the seam; corners within ``snap`` of each other in seam parameter are one break,
each side keeping its own corner), so each sub-seam joins one curve piece to one curve piece — what a
GarmentCode edge stitch is. Sub-seam ``k`` gets ``n = max(1, round(max(L_a, L_b) / d))`` segments on *both*
sides (``d`` the particle distance); free outline stretches between seams are split at their corners and
get ``max(1, round(L / d))``. Points are placed at equal arc-length steps along the B-spline curves, so both
sides of a sub-seam have ``n + 1`` points and point ``k`` of one is stitched to point ``k`` of the other
(or ``n - k`` when reversed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from garmage.postprocess.vectorize import Loop


@dataclass(frozen=True)
class SeamSide:
    """One side of a seam: ``panel``, ``loop`` and the loop arc-length range traversed from ``start`` to ``end``
    (unwrapped: values may exceed the loop length; ``end < start`` means against the loop direction)."""

    panel: int
    loop: int
    start: float
    end: float

    def at(self, t: np.ndarray | float) -> np.ndarray | float:
        return self.start + np.asarray(t) * (self.end - self.start)

    @property
    def length(self) -> float:
        return abs(self.end - self.start)


@dataclass(frozen=True)
class Seam:
    """A curve-to-curve seam; ``a.start < a.end`` always. ``n_stitches``: point stitches it was built from."""

    a: SeamSide
    b: SeamSide
    n_stitches: int

    @property
    def reversed(self) -> bool:
        return self.b.end < self.b.start

    def trimmed(self, t0: float, t1: float) -> "Seam":
        a = SeamSide(self.a.panel, self.a.loop, float(self.a.at(t0)), float(self.a.at(t1)))
        b = SeamSide(self.b.panel, self.b.loop, float(self.b.at(t0)), float(self.b.at(t1)))
        return Seam(a, b, self.n_stitches)


def locate_ends(panel: np.ndarray, uv: np.ndarray, loops: list[list[Loop]], max_dist) -> tuple[
        np.ndarray, np.ndarray, np.ndarray]:
    """Project stitch ends onto their panels' loops.

    Parameters
    ----------
    panel : (M, 2) int
        Panel of each end.
    uv : (M, 2, 2) float
        Pattern-frame position of each end (metres).
    loops : list (per panel) of list of Loop
    max_dist : float or (n_panels,) float
        Ends farther than this (m) from every loop of their panel are not located.

    Returns
    -------
    loop : (M, 2) int64, s : (M, 2) float64, ok : (M, 2) bool
    """
    from scipy.spatial import cKDTree

    M = len(panel)
    lp = np.full((M, 2), -1, np.int64)
    s = np.zeros((M, 2))
    ok = np.zeros((M, 2), bool)
    for i in np.unique(panel):
        if i < 0 or i >= len(loops) or not loops[i]:
            continue
        pts, ss, ll = [], [], []
        for li, L in enumerate(loops[i]):
            p, q = L.fine()
            pts.append(p)
            ss.append(q)
            ll.append(np.full(len(p), li))
        pts, ss, ll = np.concatenate(pts), np.concatenate(ss), np.concatenate(ll)
        sel = panel == i
        d, k = cKDTree(pts).query(uv[sel])
        md = float(np.asarray(max_dist)[i]) if np.ndim(max_dist) else float(max_dist)
        lp[sel], s[sel], ok[sel] = ll[k], ss[k], d <= md
    return lp, s, ok


def _wrap(x: np.ndarray, L: float) -> np.ndarray:
    """Cyclic difference in ``(-L/2, L/2]``."""
    return x - L * np.round(x / L)


def cluster_seams(panel: np.ndarray, loop: np.ndarray, s: np.ndarray, lengths: dict[tuple[int, int], float], *,
                  min_gap: float, gap_factor: float = 3.5, min_stitches: int = 2) -> list[Seam]:
    """Cluster located point stitches into seams (rule: module docstring).

    Parameters
    ----------
    panel, loop : (M, 2) int
    s : (M, 2) float
        Loop arc length of each end.
    lengths : dict
        ``(panel, loop) -> loop length``.
    min_gap : float
        Smallest chaining gap (m).
    """
    key_a = panel * 1000 + loop  # (M, 2): loops are few per panel
    swap = (key_a[:, 0] > key_a[:, 1]) | ((key_a[:, 0] == key_a[:, 1]) & (s[:, 0] > s[:, 1]))
    P = np.where(swap[:, None], panel[:, ::-1], panel)
    Lp = np.where(swap[:, None], loop[:, ::-1], loop)
    S = np.where(swap[:, None], s[:, ::-1], s)
    seams: list[Seam] = []
    groups: dict[tuple[int, int, int, int], list[int]] = {}
    for m, (pa, la, pb, lb) in enumerate(np.c_[P[:, 0], Lp[:, 0], P[:, 1], Lp[:, 1]].tolist()):
        groups.setdefault((pa, la, pb, lb), []).append(m)
    for (pa, la, pb, lb), idx in groups.items():
        if len(idx) < min_stitches:
            continue
        La, Lb = lengths[(pa, la)], lengths[(pb, lb)]
        idx = np.asarray(idx)
        order = np.argsort(S[idx, 0], kind="stable")
        sa, sb = S[idx[order], 0], S[idx[order], 1]
        da = np.diff(sa)
        pos = da[da > 1e-9]
        gap = max(min_gap, gap_factor * float(np.median(pos))) if len(pos) else min_gap
        chains: list[list[int]] = [[0]]
        dirs: list[int] = [0]
        for k in range(1, len(sa)):
            db = float(_wrap(sb[k] - sb[k - 1], Lb))
            sg = 0 if abs(db) <= 1e-9 else (1 if db > 0 else -1)
            if sa[k] - sa[k - 1] <= gap and abs(db) <= gap and (sg == 0 or dirs[-1] == 0 or sg == dirs[-1]):
                chains[-1].append(k)
                if dirs[-1] == 0:
                    dirs[-1] = sg
            else:
                chains.append([k])
                dirs.append(0)
        # join across the loop start
        if len(chains) > 1:
            f, l = chains[0], chains[-1]
            db = float(_wrap(sb[f[0]] - sb[l[-1]], Lb))
            sg = 0 if abs(db) <= 1e-9 else (1 if db > 0 else -1)
            if (sa[f[0]] + La - sa[l[-1]] <= gap and abs(db) <= gap
                    and (sg == 0 or dirs[0] == 0 or dirs[-1] == 0 or dirs[0] == dirs[-1] == sg)):
                chains[0] = l + f
                dirs[0] = dirs[0] or dirs[-1]
                chains.pop()
                dirs.pop()
        for ch in chains:
            if len(ch) < min_stitches:
                continue
            a_un = sa[ch].copy()
            a_un[1:] = a_un[0] + np.cumsum(np.mod(np.diff(a_un), La))  # unwrap across the loop start
            b_un = sb[ch[0]] + np.r_[0.0, np.cumsum(_wrap(np.diff(sb[ch]), Lb))]
            if a_un[-1] - a_un[0] <= 1e-9 or abs(b_un[-1] - b_un[0]) <= 1e-9:
                continue
            seams.append(Seam(SeamSide(pa, la, float(a_un[0]), float(a_un[-1])),
                              SeamSide(pb, lb, float(b_un[0]), float(b_un[-1])), len(ch)))
    return seams


def snap_to_corners(seams: list[Seam], corners: dict[tuple[int, int], np.ndarray],
                    lengths: dict[tuple[int, int], float], tol: float) -> list[Seam]:
    """Move seam ends within ``tol`` (m, arc length) of a corner of their loop onto it."""

    def snap(side: SeamSide) -> SeamSide:
        c = corners.get((side.panel, side.loop))
        L = lengths[(side.panel, side.loop)]
        vals = []
        for x in (side.start, side.end):
            if c is not None and len(c):
                d = _wrap(c - x, L)
                k = int(np.argmin(np.abs(d)))
                if abs(d[k]) <= tol:
                    x = x + float(d[k])
            vals.append(x)
        return SeamSide(side.panel, side.loop, vals[0], vals[1])

    out = []
    for sm in seams:
        a, b = snap(sm.a), snap(sm.b)
        if a.end - a.start > 1e-9 and abs(b.end - b.start) > 1e-9:
            out.append(Seam(a, b, sm.n_stitches))
    return out


def _forbidden(side: SeamSide, taken: list[tuple[float, float]], L: float) -> list[tuple[float, float]]:
    """Seam-parameter intervals ``t`` in [0, 1] where ``side`` overlaps an interval of ``taken`` (loop units)."""
    out = []
    d = side.end - side.start
    for lo, hi in taken:
        for shift in (-2 * L, -L, 0.0, L, 2 * L):
            t0, t1 = (lo + shift - side.start) / d, (hi + shift - side.start) / d
            t0, t1 = min(t0, t1), max(t0, t1)
            if t1 > 0 and t0 < 1:
                out.append((max(t0, 0.0), min(t1, 1.0)))
    return out


def resolve_overlaps(seams: list[Seam], lengths: dict[tuple[int, int], float], min_len: float) -> list[Seam]:
    """Give each outline stretch to at most one seam side (rule: module docstring)."""
    taken: dict[tuple[int, int], list[tuple[float, float]]] = {}
    out = []
    for sm in sorted(seams, key=lambda x: (-x.n_stitches, -x.a.length)):
        forb = []
        for side in (sm.a, sm.b):
            forb += _forbidden(side, taken.get((side.panel, side.loop), []), lengths[(side.panel, side.loop)])
        if (sm.a.panel, sm.a.loop) == (sm.b.panel, sm.b.loop):  # a dart: its sides must not overlap
            L = lengths[(sm.a.panel, sm.a.loop)]
            forb += _forbidden(sm.b, [(sm.a.start, sm.a.end)], L)
        eps = 1e-9
        free, t = [], 0.0
        for t0, t1 in sorted(forb):
            if t0 > t + eps:
                free.append((t, t0))
            t = max(t, t1)
        if t < 1.0 - eps:
            free.append((t, 1.0))
        if not free:
            continue
        t0, t1 = max(free, key=lambda x: x[1] - x[0])
        if (t1 - t0) * min(sm.a.length, sm.b.length) < min_len:
            continue
        sm = sm.trimmed(t0, t1) if (t0, t1) != (0.0, 1.0) else sm
        for side in (sm.a, sm.b):
            taken.setdefault((side.panel, side.loop), []).append((min(side.start, side.end),
                                                                   max(side.start, side.end)))
        out.append(sm)
    return out


@dataclass(frozen=True)
class Piece:
    """A stretch of one loop from ``lo`` to ``hi`` (loop arc length, ``lo < hi``, unwrapped) with ``n`` segments.

    ``seam``: ``(seam index, sub-seam index, side 0/1)`` or None for a free piece; ``vertices (n + 1,)``: the
    panel-local vertex indices of its points in loop order (the last is the next piece's first).
    """

    panel: int
    loop: int
    lo: float
    hi: float
    n: int
    seam: tuple[int, int, int] | None
    vertices: np.ndarray


@dataclass(frozen=True)
class Resampled:
    """Seam-aware boundary of every panel.

    boundary : list (per panel) of list of (n_l, 2) float64 — loop points in loop order (outer first)
    pieces : list of Piece
    stitches : (m, 2, 2) int64 — ``(panel, vertex)`` pairs, vertex = index into the panel's concatenated loops
    sub_seams : list of (Seam, [(a_lo, a_hi, b_lo, b_hi)]) — each seam's sub-seam breaks per side
    """

    boundary: list[list[np.ndarray]]
    pieces: list[Piece]
    stitches: np.ndarray
    sub_seams: list[tuple[Seam, list[tuple[float, float, float, float]]]]


def _sub_seam_breaks(sm: Seam, loops: list[list[Loop]], tol: float) -> list[tuple[float, float]]:
    """``[(a_k, b_k)]`` break params (both sides) of a seam at the corners of either side (module doc)."""
    cand: list[tuple[float, float | None, float | None]] = []  # (t, a exact, b exact)
    for side, which in ((sm.a, 0), (sm.b, 1)):
        L = loops[side.panel][side.loop]
        Ls = L.length
        c = L.corner_params()
        d = side.end - side.start
        lo, hi = min(side.start, side.end), max(side.start, side.end)
        for shift in (-Ls, 0.0, Ls, 2 * Ls):
            x = c + shift
            x = x[(x > lo) & (x < hi)]
            for v in x.tolist():
                t = (v - side.start) / d
                cand.append((t, v, None) if which == 0 else (t, None, v))
    brk = [(0.0, sm.a.start, sm.b.start)]
    for t, av, bv in sorted(cand, key=lambda c: c[0]):     # by t only (a/b exact may be None)
        tl = tol / max(sm.a.length, sm.b.length, 1e-12)
        if t < tl or t > 1.0 - tl:
            continue  # merged into a seam end
        if t - brk[-1][0] < tl:
            pt, pa, pb = brk[-1]
            brk[-1] = (pt, av if av is not None else pa, bv if bv is not None else pb)
            continue
        brk.append((t, av if av is not None else float(sm.a.at(t)), bv if bv is not None else float(sm.b.at(t))))
    brk.append((1.0, sm.a.end, sm.b.end))
    return [(a, b) for _, a, b in brk]


def resample_boundary(loops: list[list[Loop]], seams: list[Seam], particle_distance: float, *,
                      snap: float) -> Resampled:
    """Seam-aware resampling of every loop at ``particle_distance`` (rule: module docstring)."""
    d = float(particle_distance)
    occupied: dict[tuple[int, int], list[tuple[float, float, tuple[int, int, int], int]]] = {}
    sub_info = []
    for si, sm in enumerate(seams):
        br = _sub_seam_breaks(sm, loops, snap)
        subs = []
        for k in range(len(br) - 1):
            (a0, b0), (a1, b1) = br[k], br[k + 1]
            n = max(1, int(round(max(abs(a1 - a0), abs(b1 - b0)) / d)))
            subs.append((a0, a1, b0, b1))
            occupied.setdefault((sm.a.panel, sm.a.loop), []).append((a0, a1, (si, k, 0), n))
            occupied.setdefault((sm.b.panel, sm.b.loop), []).append((min(b0, b1), max(b0, b1), (si, k, 1), n))
        sub_info.append((sm, subs))
    boundary: list[list[np.ndarray]] = []
    pieces: list[Piece] = []
    ends: dict[tuple[int, int, int], np.ndarray] = {}
    for pi, pl in enumerate(loops):
        pts_panel = []
        base = 0
        for li, L in enumerate(pl):
            Ls = L.length
            occ = sorted(((lo % Ls, lo % Ls + (hi - lo), tag, n) for lo, hi, tag, n in occupied.get((pi, li), [])),
                         key=lambda x: x[0])
            corners = L.corner_params()
            plan: list[tuple[float, float, tuple[int, int, int] | None, int]] = []
            if not occ:
                c = np.r_[corners, corners[0] + Ls] if len(corners) else np.array([0.0, Ls])
                for lo, hi in zip(c[:-1], c[1:]):
                    plan.append((lo, hi, None, max(1, int(round((hi - lo) / d)))))
            else:
                for k, (lo, hi, tag, n) in enumerate(occ):
                    plan.append((lo, hi, tag, n))
                    nlo = occ[(k + 1) % len(occ)][0] + (Ls if k + 1 == len(occ) else 0.0)
                    if nlo - hi > 1e-9:
                        cs = np.concatenate([corners + sh for sh in (0.0, Ls, 2 * Ls)])
                        cs = np.sort(cs[(cs > hi + 1e-9) & (cs < nlo - 1e-9)])
                        edges = np.r_[hi, cs, nlo]
                        for a, b in zip(edges[:-1], edges[1:]):
                            plan.append((a, b, None, max(1, int(round((b - a) / d)))))
            total = sum(p[3] for p in plan)
            while total < 3:  # a loop needs a polygon
                k = int(np.argmax([p[1] - p[0] for p in plan]))
                lo, hi, tag, n = plan[k]
                plan[k] = (lo, hi, tag, n + 1)
                total += 1
            params, start = [], 0
            for lo, hi, tag, n in plan:
                params.append(lo + (hi - lo) * np.arange(n) / n)
                vid = base + (start + np.arange(n + 1)) % total
                pieces.append(Piece(pi, li, lo, hi, n, tag, vid))
                if tag is not None:
                    ends[tag] = vid
                start += n
            pts_panel.append(L.at(np.concatenate(params)))
            base += total
        boundary.append(pts_panel)
    st = []
    for si, (sm, subs) in enumerate(sub_info):
        for k in range(len(subs)):
            va, vb = ends.get((si, k, 0)), ends.get((si, k, 1))
            if va is None or vb is None or len(va) != len(vb):
                continue
            if subs[k][3] < subs[k][2]:  # B runs against its loop direction
                vb = vb[::-1]
            st.append(np.stack([np.stack([np.full(len(va), sm.a.panel), va], 1),
                                np.stack([np.full(len(vb), sm.b.panel), vb], 1)], 1))
    from garmage.garment import dedupe_stitches

    stitches = dedupe_stitches(np.concatenate(st)) if st else np.zeros((0, 2, 2), np.int64)
    return Resampled(boundary, pieces, stitches, sub_info)
