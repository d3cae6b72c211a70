"""The remesh's local defects over the shared models: short edges, folded faces, doublets.

The defects that crush the stitches laid over them (docs/remesh.md, step 6 and 7): edges far
shorter than the target, faces folded over their neighbours, and interior vertices of valence 2.
For every orientable manifold model this runs ``knitfab knit MODEL --until remesh`` with the knit
options given (default ``--stitches 4000 --scale-to 400 --seed 0``) in this process and prints per
model: faces, the shortest edge and the edges under 0.15 and 0.25 target edges, the interior
valence-2 vertices, and the folded faces the remesh found and left (``stats.remesh``); then the
totals. Writes the rows as JSON to benchmarks/results/.

Usage::

    python benchmarks/remesh_defects.py [--models DIR] [--only NAME[,NAME]] [-- knit options]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS  # noqa: E402
from table import format_table, save_results, select_models, split_passthrough  # noqa: E402

#: refused by the loader (not orientable; non-manifold edges)
REFUSED = {"moebius", "triple_vierbein"}


def defects(mesh, target_edge: float) -> dict:
    """Short edges (in target edges) and interior valence-2 vertices of a polygon mesh."""
    he = mesh.halfedges().astype(np.int64)
    key = np.sort(he, axis=1)
    edges, count = np.unique(key, axis=0, return_counts=True)
    length = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1) / target_edge
    valence = np.bincount(edges.ravel(), minlength=mesh.n_vertices)
    boundary = np.zeros(mesh.n_vertices, dtype=bool)
    boundary[edges[count == 1].ravel()] = True
    return {"faces": mesh.n_faces, "shortest": float(length.min()), "under_015": int((length < 0.15).sum()),
            "under_025": int((length < 0.25).sum()), "doublets": int(((valence == 2) & ~boundary).sum())}


def main(argv=None) -> int:
    argv, knit_args = split_passthrough(sys.argv[1:] if argv is None else argv,
                                        ["--stitches", "4000", "--scale-to", "400", "--seed", "0"])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="folder of mesh files")
    parser.add_argument("--only", help="comma-separated model names (file stems)")
    args = parser.parse_args(argv)
    models = select_models(args.models, args.only, skip=REFUSED)
    if not models:
        print(f"no models in {args.models}" + (f" named {args.only}" if args.only else ""), file=sys.stderr)
        return 1

    from knitfab.errors import KnitfabError
    from pipeline.cli import build_parser, config_from_args
    from pipeline.loading import load_mesh
    from pipeline.runner import run

    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for model in models:
            out = Path(scratch) / model.stem
            t = time.perf_counter()
            try:
                config = config_from_args(build_parser().parse_args(
                    ["knit", str(model), "-o", str(out), "-q", "--until", "remesh", *knit_args]))
                summary = run(config)
            except KnitfabError as exc:
                rows.append({"model": model.stem, "error": str(exc)})
                continue
            stats = summary.info["stats"]["remesh"]
            mesh = load_mesh(out / "remesh.obj").polygons
            row = {"model": model.stem, **defects(mesh, stats[0]["target_edge"]),
                   "folded": sum(s.get("folded_faces", 0) for s in stats),
                   "folded_left": sum(s.get("folded_faces_left", 0) for s in stats),
                   "seconds": round(time.perf_counter() - t, 2)}
            rows.append(row)
            print(f"{model.stem}: done", file=sys.stderr, flush=True)
    columns = [("model", 20, "model", "s"), ("faces", 6, "faces", "d"), ("shortest", 8, "shortest", ".3f"),
               ("<0.15h", 6, "under_015", "d"), ("<0.25h", 6, "under_025", "d"), ("val2", 5, "doublets", "d"),
               ("folded", 6, "folded", "d"), ("left", 5, "folded_left", "d"), ("s", 6, "seconds", ".1f")]
    print(format_table(rows, columns))
    done = [r for r in rows if "error" not in r]
    summary = {"knit": knit_args, "models": len(rows),
               **{k: sum(r[k] for r in done) for k in ("under_015", "under_025", "doublets", "folded", "folded_left")}}
    print("totals: " + ", ".join(f"{k} {v}" for k, v in summary.items() if k not in ("knit",)))
    save_results("remesh_defects", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
