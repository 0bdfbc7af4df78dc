"""Panel labels and garment categories guessed from names (GarmentCode panel names, file stems).

:func:`guess_panel_label` maps a panel name (``left_ftorso``, ``right_sleeve_b``, ``pant_f_l``,
``wb_front``) to one of :data:`garmage.garment.PANEL_CLASSES` by ordered keyword rules;
:func:`guess_category` maps a file stem (``dress_pencil``, ``hoody_mean``, ``js_mean_all``) to one of
:data:`garmage.garment.CATEGORIES`, falling back on the panel labels. Used by the GarmentCode reader and
by any reader whose source names its panels but does not label them.
"""

from __future__ import annotations

import re
from typing import Sequence

__all__ = ["guess_panel_label", "guess_category"]

_TOKEN = re.compile(r"[a-z]+")


def guess_panel_label(name: str, gc_label: str | None = None) -> str:
    """Map a GarmentCode panel name to one of :data:`~garmage.garment.PANEL_CLASSES` (or ``'unknown'``).

    Parameters
    ----------
    name : str
        GarmentCode panel name, e.g. ``left_ftorso``, ``right_sleeve_b``, ``pant_f_l``, ``wb_front``.
    gc_label : str, optional
        GarmentCode's own coarse panel label (``body``, ``leg``, ...), used only as a fallback hint.

    Returns
    -------
    str
        The first matching rule wins: cuff, collar/lapel, hood/hat -> hat, pocket, ruffle/frill -> ruffles,
        wb/waistband/waist/belt -> waist, strap/stripe -> stripe, hem, sleeve, torso/bodice/shirt (front:
        ``ftorso``, ``front``, ``_f``; back: ``btorso``, ``back``, ``_b``; ``side``), then skirt/pant/leg/
        trouser/short with the same front/back/side cues; else ``'unknown'``.
    """
    low = name.lower()
    toks = set(_TOKEN.findall(low.replace("ftorso", "f torso").replace("btorso", "b torso")))

    def has(*words: str) -> bool:
        return any(w in low for w in words)

    front = bool(toks & {"f", "front", "fr"}) or "front" in low
    back = bool(toks & {"b", "back", "bk"}) or "back" in low
    side = "side" in toks or "side" in low
    if has("cuff"):
        return "cuff"
    if has("collar", "lapel"):
        return "collar"
    if has("hood") or "hat" in toks:
        return "hat"
    if has("pocket"):
        return "pocket"
    if has("ruffle", "frill"):
        return "ruffles"
    if "wb" in toks or has("waistband", "waist", "belt"):
        return "waist"
    if has("strap", "stripe"):
        return "stripe"
    if "hem" in toks or low.startswith("hem") or low.endswith("hem"):
        return "hem"
    if has("sleeve"):
        return "sleeve"
    if has("torso", "bodice", "shirt", "corset", "top"):
        if "ftorso" in low or (front and not back):
            return "body_front"
        if "btorso" in low or (back and not front):
            return "body_back"
        if side:
            return "body_side"
        return "unknown"
    leg_like = has("skirt", "pant", "trouser", "short", "leg") or (gc_label or "").lower() == "leg"
    if leg_like:
        if front and not back:
            return "skirt_pant_front"
        if back and not front:
            return "skirt_pant_back"
        if side:
            return "skirt_pant_side"
    return "unknown"


def guess_category(stem: str, labels: Sequence[str] = ()) -> str:
    """Guess the garment category from the file stem, falling back on the panel labels.

    Parameters
    ----------
    stem : str
        File stem, e.g. ``dress_pencil``, ``hoody_mean``, ``js_mean_all`` (``js`` = jumpsuit).
    labels : sequence of str
        Panel labels from :func:`guess_panel_label`.

    Returns
    -------
    str
        One of :data:`~garmage.garment.CATEGORIES`.
    """
    low = stem.lower()
    toks = set(_TOKEN.findall(low))
    if toks & {"js", "jumpsuit", "overall", "overalls", "romper", "playsuit"} or "jumpsuit" in low:
        return "other"
    if "dress" in low or "gown" in low:
        return "dresses"
    if any(w in low for w in ("hood", "jacket", "coat", "parka", "blazer", "cardigan")):
        return "outerwear"
    if "skirt" in low:
        return "skirts"
    if any(w in low for w in ("pant", "trouser", "short", "jean", "legging")):
        return "pants"
    if any(w in low for w in ("shirt", "blouse", "tee", "tank")) or "top" in toks:
        return "tops"
    lab = set(labels)
    body = bool(lab & {"body_front", "body_back", "body_side"})
    legs = bool(lab & {"skirt_pant_front", "skirt_pant_back", "skirt_pant_side"})
    if "hat" in lab:
        return "outerwear"
    if body and legs:
        return "dresses"
    if legs:
        return "skirts"
    if body:
        return "tops"
    return "unknown"
