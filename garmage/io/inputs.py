"""Limits on the condition files of ``garmage generate`` (``--sketch``, ``--points``) and the pyfuncs, checked
from the file's header before anything is decoded. Each broken limit is a one-line ``ValueError`` naming the
file (a :class:`garmage.io.obj.FormatError`).

* a sketch is a regular file (a FIFO, a folder, ``/dev/zero`` are refused as such) of at most
  :data:`MAX_SKETCH_BYTES`, an image whose header says at most :data:`MAX_SKETCH_PIXELS` pixels
  (a decompression bomb — a small PNG claiming 30000x30000 — is refused before decoding);
* a point cloud is a regular file of at most :data:`MAX_POINTS_BYTES`; a PLY or PCD header claiming more
  than :data:`MAX_POINTS` points is refused, and so is one claiming more points than the file holds (an
  ASCII PLY with too few lines, a binary one too short); a ``.pcd`` whose header does not parse says why;
  a cloud of more than :data:`SUBSAMPLE_POINTS` points is uniformly subsampled (seeded) to that many
  before the encoder's farthest-point sampling (:func:`models.point_encoder.prepare_points`).
"""

from __future__ import annotations

import os
import re

__all__ = ["MAX_SKETCH_PIXELS", "MAX_SKETCH_BYTES", "MAX_POINTS", "MAX_POINTS_BYTES", "SUBSAMPLE_POINTS",
           "check_sketch_file", "check_sketch_array", "check_points_file"]

#: Largest sketch: 40 megapixels (e.g. 8000 x 5000; the encoder sees 128 x 128).
MAX_SKETCH_PIXELS = 40_000_000
#: Largest sketch file, bytes.
MAX_SKETCH_BYTES = 64 << 20
#: Most points a point-cloud file may claim or hold.
MAX_POINTS = 2_000_000
#: Largest point-cloud file, bytes.
MAX_POINTS_BYTES = 256 << 20
#: Above this many points a cloud is uniformly subsampled (seeded) before farthest-point sampling.
SUBSAMPLE_POINTS = 100_000


def _error(msg: str) -> Exception:
    from garmage.io.obj import FormatError

    return FormatError(msg)


def _regular(path: str | os.PathLike, what: str, max_bytes: int) -> int:
    """The size of ``path``; FormatError (naming ``what``) unless it is a regular file of at most ``max_bytes``."""
    from garmage.io.safe import check_regular, printable

    if not os.path.lexists(path):
        raise _error(f"{printable(path)}: no such {what}")
    try:
        st = check_regular(path)
    except ValueError as e:
        raise _error(f"{e} ({what})") from None
    if st.st_size > max_bytes:
        raise _error(f"{printable(path)}: {st.st_size} bytes, a {what} may have at most {max_bytes}")
    if st.st_size == 0:
        raise _error(f"{printable(path)}: an empty file ({what})")
    return int(st.st_size)


def check_sketch_array(shape: tuple[int, ...], name: str = "sketch") -> None:
    """FormatError when an image of ``shape`` ((H, W) or (H, W, C)) has more than :data:`MAX_SKETCH_PIXELS`."""
    if len(shape) >= 2 and int(shape[0]) * int(shape[1]) > MAX_SKETCH_PIXELS:
        raise _error(f"{name}: {shape[1]}x{shape[0]} pixels, more than the {MAX_SKETCH_PIXELS} a sketch may have")


