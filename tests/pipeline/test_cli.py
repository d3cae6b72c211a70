import dataclasses
import hashlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import knitfab.remesh
from knitfab import topology
from knitfab.errors import StageError
from knitfab.mesh import PolyMesh
from knitfab.remesh.options import RemeshOptions, RemeshResult
from pipeline.cli import build_parser, main
from pipeline.loading import parse_obj

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("trimesh", "open3d", "warp", "manifold3d", "build123d")


def cli(capsys, *args):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return SimpleNamespace(code=code, out=captured.out, err=captured.err)


@pytest.fixture
def fake_remesh(monkeypatch):
    """Replace the remesher by one that returns its input triangles; records the calls."""
    calls = []

    def remesh(mesh, options, *, seed=0, progress=None):
        calls.append(SimpleNamespace(mesh=mesh, options=options, seed=seed))
        if progress is not None:
            progress(0.5, "halfway")
        return RemeshResult(mesh.as_poly(), {"fake": True, "input_faces": mesh.n_faces})

    monkeypatch.setattr(knitfab.remesh, "remesh", remesh)
    return calls


def one_error_line(result, pattern):
    assert result.code == 1
    lines = result.err.strip().splitlines()
    assert len(lines) == 1, result.err
    assert re.match(pattern, lines[0]), lines[0]
    return lines[0]


# --------------------------------------------------------------------------- commands and flags

def test_help_lists_exactly_the_existing_commands(capsys):
    result = cli(capsys, "--help")
    assert result.code == 0
    commands = re.findall(r"^    (\w+)(?: |$)", result.out, re.M)
    assert commands == ["knit", "remesh", "stitchmesh", "yarn", "relax", "print", "glove", "check", "batch", "demo"]
    assert list(build_parser()._subparsers._group_actions[0].choices) == commands


@pytest.mark.parametrize("command", ["knit", "remesh", "stitchmesh", "yarn", "relax", "print", "glove", "check",
                                     "batch", "demo"])
def test_every_commands_help_prints(capsys, command):
    result = cli(capsys, command, "--help")
    assert result.code == 0 and "usage: knitfab" in result.out


def test_until_accepts_only_existing_stages(capsys, tmp_path):
    result = cli(capsys, "knit", "x.obj", "-o", tmp_path, "--until", "glove")
    assert result.code == 2
    assert re.search(r"invalid choice: 'glove' \(choose from '?remesh'?, '?stitchmesh'?, '?yarn'?, '?relax'?, "
                     r"'?print'?\)", result.err)


def test_no_command_is_a_usage_error(capsys):
    assert cli(capsys).code == 2


@pytest.mark.parametrize("args", [
    ["--stitch-size", "-1"], ["--stitch-size", "nan"], ["--stitches", "0"], ["--scale-to", "inf"],
    ["--seed", "-2"], ["--stitch-size", "3", "--stitches", "100"], ["-q", "-v"], ["--units", "ft"],
    ["--printer", "sla"], ["--orientation-iterations", "many"],
])
def test_bad_option_values_are_usage_errors(capsys, tmp_path, args):
    assert cli(capsys, "knit", "x.obj", "-o", tmp_path, *args).code == 2


def test_remesh_flags_are_generated_from_the_options_dataclass():
    parser = build_parser()
    knit = parser._subparsers._group_actions[0].choices["knit"]
    flags = {o for a in knit._actions for o in a.option_strings}
    for field in dataclasses.fields(RemeshOptions):
        flag = "--" + field.name.replace("_", "-")
        assert (flag in flags) == (field.name != "target_edge"), flag
    defaults = parser.parse_args(["knit", "x.obj", "-o", "out"])
    for field in dataclasses.fields(RemeshOptions):
        if field.name != "target_edge":
            assert getattr(defaults, "remesh_" + field.name) == field.default


def test_remesh_flags_reach_the_remesher(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.sphere(2, radius=40))
    result = cli(capsys, "remesh", path, "-o", tmp_path / "out", "--extrinsic", "--no-align-boundaries",
                     "--orientation-iterations", "3", "--position-iterations", "5", "--seed", "7")
    assert result.code == 0, result.err
    (call,) = fake_remesh
    assert call.options == RemeshOptions(target_edge=2 * 9.6, extrinsic=True, align_boundaries=False,
                                         orientation_iterations=3, position_iterations=5)
    assert call.seed == 7


# --------------------------------------------------------------------------- stitch size

@pytest.mark.parametrize("args, stitch_size", [
    ([], 4 * (2.0 + 0.4)),
    (["--printer", "sls-pa12"], 4 * (1.5 + 0.6)),
    (["--printer", "fdm-tpu", "--gap", "0.8"], 4 * (2.4 + 0.8)),
    (["--yarn-diameter", "3"], 4 * (3 + 0.4)),
    (["--stitch-size", "5"], 5.0),
])
def test_stitch_size_and_target_edge(capsys, tmp_path, shapes, obj_file, fake_remesh, args, stitch_size):
    path = obj_file(shapes.sphere(2, radius=40))
    result = cli(capsys, "knit", path, "-o", tmp_path / "out", "--until", "remesh", *args)
    assert result.code == 0, result.err
    assert fake_remesh[0].options.target_edge == pytest.approx(2 * stitch_size)
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["parameters"]["stitch_size"] == pytest.approx(stitch_size)
    assert run["parameters"]["remesh"]["target_edge"] == pytest.approx(2 * stitch_size)


def test_stitches_sets_the_stitch_size_from_the_area(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.torus())
    result = cli(capsys, "knit", path, "-o", tmp_path, "--stitches", "400", "--until", "remesh")
    assert result.code == 0, result.err
    run = json.loads((tmp_path / "run.json").read_text())
    area = run["counts"]["input"]["area_mm2"]
    assert run["parameters"]["stitch_size"] == pytest.approx(math.sqrt(area / 400))
    assert run["parameters"]["stitch_size_source"] == "--stitches"


def test_yarn_diameter_under_the_minimum(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.sphere(2, radius=40))
    result = cli(capsys, "knit", path, "-o", tmp_path / "out", "--yarn-diameter", "1.2")
    one_error_line(result, r"^knitfab: error: --yarn-diameter 1\.2 mm is under the fdm-pla minimum of 1\.6 mm")
    assert not (tmp_path / "out").exists()


def test_model_too_small_for_the_stitch_size_says_which_scale_works(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.sphere(2, radius=10))
    result = cli(capsys, "knit", path, "-o", tmp_path / "out")
    one_error_line(result, rf"^knitfab: error: {re.escape(str(path))}: the model \(area [\d.]+ mm\^2, centred at "
                           r"\(.*\)\) would hold only [\d.]+ stitches of 9\.6 mm \(at least 20 needed\): "
                           r"use --scale-to [\d.]+ or more, or --stitch-size [\d.]+ or less$")
    scale_to, stitch_size = re.search(r"--scale-to ([\d.]+) .* --stitch-size ([\d.]+)", result.err).groups()
    assert cli(capsys, "knit", path, "-o", tmp_path / "a", "--scale-to", scale_to, "--until", "remesh").code == 0
    assert cli(capsys, "knit", path, "-o", tmp_path / "b", "--stitch-size", stitch_size, "--until", "remesh").code == 0
    assert not (tmp_path / "out").exists()


def test_small_component_is_named(capsys, tmp_path, shapes, obj_file, fake_remesh):
    big = shapes.sphere(2, radius=60)
    small = shapes.sphere(1, radius=6, center=(200, 0, 0))  # 1% of the area: a part, not debris
    path = obj_file(shapes.merge(big, small))
    result = cli(capsys, "knit", path, "-o", tmp_path)
    one_error_line(result, r".*: 1 of 2 components are too small to knit; the smallest, component 2 \(area "
                           r".*centred at \(200, .*\(or remove that part\)$")


def test_tiny_debris_is_dropped_with_a_warning(capsys, tmp_path, shapes, obj_file, fake_remesh):
    big = shapes.sphere(2, radius=60)
    specks = [shapes.sphere(1, radius=2, center=(200 + 10 * k, 0, 0)) for k in range(2)]
    path = obj_file(shapes.merge(big, *specks))
    result = cli(capsys, "knit", path, "-o", tmp_path, "--until", "remesh")
    assert result.code == 0, result.err
    assert len(fake_remesh) == 1 and fake_remesh[0].mesh.n_faces == len(big[1])  # only the big one knitted
    assert re.search(r"warning: .*dropped 2 tiny components \(0\.2\d?% of the area, 160 faces, within "
                     r"\(198, .*too small to hold 20 stitches", result.err), result.err
    info = json.loads((tmp_path / "run.json").read_text())
    assert any("dropped 2 tiny components" in w for w in info["warnings"])
    assert (info["counts"]["input"]["components"], info["counts"]["input"]["debris_dropped"]) == (1, 2)


