"""Fuzz suite of the commands that generate and convert: ``generate`` (prompt, ``--sketch``, ``--points``,
``--pattern``), ``export``, ``stitch``, ``edit`` and the generating pyfuncs, against the real CLI
(in-process ``cli.main.main``), asserting the input contract (docs/input-contract.md):

* exit 0, 1 or 2 and never an exception out of ``main``; a refused input is exit 2 with one stderr line
  that names the file or the option, nothing on stdout;
* OUT is absent, empty or a previous output of the same command; anything else is refused before any
  model is loaded, untouched; an output is never an input of the same call;
* every limit (image pixels, point count, ``--n``, finite floats, seed range, Garmage N / R) is checked.

The corpus is generated and seeded: truncations and byte flips of a PNG, a PLY (ASCII and binary), an OBJ,
an XYZ, a PCD, a GarmentCode JSON, a DXF, a GarmageSet OBJ and a Garmage ``.npz``; every array of the npz
dropped, reshaped, made non-finite or of the wrong dtype; hostile option values. ``N_CASES`` counts them per
input kind (docs/input-contract.md quotes the counts).
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from garmage_cases import FakeText, synthetic_garment, tiny_generator, write_checkpoint

from cli.main import main

REPO = Path(__file__).resolve().parents[1]
GC_SAMPLE = REPO / "garmage" / "data" / "garmentcode" / "hoody_mean_specification.json"
#: cases run per input kind (filled in by the tests; the last test checks the totals)
N_CASES: dict[str, int] = {}


def _count(kind: str, k: int = 1) -> None:
    N_CASES[kind] = N_CASES.get(kind, 0) + k


def _strict_json(text: str):
    def no_constant(name):
        raise AssertionError(f"non-finite JSON constant {name}")

    return json.loads(text, parse_constant=no_constant)


def _run(capfd, argv) -> tuple[int, str, list[str]]:
    rc = main([str(a) for a in argv])
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert "Traceback" not in err, (argv, err)
    return rc, out, lines


def _refused(capfd, argv, *, names=None, contains=None, out=None) -> str:
    """Run ``argv``: exit 2, exactly one stderr line (naming ``names``, holding ``contains``), empty stdout,
    and ``out`` (the call's OUT) not created. Returns the line."""
    before = out is not None and os.path.lexists(out)
    rc, stdout, err = _run(capfd, argv)
    assert rc == 2 and stdout == "" and len(err) == 1 and err[0].startswith("garmage: "), (argv, rc, stdout, err)
    if names is not None:
        from garmage.io.safe import printable

        assert printable(names) in err[0], (argv, err)
    if contains is not None:
        assert contains in err[0], (argv, err)
    if out is not None and not before:
        assert not os.path.lexists(out), (argv, "OUT was created")
    return err[0]


def _png(path: Path, w: int, h: int, depth: int = 1, rows: bytes | None = None) -> Path:
    """A greyscale PNG of ``w`` x ``h`` at ``depth`` bits (all white unless ``rows``), written by hand so a
    30000 x 30000 image is a 100 kB file."""
    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    row = b"\x00" + b"\xff" * ((w * depth + 7) // 8)
    raw = rows if rows is not None else row * h
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
    return path


def _mutations(data: bytes, rng: np.random.Generator, n_trunc: int, n_flip: int) -> list[tuple[str, bytes]]:
    """Truncations at spread offsets and random byte flips of ``data``."""
    out = [(f"trunc{k}", data[:k]) for k in sorted({int(x) for x in np.linspace(0, len(data) - 1, n_trunc)})]
    for i in range(n_flip):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 8))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        out.append((f"flip{i}", bytes(b)))
    return out


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A tiny untrained model folder (text-only DiT, R = 16 VAE, tiny Jigsaw; text encoded by a fake 384-d
    encoder), a rasterized 2-panel Garmage and its stitched version, and the condition/pattern samples."""
    import models.text
    from garmage.garmage_image import save_garmage
    from garmage.rasterize import rasterize_garment

    root = tmp_path_factory.mktemp("fuzzcmd")
    ck = write_checkpoint(tiny_generator(), root / "ck")
    g = rasterize_garment(synthetic_garment(), resolution=32, supersample=2)
    good = save_garmage(root / "good.npz", g)
    mp = pytest.MonkeyPatch()
    mp.setattr(models.text, "load_text_encoder", lambda cfg=None: FakeText(384))
    yield {"root": root, "model": ck, "jigsaw": ck / "jigsaw", "good": good, "garmage": g}
    mp.undo()


# ------------------------------------------------------------------------------------------- OUT ownership


def _gen(env, out, *extra):
    return ["generate", "--prompt", "dress, mini", "--n", "1", "--steps", "2", "--model", env["model"],
            "--particle-distance", "0.02", "--formats", "obj", "--threads", "1", *extra, "--out", out]


def _no_model(monkeypatch):
    """Loading a model fails the test: a refusal must come before any model is loaded."""
    from stages import generate

    def boom(*a, **k):
        raise AssertionError("a model was loaded before OUT / the inputs were checked")

    monkeypatch.setattr(generate.GarmentGenerator, "from_dirs", classmethod(boom))
    monkeypatch.setattr(generate.Stitcher, "from_dir", classmethod(boom))
    import stages.train_jigsaw

    monkeypatch.setattr(stages.train_jigsaw, "load_jigsaw", boom)


def test_out_rule_every_command_refuses_before_any_model(env, tmp_path, capfd, monkeypatch):
    """A user's folder, a file, another command's output, /proc/x, OUT equal to or holding an input: exit 2,
    one line, before any model is loaded, and the user's files unchanged (byte for byte)."""
    _no_model(monkeypatch)
    good = env["good"]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "index.json").write_text("mine")
    (mine / "garment.obj").write_text("my garment")
    afile = tmp_path / "afile.npz"
    afile.write_bytes(b"not mine to replace")
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text(json.dumps({"stage": "export"}))
    (other / "x").write_text("x")
    folder_in = tmp_path / "in"
    folder_in.mkdir()
    (folder_in / "g.npz").write_bytes(good.read_bytes())
    edit = ["edit", "--garment", good, "--prompt", "top", "--model", env["model"], "--out"]
    cmds = {
        "generate": lambda o: _gen(env, o),
        "generate-pattern": lambda o: ["generate", "--pattern", GC_SAMPLE, "--model", env["model"], "--out", o],
        "export": lambda o: ["export", good, "--out", o],
        "export-batch": lambda o: ["export", folder_in, "--out", o],
        "stitch-batch": lambda o: ["stitch", "--input", folder_in, "--model", env["jigsaw"], "--out", o],
        "edit": lambda o: [*edit, o],
    }
    snapshot = {p: p.read_bytes() for p in (mine / "index.json", mine / "garment.obj", afile, other / "x", good)}
    for name, argv in cmds.items():
        for out, msg in ((mine, "refusing to replace"), (afile, "not a folder"), (other, "'export'"),
                         (Path("/proc/x"), "cannot write here")):
            if name.startswith("export") and out == other:
                continue                                   # export's own output: replaceable
            _refused(capfd, argv(out), names=out, contains=msg)
            _count("out")
    _refused(capfd, ["export", folder_in, "--out", folder_in], contains="input of this call")
    _refused(capfd, ["stitch", "--input", folder_in, "--model", env["jigsaw"], "--out", folder_in],
             contains="input of this call")
    _refused(capfd, ["stitch", "--input", good, "--model", env["jigsaw"], "--out", good], contains="is an input")
    _refused(capfd, ["stitch", "--input", good, "--model", env["jigsaw"], "--out", afile],
             contains="not a previous stitch output")
    _refused(capfd, ["stitch", "--input", good, "--model", env["jigsaw"], "--out", "/proc/x.npz"],
             contains="cannot write here")
    _refused(capfd, [*edit, good.parent], contains="holds an input")
    # without --model (none in the checkout either): the refused OUT is the only line, before any model lookup
    for argv in (["generate", "--prompt", "dress", "--n", "1", "--out", mine],
                 ["generate", "--pattern", GC_SAMPLE, "--out", afile],
                 ["edit", "--garment", good, "--prompt", "top", "--out", mine],
                 ["stitch", "--input", good, "--out", afile], ["export", good, "--stitch", "--out", mine]):
        _refused(capfd, argv, contains="refusing to replace")
    _refused(capfd, ["generate", "--prompt", "dress", "--out", "/proc/x"], contains="cannot write here")
    _refused(capfd, ["stitch", "--input", good, "--out", "/proc/x.npz"], contains="cannot write here")
    _count("out", 13)
    assert {p: p.read_bytes() for p in snapshot} == snapshot
    assert sorted(os.listdir(mine)) == ["garment.obj", "index.json"]


