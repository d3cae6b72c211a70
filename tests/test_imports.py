"""Imports flow one way: pipeline -> printprep -> knitfab (STYLE.md)."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("knitfab", "printprep", "pipeline")
#: what each package may import from the project
ALLOWED = {"knitfab": {"knitfab"}, "printprep": {"knitfab", "printprep"},
           "pipeline": {"knitfab", "printprep", "pipeline"}}
HEAVY = {"trimesh", "open3d", "warp", "manifold3d", "build123d"}


def imported_packages(path: Path, *, module_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = tree.body if module_level_only else ast.walk(tree)
    names = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def sources(package: str):
    return sorted((REPO / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_flow_one_way(package):
    assert sources(package), f"no sources under {package}/"
    for path in sources(package):
        project = imported_packages(path) & set(PACKAGES)
        assert project <= ALLOWED[package], f"{path.relative_to(REPO)} imports {sorted(project - ALLOWED[package])}"


def test_pipeline_imports_heavy_packages_only_inside_functions():
    for path in sources("pipeline"):
        heavy = imported_packages(path, module_level_only=True) & HEAVY
        assert not heavy, f"{path.relative_to(REPO)} imports {sorted(heavy)} at module level"


def test_the_checker_sees_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import numpy\nfrom pipeline.cli import main\ndef f():\n    import trimesh\n")
    assert imported_packages(probe) == {"numpy", "pipeline", "trimesh"}
    assert imported_packages(probe, module_level_only=True) == {"numpy", "pipeline"}
