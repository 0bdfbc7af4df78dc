"""GarmentCode sewing-pattern specifications (``*_specification.json``) read as :class:`Garment` objects.

The format
----------
A GarmentCode specification is a JSON object::

    {"pattern": {
        "panels": {
            "<name>": {
                "translation": [tx, ty, tz],          # panel placement, pattern units (default 0)
                "rotation": [rx, ry, rz],             # Euler angles, degrees (default 0)
                "vertices": [[x, y], ...],            # panel corners, pattern units
                "edges": [{"endpoints": [i, j],       # a closed loop: edge k ends where edge k+1 starts
                           "curvature": {"type": ..., "params": ...},   # optional
                           "label": "..."}, ...],                      # optional
                "label": "body"},                     # optional GarmentCode panel label
            ...},
        "stitches": [[{"panel": "<name>", "edge": k}, {"panel": "<name>", "edge": l}], ...],
        "panel_order": ["<name>", ...]},              # optional
     "properties": {"units_in_meter": 100,            # 100 = centimetres
                    "curvature_coords": "relative"}}  # or "absolute"

Conventions chosen (and checked against the GarmentCode sources and the sample patterns)
-----------------------------------------------------------------------------------------
* **Units.** Every length (vertices, translations, circle radii, absolute control points) is divided by
  ``properties.units_in_meter``; a spec without ``properties`` (or without the key) is taken to be in
  centimetres (100), as GarmentCode itself assumes. The avatar GarmentCode places its panels around
  (``f_smpl_average_A40.obj``) is already in metres, Y up, feet at y = 0, so a converted pattern lands on
  it without any further transform.
* **Edge curves** (pattern 2D frame, y up):

  - no ``curvature``: a straight segment;
  - ``quadratic`` (``params [[a, b]]``, or the legacy bare ``[a, b]``) and ``cubic``
    (``params [[a1, b1], [a2, b2]]``): Bezier control points. With ``curvature_coords == "relative"`` a
    control point ``(a, b)`` is ``start + a * (end - start) + b * perp``, ``perp = (-(ey - sy), ex - sx)``
    (the edge vector turned +90 degrees, i.e. positive ``b`` bulges to the left of the edge direction);
    with ``"absolute"`` it is used as given (pattern units);
  - ``circle`` (``params [radius, large_arc, sweep]``): an SVG elliptical arc with ``rx = ry = radius``
    (pattern units in both coordinate modes) and no axis rotation, converted from endpoint to centre
    parameterisation as in the W3C SVG implementation notes F.6.5 (radii too small for the chord are
    scaled up as in F.6.6). The math is done in the y-up pattern frame, where ``sweep = 1`` means the
    angle *increases* (counter-clockwise), i.e. the arc bulges to the right of the edge direction. This is
    what GarmentCode's ``CircleEdge.as_radius_flag`` (``sweep = control_y < 0``) and its box-mesh
    generator (``svgpath.Arc(..., sweep=right)`` in unflipped coordinates) do.

* **Discretisation.** Every edge is split into ``n = max(1, ceil(L / spacing - 1e-9))`` segments of equal arc
  length (``L`` in metres; :class:`garmage.curves.Curve`: Beziers are sampled densely, arc length is
  accumulated and inverted, and the points are evaluated exactly on the curve; arcs are split by angle;
  lines by linspace). All edges joined
  by stitches (transitively) share the largest of their ``n``, so both sides of a seam have the same point
  count. A panel's boundary loop is the concatenation of its edges' points (corners once), in the JSON edge
  order.
* **Meshing.** Each panel is triangulated by the shared wrapper :func:`garmage.triangulate.triangulate_loops`
  (Shewchuk's Triangle) as a constrained quality Delaunay mesh, switches ``p q<min_angle> a<max_area> Y`` with
  ``max_area = 1.5 * sqrt(3) / 4 * spacing**2``; ``Y`` forbids Steiner points on boundary segments, so the
  mesh boundary is exactly the discretised edge points (vertices ``0 .. N-1`` of the panel, in loop order;
  interior vertices follow). Triangles are made counter-clockwise in ``uv`` whatever the loop orientation.
  Boundary loops are checked to be simple (no two non-adjacent segments touch or cross) first.
* **Panel frames.** ``uv`` is the panel's own 2D pattern frame in metres (not re-centred); warp is the
  default ``(0, 1)``. ``xyz = R.apply([u, v, 0]) + translation`` with
  ``R = scipy Rotation.from_euler('xyz', rotation, degrees=True)`` (extrinsic x, then y, then z; the same
  matrix as GarmentCode's ``Rz @ Ry @ Rx``): the rigid, flat GarmentCode placement, not a drape.
* **Stitches.** An edge-pair stitch becomes ``n + 1`` vertex pairs: point ``k`` of the first edge with point
  ``k`` or ``n - k`` of the second. Which one is chosen by ``orientation``:

  - ``"garmentcode"`` (default): ``n - k`` (first edge's end to second edge's start), or ``k`` when the
    stitch carries GarmentCode's third entry ``"right_wrong"``. This is GarmentCode's own rule (its box-mesh
    generator's ``Seam.swap``) and follows from its edge loops being oriented so that, with the panel
    rotation applied, the right-hand normal points out of the body (checked on the sample patterns: front
    panels +z, back panels -z, hood sides +-x), so two panels sewn right side to right side run along
    their shared seam in opposite directions, like two faces of an oriented surface;
  - ``"distance"``: whichever pairing has the smaller summed 3D distance between the two pairs of edge
    endpoints in the rigid placement (ties pick ``n - k``). On the sample patterns this agrees with the
    GarmentCode rule on 106 of 110 seams; it crosses the two hood-to-back-neckline seams of
    ``hoody_mean`` (the rigid placement puts the hood's neck corner nearer the wrong end) and picks the
    wrong side of two near-ties on 0.2 cm and 1.5 cm waist edges, which is why it is not the default.

  Both handle darts (two edges of one panel meeting at the tip): the tip pairs with itself and is dropped
  by :func:`~garmage.garment.dedupe_stitches`, as are the repeated corner pairs of adjacent seams.
* **Order, names, labels.** Panels follow ``panel_order`` when present (panels it omits are appended in
  JSON order), else JSON order. Panel ids are the GarmentCode names; labels are guessed from the names
  (:func:`garmage.labels.guess_panel_label`), the category from the file name and panels
  (:func:`garmage.labels.guess_category`). The
  garment id is the file stem without a trailing ``_specification`` (a file named just
  ``specification.json`` takes its folder's name, as GarmentCode does).

Any malformed input raises :class:`~garmage.io.obj.FormatError` with a one-line message that starts with
the file path and names the panel, edge or stitch at fault.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from garmage.curves import Curve, arc_center
from garmage.garment import Garment, GarmentError, GarmentMeta, Panel, dedupe_stitches
from garmage.io.obj import FormatError
from garmage.io.safe import read_bytes
from garmage.labels import guess_category, guess_panel_label
from garmage.triangulate import TriangulationError, edge_area_bound, first_crossing, polygon_area, triangulate_loops

__all__ = [
    "read_garmentcode",
    "load_garmentcode",
    "GarmentCodeMesh",
    "ORIENTATIONS",
]

#: Stitch orientation rules accepted by :func:`read_garmentcode` (see the module docstring).
ORIENTATIONS = ("garmentcode", "distance")

#: ``n = ceil(L / spacing - _CEIL_EPS)`` so that float noise (0.07 / 0.01 = 7.000000000000001) does not add a
#: segment.
_CEIL_EPS = 1e-9
_STANDARD_STEMS = ("specification", "template", "prediction", "pattern")
#: Refuse panels that would need more boundary points / triangles than this (a guard against absurd
#: coordinates or spacings, e.g. a 1 km panel at 1 cm).
_MAX_BOUNDARY_POINTS = 1_000_000
_MAX_TRIANGLES = 10_000_000


# --------------------------------------------------------------------------------------------- errors


def _one_line(s: object) -> str:
    return " ".join(str(s).split())


class _Bad(Exception):
    """Internal: a problem found while parsing; turned into a FormatError prefixed with the path."""


def _bad(msg: str) -> _Bad:
    return _Bad(_one_line(msg))


# ------------------------------------------------------------------------------------------- parsing


def _floats(x: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        if isinstance(x, (str, bytes, dict)) or x is None:
            raise TypeError
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise _bad(f"{what} must be numbers of shape {shape}, got {_short(x)}") from None
    if arr.ndim != len(shape) or any(s != -1 and s != d for s, d in zip(shape, arr.shape)):
        raise _bad(f"{what} must have shape {tuple('n' if s == -1 else s for s in shape)}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise _bad(f"{what} has non-finite values")
    return arr


def _short(x: Any, n: int = 60) -> str:
    s = _one_line(repr(x))
    return s if len(s) <= n else s[: n - 3] + "..."


def _index(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise _bad(f"{what} must be an integer, got {_short(x)}")
    return int(x)


def _build_curve(p0: np.ndarray, p1: np.ndarray, curv: Any, relative: bool) -> Curve:
    """Build the curve of one edge from its curvature entry (raises ``_Bad`` without location)."""
    with np.errstate(over="ignore", invalid="ignore"):  # absurd coordinates are reported below
        c = _build_curve_unchecked(p0, p1, curv, relative)
    pts = c.ctrl if c.ctrl is not None else np.stack([p0, p1])
    if not (np.isfinite(pts).all() and math.isfinite(c.length) and c.length > 0):
        raise _bad("curve cannot be built (non-finite or zero length; coordinates out of range?)")
    return c


def _build_curve_unchecked(p0: np.ndarray, p1: np.ndarray, curv: Any, relative: bool) -> Curve:
    if np.array_equal(p0, p1):
        raise _bad("zero-length edge (both endpoints at the same position)")
    if curv is None:
        return Curve("line", p0, p1)
    if isinstance(curv, list):  # legacy: a bare quadratic control point
        kind, params = "quadratic", [curv]
    elif isinstance(curv, dict):
        kind, params = curv.get("type"), curv.get("params")
        if kind is None or params is None:
            raise _bad("curvature needs 'type' and 'params'")
    else:
        raise _bad(f"curvature must be an object, got {_short(curv)}")

    if kind in ("quadratic", "cubic"):
        k = 1 if kind == "quadratic" else 2
        if kind == "quadratic" and isinstance(params, list) and len(params) == 2 \
                and all(isinstance(x, (int, float)) for x in params):
            params = [params]  # a bare [a, b]
        cps = _floats(params, (k, 2), f"{kind} curvature params")
        if relative:
            e = p1 - p0
            perp = np.array([-e[1], e[0]])
            cps = p0 + cps[:, :1] * e + cps[:, 1:] * perp
        return Curve("bezier", p0, p1, ctrl=np.vstack([p0, cps, p1]))
    if kind == "circle":
        if not isinstance(params, list) or len(params) != 3:
            raise _bad(f"circle curvature params must be [radius, large_arc, sweep], got {_short(params)}")
        radius, la, sw = params
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not math.isfinite(radius) \
                or radius <= 0:
            raise _bad(f"circle radius must be a positive number, got {_short(radius)}")
        flags = []
        for name, fl in (("large_arc", la), ("sweep", sw)):
            if fl not in (0, 1):  # True/False compare equal to 1/0
                raise _bad(f"circle {name} flag must be 0 or 1, got {_short(fl)}")
            flags.append(bool(fl))
        return Curve("arc", p0, p1, arc=arc_center(p0, p1, float(radius), flags[0], flags[1]))
    raise _bad(f"unknown curvature type {_short(kind)} (expected quadratic, cubic or circle)")


@dataclass
class _PanelSpec:
    name: str
    gc_label: str | None
    translation: np.ndarray  # (3,) pattern units
    rotation: np.ndarray  # (3,) degrees
    curves: list[Curve]
    edge_labels: dict[int, str]


def _parse_panel(name: str, p: Any, relative: bool) -> _PanelSpec:
    where = f"panel {name!r}"
    if not isinstance(p, dict):
        raise _bad(f"{where}: must be an object, got {_short(p)}")
    for key in ("vertices", "edges"):
        if key not in p:
            raise _bad(f"{where}: missing '{key}'")
    try:
        verts = _floats(p["vertices"], (-1, 2), "vertices")
        tr = _floats(p.get("translation", [0.0, 0.0, 0.0]), (3,), "translation")
        rot = _floats(p.get("rotation", [0.0, 0.0, 0.0]), (3,), "rotation")
    except _Bad as e:
        raise _bad(f"{where}: {e}") from None
    edges = p["edges"]
    if not isinstance(edges, list) or len(edges) < 2:
        raise _bad(f"{where}: 'edges' must be a list of at least 2 edges, got {_short(edges)}")
    label = p.get("label")
    curves: list[Curve] = []
    ends: list[tuple[int, int]] = []
    edge_labels: dict[int, str] = {}
    for k, e in enumerate(edges):
        ew = f"{where} edge {k}"
        if not isinstance(e, dict) or "endpoints" not in e:
            raise _bad(f"{ew}: must be an object with 'endpoints', got {_short(e)}")
        ep = e["endpoints"]
        if not isinstance(ep, list) or len(ep) != 2:
            raise _bad(f"{ew}: 'endpoints' must be [i, j], got {_short(ep)}")
        try:
            i, j = (_index(x, "endpoint") for x in ep)
        except _Bad as err:
            raise _bad(f"{ew}: {err}") from None
        for x in (i, j):
            if not 0 <= x < len(verts):
                raise _bad(f"{ew}: endpoint {x} out of range, panel has {len(verts)} vertices")
        try:
            curves.append(_build_curve(verts[i], verts[j], e.get("curvature"), relative))
        except (_Bad, ValueError) as err:
            raise _bad(f"{ew}: {err}") from None
        ends.append((i, j))
        if isinstance(e.get("label"), str):
            edge_labels[k] = e["label"]
    m = len(ends)
    for k in range(m):
        if ends[k][1] != ends[(k + 1) % m][0]:
            raise _bad(f"{where} edge {k}: ends at vertex {ends[k][1]} but edge {(k + 1) % m} starts at "
                       f"vertex {ends[(k + 1) % m][0]} (edges must form one closed loop in order)")
    starts = [s for s, _ in ends]
    if len(set(starts)) != m:
        dup = next(s for s in starts if starts.count(s) > 1)
        raise _bad(f"{where}: the edge loop passes vertex {dup} more than once")
    return _PanelSpec(name, label if isinstance(label, str) else None, tr, rot, curves, edge_labels)


# ------------------------------------------------------------------------------------------- reading


@dataclass(frozen=True, eq=False)
class GarmentCodeMesh:
    """A read GarmentCode pattern: the garment plus the per-edge bookkeeping behind it.

    Attributes
    ----------
    garment : Garment
    edge_vertices : dict[(str, int), (n_e + 1,) int]
        For panel name and edge index, the panel-local vertex indices of the edge's discretised points,
        start to end (the last one is the next edge's first).
    edge_lengths : dict[(str, int), float]
        Exact curve length of each edge in metres.
    seams : list of ((str, int), (str, int), bool)
        One entry per GarmentCode stitch, in file order: the two edges and whether the second edge was
        paired in reverse (point ``k`` with ``n - k``).
    seam_distances : list of (float, float)
        Per stitch, the summed 3D distance (metres, rigid placement) between the edges' endpoint pairs when
        paired in order and when paired in reverse (what ``orientation="distance"`` compares).
    """

    garment: Garment
    edge_vertices: Mapping[tuple[str, int], np.ndarray] = field(default_factory=dict)
    edge_lengths: Mapping[tuple[str, int], float] = field(default_factory=dict)
    seams: list[tuple[tuple[str, int], tuple[str, int], bool]] = field(default_factory=list)
    seam_distances: list[tuple[float, float]] = field(default_factory=list)


def _garment_id(path: Path) -> str:
    stem = path.stem
    if stem.endswith("_specification"):
        stem = stem[: -len("_specification")]
    if stem in _STANDARD_STEMS and path.parent.name:
        stem = path.resolve().parent.name
    return stem or path.stem


def _load_json(path: Path) -> Any:
    try:
        raw = read_bytes(path)  # regular files only, size-limited (FormatError naming the file)
    except OSError as e:
        raise _bad(f"cannot read ({e.strerror or e})") from None
    try:
        return json.loads(raw)
    except json.JSONDecodeError as e:
        raise _bad(f"not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise _bad(f"not valid JSON ({type(e).__name__}: {e})") from None


def load_garmentcode(path: str | os.PathLike, spacing: float = 0.01, max_panels: int = 32,
                     min_angle: float = 25.0, orientation: str = "garmentcode") -> GarmentCodeMesh:
    """Read a GarmentCode specification; like :func:`read_garmentcode` plus per-edge bookkeeping.

    See :func:`read_garmentcode` for the parameters. Returns a :class:`GarmentCodeMesh`.
    """
    path = Path(path)
    if not (isinstance(spacing, (int, float)) and math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive number of metres, got {spacing!r}")
    if not (isinstance(min_angle, (int, float)) and 0 <= min_angle <= 34):
        raise ValueError(f"min_angle must be in [0, 34] degrees (Triangle's limit), got {min_angle!r}")
    if orientation not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
    try:
        return _load(path, float(spacing), int(max_panels), float(min_angle), orientation)
    except _Bad as e:
        raise FormatError(f"{path}: {e}") from None
    except GarmentError as e:
        raise FormatError(f"{path}: {_one_line(e)}") from None


def read_garmentcode(path: str | os.PathLike, spacing: float = 0.01, max_panels: int = 32,
                     min_angle: float = 25.0, orientation: str = "garmentcode") -> Garment:
    """Read a GarmentCode sewing-pattern specification into a meshed :class:`Garment`.

    Parameters
    ----------
    path : str or os.PathLike
        A GarmentCode ``*_specification.json``.
    spacing : float
        Target boundary point spacing and mesh edge length, metres. Every edge gets
        ``max(1, ceil(length / spacing))`` segments (shared across stitched edges); interior triangles are
        limited to ``1.5 * sqrt(3) / 4 * spacing**2`` in area.
    max_panels : int
        Validation limit passed to :class:`Garment`.
    min_angle : float
        Triangle's quality bound (``q``) in degrees, at most 34.
    orientation : {"garmentcode", "distance"}
        How the two edges of a stitch are paired (see the module docstring): GarmentCode's rule (first
        edge's end to second edge's start unless the stitch is tagged ``"right_wrong"``) or the pairing with
        the smaller 3D endpoint distance in the rigid placement.

    Returns
    -------
    Garment
        Panels in ``panel_order`` (else JSON) order, ids = GarmentCode names. Panel ``k`` has ``uv : (n_k,
        2)`` (pattern frame, metres), ``xyz : (n_k, 3)`` (rigid GarmentCode placement, metres), ``faces :
        (f_k, 3)`` counter-clockwise in ``uv``; its first ``N_k`` vertices are the boundary loop in edge
        order. ``stitches : (m, 2, 2)`` of ``(panel_index, vertex_index)`` pairs, deduplicated.
        ``meta.attributes`` holds ``panel_names``, ``garmentcode_labels``, ``edge_labels``,
        ``units_in_meter``, ``curvature_coords``, ``spacing``, ``stitch_orientation`` and
        ``n_garmentcode_stitches``.

    Raises
    ------
    FormatError
        One line starting with ``path``: unreadable file, non-JSON, missing keys, bad indices, stitches
        naming a missing panel or edge, curves that cannot be built, self-intersecting panel outlines,
        or a garment that fails validation.
    ValueError
        For a non-positive ``spacing``, an out-of-range ``min_angle`` or an unknown ``orientation``.
    """
    return load_garmentcode(path, spacing, max_panels, min_angle, orientation).garment


def _load(path: Path, spacing: float, max_panels: int, min_angle: float, orientation: str) -> GarmentCodeMesh:
    spec = _load_json(path)
    if not isinstance(spec, dict):
        raise _bad(f"top level must be a JSON object, got {type(spec).__name__}")
    if "pattern" not in spec:
        raise _bad("missing 'pattern'")
    pat = spec["pattern"]
    if not isinstance(pat, dict):
        raise _bad("'pattern' must be an object")
    if "panels" not in pat:
        raise _bad("missing 'pattern.panels'")
    panels_js = pat["panels"]
    if not isinstance(panels_js, dict) or not panels_js:
        raise _bad("'pattern.panels' must be a non-empty object of named panels")

    props = spec.get("properties", {})
    if props is None:
        props = {}
    if not isinstance(props, dict):
        raise _bad("'properties' must be an object")
    units = props.get("units_in_meter", 100)
    if isinstance(units, bool) or not isinstance(units, (int, float)) or not math.isfinite(units) or units <= 0:
        raise _bad(f"properties.units_in_meter must be a positive number, got {_short(units)}")
    units = float(units)
    coords = props.get("curvature_coords", "relative")
    if coords not in ("relative", "absolute"):
        raise _bad(f"properties.curvature_coords must be 'relative' or 'absolute', got {_short(coords)}")
    relative = coords == "relative"

    # Panel order.
    order: list[str] = []
    if pat.get("panel_order") is not None:
        po = pat["panel_order"]
        if not isinstance(po, list):
            raise _bad("'pattern.panel_order' must be a list of panel names")
        for name in po:
            if name is None:
                continue
            if not isinstance(name, str) or name not in panels_js:
                raise _bad(f"panel_order names unknown panel {_short(name)}")
            if name in order:
                raise _bad(f"panel_order lists panel {name!r} twice")
            order.append(name)
    order += [n for n in panels_js if n not in order]

    specs = [_parse_panel(name, panels_js[name], relative) for name in order]
    pindex = {s.name: i for i, s in enumerate(specs)}

    # Stitches: validate and union the edges they join.
    stitches_js = pat.get("stitches", [])
    if stitches_js is None:
        stitches_js = []
    if not isinstance(stitches_js, list):
        raise _bad("'pattern.stitches' must be a list")
    seams: list[tuple[tuple[int, int], tuple[int, int]]] = []
    right_wrong: list[bool] = []
    for s, st in enumerate(stitches_js):
        if not isinstance(st, list) or len(st) not in (2, 3):
            raise _bad(f"stitch {s}: must be [{{panel, edge}}, {{panel, edge}}] (optionally + \"right_wrong\"), "
                       f"got {_short(st)}")
        if len(st) == 3 and st[2] != "right_wrong":
            raise _bad(f"stitch {s}: unknown third entry {_short(st[2])} (only \"right_wrong\" is known)")
        right_wrong.append(len(st) == 3)
        ends = []
        for side in st[:2]:
            if not isinstance(side, dict) or "panel" not in side or "edge" not in side:
                raise _bad(f"stitch {s}: each side must be an object with 'panel' and 'edge', got {_short(side)}")
            pn = side["panel"]
            if not isinstance(pn, str) or pn not in pindex:
                raise _bad(f"stitch {s}: names unknown panel {_short(pn)}")
            try:
                k = _index(side["edge"], "edge index")
            except _Bad as err:
                raise _bad(f"stitch {s}: panel {pn!r}: {err}") from None
            ne = len(specs[pindex[pn]].curves)
            if not 0 <= k < ne:
                raise _bad(f"stitch {s}: panel {pn!r} edge {k} out of range, panel has {ne} edges")
            ends.append((pindex[pn], k))
        if ends[0] == ends[1]:
            raise _bad(f"stitch {s}: joins panel {order[ends[0][0]]!r} edge {ends[0][1]} to itself")
        seams.append((ends[0], ends[1]))

    # Segment counts: own count from the length, then the max over every set of stitched edges.
    parent: dict[tuple[int, int], tuple[int, int]] = {}

    def find(x: tuple[int, int]) -> tuple[int, int]:
        while parent.get(x, x) != x:
            parent[x] = parent.get(parent[x], parent[x])
            x = parent[x]
        return x

    for a, b in seams:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    nseg: dict[tuple[int, int], int] = {}
    for pi, sp in enumerate(specs):
        for k, c in enumerate(sp.curves):
            nseg[(pi, k)] = max(1, math.ceil(c.length / units / spacing - _CEIL_EPS))
    group_n: dict[tuple[int, int], int] = {}
    for key, n in nseg.items():
        r = find(key)
        group_n[r] = max(group_n.get(r, 0), n)
    for key in nseg:
        nseg[key] = group_n[find(key)]

    # Panels.
    panels: list[Panel] = []
    edge_idx: dict[tuple[int, int], np.ndarray] = {}
    for pi, sp in enumerate(specs):
        where = f"panel {sp.name!r}"
        ns = [nseg[(pi, k)] for k in range(len(sp.curves))]
        if sum(ns) > _MAX_BOUNDARY_POINTS:
            raise _bad(f"{where}: outline would need {sum(ns)} points at spacing {spacing} m "
                       f"(limit {_MAX_BOUNDARY_POINTS}); check the units and coordinates")
        loop = np.concatenate([c.sample(n)[:-1] for c, n in zip(sp.curves, ns)]) / units
        total = len(loop)
        offs = np.concatenate([[0], np.cumsum(ns)])
        seg_edge = np.repeat(np.arange(len(ns)), ns)
        seglen = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)
        tiny = seglen <= 1e-12 * max(1.0, float(np.abs(loop).max()))
        if tiny.any():
            raise _bad(f"{where} edge {int(seg_edge[np.argmax(tiny)])}: degenerate (zero-length) segment")
        hit = first_crossing(loop)
        if hit is not None:
            ea, eb = int(seg_edge[hit[0]]), int(seg_edge[hit[1]])
            what = f"edge {ea} crosses edge {eb}" if ea != eb else f"edge {ea} crosses itself"
            raise _bad(f"{where}: outline is not a simple polygon ({what})")
        est = abs(polygon_area(loop)) / (math.sqrt(3.0) / 4.0 * spacing**2)
        if est > _MAX_TRIANGLES:
            raise _bad(f"{where}: about {est:.3g} triangles at spacing {spacing} m (limit {_MAX_TRIANGLES:.0e}); "
                       "check the units and coordinates")
        uv, faces = _triangulate(loop, spacing, min_angle, where)
        rot = Rotation.from_euler("xyz", sp.rotation, degrees=True)
        xyz = rot.apply(np.column_stack([uv, np.zeros(len(uv))])) + sp.translation / units
        for k in range(len(ns)):
            edge_idx[(pi, k)] = (offs[k] + np.arange(ns[k] + 1)) % total
        panels.append(Panel(id=sp.name, label=guess_panel_label(sp.name, sp.gc_label), uv=uv, xyz=xyz,
                            faces=faces))

    # Stitches as vertex pairs.
    pairs = []
    seam_info = []
    seam_dist = []
    for (a, b), rw in zip(seams, right_wrong):
        ia, ib = edge_idx[a], edge_idx[b]
        xa, xb = panels[a[0]].xyz[ia[[0, -1]]], panels[b[0]].xyz[ib[[0, -1]]]
        d_same = float(np.linalg.norm(xa - xb, axis=1).sum())
        d_rev = float(np.linalg.norm(xa - xb[::-1], axis=1).sum())
        rev = (not rw) if orientation == "garmentcode" else bool(d_rev <= d_same)
        seam_dist.append((d_same, d_rev))
        jb = ib[::-1] if rev else ib
        st = np.empty((len(ia), 2, 2), np.int64)
        st[:, 0, 0], st[:, 0, 1], st[:, 1, 0], st[:, 1, 1] = a[0], ia, b[0], jb
        pairs.append(st)
        seam_info.append(((order[a[0]], a[1]), (order[b[0]], b[1]), rev))
    stitches = dedupe_stitches(np.concatenate(pairs)) if pairs else np.zeros((0, 2, 2), np.int64)

    labels = [p.label for p in panels]
    gid = _garment_id(path)
    meta = GarmentMeta(
        category=guess_category(gid, labels),
        attributes={
            "panel_names": list(order),
            "garmentcode_labels": {s.name: s.gc_label for s in specs},
            "edge_labels": {s.name: {str(k): v for k, v in s.edge_labels.items()} for s in specs
                            if s.edge_labels},
            "units_in_meter": units,
            "curvature_coords": coords,
            "spacing": spacing,
            "stitch_orientation": orientation,
            "n_garmentcode_stitches": len(seams),
        },
        source=f"garmentcode:{path.name}",
    )
    garment = Garment(gid, tuple(panels), stitches, meta, max_panels)
    return GarmentCodeMesh(
        garment=garment,
        edge_vertices={(order[p], k): v for (p, k), v in edge_idx.items()},
        edge_lengths={(order[p], k): c.length / units for p, sp in enumerate(specs)
                      for k, c in enumerate(sp.curves)},
        seams=seam_info,
        seam_distances=seam_dist,
    )


def _triangulate(loop: np.ndarray, spacing: float, min_angle: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Quality CDT of a simple polygon ``loop (N, 2)`` (metres) without boundary Steiner points, through the
    shared wrapper :func:`garmage.triangulate.triangulate_loops`: ``uv (n, 2)`` with ``uv[:N] = loop``
    exactly, then interior points; ``faces (f, 3)`` counter-clockwise."""
    try:
        tri = triangulate_loops([loop], min_angle=min_angle, max_area=edge_area_bound(spacing),
                                scale=spacing, where=where)
    except TriangulationError as e:
        raise _bad(str(e)) from None
    return tri.vertices, tri.faces