def test_out_rule_previous_output_is_replaced_whole(env, tmp_path, capfd):
    """A previous output of the same command (its manifest.json) is replaced whole; the commands' outputs
    carry their manifest; a failed call (bad sampling input) leaves the previous output as it was."""
    good = env["good"]
    out = tmp_path / "g"
    rc, stdout, _ = _run(capfd, _gen(env, out))
    assert rc in (0, 1) and _strict_json(stdout)["garments"] == 1
    assert json.loads((out / "manifest.json").read_text())["stage"] == "generate"
    (out / "stale.txt").write_text("from an older run")
    rc, _, _ = _run(capfd, _gen(env, out, "--seed", "1"))
    assert rc in (0, 1) and not (out / "stale.txt").exists()                     # replaced whole
    before = sorted(p.name for p in out.iterdir())
    _refused(capfd, _gen(env, out, "--points", tmp_path / "none.ply"), contains="no such point-cloud file")
    assert sorted(p.name for p in out.iterdir()) == before
    ex = tmp_path / "e"
    for _ in range(2):
        rc, stdout, _ = _run(capfd, ["export", good, "--format", "obj,json", "--out", ex])
        assert rc == 0 and _strict_json(stdout)["files"]
    assert json.loads((ex / "manifest.json").read_text())["stage"] == "export" and (ex / "garment.obj").is_file()
    st = tmp_path / "st.npz"
    for _ in range(2):                                     # a previous stitch output file may be replaced
        rc, stdout, _ = _run(capfd, ["stitch", "--input", good, "--model", env["jigsaw"], "--out", st])
        assert rc == 0 and _strict_json(stdout)["garmages"] == 1
    _refused(capfd, _gen(env, ex), contains="'export'")          # another command's output: refused
    _count("out", 4)


