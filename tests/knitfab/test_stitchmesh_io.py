"""stitchmesh.json and stitchmesh.obj: round trips, the exact schema, and the reader's errors."""

import json
import re

import numpy as np
import pytest

from knitfab.errors import InvalidInputError
from knitfab.knitmesh import Role, Stitch, StitchMesh
from knitfab.stitchmesh import stitchmesh_from_json, stitchmesh_to_json, stitchmesh_to_obj


def random_mesh(seed=0, n_vertices=40, n_faces=30, n_yarns=4) -> StitchMesh:
    """Arrays of every kind the format holds; not a valid stitch mesh (the reader does not care)."""
    rng = np.random.default_rng(seed)
    vertices = rng.normal(scale=rng.choice([1e-6, 1.0, 1e4]), size=(n_vertices, 3)) * 1.0
    vertices[0] = [0.1, -0.0, 1 / 3]
    vertices[1] = [123456.789, 1e-300, -2.5e7]
    sizes = rng.choice([3, 4, 5], size=n_faces)
    offsets = np.r_[0, np.cumsum(sizes)]
    corners = rng.integers(0, n_vertices, size=offsets[-1])
    roles = rng.integers(0, 3, size=offsets[-1])
    stitch = rng.integers(0, 4, size=n_faces)
    order = rng.permutation(n_faces)
    cuts = np.r_[0, np.sort(rng.choice(np.arange(1, n_faces), size=n_yarns - 1, replace=False)), n_faces]
    return StitchMesh(vertices, offsets, corners, roles, stitch, cuts, order)


def small_mesh() -> StitchMesh:
    """A knit quad and an increase pentagon side by side, one yarn."""
    vertices = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [1.5, 1, 0], [2, 1, 0]]
    W, B, T = Role.WALE, Role.BOTTOM, Role.TOP
    return StitchMesh(np.array(vertices, float), [0, 4, 9], [0, 1, 4, 3, 1, 2, 6, 5, 4],
                      [B, W, T, W, B, W, T, T, W], [Stitch.KNIT, Stitch.INCREASE], [0, 2], [0, 1])