def test_small_holes_are_named_and_filled_on_request(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.open_cylinder(n_around=24, n_up=20, radius=10, height=200))  # 63 mm round: 6.5 stitches
    result = cli(capsys, "knit", path, "-o", tmp_path / "a", "--until", "remesh")
    assert result.code == 0
    assert re.search(r"warning: .*: 2 holes under 8 stitches round \(the smallest 62\.\d mm round, at \(.*\) mm\): "
                     r"too small to knit round as rims; --fill-holes closes them", result.err), result.err
    info = json.loads((tmp_path / "a" / "run.json").read_text())["counts"]["input"]
    assert (info["boundary_loops"], info["small_holes"], info["holes_filled"]) == (2, 2, 0)
    assert topology.count_boundary_loops(fake_remesh[-1].mesh) == 2

    result = cli(capsys, "knit", path, "-o", tmp_path / "b", "--until", "remesh", "--fill-holes")
    assert result.code == 0 and "filled 2 holes under 8 stitches round" in result.err
    info = json.loads((tmp_path / "b" / "run.json").read_text())["counts"]["input"]
    assert info["holes_filled"] == 2 and info["faces"] == 24 * 20 * 2 + 48
    assert topology.count_boundary_loops(fake_remesh[-1].mesh) == 0  # the remesher gets the closed surface
    # a rim long enough to knit round is not a hole: it stays open even with --fill-holes
    wide = obj_file(shapes.open_cylinder(n_around=48, n_up=10, radius=60, height=100), "wide.obj")
    result = cli(capsys, "knit", wide, "-o", tmp_path / "c", "--until", "remesh", "--fill-holes")
    assert result.code == 0 and "hole" not in result.err
    assert topology.count_boundary_loops(fake_remesh[-1].mesh) == 2


def test_too_few_stitches_suggests_more_stitches(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.merge(shapes.sphere(2, radius=60), shapes.sphere(1, radius=6, center=(200, 0, 0))))
    result = cli(capsys, "knit", path, "-o", tmp_path, "--stitches", "300")
    one_error_line(result, r".*use --stitches \d+ or more \(or remove that part\)$")
    needed = re.search(r"--stitches (\d+)", result.err).group(1)
    assert cli(capsys, "knit", path, "-o", tmp_path, "--stitches", needed, "--until", "remesh").code == 0


# --------------------------------------------------------------------------- bad inputs: one line, exit 1

def test_missing_file(capsys, tmp_path):
    result = cli(capsys, "knit", tmp_path / "gone.obj", "-o", tmp_path / "out")
    one_error_line(result, r"^knitfab: error: .*gone\.obj: no such file$")


def test_folder_as_input(capsys, tmp_path):
    (tmp_path / "dir.obj").mkdir()
    one_error_line(cli(capsys, "knit", tmp_path / "dir.obj", "-o", tmp_path / "out"),
                   r"^knitfab: error: .*dir\.obj: is a folder, not a mesh file$")


def test_unreadable_file(capsys, tmp_path, shapes, obj_file, monkeypatch):
    path = obj_file(shapes.sphere(1))
    monkeypatch.setattr(Path, "read_bytes", lambda self: (_ for _ in ()).throw(PermissionError(13, "denied")))
    one_error_line(cli(capsys, "knit", path, "-o", tmp_path / "out"),
                   r"^knitfab: error: .*mesh\.obj: cannot read the file \(permission denied\)$")


def test_unknown_format(capsys, tmp_path):
    (tmp_path / "m.3ds").write_bytes(b"\x4d\x4d")
    one_error_line(cli(capsys, "knit", tmp_path / "m.3ds", "-o", tmp_path / "out"),
                   r"^knitfab: error: .*m\.3ds: unknown mesh format '\.3ds'; knitfab reads \.obj, \.off")


@pytest.mark.parametrize("name, text, message", [
    ("points.obj", "v 0 0 0\nv 1 0 0\n", r"no faces \(read 2 vertices and no face\)$"),
    ("nan.obj", "v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n",
     r"1 vertex has NaN or infinite coordinates, e\.g\. vertex 2 "),
    ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", r"the surface has zero area"),
])
def test_bad_file_contents(capsys, tmp_path, name, text, message):
    (tmp_path / name).write_text(text)
    one_error_line(cli(capsys, "knit", tmp_path / name, "-o", tmp_path / "out"),
                   rf"^knitfab: error: {re.escape(str(tmp_path / name))}: {message}")


@pytest.mark.parametrize("name, message", [
    ("fins", r"1 non-manifold edge \(shared by 3 or more faces\), e\.g\. the edge from \(0, 0, 0\) to \(0, 0, 10\)"),
    ("moebius", r"the surface is not orientable \(like a Moebius strip\)"),
])
def test_invalid_surfaces(capsys, tmp_path, shapes, obj_file, name, message):
    path = obj_file(getattr(shapes, name)(), f"{name}.obj")
    result = cli(capsys, "knit", path, "-o", tmp_path / "out")
    one_error_line(result, rf"^knitfab: error: {re.escape(str(path))}: {message}")
    assert not (tmp_path / "out").exists()


@pytest.mark.models
@pytest.mark.parametrize("name, message", [
    ("triple_vierbein.obj", r"20 non-manifold edges \(shared by 3 or more faces\)"),
    ("moebius.obj", r"the surface is not orientable \(like a Moebius strip\)"),
])
def test_invalid_models(capsys, tmp_path, models_dir, name, message):
    result = cli(capsys, "knit", models_dir / name, "-o", tmp_path / "out")
    one_error_line(result, rf"^knitfab: error: {re.escape(str(models_dir / name))}: {message}")


def test_debug_shows_the_traceback(capsys, tmp_path):
    result = cli(capsys, "knit", tmp_path / "gone.obj", "-o", tmp_path / "out", "--debug")
    assert result.code == 1
    assert "Traceback (most recent call last)" in result.err
    assert result.err.strip().splitlines()[-1].endswith("gone.obj: no such file")


def test_output_folder_is_a_file(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.sphere(2, radius=40))
    (tmp_path / "taken").write_text("x")
    one_error_line(cli(capsys, "knit", path, "-o", tmp_path / "taken"),
                   r"^knitfab: error: .*taken: the output folder is a file; choose another -o$")


def test_output_never_overwrites_the_input(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.sphere(2, radius=40), "remesh.obj")
    before = path.read_bytes()
    one_error_line(cli(capsys, "remesh", path, "-o", tmp_path),
                   r"^knitfab: error: .*remesh\.obj: the output remesh\.obj would overwrite the input")
    assert path.read_bytes() == before


# --------------------------------------------------------------------------- outputs

