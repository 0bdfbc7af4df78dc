import numpy as np
import pytest

from garmage.garment import Garment, GarmentMeta
from garmage.io.garmageset import read_captions, write_captions, write_garmageset
from garmage.io.obj import FormatError, parse_obj, read_obj, write_obj
from garmage.io import iter_source


def _max_err(a: Garment, b: Garment) -> float:
    return max(max(np.abs(p.xyz - q.xyz).max(), np.abs(p.uv - q.uv).max()) for p, q in zip(a.panels, b.panels))


def test_round_trip_same_garment(tmp_path, two_panel_garment):
    g = two_panel_garment
    path = write_obj(g, tmp_path / "raw" / "g-001.obj")
    h = read_obj(path)
    assert h.id == g.id and [p.id for p in h.panels] == ["front", "back"]
    assert _max_err(g, h) <= 1e-6
    assert all(np.array_equal(p.faces, q.faces) for p, q in zip(g.panels, h.panels))
    assert np.array_equal(h.stitches, g.stitches)
    assert h.labels == g.labels and h.meta == g.meta
    assert all(np.allclose(p.warp, q.warp) for p, q in zip(g.panels, h.panels))
    # written again, the bytes are identical (OBJ and sidecar)
    again = write_obj(h, tmp_path / "again" / "g-001.obj")
    assert again.read_bytes() == path.read_bytes()
    assert again.with_suffix(".json").read_bytes() == path.with_suffix(".json").read_bytes()


def test_obj_text_follows_garmageset_convention(tmp_path, two_panel_garment):
    path = write_obj(two_panel_garment, tmp_path / "x.obj", with_sidecar=False)
    lines = path.read_text().splitlines()
    v = [ln for ln in lines if ln.startswith("v ")]
    vt = [ln for ln in lines if ln.startswith("vt ")]
    vn = [ln for ln in lines if ln.startswith("vn ")]
    assert len(v) == len(vt) == len(vn) == 60
    # millimetres: first vertex of the front at y ~ 1000 mm
    assert 990 < float(v[0].split()[2]) < 1010
    assert [ln for ln in lines if ln.startswith("g ")] == ["g front", "g back"]
    faces = [ln for ln in lines if ln.startswith("f ")]
    assert len(faces) == 80
    # 1-based, v/vt/vn share one index
    first = faces[0].split()[1].split("/")
    assert first[0] == first[1] == first[2] == "1"
    st = [ln for ln in lines if ln.startswith("l ")]
    assert st[0] == "l 1 31" and len(st) == 10
    assert not (tmp_path / "x.json").exists()
    # no sidecar: labels unknown, geometry still exact
    h = read_obj(path)
    assert h.labels == ["unknown", "unknown"] and _max_err(two_panel_garment, h) <= 1e-6


def test_reader_accepts_obj_variants(tmp_path):
    text = """# quad panel, negative indices, v//vn faces, polyline stitch
v 0 1000 0
v 100 1000 0
v 100 1100 0
v 0 1100 0
vt 0 0
vt 100 0
vt 100 100
vt 0 100
vn 0 0 1
g a
f 1/1 2/2 3/3 4/4
v 0 1000 -50
v 100 1000 -50
v 100 1100 -50
vt 0 0
vt 100 0
vt 100 100
g b
f -3//1 -2//1 -1//1
l 1 5 6
"""
    g = parse_obj(text, "mem.obj", "mem")
    assert [p.n_faces for p in g.panels] == [2, 1]  # quad fan-triangulated
    assert g.panels[1].n_vertices == 3
    assert g.stitches.tolist() == [[[0, 0], [1, 0]], [[1, 0], [1, 1]]]
    assert g.panels[0].area_2d == pytest.approx(0.01)
    assert g.panels[1].xyz[0].tolist() == pytest.approx([0, 1.0, -0.05])


@pytest.mark.parametrize(
    "body, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "no 'vt' lines"),
        ("v 0 0 0\nvt 0 0\nf 0 1 2\n", "index 0 (OBJ indices are 1-based)"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1 2 7\n", "index 7 out of range"),
        ("v 0 0 zero\nvt 0 0\n", "malformed 'v' line"),
        ("vt 0 0\n", "no vertices"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n", "no faces"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\ng a\nf 1 2 3\ng b\nf 2 4 3\n",
         "vertex 2 is used by groups 'a' and 'b'"),
        ("v 0 0 0\nv 100 0 0\nv 0 100 0\nvt 0 0\nvt 100 0\nvt 0 100\nf 1 2 3\nl 1\n", "stitch line needs two"),
        ("v 0 0 0\nv 0 0 0\nv 0 0 0\nvt 0 0\nvt 0 0\nvt 0 0\nf 1 2 3\n", "zero-area panel in 2D"),
        ("v nan 0 0\nv 100 0 0\nv 0 100 0\nvt 0 0\nvt 100 0\nvt 0 100\nf 1 2 3\n", "non-finite 3D coordinate"),
    ],
)
def test_bad_obj_files(tmp_path, body, message):
    p = tmp_path / "broken.obj"
    p.write_text(body)
    with pytest.raises(FormatError) as ei:
        read_obj(p)
    msg = str(ei.value)
    assert str(p) in msg and message in msg and "\n" not in msg


def test_sidecar_mismatch_is_an_error(tmp_path, two_panel_garment):
    path = write_obj(two_panel_garment, tmp_path / "g.obj")
    side = tmp_path / "g.json"
    side.write_text(side.read_text().replace('"front"', '"frontx"'))
    with pytest.raises(FormatError, match="sidecar panels do not match"):
        read_obj(path)
    side.write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_obj(path)


def test_captions_csv_with_commas(tmp_path):
    caps = {"b1": "dress, a-line, knee length", "a0": "tops, t-shirt"}
    write_captions(caps, tmp_path / "captions.csv")
    assert (tmp_path / "captions.csv").read_text() == "a0,tops, t-shirt\nb1,dress, a-line, knee length\n"
    assert read_captions(tmp_path / "captions.csv") == caps
    (tmp_path / "q.csv").write_text('x,"skirts, flared"\n\ny,pants\n')
    assert read_captions(tmp_path / "q.csv") == {"x": "skirts, flared", "y": "pants"}


def test_garmageset_folder_round_trip_and_bad_file(tmp_path, two_panel_garment):
    g2 = Garment("g-002", two_panel_garment.panels, two_panel_garment.stitches[:3],
                 GarmentMeta("tops", {}, "tops, cropped", "test"))
    write_garmageset([two_panel_garment, g2], tmp_path)
    (tmp_path / "raw" / "g-002.json").unlink()  # caption then comes from captions.csv only
    (tmp_path / "raw" / "zz-bad.obj").write_text("v 1 2 3\n")
    got = list(iter_source("garmageset", tmp_path))
    assert [p.name for p, _ in got] == ["g-001.obj", "g-002.obj", "zz-bad.obj"]
    ok = {p.stem: g for p, g in got if isinstance(g, Garment)}
    assert ok["g-002"].meta.caption == "tops, cropped" and len(ok["g-002"].stitches) == 3
    assert ok["g-002"].meta.source == "garmageset:g-002.obj"
    assert isinstance(got[2][1], FormatError)