def assert_same(a: StitchMesh, b: StitchMesh):
    for name in ("vertices", "face_offsets", "face_vertices", "halfedge_role", "stitch", "yarn_offsets",
                 "yarn_faces"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    # bit-exact floats, -0.0 included
    assert a.vertices.tobytes() == b.vertices.tobytes()


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_json_round_trip_is_exact(seed):
    sm = random_mesh(seed)
    text = stitchmesh_to_json(sm)
    assert_same(stitchmesh_from_json(text), sm)
    # writing what was read gives the same text
    assert stitchmesh_to_json(stitchmesh_from_json(text)) == text


def test_round_trip_through_a_file(tmp_path):
    sm = random_mesh(3)
    path = tmp_path / "stitchmesh.json"
    path.write_text(stitchmesh_to_json(sm))
    assert_same(stitchmesh_from_json(path), sm)
    assert_same(stitchmesh_from_json(str(path)), sm)
    assert_same(stitchmesh_from_json(path.read_bytes()), sm)


def test_empty_mesh_round_trips():
    sm = StitchMesh(np.zeros((0, 3)), [0], [], [], [], [0], [])
    text = stitchmesh_to_json(sm)
    assert json.loads(text)["faces"] == []
    assert_same(stitchmesh_from_json(text), sm)


# --------------------------------------------------------------------------- the schema

def test_json_holds_exactly_the_spec_schema():
    text = stitchmesh_to_json(small_mesh())
    data = json.loads(text)
    assert list(data) == ["format", "version", "units", "vertices", "faces", "edge_roles", "stitch", "yarns"]
    assert (data["format"], data["version"], data["units"]) == ("knitfab-stitchmesh", 1, "mm")
    assert data["vertices"][5] == [1.5, 1.0, 0.0]
    assert data["faces"] == [[0, 1, 4, 3], [1, 2, 6, 5, 4]]
    assert data["edge_roles"] == [["bottom", "wale", "top", "wale"], ["bottom", "wale", "top", "top", "wale"]]
    assert data["stitch"] == ["knit", "increase"]
    assert data["yarns"] == [[0, 1]]
    assert text.endswith("]}\n")


def test_json_has_one_face_per_line():
    sm = random_mesh(0, n_faces=30)
    lines = stitchmesh_to_json(sm).splitlines()
    face_lines = [line for line in lines if re.fullmatch(r"\s*\[\d+(, \d+){2,4}\]\]?,?", line)]
    role_lines = [line for line in lines if re.fullmatch(r'\s*\["(wale|bottom|top)"(, "(wale|bottom|top)"){2,4}\]\]?,?',
                                                         line)]
    assert len(face_lines) == 30 and len(role_lines) == 30
    num = r"-?\d+(\.\d+(e[-+]\d+)?|e[-+]\d+)"  # a float as Python writes it
    assert sum(1 for line in lines if re.fullmatch(rf"\s*\[{num}, {num}, {num}\]\]?,?", line)) == 40


def test_writer_refuses_what_json_cannot_hold():
    sm = random_mesh(0)
    vertices = sm.vertices.copy()
    vertices[7, 2] = np.nan
    bad = StitchMesh(vertices, sm.face_offsets, sm.face_vertices, sm.halfedge_role, sm.stitch, sm.yarn_offsets,
                     sm.yarn_faces)
    with pytest.raises(ValueError, match="vertex 7 has a non-finite coordinate"):
        stitchmesh_to_json(bad)
    roles = sm.halfedge_role.copy()
    roles[4] = 3
    bad = StitchMesh(sm.vertices, sm.face_offsets, sm.face_vertices, roles, sm.stitch, sm.yarn_offsets,
                     sm.yarn_faces)
    with pytest.raises(ValueError, match=r"halfedge_role\[4\] is 3"):
        stitchmesh_to_json(bad)


# --------------------------------------------------------------------------- reader errors

def mutated(change) -> str:
    data = json.loads(stitchmesh_to_json(small_mesh()))
    change(data)
    return json.dumps(data)


def setter(key, value):
    return lambda d: d.__setitem__(key, value)


def item(key, i, value):
    return lambda d: d[key].__setitem__(i, value)


def sub(key, i, k, value):
    return lambda d: d[key][i].__setitem__(k, value)


@pytest.mark.parametrize("change, message", [
    (setter("format", "obj"), 'not a knitfab stitch mesh (format is "obj", expected "knitfab-stitchmesh")'),
    (lambda d: d.pop("format"), 'not a knitfab stitch mesh (no "format" key, expected "knitfab-stitchmesh")'),
    (setter("version", 2), "unsupported stitch-mesh version 2 (this knitfab reads version 1)"),
    (setter("version", "1"), 'unsupported stitch-mesh version "1" (this knitfab reads version 1)'),
    (setter("version", True), "unsupported stitch-mesh version true (this knitfab reads version 1)"),
    (lambda d: d.pop("yarns"), 'missing key "yarns"'),
    (lambda d: [d.pop("stitch"), d.pop("faces")], 'missing keys "faces", "stitch"'),
    (setter("units", "cm"), 'units are "cm"; version 1 stitch meshes are in "mm"'),
    (setter("vertices", {}), "vertices must be a list of [x, y, z], got an object"),
    (item("vertices", 2, [1, 2]), r"vertices[2] is not an [x, y, z] triple"),
    (sub("vertices", 3, 1, "1.0"), "vertices[3][1] is a string, not a coordinate"),
    (sub("vertices", 3, 1, None), "vertices[3][1] is null, not a coordinate"),
    (sub("vertices", 4, 2, float("nan")), "vertices[4][2] is nan, not a finite coordinate"),
    (sub("vertices", 4, 0, float("-inf")), "vertices[4][0] is -inf, not a finite coordinate"),
    (setter("faces", 3), "faces must be a list of lists, got a number"),
    (item("faces", 1, 7), "faces[1] must be a list, got a number"),
    (sub("faces", 1, 2, 2.0), "faces[1][2] is a number, not a vertex index"),
    (sub("faces", 1, 2, True), "faces[1][2] is true, not a vertex index"),
    (sub("faces", 1, 3, 7), "faces[1][3] is vertex 7, but there are 7 vertices"),
    (sub("faces", 0, 0, -1), "faces[0][0] is vertex -1, but there are 7 vertices"),
    (sub("faces", 0, 1, 2 ** 80), f"faces[0][1] is vertex {2 ** 80}, but there are 7 vertices"),
    (lambda d: d["edge_roles"].pop(), "edge_roles has 1 entries for 2 faces"),
    (lambda d: d["edge_roles"][1].pop(), "edge_roles[1] has 4 roles for the 5 corners of faces[1]"),
    (sub("edge_roles", 1, 3, "side"), 'edge_roles[1][3] is "side", expected one of "wale", "bottom", "top"'),
    (sub("edge_roles", 0, 0, 1), 'edge_roles[0][0] is 1, expected one of "wale", "bottom", "top"'),
    (lambda d: d["stitch"].append("knit"), "stitch has 3 entries for 2 faces"),
    (setter("stitch", "knit"), "stitch must be a list of names, got a string"),
    (item("stitch", 1, "purl"), 'stitch[1] is "purl", expected one of "knit", "increase", "decrease", "row_end"'),
    (sub("yarns", 0, 1, 2), "yarns[0][1] is face 2, but there are 2 faces"),
    (item("yarns", 0, 0), "yarns[0] must be a list, got a number"),
])
def test_reader_names_the_problem(change, message):
    with pytest.raises(InvalidInputError) as err:
        stitchmesh_from_json(mutated(change), source="m.json")
    assert str(err.value) == f"m.json: {message}"
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("text, message", [
    ("{not json", "not JSON (Expecting property name enclosed in double quotes at line 1 column 2)"),
    ('{"format": "knitfab-stitchmesh",\n "version": 1,,}', "not JSON (Expecting property name enclosed in "
                                                          "double quotes at line 2 column 15)"),
    ("  [1, 2]", None),  # not starting with "{": taken as a (missing) path
])
def test_reader_refuses_text_that_is_not_json(text, message):
    with pytest.raises(InvalidInputError) as err:
        stitchmesh_from_json(text, source="m.json")
    if message:
        assert str(err.value) == f"m.json: {message}"
    else:
        assert str(err.value).startswith("m.json: cannot read")


def test_reader_names_the_file(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("[1, 2, 3]")
    with pytest.raises(InvalidInputError, match=re.escape(f"{path}: not a knitfab stitch mesh: expected a JSON "
                                                          "object, got a list")):
        stitchmesh_from_json(path)
    path.write_bytes(b'{"format": "\xff"}')
    with pytest.raises(InvalidInputError, match=re.escape(f"{path}: not UTF-8 text (byte 12)")):
        stitchmesh_from_json(path)
    missing = tmp_path / "missing.json"
    with pytest.raises(InvalidInputError, match=re.escape(f"{missing}: cannot read (No such file or directory)")):
        stitchmesh_from_json(missing)
    with pytest.raises(InvalidInputError, match=r"^stitchmesh\.json: missing key"):
        stitchmesh_from_json('{"format": "knitfab-stitchmesh", "version": 1}')


def test_reader_takes_text_or_paths_only():
    with pytest.raises(TypeError, match="expected JSON text or a path, got dict"):
        stitchmesh_from_json({"format": "knitfab-stitchmesh"})


# --------------------------------------------------------------------------- OBJ

def parse_obj(text: str):
    vertices, groups, group = [], {}, None
    for line in text.splitlines():
        word, *rest = line.split()
        if word == "v":
            vertices.append([float(x) for x in rest])
        elif word == "g":
            group = rest[0]
            assert group not in groups, "each group once"
            groups[group] = []
        elif word == "f":
            groups[group].append([int(x) - 1 for x in rest])
    return np.array(vertices), groups


def test_obj_groups_faces_by_stitch_type():
    sm = random_mesh(4, n_faces=50)
    text = stitchmesh_to_obj(sm, ["knitfab 0.1.0 stitchmesh.obj", "50 faces"])
    assert text.startswith("# knitfab 0.1.0 stitchmesh.obj\n# 50 faces\nv ")
    vertices, groups = parse_obj(text)
    np.testing.assert_allclose(vertices, sm.vertices, rtol=1e-8, atol=1e-300)
    faces = sm.mesh().faces()
    present = [s for s in Stitch if np.any(sm.stitch == s)]
    assert list(groups) == [s.json_name for s in present]
    for s in present:
        assert groups[s.json_name] == [faces[f] for f in np.flatnonzero(sm.stitch == s)]


def test_obj_leaves_out_empty_groups():
    text = stitchmesh_to_obj(small_mesh())
    assert text.splitlines()[7:] == ["g knit", "f 1 2 5 4", "g increase", "f 2 3 7 6 5"]
    assert not text.startswith("#")
