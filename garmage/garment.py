"""The garment data model shared by every stage: panels, stitches and metadata.

A garment is a set of panels (each a 2D sewing-pattern mesh and the matching 3D piece, same vertices, same
triangles), point-to-point stitches between panel vertices, and metadata. Everything is in metres, Y up,
avatar feet at y = 0. Construction validates the data and raises :class:`GarmentError` with a one-line
message naming the garment and the panel.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from garmage.mesh import boundary_loops, triangle_areas_2d, triangle_areas_3d

#: The paper's 15 panel classes (GarmageSet labels), in the paper's order.
PANEL_CLASSES: tuple[str, ...] = (
    "collar",
    "sleeve",
    "body_front",
    "body_back",
    "body_side",
    "skirt_pant_front",
    "skirt_pant_back",
    "skirt_pant_side",
    "hat",
    "stripe",
    "cuff",
    "waist",
    "hem",
    "pocket",
    "ruffles",
)
#: Every label a panel may carry: the 15 classes plus ``unknown``.
LABELS: tuple[str, ...] = PANEL_CLASSES + ("unknown",)
LABEL_INDEX: dict[str, int] = {name: i for i, name in enumerate(LABELS)}

#: GarmageSet's garment categories.
CATEGORIES: tuple[str, ...] = ("tops", "outerwear", "pants", "skirts", "dresses", "other", "unknown")

DEFAULT_MAX_PANELS = 32
#: A panel whose 2D or 3D area is below this (m^2, i.e. 1 mm^2) is degenerate.
MIN_PANEL_AREA = 1e-6


#: A garment id becomes file names (``raw/<id>.obj``, ``<id>.npz``): one file-name component of word
#: characters (any script), inner blanks and ``. _ - + @ = ~ # ( ) [ ]``, starting with a word character, at
#: most 128 characters. No separators, no ``..``, no hidden names, no control characters, no commas
#: (``captions.csv`` splits on the first comma), no surrounding blanks.
_ID_RE = re.compile(r"[^\W](?:[\w.\-+@=~#()\[\] ]{0,126}[\w.\-+@=~#()\[\]])?")


def id_problem(gid: object) -> str | None:
    """Why ``gid`` cannot be a garment id (None when it can)."""
    if not isinstance(gid, str):
        return f"garment id must be a string, got {type(gid).__name__}"
    if not gid:
        return "garment id must be a non-empty string"
    if _ID_RE.fullmatch(gid) is None or len(gid.encode("utf-8")) > 200:
        return (f"garment id {gid[:80]!r} is not a safe file name (1-128 letters, digits, "
                f"inner blanks or '._-+@=~#()[]', starting with a letter or digit)")
    return None


_PANEL_ID_BAD = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


class GarmentError(ValueError):
    """An invalid garment; the message is one line naming the garment (and panel) and the problem."""


@dataclass(frozen=True, eq=False)
class Panel:
    """One cloth piece.

    Parameters
    ----------
    id : str
        Unique within the garment.
    label : str
        One of :data:`LABELS`.
    uv : (n, 2) float
        2D sewing-pattern positions in metres.
    xyz : (n, 3) float
        3D positions of the same vertices in metres (Y up, feet at y = 0).
    faces : (f, 3) int
        Triangles indexing both ``uv`` and ``xyz``.
    warp : (2,) float
        Unit warp (grain) direction in the ``uv`` frame; ``(0, 1)`` means warp is +v.
    """

    id: str
    label: str
    uv: np.ndarray
    xyz: np.ndarray
    faces: np.ndarray
    warp: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))

    def __post_init__(self) -> None:
        object.__setattr__(self, "uv", np.ascontiguousarray(self.uv, dtype=np.float64))
        object.__setattr__(self, "xyz", np.ascontiguousarray(self.xyz, dtype=np.float64))
        object.__setattr__(self, "faces", np.ascontiguousarray(self.faces, dtype=np.int64))
        object.__setattr__(self, "warp", np.asarray(self.warp, dtype=np.float64).reshape(-1))
        for arr in (self.uv, self.xyz, self.faces, self.warp):
            arr.setflags(write=False)

    @property
    def n_vertices(self) -> int:
        return int(self.uv.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def boundary(self) -> list[np.ndarray]:
        """Boundary loops as vertex-index arrays, longest first (outer contour, then holes)."""
        cached = self.__dict__.get("_boundary")
        if cached is None:
            cached = boundary_loops(self.faces)
            object.__setattr__(self, "_boundary", cached)
        return cached

    @property
    def area_2d(self) -> float:
        return float(triangle_areas_2d(self.uv, self.faces).sum())

    @property
    def area_3d(self) -> float:
        return float(triangle_areas_3d(self.xyz, self.faces).sum())


@dataclass(frozen=True)
class GarmentMeta:
    """Garment-level metadata: category, design attributes, caption and where it came from."""

    category: str = "unknown"
    attributes: Mapping[str, Any] = field(default_factory=dict)
    caption: str = ""
    source: str = ""


@dataclass(frozen=True, eq=False)
class Garment:
    """A garment: panels, point-to-point stitches and metadata.

    Parameters
    ----------
    id : str
        The garment's id (GarmageSet uuid, pattern name, ...).
    panels : sequence of Panel
    stitches : (m, 2, 2) int
        ``stitches[k, e] = (panel_index, vertex_index)`` for end ``e`` in {0, 1} of stitch ``k``.
    meta : GarmentMeta
    max_panels : int
        Validation limit on the panel count (the paper pads to 32).
    """

    id: str
    panels: tuple[Panel, ...]
    stitches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2), np.int64))
    meta: GarmentMeta = field(default_factory=GarmentMeta)
    max_panels: int = field(default=DEFAULT_MAX_PANELS, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "panels", tuple(self.panels))
        st = np.asarray(self.stitches, dtype=np.int64)
        if st.size == 0:
            st = np.zeros((0, 2, 2), np.int64)
        object.__setattr__(self, "stitches", np.ascontiguousarray(st))
        self.stitches.setflags(write=False)
        validate(self)

    @property
    def n_vertices(self) -> int:
        return sum(p.n_vertices for p in self.panels)

    @property
    def n_faces(self) -> int:
        return sum(p.n_faces for p in self.panels)

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self.panels]

    def panel_offsets(self) -> np.ndarray:
        """(n_panels + 1,) int: start of each panel's vertices in the garment-wide vertex numbering."""
        return np.concatenate([[0], np.cumsum([p.n_vertices for p in self.panels])]).astype(np.int64)

    def global_stitches(self) -> np.ndarray:
        """(m, 2) int: stitches in the garment-wide (0-based) vertex numbering."""
        off = self.panel_offsets()
        return off[self.stitches[..., 0]] + self.stitches[..., 1]

    def with_meta(self, **changes: Any) -> "Garment":
        meta = GarmentMeta(**{**self.meta.__dict__, **changes})
        return Garment(self.id, self.panels, self.stitches, meta, self.max_panels)


