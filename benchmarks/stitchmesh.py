"""Benchmark of the stitchmesh stage (labelling, knitting direction, subdivision).

Runs ``knit --until stitchmesh`` in-process on every model the remesh
benchmark covers, at about 1,000 and 4,000 remesh faces (``--stitches 4F``),
and prints per model: remesh faces, odd-valence vertices, half-edge
disagreements after the solve and the solver's bound, whether optimality was
proven, triangles before / after the post-processing, rows and closed rows,
stitch faces by type, the vertices where a wale-direction mismatch must start
(``oddv``, after the repair of knitfab.label.direction; ``--no-direction-repair``
labels without it),
wale-direction mismatches (count and % of course edges), the validator's
verdict, and seconds for labelling (repair included), direction assignment
and subdivision. Writes the rows as JSON to benchmarks/results/.

Usage::

    python benchmarks/stitchmesh.py [--models DIR] [--only NAME[,NAME]] [--faces 1000,4000] [--no-direction-repair]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS, STITCHES_PER_FACE, select_models  # noqa: E402
from table import format_table as _format_table, save_results  # noqa: E402

COLUMNS = [  # header, width, key, format
    ("model", 20, "model", "s"), ("F", 5, "target_faces", "d"), ("F rm", 6, "remesh_faces", "d"),
    ("odd", 5, "odd_vertices", "d"), ("dis", 4, "disagreements", "d"), ("bnd", 4, "bound", "d"),
    ("opt", 4, "optimal", "b"), ("tri>", 5, "triangles_before", "d"), ("tri<", 5, "triangles_after", "d"),
    ("rows", 5, "rows", "d"), ("closed", 6, "closed_rows", "d"), ("knit", 6, "knit", "d"),
    ("inc", 5, "increase", "d"), ("dec", 5, "decrease", "d"), ("rowend", 6, "row_end", "d"),
    ("oddv", 5, "direction_odd", "d"), ("mism", 5, "mismatches", "d"), ("mism%", 6, "mismatch_percent", ".2f"), ("valid", 5, "valid", "b"),
    ("t lab", 6, "t_label", ".2f"), ("t dir", 6, "t_direction", ".2f"), ("t sub", 6, "t_subdivision", ".3f"),
]


def run_one(model: dict, target_faces: int, out: Path, direction_repair: bool = True) -> dict:
    from knitfab.stitchmesh.stage import StitchMeshOptions
    from pipeline.config import RunConfig
    from pipeline.runner import run

    row = {"model": model["name"], "target_faces": target_faces, "direction_repair": direction_repair}
    config = RunConfig(input_path=model["path"], output_dir=out, until="stitchmesh",
                       stitches=STITCHES_PER_FACE * target_faces,
                       stage_options={"stitchmesh": StitchMeshOptions(direction_repair=direction_repair)})
    t = time.perf_counter()
    try:
        info = run(config).info
    except Exception as exc:  # a failed model is a row, not the end of the benchmark
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    row["seconds"] = time.perf_counter() - t
    stats = info["stats"]["stitchmesh"]
    half = stats["label"]["halfedge"]
    edges = stats["label"]["edges"]
    direction = stats["direction"]
    counts = stats["validation"]["counts"]
    row.update({
        "remesh_faces": info["counts"]["remesh"]["faces"], "odd_vertices": half["odd_vertices"],
        "disagreements": half["disagreements"], "bound": half["bound"], "optimal": half["optimal"],
        "solver_status": half["status"], "triangles_before": edges["triangles_before"],
        "triangles_after": edges["triangles_after"], "rows": direction["rows"],
        "closed_rows": direction["closed_rows"], "knit": counts["knit"], "increase": counts["increase"],
        "decrease": counts["decrease"], "row_end": counts["row_end"], "mismatches": direction["mismatches"],
        "mismatch_percent": direction["mismatch_percent"], "valid": stats["validation"]["ok"],
        "direction_odd": direction["odd_vertices"],
        "repair_seconds": edges.get("direction_repair", {}).get("seconds"),
        "t_label": stats["seconds"]["label"], "t_direction": stats["seconds"]["direction"],
        "t_subdivision": stats["seconds"]["subdivision"],
    })
    return row


def format_table(rows: list[dict]) -> str:
    return _format_table(rows, COLUMNS, lambda row: f"{row['model']:<20} {row['target_faces']:>5}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--only", help="comma-separated model names")
    parser.add_argument("--faces", default="1000,4000", help="target remesh faces (default: %(default)s)")
    parser.add_argument("--no-direction-repair", dest="direction_repair", action="store_false",
                        help="label without the direction repair (knitfab.label.direction), as before it")
    args = parser.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    models = select_models(args.models, only)
    densities = [int(x) for x in args.faces.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for model in models:
            for faces in densities:
                row = run_one(model, faces, Path(tmp) / f"{model['name']}_{faces}", args.direction_repair)
                rows.append(row)
                print(format_table([row]).splitlines()[-1], flush=True)
    print()
    print(format_table(rows))
    ok = [r for r in rows if "error" not in r]
    summary = {
        "runs": len(rows), "failed": len(rows) - len(ok),
        "valid": sum(1 for r in ok if r["valid"]), "optimal": sum(1 for r in ok if r["optimal"]),
        "mismatch_percent_max": max((r["mismatch_percent"] for r in ok), default=None),
        "direction_repair": args.direction_repair,
    }
    print(f"\n{summary['runs']} runs, {summary['failed']} failed, {summary['valid']} valid stitch meshes, "
          f"{summary['optimal']} labellings proven optimal, worst mismatch {summary['mismatch_percent_max']}%")
    save_results("stitchmesh", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
