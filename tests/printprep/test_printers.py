import dataclasses

import pytest

from knitfab.errors import InvalidInputError
from printprep.printers import DEFAULT_PRINTER, PRINTERS, Process, get_printer


@pytest.mark.parametrize("name, process, yarn, min_yarn, gap, min_gap", [
    ("fdm-pla", Process.FDM, 2.0, 1.6, 0.4, 0.4),
    ("fdm-tpu", Process.FDM, 2.4, 2.0, 0.6, 0.6),
    ("sls-pa12", Process.SLS, 1.5, 1.0, 0.6, 0.5),
    ("mjf-pa12", Process.MJF, 1.5, 1.0, 0.7, 0.5),
])
def test_profiles_match_the_spec(name, process, yarn, min_yarn, gap, min_gap):
    p = get_printer(name)
    assert (p.name, p.process, p.yarn_diameter, p.min_yarn_diameter, p.gap, p.min_gap) == \
        (name, process, yarn, min_yarn, gap, min_gap)
    assert p.default_stitch_size == pytest.approx(4 * (yarn + gap))


def test_exactly_the_four_profiles_and_the_default():
    assert sorted(PRINTERS) == ["fdm-pla", "fdm-tpu", "mjf-pa12", "sls-pa12"]
    assert DEFAULT_PRINTER == "fdm-pla" and get_printer().name == "fdm-pla"


def test_unknown_printer_lists_the_known_ones():
    with pytest.raises(InvalidInputError, match=r"^unknown printer 'sla'; choose one of fdm-pla, fdm-tpu, "
                                                r"sls-pa12, mjf-pa12$"):
        get_printer("sla")


def test_overrides_change_the_stitch_size():
    p = get_printer("sls-pa12", yarn_diameter=2.0, gap=0.5)
    assert (p.yarn_diameter, p.gap) == (2.0, 0.5)
    assert p.default_stitch_size == pytest.approx(10.0)
    assert PRINTERS["sls-pa12"].yarn_diameter == 1.5  # the table is untouched


def test_overrides_at_the_minimum_are_allowed():
    p = get_printer("mjf-pa12", yarn_diameter=1.0, gap=0.5)
    assert (p.yarn_diameter, p.gap) == (1.0, 0.5)


@pytest.mark.parametrize("kwargs, message", [
    ({"yarn_diameter": 1.2}, r"^--yarn-diameter 1\.2 mm is under the fdm-pla minimum of 1\.6 mm"),
    ({"gap": 0.3}, r"^--gap 0\.3 mm is under the fdm-pla minimum of 0\.4 mm"),
    ({"gap": -1.0}, r"^--gap -1: the gap must be a positive length in mm$"),
    ({"yarn_diameter": float("nan")}, r"^--yarn-diameter nan: the yarn diameter must be a positive length"),
])
def test_overrides_under_the_minimum_are_refused(kwargs, message):
    with pytest.raises(InvalidInputError, match=message):
        get_printer("fdm-pla", **kwargs)


def test_profiles_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        get_printer().gap = 0.1
