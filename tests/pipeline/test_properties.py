"""Property-based tests (hypothesis): malformed and random meshes get a clean error or a valid result.

The contract every input must meet: the loaders and the pipeline either
succeed with output that passes its validators (a manifold, consistently
oriented surface; a remesh of triangles and quads), or raise
``InvalidInputError`` / ``KnitfabError`` whose message is one line naming the
file. Nothing else escapes, and a failed run writes no output file.
"""

import json

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from knitfab import topology  # noqa: E402
from knitfab.errors import InvalidInputError, KnitfabError  # noqa: E402
from knitfab.mesh import TriMesh  # noqa: E402
from pipeline.loading import load_mesh  # noqa: E402

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow], derandomize=True)


def assert_clean_error(exc: Exception, source: str) -> None:
    message = str(exc)
    assert message and "\n" not in message, message
    assert message.startswith(source), message


def load_or_refuse(path):
    """``load_mesh(path)``, or None when it refuses the file with a clean one-line error."""
    try:
        return load_mesh(path)
    except InvalidInputError as exc:
        hypothesis.event("refused: " + str(exc).split(": ")[1][:40])
        assert_clean_error(exc, str(path))
        return None


def assert_valid_surface(mesh: TriMesh) -> None:
    assert mesh.n_faces > 0
    assert np.isfinite(mesh.vertices).all()
    assert mesh.faces.min() >= 0 and mesh.faces.max() < mesh.n_vertices
    topo = topology.edge_topology(mesh)
    assert len(topology.non_manifold_edges(mesh, topo)) == 0
    assert len(topology.non_manifold_vertices(mesh, topo)) == 0
    assert len(topology.orientation_conflicts(mesh, topo)) == 0
    corners = mesh.faces
    assert not ((corners[:, 0] == corners[:, 1]) | (corners[:, 1] == corners[:, 2])
                | (corners[:, 0] == corners[:, 2])).any()


# --------------------------------------------------------------------------- OBJ text, malformed

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
    st.integers(-3, 3).map(str),
    st.sampled_from(["1e400", "-0", "nan", "x", "", "1.5.2", "0x10"]))
indices = st.one_of(st.integers(-6, 8).map(str), st.sampled_from(["1/2", "2//3", "3/1/1", "a", "0", "-1"]))
obj_line = st.one_of(
    st.tuples(st.just("v"), st.lists(numbers, min_size=0, max_size=5)).map(lambda t: " ".join([t[0], *t[1]])),
    st.tuples(st.just("f"), st.lists(indices, min_size=0, max_size=6)).map(lambda t: " ".join([t[0], *t[1]])),
    st.sampled_from(["# comment", "vt 0 0", "vn 0 0 1", "o part", "g group", "usemtl m", "s off", "",
                     "l 1 2", "mtllib x.mtl", "\x00\x01", "v 0 0 0 1", "f 1 2 3 4 5"]),
)


