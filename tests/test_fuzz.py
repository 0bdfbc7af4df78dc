"""Fuzz suite: a generated corpus of hostile and careless inputs through ``garmage inspect``, ``garmage
ingest``, ``garmage rasterize`` and the rasterize stage, asserting the CLI contract:

* exit 0, 1 or 2 — never an exception out of ``main`` (in-process) and never a traceback (subprocess);
* every failure is one stderr line that names the file;
* strict JSON on stdout (no ``Infinity``/``NaN``);
* nothing is written outside OUT (and ``inspect`` writes nothing at all);
* the good garments of a batch are written, the failures are listed.

The corpus is deterministic (seeded): truncations of an OBJ, its sidecar, a GLB and a GarmentCode JSON at
many offsets; byte and line mutations; wrong JSON types at every sidecar key and at random GarmentCode
paths; hostile garment ids; special files (FIFO, ``/dev/zero``, folders, empty files, dangling links);
deep nesting, huge indices and absurd coordinates. Everything runs in-process (``cli.main.main``) except
a handful of subprocess runs for the traceback check.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from cli.main import main
from garmage.garment import Garment, GarmentMeta
from garmage.io import sidecar as sc
from garmage.io.obj import garment_to_obj
from garmage.io.safe import printable

REPO = Path(__file__).resolve().parents[1]
GARMAGE = str(Path(sys.executable).with_name("garmage"))
GC_SAMPLE = REPO / "garmage" / "data" / "garmentcode" / "hoody_mean_specification.json"
HOSTILE_IDS = ["../../../escaped", "/tmp/garmage-fuzz-abs", ".hidden", "a/b", "x\ny", "", " pad", "a,b", "..",
               "\x1b[31mred", "a" * 300, "nul\x00byte", 7, None, ["x"]]
WRONG = [None, 1, -1.5, 1e308, True, "x", [], {}, [1, 2, 3], {"a": 1}]


def _strict_json(text: str):
    def no_constant(name):
        raise AssertionError(f"non-finite JSON constant {name}")

    return json.loads(text, parse_constant=no_constant)


# ----------------------------------------------------------------------------------------------------------
# The corpus: (name, write(folder) -> main path)


def _garment(two_panel_garment: Garment, gid: str) -> Garment:
    g = two_panel_garment
    return Garment(gid, g.panels, g.stitches, GarmentMeta("tops", {"sleeve": "none"}, f"tops, {gid}", "fuzz"))


def _glb_bytes(tmp: Path) -> bytes:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_glb import Builder, _one_primitive

    b = Builder()
    return b.glb(tmp / "base.glb", [b.node(mesh=_one_primitive(b))]).read_bytes()


def _set_path(d, rng: np.random.Generator, value):
    """Replace the value at a random path of a JSON document (in place); returns the path as text."""
    path, node = [], d
    while isinstance(node, (dict, list)) and node and rng.random() < 0.8:
        keys = list(node.keys()) if isinstance(node, dict) else list(range(len(node)))
        k = keys[int(rng.integers(len(keys)))]
        path.append(k)
        if not isinstance(node[k], (dict, list)) or rng.random() < 0.25:
            node[k] = value
            return path
        node = node[k]
    if isinstance(node, dict):
        node["__fuzz__"] = value
    elif isinstance(node, list):
        node.append(value)
    return path


def corpus(two_panel_garment: Garment, tmp: Path) -> dict[str, list[tuple[str, Callable[[Path], Path]]]]:
    """Cases per source kind: ``obj`` (GarmageSet OBJ + sidecar), ``glb``, ``garmentcode``, ``special``."""
    rng = np.random.default_rng(0)
    cases: dict[str, list] = {"obj": [], "glb": [], "garmentcode": [], "special": []}

    def obj_case(name: str, text: str | bytes, side: dict | str | bytes | None = "default"):
        def write(folder: Path, text=text, side=side) -> Path:
            p = folder / f"{name}.obj"
            p.write_bytes(text.encode() if isinstance(text, str) else text)
            s = sc.to_dict(_garment(two_panel_garment, name)) if side == "default" else side
            if s is not None:
                data = json.dumps(s) if isinstance(s, dict) else s
                p.with_suffix(".json").write_bytes(data.encode() if isinstance(data, str) else data)
            return p
        cases["obj"].append((name, write))

    text = garment_to_obj(two_panel_garment)
    side = sc.to_dict(_garment(two_panel_garment, "x"))
    # truncations of the OBJ (sidecar intact) and of the sidecar (OBJ intact)
    for k, off in enumerate(np.unique(np.linspace(0, len(text) - 1, 48).astype(int))):
        obj_case(f"trunc-obj-{k:03d}", text[:off])
    side_text = json.dumps(side)
    for k, off in enumerate(np.unique(np.linspace(0, len(side_text) - 1, 16).astype(int))):
        obj_case(f"trunc-side-{k:03d}", text, side_text[:off])
    # byte mutations
    specials = [b"-", b"/", b"0", b"9", b"\n", b" ", b"e", b"\x00", b"\xff", b"g", b"l", b"f", b".", b"#", b"\r"]
    raw = bytearray(text.encode())
    for k in range(48):
        m = bytearray(raw)
        for _ in range(int(rng.integers(1, 4))):
            m[int(rng.integers(len(m)))] = specials[int(rng.integers(len(specials)))][0]
        obj_case(f"flip-{k:03d}", bytes(m))
    # line mutations: delete, duplicate, swap indices to huge / negative / zero
    lines = text.splitlines(keepends=True)
    for k in range(24):
        ls = list(lines)
        i = int(rng.integers(len(ls)))
        op = k % 4
        if op == 0:
            del ls[i]
        elif op == 1:
            ls.insert(i, ls[i])
        elif op == 2:
            ls.insert(i, rng.choice(["f 1 2 99999999999999999999999\n", "l 1 -99999999999999999999\n",
                                     "f 0 1 2\n", "l 5\n", "f 1 1 1\n", "v nan 0 0\n", "vt inf 0\n"]))
        else:
            ls[i] = ls[i].replace("1", "-1", 1)
        obj_case(f"line-{k:03d}", "".join(ls))
    obj_case("coord-1e300", text.replace("v ", "v 1e300 ", 1))
    # sidecar: wrong types at every key and every panel key
    for key in ("id", "category", "caption", "source", "attributes", "panels", "version", "format"):
        for j, v in enumerate(WRONG):
            d = copy.deepcopy(side)
            d[key] = v
            obj_case(f"side-{key}-{j:02d}", text, d)
    for key in ("id", "label", "warp"):
        for j, v in enumerate(WRONG):
            d = copy.deepcopy(side)
            d["panels"][int(rng.integers(2))][key] = v
            obj_case(f"panel-{key}-{j:02d}", text, d)
    d = copy.deepcopy(side)
    d["panels"][0].pop("id")
    obj_case("panel-noid", text, d)
    for j, hid in enumerate(HOSTILE_IDS):
        d = copy.deepcopy(side)
        d["id"] = hid
        obj_case(f"hostile-id-{j:02d}", text, d)
    obj_case("side-deep", text, '{"format": "garmage-sidecar", "attributes": ' + "[" * 100_000 + "]" * 100_000 + "}")
    obj_case("side-notutf8", text, b'{"format": "garmage-sidecar", "caption": "\xff\xfe"}')

    # GLB: truncations and flips of a small valid GLB; glTF JSON with hostile buffer URIs
    glb = _glb_bytes(tmp)

    def glb_case(name: str, data: bytes, suffix: str = ".glb"):
        def write(folder: Path, data=data) -> Path:
            p = folder / f"{name}{suffix}"
            p.write_bytes(data)
            return p
        cases["glb"].append((name, write))

    glb_case("glb-ok", glb)
    for k, off in enumerate(np.unique(np.linspace(0, len(glb) - 1, 32).astype(int))):
        glb_case(f"glb-trunc-{k:03d}", glb[:off])
    for k in range(24):
        m = bytearray(glb)
        for _ in range(int(rng.integers(1, 4))):
            m[int(rng.integers(len(m)))] = int(rng.integers(256))
        glb_case(f"glb-flip-{k:03d}", bytes(m))
    import pygltflib as gl

    g = gl.GLTF2.load_from_bytes(glb)
    for j, uri in enumerate(["/etc/passwd", "/dev/zero", "../../outside.bin", "file:///etc/passwd",
                             "%2e%2e/x.bin", "data:application/octet-stream;base64,@@@", "sub/../../x", "\x00"]):
        gg = copy.deepcopy(g)
        gg.buffers[0].uri = uri
        glb_case(f"gltf-uri-{j:02d}", gg.to_json().encode(), ".gltf")

    # GarmentCode: truncations and random wrong types
    gc_text = GC_SAMPLE.read_text()
    gc = json.loads(gc_text)

    def gc_case(name: str, data: str):
        def write(folder: Path, data=data) -> Path:
            p = folder / f"{name}_specification.json"
            p.write_text(data)
            return p
        cases["garmentcode"].append((name, write))

    for k, off in enumerate(np.unique(np.linspace(0, len(gc_text) - 1, 20).astype(int))):
        gc_case(f"gc-trunc-{k:03d}", gc_text[:off])
    for k in range(40):
        d = copy.deepcopy(gc)
        _set_path(d, rng, WRONG[int(rng.integers(len(WRONG)))])
        gc_case(f"gc-type-{k:03d}", json.dumps(d))
    gc_case("gc-deep", "[" * 100_000 + "]" * 100_000)

    # special files
    def special(name: str, make: Callable[[Path], None]):
        def write(folder: Path) -> Path:
            p = folder / name
            make(p)
            return p
        cases["special"].append((name, write))

    special("fifo.obj", lambda p: os.mkfifo(p))
    special("fifo.glb", lambda p: os.mkfifo(p))
    special("fifo_specification.json", lambda p: os.mkfifo(p))
    special("zero.obj", lambda p: os.symlink("/dev/zero", p))
    special("zero.gltf", lambda p: os.symlink("/dev/zero", p))
    special("zero_specification.json", lambda p: os.symlink("/dev/zero", p))
    special("dir.obj", lambda p: p.mkdir())
    special("empty.obj", lambda p: p.write_bytes(b""))
    special("empty.glb", lambda p: p.write_bytes(b""))
    special("empty_specification.json", lambda p: p.write_bytes(b""))
    special("dangling.obj", lambda p: os.symlink(p.parent / "nowhere", p))
    special("new\nline.obj", lambda p: p.write_text("v 1 2 3\n"))
    return cases


@pytest.fixture(scope="module")
def fuzz_cases(tmp_path_factory):
    from conftest import make_grid_panel

    rng = np.random.default_rng(0)
    f = make_grid_panel("front", "body_front", nx=4, ny=4, rng=rng)
    b = make_grid_panel("back", "body_back", nx=4, ny=4, offset=(0.0, 1.0, -0.1), rng=rng)
    left = np.arange(4) * 4
    st = [[[0, int(i)], [1, int(i)]] for i in left] + [[[0, int(i) + 3], [1, int(i) + 3]] for i in left]
    g = Garment("g-001", (f, b), np.array(st), GarmentMeta("tops", {}, "tops", "test"))
    return g, corpus(g, tmp_path_factory.mktemp("fuzz-base"))


class _Deadline:
    def __enter__(self):
        def boom(signum, frame):
            raise TimeoutError("blocked (a FIFO read?)")

        self.old = signal.signal(signal.SIGALRM, boom)
        signal.alarm(30)

    def __exit__(self, *exc):
        signal.alarm(0)
        signal.signal(signal.SIGALRM, self.old)


def _run(capsys, *args: str) -> tuple[int, str, list[str]]:
    with _Deadline():
        rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err.splitlines()


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _names_a_file(line: str, folder: Path) -> bool:
    return printable(folder) in line


# ----------------------------------------------------------------------------------------------------------


def test_fuzz_inspect_contract(fuzz_cases, tmp_path, capsys):
    """Every case through ``garmage inspect``: exit 0 with strict JSON, or exit 2 with one line naming it."""
    _, cases = fuzz_cases
    n = {0: 0, 2: 0}
    for kind, items in cases.items():
        for k, (name, write) in enumerate(items):
            folder = tmp_path / kind / f"c{k:04d}"
            folder.mkdir(parents=True)
            path = write(folder)
            before = (_tree(folder), sorted(os.listdir(tmp_path)), sorted(os.listdir(folder.parent)))
            rc, out, err = _run(capsys, "inspect", str(path), "--compact", "--edge-spacing", "0.05")
            assert rc in (0, 2), (name, rc, err)
            if rc == 0:
                assert err == [], (name, err)
                info = _strict_json(out)
                assert info["panels"] >= 1, name
            else:
                assert out == "" and len(err) == 1 and err[0].startswith("garmage: "), (name, err)
                assert _names_a_file(err[0], folder), (name, err)
            assert (_tree(folder), sorted(os.listdir(tmp_path)), sorted(os.listdir(folder.parent))) == before, name
            n[rc] += 1
    assert n[0] >= 5 and n[2] >= 250, n  # the corpus exercises both outcomes


def _batch(cases, kinds: tuple[str, ...], folder: Path) -> set[str]:
    """Write the cases of ``kinds`` into ``folder``; returns the file names of the good ones."""
    folder.mkdir(parents=True)
    for kind in kinds:
        for _, write in cases[kind]:
            write(folder)
    return set()


def test_fuzz_ingest_and_rasterize_batches(fuzz_cases, tmp_path, capsys):
    """All OBJ cases and special files in one GarmageSet folder with three good garments: ingest and
    rasterize finish, write the good garments, report each failure on one line naming its file, and write
    nothing outside OUT; the rasterize stage on the same folder does the same."""
    from garmage.io.obj import write_obj

    g, cases = fuzz_cases
    src = tmp_path / "src"
    raw = src / "raw"
    _batch(cases, ("obj", "special"), raw)
    for k in range(3):
        write_obj(_garment(g, f"good-{k}"), raw / f"good-{k}.obj")
    (src / "captions.csv").write_bytes(b"good-0,tops\nno comma\n\xff\xfe,x\ngood-1," + b"y" * 200_000 + b"\n")
    n_files = len([p for p in raw.iterdir() if p.suffix == ".obj"])
    before = _tree(tmp_path)

    rc, out, err = _run(capsys, "ingest", "--source", "garmageset", "--input", str(src), "--out",
                        str(tmp_path / "out"), "--no-log", "--workers", "1", "--max-failure-fraction", "1")
    assert rc == 1, err[-3:]
    summary = _strict_json(out)
    skipped = [e for e in err if e.startswith("garmage: ingest: skipped ")]
    warned = [e for e in err if e.startswith("garmage: ingest: warning: ")]
    assert len(skipped) + len(warned) == len(err) and len(warned) == 3
    assert len(skipped) == summary["failed"] and summary["garments"] + summary["failed"] == n_files
    assert all(_names_a_file(e, raw) for e in skipped)
    written = {p.name for p in (tmp_path / "out" / "raw").iterdir()}
    assert {f"good-{k}.obj" for k in range(3)} <= written
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(man["failures"]) == summary["failed"] and len(man["items"]) == summary["garments"]
    assert {p for p in _tree(tmp_path) - before if not p.startswith("out")} == set()

    rc, out, err = _run(capsys, "rasterize", "--input", str(src), "--out", str(tmp_path / "npz"),
                        "--resolution", "16", "--supersample", "1")
    assert rc == 1
    summary = _strict_json(out)
    assert len(err) == summary["failed"] and all(e.startswith("garmage: rasterize: skipped ") for e in err)
    assert all(_names_a_file(e, raw) for e in err)
    assert {f"good-{k}.npz" for k in range(3)} <= set(os.listdir(tmp_path / "npz"))
    assert {p for p in _tree(tmp_path) - before if not p.startswith(("out", "npz"))} == set()

    from stages.rasterize import RasterizeConfig, rasterize

    cfg = RasterizeConfig(resolution=16, supersample=1, point_cloud_points=64, sketch_views=0, previews=1,
                          roundtrip_checks=1, workers=1, max_failure_fraction=1.0)
    with _Deadline():
        rep = rasterize(cfg, src, tmp_path / "ds")
    assert rep.figures["garments"] >= 3 and rep.figures["garments"] + len(rep.failures) == n_files
    assert all(_names_a_file(m, raw) and "\n" not in m for _, m in rep.failures)
    assert {p for p in _tree(tmp_path) - before if not p.startswith(("out", "npz", "ds"))} == set()


@pytest.mark.parametrize("kind, source", [("glb", "glb"), ("garmentcode", "garmentcode")])
def test_fuzz_ingest_other_sources(fuzz_cases, tmp_path, capsys, kind, source):
    """GLB / GarmentCode cases (and the special files of that extension) through ingest in one batch."""
    _, cases = fuzz_cases
    src = tmp_path / "src"
    _batch(cases, (kind,), src)
    ext = {"glb": (".glb", ".gltf"), "garmentcode": (".json",)}[kind]
    for name, write in cases["special"]:
        if name.endswith(ext):
            write(src)
    if kind == "garmentcode":
        (src / "good_specification.json").write_bytes(GC_SAMPLE.read_bytes())
    n_files = len([p for p in src.iterdir() if p.name.endswith(ext)])
    before = _tree(tmp_path)
    rc, out, err = _run(capsys, "ingest", "--source", source, "--input", str(src), "--out", str(tmp_path / "out"),
                        "--no-log", "--workers", "1", "--max-failure-fraction", "1", "--edge-spacing", "0.05")
    assert rc == 1, err[-3:]
    summary = _strict_json(out)
    assert len(err) == summary["failed"] and summary["garments"] + summary["failed"] == n_files
    assert summary["garments"] >= 1
    assert all(e.startswith("garmage: ingest: skipped ") and _names_a_file(e, src) for e in err)
    assert {p for p in _tree(tmp_path) - before if not p.startswith("out")} == set()


@pytest.mark.parametrize("case", ["fifo.obj", "gc-deep"])
def test_fuzz_subprocess_no_traceback(fuzz_cases, tmp_path, case):
    """A few cases as a real process: exit 2, one stderr line, no traceback."""
    _, cases = fuzz_cases
    write = next(w for items in cases.values() for n, w in items if n == case)
    path = write(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([GARMAGE, "inspect", str(path)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and printable(tmp_path) in r.stderr
