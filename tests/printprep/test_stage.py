import json

import numpy as np
import pytest

from knitfab.errors import InvalidInputError
from printprep.stage import PrintOptions, print_yarns
from printprep.validate import check_solid, read_solid
from tests.printprep.yarns import hopf_link, ring


def test_an_interlocked_pair_passes_with_every_figure_of_the_report():
    result = print_yarns(hopf_link(6.0), [True, True], PrintOptions(printer="fdm-pla"), version="test",
                         source="link.bcc")
    r = result.report
    assert result.ok and r["pass"] and r["failures"] == []
    assert r["yarns"] == 2 and r["watertight"] and r["fusion"] == {"checked": True, "bodies": 2, "yarns": 2,
                                                                    "ok": True, "fused_yarns": []}
    assert r["required_gap_mm"] == 0.4 and r["printer"]["name"] == "fdm-pla"
    m = r["measured_min_gap_mm"]
    # the rings pass 6 mm from each other's centreline: a 4 mm gap, beyond the search, so none within reach
    assert m["centreline"] is None and m["mesh"] is None
    assert r["violations"]["centreline"]["count"] == 0 and r["violations"]["mesh"]["count"] == 0
    assert r["triangles"] == sum(p["triangles"] for p in r["per_yarn"]) and r["volume_mm3"] > 0
    assert set(r["seconds"]) == {"sweep", "solids", "union", "checks", "export"}
    json.dumps(r)                                                # JSON-ready
    assert result.html.count("<img") == 3 and "PASS" in result.html   # no stitch mesh: no edge histogram
    assert result.stl[:80].startswith(b"knitfab test") and result.threemf[:2] == b"PK"


def test_yarns_too_close_fail_with_the_place_the_yarns_and_the_gap():
    # two rings 2.2 mm apart, centre to centre: a 0.2 mm gap all round
    result = print_yarns([ring(10.0), ring(10.0, centre=(0, 0, 2.2))], [True, True],
                         PrintOptions(printer="fdm-pla"), stitch_edges=None)
    r = result.report
    assert not r["pass"] and r["fusion"]["ok"]
    assert r["measured_min_gap_mm"]["centreline"] == pytest.approx(0.2, abs=0.01)
    v = r["violations"]["centreline"]["listed"][0]
    assert v["yarns"] == [1, 2] and v["gap_mm"] == pytest.approx(0.2, abs=0.01)
    assert abs(v["position_mm"][2] - 1.1) < 0.05 and abs(np.hypot(*v["position_mm"][:2]) - 10.0) < 0.1
    assert r["failures"][0].startswith("1 place closer than 0.376 mm on the centrelines")
    assert "FAIL" in result.html


def test_a_thinner_yarn_than_the_printer_holds_is_refused():
    with pytest.raises(InvalidInputError, match=r"--yarn-diameter 1 mm is under the fdm-pla minimum of 1.6 mm"):
        print_yarns([ring(10.0)], [True], PrintOptions(printer="fdm-pla", diameter=1.0))
    with pytest.raises(InvalidInputError, match="no yarns to print"):
        print_yarns([], np.zeros(0, bool), PrintOptions())


def test_the_solid_check_reads_back_what_the_print_stage_wrote(tmp_path):
    from printprep.printers import get_printer

    result = print_yarns(hopf_link(6.0), [True, True], PrintOptions())
    for name, data in (("print.3mf", result.threemf), ("print.stl", result.stl)):
        (tmp_path / name).write_bytes(data)
        meshes = read_solid(tmp_path / name)
        assert len(meshes) == 2
        report, _ = check_solid(meshes, get_printer("fdm-pla"))
        assert report["pass"] and report["fusion"]["bodies"] == 2 and report["watertight"]
    # two rings fused into one: one body in the STL, and a solid check that fails on it
    fused = print_yarns([ring(10.0), ring(10.0, centre=(0, 0, 1.0))], [True, True], PrintOptions())
    (tmp_path / "fused.3mf").write_bytes(fused.threemf)
    report, _ = check_solid(read_solid(tmp_path / "fused.3mf"), get_printer("fdm-pla"))
    assert not report["pass"] and report["fusion"]["bodies"] == 1
    with pytest.raises(InvalidInputError, match="not a readable 3MF file"):
        (tmp_path / "junk.3mf").write_bytes(b"not a zip")
        read_solid(tmp_path / "junk.3mf")


def test_sparse_and_repeated_control_points_print_and_a_lone_point_is_refused():
    # a straight 10 mm yarn of two control points: its two halves are neighbours along it, not a contact
    result = print_yarns([np.array([[0.0, 0, 0], [10, 0, 0]])], [False], PrintOptions())
    assert result.ok and result.report["violations"]["mesh"]["count"] == 0
    # a closed square of four points 20 mm apart, and a yarn with a repeated point
    assert print_yarns([np.array([[0.0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0]])], [True], PrintOptions()).ok
    # a closed triangle: near each corner its two sides come within the gap, far apart along the yarn
    corners = print_yarns([np.array([[0.0, 0, 0], [10, 0, 0], [5, 8, 0]])], [True], PrintOptions()).report
    assert corners["violations"]["centreline"]["listed"][0]["yarns"] == [1, 1]
    assert print_yarns([np.array([[0.0, 0, 0], [0, 0, 0], [10, 0, 0], [10, 5, 0]])], [False], PrintOptions()).ok
    with pytest.raises(InvalidInputError, match=r"^yarn 2 has 1 distinct point: an open yarn needs at least 2$"):
        print_yarns([ring(10.0), np.array([[0.0, 0, 0]])], [True, False], PrintOptions())


def test_a_workflow_check_that_names_a_failure_fails_the_report():
    seen = []

    def accept(vertices):
        seen.append(vertices.shape)
        return "made to fail by the workflow" if len(seen) == 1 else None

    options = PrintOptions(printer="fdm-pla", accept=accept)
    failed = print_yarns(hopf_link(6.0), [True, True], options)
    assert not failed.ok and not failed.report["pass"]
    assert failed.report["failures"] == ["made to fail by the workflow"] and "made to fail" in failed.html
    assert seen[0][1] == 3 and seen[0][0] >= failed.report["triangles"] / 2   # every solid's vertices
    passed = print_yarns(hopf_link(6.0), [True, True], options)
    assert passed.ok and passed.report["failures"] == []