def test_knit_writes_remesh_obj_and_run_json(capsys, tmp_path, shapes, obj_file, fake_remesh):
    vertices, faces = shapes.sphere(2, radius=4)
    path = obj_file((vertices, faces))
    out = tmp_path / "out"
    result = cli(capsys, "knit", path, "-o", out, "--units", "cm", "--until", "remesh")
    assert result.code == 0, result.err
    assert result.out.splitlines()[:2] == [f"wrote {out / 'remesh.obj'}", f"wrote {out / 'run.json'}"]
    assert sorted(p.name for p in out.iterdir()) == ["remesh.obj", "run.json"]

    text = (out / "remesh.obj").read_text()
    assert text.startswith("# knitfab 0.1.0 remesh.obj")
    poly = parse_obj(text.encode(), source="remesh.obj")
    np.testing.assert_allclose(poly.vertices, vertices * 10, rtol=1e-8)
    assert poly.faces() == faces.tolist()

    run = json.loads((out / "run.json").read_text())
    assert run["format"] == "knitfab-run" and run["status"] == "ok"
    assert run["input"]["path"] == str(path.resolve())
    assert run["input"]["file_size"] == path.stat().st_size
    assert run["input"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert (run["input"]["units"], run["input"]["scale"], run["input"]["scale_to"]) == ("cm", 10.0, None)
    assert set(run["versions"]) == {"python", "knitfab", "numpy", "scipy", "highspy", "ortools"}
    assert run["versions"]["numpy"] == np.__version__
    assert run["parameters"]["seed"] == 0 and run["parameters"]["printer"]["name"] == "fdm-pla"
    assert set(run["seconds"]) == {"load", "remesh", "total"}
    assert run["counts"]["input"] == {"vertices": 162, "faces": 320, "components": 1, "debris_dropped": 0,
                                      "boundary_loops": 0, "small_holes": 0, "holes_filled": 0,
                                      "boundary_perimeters_mm": [],
                                      "area_mm2": pytest.approx(run["counts"]["input"]["area_mm2"]),
                                      "bounding_box_mm": pytest.approx(list(np.ptp(vertices * 10, axis=0)))}
    assert run["counts"]["remesh"] == {"vertices": 162, "faces": 320, "triangles": 320, "quads": 0}
    assert run["stats"]["remesh"] == [{"fake": True, "input_faces": 320}]
    assert run["warnings"] == [] and run["outputs"] == ["remesh.obj", "run.json"]


def test_components_are_remeshed_separately_and_concatenated(capsys, tmp_path, shapes, obj_file, fake_remesh):
    a, b = shapes.sphere(2, radius=40), shapes.torus(major=60, minor=20)
    path = obj_file(shapes.merge(a, b))
    assert cli(capsys, "knit", path, "-o", tmp_path, "--until", "remesh").code == 0
    assert [c.mesh.n_faces for c in fake_remesh] == [len(a[1]), len(b[1])]
    poly = parse_obj((tmp_path / "remesh.obj").read_bytes(), source="remesh.obj")
    assert (poly.n_vertices, poly.n_faces) == (len(a[0]) + len(b[0]), len(a[1]) + len(b[1]))
    assert poly.faces()[len(a[1])] == (b[1][0] + len(a[0])).tolist()
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["counts"]["input"]["components"] == 2 and len(run["stats"]["remesh"]) == 2


def test_quads_and_triangles_are_counted_and_written(capsys, tmp_path, shapes, obj_file, monkeypatch):
    def remesh(mesh, options, *, seed=0, progress=None):
        v = mesh.vertices[:5]
        return RemeshResult(PolyMesh.from_faces(v, [[0, 1, 2, 3], [0, 3, 4], [1, 0, 4, 2]]), {})
    monkeypatch.setattr(knitfab.remesh, "remesh", remesh)
    assert cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", tmp_path).code == 0
    lines = [l for l in (tmp_path / "remesh.obj").read_text().splitlines() if l.startswith("f ")]
    assert lines == ["f 1 2 3 4", "f 1 4 5", "f 2 1 5 3"]
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["counts"]["remesh"] == {"vertices": 5, "faces": 3, "triangles": 1, "quads": 2}


def test_warnings_go_to_stderr_and_run_json(capsys, tmp_path, shapes, obj_file, fake_remesh):
    vertices, faces = shapes.sphere(2, radius=40)
    path = obj_file((vertices, faces[:, ::-1]))
    result = cli(capsys, "knit", path, "-o", tmp_path, "--until", "yarn")
    assert result.code == 0
    assert result.err == f"knitfab: warning: {path}: turned the surface outside-out (closed, normals pointed inward)\n"
    assert json.loads((tmp_path / "run.json").read_text())["warnings"] == [
        "turned the surface outside-out (closed, normals pointed inward)"]
    assert cli(capsys, "knit", path, "-o", tmp_path, "-q", "--until", "yarn").err == ""


def test_quiet_prints_nothing(capsys, tmp_path, shapes, obj_file, fake_remesh):
    result = cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", tmp_path, "-q", "--until", "yarn")
    assert (result.code, result.out, result.err) == (0, "", "")


def test_remesh_command_is_knit_until_remesh(capsys, tmp_path, shapes, obj_file, fake_remesh):
    path = obj_file(shapes.torus(major=60, minor=20))
    assert cli(capsys, "remesh", path, "-o", tmp_path / "a").code == 0
    assert cli(capsys, "knit", path, "-o", tmp_path / "b", "--until", "remesh").code == 0
    assert (tmp_path / "a" / "remesh.obj").read_bytes() == (tmp_path / "b" / "remesh.obj").read_bytes()


def test_input_file_is_not_modified(capsys, tmp_path, shapes, obj_file, fake_remesh):
    vertices, faces = shapes.sphere(2, radius=40)
    path = obj_file((vertices, faces[:, ::-1]))
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    assert cli(capsys, "knit", path, "-o", path.parent, "--until", "yarn").code == 0
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def test_progress_reaches_the_display(capsys, tmp_path, shapes, obj_file, fake_remesh, monkeypatch):
    seen = []

    class Display:
        def __call__(self, fraction, message):
            seen.append((fraction, message))

        def close(self):
            seen.append("closed")
    monkeypatch.setattr("pipeline.cli._progress_display", lambda quiet: Display())
    path = obj_file(shapes.merge(shapes.sphere(2, radius=40), shapes.sphere(2, radius=40, center=(200, 0, 0))))
    assert cli(capsys, "knit", path, "-o", tmp_path, "--until", "remesh").code == 0
    assert seen == [(0.25, "remesh: component 1 of 2: halfway"), (0.75, "remesh: component 2 of 2: halfway"),
                    "closed"]


def test_terminal_progress_draws_and_clears_one_line():
    import io

    from pipeline.progress import TerminalProgress
    stream = io.StringIO()
    display = TerminalProgress(stream, min_interval=0)
    display(0.5, "remesh: orientation field")
    display(1.0, "remesh: done")
    display.close()
    text = stream.getvalue()
    assert text.startswith("\r[##########..........]  50% remesh: orientation field")
    assert "\r[####################] 100% remesh: done" in text and text.endswith("\r\x1b[K")


def test_no_progress_when_stderr_is_not_a_terminal(capsys, tmp_path, shapes, obj_file, fake_remesh):
    result = cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", tmp_path, "--until", "yarn")
    assert result.err == ""


# --------------------------------------------------------------------------- failures leave no half-written files

def test_failed_remesh_leaves_no_output(capsys, tmp_path, shapes, obj_file, monkeypatch):
    def remesh(mesh, options, *, seed=0, progress=None):
        raise StageError("remesh", "the orientation field did not converge")
    monkeypatch.setattr(knitfab.remesh, "remesh", remesh)
    path = obj_file(shapes.sphere(2, radius=40))
    result = cli(capsys, "knit", path, "-o", tmp_path / "out")
    one_error_line(result, rf"^knitfab: error: {re.escape(str(path))}: remesh: component 1 of 1: the orientation "
                           r"field did not converge$")
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_remesher_bug_is_one_line_with_the_component(capsys, tmp_path, shapes, obj_file, monkeypatch):
    monkeypatch.setattr(knitfab.remesh, "remesh", lambda *a, **k: [][1])
    result = cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", tmp_path / "out")
    one_error_line(result, r"^knitfab: error: .*: remesh: component 1 of 1: unexpected IndexError: list index out "
                           r"of range \(this is a bug")


def test_remesher_breaking_its_contract_is_refused(capsys, tmp_path, shapes, obj_file, monkeypatch):
    def remesh(mesh, options, *, seed=0, progress=None):
        return RemeshResult(PolyMesh.from_faces(mesh.vertices[:5], [[0, 1, 2, 3, 4]]), {})
    monkeypatch.setattr(knitfab.remesh, "remesh", remesh)
    result = cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", tmp_path / "out")
    one_error_line(result, r".*: remesh: component 1 of 1: the remesher returned 1 faces that are neither "
                           r"triangles nor quads \(e\.g\. one with 5 corners\)$")
    assert not (tmp_path / "out" / "remesh.obj").exists()


def test_interrupted_write_leaves_no_file_under_an_output_name(capsys, tmp_path, shapes, obj_file, fake_remesh,
                                                                monkeypatch):
    import os
    real_replace = os.replace

    def failing_replace(src, dst):
        if str(dst).endswith("remesh.obj"):
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)
    monkeypatch.setattr(os, "replace", failing_replace)
    out = tmp_path / "out"
    result = cli(capsys, "knit", obj_file(shapes.sphere(2, radius=40)), "-o", out)
    one_error_line(result, r"^knitfab: error: .*remesh\.obj: cannot write the file \(No space left on device\)$")
    assert list(out.iterdir()) == []


def test_earlier_outputs_survive_a_failed_run(capsys, tmp_path, shapes, obj_file, fake_remesh, monkeypatch):
    path = obj_file(shapes.sphere(2, radius=40))
    assert cli(capsys, "knit", path, "-o", tmp_path / "out", "--until", "yarn").code == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()}
    monkeypatch.setattr(knitfab.remesh, "remesh", lambda *a, **k: (_ for _ in ()).throw(StageError("remesh", "x")))
    assert cli(capsys, "knit", path, "-o", tmp_path / "out", "--seed", "3").code == 1
    assert {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()} == before


# --------------------------------------------------------------------------- demo

