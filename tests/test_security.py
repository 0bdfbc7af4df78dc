"""Hostile and careless inputs: one test per item of the security issue (names, types, special files,
sizes, nesting, captions, coordinates, output folders, duplicates, CLI ranges, messages, permissions,
state folder) plus the batch policy (max_failure_fraction, own-code bugs re-raised)."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from garmage.garment import Garment, GarmentError
from garmage.io import load_garment
from garmage.io.obj import FormatError, write_obj
from garmage.io.safe import confined_path, read_bytes, read_limits

GARMAGE = str(Path(sys.executable).with_name("garmage"))


@contextmanager
def deadline(seconds: int = 20):
    """Fail (instead of hanging the suite) when the body blocks, e.g. on a FIFO."""
    def boom(signum, frame):
        raise TimeoutError(f"blocked for {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def cli(capsys, *args: str) -> tuple[int, str, list[str]]:
    """Run the CLI in-process: (exit code, stdout, stderr lines)."""
    with deadline():
        rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, [ln for ln in err.splitlines() if ln.strip()]


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def garmageset(tmp_path: Path, g: Garment, n_good: int = 2) -> Path:
    """A GarmageSet folder ``src/raw/`` with ``n_good`` good garments; returns ``src``."""
    src = tmp_path / "src"
    for k in range(n_good):
        write_obj(Garment(f"good-{k}", g.panels, g.stitches, g.meta), src / "raw" / f"good-{k}.obj")
    return src


def sidecar_of(g: Garment) -> dict:
    from garmage.io import sidecar

    return sidecar.to_dict(g)


def ingest(capsys, src: Path, out: Path, *extra: str) -> tuple[int, str, list[str]]:
    return cli(capsys, "ingest", "--source", "garmageset", "--input", str(src), "--out", str(out), "--no-log",
               "--workers", "1", "--max-failure-fraction", "1", *extra)


# -- names that become paths ------------------------------------------------------------------------------


def test_hostile_sidecar_id_never_leaves_out(tmp_path, capsys, two_panel_garment):
    src = garmageset(tmp_path, two_panel_garment)
    for k, hostile in enumerate(["../../../escaped", str(tmp_path / "abs"), ".hidden", "a/b", "x\ny", ""]):
        p = write_obj(two_panel_garment, src / "raw" / f"bad-{k}.obj")
        d = sidecar_of(two_panel_garment)
        d["id"] = hostile
        p.with_suffix(".json").write_text(json.dumps(d))
    before = tree(tmp_path)
    rc, _, err = ingest(capsys, src, tmp_path / "out")
    assert rc == 1 and len(err) == 6 and all("is not a safe file name" in e or "non-empty" in e for e in err)
    assert sorted(p.name for p in (tmp_path / "out" / "raw").iterdir()) == [
        "good-0.json", "good-0.obj", "good-1.json", "good-1.obj"]
    assert {p for p in tree(tmp_path) - before if not p.startswith("out")} == set()
    # rasterize: the same files, nothing outside OUT either
    rc, out, err = cli(capsys, "rasterize", "--input", str(src), "--out", str(tmp_path / "npz"))
    assert rc == 1 and len(err) == 6 and json.loads(out)["garments"] == 2
    assert sorted(p.name for p in (tmp_path / "npz").iterdir()) == ["good-0.npz", "good-1.npz"]
    assert {p for p in tree(tmp_path) - before if not p.startswith(("out", "npz"))} == set()
    with pytest.raises(GarmentError, match="not a safe file name"):
        Garment("../x", two_panel_garment.panels)


# -- sidecar schema ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["panels"][0].update(label=["body_front"]), '"panels"[0]."label" must be a string'),
    (lambda d: d.update(panels=3), '"panels" must be a list, got a number'),
    (lambda d: d["panels"][1].pop("id"), '"panels"[1] has no "id"'),
    (lambda d: d.update(attributes=["a"]), '"attributes" must be an object, got a list'),
    (lambda d: d["panels"][0].update(warp=[1, "x"]), '"warp" must be a list of two finite numbers'),
    (lambda d: d.update(caption=7), '"caption" must be a string'),
])
def test_sidecar_wrong_types_one_line(tmp_path, capsys, two_panel_garment, mutate, words):
    src = garmageset(tmp_path, two_panel_garment)
    p = write_obj(two_panel_garment, src / "raw" / "bad.obj")
    d = sidecar_of(two_panel_garment)
    mutate(d)
    p.with_suffix(".json").write_text(json.dumps(d))
    rc, _, err = ingest(capsys, src, tmp_path / "out")
    assert rc == 1 and len(err) == 1 and words in err[0] and str(p.with_suffix(".json")) in err[0]
    assert (tmp_path / "out" / "raw" / "good-1.obj").is_file()


# -- OBJ numbers ------------------------------------------------------------------------------------------


def test_obj_index_beyond_int64_is_one_line(tmp_path, capsys, two_panel_garment):
    p = write_obj(two_panel_garment, tmp_path / "big.obj", with_sidecar=False)
    p.write_text(p.read_text() + "f 1 2 99999999999999999999999\n")
    rc, out, err = cli(capsys, "inspect", str(p))
    assert rc == 2 and out == "" and len(err) == 1 and "out of range" in err[0] and str(p) in err[0]
    q = write_obj(two_panel_garment, tmp_path / "big2.obj", with_sidecar=False)
    q.write_text(q.read_text() + "l 1 -99999999999999999999999\n")
    rc, out, err = cli(capsys, "rasterize", "--input", str(tmp_path), "--out", str(tmp_path / "o"))
    assert rc == 1 and len(err) == 2 and json.loads(out)["failed"] == 2


def test_obj_self_and_duplicate_stitches_are_errors(tmp_path, two_panel_garment):
    p = write_obj(two_panel_garment, tmp_path / "s.obj", with_sidecar=False)
    text = p.read_text()
    p.write_text(text + "l 3 3\n")
    with pytest.raises(FormatError, match=r"s\.obj:\d+: stitch joins vertex 3 to itself"):
        load_garment(p)
    first = next(ln for ln in text.splitlines() if ln.startswith("l "))
    i, j = first.split()[1:]
    p.write_text(text + f"l {j} {i}\n")
    n = len(text.splitlines()) + 1
    with pytest.raises(FormatError, match=rf"s\.obj:{n}: duplicate stitch {j} {i}"):
        load_garment(p)


# -- special files, sizes ---------------------------------------------------------------------------------


def test_special_files_refused_without_blocking(tmp_path, capsys, two_panel_garment):
    src = garmageset(tmp_path, two_panel_garment)
    raw = src / "raw"
    os.mkfifo(raw / "fifo.obj")
    os.symlink("/dev/zero", raw / "zero.obj")
    (raw / "folder.obj").mkdir()
    write_obj(two_panel_garment, raw / "fifoside.obj")
    (raw / "fifoside.json").unlink()
    os.mkfifo(raw / "fifoside.json")
    os.mkfifo(tmp_path / "x.json")
    for p, words in [(raw / "fifo.obj", "is a FIFO"), (raw / "zero.obj", "is a device"),
                     (raw / "folder.obj", "is a folder"), (tmp_path / "x.json", "is a FIFO")]:
        rc, out, err = cli(capsys, "inspect", str(p))
        assert rc == 2 and len(err) == 1 and words in err[0] and str(p) in err[0], err
    rc, _, err = ingest(capsys, src, tmp_path / "out")
    assert rc == 1 and len(err) == 4 and (tmp_path / "out" / "raw" / "good-0.obj").is_file()
    rc, out, err = cli(capsys, "rasterize", "--input", str(src), "--out", str(tmp_path / "npz"))
    assert rc == 1 and json.loads(out)["garments"] == 2
    # size limit from params: a 1 KiB limit refuses the garments, naming the limit
    rc, _, err = ingest(capsys, src, tmp_path / "out2", "--max-file-mb", "0.001")
    assert rc == 1 and any("exceed the 1048-byte limit" in e for e in err)
    with pytest.raises(FormatError, match="larger than the 8-byte limit|exceed the 8-byte limit"):
        read_bytes(raw / "good-0.obj", max_bytes=8)


def test_gltf_uris_confined_to_the_files_folder(tmp_path):
    from garmage.io.glb import read_glb

    sys.path.insert(0, str(Path(__file__).parent))
    from test_glb import Builder, _one_primitive

    folder = tmp_path / "garment"
    folder.mkdir()
    (tmp_path / "outside.bin").write_bytes(b"\0" * 4096)
    os.symlink(tmp_path / "outside.bin", folder / "link.bin")
    for uri, words in [("/etc/passwd", "only relative paths"), ("/dev/zero", "only relative paths"),
                       ("../outside.bin", "outside the file's folder"), ("link.bin", "outside the file's folder"),
                       ("file:///etc/passwd", "only relative paths"), ("%2E%2E/outside.bin", "outside")]:
        b = Builder()
        b.finish([b.node(mesh=_one_primitive(b))])
        b.g.buffers[0].uri = uri
        path = folder / "g.gltf"
        path.write_text(b.g.to_json())
        with deadline():
            with pytest.raises(FormatError, match=words) as e:
                read_glb(path)
        assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
    assert confined_path(folder, "sub/x.bin", "w") == (folder / "sub" / "x.bin").resolve()


def test_deep_json_is_one_line(tmp_path, capsys, two_panel_garment):
    deep = "[" * 200_000 + "]" * 200_000
    (tmp_path / "deep_specification.json").write_text(deep)
    rc, _, err = cli(capsys, "inspect", str(tmp_path / "deep_specification.json"))
    assert rc == 2 and len(err) == 1 and "nested too deeply" in err[0]
    p = write_obj(two_panel_garment, tmp_path / "g.obj")
    p.with_suffix(".json").write_text('{"format": "garmage-sidecar", "attributes": ' + deep + "}")
    rc, _, err = cli(capsys, "inspect", str(p))
    assert rc == 2 and len(err) == 1 and "nested too deeply" in err[0]


# -- captions.csv -----------------------------------------------------------------------------------------


def test_captions_csv_bad_lines_reported_and_skipped(tmp_path, capsys, two_panel_garment):
    from garmage.io.garmageset import read_captions_checked

    src = tmp_path / "src"
    for k in range(3):
        g = Garment(f"g{k}", two_panel_garment.panels, two_panel_garment.stitches,
                    two_panel_garment.meta.__class__("tops", {}, "", "test"))
        write_obj(g, src / "raw" / f"g{k}.obj")
    csv = src / "captions.csv"
    csv.write_bytes(b"g0,tops, fine\n" + b"g1," + b"x" * 200_000 + b"\n" + b"g2,caf\xe9\n" + b"no comma here\n"
                    + b'g2,"quoted, ok"\n')
    caps, problems = read_captions_checked(csv)
    assert caps == {"g0": "tops, fine", "g2": "quoted, ok"}
    assert [w for w, _ in problems] == [f"{csv}:2", f"{csv}:3", f"{csv}:4"]
    assert "exceeds" in problems[0][1] and "not UTF-8" in problems[1][1] and "no comma" in problems[2][1]
    rc, out, err = ingest(capsys, src, tmp_path / "out")
    assert rc == 0 and json.loads(out)["garments"] == 3
    assert len(err) == 3 and all("warning" in e and str(csv) in e for e in err)
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(man["warnings"]) == 3 and man["failures"] == []


# -- physical range, strict JSON --------------------------------------------------------------------------


def test_absurd_coordinates_rejected_and_json_is_strict(tmp_path, capsys, two_panel_garment):
    p = write_obj(two_panel_garment, tmp_path / "huge.obj", with_sidecar=False)
    lines = p.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("v "))
    lines[k] = "v 1e300 0 0"
    p.write_text("\n".join(lines) + "\n")
    rc, out, err = cli(capsys, "inspect", str(p))
    assert rc == 2 and out == "" and len(err) == 1 and "outside the physical range" in err[0]
    with read_limits(max_coordinate_m=1e308):  # the bound lifted: areas overflow, JSON stays strict
        rc, out, err = cli(capsys, "inspect", str(p))
    assert rc == 0 and "Infinity" not in out and json.loads(out)["area_3d_m2"] is None
    from cli.main import _print_json

    _print_json({"a": float("inf"), "b": [np.float64("nan"), 1.5]})
    assert json.loads(capsys.readouterr().out) == {"a": None, "b": [None, 1.5]}


# -- output folders ---------------------------------------------------------------------------------------


def test_out_foreign_folder_or_file_refused(tmp_path, capsys, two_panel_garment):
    src = garmageset(tmp_path, two_panel_garment)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    rc, _, err = ingest(capsys, src, foreign)
    assert rc == 2 and len(err) == 1 and "refusing to replace it" in err[0]
    assert (foreign / "thesis.tex").read_text() == "precious" and sorted(os.listdir(foreign)) == ["thesis.tex"]
    f = tmp_path / "file"
    f.write_text("data")
    rc, _, err = ingest(capsys, src, f)
    assert rc == 2 and "is not a folder" in err[0] and f.read_text() == "data"
    assert sorted(os.listdir(tmp_path)) == ["file", "mine", "src"]  # no .file.old-PID, no temp folder
    rc, _, _ = ingest(capsys, src, tmp_path / "out")
    assert rc == 0
    rc, _, _ = ingest(capsys, src, tmp_path / "out")  # a previous ingest output is replaced
    assert rc == 0
    from stages.common import OutputError, staged_output

    with pytest.raises(OutputError, match="previous 'ingest' output"):
        with staged_output(tmp_path / "out", "rasterize"):
            pass


def test_killed_ingest_leaves_no_temp_folder(tmp_path):
    out = tmp_path / "out"
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".out.{dead.pid}.abc123.tmp"
    stale.mkdir()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([GARMAGE, "ingest", "--source", "synthetic", "--n", "200", "--workers", "1", "--no-log",
                          "--out", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 60 and not any(p.name.startswith(".out.") and p.name != stale.name
                                            for p in tmp_path.iterdir()):
        time.sleep(0.05)
    assert not stale.exists()  # the stale folder of a dead process went at the start of the run
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == []


# -- duplicates -------------------------------------------------------------------------------------------


def test_rasterize_duplicate_ids_reported(tmp_path, capsys, two_panel_garment):
    src = tmp_path / "src"
    a = write_obj(two_panel_garment, src / "a.obj")
    b = write_obj(two_panel_garment, src / "b.obj")  # both sidecars say id g-001
    rc, out, err = cli(capsys, "rasterize", "--input", str(src), "--out", str(tmp_path / "o"))
    assert rc == 1 and json.loads(out)["garments"] == 1 and len(err) == 1
    assert str(b) in err[0] and "duplicate garment id 'g-001'" in err[0] and str(a) in err[0]
    assert os.listdir(tmp_path / "o") == ["g-001.npz"]
    # the stage: a garment whose id is not its file stem is a failure (two files cannot be one garment)
    from stages.rasterize import RasterizeConfig, rasterize

    (src / "raw").mkdir()
    for f in ("a.obj", "a.json", "b.obj", "b.json"):
        os.replace(src / f, src / "raw" / f)
    write_obj(two_panel_garment, src / "raw" / "g-001.obj")
    cfg = RasterizeConfig(resolution=16, supersample=1, point_cloud_points=0, sketch_views=0, previews=0,
                          roundtrip_checks=0, workers=1, max_failure_fraction=1.0)
    rep = rasterize(cfg, src, tmp_path / "ds")
    assert rep.figures["garments"] == 1 and sorted(Path(f).name for f, _ in rep.failures) == ["a.obj", "b.obj"]
    assert "differs from the file name" in rep.failures[0][1]


# -- CLI numbers, messages, pipes -------------------------------------------------------------------------


@pytest.mark.parametrize("args", [
    ["rasterize", "--resolution", "20000"], ["rasterize", "--resolution", "-4"], ["rasterize", "--resolution", "0"],
    ["rasterize", "--supersample", "nan"], ["rasterize", "--resolution", "4096", "--supersample", "4"],
    ["ingest", "--n", "0"], ["ingest", "--edge-spacing", "inf"], ["ingest", "--workers", "x"],
    ["ingest", "--max-failure-fraction", "1.5"], ["preview", "x", "--cols", "0"],
])
def test_cli_numbers_have_ranges(tmp_path, capsys, two_panel_garment, args):
    write_obj(two_panel_garment, tmp_path / "g.obj")
    base = {"rasterize": ["--input", str(tmp_path / "g.obj"), "--out", str(tmp_path / "o")],
            "ingest": ["--out", str(tmp_path / "o"), "--no-log"], "preview": ["--out", str(tmp_path / "p.png")]}
    rc, out, err = cli(capsys, *args, *base[args[0]])
    assert rc == 2 and out == "" and len(err) == 1 and err[0].startswith("garmage: "), err
    assert not (tmp_path / "o").exists()


def test_newline_in_file_name_is_one_line(tmp_path, capsys):
    p = tmp_path / "evil\nname.obj"
    p.write_text("v 1 2 3\n")
    rc, _, err = cli(capsys, "inspect", str(p))
    assert rc == 2 and len(err) == 1 and "evil\\nname.obj" in err[0]


def test_broken_pipe_and_no_traceback(tmp_path, two_panel_garment):
    write_obj(two_panel_garment, tmp_path / "g.obj")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([GARMAGE, "inspect", str(tmp_path / "g.obj")], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # nobody reads: the write fails with EPIPE, as under `| head`
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert p.returncode == 1 and err == ""


# -- permissions, state folder ----------------------------------------------------------------------------


@pytest.mark.parametrize("umask, fmode, dmode", [(0o022, 0o644, 0o755), (0o027, 0o640, 0o750)])
def test_outputs_follow_the_umask(tmp_path, capsys, two_panel_garment, umask, fmode, dmode):
    src = garmageset(tmp_path, two_panel_garment, n_good=1)
    old = os.umask(umask)
    try:
        rc, _, _ = ingest(capsys, src, tmp_path / "out")
        rc2, _, _ = cli(capsys, "rasterize", "--input", str(src), "--out", str(tmp_path / "npz"))
    finally:
        os.umask(old)
    assert rc == 0 and rc2 == 0
    out = tmp_path / "out"
    assert stat.S_IMODE(out.stat().st_mode) == dmode and stat.S_IMODE((out / "raw").stat().st_mode) == dmode
    for f in [out / "manifest.json", out / "raw" / "good-0.obj", out / "raw" / "good-0.json",
              tmp_path / "npz" / "good-0.npz"]:
        assert stat.S_IMODE(f.stat().st_mode) == fmode, f


def test_state_folder_outside_a_checkout(tmp_path, monkeypatch):
    from tasks import env
    from tasks.tracking import tracking_uri

    monkeypatch.delenv("GARMAGE_STATE", raising=False)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    work = tmp_path / "somewhere" / "deeper"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    assert env.state_dir() == tmp_path / "xdg" / "garmagenet"
    assert tracking_uri() == f"sqlite:///{tmp_path / 'xdg' / 'garmagenet' / 'mlflow' / 'mlflow.db'}"
    assert os.listdir(work) == []
    monkeypatch.setenv("XDG_STATE_HOME", "relative")  # not absolute: ignored, as the XDG spec says
    assert env.state_dir() == Path.home() / ".local" / "state" / "garmagenet"
    for f in ("dvc.yaml", "params.yaml"):
        (tmp_path / "somewhere" / f).write_text("")
    assert env.state_dir() == tmp_path / "somewhere" / ".state"
    monkeypatch.setenv("GARMAGE_STATE", str(tmp_path / "explicit"))
    assert env.state_dir() == tmp_path / "explicit"


# -- batches: max_failure_fraction, own bugs --------------------------------------------------------------


def test_max_failure_fraction_and_own_bugs(tmp_path, capsys, two_panel_garment, monkeypatch):
    src = garmageset(tmp_path, two_panel_garment, n_good=1)
    for k in range(3):
        (src / "raw" / f"bad-{k}.obj").write_text("v 1 2 3\n")
    rc, _, _ = ingest(capsys, src, tmp_path / "out")            # 3 of 4 failed, limit 1: written
    assert rc == 1
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(man["failures"]) == 3 and len(man["items"]) == 1
    before = (tmp_path / "out" / "manifest.json").read_bytes()
    rc, out, err = ingest(capsys, src, tmp_path / "out", "--max-failure-fraction", "0.5")
    assert rc == 2 and out == "" and len(err) == 4 and "more than max_failure_fraction 0.5" in err[-1]
    assert (tmp_path / "out" / "manifest.json").read_bytes() == before  # previous output untouched
    # a bug of our own (IndexError raised in our code) is re-raised, not counted as a bad input
    import stages.ingest as si

    def buggy(*a, **k):
        return si._summary(None)  # AttributeError raised inside stages/ingest.py

    monkeypatch.setattr(si, "read_source_file", buggy)
    with pytest.raises(AttributeError):
        main(["ingest", "--source", "garmageset", "--input", str(src), "--out", str(tmp_path / "o2"),
              "--no-log", "--workers", "1", "--max-failure-fraction", "1"])
    assert not (tmp_path / "o2").exists()
    # the same type raised inside a third-party library on a bad file counts as a bad input
    from stages.common import is_own_bug

    try:
        os.environ["__no_such_variable__"]  # KeyError raised inside the standard library
    except KeyError as e:
        assert not is_own_bug(e)
    try:
        buggy()
    except AttributeError as e:
        assert is_own_bug(e)
