"""Parametric cloth surfaces the panels are cut from.

Every surface maps a parameter pair ``(a, b)`` to 3D (vectorised, ``eval(a, b) -> (n, 3)``):

* :class:`Tube` — a generalised cylinder around a vertical centre line: ``a = theta`` (0 = front, +pi/2 =
  +x), ``b = h`` (height). Cross-sections come from a radius table ``r[h, theta]`` (body extent + ease +
  silhouette + folds). With ``clip_sagittal`` the section is closed by the plane x = 0 (a trouser leg's
  half of the hips).
* :class:`Sleeve` — a tube around the fitted arm axis whose end at ``tau = 0`` is a given closed 3D loop
  (the bodice armhole), blended into the arm tube over the sleeve cap: ``a = phi`` around the axis
  (0 = underarm), ``b = tau`` in [0, 1] from the armhole to the sleeve hem.
* :class:`Offset` — a base surface pushed along its normal by a bump that vanishes on a panel's stitched
  edge (patch pockets, lapels lying on the front).
"""

from __future__ import annotations

import numpy as np

from garmage.synthetic.body import bilinear_periodic


class Surface:
    name = "surface"
    #: Period of the ``a`` parameter (None = not periodic).
    period: float | None = None

    def eval(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def normal(self, a: np.ndarray, b: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        pa = self.eval(a + eps, b) - self.eval(a - eps, b)
        pb = self.eval(a, b + eps) - self.eval(a, b - eps)
        n = np.cross(pa, pb)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)


class Tube(Surface):
    """Generalised cylinder ``(theta, h) -> (cx + r sin theta, h, cz + r cos theta)``."""

    period = 2 * np.pi

    def __init__(self, name: str, r: np.ndarray, cx: np.ndarray, cz: np.ndarray, h0: float, dh: float,
                 clip_sagittal: bool = False) -> None:
        self.name = name
        self.r = np.ascontiguousarray(r, np.float64)
        self.cx = np.asarray(cx, np.float64)
        self.cz = np.asarray(cz, np.float64)
        self.h0, self.dh = float(h0), float(dh)
        self.clip = clip_sagittal
        self.heights = self.h0 + self.dh * np.arange(len(self.cz))
        #: A clipped tube is charted on its unclipped twin (a regular map everywhere).
        self.chart_surface = Tube(name, r, cx, cz, h0, dh) if clip_sagittal else None

    def center(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.interp(h, self.heights, self.cx), np.interp(h, self.heights, self.cz)

    def radius(self, theta: np.ndarray, h: np.ndarray) -> np.ndarray:
        r = bilinear_periodic(self.r, self.h0, self.dh, theta, h)
        if self.clip:
            cx, _ = self.center(h)
            s = np.sin(theta)
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where((s < -1e-9) & (cx > 1e-7), -cx / s, np.inf)
            r = np.minimum(r, np.maximum(lim, 0.0))
        return r

    def eval(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        r = self.radius(a, b)
        cx, cz = self.center(b)
        x = cx + r * np.sin(a)
        if self.clip:
            x = np.maximum(x, 0.0)
        return np.stack([x, b, cz + r * np.cos(a)], axis=-1)

    def wall(self, h: np.ndarray, n: int = 720) -> tuple[np.ndarray, np.ndarray]:
        """For a clipped tube: front and back angles where the section leaves the plane x = 0.

        Returns ``(theta_front, theta_back)`` per height, ``theta_front`` in (-pi, 0], ``theta_back`` in
        [pi, 2 pi); where the section does not touch the plane both are the innermost direction.
        """
        h = np.atleast_1d(np.asarray(h, np.float64))
        th = np.linspace(np.pi + 1e-7, 2 * np.pi - 1e-7, n)  # the -x half, from back (pi) through -x (1.5 pi) to front
        tf = np.zeros(len(h))
        tb = np.zeros(len(h))
        refine = []
        for k, hk in enumerate(h):
            raw = bilinear_periodic(self.r, self.h0, self.dh, th, np.full(n, hk))
            cx, _ = self.center(hk)
            if cx <= 1e-7:  # centre on the plane: the half section's wall ends are straight front/back
                tb[k], tf[k] = np.pi, 2 * np.pi
                continue
            s = np.sin(th)
            lim = np.where(s < -1e-9, -cx / np.minimum(s, -1e-9), 10.0)
            on = raw >= lim
            if on.any():
                idx = np.flatnonzero(on)
                i0, i1 = idx[0], idx[-1]
                # refine the crossings by bisection (the limit -cx / sin grows without bound towards the
                # front and back, so linear interpolation between samples misplaces them)
                tb[k] = th[0]
                tf[k] = th[-1]
                if i0 > 0:
                    refine.append((k, 1, th[i0 - 1], th[i0], hk, cx))
                if i1 < n - 1:
                    refine.append((k, 0, th[i1 + 1], th[i1], hk, cx))
            else:
                x = cx + raw * s
                j = int(np.argmin(x))
                tb[k] = tf[k] = th[j]
        if refine:
            k, which, off, on, hk, cx = (np.array(c) for c in zip(*refine))
            ang = self._bisect(off.astype(float), on.astype(float), hk, cx)
            tb[k[which == 1]] = ang[which == 1]
            tf[k[which == 0]] = ang[which == 0]
        return tf - 2 * np.pi, tb

    def _bisect(self, off: np.ndarray, on: np.ndarray, h: np.ndarray, cx: np.ndarray, steps: int = 30) -> np.ndarray:
        """Angles between ``off`` (section clear of the plane) and ``on`` (reaching it) where the unclipped
        section at heights ``h`` (centre x ``cx``) meets the sagittal plane x = 0; all ``(m,)``."""
        for _ in range(steps):
            mid = 0.5 * (off + on)
            r = bilinear_periodic(self.r, self.h0, self.dh, mid, h)
            hit = cx + r * np.sin(mid) <= 0.0
            on = np.where(hit, mid, on)
            off = np.where(hit, off, mid)
        return 0.5 * (off + on)


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class Sleeve(Surface):
    """Sleeve around the arm axis; ``tau = 0`` is the armhole loop, ``tau = 1`` the sleeve hem.

    Parameters
    ----------
    loop : (m, 3) float
        The armhole, ordered with increasing ``phi`` (around the axis), starting at the underarm point.
    origin, axis, e1, e2 : (3,) float
        Arm frame (shoulder joint, unit axis towards the wrist, down, forward-ish).
    stations : (A,) float
        Axial stations of the radius table ``r : (A, T)`` and centre offsets ``c : (A, 2)`` in (e1, e2).
    t_end : float
        Axial position of the hem.
    cap : float
        Length over which the armhole blends into the tube.
    """

    def __init__(self, name: str, loop: np.ndarray, origin, axis, e1, e2, stations, r, c, t_end: float,
                 cap: float = 0.09) -> None:
        self.name = name
        self.origin, self.axis = np.asarray(origin, float), np.asarray(axis, float)
        self.e1, self.e2 = np.asarray(e1, float), np.asarray(e2, float)
        self.stations, self.r, self.c = np.asarray(stations, float), np.asarray(r, float), np.asarray(c, float)
        self.t_end, self.cap = float(t_end), float(cap)
        q = loop - self.origin
        phi = np.unwrap(np.arctan2(q @ self.e2, q @ self.e1))
        if phi[-1] < phi[0]:
            raise ValueError("armhole loop must wind with increasing phi")
        # Force strictly increasing phi (a loop that is not star-shaped around the axis gets arc-length
        # spacing where it folds back).
        for k in range(1, len(phi)):
            phi[k] = max(phi[k], phi[k - 1] + 1e-4)
        self.phi0 = float(phi[0])
        self.loop = np.asarray(loop, float)
        self.loop_phi = phi
        self.loop_t = q @ self.axis
        self.period = None  # the panel spans [phi0, phi0 + 2 pi] explicitly

    def loop_params(self) -> np.ndarray:
        """``(m, 2)`` parameters (phi, tau = 0) of the loop points."""
        return np.c_[self.loop_phi, np.zeros(len(self.loop_phi))]

    def _loop_at(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lp = np.r_[self.loop_phi, self.loop_phi[0] + 2 * np.pi]
        pts = np.r_[self.loop, self.loop[:1]]
        lt = np.r_[self.loop_t, self.loop_t[0]]
        p = self.phi0 + np.mod(phi - self.phi0, 2 * np.pi + 1e-12)
        p = np.clip(p, lp[0], lp[-1])
        A = np.stack([np.interp(p, lp, pts[:, k]) for k in range(3)], axis=-1)
        return A, np.interp(p, lp, lt)

    def tube(self, phi: np.ndarray, t: np.ndarray) -> np.ndarray:
        T = self.r.shape[1]
        tc = np.clip(t, self.stations[0], self.stations[-1])
        r = bilinear_periodic(self.r, self.stations[0], self.stations[1] - self.stations[0], phi, tc)
        c1 = np.interp(tc, self.stations, self.c[:, 0])
        c2 = np.interp(tc, self.stations, self.c[:, 1])
        del T
        return (self.origin + t[:, None] * self.axis + (c1 + r * np.cos(phi))[:, None] * self.e1
                + (c2 + r * np.sin(phi))[:, None] * self.e2)

    def axial(self, phi: np.ndarray, tau: np.ndarray) -> np.ndarray:
        _, ta = self._loop_at(phi)
        return ta + tau * (self.t_end - ta)

    def eval(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        phi = np.asarray(a, np.float64).ravel()
        tau = np.asarray(b, np.float64).ravel()
        A, ta = self._loop_at(phi)
        t = ta + tau * (self.t_end - ta)
        base = self.tube(phi, t)
        corr = A - self.tube(phi, ta)
        w = 1.0 - smoothstep((t - ta) / self.cap)
        return base + w[:, None] * corr


class Offset(Surface):
    """``base`` displaced along its normal by ``bump(a, b)`` (metres, >= 0)."""

    def __init__(self, name: str, base: Surface, bump) -> None:
        self.name = name
        self.base = base
        self.bump = bump
        self.period = base.period

    def eval(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        p = self.base.eval(a, b)
        d = self.bump(a, b)
        if np.any(d != 0):
            p = p + self.base.normal(a, b) * d[:, None]
        return p