def test_demo_scales_the_built_in_model(capsys, tmp_path, fake_remesh, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = cli(capsys, "demo", "--until", "remesh")
    assert result.code == 0, result.err
    run = json.loads((tmp_path / "knitfab-demo" / "run.json").read_text())
    assert run["input"]["path"].endswith("knitfab/data/spot.obj")
    assert run["input"]["scale_to"] == 150.0
    assert max(run["counts"]["input"]["bounding_box_mm"]) == pytest.approx(150.0)


@pytest.mark.parametrize("args, longest", [(["--scale-to", "300"], 300.0), (["--units", "m"], None)])
def test_demo_keeps_the_users_scale(capsys, tmp_path, fake_remesh, args, longest):
    result = cli(capsys, "demo", "-o", tmp_path, "--until", "remesh", *args)
    assert result.code == 0, result.err
    run = json.loads((tmp_path / "run.json").read_text())
    if longest:
        assert max(run["counts"]["input"]["bounding_box_mm"]) == pytest.approx(longest)
    else:
        assert run["input"]["scale"] == 1000.0 and run["input"]["scale_to"] is None


# --------------------------------------------------------------------------- the real remesher, end to end

@pytest.mark.parametrize("name, kwargs", [("sphere", {"subdivisions": 3, "radius": 40.0}),
                                          ("open_cylinder", {"radius": 20.0, "height": 60.0})])
def test_real_remesh_end_to_end_is_reproducible(capsys, tmp_path, shapes, obj_file, name, kwargs):
    path = obj_file(getattr(shapes, name)(**kwargs))
    outputs = []
    for run_dir in ("a", "b"):
        result = cli(capsys, "remesh", path, "-o", tmp_path / run_dir, "--stitch-size", "4", "--seed", "5")
        assert result.code == 0, result.err
        outputs.append((tmp_path / run_dir / "remesh.obj").read_bytes())
    assert outputs[0] == outputs[1]
    poly = parse_obj(outputs[0], source="remesh.obj")
    assert set(np.unique(poly.face_sizes()).tolist()) <= {3, 4}
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["counts"]["remesh"]["faces"] == poly.n_faces
    assert run["counts"]["remesh"]["quads"] > run["counts"]["remesh"]["triangles"]


def test_remesh_path_imports_no_heavy_module(tmp_path, shapes, obj_file):
    path = obj_file(shapes.sphere(2, radius=40))
    code = ("import sys; from pipeline.cli import main; "
            f"code = main(['remesh', {str(path)!r}, '-o', {str(tmp_path / 'out')!r}, '-q']); "
            f"print(code, [m for m in {HEAVY!r} if m in sys.modules])")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert result.stdout.strip() == "0 []", result.stderr


def test_remesh_of_the_built_in_model_imports_no_scipy_spatial(tmp_path):
    # scipy.spatial costs about 0.3 s to import, a fifth of a 4,000-face remesh; at this density the
    # built-in model has folded faces, so the unfolding and its cover check run too
    model = REPO / "knitfab" / "data" / "spot.obj"
    code = ("import sys; from pipeline.cli import main; "
            f"code = main(['remesh', {str(model)!r}, '-o', {str(tmp_path / 'out')!r}, '-q', '--stitches', '16000']); "
            "print(code, 'scipy.spatial' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert result.stdout.strip() == "0 False", result.stderr
    stats = json.loads((tmp_path / "out" / "run.json").read_text())["stats"]["remesh"][0]
    assert stats["folded_faces"] > 0


def test_cli_import_does_not_import_trimesh():
    code = "import pipeline.cli, sys; print('trimesh' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert result.stdout.strip() == "False"


def test_console_script_exit_codes(tmp_path):
    exe = Path(sys.executable).with_name("knitfab")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "pipeline.cli"]
    missing = subprocess.run([*command, "knit", str(tmp_path / "x.obj"), "-o", str(tmp_path)],
                             capture_output=True, text=True, cwd=REPO)
    assert missing.returncode == 1 and missing.stderr.startswith("knitfab: error: ")
    assert "Traceback" not in missing.stderr
    usage = subprocess.run([*command, "knit"], capture_output=True, text=True, cwd=REPO)
    assert usage.returncode == 2


@pytest.mark.models
def test_every_good_model_remeshes_end_to_end(capsys, tmp_path, models_dir):
    from knitfab import topology
    from pipeline.loading import load_mesh

    manifest = json.loads((models_dir / "manifest.json").read_text())
    for entry in manifest:
        name = entry["file"]
        if name in ("moebius.obj", "hourglass_ico.obj", "triple_vierbein.obj"):
            continue
        out = tmp_path / name
        result = cli(capsys, "remesh", models_dir / name, "-o", out, "--stitches", "2000", "-q")
        assert result.code == 0, (name, result.err)
        poly = parse_obj((out / "remesh.obj").read_bytes(), source=name)
        assert set(np.unique(poly.face_sizes()).tolist()) <= {3, 4}, name
        run = json.loads((out / "run.json").read_text())
        assert run["counts"]["remesh"]["faces"] == poly.n_faces, name
        # the remesh is a valid input again, with the topology of the model
        summary = topology.summarize(load_mesh(out / "remesh.obj").mesh)
        assert (summary.n_components, summary.n_boundary_loops, summary.genus) == \
            (entry["components"], entry["boundary_loops"], entry["genus"]), name


def test_internal_error_is_one_line_naming_the_file(capsys, tmp_path, shapes, obj_file, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("unexpected state")
    monkeypatch.setattr("pipeline.runner.plan_stitches", broken)
    path = obj_file(shapes.sphere(2, radius=40))
    one_error_line(cli(capsys, "knit", path, "-o", tmp_path / "out"),
                   rf"^knitfab: error: {re.escape(str(path))}: internal error: RuntimeError: unexpected state "
                   r"\(run with --debug for the traceback, and please report it\)$")


# --------------------------------------------------------------------------- stitchmesh and check

def test_knit_until_stitchmesh_then_stage_alone_then_check(capsys, tmp_path, shapes, obj_file):
    from knitfab.stitchmesh import stitchmesh_from_json, validate_stitchmesh

    model = obj_file(shapes.torus())
    out = tmp_path / "out"
    result = cli(capsys, "knit", model, "-o", out, "--until", "stitchmesh", "--stitches", "1200", "-q")
    assert result.code == 0, result.err
    for name in ("remesh.obj", "stitchmesh.json", "stitchmesh.obj", "run.json"):
        assert (out / name).is_file()
    info = json.loads((out / "run.json").read_text())
    stats = info["stats"]["stitchmesh"]
    half = stats["label"]["halfedge"]
    assert {"status", "disagreements", "bound", "seconds", "optimal"} <= set(half)
    assert half["generators"] == 2          # a torus: two homology constraints
    assert stats["validation"]["ok"]
    sm = stitchmesh_from_json(out / "stitchmesh.json")
    report = validate_stitchmesh(sm)
    assert report.ok and report.counts["faces"] == info["counts"]["stitchmesh"]["faces"]
    assert report.counts["open_yarns"] == 0

    # the stage on its own, from the remesh file
    alone = tmp_path / "alone"
    result = cli(capsys, "stitchmesh", out / "remesh.obj", "-o", alone, "-q")
    assert result.code == 0, result.err
    assert not (alone / "remesh.obj").exists()
    again = stitchmesh_from_json(alone / "stitchmesh.json")
    assert again.n_faces == sm.n_faces
    assert json.loads((alone / "run.json").read_text())["parameters"]["stages"] == ["stitchmesh"]

    result = cli(capsys, "check", out / "stitchmesh.json")
    assert result.code == 0 and "stitch mesh ok" in result.out


def test_check_names_a_broken_rule_with_exit_code_3(capsys, tmp_path, shapes, obj_file):
    model = obj_file(shapes.sphere())
    out = tmp_path / "out"
    assert cli(capsys, "knit", model, "-o", out, "--until", "stitchmesh", "--stitches", "800", "-q").code == 0
    data = json.loads((out / "stitchmesh.json").read_text())
    face = next(i for i, s in enumerate(data["stitch"]) if s == "knit")
    data["edge_roles"][face] = ["wale", "wale", "wale", "top"]
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(data))
    result = cli(capsys, "check", broken)
    assert result.code == 3
    assert f"face {face}" in result.out


def test_check_refuses_other_files_with_one_line(capsys, tmp_path):
    one_error_line(cli(capsys, "check", tmp_path / "missing.json"), r"knitfab: error: .*missing\.json: ")
    one_error_line(cli(capsys, "check", tmp_path / "print.stl"), r"knitfab: error: .*print\.stl: no such file")
    one_error_line(cli(capsys, "check", tmp_path / "print.gcode"), r"knitfab: error: .*print\.gcode: knitfab check "
                                                                   r"reads stitchmesh\.json, yarn files")
    (tmp_path / "bad.3mf").write_bytes(b"PK nonsense")
    one_error_line(cli(capsys, "check", tmp_path / "bad.3mf"), r"knitfab: error: .*bad\.3mf: not a readable 3MF")
    one_error_line(cli(capsys, "check", tmp_path / "yarn.bcc"), r"knitfab: error: .*yarn\.bcc: no such file")
    (tmp_path / "bad.bcc").write_bytes(b"BCC nonsense")
    one_error_line(cli(capsys, "check", tmp_path / "bad.bcc"), r"knitfab: error: .*bad\.bcc: too short for a BCC file")


def test_stitchmesh_stage_refuses_polygons_beyond_quads(capsys, tmp_path):
    hexagon = tmp_path / "hex.obj"
    ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 7)[:-1]]) * 100
    lines = [f"v {x} {y} {z}" for x, y, z in ring] + ["v 0 0 50", "f 1 2 3 4 5 6"] + \
        [f"f {i % 6 + 2} {i + 1} 7" for i in range(6)]
    hexagon.write_text("\n".join(lines) + "\n")
    result = cli(capsys, "stitchmesh", hexagon, "-o", tmp_path / "out", "-q")
    one_error_line(result, r"knitfab: error: .*hex\.obj: 1 faces are neither triangles nor quads")


# --------------------------------------------------------------------------- yarn

