import json
import os
import stat

import numpy as np
import pytest

from knitfab.mesh import PolyMesh
from pipeline.artifacts import atomic_write, format_json, format_obj
from pipeline.loading import parse_obj


def test_atomic_write_replaces_the_file_and_leaves_nothing_else(tmp_path):
    target = tmp_path / "remesh.obj"
    target.write_text("old")
    atomic_write(target, "new text")
    assert target.read_text() == "new text"
    assert [p.name for p in tmp_path.iterdir()] == ["remesh.obj"]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask


def test_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, monkeypatch):
    target = tmp_path / "run.json"
    target.write_text("complete old run")

    def broken_fsync(fd):
        raise OSError(5, "Input/output error")
    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        atomic_write(target, b"half")
    assert target.read_text() == "complete old run"
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]


def test_format_obj_round_trips_mixed_faces():
    vertices = np.array([[0, 0, 0], [1.5, 0, 0], [1.5, 1, 0], [0, 1, 0], [0.123456789012, 2, -1e-7]])
    mesh = PolyMesh.from_faces(vertices, [[0, 1, 2, 3], [3, 2, 4], [0, 3, 4]])
    text = format_obj(mesh, ["knitfab test", "second line"])
    assert text.splitlines()[:3] == ["# knitfab test", "# second line", "v 0 0 0"]
    assert text.splitlines()[-3:] == ["f 1 2 3 4", "f 4 3 5", "f 1 4 5"]
    back = parse_obj(text.encode(), source="x.obj")
    np.testing.assert_allclose(back.vertices, vertices, rtol=1e-9, atol=1e-12)
    assert back.faces() == mesh.faces()


def test_format_obj_is_deterministic():
    rng = np.random.default_rng(1)
    mesh = PolyMesh.from_faces(rng.normal(size=(50, 3)), rng.integers(0, 50, size=(40, 4)))
    assert format_obj(mesh) == format_obj(PolyMesh(mesh.vertices.copy(), mesh.face_offsets, mesh.face_vertices))


def test_format_json_takes_numpy_values():
    text = format_json({"n": np.int32(3), "x": np.float64(0.5), "a": np.arange(3), "ok": np.bool_(True)})
    assert json.loads(text) == {"n": 3, "x": 0.5, "a": [0, 1, 2], "ok": True}
    with pytest.raises(TypeError):
        format_json({"bad": object()})
