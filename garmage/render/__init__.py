"""Previews of garments: contact sheets of drapes and sewing patterns (matplotlib Agg, no display)."""

from garmage.render.contact import LABEL_COLORS, contact_sheet

__all__ = ["contact_sheet", "LABEL_COLORS"]
