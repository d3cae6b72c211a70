import contextlib
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from knitfab import topology
from knitfab.errors import InvalidInputError
from pipeline.loading import MeshFormat, Units, load_mesh, parse_obj, parse_off

REPO = Path(__file__).resolve().parents[2]


def faces_of(poly):
    return poly.faces()


# --------------------------------------------------------------------------- OBJ parser

def test_obj_records_with_texture_and_normal_indices():
    data = b"""# a comment
o thing
v 0 0 0
v 1 0 0
v 1 1 0 0.5 0.5 0.5
v 0 1 0
vt 0 0
vn 0 0 1
s 1
f 1/1/1 2/1/1 3/1/1
f 1//1 3//1 4//1   # trailing comment
"""
    poly = parse_obj(data, source="m.obj")
    np.testing.assert_array_equal(poly.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    assert faces_of(poly) == [[0, 1, 2], [0, 2, 3]]


def test_obj_negative_indices_are_relative_to_the_vertices_so_far():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3/2 -1 -2\n"
    assert faces_of(parse_obj(data, source="m.obj")) == [[0, 1, 2], [1, 3, 2]]


def test_obj_polygons_are_kept_and_fan_triangulated_on_load(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_bytes(b"v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\nv 0.5 1.5 0\r\nf 1 2 3 5 4\r\n")
    poly = parse_obj(path.read_bytes(), source="m.obj")
    assert faces_of(poly) == [[0, 1, 2, 4, 3]]
    loaded = load_mesh(path)
    assert loaded.file_faces == 1 and loaded.mesh.n_faces == 3
    np.testing.assert_array_equal(loaded.mesh.faces, [[0, 1, 2], [0, 2, 4], [0, 4, 3]])


@pytest.mark.parametrize("data, message", [
    (b"v 0 0 0\nv 1 0 0\n\nf 1 2\n", r"^m\.obj: line 4: a face needs at least 3 vertices, found 2$"),
    (b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", r"^m\.obj: line 2: vertex coordinates are not numbers$"),
    (b"v 0 0\n", r"^m\.obj: line 1: a vertex needs 3 coordinates, found 2$"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", r"^m\.obj: line 4: face vertex indices are not integers$"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", r"^m\.obj: line 4: vertex index 0 \(OBJ counts vertices from 1\)$"),
    (b"v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n",
     r"^m\.obj: line 3: relative vertex index -3, but only 2 vertices precede it$"),
    (b"v 0 0 0\x00\n", r"^m\.obj: not a text OBJ file"),
])
def test_obj_parse_errors_name_the_line(data, message):
    with pytest.raises(InvalidInputError, match=message):
        parse_obj(data, source="m.obj")


def test_obj_index_past_the_end(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(InvalidInputError, match=r"m\.obj: 1 face refers to missing vertices, e\.g\. triangle 1 "
                                                r"uses vertex index 8, but there are 3 vertices"):
        load_mesh(path)


# --------------------------------------------------------------------------- OFF parser

@pytest.mark.parametrize("data", [
    b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n",
    b"OFF 4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n",
    b"# comment\nCOFF\n\n4 2 5\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n1 1 0 0 0 0 0\n0 1 0 1 1 1 1\n"
    b"3 0 1 2 0.5 0.5 0.5\n3 0 2 3 # last\n",
])
def test_off_variants(data):
    poly = parse_off(data, source="m.off")
    np.testing.assert_array_equal(poly.vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    assert faces_of(poly) == [[0, 1, 2], [0, 2, 3]]


def test_off_polygon():
    poly = parse_off(b"OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n", source="m.off")
    assert faces_of(poly) == [[0, 1, 2, 3]]


@pytest.mark.parametrize("data, message", [
    (b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n", r"^m\.off: the file ends early: the header promises 4 vertices and 2 "
                                           r"faces, found 3 vertex and 0 face lines$"),
    (b"PLY\n", r"^m\.off: not an OFF file"),
    (b"OFF BINARY\n", r"binary OFF files are not supported"),
    (b"4OFF\n", r"OFF variant 4OFF is not supported"),
    (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 x\n3 0 1 2\n", r"^m\.off: line 5: vertex coordinates are not numbers$"),
    (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", r"^m\.off: line 6: a face of 3 vertices with 2 indices"),
    (b"OFF\nthree 1 0\n", r"^m\.off: line 2: the vertex and face counts are not integers$"),
])
def test_off_parse_errors(data, message):
    with pytest.raises(InvalidInputError, match=message):
        parse_off(data, source="m.off")


# --------------------------------------------------------------------------- every format round-trips

@pytest.mark.parametrize("file_type, suffix, kwargs", [
    ("obj", "obj", {}),
    ("off", "off", {}),
    ("ply", "ply", {"encoding": "ascii"}),
    ("ply", "ply", {"encoding": "binary"}),
    ("stl_ascii", "stl", {}),
    ("stl", "stl", {}),
    ("glb", "glb", {}),
])
@pytest.mark.parametrize("name", ["torus", "open_cylinder"])
def test_round_trip_through_trimesh_writers(tmp_path, shapes, name, file_type, suffix, kwargs):
    import trimesh

    vertices, faces = getattr(shapes, name)()
    source = trimesh.Trimesh(vertices, faces, process=False)
    path = tmp_path / f"{name}.{suffix}"
    data = source.export(file_type=file_type, **kwargs)
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    loaded = load_mesh(path)
    assert loaded.format is MeshFormat(suffix)
    assert (loaded.mesh.n_vertices, loaded.mesh.n_faces) == (len(vertices), len(faces))
    assert loaded.mesh.area() == pytest.approx(source.area, rel=1e-5)
    expected = topology.summarize(source_mesh := loaded.mesh)
    assert expected.genus == topology.summarize(type(source_mesh)(vertices, faces)).genus
    assert loaded.warnings == ()


def test_upper_case_extension(tmp_path, shapes, obj_file):
    path = obj_file(shapes.sphere(1), "BALL.OBJ")
    assert load_mesh(path).format is MeshFormat.OBJ


# --------------------------------------------------------------------------- units and scale

@pytest.mark.parametrize("units, factor", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0), ("in", 25.4)])
def test_units_are_a_pure_scale(shapes, obj_file, units, factor):
    vertices, faces = shapes.sphere(1, radius=2.0, center=(3.0, -1.0, 7.0))
    loaded = load_mesh(obj_file((vertices, faces)), units=units)
    assert loaded.units is Units(units) and loaded.scale == factor
    np.testing.assert_allclose(loaded.mesh.vertices, vertices * factor)


def test_scale_to_sets_the_longest_side_about_the_origin(shapes, obj_file):
    vertices, faces = shapes.open_cylinder(radius=5.0, height=40.0)
    vertices = vertices + [100.0, 0.0, 0.0]
    loaded = load_mesh(obj_file((vertices, faces)), scale_to=150.0)
    extent = np.ptp(loaded.mesh.vertices, axis=0)
    assert extent.max() == pytest.approx(150.0)
    assert loaded.scale == pytest.approx(150.0 / 40.0)
    np.testing.assert_allclose(loaded.mesh.vertices, vertices * loaded.scale)
    assert loaded.warnings == ()


def test_scale_to_overrides_units_with_a_warning(shapes, obj_file):
    loaded = load_mesh(obj_file(shapes.sphere(1)), units="cm", scale_to=30.0)
    assert np.ptp(loaded.mesh.vertices, axis=0).max() == pytest.approx(30.0)
    assert loaded.warnings == ("units 'cm' have no effect: scale_to sets the size",)


def test_bad_units_and_scale(shapes, obj_file):
    path = obj_file(shapes.sphere(1))
    with pytest.raises(InvalidInputError, match=r"^unknown units 'ft'; use one of mm, cm, m, in$"):
        load_mesh(path, units="ft")
    with pytest.raises(InvalidInputError, match=r"^scale_to must be a positive length in mm, got -3"):
        load_mesh(path, scale_to=-3)


def test_loaded_input_records_the_file(shapes, obj_file):
    path = obj_file(shapes.merge(shapes.sphere(1), shapes.torus()))
    loaded = load_mesh(path)
    assert loaded.path == path and loaded.file_size == path.stat().st_size
    assert loaded.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert (loaded.file_vertices, loaded.file_faces) == (42 + 512, 80 + 1024)
    assert [c.n_faces for c in loaded.components] == [80, 1024]


# --------------------------------------------------------------------------- bad files

def test_missing_file(tmp_path):
    with pytest.raises(InvalidInputError, match=r"nothing\.obj: no such file$"):
        load_mesh(tmp_path / "nothing.obj")


def test_folder_instead_of_file(tmp_path):
    folder = tmp_path / "models.obj"
    folder.mkdir()
    with pytest.raises(InvalidInputError, match=r"models\.obj: is a folder, not a mesh file$"):
        load_mesh(folder)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can read files without permission")
def test_file_without_read_permission(tmp_path, shapes, obj_file):
    path = obj_file(shapes.sphere(1))
    path.chmod(0)
    with pytest.raises(InvalidInputError, match=r"mesh\.obj: cannot read the file \(permission denied\)$"):
        load_mesh(path)


def test_permission_error_is_reported(tmp_path, shapes, obj_file, monkeypatch):
    path = obj_file(shapes.sphere(1))

    def refuse(self):
        raise PermissionError(13, "Permission denied", str(self))
    monkeypatch.setattr(Path, "read_bytes", refuse)
    with pytest.raises(InvalidInputError, match=r"mesh\.obj: cannot read the file \(permission denied\)$"):
        load_mesh(path)


def test_unknown_format(tmp_path):
    path = tmp_path / "model.dae"
    path.write_text("<COLLADA/>")
    with pytest.raises(InvalidInputError, match=r"model\.dae: unknown mesh format '\.dae'; knitfab reads "
                                                r"\.obj, \.off, \.ply, \.stl, \.glb, \.json, \.bcc$"):
        load_mesh(path)
    bare = tmp_path / "model"
    bare.write_text("v 0 0 0\n")
    with pytest.raises(InvalidInputError, match=r"unknown mesh format \(no file extension\)"):
        load_mesh(bare)


@pytest.mark.parametrize("suffix, data, message", [
    ("obj", b"", r"the file is empty$"),
    ("obj", b"# only comments\nv 0 0 0\nv 1 0 0\n", r"no faces \(read 2 vertices and no face\)$"),
    ("stl", b"this is not an stl file at all, sorry" * 3, r"cannot read as STL"),
    ("ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n", r"no faces"),
    ("glb", b"glTF garbage", r"cannot read as GLB"),
])
def test_unparseable_or_empty_files(tmp_path, suffix, data, message):
    path = tmp_path / f"bad.{suffix}"
    path.write_bytes(data)
    with pytest.raises(InvalidInputError, match=rf"^{re.escape(str(path))}: .*{message}"):
        load_mesh(path)


def test_input_file_is_never_modified(tmp_path, shapes, obj_file):
    vertices, faces = shapes.sphere(2)
    vertices = vertices.copy()
    faces = faces.copy()
    faces[:30] = faces[:30, ::-1]  # needs orientation repair
    path = obj_file((np.vstack([vertices, [[9, 9, 9]]]), faces))
    before = hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns
    loaded = load_mesh(path, units="cm")
    assert loaded.warnings  # it did clean something
    assert (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns) == before


def test_loading_obj_does_not_import_trimesh(tmp_path, shapes, obj_file):
    path = obj_file(shapes.sphere(1))
    code = (f"import sys; from pipeline.loading import load_mesh; load_mesh({str(path)!r}); "
            f"print('trimesh' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert result.stdout.strip() == "False"


# --------------------------------------------------------------------------- the real models

def _manifest(models_dir):
    return {entry["file"]: entry for entry in json.loads((models_dir / "manifest.json").read_text())}


BAD_MODELS = {
    "moebius.obj": r"the surface is not orientable",
    "triple_vierbein.obj": r"20 non-manifold edges \(",
}


@pytest.mark.models
def test_every_good_model_loads_with_its_topology(models_dir):
    manifest = _manifest(models_dir)
    for name, entry in sorted(manifest.items()):
        if name in BAD_MODELS or name == "hourglass_ico.obj":  # split in two (the next test)
            continue
        loaded = load_mesh(models_dir / name)
        summary = topology.summarize(loaded.mesh)
        assert (summary.n_components, summary.n_boundary_loops, summary.genus) == \
            (entry["components"], entry["boundary_loops"], entry["genus"]), name
        assert loaded.file_faces == entry["faces"], name
        assert len(topology.orientation_conflicts(loaded.mesh)) == 0, name
        if entry["closed"]:
            p = loaded.mesh.vertices[loaded.mesh.faces]
            assert np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() > 0, name


@pytest.mark.models
def test_a_vertex_where_two_parts_touch_is_split_with_a_warning(models_dir):
    loaded = load_mesh(models_dir / "hourglass_ico.obj")
    assert len(topology.non_manifold_vertices(loaded.mesh)) == 0
    assert len(loaded.components) == 2
    assert [w for w in loaded.warnings if w.startswith("split 1 non-manifold vertex where parts of the surface")]


@pytest.mark.models
@pytest.mark.parametrize("name", sorted(BAD_MODELS))
def test_bad_models_are_refused_with_their_problem(models_dir, name):
    with pytest.raises(InvalidInputError, match=rf"^{re.escape(str(models_dir / name))}: {BAD_MODELS[name]}"):
        load_mesh(models_dir / name)


@pytest.mark.models
def test_models_are_not_modified_by_loading(models_dir):
    for path in sorted(models_dir.glob("*.o*")):
        before = hashlib.sha256(path.read_bytes()).hexdigest()
        with contextlib.suppress(InvalidInputError):  # the bad models are refused: still not modified
            load_mesh(path, scale_to=100)
        assert hashlib.sha256(path.read_bytes()).hexdigest() == before
