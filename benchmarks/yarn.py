"""Benchmark of the yarn curves (issue 4): mesh relaxation, generation, clearance, topology.

Runs ``knit --until stitchmesh`` in-process on the models of the stitch-mesh
benchmark at about 1,000 remesh faces, then the yarn stage's work
(``knitfab.yarn.stage.yarn_curves``: mesh-based relaxation on the model's
surface, yarn generation, the clearance measurement and the topology check),
and prints per model: stitches, yarn curves (closed / open), control points,
stitch edge-length coefficient of variation before / after the relaxation,
the faces turned against the surface ("fold", folded) before / after it,
the smallest distance between non-neighbouring yarn parts / yarn diameter,
the share of yarn length under 0.9 diameters, loops caught / received, the
knits and increases that catch their loop with one leg only ("1 leg"), where
a model does not knit the stage's verdict ("why": thin k/n when k of the n
stitches that miss their loop lie on a part thinner than the knit, narrow
k/n on a part too narrow round for the stitch, else distorted), and
seconds for the relaxation, the generation and the separation pass, and
how many crossings the pass turned over (of them, how many had their two
parts touching in the layout, so that their side was not decided), and how many
pairs whose side was decided the pass's own watch saw passing through each other
within a step ("passed"). Writes the rows as JSON to benchmarks/results/.

The yarn diameter is the default printer profile's ratio to the stitch
size: 2.0 / 9.6 of the mean stitch edge.

Usage::

    python benchmarks/yarn.py [--models DIR] [--only NAME[,NAME]] [--faces 1000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS, STITCHES_PER_FACE, select_models  # noqa: E402
from table import format_table as _format_table, save_results  # noqa: E402

COLUMNS = [  # header, width, key, format
    ("model", 20, "model", "s"), ("stitches", 8, "stitches", "d"), ("curves", 6, "curves", "d"),
    ("closed", 6, "closed", "d"), ("open", 5, "open", "d"), ("points", 8, "control_points", "d"),
    ("cv<", 6, "cv_before", ".3f"), ("cv>", 6, "cv_after", ".3f"), ("fold<", 5, "folded_before", "d"),
    ("fold>", 5, "folded_after", "d"), ("min/d", 6, "min_over_d", ".3f"),
    ("<0.9d%", 7, "percent_below", ".2f"), ("caught", 7, "caught", "d"), ("loops", 6, "loops", "d"),
    ("1 leg", 5, "one_leg", "d"), ("topo", 5, "topology_ok", "b"), ("why", 14, "why", "s"),
    ("sep", 4, "separated", "b"),
    ("x flip", 6, "crossings_changed", "d"),
    ("x touch", 7, "crossings_changed_touching", "d"), ("passed", 6, "passed_through", "d"),
    ("t rlx", 6, "t_relax", ".2f"),
    ("t gen", 6, "t_generate", ".2f"), ("t sep", 6, "t_separate", ".2f"),
]
#: yarn diameter / stitch width of the default profile (fdm-pla: 2.0 mm, stitch 4 x (2.0 + 0.4))
DIAMETER_PER_STITCH = 2.0 / 9.6


def run_one(model: dict, target_faces: int, out: Path) -> dict:
    from knitfab.stitchmesh import stitchmesh_from_json
    from knitfab.yarn.relax import edge_length_stats
    from knitfab.yarn.stage import YarnOptions, yarn_curves
    from pipeline.config import RunConfig
    from pipeline.loading import load_mesh
    from pipeline.runner import run

    row = {"model": model["name"], "target_faces": target_faces}
    config = RunConfig(input_path=model["path"], output_dir=out, until="stitchmesh",
                       stitches=STITCHES_PER_FACE * target_faces)
    try:
        run(config)
        sm = stitchmesh_from_json(out / "stitchmesh.json")
        surface = load_mesh(model["path"]).mesh
        d = DIAMETER_PER_STITCH * edge_length_stats(sm)["mean"]
        result = yarn_curves(sm, surface, YarnOptions(diameter=d), strict=False, crossings=True)
    except Exception as exc:  # a failed model is a row, not the end of the benchmark
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    yarn, st = result.model, result.stats
    sep, top = st["separation"], st["topology"]
    row.update({
        "stitches": sm.n_faces, "curves": yarn.n_curves, "closed": yarn.stats["closed"],
        "open": yarn.stats["open"], "control_points": yarn.n_points, "diameter": d,
        "cv_before": st["relaxation"]["before"]["cv"], "cv_after": st["relaxation"]["after"]["cv"],
        "folded_before": st["relaxation"]["folded"]["before"],
        "folded_after": st["relaxation"]["folded"]["after"],
        "histogram_before": st["relaxation"]["before"]["histogram"]["counts"],
        "histogram_after": st["relaxation"]["after"]["histogram"]["counts"],
        "min_over_d": 9.999 if sep["min_over_diameter"] is None else sep["min_over_diameter"],
        "percent_below": 100 * sep["fraction_under_0.9_diameter"],
        "loops": top["loops"], "caught": top["caught"], "one_leg": top["one_leg"], "topology_ok": top["ok"],
        "layout": top["layout"], "why": _why(top["failure"]),
        "t_relax": st["seconds"]["relaxation"], "t_generate": yarn.stats["seconds"],
        "separated": bool(st["separation_pass"] and st["separation_pass"]["used"]),
        "crossings": (st["separation_pass"] or {}).get("crossings", {}).get("crossings"),
        "crossings_changed": (st["separation_pass"] or {}).get("crossings", {}).get("changed"),
        "crossings_changed_touching": (st["separation_pass"] or {}).get("crossings", {}).get("changed_touching"),
        "passed_through": (st["separation_pass"] or {}).get("passed_through"),
        "t_separate": st["seconds"]["separation_pass"],
    })
    return row


def _why(failure: dict | None) -> str:
    """What the yarn stage would tell a user whose layout does not knit: the model is thinner than the knit
    at k of the n stitches that miss their loop, too narrow round for the stitch, or the stitch mesh is
    distorted there."""
    if failure is None:
        return ""
    found = failure.get(failure["cause"])
    if failure["cause"] == "thin":
        return f"thin {found['thin_places']}/{found['places']}"
    if failure["cause"] == "narrow":
        return f"narrow {found['narrow_places']}/{found['places']}"
    return "distorted"


def format_table(rows: list[dict]) -> str:
    return _format_table(rows, COLUMNS)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--only", help="comma-separated model names")
    parser.add_argument("--faces", type=int, default=1000, help="target remesh faces (default: %(default)s)")
    args = parser.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for model in select_models(args.models, only):
            row = run_one(model, args.faces, Path(tmp) / model["name"])
            rows.append(row)
            print(format_table([row]).splitlines()[-1], flush=True)
    print()
    print(format_table(rows))
    ok = [r for r in rows if "error" not in r]
    summary = {"runs": len(rows), "failed": len(rows) - len(ok),
               "topology_ok": sum(1 for r in ok if r["topology_ok"]),
               "min_over_d": min((r["min_over_d"] for r in ok), default=None),
               "clearance_ok": sum(1 for r in ok if r["min_over_d"] >= 0.9),
               "relaxation_lowers_cv": sum(1 for r in ok if r["cv_after"] < r["cv_before"])}
    print(f"\n{summary['runs']} models, {summary['failed']} failed, topology passes on {summary['topology_ok']}, "
          f"clearance >= 0.9 d on {summary['clearance_ok']}, relaxation lowers the CV on "
          f"{summary['relaxation_lowers_cv']}")
    save_results("yarn", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
