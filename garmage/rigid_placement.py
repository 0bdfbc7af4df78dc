"""Rigid placement of flat panels around the body by label: the GarmentCode-style baseline of pattern -> 3D.

GarmentCode places each panel flat (a rigid transform of its 2D outline) at a position its panel type
prescribes; the simulator then drapes from there. This baseline learns those per-type placements from the
training garments instead of writing them by hand: for every training panel, the least-squares affine map
``xyz ≈ c + A [u', v']`` from its warp-rotated, centred 2D pattern to its 3D piece gives a 3D weft / warp
direction (``A``'s columns, orthonormalised) and the 3D bbox centre. Averaged per *key* = (label, side),
where the side is read from the panel's name (``L`` / ``R`` tokens: ``sleeve_L``, ``left_ftorso``, else
``C``), they are the template frame of that panel type. A new flat panel is placed by its key's frame
(falling back to the label alone, then to every panel): ``xyz = c + [e_u e_v] (uv' - centre)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from garmage.frames import MIN_HALF_EXTENT, rotation_2d, warp_rotation

__all__ = ["side_of", "RigidTemplates", "fit_templates", "place_panel"]

_LEFT = re.compile(r"(?:^|[_\-\s.])(l|left)(?:$|[_\-\s.])|^left|left$", re.I)
_RIGHT = re.compile(r"(?:^|[_\-\s.])(r|right)(?:$|[_\-\s.])|^right|right$", re.I)


def side_of(name: str) -> str:
    """``"L"``, ``"R"`` or ``"C"`` from a panel name (``front_L``, ``left_sleeve``, ``pant_f_r``, ``back``)."""
    if _LEFT.search(name):
        return "L"
    if _RIGHT.search(name):
        return "R"
    return "C"


def _centred(uv: np.ndarray, warp: np.ndarray) -> np.ndarray:
    r = np.asarray(uv, np.float64) @ rotation_2d(warp_rotation(warp)).T
    return r - 0.5 * (r.min(0) + r.max(0))


def _frame(uv: np.ndarray, xyz: np.ndarray, warp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), E (3, 2) orthonormal weft / warp directions) of one 3D piece against its 2D pattern."""
    q = _centred(uv, warp)
    X = np.c_[q, np.ones(len(q))]
    coef, *_ = np.linalg.lstsq(X, np.asarray(xyz, np.float64), rcond=None)     # (3, 3): rows u, v, 1
    ev = coef[1] / max(np.linalg.norm(coef[1]), 1e-12)
    eu = coef[0] - (coef[0] @ ev) * ev
    eu = eu / max(np.linalg.norm(eu), 1e-12)
    lo, hi = np.asarray(xyz).min(0), np.asarray(xyz).max(0)
    return 0.5 * (lo + hi), np.stack([eu, ev], 1)


@dataclass
class RigidTemplates:
    """Per key (``"label/side"``, ``"label"``, ``"*"``): mean bbox centre (3,) and frame (3, 2)."""

    centre: dict[str, np.ndarray] = field(default_factory=dict)
    frame: dict[str, np.ndarray] = field(default_factory=dict)
    count: dict[str, int] = field(default_factory=dict)

    def lookup(self, label: str, side: str) -> tuple[np.ndarray, np.ndarray, str]:
        for k in (f"{label}/{side}", label, "*"):
            if k in self.centre:
                return self.centre[k], self.frame[k], k
        raise KeyError("RigidTemplates: empty (fit on at least one panel)")


def fit_templates(panels: Iterable[tuple[str, str, np.ndarray, np.ndarray, np.ndarray]]) -> RigidTemplates:
    """Templates from training panels ``(name, label, uv (n, 2), xyz (n, 3), warp (2,))``."""
    acc: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for name, label, uv, xyz, warp in panels:
        c, E = _frame(uv, xyz, warp)
        for k in (f"{label}/{side_of(name)}", label, "*"):
            acc.setdefault(k, []).append((c, E))
    t = RigidTemplates()
    for k, v in acc.items():
        cs = np.stack([a for a, _ in v])
        Es = np.stack([b for _, b in v]).mean(0)                                    # (3, 2) mean directions
        U, _, Vt = np.linalg.svd(Es, full_matrices=False)                           # nearest orthonormal frame
        t.centre[k], t.frame[k], t.count[k] = cs.mean(0), U @ Vt, len(v)
    return t


def place_panel(t: RigidTemplates, name: str, label: str, uv: np.ndarray, warp: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """A flat panel placed rigidly: ``xyz (n, 3)`` of its 2D points ``uv (n, 2)`` and its bbox (6,)
    ``(o, s)`` with half-extents floored at :data:`garmage.frames.MIN_HALF_EXTENT`."""
    c, E, _ = t.lookup(label, side_of(name))
    xyz = c + _centred(uv, warp) @ E.T
    lo, hi = xyz.min(0), xyz.max(0)
    return xyz, np.r_[0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), MIN_HALF_EXTENT)]
