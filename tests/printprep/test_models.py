"""The whole chain on real models, to the print files and the report (``-m models``)."""

import json

import pytest

from pipeline.cli import main


@pytest.mark.models
@pytest.mark.parametrize("name", ["bunny.obj", "torus.obj"])
def test_real_models_knit_to_print_files_whose_report_tells_the_truth(models_dir, tmp_path, capsys, name):
    # 600 stitches is coarse for the bunny's ears: the yarn stage may refuse a folded stitch there, in one
    # line that says so and that another seed gives another stitch mesh. Users follow that advice; so does
    # the test, for up to three seeds
    for seed in range(3):
        out = tmp_path / f"out{seed}"
        code = main(["knit", str(models_dir / name), "-o", str(out), "--stitches", "600", "--scale-to", "220",
                     "--seed", str(seed), "-q"])
        err = capsys.readouterr().err
        if (out / "report.json").exists():
            break
        assert code == 1 and "yarn topology" in err and "--seed" in err, err
    else:
        pytest.fail(f"no print from three seeds: {err}")
    report = json.loads((out / "report.json").read_text())
    # exit 3 exactly when the report fails; the files are there either way
    assert code == (0 if report["pass"] else 3)
    assert (out / "print.stl").stat().st_size > 84 and (out / "print.3mf").stat().st_size > 0
    # every yarn is one watertight solid; the fusion test says whether two fuse, and a print that passes has
    # none that do
    assert report["watertight"] and report["fusion"]["ok"] == (report["fusion"]["bodies"] == report["yarns"])
    assert report["fusion"]["ok"] or not report["pass"]
    # the two gap measures agree within the chord error wherever both see a pair
    if report["measures_differ_mm"] is not None:
        assert report["measures_differ_mm"] <= report["measures_agree_within_mm"] + 1e-6
    # the solid check of the 3MF finds the same yarns and agrees on the gaps between yarns
    code = main(["check", str(out / "print.3mf"), "-o", str(tmp_path / "solid")])
    capsys.readouterr()
    solid = json.loads((tmp_path / "solid" / "report.json").read_text())
    assert solid["yarns"] == report["yarns"] and solid["watertight"]
    assert solid["fusion"]["ok"] == report["fusion"]["ok"]
    assert (tmp_path / "solid" / "report.html").read_text().count("<img") == 1
    between = report["measured_min_gap_mm"]["manifold_between_yarns"]
    if between is not None and solid["measured_min_gap_mm"]["manifold_between_yarns"] is not None:
        assert solid["measured_min_gap_mm"]["manifold_between_yarns"] == pytest.approx(between, abs=1e-3)