def check_sketch_file(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of a sketch image from its header only (PIL reads no pixel data); FormatError when
    it is not a regular file within the limits, not an image, or has too many pixels."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    from garmage.io.safe import printable

    _regular(path, "sketch image", MAX_SKETCH_BYTES)
    name = printable(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            saved, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None    # our own limit, below
            try:
                with Image.open(path) as im:
                    w, h = im.size
            finally:
                Image.MAX_IMAGE_PIXELS = saved
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise _error(f"{name}: not a readable image (PNG/JPEG/BMP/TIFF): {str(e).strip() or type(e).__name__}") from None
    check_sketch_array((h, w), name)
    return int(w), int(h)


_PLY_TYPES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _ply_header(path, name: str, size: int) -> None:
    with open(path, "rb") as f:
        head = f.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise _error(f"{name}: not a PLY file (no 'ply' ... 'end_header' header in the first 64 KiB)")
    body_at = head.find(b"\n", end) + 1
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format") and len(ln.split()) > 1), "")
    elements: list[tuple[str, int, list[str]]] = []
    for ln in lines:
        t = ln.split()
        if t[:1] == ["element"] and len(t) == 3:
            try:
                elements.append((t[1], int(t[2]), []))
            except ValueError:
                raise _error(f"{name}: PLY header: bad element count {t[2]!r}") from None
        elif t[:1] == ["property"] and elements:
            elements[-1][2].append(" ".join(t[1:]))
    vert = next((e for e in elements if e[0] == "vertex"), None)
    if vert is None:
        raise _error(f"{name}: PLY header declares no vertex element")
    n = vert[1]
    if not 0 <= n <= MAX_POINTS:
        raise _error(f"{name}: PLY header claims {n} vertices, a point cloud may have at most {MAX_POINTS}")
    if fmt == "ascii":
        with open(path, "rb") as f:
            f.seek(body_at)
            rows = sum(1 for ln in f if ln.strip())
        need = sum(e[1] for e in elements[: elements.index(vert) + 1])
        if rows < need:
            raise _error(f"{name}: PLY header claims {n} vertices but the file holds {rows} data lines")
    elif fmt.startswith("binary"):
        if any(p.startswith("list") for p in vert[2]):
            return
        try:
            stride = sum(_PLY_TYPES[p.split()[0]] for p in vert[2])
        except KeyError as e:
            raise _error(f"{name}: PLY header: unknown property type {e}") from None
        if size - body_at < n * stride:
            raise _error(f"{name}: PLY header claims {n} vertices ({n * stride} bytes) but the file holds "
                         f"{size - body_at} bytes of data")
    else:
        raise _error(f"{name}: PLY header: unknown format {fmt!r}")


_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _pcd_header(path, name: str) -> None:
    """The PCD header's keys, its x y z fields, its point count within the cap and, for ASCII data, held."""
    with open(path, "rb") as f:
        head = f.read(8192).decode("ascii", "replace")
    fields: dict[str, list[str]] = {}
    for ln in head.splitlines():
        ln = ln.strip()
        if not ln or ln.startswith("#"):
            continue
        key, *vals = ln.split()
        if key.upper() not in _PCD_KEYS:
            raise _error(f"{name}: not a PCD file (parse failure: unexpected header line {ln[:40]!r})")
        fields[key.upper()] = vals
        if key.upper() == "DATA":
            break
    missing = [k for k in ("FIELDS", "POINTS", "DATA") if k not in fields]
    if missing:
        raise _error(f"{name}: not a PCD file (parse failure: header lacks {', '.join(missing)})")
    if not {"x", "y", "z"} <= set(fields["FIELDS"]):
        raise _error(f"{name}: PCD header: FIELDS {' '.join(fields['FIELDS'])} lack x y z")
    try:
        n = int(fields["POINTS"][0])
    except (ValueError, IndexError):
        raise _error(f"{name}: PCD header: bad POINTS {' '.join(fields['POINTS'])!r}") from None
    if not 0 <= n <= MAX_POINTS:
        raise _error(f"{name}: PCD header claims {n} points, a point cloud may have at most {MAX_POINTS}")
    if fields["DATA"][:1] == ["ascii"]:
        with open(path, "rb") as f:
            lines = f.read().split(b"\n")
        at = next(i for i, ln in enumerate(lines) if ln.strip().upper().startswith(b"DATA"))
        rows = sum(1 for ln in lines[at + 1:] if ln.strip())
        if rows < n:
            raise _error(f"{name}: PCD header claims {n} points but the file holds {rows} data lines")


def check_points_file(path: str | os.PathLike) -> None:
    """FormatError when a point-cloud file is not a regular file within the limits, or its PLY/PCD header
    claims too many points or more than the file holds, or a ``.pcd`` header does not parse."""
    from garmage.io.safe import printable

    size = _regular(path, "point-cloud file", MAX_POINTS_BYTES)
    name = printable(path)
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext == ".ply":
        _ply_header(path, name, size)
    elif ext == ".pcd":
        _pcd_header(path, name)
    elif ext in (".xyz", ".obj"):
        with open(path, "rb") as f:
            n = sum(1 for ln in f if (ext == ".xyz" and ln.strip() and not ln.lstrip().startswith(b"#"))
                    or re.match(rb"\s*v\s", ln))
        if n > MAX_POINTS:
            raise _error(f"{name}: {n} points, a point cloud may have at most {MAX_POINTS}")
    else:
        raise _error(f"{name}: unsupported point-cloud format {ext or '(none)'} (.ply, .obj, .xyz, .pcd)")