def test_knit_until_yarn_then_the_yarn_stage_alone(capsys, tmp_path, shapes, obj_file):
    from knitfab.yarn import read_bcc

    model = obj_file(shapes.sphere())
    out = tmp_path / "out"
    result = cli(capsys, "knit", model, "-o", out, "--until", "yarn", "--stitches", "800", "--scale-to", "300")
    assert result.code == 0, result.err
    assert re.search(r"^yarn: \d+ yarns \(\d+ closed\), \d+ control points, yarn diameter 2 mm", result.out, re.M)
    info = json.loads((out / "run.json").read_text())
    counts = info["counts"]["yarn"]
    curves, closed, text = read_bcc((out / "yarn_initial.bcc").read_bytes())
    assert len(curves) == counts["curves"] == info["counts"]["stitchmesh"]["yarns"]
    assert closed.all() and sum(len(c) for c in curves) == counts["control_points"]
    assert text.startswith("knitfab")
    assert counts["loops_caught"] == counts["loops"] > 0
    stats = info["stats"]["yarn"]
    assert stats["relaxation"]["after"]["cv"] < stats["relaxation"]["before"]["cv"]
    assert len(stats["relaxation"]["before"]["histogram"]["counts"]) == 20
    # the separation pass ran and left the yarn no closer than the layout had it
    assert stats["separation_pass"]["used"]
    assert counts["min_separation_over_diameter"] >= 0.95 * stats["separation_pass"]["closest_before"]
    assert info["parameters"]["yarn"]["diameter"] == 2.0
    assert not (out / "yarn.obj").exists()    # the relax stage writes the yarns it relaxed

    # the stage on its own, from the stitch mesh file, with another diameter
    alone = tmp_path / "alone"
    result = cli(capsys, "yarn", out / "stitchmesh.json", "-o", alone, "--yarn-diameter", "1.8", "-q")
    assert result.code == 0, result.err
    assert sorted(p.name for p in alone.iterdir()) == ["run.json", "yarn_initial.bcc"]
    again = json.loads((alone / "run.json").read_text())
    assert again["parameters"]["stages"] == ["yarn"] and again["parameters"]["yarn"]["diameter"] == 1.8
    assert again["counts"]["yarn"]["curves"] == counts["curves"]
    # a gap wider than a fifth of the yarn (fdm-pla's 0.4 mm for a 1.8 mm yarn, sls-pa12's 0.6 mm for its
    # 1.5 mm) is laid out as a thicker yarn, (diameter + gap) / 1.2
    assert counts["layout_diameter_mm"] == 2.0
    assert again["counts"]["yarn"]["layout_diameter_mm"] == pytest.approx(2.2 / 1.2, abs=1e-4)
    sls = tmp_path / "sls"
    assert cli(capsys, "yarn", out / "stitchmesh.json", "-o", sls, "--printer", "sls-pa12", "-q").code == 0
    wide = json.loads((sls / "run.json").read_text())
    assert wide["parameters"]["yarn"]["diameter"] == 1.5 and wide["parameters"]["yarn"]["gap"] == 0.6
    assert wide["counts"]["yarn"]["layout_diameter_mm"] == pytest.approx(1.75)


def test_knit_runs_the_whole_chain_then_relax_and_print_alone_then_check(capsys, tmp_path, shapes, obj_file):
    from knitfab.yarn import read_bcc

    model = obj_file(shapes.sphere())
    out = tmp_path / "out"
    result = cli(capsys, "knit", model, "-o", out, "--stitches", "400", "--scale-to", "250")
    assert result.code == 0, result.err
    assert re.search(r"^print: \d+ yarns, [\d,]+ triangles \(10-sided tubes, chord error 0\.1 mm\), every yarn one "
                     r"watertight solid, no two yarns fuse \(\d+ bodies after the union\); smallest gap .* \(required "
                     r"0\.4 mm, less [\d.]+ mm on the centrelines and [\d.]+ mm on the mesh for the relaxation's and "
                     r"the tessellation's tolerance\): PASS$", result.out, re.M), result.out
    assert re.search(r"^relax: \d+ iterations \(\w[\w ]*\), closest non-neighbouring yarn parts (at least|1\.\d+ x) "
                     r"the contact distance 2\.4 mm \(diameter \+ gap\), every loop still caught, no pass-through \(by "
                     r"the step bound\), \d+ of \d+ tight crossings turned over", result.out, re.M), result.out
    info = json.loads((out / "run.json").read_text())
    assert info["parameters"]["stages"] == ["remesh", "stitchmesh", "yarn", "relax", "print"]
    assert info["parameters"]["relax"]["diameter"] == 2.0 and info["parameters"]["relax"]["gap"] == 0.4
    assert info["parameters"]["print"]["printer"] == "fdm-pla" and info["parameters"]["print"]["diameter"] == 2.0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["remesh.obj", "stitchmesh.json", "stitchmesh.obj", "yarn_initial.bcc", "yarn.bcc", "yarn.obj",
         "print.stl", "print.3mf", "report.json", "report.html", "run.json"])
    report = json.loads((out / "report.json").read_text())
    p = info["counts"]["print"]
    assert report["pass"] and p["pass"] and report["yarns"] == info["counts"]["relax"]["curves"]
    # the summary line says what the checks allow under the printer's gap, as the report does
    assert (p["tolerance_centreline_mm"], p["tolerance_mesh_mm"]) == (report["tolerance_mm"]["centreline"],
                                                                      report["tolerance_mm"]["mesh"])
    assert 0 <= p["tolerance_centreline_mm"] < p["tolerance_mesh_mm"] < 0.4
    assert report["fusion"]["bodies"] == report["yarns"] and report["watertight"]
    assert set(report["stage_seconds"]) >= {"load", "remesh", "stitchmesh", "yarn", "relax"}
    assert report["stitch_edges"]["after"]["cv"] < report["stitch_edges"]["before"]["cv"]
    assert (out / "report.html").read_text().count("<img") == 4
    # the solids the stage wrote pass the solid check; the yarns, checked for a wider gap, do not
    assert cli(capsys, "check", out / "print.3mf").code == 0
    assert cli(capsys, "check", out / "print.stl").code == 0
    first, first_closed, _ = read_bcc((out / "yarn_initial.bcc").read_bytes())
    relaxed, closed, _ = read_bcc((out / "yarn.bcc").read_bytes())
    # same curves, same point counts, and the points moved
    assert [len(c) for c in relaxed] == [len(c) for c in first] and (closed == first_closed).all()
    assert max(np.abs(a - b).max() for a, b in zip(relaxed, first)) > 0.1
    c = info["counts"]["relax"]
    assert c["clearance_ok"] and c["topology_ok"] and c["no_pass_through"]
    assert c["crossings_changed"] <= 0.002 * c["crossings_checked"]
    assert (out / "yarn.obj").read_text().count("\nl ") == len(relaxed)
    # the printer's clearance holds on the file, and fails for a wider gap
    assert cli(capsys, "check", out / "yarn.bcc").code == 0
    assert cli(capsys, "check", out / "yarn.bcc", "--gap", "1.0").code == 3

    # the stage on its own, from the yarn file: no provenance, so clearance and crossings only
    alone = tmp_path / "alone"
    result = cli(capsys, "relax", out / "yarn_initial.bcc", "-o", alone, "--yarn-iterations", "300")
    assert result.code in (0, 3), result.err
    assert "topology not checked" in result.out
    assert sorted(p.name for p in alone.iterdir()) == ["run.json", "yarn.bcc", "yarn.obj"]
    again = json.loads((alone / "run.json").read_text())
    assert again["parameters"]["stages"] == ["relax"] and again["counts"]["relax"]["iterations"] <= 300
    assert again["counts"]["relax"]["topology_ok"] is None

    # the print stage on its own, from the relaxed yarns: the same solids, without the stitch mesh's figures
    printed = tmp_path / "printed"
    result = cli(capsys, "print", out / "yarn.bcc", "-o", printed, "--chord-error", "0.2")
    assert result.code == 0, result.err
    assert sorted(p.name for p in printed.iterdir()) == ["print.3mf", "print.stl", "report.html", "report.json",
                                                          "run.json"]
    alone_report = json.loads((printed / "report.json").read_text())
    assert alone_report["yarns"] == report["yarns"] and alone_report["stitch_edges"] is None
    assert alone_report["sweep"]["sides"] < report["sweep"]["sides"]          # a coarser chord error, fewer sides


def test_relax_reads_yarn_files_and_only_relax_does(capsys, tmp_path, shapes, obj_file):
    from knitfab.yarn import write_bcc

    model = obj_file(shapes.sphere())
    one_error_line(cli(capsys, "relax", model, "-o", tmp_path / "a", "-q"),
                   r"knitfab: error: .*: knitfab relax reads a yarn file \(yarn_initial\.bcc")
    yarn = tmp_path / "y.bcc"
    yarn.write_bytes(write_bcc([np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]], [False]))
    one_error_line(cli(capsys, "knit", yarn, "-o", tmp_path / "b", "-q"),
                   r"knitfab: error: .*y\.bcc: a yarn file is the input of the relax and print stages")
    one_error_line(cli(capsys, "print", model, "-o", tmp_path / "c", "-q"),
                   r"knitfab: error: .*: knitfab print reads a yarn file \(yarn\.bcc")
    # print options out of range are refused before any stage runs
    one_error_line(cli(capsys, "print", yarn, "-o", tmp_path / "c", "--chord-error", "-0.1"),
                   r"knitfab: error: --chord-error -0\.1: the chord error must be a length in mm")
    one_error_line(cli(capsys, "knit", model, "-o", tmp_path / "c", "--chord-error", "1.5", "--scale-to", "200"),
                   r"knitfab: error: --chord-error 1\.5: the chord error must stay under half the yarn diameter")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists() and not (tmp_path / "c").exists()