def _fail(garment_id: str, msg: str, panel: str | None = None) -> None:
    where = f"garment {garment_id!r}" + (f", panel {panel!r}" if panel is not None else "")
    raise GarmentError(f"{where}: {msg}")


def validate_panel(panel: Panel, garment_id: str) -> None:
    """Check one panel; raise :class:`GarmentError` naming the garment and panel on the first problem."""
    pid = panel.id

    def fail(msg: str) -> None:
        _fail(garment_id, msg, pid)

    if not isinstance(pid, str) or not pid:
        _fail(garment_id, "panel id must be a non-empty string")
    if _PANEL_ID_BAD.search(pid) or pid != pid.strip() or len(pid) > 256:
        _fail(garment_id, f"panel id {pid[:80]!r}: control characters, surrounding blanks or over 256 "
                          f"characters (it becomes an OBJ 'g' line)")
    if panel.label not in LABEL_INDEX:
        fail(f"label {panel.label!r} is not one of the 15 panel classes or 'unknown'")
    uv, xyz, faces, warp = panel.uv, panel.xyz, panel.faces, panel.warp
    if uv.ndim != 2 or uv.shape[1] != 2:
        fail(f"uv must be (n, 2), got {uv.shape}")
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        fail(f"xyz must be (n, 3), got {xyz.shape}")
    if uv.shape[0] != xyz.shape[0]:
        fail(f"uv has {uv.shape[0]} vertices but xyz has {xyz.shape[0]}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        fail(f"faces must be (f, 3), got {faces.shape}")
    if uv.shape[0] < 3 or faces.shape[0] < 1:
        fail(f"degenerate panel: {uv.shape[0]} vertices, {faces.shape[0]} faces")
    if not np.isfinite(uv).all():
        fail(f"non-finite 2D coordinate at vertex {int(np.argwhere(~np.isfinite(uv))[0, 0])}")
    if not np.isfinite(xyz).all():
        fail(f"non-finite 3D coordinate at vertex {int(np.argwhere(~np.isfinite(xyz))[0, 0])}")
    if warp.shape != (2,) or not np.isfinite(warp).all() or abs(np.linalg.norm(warp) - 1.0) > 1e-6:
        fail(f"warp must be a finite unit 2-vector, got {warp.tolist()}")
    bad = (faces < 0) | (faces >= uv.shape[0])
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        fail(f"face {k} index {int(faces[k][bad[k]][0])} out of range [0, {uv.shape[0]})")
    rep = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    if rep.any():
        k = int(np.argmax(rep))
        fail(f"face {k} repeats a vertex index {faces[k].tolist()}")
    srt = np.sort(faces, axis=1)
    n = np.int64(uv.shape[0])
    key = (srt[:, 0] * n + srt[:, 1]) * n + srt[:, 2]  # exact while n**3 < 2**63 (n < 2M vertices)
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(first[np.argmax(counts > 1)])
        fail(f"duplicate face {faces[k].tolist()} (same three vertices twice)")
    a2, a3 = panel.area_2d, panel.area_3d
    if a2 < MIN_PANEL_AREA:
        fail(f"zero-area panel in 2D ({a2:.3g} m^2)")
    if a3 < MIN_PANEL_AREA:
        fail(f"zero-area panel in 3D ({a3:.3g} m^2)")


def validate(g: Garment) -> None:
    """Check the whole garment; raise :class:`GarmentError` on the first problem."""
    gid = g.id
    problem = id_problem(gid)
    if problem is not None:
        raise GarmentError(problem)
    if len(g.panels) == 0:
        _fail(gid, "no panels")
    if len(g.panels) > g.max_panels:
        _fail(gid, f"{len(g.panels)} panels exceed the maximum of {g.max_panels}")
    seen: set[str] = set()
    for p in g.panels:
        if not isinstance(p, Panel):
            _fail(gid, f"panels must be Panel objects, got {type(p).__name__}")
        if p.id in seen:
            _fail(gid, "duplicate panel id", p.id)
        seen.add(p.id)
        validate_panel(p, gid)
    if g.meta.category not in CATEGORIES:
        _fail(gid, f"category {g.meta.category!r} is not one of {', '.join(CATEGORIES)}")
    st = g.stitches
    if st.ndim != 3 or st.shape[1:] != (2, 2):
        _fail(gid, f"stitches must be (m, 2, 2), got {st.shape}")
    if len(st) == 0:
        return
    pidx = st[..., 0]
    badp = (pidx < 0) | (pidx >= len(g.panels))
    if badp.any():
        k = int(np.argwhere(badp)[0, 0])
        _fail(gid, f"stitch {k} names panel index {int(pidx[k][badp[k]][0])}, garment has {len(g.panels)}")
    nverts = np.array([p.n_vertices for p in g.panels])
    vidx = st[..., 1]
    badv = (vidx < 0) | (vidx >= nverts[pidx])
    if badv.any():
        k, e = (int(x) for x in np.argwhere(badv)[0])
        p = g.panels[int(pidx[k, e])]
        _fail(gid, f"stitch {k} end {e} names vertex {int(vidx[k, e])}, panel has {p.n_vertices}", p.id)
    glob = g.global_stitches()
    same = glob[:, 0] == glob[:, 1]
    if same.any():
        _fail(gid, f"stitch {int(np.argmax(same))} joins a vertex to itself")
    srt = np.sort(glob, axis=1)
    key = srt[:, 0] * np.int64(g.n_vertices) + srt[:, 1]
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(first[np.argmax(counts > 1)])
        _fail(gid, f"duplicate stitch {k} {st[k].tolist()}")


def dedupe_stitches(stitches: np.ndarray | Sequence) -> np.ndarray:
    """Drop self-stitches and repeated pairs (in either order), keeping first occurrences in order.

    Readers use this so that corners shared by two seams do not produce the same pair twice.
    """
    st = np.asarray(stitches, dtype=np.int64).reshape(-1, 2, 2)
    if len(st) == 0:
        return st
    a = st[:, 0, 0] * (1 << 32) + st[:, 0, 1]
    b = st[:, 1, 0] * (1 << 32) + st[:, 1, 1]
    keep = a != b
    key = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    mask = np.zeros(len(st), bool)
    mask[first] = True
    return st[mask & keep]
