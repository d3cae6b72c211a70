"""The glove workflow: scan clean-up, units, the wrist, the enlarged and trimmed surface, the finger
check, the fit, and the command line, on a synthetic hand (a palm, four fingers and a thumb, a wrist
stub) and on the hands in ../shared/models."""

import json
from pathlib import Path

import numpy as np
import pytest

from knitfab.errors import InvalidInputError
from pipeline.cli import main
from pipeline.glove import (GloveOptions, _boundary_loops, check_fingers, find_wrist, fit_report, glove_surface,
                            load_scan, yarn_reach)

MODELS = Path(__file__).resolve().parents[3] / "shared" / "models"


def synthetic_hand(finger_radius: float = 9.0):
    """A closed hand in mm: a wrist stub along -y (y 0-40), a rounded palm (y 40-130), four fingers
    (y 130-210) and a thumb to the side. About 210 mm long."""
    import trimesh
    from manifold3d import Manifold

    def capsule(a, b, r):
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        length = float(np.linalg.norm(d))
        z = d / length
        x = np.cross(z, [0, 0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0, 0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        frame = np.c_[x, y, z, a].tolist()
        body = Manifold.cylinder(length, r, r, 32).transform(frame)
        return body + Manifold.sphere(r, 32).translate(a.tolist()) + Manifold.sphere(r, 32).translate(b.tolist())

    parts = [capsule([0, 0, 0], [0, 45, 0], 24.0),                       # wrist
             Manifold.cube([86, 80, 26], True).translate([0, 85, 0]),     # palm
             capsule([-30, 85, 0], [30, 85, 0], 13.0),
             capsule([-33, 55, 0], [-33, 120, 0], 13.0), capsule([33, 55, 0], [33, 120, 0], 13.0)]
    for x, length in zip((-33, -11, 11, 33), (60, 72, 75, 66)):
        parts.append(capsule([x, 120, 0], [x * 1.5, 120 + length, 0], finger_radius))
    parts.append(capsule([-40, 70, 0], [-85, 115, 0], finger_radius + 1.0))   # thumb
    hand = Manifold.batch_boolean(parts, __import__("manifold3d").OpType.Add)
    mesh = hand.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=True)


@pytest.fixture(scope="module")
def hand_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("hand") / "hand.obj"
    synthetic_hand().export(path)
    return path


@pytest.fixture(scope="module")
def scan(hand_file):
    return load_scan(hand_file)


#: the level set's grid in these tests (the workflow's default is finer): quick, and still well under
#: the offset
GRID = 2.0


@pytest.fixture(scope="module")
def surface(scan):
    return glove_surface(scan, GloveOptions(ease=2.0, grid=GRID), stitch_size=8.0, diameter=1.5)


def test_the_synthetic_hand_is_a_closed_hand(scan):
    assert scan.mesh.is_watertight and scan.mesh.volume > 0
    assert 190 < np.ptp(scan.mesh.vertices[:, 1]) < 240


def test_a_scan_in_other_units_says_which_units_would_fit(hand_file, tmp_path):
    import trimesh

    metres = tmp_path / "hand_m.obj"
    m = trimesh.load(hand_file)
    m.apply_scale(0.001)
    m.export(metres)
    with pytest.raises(InvalidInputError, match=r"mm long in mm, but a hand is about 150-220 mm long: --units m"):
        load_scan(metres)
    assert load_scan(metres, units="m").mesh.is_watertight
    # a size no unit fixes: say which --scale-to would
    odd = tmp_path / "hand_odd.obj"
    m.apply_scale(3.0)
    m.export(odd)
    with pytest.raises(InvalidInputError, match=r"no unit makes it hand-sized; --scale-to \d+"):
        load_scan(odd)


def test_a_missing_or_empty_scan_is_one_clear_error(tmp_path):
    with pytest.raises(InvalidInputError, match="no such file"):
        load_scan(tmp_path / "none.obj")
    bad = tmp_path / "few.xyz"
    bad.write_text("0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(InvalidInputError, match="too few"):
        load_scan(bad)


def test_debris_and_holes_are_cleaned(hand_file, tmp_path):
    import trimesh

    m = trimesh.load(hand_file)
    # cut the wrist open (drop the faces below y = 5) and add a speck of debris
    keep = m.triangles_center[:, 1] > 5.0
    opened = trimesh.Trimesh(m.vertices, m.faces[keep], process=True)
    speck = trimesh.creation.icosphere(1, 1.0)
    speck.apply_translation([150, 0, 0])
    path = tmp_path / "open.ply"
    trimesh.util.concatenate([opened, speck]).export(path)
    s = load_scan(path)
    assert any("largest of 2 components" in n for n in s.notes)
    assert any("capped 1 hole" in n for n in s.notes)
    assert s.mesh.is_watertight and s.mesh.volume > 0


def test_a_point_cloud_is_reconstructed(scan, tmp_path):
    rng = np.random.default_rng(0)
    points, _ = __import__("trimesh").sample.sample_surface_even(scan.mesh, 20000, seed=0)
    outliers = points.mean(axis=0) + rng.normal(scale=150.0, size=(40, 3))
    path = tmp_path / "hand.xyz"
    np.savetxt(path, np.r_[points, outliers])
    s = load_scan(path)
    assert s.kind == "points" and s.input_size["points"] == len(points) + 40
    assert any("outlier" in n for n in s.notes)
    # the reconstruction is the hand: about its size and volume
    assert abs(np.ptp(s.mesh.vertices[:, 1]) - np.ptp(scan.mesh.vertices[:, 1])) < 10
    assert s.mesh.volume == pytest.approx(scan.mesh.volume, rel=0.15)


def test_the_wrist_is_found_at_the_narrow_part_away_from_the_fingers(scan):
    w = find_wrist(scan.mesh)
    assert w["normal"][1] > 0.95                     # towards the fingers (+y)
    assert -25 < w["origin"][1] < 45                 # on the wrist stub, not the palm
    assert w["circumference_mm"] == pytest.approx(2 * np.pi * 24, rel=0.05)
    assert w["finger_loops"] >= 4


def test_the_glove_surface_is_one_open_surface_outside_the_hand(scan, surface):
    g = surface
    assert g.cut["automatic"]
    assert len(_boundary_loops(np.asarray(g.mesh.faces))) == 1 and g.mesh.euler_number == 1
    assert g.offset == pytest.approx(2.0 + yarn_reach(1.5))
    # no point of it is closer to the hand than the offset (to the level set's grid); most lie at it
    # (the closing of the web between fingers puts some farther)
    from pipeline.glove import _scene
    import open3d as o3d

    d = _scene(scan.mesh).compute_signed_distance(o3d.core.Tensor(g.mesh.vertices.astype(np.float32))).numpy()
    assert d.min() > g.offset - g.stats["grid_mm"]
    assert np.median(d) == pytest.approx(g.offset, abs=0.2 * g.stats["grid_mm"])
    # the cuff is the wrist grown by the offset
    assert g.stats["cuff_circumference_mm"] == pytest.approx(2 * np.pi * (24 + g.offset), rel=0.05)


def test_a_given_cut_plane_is_kept(scan):
    g = glove_surface(scan, GloveOptions(cut_plane=(0, 60, 0, 0, 1, 0), grid=GRID), stitch_size=8.0, diameter=1.5)
    assert not g.cut["automatic"]
    assert g.mesh.vertices[:, 1].min() == pytest.approx(60, abs=0.5)
    with pytest.raises(InvalidInputError, match="leaves nothing"):
        glove_surface(scan, GloveOptions(cut_plane=(0, 900, 0, 0, 1, 0), grid=GRID), stitch_size=8.0, diameter=1.5)


def test_thin_fingers_are_refused_with_the_stitch_size_that_would_knit_them(surface):
    g = surface
    ok = check_fingers(g, 4.0)
    assert ok["fingers"] >= 4 and len(ok["finger_circumferences_mm"]) == 5
    # a finger of radius 9 mm grown by the offset: about 2 pi (9 + offset) round
    assert ok["narrowest_mm"] == pytest.approx(2 * np.pi * (9 + g.offset), rel=0.1)
    with pytest.raises(InvalidInputError, match=r"the finger at \(.*\) mm is \d+ mm round at its narrowest.*"
                                                r"--stitch-size \d+\.\d\d or smaller would knit it"):
        check_fingers(g, 12.0)


def test_the_fit_measures_the_clearance_to_the_hand(scan, surface):
    g = surface
    fit = fit_report(scan.mesh, g.mesh.vertices, g, 2.0)
    assert fit["clearance_min_mm"] == pytest.approx(g.offset, abs=g.stats["grid_mm"])
    assert not fit["cuts_into_hand"] and fit["clearance_at_least_ease"]
    assert fit["hand_widest_section_mm"] > fit["cuff_circumference_mm"] * 0.9
    inside = fit_report(scan.mesh, scan.mesh.vertices * 0.95 + [0, 5, 0], g, 2.0)
    assert inside["cuts_into_hand"] and not inside["clearance_at_least_ease"]
    assert inside["share_inside_hand"] > 0.5 and len(inside["closest_at_mm"]) == 3
    # the print stage's check of each attempt (PrintOptions.accept) says the same
    from pipeline.glove import HandFit

    check = HandFit(scan.mesh)
    assert check(np.asarray(g.mesh.vertices)) is None and check(np.zeros((0, 3))) is None
    said = check(scan.mesh.vertices * 0.95 + [0, 5, 0])
    assert said.startswith("the glove cuts into the hand: its yarn comes ") and "mm inside it at (" in said
    assert check.describe()["hand_triangles"] == len(scan.mesh.faces)


def test_glove_command_errors_are_one_line(capsys, hand_file, tmp_path):
    code = main(["glove", str(hand_file), "-o", str(tmp_path / "out"), "--stitch-size", "20", "--grid", "2"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "finger" in err and "--stitch-size" in err
    assert not (tmp_path / "out").exists()
    code = main(["glove", str(hand_file), "-o", str(tmp_path / "out"), "--cut-plane", "1,2,3"])
    assert code == 2 and "X,Y,Z,NX,NY,NZ" in capsys.readouterr().err


def test_glove_command_writes_the_surface_and_the_stitch_mesh(capsys, hand_file, tmp_path):
    out = tmp_path / "glove"
    code = main(["glove", str(hand_file), "-o", str(out), "--stitch-size", "6", "--until", "stitchmesh", "-q",
                 "--grid", "2"])
    assert code == 0, capsys.readouterr().err
    assert (out / "glove_surface.ply").exists() and (out / "stitchmesh.json").exists()
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "ok" and info["glove"]["cut"]["automatic"]
    sm = json.loads((out / "stitchmesh.json").read_text())
    assert len(sm["faces"]) == info["counts"]["stitchmesh"]["faces"] > 500
    assert info["glove"]["fingers"]["stitches_around"] >= 8


@pytest.mark.models
@pytest.mark.parametrize("name", ["hand_smpl_closed.obj", "hand_smpl_lowres.obj"])
def test_the_hands_of_the_models_give_one_open_glove_surface(name):
    s = load_scan(MODELS / name, scale_to=190)
    g = glove_surface(s, GloveOptions(), stitch_size=6.0, diameter=1.0)
    assert len(_boundary_loops(np.asarray(g.mesh.faces))) == 1
    assert g.cut["automatic"] and g.cut["position_along_hand"] < 0.2
    assert check_fingers(g, 6.0)["fingers"] >= 4


@pytest.mark.models
def test_the_glove_workflow_runs_end_to_end_on_the_open_hand(capsys, tmp_path):
    out = tmp_path / "glove"
    code = main(["glove", str(MODELS / "hand_smpl_lowres.obj"), "-o", str(out), "--scale-to", "188",
                 "--printer", "sls-pa12", "--yarn-diameter", "1", "--gap", "0.5"])
    err = capsys.readouterr().err
    info = json.loads((out / "run.json").read_text())
    report = json.loads((out / "report.json").read_text())
    fit = info["glove"]["fit"]
    assert report["glove"]["fit"] == fit and "Glove fit" in (out / "report.html").read_text()
    # exit 3 exactly when the glove cuts into the hand or the print fails its report, and says which
    assert code == (3 if fit["cuts_into_hand"] or not report["pass"] else 0), err
    if fit["cuts_into_hand"]:
        assert "the glove cuts into the hand" in err
    assert fit["clearance_median_mm"] > 2.0 and fit["cuff_circumference_mm"] > 0
    # the knit relaxed onto the hand as an obstacle: it keeps the ease (within the print mesh's tolerance)
    assert info["parameters"]["relax"]["obstacle"] == {"name": "hand", "clearance_mm": 2.5, "triangles":
                                                       info["parameters"]["relax"]["obstacle"]["triangles"]}
    assert fit["clearance_at_least_ease"] and not fit["cuts_into_hand"]
    # laid out over the glove surface only (the stitch mesh's flat faces failed every glove tried)
    # (run.json lists the attempts only when there were several: one that passes at once has none)
    assert {a["layout_surface"] for a in info.get("attempts", [])} <= {"model"}
    assert info["parameters"]["yarn"]["layout_surface"] == "model"
    assert info["glove"]["surface"]["boundary_loops"] == 1 and info["glove"]["cut"]["automatic"]
    for name in ("glove_surface.ply", "remesh.obj", "stitchmesh.json", "yarn.bcc", "print.3mf", "print.stl"):
        assert (out / name).stat().st_size > 0