def test_generate_memory_bounded_batches_written_as_they_go(env, tmp_path, capfd, monkeypatch):
    """--n larger than the batch: sampled GENERATE_BATCH at a time, each batch's garments on disk before the
    next is sampled; batch 0 gives the bytes of a call with n <= the batch."""
    from stages import generate

    monkeypatch.setattr(generate, "GENERATE_BATCH", 2)
    calls, real = [], generate.GarmentGenerator.generate

    def spy(self, prompts, **kw):
        tmp = next(tmp_path.glob(".*.tmp"))
        calls.append((len(prompts), len([p for p in tmp.iterdir() if p.is_dir()])))
        return real(self, prompts, **kw)

    monkeypatch.setattr(generate.GarmentGenerator, "generate", spy)
    rc, stdout, _ = _run(capfd, _gen(env, tmp_path / "big", "--n", "5"))
    assert rc in (0, 1) and _strict_json(stdout)["garments"] == 5
    assert calls == [(2, 0), (2, 2), (1, 4)], calls
    rc, _, _ = _run(capfd, _gen(env, tmp_path / "two", "--n", "2"))
    a = np.load(tmp_path / "big" / "dress-mini-s0-1" / "tokens.npz")["tokens"]
    b = np.load(tmp_path / "two" / "dress-mini-s0-1" / "tokens.npz")["tokens"]
    np.testing.assert_array_equal(a, b)
    assert generate.batches(5, 7) == [(0, 2, 7), (2, 2, 7 + 2 ** 32), (4, 1, 7 + 2 ** 33)]  # own seed per batch


# ------------------------------------------------------------------------------------------- options


BAD_NUMBERS = ["nan", "inf", "-inf", "1e309", "-1", "abc", "", "0x10", str(2 ** 70)]


def test_options_every_number_finite_and_in_range(env, tmp_path, capfd, monkeypatch):
    """Every numeric option of generate / edit / export / stitch: nan, inf, out of range, not a number ->
    exit 2, one line naming the option; the stated limits (--n <= MAX_N, seed <= 2**32 - 1) hold."""
    from cli.main import build_parser
    from stages.generate import MAX_N, MAX_SEED

    _no_model(monkeypatch)
    good = env["good"]
    opts = {
        "generate": (_gen(env, tmp_path / "o")[:-2], ["--n", "--seed", "--steps", "--guidance", "--particle-distance",
                                                       "--min-angle", "--threads"]),
        "edit": (["edit", "--garment", good, "--prompt", "x", "--model", env["model"]],
                 ["--tol", "--seed", "--steps", "--guidance", "--particle-distance", "--min-angle"]),
        "export": (["export", good], ["--particle-distance", "--min-angle"]),
        "stitch": (["stitch", "--input", good, "--model", env["jigsaw"]],
                   ["--spacing", "--threshold", "--smooth-px", "--cls-threshold", "--min-prob", "--max-length",
                    "--min-pair-points"]),
    }
    for cmd, (base, names) in opts.items():
        for opt in names:
            for v in BAD_NUMBERS:
                _refused(capfd, [*base, opt, v, "--out", tmp_path / "o"], contains=opt, out=tmp_path / "o")
                _count("options")
    p = build_parser()
    assert p.parse_args(["generate", "--prompt", "x", "--seed", str(MAX_SEED), "--out", "o"]).seed == 2 ** 32 - 1
    assert p.parse_args(["generate", "--prompt", "x", "--n", str(MAX_N), "--out", "o"]).n == MAX_N == 1000
    for argv in (["--seed", str(2 ** 32)], ["--n", str(MAX_N + 1)], ["--n", "100000"], ["--n", "0"],
                 ["--guidance", "nan"], ["--guidance", "101"], ["--steps", "1001"]):
        _refused(capfd, [*_gen(env, tmp_path / "o")[:-2], *argv, "--out", tmp_path / "o"], contains=argv[0])
        _count("options")