def test_relax_options_out_of_range_are_refused_before_anything_runs(capsys, tmp_path, shapes, obj_file):
    model = obj_file(shapes.sphere())
    result = cli(capsys, "knit", model, "-o", tmp_path / "out", "--shrink", "0.8", "--scale-to", "300")
    one_error_line(result, r"knitfab: error: --shrink must be from 0 to under 0\.5, got 0\.8")
    assert not (tmp_path / "out").exists()


def test_a_failed_clearance_exits_3_with_the_place(capsys, tmp_path, monkeypatch):
    import knitfab.yarn.simulate as simulate
    from knitfab.yarn import write_bcc

    # two yarns crossing 0.5 mm apart
    t = np.linspace(-20, 20, 81)
    a = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    b = np.c_[np.zeros_like(t), t, np.full_like(t, 0.5)]
    path = tmp_path / "y.bcc"
    path.write_bytes(write_bcc([a, b], [False, False]))
    ok = cli(capsys, "relax", path, "-o", tmp_path / "ok")
    assert ok.code == 0, ok.err
    # one step and no final projection cannot part them: the files are written, the exit code says it fails
    monkeypatch.setitem(simulate._SOLVER, "final_steps", 0)
    result = cli(capsys, "relax", path, "-o", tmp_path / "stuck", "--yarn-iterations", "1")
    assert result.code == 3
    assert re.search(r"yarn\.bcc: the clearance check fails: yarns 0 and 1 come [\d.]+ mm apart", result.err)
    assert (tmp_path / "stuck" / "yarn.bcc").exists()


def test_yarn_refuses_an_unknown_device_before_anything_runs(capsys, tmp_path, shapes, obj_file):
    model = obj_file(shapes.sphere())
    result = cli(capsys, "knit", model, "-o", tmp_path / "out", "--device", "cuda:9", "--scale-to", "300")
    one_error_line(result, r"knitfab: error: --device: no warp device 'cuda:9' here; present: cpu")
    assert not (tmp_path / "out").exists()


def test_yarn_stage_needs_a_stitch_mesh(capsys, tmp_path, shapes, obj_file):
    model = obj_file(shapes.sphere())
    one_error_line(cli(capsys, "yarn", model, "-o", tmp_path / "out", "-q"),
                   r"knitfab: error: .*: knitfab yarn reads a stitch mesh \(stitchmesh\.json")


def test_yarn_refuses_stitches_too_small_for_the_yarn_before_anything_runs(capsys, tmp_path, shapes, obj_file,
                                                                          monkeypatch):
    model = obj_file(shapes.sphere())
    result = cli(capsys, "knit", model, "-o", tmp_path / "out", "--until", "yarn", "--stitch-size", "5")
    one_error_line(result, r"knitfab: error: .*: stitches of 5 mm \(--stitch-size\) are too small for a 2 mm yarn: "
                           r"the yarn needs stitches of at least 8 mm; use --stitch-size 8 or more or a thinner "
                           r"yarn than fdm-pla prints \(its thinnest, 1\.6 mm, needs stitches of 6\.4 mm\)$")
    assert not (tmp_path / "out").exists()
    # a stitch count: how many fewer, or how much larger the model, with the numbers
    result = cli(capsys, "knit", model, "-o", tmp_path / "out", "--until", "yarn", "--stitches", "4000",
                 "--scale-to", "100")
    line = one_error_line(result, r"knitfab: error: .*: stitches of .* mm \(--stitches\) are too small")
    fewer, scale = (int(x) for x in re.search(r"use --stitches (\d+) or fewer, --scale-to (\d+) or more, or a "
                                               r"thinner yarn", line).groups())
    # each passes the check: the run goes on to the remesh (which stops it here)
    from knitfab.errors import InvalidInputError

    def stop(*args, **kwargs):
        raise InvalidInputError("the remesh started")
    monkeypatch.setattr(knitfab.remesh, "remesh", stop)
    for args in (["--stitches", str(fewer), "--scale-to", "100"], ["--stitches", "4000", "--scale-to", str(scale)]):
        went_on = cli(capsys, "knit", model, "-o", tmp_path / "out", "--until", "yarn", *args)
        assert went_on.code == 1 and "the remesh started" in went_on.err, (args, went_on.err)
    for args in (["--stitches", str(fewer + 5), "--scale-to", "100"],
                 ["--stitches", "4000", "--scale-to", str(scale - 10)]):
        refused = cli(capsys, "knit", model, "-o", tmp_path / "out", "--until", "yarn", *args)
        assert refused.code == 1 and "too small for a 2 mm yarn" in refused.err, (args, refused.err)
    monkeypatch.undo()
    # a thinner yarn that the printer prints
    result = cli(capsys, "knit", model, "-o", tmp_path / "out", "--until", "yarn", "--stitch-size", "7")
    one_error_line(result, r".*use --stitch-size 8 or more or --yarn-diameter 1\.75 or less$")
    # a thinner yarn fits
    ok = cli(capsys, "knit", model, "-o", tmp_path / "thin", "--until", "remesh", "--stitch-size", "5",
             "--printer", "sls-pa12", "--yarn-diameter", "1.2")
    assert ok.code == 0, ok.err


def test_check_a_yarn_files_clearance(capsys, tmp_path):
    from knitfab.yarn import write_bcc

    x = np.linspace(0, 50, 101)
    line = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    far, near = tmp_path / "far.bcc", tmp_path / "near.bcc"
    far.write_bytes(write_bcc([line, line + [0, 3.0, 0]], [False, False]))
    near.write_bytes(write_bcc([line, line + [0, 2.0, 0]], [False, False]))
    ok = cli(capsys, "check", far)            # fdm-pla: 2 mm yarn + 0.4 mm gap
    assert ok.code == 0 and "clearance ok" in ok.out
    bad = cli(capsys, "check", near, "-o", tmp_path / "report")
    assert bad.code == 3 and re.search(r"smallest gap 0\.000 mm on the centrelines", bad.out)
    assert re.search(r"FAIL: 1 place closer than 0\.376 mm on the centrelines .* yarns 1 and 2", bad.out)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert not report["pass"] and report["violations"]["centreline"]["listed"][0]["yarns"] == [1, 2]
    assert (tmp_path / "report" / "report.html").read_text().count("<img") >= 3
    # a thinner yarn and gap from the options
    assert cli(capsys, "check", near, "--printer", "sls-pa12", "--yarn-diameter", "1.2", "--gap", "0.6").code == 0
    # the print stage on the same yarns: every file written, exit 3, one line on stderr that names the report
    printed = cli(capsys, "print", near, "-o", tmp_path / "printed")
    assert printed.code == 3 and re.search(r"^print: 2 yarns, .*: FAIL$", printed.out, re.M)
    lines = printed.err.strip().splitlines()
    # the tubes touch: the first finding is the gap, or (manifold3d 4 joins tubes that touch) the fusion
    assert len(lines) == 1 and re.match(r"knitfab: .*report\.json: the print fails its clearance check: (1 place "
                                        r"closer than 0\.376 mm|the union of all yarns has 1 body instead of 2: "
                                        r"yarns fuse \(yarns 1 and 2\))", lines[0]), printed.err
    # and says what to change: yarns from a file have no stitch mesh to change
    assert lines[0].endswith("; see report.html; relax the yarns first (knitfab relax), or a thinner "
                             "--yarn-diameter or a smaller --gap (not under the printer's minimum) leaves them more "
                             "room"), lines[0]
    assert sorted(p.name for p in (tmp_path / "printed").iterdir()) == ["print.3mf", "print.stl", "report.html",
                                                                         "report.json", "run.json"]


