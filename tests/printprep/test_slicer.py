"""PrusaSlicer's command line loads and slices what the print stage writes (``.ci/run`` installs it)."""

import shutil
import subprocess

import pytest

from printprep.stage import PrintOptions, print_yarns
from tests.printprep.yarns import hopf_link

SLICER = shutil.which("prusa-slicer")
pytestmark = pytest.mark.skipif(SLICER is None, reason="prusa-slicer is not installed (apt-get install prusa-slicer; "
                                                       ".ci/run installs it)")


def run(*args, timeout=300):
    return subprocess.run([SLICER, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    out = tmp_path_factory.mktemp("print")
    result = print_yarns(hopf_link(8.0), [True, True], PrintOptions(printer="fdm-pla"), version="test")
    assert result.ok
    (out / "print.3mf").write_bytes(result.threemf)
    (out / "print.stl").write_bytes(result.stl)
    return out


def test_prusaslicer_reads_the_stl_as_one_manifold_solid_of_two_parts(files):
    info = run("--info", files / "print.stl")
    assert info.returncode == 0, info.stderr[-2000:]
    assert "manifold = yes" in info.stdout and "number_of_parts =  2" in info.stdout


@pytest.mark.parametrize("name, extra", [("print.stl", []), ("print.3mf", ["--dont-arrange"])])
def test_prusaslicer_slices_the_print_files_to_gcode(files, tmp_path, name, extra):
    # PrusaSlicer 2.5 reads each component of the 3MF object as an object of its own, and its command
    # line would arrange them apart (they are interlocked); --dont-arrange keeps them where the file puts them
    gcode = tmp_path / (name + ".gcode")
    sliced = run("--export-gcode", *extra, files / name, "--output", gcode)
    assert sliced.returncode == 0, (sliced.stdout + sliced.stderr)[-2000:]
    text = gcode.read_text()
    assert text.count("\nG1 ") > 1000
    assert "error" not in sliced.stderr.lower().replace("error_", "")