# ------------------------------------------------------------------------------------------- sketches


def test_sketch_files_limits_and_mutations(env, tmp_path, capfd, monkeypatch):
    """Decompression bombs refused from the header (the pixels never decoded), FIFO / folder / device named,
    and every truncation / byte flip of a PNG: through the CLI exit 2 and one line naming the file before any
    model is loaded; through the reader a one-line ValueError or a prepared (128, 128) sketch."""
    import cv2

    from garmage.io.inputs import MAX_SKETCH_PIXELS, check_sketch_file
    from models.sketch_encoder import read_sketch

    rng = np.random.default_rng(1)
    bomb = _png(tmp_path / "bomb.png", 30000, 30000)
    assert bomb.stat().st_size < 200_000
    t = time.perf_counter()
    _refused(capfd, _gen(env, tmp_path / "o", "--sketch", bomb), names=bomb, contains="pixels", out=tmp_path / "o")
    assert time.perf_counter() - t < 2.0                                 # never decoded (4 GiB of pixels)
    edge = _png(tmp_path / "edge.png", 8000, MAX_SKETCH_PIXELS // 8000 + 1)
    with pytest.raises(ValueError, match="pixels"):
        check_sketch_file(edge)
    assert check_sketch_file(_png(tmp_path / "ok.png", 8000, MAX_SKETCH_PIXELS // 8000)) == (8000, 5000)
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    for path, msg in ((fifo, "FIFO"), (tmp_path, "folder"), (Path("/dev/zero"), "device"),
                      (tmp_path / "none.png", "no such sketch"), (tmp_path / "empty.png", "empty")):
        if path.name == "empty.png":
            path.write_bytes(b"")
        _refused(capfd, _gen(env, tmp_path / "o", "--sketch", path), names=path, contains=msg, out=tmp_path / "o")
        _count("png")
    img = np.full((60, 80), 255, np.uint8)
    cv2.rectangle(img, (10, 10), (60, 50), 0, 2)
    ok, buf = cv2.imencode(".png", img)
    cases = _mutations(buf.tobytes(), rng, 24, 24)
    cases += [("bigbomb", _png(tmp_path / "b2.png", 20000, 20000, rows=b"\0" * 64).read_bytes()),
              ("depth16", _png(tmp_path / "d16.png", 9000, 9000, 16, rows=b"\0" * 64).read_bytes())]
    read_ok = 0
    for k, (name, data) in enumerate(cases):
        f = tmp_path / f"m{k}.png"
        f.write_bytes(data)
        _refused(capfd, _gen(env, tmp_path / "o", "--sketch", f), out=tmp_path / "o")   # header, or a text-only DiT
        try:
            ink = read_sketch(f, 128)
            assert ink.shape == (128, 128), name
            read_ok += 1
        except (ValueError, FileNotFoundError) as e:
            assert "\n" not in str(e) and str(f) in str(e), (name, e)
        assert capfd.readouterr() == ("", ""), name                   # no decoder chatter (libpng) at all
        _count("png")
    assert 0 < read_ok < len(cases)
    with pytest.raises(ValueError, match="pixels"):                     # an array sketch too (the pyfunc)
        from models.sketch_encoder import prepare_sketch

        prepare_sketch(np.zeros((1, MAX_SKETCH_PIXELS + 1), np.uint8))


# ------------------------------------------------------------------------------------------- point clouds


def _ply_ascii(P: np.ndarray, claim: int | None = None) -> bytes:
    head = (f"ply\nformat ascii 1.0\nelement vertex {claim if claim is not None else len(P)}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    return (head + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in P)).encode()


def _ply_binary(P: np.ndarray, claim: int | None = None) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {claim if claim is not None else len(P)}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    return head.encode() + P.astype("<f4").tobytes()


def _pcd(P: np.ndarray, claim: int | None = None) -> bytes:
    n = claim if claim is not None else len(P)
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
    return (head + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in P)).encode()


def test_point_files_limits_and_mutations(env, tmp_path, capfd, monkeypatch):
    """A header claiming more points than the file holds (ASCII and binary PLY, PCD), a header over the cap,
    a garbage .pcd (its parse failure named, nothing of Open3D's on stdout), FIFO / device, and truncations
    / byte flips of PLY, OBJ, XYZ and PCD: one line naming the file; a cloud above the subsampling cap is
    prepared quickly to the encoder's size."""
    from garmage.io.inputs import MAX_POINTS
    from models.point_encoder import prepare_points, read_points

    rng = np.random.default_rng(2)
    P = rng.uniform([-0.2, 0.7, -0.1], [0.2, 1.3, 0.1], (300, 3))
    f = tmp_path / "claims.ply"
    f.write_bytes(_ply_ascii(P[:100], claim=100_000))
    _refused(capfd, _gen(env, tmp_path / "o", "--points", f), names=f, contains="holds 100 data lines",
             out=tmp_path / "o")
    for name, data, msg in (("bin.ply", _ply_binary(P[:100], claim=5_000), "bytes of data"),
                            ("huge.ply", _ply_binary(P[:10], claim=MAX_POINTS + 1), "at most"),
                            ("claims.pcd", _pcd(P[:50], claim=400), "holds 50 data lines"),
                            ("huge.pcd", _pcd(P[:5], claim=10 ** 9), "at most"),
                            ("garbage.pcd", b"hello \x00\x01 this is no point cloud\n" * 20, "parse failure")):
        f = tmp_path / name
        f.write_bytes(data)
        line = _refused(capfd, _gen(env, tmp_path / "o", "--points", f), names=f, contains=msg, out=tmp_path / "o")
        with pytest.raises(ValueError, match=msg):
            read_points(f, 128)
        out, _ = capfd.readouterr()
        assert out == "", (name, out)                            # Open3D's warnings never on stdout
        assert "\n" not in line
        _count("points")
    fifo = tmp_path / "fifo.ply"
    os.mkfifo(fifo)
    for path, msg in ((fifo, "FIFO"), (Path("/dev/zero"), "device"), (tmp_path, "folder")):
        _refused(capfd, _gen(env, tmp_path / "o", "--points", path), names=path, contains=msg)
        _count("points")
    xyz = "".join(f"{x} {y} {z}\n" for x, y, z in P).encode()
    obj = "".join(f"v {x} {y} {z}\n" for x, y, z in P).encode()
    read_ok = 0
    for kind, data in (("ply", _ply_ascii(P)), ("ply", _ply_binary(P)), ("obj", obj), ("xyz", xyz), ("pcd", _pcd(P))):
        for k, (name, mdata) in enumerate(_mutations(data, rng, 8, 8)):
            f = tmp_path / f"m{kind}{read_ok}{k}.{kind}"
            f.write_bytes(mdata)
            _refused(capfd, _gen(env, tmp_path / "o", "--points", f), out=tmp_path / "o")   # or a text-only DiT
            try:
                pts = read_points(f, 128)
                assert pts.shape[1] == 3 and len(pts) <= 128
                read_ok += 1
            except (ValueError, FileNotFoundError) as e:
                assert "\n" not in str(e) and str(f) in str(e), (kind, name, e)
            assert capfd.readouterr().out == ""
            _count("points")
    assert read_ok > 0
    import models.point_encoder as pe
    from garmage.io.inputs import SUBSAMPLE_POINTS

    seen, fps = [], pe.farthest_point_sample
    monkeypatch.setattr(pe, "farthest_point_sample", lambda x, n: (seen.append(x.shape[1]), fps(x, n))[1])
    big = rng.uniform([-0.3, 0.5, -0.2], [0.3, 1.5, 0.2], (250_000, 3))
    t = time.perf_counter()
    a = prepare_points(big, 256)
    assert a.shape == (256, 3) and seen == [SUBSAMPLE_POINTS] == [100_000]     # subsampled before FPS
    assert time.perf_counter() - t < 20.0
    np.testing.assert_array_equal(a, prepare_points(big, 256))                # seeded: the same points
    with pytest.raises(ValueError, match="at most"):
        prepare_points(np.zeros((MAX_POINTS + 1, 3)), 64)


# ------------------------------------------------------------------------------------------- Garmage npz


def _npz_cases(good: dict[str, np.ndarray], rng: np.random.Generator) -> list[tuple[str, dict | bytes]]:
    n = len(good["images"])
    cases: list[tuple[str, dict | bytes]] = []
    for k in ("images", "dims", "bbox"):
        cases.append((f"no-{k}", {a: v for a, v in good.items() if a != k}))
    shapes = {"images": [(n, 32, 32, 3), (30, 64, 64, 3), (n, 32, 16, 4), (n, 32, 32), (0, 32, 32, 4),
                         (300, 2, 2, 4), (n, 1, 1, 4)],
              "dims": [(30, 2), (n, 3), (n,)], "bbox": [(30, 6), (n, 4)], "labels": [(30,), (n, 2)],
              "stitches": [(5, 2, 3), (5, 2)], "uv_center": [(30, 2)], "warp_angle": [(n, 1)],
              "stitch_prob": [(len(good["stitches"]) + 1,)]}
    for k, ss in shapes.items():
        for s in ss:
            cases.append((f"{k}{s}", {**good, k: np.zeros(s, np.float32 if k != "labels" else np.int64)}))
    for k in ("images", "dims", "bbox", "stitches", "uv_center", "warp_angle"):
        for bad in (np.nan, np.inf, -np.inf):
            a = np.array(good[k], copy=True)
            a.reshape(-1)[int(rng.integers(a.size))] = bad
            cases.append((f"{k}-{bad}", {**good, k: a}))
    cases += [("stitch-panel", {**good, "stitches": good["stitches"] + n}),
              ("stitch-neg", {**good, "stitches": good["stitches"] - 5}),
              ("labels-float", {**good, "labels": good["labels"].astype(np.float64)}),
              ("images-str", {**good, "images": np.array(["a"] * n)}),
              ("meta-bad", {**good, "meta": np.array("{not json")}),
              ("meta-list", {**good, "meta": np.array("[1, 2]")}),
              ("meta-2d", {**good, "meta": np.array([["a"]])}),
              ("bool-dims", {**good, "dims": np.ones((n, 2), bool)})]
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **good)
    data = buf.getvalue()
    cases += [(f"bytes-{name}", b) for name, b in _mutations(data, rng, 10, 6)]
    cases.append(("not-zip", b"PK\x03\x04 garbage"))
    # a header claiming 100000 x 64 x 64 x 4 float32 (6.5 GB) with 16 bytes of data: refused unread
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f4", "fortran_order": False, "shape": (100000, 64, 64, 4)})
    import zipfile

    zb = io.BytesIO()
    with zipfile.ZipFile(zb, "w") as z:
        z.writestr("images.npy", hdr.getvalue() + b"\0" * 16)
        for k in ("dims", "bbox"):
            a = io.BytesIO()
            np.save(a, good[k])
            z.writestr(f"{k}.npy", a.getvalue())
    cases.append(("claims-6GB", zb.getvalue()))
    return cases


def _claims(good: dict[str, np.ndarray], shape: tuple[int, ...]) -> bytes:
    """An npz whose images.npy header claims ``shape`` float32 and holds 16 bytes."""
    import io
    import zipfile

    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f4", "fortran_order": False, "shape": shape})
    zb = io.BytesIO()
    with zipfile.ZipFile(zb, "w") as z:
        z.writestr("images.npy", hdr.getvalue() + b"\0" * 16)
        for k in ("dims", "bbox"):
            a = io.BytesIO()
            np.save(a, np.zeros((shape[0], good[k].shape[1])))
            z.writestr(f"{k}.npy", a.getvalue())
    return zb.getvalue()


def test_garmage_npz_one_validation_on_every_path(env, tmp_path, capfd):
    """Every mutation of a Garmage .npz through export, stitch and edit (and load_garmage): exit 2, one line
    naming the file, nothing written; the good file passes all three checks."""
    from garmage.garmage_image import load_garmage
    from garmage.io.garmage_npz import read_garmage_arrays

    good = dict(np.load(env["good"]))
    assert len(good["stitches"]) > 8 and read_garmage_arrays(env["good"])["images"].shape == (2, 32, 32, 4)
    rng = np.random.default_rng(3)
    cases = _npz_cases(good, rng)
    edit = ["edit", "--prompt", "top", "--model", env["model"], "--steps", "1", "--garment"]
    for k, (name, c) in enumerate(cases):
        f = tmp_path / f"c{k:03d}.npz"
        if isinstance(c, bytes):
            f.write_bytes(c)
        else:
            np.savez(f, **c)
        try:
            load_garmage(f)
            accepted = True
        except ValueError as e:
            accepted = False
            assert "\n" not in str(e) and str(f) in str(e), (name, e)
        if accepted:                                   # a flip in a compressed member that still decodes
            assert name.startswith("bytes-"), name
            continue
        for argv in (["export", f, "--out", tmp_path / "ex"],
                     ["stitch", "--input", f, "--model", env["jigsaw"], "--out", tmp_path / "st.npz"],
                     [*edit, f, "--out", tmp_path / "ed"]):
            _refused(capfd, argv, names=f, out=argv[-1])
            _count("npz")
    line = _refused(capfd, ["stitch", "--input", tmp_path / "c000.npz", "--model", env["jigsaw"],
                            "--out", tmp_path / "st.npz"])
    assert "not a Garmage: no 'images' array" in line
    _refused(capfd, ["export", tmp_path / "c001.npz", "--out", tmp_path / "ex"], contains="no 'dims' array")
    for shape, msg in (((65, 1024, 1024, 4), "pixels in all"), ((257, 8, 8, 4), "257 panels"),
                       ((2, 8192, 8192, 4), "resolution 8192")):             # each limit from the header alone
        f = tmp_path / f"claims-{shape[0]}.npz"
        f.write_bytes(_claims(good, shape))
        _refused(capfd, ["export", f, "--out", tmp_path / "ex"], contains=msg, out=tmp_path / "ex")
        _count("npz")
    _count("npz", 2)


def test_garmage_npz_batch_partly_failed_exit_1(env, tmp_path, capfd):
    """A folder with good and bad Garmages: the good ones exported / stitched, one line per bad one, exit 1."""
    src = tmp_path / "in"
    src.mkdir()
    (src / "a.npz").write_bytes(env["good"].read_bytes())
    np.savez(src / "b.npz", **{**dict(np.load(env["good"])), "dims": np.zeros((30, 2))})
    rc, out, err = _run(capfd, ["export", src, "--format", "obj", "--out", tmp_path / "ex"])
    assert rc == 1 and len(err) == 1 and "b.npz" in err[0] and _strict_json(out)["garments"] == 1
    assert (tmp_path / "ex" / "a" / "garment.obj").is_file() and not (tmp_path / "ex" / "b").exists()
    rc, out, err = _run(capfd, ["stitch", "--input", src, "--model", env["jigsaw"], "--out", tmp_path / "st"])
    assert rc == 1 and len(err) == 1 and _strict_json(out)["garmages"] == 1
    _count("npz", 2)


# ------------------------------------------------------------------------------------------- patterns


def test_pattern_files_mutations(env, tmp_path, capfd, monkeypatch, toy_pattern_files):
    """Truncations and byte flips of a GarmentCode JSON, a DXF and a GarmageSet OBJ through generate
    --pattern: a refusal is exit 2 and one line naming the file, before any model is loaded."""
    _no_model(monkeypatch)
    rng = np.random.default_rng(4)
    for src in toy_pattern_files:
        for k, (name, data) in enumerate(_mutations(src.read_bytes(), rng, 8, 6)):
            f = tmp_path / f"m{k}-{src.name}"
            f.write_bytes(data)
            try:
                rc, out, err = _run(capfd, ["generate", "--pattern", f, "--model", env["model"], "--out",
                                            tmp_path / "o"])
            except AssertionError as e:                      # parsed: it went on to load the model
                assert "a model was loaded" in str(e)
                capfd.readouterr()
                _count("pattern")
                continue
            assert rc == 2 and out == "" and len(err) == 1 and str(f) in err[0], (src.name, name, err)
            assert not (tmp_path / "o").exists()
            _count("pattern")


@pytest.fixture
def toy_pattern_files(tmp_path):
    from garmage.io.dxf import write_dxf
    from garmage.io.flat_pattern import flat_from_garment
    from garmage.io.obj import garment_to_obj

    g = synthetic_garment()
    dxf = write_dxf(flat_from_garment(g), tmp_path / "toy.dxf")
    obj = tmp_path / "toy.obj"
    obj.write_text(garment_to_obj(g))
    return [GC_SAMPLE, dxf, obj]


# ------------------------------------------------------------------------------------------- pyfuncs


def _load_pyfunc(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "tasks" / "pyfunc" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pyfunc_columns_validated_and_bounded(env):
    """Every column of the generating pyfuncs: a bad cell is a ValueError naming the column and row; the
    garments of one call are bounded; n larger than the batch is sampled in batches."""
    import pandas as pd

    from stages.generate import GENERATE_BATCH, GarmentGenerator

    mod = _load_pyfunc("generator_model")
    py = mod.GarmageGeneratorPyfunc()
    py.gen = GarmentGenerator.from_dirs(env["model"] / "dit", env["model"] / "vae")
    bad = [("seed", "abc", "is not an integer"), ("seed", 2 ** 70, "seed must be"), ("seed", -1, "seed must be"),
           ("n", 0, "n must be"), ("n", 1.5, "is not an integer"), ("steps", 5000, "steps must be"),
           ("guidance", float("inf"), "guidance must be"), ("guidance", "x", "is not a number"),
           ("prompt", 7, "expected text"), ("sketch", 3.5, "expected a file path"),
           ("points", [[1, "a"]], "not a (P, 3) array")]
    valid = {"seed": 0, "n": 1, "steps": 1, "guidance": 2.0, "prompt": "dress", "sketch": None, "points": None}
    for col, v, msg in bad:
        df = pd.DataFrame({"prompt": ["dress", "top"], "steps": [1, 1]})
        df[col] = pd.Series([valid[col], v], dtype=object)
        with pytest.raises(ValueError, match=re.escape(msg)) as e:
            py.predict(None, df)
        if col not in ("prompt",):
            assert f"column {col!r}, row 1" in str(e.value), str(e.value)
        _count("pyfunc")
    with pytest.raises(ValueError, match="at most 256 per call"):
        py.predict(None, pd.DataFrame({"prompt": ["dress"] * 3, "n": [100, 100, 100]}))
    calls, real = [], py.gen.generate
    py.gen.generate = lambda prompts, **kw: (calls.append(len(prompts)), real(prompts, **kw))[1]
    out = py.predict(None, pd.DataFrame({"prompt": ["dress"], "n": [GENERATE_BATCH + 3], "steps": [1]}))
    assert len(out) == GENERATE_BATCH + 3 and calls == [GENERATE_BATCH, 3]
    assert list(out["sample"]) == list(range(GENERATE_BATCH + 3))
    g = _load_pyfunc("garmagenet_model").GarmageNetPyfunc()
    g.gen = py.gen
    for df, msg in ((pd.DataFrame({"prompt": ["dress"], "seed": ["abc"]}), "column 'seed', row 0"),
                    (pd.DataFrame({"prompt": [None]}), "column 'prompt', row 0"),
                    (pd.DataFrame({"prompt": ["a"] * 2, "n": [40, 40]}), "at most 64 per call")):
        with pytest.raises(ValueError, match=msg):
            g.predict(None, df)
        _count("pyfunc")
    j = _load_pyfunc("jigsaw_model").GarmageJigsawPyfunc()
    with pytest.raises(ValueError, match="'bbox' has shape"):
        j.predict(None, {"images": np.zeros((3, 16, 16, 4), np.float32), "bbox": np.zeros((30, 6))})
    with pytest.raises(ValueError, match="non-finite"):
        j.predict(None, {"images": np.full((1, 16, 16, 4), np.nan, np.float32), "bbox": np.zeros((1, 6))})
    _count("pyfunc", 2)


def test_logged_models_name_the_installed_opencv(monkeypatch, tmp_path):
    """The generator and garmagenet models require opencv-contrib-python-headless, the one the project
    installs (pyproject.toml), not opencv-python-headless."""
    from tasks import registry

    seen = []
    monkeypatch.setattr(registry, "register_in_run", lambda *a, **k: seen.append(k["log_model"]["pip_requirements"]))
    registry.log_generator(tmp_path, tmp_path, {"mmd_chamfer": 1.0}, text_encoder_dir=tmp_path)
    registry.log_garmagenet(tmp_path, tmp_path, tmp_path, {registry.GARMAGENET_METRIC: 1.0}, text_encoder_dir=tmp_path)
    assert len(seen) == 2
    for reqs in seen:
        assert "opencv-contrib-python-headless" in reqs and "opencv-python-headless" not in reqs
    assert "opencv-contrib-python-headless" in (REPO / "pyproject.toml").read_text()


def test_no_torchinductor_in_tmpdir_and_numba_cache_in_state(tmp_path):
    """After the CLI's start, importing diffusers (what generate does) leaves TMPDIR empty, and numba's cache
    is the state folder's, not the installed package's __pycache__."""
    tmpdir, state = tmp_path / "tmp", tmp_path / "state"
    tmpdir.mkdir()
    code = ("from cli.main import main; main(['dag']); import diffusers, numba, os; "
            "print(numba.config.CACHE_DIR); print(os.environ['TORCHINDUCTOR_CACHE_DIR'])")
    env = {**os.environ, "TMPDIR": str(tmpdir), "GARMAGE_STATE": str(state), "PYTHONPATH": str(REPO)}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("TORCHINDUCTOR_CACHE_DIR", None)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert lines[-2] == str(state / "numba") and lines[-1] == str(state / "torchinductor")
    assert sorted(os.listdir(tmpdir)) == [], os.listdir(tmpdir)


def test_zz_case_counts():
    """The corpus is as large as docs/input-contract.md says (it runs last in this module)."""
    if len(N_CASES) < 7:
        pytest.skip("counts need the whole module")
    assert N_CASES.get("out", 0) >= 39 and N_CASES.get("options", 0) >= 200
    assert N_CASES.get("png", 0) >= 50 and N_CASES.get("points", 0) >= 80 and N_CASES.get("npz", 0) >= 150
    assert N_CASES.get("pattern", 0) >= 30 and N_CASES.get("pyfunc", 0) >= 14
    print("fuzz cases per input kind:", json.dumps(N_CASES, sort_keys=True))