def test_print_failure_advice_names_the_levers_of_the_stages_that_ran():
    from pipeline.cli import _print_advice

    knit = {"parameters": {"stages": ["remesh", "stitchmesh", "yarn", "relax", "print"]},
            "counts": {"relax": {"held_points": 269}}}
    advice = _print_advice(knit)
    assert "held 269 yarn points" in advice and "another --seed or --stitch-size" in advice
    knit["counts"]["relax"]["held_points"] = 0
    assert "held" not in _print_advice(knit) and "--seed" in _print_advice(knit)
    # the run tried other seeds itself: it says which, and leaves --seed out of the levers
    tried = {**knit, "parameters": {**knit["parameters"], "seed": 1, "seeds_tried": [0, 1, 2]}}
    advice = _print_advice(tried)
    assert advice.startswith("the stitch meshes of --seed 0, 1 and 2 are all too crushed or folded for the yarn to "
                             "clear (the files are --seed 1's)"), advice
    assert "another --seed" not in advice and "another --stitch-size" in advice
    relaxed = _print_advice({"parameters": {"stages": ["relax", "print"]}, "counts": {}})
    assert "--seed" not in relaxed and "--yarn-diameter" in relaxed and "relax the yarns first" not in relaxed
    assert "relax the yarns first" in _print_advice({"parameters": {"stages": ["print"]}, "counts": {}})
    # where the model is thinner than the knit, no other stitch mesh helps: the advice says so
    thin = {"thickness_mm": 0.4, "at_mm": [1.0, 2.0, 3.0], "needed_mm": 4.788, "side_mm": 2.394, "diameter_mm": 2.0,
            "places": 5, "thin_places": 4}
    knit["stats"] = {"print": {"thin": thin}}
    advice = _print_advice(knit)
    assert advice.startswith("at 4 of the 5 closest places, the model is only 0.4 mm thick, and a knit of 2 mm "
                             "yarn needs 4.8 mm"), advice
    assert "thicken that part" in advice and "--seed does not help" in advice and "(1, 2, 3) mm" in advice
    assert "gives another stitch mesh" not in advice
    # where the model is too narrow round for the stitch, it says by how much to scale it up
    narrow = {"girth_mm": 40.3, "at_mm": [4.0, 5.0, 6.0], "stitches_around": 4.2, "needed_mm": 76.8,
              "stitch_mm": 9.6, "scale_to_mm": 290, "places": 8, "narrow_places": 5}
    knit["stats"] = {"print": {"narrow": narrow}}
    advice = _print_advice(knit)
    assert advice.startswith("at 5 of the 8 closest places, the model is only 40.3 mm round (4.2 stitches of "
                             "9.6 mm), and a knitted part needs at least 8 stitches round (76.8 mm)"), advice
    assert "--scale-to 290 or more" in advice and "(4, 5, 6) mm" in advice and "--seed" not in advice
    # with the stitch size from --stitches, scaling up only grows the stitches: it asks for more of them
    knit["parameters"].update(stitch_size_source="--stitches", stitches=4000, printer={"yarn_diameter": 2.0})
    advice = _print_advice({**knit, "stats": {"print": {"narrow": {**narrow, "extent_mm": 150.0}}}})
    assert "--stitches 15000 or more, with --scale-to 250 or more so that the 2 mm yarn fits their 4.96 mm " \
        "(or a thinner --yarn-diameter) (narrowest at (4, 5, 6) mm)" in advice, advice


def test_a_print_that_fails_on_a_part_too_narrow_round_says_so_in_run_json():
    from knitfab.yarn.generate import YarnModel
    from pipeline.stages import STAGES, StageContext
    from printprep.stage import PrintOptions
    from tests.knitfab.test_yarn import _tube
    from tests.printprep.yarns import ring

    # two yarns round a tube 20 mm across (62.8 mm round), 0.2 mm apart, in a knit of 9.6 mm stitches
    yarns = YarnModel([ring(10.0), ring(10.0, centre=(0, 0, 2.2))], np.array([True, True]), 2.0)
    square = PolyMesh(9.6 * np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), np.array([0, 4]),
                      np.arange(4))
    loaded = SimpleNamespace(mesh=_tube(10.0, 200.0), stitch_mesh=None, path=Path("tube.obj"))
    context = StageContext(loaded, PrintOptions(printer="fdm-pla", diameter=2.0, gap=0.4), 0, None,
                           {"stitchmesh": square, "yarn": yarns, "relax": yarns}, "test")
    out = next(s for s in STAGES if s.name == "print").run(context)
    assert not out.counts["pass"] and "thin" not in out.stats
    narrow = out.stats["narrow"]
    assert narrow["girth_mm"] == pytest.approx(62.8, abs=0.1) and narrow["stitch_mm"] == pytest.approx(9.6)
    assert narrow["narrow_places"] == narrow["places"] >= 1 and narrow["scale_to_mm"] == 250


def _watch_layouts(monkeypatch, fail_with_model=None, follow=False):
    """Record, per yarn-stage call, whether the yarn was laid out over the model (True) or over the stitch
    mesh itself (False), with ``follow`` as a pair with its ``follow_surface`` option;
    ``fail_with_model="yarn"`` makes the yarn stage stop over the model, "both" over either."""
    import knitfab.yarn.stage as yarn_stage

    real = yarn_stage.yarn_curves
    calls = []

    def yarn_curves(sm, surface, options, **kwargs):
        calls.append((surface is not None, options.follow_surface) if follow else surface is not None)
        if fail_with_model == "both" or (fail_with_model == "yarn" and surface is not None):
            raise StageError("yarn", f"made to stop (call {len(calls)})")
        return real(sm, surface, options, **kwargs)

    monkeypatch.setattr(yarn_stage, "yarn_curves", yarn_curves)
    return calls


def test_a_failed_print_check_lays_the_yarn_out_again_on_the_flat_faces_then_over_the_stitch_mesh(
        capsys, tmp_path, shapes, obj_file, monkeypatch):
    import printprep.stage

    calls = _watch_layouts(monkeypatch, follow=True)
    real_print = printprep.stage.print_yarns
    printed, fails = [], {"first": 2}

    def print_yarns(*args, **kwargs):   # the first prints fail their check, whatever they measured
        result = real_print(*args, **kwargs)
        printed.append(result.report["pass"])
        if len(printed) <= fails["first"]:
            report = {**result.report, "pass": False, "failures": ["made to fail"]}
            result = dataclasses.replace(result, report=report)
        return result

    monkeypatch.setattr(printprep.stage, "print_yarns", print_yarns)
    model = obj_file(shapes.sphere())
    out = tmp_path / "out"
    result = cli(capsys, "knit", model, "-o", out, "--stitches", "400", "--scale-to", "250")
    assert result.code == 0, result.err
    # over the model following its surface, over the model on the flat faces, over the stitch mesh
    assert calls == [(True, True), (True, False), (False, True)] and printed == [True, True, True]
    info = json.loads((out / "run.json").read_text())
    assert [(a["layout_surface"], a["follow_surface"], a["outcome"], a["kept"]) for a in info["attempts"]] == [
        ("model", True, "check failed", False), ("model", False, "check failed", False),
        ("stitchmesh", True, "passed", True)]
    second = info["attempts"][-1]
    assert second["min_gap_centreline_mm"] == info["counts"]["print"]["min_gap_centreline_mm"] > 0.376
    assert info["parameters"]["yarn"]["layout_surface"] == "stitchmesh" and info["status"] == "ok"
    assert json.loads((out / "report.json").read_text())["pass"]
    assert re.search(r"^yarn: .*; laid out over the stitch mesh itself \(over the model's surface and the stitch "
                     r"mesh's flat faces along the model's normals, they failed their check\)$", result.out, re.M), \
        result.out
    assert info["outputs"].count("yarn.bcc") == 1

    # the first fails only: the flat faces along the model's normals are kept
    calls.clear(), printed.clear()
    fails["first"] = 1
    flat = tmp_path / "flat"
    result = cli(capsys, "knit", model, "-o", flat, "--stitches", "400", "--scale-to", "250")
    assert result.code == 0, result.err
    assert calls == [(True, True), (True, False)]
    info = json.loads((flat / "run.json").read_text())
    assert info["parameters"]["yarn"]["layout_surface"] == "model"
    assert info["parameters"]["yarn"]["follow_surface"] is False
    assert re.search(r"^yarn: .*; laid out over the stitch mesh's flat faces along the model's normals \(over the "
                     r"model's surface, it failed its check\)$", result.out, re.M), result.out

    # asked for one surface (and one seed), the run lays the yarn out once and says the check fails
    calls.clear(), printed.clear()
    result = cli(capsys, "knit", model, "-o", tmp_path / "model", "--stitches", "400", "--scale-to", "250",
                 "--layout-surface", "model", "--seed", "0")
    assert result.code == 3 and calls == [(True, True)] and len(printed) == 1
    assert "made to fail" in result.err and "over the stitch mesh itself" not in result.err
    assert "attempts" not in json.loads((tmp_path / "model" / "run.json").read_text())


def test_a_failed_print_check_tries_other_seeds_and_keeps_the_first_that_passes(capsys, tmp_path, shapes,
                                                                                obj_file, monkeypatch):
    import printprep.stage

    real_print = printprep.stage.print_yarns
    printed = []

    def print_yarns(*args, **kwargs):   # the first two prints fail their check, whatever they measured
        result = real_print(*args, **kwargs)
        printed.append(result.report["pass"])
        if len(printed) <= 2:
            result = dataclasses.replace(result, report={**result.report, "pass": False,
                                                         "failures": [f"made to fail ({len(printed)})"]})
        return result

    monkeypatch.setattr(printprep.stage, "print_yarns", print_yarns)
    model = obj_file(shapes.sphere())
    knit = ("knit", model, "--stitches", "200", "--scale-to", "200", "--layout-surface", "model")
    out = tmp_path / "out"
    result = cli(capsys, *knit, "-o", out)
    assert result.code == 0, result.err
    assert printed == [True, True, True]
    info = json.loads((out / "run.json").read_text())
    assert info["parameters"]["seed"] == 2 and info["parameters"]["seeds_tried"] == [0, 1, 2]
    assert [(a["seed"], a["outcome"], a["kept"]) for a in info["attempts"]] == [
        (0, "check failed", False), (1, "check failed", False), (2, "passed", True)]
    assert re.search(r"^remesh: .*; --seed 2 \(--seed 0 and 1 failed\)$", result.out, re.M), result.out
    assert sorted(info["outputs"]) == sorted(set(info["outputs"]))
    assert json.loads((out / "report.json").read_text())["pass"]
    # every file is the kept seed's: the same stitch mesh as a run with --seed 2
    alone = tmp_path / "seed2"
    assert cli(capsys, *knit, "-o", alone, "--seed", "2", "--until", "stitchmesh").code == 0
    for name in ("remesh.obj", "stitchmesh.json"):
        assert (out / name).read_bytes() == (alone / name).read_bytes(), name

    # --seed given: that seed only; the check fails
    printed.clear()
    result = cli(capsys, *knit, "-o", tmp_path / "one", "--seed", "0")
    assert result.code == 3 and len(printed) == 1 and "made to fail (1)" in result.err
    assert "another --seed or --stitch-size" in result.err


