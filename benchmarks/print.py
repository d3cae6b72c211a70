"""Benchmark of the print stage (issue 6): solids, gap checks both ways, files, seconds.

For each model of the relax benchmark (about 1,000 remesh faces, 4,000 stitches) and each printer
(``sls-pa12``, ``fdm-pla``): the stitch mesh (kept in ``--work``), scaled so that a stitch is the
printer's default stitch size in mm, the yarn and relax stages at the printer's yarn diameter and gap
(the relaxed yarns kept in ``--work`` too; as a run does, when the relaxation falls short of the contact
distance with the yarn laid out over the model's surface, it is laid out again on the stitch mesh's flat
faces along the model's normals and the closer of the two kept), then the print stage
(``printprep.stage.print_yarns``). Prints per model and printer: yarns, triangles, STL and 3MF sizes,
whether every yarn is watertight, whether the union of all yarns has one body per yarn, the smallest
gap measured on the centrelines, on the mesh triangles and with manifold3d between yarns, the
violations of each measure, whether the two measures agree within the chord error, and the seconds of
sweep, solids, union (fusion check), checks and export. Writes the rows as JSON to benchmarks/results/.

Usage::

    python benchmarks/print.py [--models DIR] [--only NAME[,NAME]] [--printers sls-pa12,fdm-pla]
                               [--faces 1000] [--work DIR [--cached-only]]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from relax import stitch_mesh  # noqa: E402
from remesh import DEFAULT_MODELS, select_models  # noqa: E402
from table import format_table as _format_table, save_results  # noqa: E402

COLUMNS = [  # header, width, key, format
    ("model", 20, "model", "s"), ("printer", 8, "printer", "s"), ("stitch", 6, "stitches", "d"),
    ("yarns", 5, "yarns", "d"), ("tris", 8, "triangles", "d"), ("STL MB", 6, "stl_mb", ".1f"),
    ("3MF MB", 6, "threemf_mb", ".1f"), ("tight", 5, "watertight", "b"), ("clean", 5, "yarns_clean", "b"),
    ("bodies", 6, "bodies_ok", "b"),
    ("gap c", 6, "gap_centreline", ".3f"), ("gap m", 6, "gap_mesh", ".3f"), ("gap mf", 6, "gap_manifold", ".3f"),
    ("v c", 4, "violations_centreline", "d"), ("v m", 4, "violations_mesh", "d"), ("agree", 5, "agree", "b"),
    ("sweep", 5, "t_sweep", ".1f"), ("solid", 5, "t_solids", ".1f"), ("union", 5, "t_union", ".1f"),
    ("check", 5, "t_checks", ".1f"), ("expo", 5, "t_export", ".1f"), ("total", 6, "t_print", ".1f"),
    ("pass", 4, "pass", "b"),
]


def relaxed_yarns(model: dict, printer: str, target_faces: int, work: Path, cached_only: bool = False):
    """(curves, closed, stitches) relaxed for ``printer``, from ``work`` when made before (None with
    ``cached_only`` when not)."""
    from knitfab.mesh import TriMesh
    from knitfab.yarn import read_bcc, write_bcc
    from knitfab.yarn.relax import edge_length_stats
    from knitfab.yarn.simulate import RelaxYarnOptions, relax_model
    from knitfab.yarn.stage import YarnOptions, yarn_curves
    from pipeline.loading import load_mesh
    from printprep.printers import get_printer

    kept = work / f"{model['name']}-{target_faces}" / printer / "yarn.bcc"
    if cached_only and not kept.exists():
        return None
    sm = stitch_mesh(model, target_faces, work)
    if kept.exists():
        curves, closed, _ = read_bcc(kept.read_bytes())
        return curves, closed, sm.n_faces
    profile = get_printer(printer)
    scale = profile.default_stitch_size / edge_length_stats(sm)["mean"]   # model units -> mm
    sm = dataclasses.replace(sm, vertices=sm.vertices * scale)
    surface = load_mesh(model["path"]).mesh
    surface = TriMesh(surface.vertices * scale, surface.faces)
    d, gap = profile.yarn_diameter, profile.gap
    options = YarnOptions(diameter=d, gap=gap, stitch_size=profile.default_stitch_size)
    relaxed, st = relax_model(yarn_curves(sm, surface, options, strict=False).model,
                              RelaxYarnOptions(diameter=d, gap=gap))
    if not st["separation"]["ok"]:
        # as a run does (pipeline.runner._attempts): laid out again on the stitch mesh's flat faces along
        # the model's normals, keeping the relaxation that comes closer to the contact distance
        flat = yarn_curves(sm, surface, dataclasses.replace(options, follow_surface=False), strict=False)
        again, st2 = relax_model(flat.model, RelaxYarnOptions(diameter=d, gap=gap))
        if (st2["separation"]["min_over_contact"] or 9.999) > (st["separation"]["min_over_contact"] or 9.999):
            relaxed = again
    kept.parent.mkdir(parents=True, exist_ok=True)
    kept.write_bytes(write_bcc(relaxed.curves, relaxed.closed))
    return relaxed.curves, relaxed.closed, sm.n_faces


def run_one(model: dict, printer: str, target_faces: int, work: Path, cached_only: bool = False) -> dict | None:
    from printprep.printers import get_printer
    from printprep.stage import PrintOptions, print_yarns

    row = {"model": model["name"], "printer": printer, "target_faces": target_faces}
    try:
        relaxed = relaxed_yarns(model, printer, target_faces, work, cached_only)
        if relaxed is None:
            return None
        curves, closed, stitches = relaxed
        profile = get_printer(printer)
        t0 = time.perf_counter()
        result = print_yarns(curves, closed, PrintOptions(printer=printer, diameter=profile.yarn_diameter,
                                                          gap=profile.gap), source=model["name"])
        t_print = time.perf_counter() - t0
    except Exception as exc:  # a failed model is a row, not the end of the benchmark
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    r = result.report
    m = r["measured_min_gap_mm"]
    s = r["seconds"]
    differ = r["measures_differ_mm"]
    row.update({
        "stitches": stitches, "yarns": r["yarns"], "triangles": r["triangles"],
        "stl_mb": len(result.stl) / 1e6, "threemf_mb": len(result.threemf) / 1e6,
        "watertight": r["watertight"], "yarns_clean": r["yarns_clean"], "bodies": r["fusion"]["bodies"],
        "bodies_ok": r["fusion"]["ok"], "gap_centreline": m["centreline"], "gap_mesh": m["mesh"],
        "gap_manifold": m["manifold_between_yarns"],
        "violations_centreline": r["violations"]["centreline"]["count"],
        "violations_mesh": r["violations"]["mesh"]["count"],
        "differ": differ, "agree": None if differ is None else differ <= r["measures_agree_within_mm"],
        "t_sweep": s["sweep"], "t_solids": s["solids"], "t_union": s["union"], "t_checks": s["checks"],
        "t_export": s["export"], "t_print": t_print, "pass": r["pass"], "failures": r["failures"],
        "sweep": r["sweep"],
    })
    return row


def format_table(rows: list[dict]) -> str:
    return _format_table(rows, COLUMNS, error_prefix=lambda row: f"{row['model']:<20} {row['printer']:<8}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--only", help="comma-separated model names")
    parser.add_argument("--printers", default="sls-pa12,fdm-pla", help="comma-separated printer profiles")
    parser.add_argument("--faces", type=int, default=1000, help="target remesh faces (default: %(default)s)")
    parser.add_argument("--work", type=Path, help="folder that keeps stitch meshes and relaxed yarns between "
                                                   "runs (default: a temporary one)")
    parser.add_argument("--cached-only", action="store_true",
                        help="only the models and printers whose relaxed yarns --work already holds")
    args = parser.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    printers = args.printers.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for model in select_models(args.models, only):
            for printer in printers:
                row = run_one(model, printer, args.faces, work, args.cached_only)
                if row is None:
                    continue
                rows.append(row)
                print(format_table([row]).splitlines()[-1], flush=True)
    print()
    print(format_table(rows))
    ok = [r for r in rows if "error" not in r]
    summary = {
        "runs": len(rows), "failed": len(rows) - len(ok),
        "watertight": sum(1 for r in ok if r["watertight"]),
        "yarns_clean": sum(1 for r in ok if r["yarns_clean"]),
        "bodies_ok": sum(1 for r in ok if r["bodies_ok"]),
        "gap_pass": sum(1 for r in ok if r["violations_centreline"] == 0 and r["violations_mesh"] == 0),
        "agree": sum(1 for r in ok if r["agree"]),
        "pass": sum(1 for r in ok if r["pass"]),
        "under_60_s": sum(1 for r in ok if r["t_print"] <= 60),
        "seconds_max": max((r["t_print"] for r in ok), default=None),
    }
    print(f"\n{summary['runs']} runs, {summary['failed']} failed; every yarn watertight on {summary['watertight']} "
          f"(and none touching itself on {summary['yarns_clean']}), "
          f"one body per yarn after the union on {summary['bodies_ok']}, every gap held (both measures) on "
          f"{summary['gap_pass']}, measures agree within the chord error on {summary['agree']}, report passes on "
          f"{summary['pass']}, print stage under 60 s on {summary['under_60_s']} (longest "
          f"{summary['seconds_max'] or 0:.0f} s)")
    save_results("print", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
