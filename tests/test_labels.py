"""Panel labels and garment categories from names (garmage/labels.py)."""

from __future__ import annotations

from garmage.garment import CATEGORIES
from garmage.labels import guess_category, guess_panel_label

NAMES = ("dress_pencil", "hoody_mean", "js_mean_all", "shirt_mean")


def test_labels_and_categories():
    cases = {
        "left_ftorso": "body_front", "right_btorso": "body_back", "left_sleeve_f": "sleeve",
        "right_sleeve_b": "sleeve", "left_hood": "hat", "skirt_front": "skirt_pant_front",
        "skirt_back": "skirt_pant_back", "pant_f_r": "skirt_pant_front", "pant_b_l": "skirt_pant_back",
        "wb_front": "waist", "waistband": "waist", "left_collar_f": "collar", "right_cuff_b": "cuff",
        "left_sleeve_cuff_f": "cuff", "pocket_l": "pocket", "skirt_ruffle_0": "ruffles",
        "left_strap": "stripe", "hem_band": "hem", "mystery": "unknown",
    }
    for name, label in cases.items():
        assert guess_panel_label(name) == label, name
    assert guess_panel_label("panel_f", "leg") == "skirt_pant_front"
    assert guess_category("my_skirt") == "skirts" and guess_category("trousers_x") == "pants"
    assert guess_category("jumpsuit_1") == "other" and guess_category("coat") == "outerwear"
    assert guess_category("tee") == "tops" and guess_category("abc", ["body_front", "skirt_pant_front"]) == "dresses"
    assert all(guess_category(n) in CATEGORIES for n in NAMES)
