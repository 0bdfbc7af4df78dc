"""One validation of a Garmage ``.npz`` (the per-garment export of :func:`garmage.garmage_image.save_garmage`).

Every reader of a Garmage — ``garmage export``, ``stitch``, ``edit``, ``drape``, ``inspect``, the pyfuncs —
goes through :func:`check_garmage_arrays` (arrays already in memory) or :func:`read_garmage_arrays` (a
file: member shapes and dtypes are read from the ``.npy`` headers and checked *before* any array is
decompressed, so a small file that claims a huge array is refused without allocating it).

The rules, each a one-line :class:`GarmageFileError` (a ``ValueError``) naming the file and the problem:

* required keys ``images``, ``dims``, ``bbox``; optional ``labels``, ``stitches``, ``stitch_prob``,
  ``uv_center``, ``warp_angle``, ``meta`` (a JSON object as a 0-d string);
* dtypes: real numbers (``labels``: integers); no object arrays;
* shapes agreeing: ``images (N, R, R, 4)``, ``dims (N, 2)``, ``bbox (N, 6)``, ``labels``/``warp_angle
  (N,)``, ``uv_center (N, 2)``, ``stitches (M, 2, 2)``, ``stitch_prob (M,)``;
* limits: ``1 <= N <=`` :data:`MAX_PANELS`, ``2 <= R <=`` :data:`MAX_RESOLUTION`, ``N * R * R <=``
  :data:`MAX_PIXELS` (1 GiB of float32 images);
* values: all finite; a stitch end ``panel + (col, row) / R`` (:mod:`garmage.stitch_codec`) has its panel
  index ``floor(s[..., 0])`` in ``[0, N)`` and ``s[..., 1] - panel`` in ``[0, 1]``.
"""

from __future__ import annotations

import json
import os
import struct
import zipfile
import zlib
from typing import Any, Mapping

import numpy as np

__all__ = ["GarmageFileError", "MAX_PANELS", "MAX_RESOLUTION", "MAX_PIXELS", "REQUIRED", "check_garmage_arrays",
           "check_garmage_shapes", "read_garmage_arrays"]

#: Most panels a Garmage may have (the paper's garments have at most 32; the DiT's slots are fewer).
MAX_PANELS = 256
#: Largest image side R (``garmage rasterize --resolution`` goes to 4096).
MAX_RESOLUTION = 4096
#: Largest ``N * R * R``: 2^26 pixels, 1 GiB of float32 images.
MAX_PIXELS = 1 << 26
REQUIRED = ("images", "dims", "bbox")


class GarmageFileError(ValueError):
    """A Garmage file or array set that breaks the contract (one line, names its source)."""


def _shape_rules(shapes: Mapping[str, tuple[int, ...]]) -> dict[str, tuple]:
    n = shapes["images"][0] if len(shapes.get("images", ())) == 4 else None
    m = shapes["stitches"][0] if len(shapes.get("stitches", ())) >= 1 else None
    return {"dims": (n, 2), "bbox": (n, 6), "labels": (n,), "warp_angle": (n,), "uv_center": (n, 2),
            "stitches": (m, 2, 2), "stitch_prob": (m,)}


def check_garmage_shapes(shapes: Mapping[str, tuple[int, ...]], dtypes: Mapping[str, np.dtype], name: str,
                         required: tuple[str, ...] = REQUIRED) -> None:
    """Keys, dtypes, shapes and size limits from the shapes and dtypes alone (no array data needed)."""
    missing = [k for k in required if k not in shapes]
    if missing:
        raise GarmageFileError(f"{name}: not a Garmage: no {', '.join(repr(k) for k in missing)} array "
                               f"(has {', '.join(sorted(shapes)) or 'none'})")
    for k, dt in dtypes.items():
        if k == "meta":
            if dt.kind not in "US" or shapes[k] != ():
                raise GarmageFileError(f"{name}: 'meta' must be a 0-d JSON string, got {dt} {shapes[k]}")
            continue
        if k not in ("images", *_shape_rules({})):
            continue                                  # extra arrays (a shard's modalities) are not ours to check
        ok = dt.kind in "iu" if k == "labels" else dt.kind in "fiu"
        if not ok or dt.kind == "b":
            raise GarmageFileError(f"{name}: {k!r} has dtype {dt}, expected {'integers' if k == 'labels' else 'real numbers'}")
    if "images" in shapes:
        s = tuple(shapes["images"])
        if len(s) != 4 or s[1] != s[2] or s[3] != 4:
            raise GarmageFileError(f"{name}: 'images' must be (N, R, R, 4), got {s}")
        n, r = s[0], s[1]
        if not 1 <= n <= MAX_PANELS:
            raise GarmageFileError(f"{name}: {n} panels, must be in [1, {MAX_PANELS}]")
        if not 2 <= r <= MAX_RESOLUTION:
            raise GarmageFileError(f"{name}: resolution {r}, must be in [2, {MAX_RESOLUTION}]")
        if n * r * r > MAX_PIXELS:
            raise GarmageFileError(f"{name}: {n} panels of {r}x{r} pixels, more than {MAX_PIXELS} pixels in all")
    for k, want in _shape_rules(shapes).items():
        if k not in shapes:
            continue
        got = tuple(shapes[k])
        if len(got) != len(want) or any(w is not None and g != w for g, w in zip(got, want)):
            spell = "(" + ", ".join("M" if w is None and k.startswith("stitch") else "N" if w is None else str(w)
                                    for w in want) + (",)" if len(want) == 1 else ")")
            raise GarmageFileError(f"{name}: {k!r} has shape {got}, expected {spell} with "
                                   f"N = {shapes['images'][0] if 'images' in shapes else '?'} panels"
                                   + (f", M = {want[0]} stitches" if k == "stitch_prob" else ""))


