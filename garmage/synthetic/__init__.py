"""The procedural garment corpus that stands in for GarmageSet (``source = "synthetic:v1"``).

Each garment is drafted for the shared A-pose avatar from a sampled design: panels are regions of cloth
surfaces built around body cross-sections measured from the mesh (see :mod:`garmage.synthetic.body`,
:mod:`garmage.synthetic.drafting`), their 3D pieces are pushed clear of the body, and each 2D pattern is the
ARAP flattening of its 3D piece (same vertices, same triangles). Seams are sampled once, so stitched
vertices coincide and both sides of a seam have the same points.

Public API::

    generate_garment(index, seed, particle_distance=DEFAULT_PARTICLE_DISTANCE, category=None, design=None)
    category_for(index, seed) -> str
    stratified_split(ids, categories, seed, fractions=(0.8, 0.1, 0.1)) -> {id: "train"|"val"|"test"}
    check_invariants(garment, body=None) -> dict[str, float];  violations(figures) -> list[str]
    sample_design(category, rng), caption(design), draft(category, design, ...)
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from garmage.garment import DEFAULT_MAX_PANELS, Garment, GarmentMeta
from garmage.split import stratified_split
from garmage.synthetic.checks import LIMITS, check_invariants, violations
from garmage.synthetic.panels import DraftError
from garmage.synthetic.design import CATEGORY_WEIGHTS, OPTIONS, caption, normalise, sample_category, sample_design

#: Default particle distance (m): the spacing of seam points and the target triangle edge length.
#: The paper meshes at 6 mm; 18 mm keeps a garment at ~5-9 k vertices, generated in well under a second on
#: one core, and still resolves what the 256 x 256 Garmage images see (a 60 cm panel spans ~33 edges,
#: a 2 cm band at least one row of triangles).
DEFAULT_PARTICLE_DISTANCE = 0.018
SOURCE = "synthetic:v1"

__all__ = [
    "DEFAULT_PARTICLE_DISTANCE", "SOURCE", "generate_garment", "draft", "category_for", "stratified_split",
    "check_invariants", "violations", "LIMITS", "sample_design", "caption", "OPTIONS", "CATEGORY_WEIGHTS",
]

_CATS = ("tops", "outerwear", "pants", "skirts", "dresses", "other")


def garment_id(index: int, seed: int) -> str:
    return f"syn-{seed:04d}-{index:06d}"


def _rng(index: int, seed: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index)])


def category_for(index: int, seed: int) -> str:
    """The category garment ``index`` of corpus ``seed`` gets (cheap: one random draw)."""
    return sample_category(_rng(index, seed))


def draft(category: str, design: Mapping[str, Any] | None = None, *, garment_id: str = "draft",
          seed: int = 0, index: int = 0, particle_distance: float = DEFAULT_PARTICLE_DISTANCE,
          body=None, validate: bool = True) -> Garment:
    """Draft one garment of ``category``; keys of ``design`` override the sampled design.

    With ``validate`` (default) the drafted garment is measured by :func:`check_invariants`; a design
    whose drape breaks an invariant (rare: strongly non-developable pieces such as big puffs) is redrawn
    from the Generator ``[seed, index, attempt]`` (the forced ``design`` keys are kept), up to 8 times.
    ``attributes["redrawn"]`` records the attempt that succeeded.
    """
    from garmage.synthetic.body import get_body
    from garmage.synthetic.drafting import Draft
    from garmage.synthetic.garments import BUILDERS
    from garmage.synthetic.panels import assemble

    if category not in _CATS:
        raise ValueError(f"unknown category {category!r}; expected one of {', '.join(_CATS)}")

    last: Exception | None = None
    for attempt in range(_ATTEMPTS):
        try:
            return _draft_once(category, design, garment_id, seed, index, particle_distance, body, attempt,
                               validate)
        except DraftError as e:  # a design the drafter cannot build: redraw (deterministically)
            last = e
    raise DraftError(f"{garment_id}: no buildable design in {_ATTEMPTS} attempts ({last})")


_ATTEMPTS = 8


def _draft_once(category, design, garment_id, seed, index, particle_distance, body, attempt, validate=True):
    from garmage.synthetic.body import get_body
    from garmage.synthetic.drafting import Draft
    from garmage.synthetic.garments import BUILDERS
    from garmage.synthetic.panels import assemble

    rng = _rng(index, seed) if attempt == 0 else np.random.default_rng([int(seed), int(index), attempt])
    sample_category(rng)  # keep the stream aligned with category_for
    a = sample_design(category, rng)
    if design:
        bad = sorted(set(design) - set(a) - {"category"} - _EXTRA_KEYS)
        if bad:
            raise ValueError(f"unknown design keys {bad}; known: {sorted(set(a) | _EXTRA_KEYS)}")
        opts = OPTIONS[category]
        for k, v in design.items():
            if k in opts and v not in opts[k] and not (k == "sleeve_type" and v == "none"):
                raise ValueError(f"design {k}={v!r} is not one of {list(opts[k])} for {category}")
        a.update(dict(design))
        a["category"] = category
        a = normalise(a)
    body = body or get_body()
    d = Draft(body, float(particle_distance))
    try:
        BUILDERS[category](d, a, rng)
    except DraftError:
        raise
    except Exception as e:  # noqa: BLE001 - any geometric failure of this design: redraw it
        raise DraftError(f"{category} design failed: {type(e).__name__}: {e}") from None
    if attempt:
        a["redrawn"] = attempt
    attrs = _jsonable(a)
    meta = GarmentMeta(category=category, attributes=attrs, caption=caption(attrs), source=SOURCE)
    if len(d.meshes) > DEFAULT_MAX_PANELS:  # the Garmage holds at most 32 panels
        raise DraftError(f"{len(d.meshes)} panels exceed the maximum of {DEFAULT_MAX_PANELS}")
    try:
        g = assemble(garment_id, d.meshes, meta, float(particle_distance), body)
    except DraftError:
        raise
    except Exception as e:  # noqa: BLE001 - e.g. a singular flattening system
        raise DraftError(f"assembly failed: {type(e).__name__}: {e}") from None
    if validate:
        bad = violations(check_invariants(g, body))
        if bad:  # rejection: a design whose drape breaks an invariant is redrawn
            raise DraftError(f"invariants: {'; '.join(bad)}")
    return g


_EXTRA_KEYS = {"pockets", "side_panels", "princess_back", "center_back_seam", "darts", "princess_seams", "cuffs", "two_piece_sleeves", "hem_band", "gores",
               "waistband", "skirt_detail", "waistline", "neckline", "collar", "opening", "sleeve_length",
               "sleeve_type", "silhouette", "length"}


def _jsonable(a: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in a.items():
        if isinstance(v, (np.bool_,)):
            v = bool(v)
        elif isinstance(v, np.integer):
            v = int(v)
        elif isinstance(v, np.floating):
            v = float(v)
        out[k] = v
    return out


def generate_garment(index: int, seed: int, particle_distance: float = DEFAULT_PARTICLE_DISTANCE,
                     category: str | None = None, design: Mapping[str, Any] | None = None) -> Garment:
    """Garment ``index`` of the corpus ``seed`` (deterministic; independent of every other index)."""
    cat = category or category_for(index, seed)
    return draft(cat, design, garment_id=garment_id(index, seed), seed=seed, index=index,
                 particle_distance=particle_distance)