def test_another_seed_is_tried_unless_the_check_passed_the_model_is_too_thin_or_time_is_up():
    from pipeline.runner import SEED_RETRY_SECONDS, _another_seed

    def attempt(passed, gap=0.1, **stats):
        return {"print": (None, SimpleNamespace(counts={"pass": passed, "min_gap_centreline_mm": gap}, stats=stats),
                          1.0)}

    assert _another_seed(attempt(False), 10.0) == "the print fails its check (smallest gap 0.100 mm)"
    assert _another_seed(attempt(True), 10.0) is None
    assert _another_seed(attempt(False), SEED_RETRY_SECONDS + 1) is None
    assert _another_seed(attempt(False, thin={"thin_places": 3}), 10.0) is None      # no stitch mesh helps
    assert _another_seed(attempt(False, narrow={"narrow_places": 3}), 10.0)          # some fold less
    relaxed = {"relax": (None, SimpleNamespace(counts={"clearance_ok": False, "min_separation_over_contact": 0.9},
                                               stats={}), 1.0)}
    assert "clearance check fails (closest pair 0.900" in _another_seed(relaxed, 10.0)
    stop = StageError("yarn", "a crushed stitch", another_seed=True)   # no seed got through yet
    assert _another_seed(None, 10.0, stop) == "the yarn stage stops on this stitch mesh"
    assert _another_seed(None, SEED_RETRY_SECONDS + 1, stop) is None


def test_a_stopped_yarn_stage_lays_the_yarn_out_again_and_the_first_error_stands_when_both_stop(
        capsys, tmp_path, shapes, obj_file, monkeypatch):
    model = obj_file(shapes.sphere())
    calls = _watch_layouts(monkeypatch, fail_with_model="yarn")
    result = cli(capsys, "knit", model, "-o", tmp_path / "a", "--stitches", "400", "--scale-to", "250",
                 "--until", "yarn")
    assert result.code == 0, result.err
    assert calls == [True, False]
    info = json.loads((tmp_path / "a" / "run.json").read_text())
    assert [(a["outcome"], a["kept"]) for a in info["attempts"]] == [("stopped", False), ("passed", True)]
    assert "made to stop (call 1)" in info["attempts"][0]["error"]
    assert (tmp_path / "a" / "yarn_initial.bcc").exists()

    calls = _watch_layouts(monkeypatch, fail_with_model="both")
    result = cli(capsys, "knit", model, "-o", tmp_path / "b", "--stitches", "400", "--scale-to", "250",
                 "--until", "yarn")
    assert calls == [True, False]
    one_error_line(result, r"knitfab: error: .*yarn: made to stop \(call 1\)")
    failed = json.loads((tmp_path / "b" / "run.json").read_text())
    assert failed["status"] == "failed" and not (tmp_path / "b" / "yarn_initial.bcc").exists()


def test_a_yarn_stage_stopped_by_a_crushed_stitch_remeshes_with_other_seeds(capsys, tmp_path, shapes, obj_file,
                                                                            monkeypatch):
    """A stop that another stitch mesh may get past (``another_seed``) is tried again with seeds 1 and 2;
    a stop that no stitch mesh helps (a model thinner than the knit), or a run given --seed, is not."""
    import knitfab.yarn.stage as yarn_stage

    real = yarn_stage.yarn_curves
    calls, plan = [], {}

    def yarn_curves(sm, surface, options, **kwargs):   # the first plan["stops"] calls stop
        calls.append(surface is not None)
        if len(calls) <= plan["stops"]:
            raise StageError("yarn", f"made to stop (call {len(calls)})", another_seed=plan["another_seed"])
        return real(sm, surface, options, **kwargs)

    monkeypatch.setattr(yarn_stage, "yarn_curves", yarn_curves)
    model = obj_file(shapes.sphere())
    knit = ("knit", model, "--stitches", "400", "--scale-to", "250", "--until", "yarn")

    plan.update(stops=2, another_seed=True)   # seed 0 stops over both surfaces, seed 1 gets through
    out = tmp_path / "out"
    result = cli(capsys, *knit, "-o", out)
    assert result.code == 0, result.err
    info = json.loads((out / "run.json").read_text())
    assert [(a["seed"], a["layout_surface"], a["outcome"], a["kept"]) for a in info["attempts"]] == [
        (0, "model", "stopped", False), (0, "stitchmesh", "stopped", False), (1, "model", "passed", True)]
    assert info["parameters"]["seed"] == 1 and info["status"] == "ok"
    alone = tmp_path / "seed1"
    assert cli(capsys, *knit, "-o", alone, "--seed", "1", "--until", "stitchmesh").code == 0
    assert (out / "stitchmesh.json").read_bytes() == (alone / "stitchmesh.json").read_bytes()

    calls.clear()
    plan.update(stops=99)   # every seed stops: seed 0's line, and which seeds were tried besides
    result = cli(capsys, *knit, "-o", tmp_path / "all")
    one_error_line(result, r"knitfab: error: .*yarn: made to stop \(call 1\) \(--seed 1 and 2 stopped too\)")
    assert len(calls) == 6
    assert json.loads((tmp_path / "all" / "run.json").read_text())["status"] == "failed"

    for stops, another_seed, seed in ((99, False, ()), (99, True, ("--seed", "0"))):
        calls.clear()
        plan.update(stops=stops, another_seed=another_seed)
        result = cli(capsys, *knit, "-o", tmp_path / f"once{another_seed}", *seed)
        one_error_line(result, r"knitfab: error: .*yarn: made to stop \(call 1\)$")
        assert len(calls) == 2   # the two layouts of one seed


def test_relax_rests_the_yarn_on_an_obstacle_file(capsys, tmp_path):
    # a ring of yarn round a rod, laid out 20% longer than it wants to be: it pulls in onto the rod, and
    # with the rod as --obstacle it stops at the clearance instead of going into it
    import trimesh

    from knitfab.yarn import read_bcc, write_bcc

    a = np.linspace(0, 2 * np.pi, 160, endpoint=False)
    ring = tmp_path / "ring.bcc"
    ring.write_bytes(write_bcc([np.stack([25 * np.cos(a), 25 * np.sin(a), np.zeros_like(a)], axis=1)], [True]))
    rod = tmp_path / "rod.stl"
    trimesh.creation.cylinder(radius=20.0, height=40.0, sections=256).export(rod)
    flags = ["--shrink", "0.2", "--anchor-radius", "3", "--yarn-iterations", "600", "-q"]

    def radius(out):
        curves, _, _ = read_bcc((out / "yarn.bcc").read_bytes())
        return np.hypot(curves[0][:, 0], curves[0][:, 1])

    free = cli(capsys, "relax", ring, "-o", tmp_path / "free", *flags)
    held = cli(capsys, "relax", ring, "-o", tmp_path / "held", "--obstacle", rod, "--obstacle-clearance", "3", *flags)
    assert free.code == 0 and held.code == 0, (free.err, held.err)
    assert radius(tmp_path / "free").min() < 22.5                  # without it the ring goes deeper
    assert radius(tmp_path / "held").min() > 23.0 - 0.01
    assert radius(tmp_path / "held").max() < 25.0                  # and it did pull in
    info = json.loads((tmp_path / "held" / "run.json").read_text())
    assert info["parameters"]["relax"]["obstacle"] == {"name": "rod.stl", "clearance_mm": 3.0, "triangles": 1024}
    assert info["stats"]["relax"]["solver"]["obstacle"]["under_after_mm"] < 0.01
    # by default the yarn's surface touches it: half the yarn diameter
    cli(capsys, "relax", ring, "-o", tmp_path / "touch", "--obstacle", rod, *flags)
    touch = json.loads((tmp_path / "touch" / "run.json").read_text())
    assert touch["parameters"]["relax"]["obstacle"]["clearance_mm"] == 1.0


def test_an_obstacle_that_cannot_be_used_is_one_clear_error(capsys, tmp_path, shapes, obj_file):
    model = obj_file(shapes.sphere())
    missing = cli(capsys, "knit", model, "-o", tmp_path / "a", "--scale-to", "250", "--obstacle", tmp_path / "none.stl")
    assert missing.code == 1 and "--obstacle" in missing.err and "none.stl" in missing.err
    assert missing.err.count("\n") == 1 and not (tmp_path / "a").exists()
    early = cli(capsys, "knit", model, "-o", tmp_path / "b", "--scale-to", "250", "--obstacle", model, "--until",
                "yarn")
    assert early.code == 1 and "relax stage" in early.err and not (tmp_path / "b").exists()
    glove = cli(capsys, "glove", model, "-o", tmp_path / "c", "--scale-to", "180", "--obstacle", model)
    assert glove.code == 1 and "scanned hand" in glove.err
