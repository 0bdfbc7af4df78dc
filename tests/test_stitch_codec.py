"""Stitches in the panel–pixel domain (garmage/stitch_codec.py)."""

from __future__ import annotations

import numpy as np
from garmage_cases import synthetic_garment

from garmage.rasterize import rasterize_garment
from garmage.stitch_codec import STITCH_EPS, decode_stitches, encode_stitches, vertex_pixel_coords


def test_stitch_encoding_and_decoding():
    garment = synthetic_garment()
    garmage = rasterize_garment(garment)
    st = encode_stitches(garment, garmage)
    assert st.dtype == np.float32 and st.shape == garment.stitches.shape
    np.testing.assert_array_equal(garmage.stitches, st)
    # integer part = panel index, even for vertices on the image's right/bottom edge (q = 1 is clamped)
    np.testing.assert_array_equal(np.floor(st).astype(int)[..., 0], garment.stitches[..., 0])
    np.testing.assert_array_equal(np.floor(st).astype(int)[..., 1], garment.stitches[..., 0])
    assert (st - np.floor(st)).max() <= 1 - STITCH_EPS
    dec = decode_stitches(st, garmage, garment, threshold=0.0)
    np.testing.assert_array_equal(dec.as_vertex_stitches(), garment.stitches)
    q = np.concatenate(vertex_pixel_coords(garment, garmage))[garment.panel_offsets()[garment.stitches[..., 0]]
                                                             + garment.stitches[..., 1]]
    assert np.abs(dec.q - q).max() * 256 < 0.01
    assert (dec.pixel >= 0).all() and (dec.pixel < 256).all()
    # the decoded 3D position is within about a pixel of the vertex
    V = np.stack([[garment.panels[i].xyz[v] for i, v in s] for s in garment.stitches.tolist()])
    assert np.linalg.norm(dec.xyz - V, axis=-1).max() < 0.006
    # at the inside threshold the lookup skips outline pixels (coverage < 0.5): still within ~2 pixels
    dec5 = decode_stitches(st, garmage, threshold=0.5)
    assert dec5.vertex is None and np.linalg.norm(dec5.xyz - V, axis=-1).max() < 0.012