def check_garmage_arrays(arrays: Mapping[str, Any], name: str, required: tuple[str, ...] = REQUIRED) -> None:
    """:func:`check_garmage_shapes` plus the values: finite numbers, stitch ends inside their Garmage, meta
    a JSON object. ``arrays``: the arrays of a Garmage (numpy, or anything ``np.asarray`` takes)."""
    arrs = {k: np.asarray(v) for k, v in arrays.items()}
    check_garmage_shapes({k: a.shape for k, a in arrs.items()}, {k: a.dtype for k, a in arrs.items()}, name,
                         required)
    for k, a in arrs.items():
        if k != "meta" and a.dtype.kind == "f" and k in ("images", *_shape_rules({})) and not np.isfinite(a).all():
            raise GarmageFileError(f"{name}: {k!r} holds {int((~np.isfinite(a)).sum())} non-finite values")
    if "stitches" in arrs and len(arrs["stitches"]) and "images" in arrs:
        s = arrs["stitches"].astype(np.float64)
        panel = np.floor(s[..., 0])
        n = arrs["images"].shape[0]
        q = s[..., 1] - panel                             # both coordinates are panel + (col, row) / R
        if panel.min() < 0 or panel.max() >= n or q.min() < -1e-3 or q.max() > 1 + 1e-3:
            raise GarmageFileError(f"{name}: 'stitches' point outside the Garmage (panel indices must be in "
                                   f"[0, {n}), rows within their panel)")
    if "meta" in arrs:
        try:
            meta = json.loads(str(arrs["meta"]))
        except ValueError as e:
            raise GarmageFileError(f"{name}: 'meta' is not JSON ({e})") from None
        if not isinstance(meta, dict):
            raise GarmageFileError(f"{name}: 'meta' must be a JSON object, got {type(meta).__name__}")


def _member_headers(z: zipfile.ZipFile, name: str) -> tuple[dict[str, tuple], dict[str, np.dtype]]:
    shapes, dtypes = {}, {}
    for info in z.infolist():
        if not info.filename.endswith(".npy"):
            continue
        key = info.filename[:-4]
        with z.open(info) as f:
            try:
                version = np.lib.format.read_magic(f)
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(f)                                 # the header only, no data
            except ValueError as e:
                raise GarmageFileError(f"{name}: member {key!r} is not a .npy array ({e})") from None
        if dtype.hasobject:
            raise GarmageFileError(f"{name}: {key!r} is an object array (not loaded: no pickles)")
        shapes[key], dtypes[key] = tuple(shape), dtype
    return shapes, dtypes


def read_garmage_arrays(path: str | os.PathLike, required: tuple[str, ...] = REQUIRED) -> dict[str, np.ndarray]:
    """The checked arrays of a Garmage ``.npz`` (see the module docstring): a regular file within the read
    limit, headers checked before any array is loaded, then the values."""
    from garmage.io.safe import check_regular, printable

    name = printable(path)
    try:
        check_regular(path)
    except ValueError as e:
        raise GarmageFileError(str(e)) from None
    try:
        with zipfile.ZipFile(path) as z:
            shapes, dtypes = _member_headers(z, name)
            check_garmage_shapes(shapes, dtypes, name, required)
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except GarmageFileError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, zlib.error, NotImplementedError,
            struct.error) as e:                         # a corrupt archive surfaces as any of these
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise GarmageFileError(f"{name}: not a readable Garmage .npz ({msg})") from None
    check_garmage_arrays(arrays, name, required)
    return arrays
