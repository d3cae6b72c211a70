"""Benchmark of the yarn-level relaxation (issue 5): clearance, topology, crossings, shape, time.

For each model of the yarn benchmark (about 1,000 remesh faces, 4,000 stitches; ``--faces 4000 --only
bunny`` for the 16K-stitch bunny): the stitch mesh (``knit --until stitchmesh``, kept in ``--work`` and
reused when it is there), the yarn stage's work (``knitfab.yarn.stage.yarn_curves``), then the relax
stage's (``knitfab.yarn.simulate.relax_model``: the relaxation with the topology guard, the final
projection and the checks). Prints per model: control points, iterations and why the relaxation stopped,
the final projection's steps, seconds, the closest non-neighbouring pair / contact distance before and
after, the segment pairs closer than 99% of it after, points held by the guard, the largest distance of
the relaxed yarn to the stitch mesh it was laid on and to the model's surface (in stitches: the yarn is
laid out over the model's surface, so the second is the shape the relaxation keeps), the yarn length change (%), whether
the topology check still passes, tight crossings checked, turned over (one part now on the other side)
and rolled (turned through parallel, each part on its side: no yarn moved through another), and the
closest the control polygons ever came (contact distances) against how far the curves stray from them:
within a step a pair keeps 0.4 of its distance, so while 0.4 x the first is more than twice the second,
no two curves can have passed through each other. Writes the rows as JSON to benchmarks/results/.

The yarn diameter is the default printer profile's ratio to the stitch size (fdm-pla: 2.0 mm yarn,
0.4 mm gap, stitch 9.6 mm), so the contact distance is 1.2 diameters.

Usage::

    python benchmarks/relax.py [--models DIR] [--only NAME[,NAME]] [--faces 1000] [--work DIR]
"""

from __future__ import annotations

import argparse
import shutil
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
    ("model", 20, "model", "s"), ("stitches", 8, "stitches", "d"), ("points", 8, "control_points", "d"),
    ("iters", 5, "iterations", "d"), ("stopped", 14, "stopped", "s"), ("proj", 5, "projection_steps", "d"),
    ("t rlx", 6, "t_relax", ".1f"),
    ("t all", 6, "t_stage", ".1f"), ("min<", 6, "min_before", ".3f"), ("min>", 6, "min_after", ".3f"),
    ("viol", 5, "violating_pairs", "d"), ("held", 5, "held_points", "d"), ("surf<", 6, "surface_stitches_before", ".3f"), ("surf>", 6, "surface_stitches", ".3f"),
    ("model<", 6, "model_stitches_before", ".3f"), ("model>", 6, "model_stitches", ".3f"),
    ("len%", 6, "length_change_percent", ".2f"), ("topo", 5, "topology_ok", "b"), ("x tight", 7, "crossings", "d"),
    ("x flip", 6, "crossings_changed", "d"), ("x roll", 6, "crossings_rolled", "d"), ("poly>", 6, "closest_polygon_ever", ".3f"),
    ("off", 6, "curve_off_polygon", ".3f"),
]
#: yarn diameter and gap / stitch width of the default profile (fdm-pla: 2.0 mm, 0.4 mm, stitch 9.6 mm)
DIAMETER_PER_STITCH = 2.0 / 9.6
GAP_PER_STITCH = 0.4 / 9.6


def stitch_mesh(model: dict, target_faces: int, work: Path):
    """The model's stitch mesh at the benchmark's density, from ``work`` when it was made before."""
    from knitfab.stitchmesh import stitchmesh_from_json
    from pipeline.config import RunConfig
    from pipeline.runner import run

    kept = work / f"{model['name']}-{target_faces}" / "stitchmesh.json"
    if not kept.exists():
        with tempfile.TemporaryDirectory() as tmp:
            run(RunConfig(input_path=model["path"], output_dir=Path(tmp), until="stitchmesh",
                          stitches=STITCHES_PER_FACE * target_faces))
            kept.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(Path(tmp) / "stitchmesh.json", kept)
    return stitchmesh_from_json(kept)


