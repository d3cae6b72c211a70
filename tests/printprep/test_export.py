import io
import struct

import numpy as np
import pytest

from printprep.export import BED_CENTRE, stl_bytes, threemf_bytes
from printprep.solids import build_solids
from printprep.sweep import SweepOptions, sweep
from printprep.validate import read_3mf
from tests.printprep.yarns import hopf_link


@pytest.fixture(scope="module")
def link_meshes():
    sw = sweep(hopf_link(6.0), [True, True], SweepOptions(2.0, 0.1))
    solids, _ = build_solids(sw)
    return [(s.vertices, s.triangles) for s in solids], solids


def test_binary_stl_round_trips_through_trimesh(link_meshes):
    import trimesh

    meshes, solids = link_meshes
    data = stl_bytes(meshes, "solid-looking header")
    assert not data[:5].lower() == b"solid"                   # an ASCII reader must not take it for text
    n = struct.unpack("<I", data[80:84])[0]
    assert n == sum(len(t) for _, t in meshes) and len(data) == 84 + 50 * n
    mesh = trimesh.load(io.BytesIO(data), file_type="stl")
    assert len(mesh.faces) == n and mesh.is_watertight
    assert mesh.volume == pytest.approx(sum(s.volume for s in solids), rel=1e-4)


def test_3mf_holds_each_yarn_as_an_object_and_all_of_them_as_one_build_item(link_meshes, tmp_path):
    import lib3mf

    meshes, _ = link_meshes
    path = tmp_path / "print.3mf"
    path.write_bytes(threemf_bytes(meshes, metadata={"Application": "knitfab test", "printer": "fdm-pla"}))
    model = lib3mf.get_wrapper().CreateModel()
    model.QueryReader("3mf").ReadFromFile(str(path))     # the reference implementation reads it
    assert model.GetUnit() == lib3mf.ModelUnit.MilliMeter
    objects = model.GetMeshObjects()
    found = []
    while objects.MoveNext():
        o = objects.GetCurrentMeshObject()
        found.append((o.GetName(), o.GetTriangleCount(), o.IsManifoldAndOriented()))
    assert found == [(f"yarn {k + 1}", len(t), True) for k, (_, t) in enumerate(meshes)]
    groups = model.GetComponentsObjects()
    assert groups.MoveNext() and groups.GetCurrentComponentsObject().GetComponentCount() == 2
    items = model.GetBuildItems()
    assert items.Count() == 1
    metadata = model.GetMetaDataGroup()
    named = {(metadata.GetMetaData(i).GetName(), metadata.GetMetaData(i).GetValue())
             for i in range(metadata.GetMetaDataCount())}
    assert ("Application", "knitfab test") in named and ("printer", "fdm-pla") in named
    # the build item puts the print on the bed: lowest point at z = 0, footprint centred
    items.MoveNext()
    move = np.array(items.GetCurrent().GetObjectTransform().Fields)[3]
    V = np.concatenate([v for v, _ in meshes])
    assert move[2] == pytest.approx(-V[:, 2].min(), abs=1e-4)
    assert move[0] + 0.5 * (V[:, 0].min() + V[:, 0].max()) == pytest.approx(BED_CENTRE[0], abs=1e-3)
    # the geometry comes back (to the 6 significant digits written), in trimesh too
    back = read_3mf(path)
    for (_, V2, T2), (V1, T1) in zip(back, meshes):
        assert np.array_equal(T2, T1) and np.abs(V2 - V1).max() < 1e-4
    import trimesh

    scene = trimesh.load(path)
    assert sum(len(g.faces) for g in scene.geometry.values()) == sum(len(t) for _, t in meshes)