@settings(max_examples=150, **SETTINGS)
@given(lines=st.lists(obj_line, min_size=0, max_size=30))
def test_any_obj_text_loads_cleanly_or_fails_with_one_line(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("obj") / "model.obj"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogateescape")
    loaded = load_or_refuse(path)
    if loaded is None:
        return
    assert_valid_surface(loaded.mesh)
    assert sum(c.n_faces for c in loaded.components) == loaded.mesh.n_faces


@settings(max_examples=60, **SETTINGS)
@given(data=st.binary(min_size=0, max_size=400), suffix=st.sampled_from([".obj", ".off", ".ply", ".stl", ".glb"]))
def test_any_bytes_load_cleanly_or_fail_with_one_line(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("bytes") / f"model{suffix}"
    path.write_bytes(data)
    loaded = load_or_refuse(path)
    if loaded is None:
        return
    assert_valid_surface(loaded.mesh)


# --------------------------------------------------------------------------- random triangle soups

@st.composite
def soups(draw):
    """Few vertices on a coarse grid (coincident points, collinear triples), random triangles over them."""
    n = draw(st.integers(3, 14))
    grid = draw(st.lists(st.tuples(*[st.integers(0, 3)] * 3), min_size=n, max_size=n))
    vertices = np.array(grid, dtype=float) * 10.0
    m = draw(st.integers(1, 30))
    faces = np.array(draw(st.lists(st.tuples(*[st.integers(0, n - 1)] * 3), min_size=m, max_size=m)))
    return vertices, faces


@settings(max_examples=200, **SETTINGS)
@given(soup=soups(), flip=st.lists(st.booleans(), min_size=30, max_size=30))
def test_random_soups_are_cleaned_into_valid_surfaces_or_refused(tmp_path_factory, soup, flip):
    vertices, faces = soup
    faces = np.where(np.array(flip[:len(faces)])[:, None], faces[:, ::-1], faces)  # mixed orientation
    path = tmp_path_factory.mktemp("soup") / "soup.off"
    body = [f"OFF\n{len(vertices)} {len(faces)} 0"]
    body += [" ".join(map(repr, v)) for v in vertices.tolist()]
    body += ["3 " + " ".join(map(str, f)) for f in faces.tolist()]
    path.write_text("\n".join(body) + "\n")
    loaded = load_or_refuse(path)
    if loaded is None:
        return
    assert_valid_surface(loaded.mesh)
    for part in loaded.components:  # closed parts face outward
        topo = topology.edge_topology(part)
        if topology.count_boundary_loops(part, topo) == 0:
            v, f = part.vertices, part.faces
            volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
            assert volume >= 0


# --------------------------------------------------------------------------- the pipeline on damaged shapes

@st.composite
def damaged_spheres(draw):
    """An icosphere, then damage: noise, holes, flipped faces, duplicated faces and vertices, a speck."""
    from tests.conftest import sphere

    vertices, faces = sphere(draw(st.integers(1, 2)), radius=draw(st.floats(20, 60)))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    vertices = vertices + rng.normal(scale=draw(st.floats(0, 2)), size=vertices.shape)
    drop = rng.random(len(faces)) < draw(st.floats(0, 0.2))
    faces = faces[~drop] if (~drop).any() else faces
    flip = rng.random(len(faces)) < draw(st.floats(0, 0.5))
    faces = np.where(flip[:, None], faces[:, ::-1], faces)
    if draw(st.booleans()):
        faces = np.concatenate([faces, faces[: draw(st.integers(1, 5))]])
    if draw(st.booleans()):  # an unreferenced vertex and a duplicate of a used one
        vertices = np.concatenate([vertices, [[1e3, 1e3, 1e3]], vertices[:1]])
    if draw(st.booleans()):  # a tiny speck far away
        speck_v, speck_f = sphere(1, radius=0.5, center=(500, 0, 0))
        faces = np.concatenate([faces, speck_f + len(vertices)])
        vertices = np.concatenate([vertices, speck_v])
    return vertices, faces


@settings(max_examples=12, **SETTINGS)
@given(mesh=damaged_spheres())
def test_the_pipeline_knits_damaged_inputs_or_refuses_them_cleanly(tmp_path_factory, mesh):
    from knitfab.stitchmesh import stitchmesh_from_json, validate_stitchmesh
    from pipeline.config import RunConfig
    from pipeline.loading import parse_obj
    from pipeline.runner import run
    from printprep.printers import get_printer
    from tests.conftest import write_obj

    folder = tmp_path_factory.mktemp("run")
    path = write_obj(folder / "damaged.obj", *mesh)
    out = folder / "out"
    config = RunConfig(input_path=path, output_dir=out, until="stitchmesh", units="mm", scale_to=None,
                       printer=get_printer("fdm-pla"), stitch_size=6.0, stitches=None, seed=0,
                       stage_options={})
    try:
        summary = run(config)
    except KnitfabError as exc:
        hypothesis.event("refused: " + str(exc).split(": ")[1][:40])
        assert_clean_error(exc, str(path))
        if out.exists():  # what a stage wrote before the failure is marked as a failed run
            written = [p for p in out.iterdir() if not p.name.startswith(".")]
            assert not written or json.loads((out / "run.json").read_text())["status"] == "failed"
        return
    assert summary.info["status"] == "ok"
    remesh = parse_obj((out / "remesh.obj").read_bytes(), source="remesh.obj")
    assert set(np.unique(remesh.face_sizes()).tolist()) <= {3, 4}
    report = validate_stitchmesh(stitchmesh_from_json(out / "stitchmesh.json", source="stitchmesh.json"))
    assert report.ok, report.summary()