def run_one(model: dict, target_faces: int, work: Path) -> dict:
    import numpy as np

    from knitfab.kernels.yarn import surface_distances
    from knitfab.yarn.relax import edge_length_stats
    from knitfab.yarn.simulate import RelaxYarnOptions, relax_model
    from knitfab.yarn.stage import YarnOptions, yarn_curves
    from pipeline.loading import load_mesh

    row = {"model": model["name"], "target_faces": target_faces}
    try:
        sm = stitch_mesh(model, target_faces, work)
        surface = load_mesh(model["path"]).mesh
        stitch = edge_length_stats(sm)["mean"]
        d, gap = DIAMETER_PER_STITCH * stitch, GAP_PER_STITCH * stitch
        yarn = yarn_curves(sm, surface, YarnOptions(diameter=d, gap=gap), strict=False)
        t0 = time.perf_counter()
        relaxed, st = relax_model(yarn.model, RelaxYarnOptions(diameter=d, gap=gap))
        t_stage = time.perf_counter() - t0
    except Exception as exc:  # a failed model is a row, not the end of the benchmark
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    solver, sep, cross = st["solver"], st["separation"], st["crossings"]
    mesh = yarn.relaxed.mesh().triangulate()
    far = surface_distances(np.concatenate(relaxed.curves), mesh.vertices, mesh.faces, reach=5 * stitch)
    far0 = surface_distances(np.concatenate(yarn.model.curves), mesh.vertices, mesh.faces, reach=5 * stitch)
    # the yarn is laid out over the model's surface (its layout lifts it off the stitch mesh's flat faces
    # onto the surface), so its distance to the model is the shape kept; to the stitch mesh, for comparison
    off_model = surface_distances(np.concatenate(relaxed.curves), surface.vertices, surface.faces, reach=5 * stitch)
    off_model0 = surface_distances(np.concatenate(yarn.model.curves), surface.vertices, surface.faces, reach=5 * stitch)
    row.update({
        "stitches": sm.n_faces, "control_points": relaxed.n_points, "diameter": d, "gap": gap,
        "yarn_topology_ok": yarn.stats["topology"]["ok"],
        "iterations": solver["iterations"], "stopped": solver["stopped"], "converged": solver["converged"],
        "projection_steps": solver["projection_steps"],
        "t_relax": st["seconds"]["relaxation"], "t_stage": t_stage,
        "min_before": solver["closest_before"], "min_after": 9.999 if sep["min_over_contact"] is None
        else sep["min_over_contact"], "violating_pairs": sep["violating_pairs"],
        "clearance_ok": sep["ok"], "held_points": solver["held_points"],
        "surface_stitches": float(far.max()) / stitch, "surface_stitches_before": float(far0.max()) / stitch,
        "model_stitches": float(off_model.max()) / stitch,
        "model_stitches_before": float(off_model0.max()) / stitch,
        "length_change_percent": solver["length_change_percent"],
        "topology_ok": st["topology"]["ok"], "crossings": cross["crossings"],
        "crossings_changed": cross["changed"], "crossings_rolled": cross["rolled"], "crossings_parted": cross["parted"],
        "closest_polygon_ever": solver["closest_polygon_ever"], "curve_off_polygon": solver["curve_off_polygon"],
        "solver": solver,
    })
    return row


def no_pass_through(row: dict) -> bool:
    """The bound of the conservative steps: within a step a polygon pair keeps 0.4 of its distance, and
    a curve lies within ``curve_off_polygon`` of its polygon, so no curves can have touched while
    0.4 x the closest the polygons came exceeds twice that."""
    return 0.4 * (row["closest_polygon_ever"] or 0.0) > 2 * row["curve_off_polygon"]


def format_table(rows: list[dict]) -> str:
    return _format_table(rows, COLUMNS)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--only", help="comma-separated model names")
    parser.add_argument("--faces", type=int, default=1000, help="target remesh faces (default: %(default)s)")
    parser.add_argument("--work", type=Path, help="folder that keeps the stitch meshes between runs "
                                                   "(default: a temporary one)")
    args = parser.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for model in select_models(args.models, only):
            row = run_one(model, args.faces, work)
            rows.append(row)
            print(format_table([row]).splitlines()[-1], flush=True)
    print()
    print(format_table(rows))
    ok = [r for r in rows if "error" not in r]
    summary = {
        "runs": len(rows), "failed": len(rows) - len(ok),
        "clearance_ok": sum(1 for r in ok if r["clearance_ok"]),
        "topology_ok": sum(1 for r in ok if r["topology_ok"]),
        "topology_ok_before": sum(1 for r in ok if r["yarn_topology_ok"]),
        "no_crossing_flips": sum(1 for r in ok if r["crossings_changed"] == 0),
        "no_pass_through": sum(1 for r in ok if no_pass_through(r)),
        "within_half_stitch": sum(1 for r in ok if r["surface_stitches"] <= 0.5),
        "within_half_stitch_of_model": sum(1 for r in ok if r["model_stitches"] <= 0.5),
        "under_2_minutes": sum(1 for r in ok if r["t_stage"] <= 120),
        "seconds_max": max((r["t_stage"] for r in ok), default=None),
    }
    print(f"\n{summary['runs']} models, {summary['failed']} failed; clearance (>= 99% of the contact distance) on "
          f"{summary['clearance_ok']}, topology on {summary['topology_ok']} (on {summary['topology_ok_before']} "
          f"before), no crossing turned over on {summary['no_crossing_flips']}, no pass-through possible on "
          f"{summary['no_pass_through']}, within half a stitch of the model's surface on "
          f"{summary['within_half_stitch_of_model']} (of the stitch mesh on {summary['within_half_stitch']}), "
          f"relax stage under 2 minutes on {summary['under_2_minutes']}"
          + (f" (longest {summary['seconds_max']:.0f} s)" if summary["seconds_max"] is not None else ""))
    save_results("relax", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
