"""Smoke test of benchmarks/remesh.py: one small model, Instant Meshes only
(no timing is asserted; timing belongs to the benchmark itself)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def load_benchmark():
    spec = importlib.util.spec_from_file_location("remesh_benchmark", REPO / "benchmarks" / "remesh.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.models
def test_benchmark_runs_instant_meshes_on_a_small_model(models_dir, tmp_path, capsys):
    pytest.importorskip("pyinstantmeshes")
    bench = load_benchmark()
    out = tmp_path / "remesh.json"
    assert bench.main(["--models", str(models_dir), "--only", "cube_no_bottom", "--densities", "200",
                       "--methods", "instant_meshes", "--samples", "5000", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    rows = {r["method"]: r for r in result["rows"]}
    assert set(rows) == {"instant_meshes", "instant_meshes_split"}
    row = rows["instant_meshes"]
    assert row["error"] is None and row["model"] == "cube_no_bottom"
    # the paper's split leaves triangles and quads only, and more triangles than before
    split = rows["instant_meshes_split"]
    assert split["tri_quad_only"] and split["triangles"] >= row["triangles"] + 3 * row["other"]
    assert abs(row["faces"] - 200) < 60 and row["quad_fraction"] > 0.8
    assert row["boundary_loops_in"] == 1 and row["genus_in"] == 0
    assert "cube_no_bottom" in capsys.readouterr().out


@pytest.mark.models
def test_benchmark_selects_orientable_manifold_models(models_dir):
    names = {m["name"] for m in load_benchmark().select_models(models_dir, None)}
    assert not names & {"moebius", "hourglass_ico", "triple_vierbein"}
    assert {"bunny", "boot", "plane_holes", "fertility"} <= names
