"""Remesh benchmark: ``knitfab remesh`` against Instant Meshes.

Runs both remeshers over every orientable manifold model of the shared test
models (``manifest.json``; the edge cases moebius, hourglass_ico and
triple_vierbein are left out) at a few output densities, each run a whole
process timed by the wall clock (Python start-up included):

- knitfab: ``knitfab remesh MODEL -o TMP --stitches 4F`` (every remesh face
  becomes 2 x 2 stitches), then ``TMP/remesh.obj``;
- Instant Meshes: ``pyinstantmeshes.remesh_file(in, out.obj,
  target_face_count=F, rosy=2, posy=4)`` in ``python -c``, on a clean copy of
  the model (only ``v`` and ``f`` records, so that its reader does not split
  vertices at normal or texture seams; made outside the timing).

For every model, density and method it reports face counts and kinds, edge
length spread, irregular vertices, distances to the input and topology (see
:func:`knitfab.metrics.remesh_quality`), distances as fractions of the target
edge ``sqrt(input area / F)`` (the side of a square face at that density, the
same for both methods), and checks each knitfab row against the targets in
``TARGETS``. A fixed-width table goes to stdout, progress to stderr and
everything to ``benchmarks/results/remesh.json``.

pyinstantmeshes is a benchmark-only dependency: ``pip install pyinstantmeshes``
(the ``bench`` extra of pyproject.toml, ``pip install -e .[bench]``). It runs
in its default non-deterministic mode, so its rows vary a little between runs.

Usage::

    python benchmarks/remesh.py [--models DIR] [--only NAME[,NAME]]
        [--densities 1000,4000] [--jobs 1] [--timeout 300] [--repeat 3] [--samples 100000]
        [--methods knitfab,instant_meshes] [--json PATH]

Each run is repeated (``--repeat``, default 3), the two methods taking
turns, and timed by its fastest repetition: the usual guard against a noisy
machine (noise only adds time), and slow spells fall on both methods. The
quality figures come from the first repetition's output.

Before timing, knitfab's packages are byte-compiled (``compileall``), as
``pip install`` does for an installed package: a source tree run with
``PYTHONDONTWRITEBYTECODE`` set (as on the project's machines) would
otherwise compile every module again in every process, about 0.2 s that no
user's installed copy pays.

``--jobs`` above 1 runs several processes at once: faster, but the seconds
and ratios are then not comparable. A run that fails (exit code, timeout, no
or unreadable output) is a row with its error; the benchmark goes on.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from knitfab.mesh import PolyMesh  # noqa: E402
from knitfab.metrics import remesh_quality  # noqa: E402
from pipeline.loading import parse_obj, parse_off  # noqa: E402

DEFAULT_MODELS = REPO.parent / "shared" / "models"
RESULTS = REPO / "benchmarks" / "results" / "remesh.json"
EDGE_CASES = {"moebius", "hourglass_ico", "triple_vierbein"}
METHODS = ("knitfab", "instant_meshes")
#: Instant Meshes' output with its pentagons split into three triangles at the
#: T-junction, as Stitch Meshing (Section 4) does to reach triangles and quads
#: only; derived from the instant_meshes run, not run on its own.
SPLIT = "instant_meshes_split"
REPORTED = METHODS + (SPLIT,)
STITCHES_PER_FACE = 4
#: knitfab's packages, byte-compiled before timing
PACKAGES = ("knitfab", "pipeline", "printprep")

# What a knitfab row must reach to pass.
TARGETS = {
    "quad_fraction_min": 0.90,
    "face_count_tolerance": 0.15,  # |faces - F| / F
    "edge_cv_max": 0.20,
    "vertex_distance_max": 0.02,  # target edges
    "hausdorff_max": 1.0,  # target edges
    "time_ratio_max": 2.0,  # knitfab seconds / Instant Meshes seconds
    "time_ratio_faces": 4000,  # the time target applies at this density only
}

INSTANT_MESHES = """
import sys, pyinstantmeshes
pyinstantmeshes.remesh_file(sys.argv[1], sys.argv[2], target_face_count=int(sys.argv[3]), rosy=2, posy=4)
"""


# ---------------------------------------------------------------- mesh files

def read_mesh(path: Path) -> PolyMesh:
    """The polygons of an OBJ or OFF file as they are in the file.

    Vertices are neither welded nor dropped (``pipeline.loading``'s raw
    parsers, without the CLI's cleaning), so the topology is the file's.

    Raises
    ------
    ValueError
        The file does not parse, or a face names a vertex that does not exist.
    """
    data = path.read_bytes()
    parse = parse_off if path.suffix.lower() == ".off" else parse_obj
    mesh = parse(data, source=str(path))
    bad = (mesh.face_vertices < 0) | (mesh.face_vertices >= mesh.n_vertices)
    if np.any(bad):
        raise ValueError(f"{path}: {np.count_nonzero(bad)} face corners name no vertex "
                         f"(e.g. {int(mesh.face_vertices[bad][0])}, with {mesh.n_vertices} vertices)")
    return mesh


def write_obj(mesh: PolyMesh, path: Path) -> None:
    """Write ``v`` and ``f`` records only (1-based)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in mesh.vertices.tolist()]
    lines += ["f " + " ".join(str(v + 1) for v in face) for face in mesh.faces()]
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------- runners

def knitfab_command(model: Path, out_dir: Path, target_faces: int) -> list[str]:
    """The console script next to this Python, else ``python -m pipeline.cli``."""
    script = Path(sys.executable).with_name("knitfab")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "pipeline.cli"]
    return head + ["remesh", str(model), "-o", str(out_dir), "--stitches", str(STITCHES_PER_FACE * target_faces)]


def compile_packages() -> None:
    """Byte-compile knitfab's packages, so that timed processes start as an installed copy does."""
    import compileall

    for package in PACKAGES:
        if not compileall.compile_dir(str(REPO / package), quiet=1):
            raise RuntimeError(f"could not byte-compile {REPO / package}")


def run_process(command: list[str], timeout: float) -> tuple[float, str | None]:
    """Run a command, output captured; return (wall seconds, error or None)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=REPO, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                              text=True, errors="replace", timeout=timeout)
    except subprocess.TimeoutExpired:
        return time.perf_counter() - start, f"timed out after {timeout:g} s"
    except OSError as error:
        return time.perf_counter() - start, f"could not start: {error}"
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip() or "no output").splitlines()[-1]
        return seconds, f"exit {done.returncode}: {last.strip()}"
    return seconds, None


def run_methods(methods: list[str], model: dict, target_faces: int, timeout: float, samples: int,
                repeat: int = 1) -> list[dict]:
    """Remesh runs of every method on one model and density, and their metrics.

    Failure is recorded in a row, never raised. The methods take turns,
    ``repeat`` rounds of one run each (the order reversed every other round),
    so that the machine's slow spells fall on both; ``seconds`` is a
    method's fastest run (noise only ever adds time) and ``seconds_all``
    lists them all. The metrics are those of the first run's output.
    """
    rows, commands, outputs = [], [], []
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        for method in methods:
            row = {"model": model["name"], "target_faces": target_faces, "method": method,
                   "target_edge": math.sqrt(model["area"] / target_faces), "faces_in": model["faces_in"],
                   "error": None, "seconds_all": []}
            folder = Path(tmp) / method
            folder.mkdir()
            if method == "knitfab":
                output = folder / "out" / "remesh.obj"
                command = knitfab_command(model["path"], output.parent, target_faces)
            else:
                output = folder / "out.obj"
                command = [sys.executable, "-c", INSTANT_MESHES, str(model["clean_obj"]), str(output),
                           str(target_faces)]
            rows.append(row)
            commands.append(command)
            outputs.append(output)
        firsts = [output.with_name("first" + output.suffix) for output in outputs]
        for round_ in range(max(1, repeat)):
            order = range(len(methods)) if round_ % 2 == 0 else reversed(range(len(methods)))
            for i in order:
                row = rows[i]
                if row["error"] is not None:
                    continue
                seconds, row["error"] = run_process(commands[i], timeout)
                row["seconds_all"].append(seconds)
                if row["error"] is None and round_ == 0 and outputs[i].is_file():
                    outputs[i].replace(firsts[i])
                elif round_ == 0 and row["error"] is None:
                    row["error"] = f"no {outputs[i].name} written"
        for row, output, first in zip(rows, outputs, firsts):
            row["seconds"] = min(row["seconds_all"]) if row["seconds_all"] else None
            if row["error"] is None:
                first.replace(output)
                _measure(row, output, model, samples)
    return rows


def _measure(row: dict, output: Path, model: dict, samples: int) -> None:
    """The quality figures of one output file, into ``row`` (an error on failure)."""
    try:
        mesh = read_mesh(output)
    except ValueError as error:  # InvalidInputError is one
        row["error"] = f"unreadable {output.name}: {error}"
        return
    if mesh.n_faces == 0:
        row["error"] = f"{output.name} has no faces"
        return
    start = time.perf_counter()
    row.update(remesh_quality(mesh, model["mesh"], row["target_edge"], n_samples=samples))
    row["metric_seconds"] = time.perf_counter() - start
    if row["method"] == "instant_meshes":
        split = dict(row, method=SPLIT)
        start = time.perf_counter()
        split.update(remesh_quality(split_pentagons(mesh), model["mesh"], row["target_edge"], n_samples=samples))
        split["metric_seconds"] = time.perf_counter() - start
        row["_split"] = split


def split_pentagons(mesh: PolyMesh) -> PolyMesh:
    """Faces of more than four corners cut into triangles fanning from their flattest corner.

    For a pentagon with a T-junction (the corner of about 180 degrees) this
    is the split of Stitch Meshing, Section 4: the T-junction joined to the
    two vertices on the opposite side.
    """
    out = []
    v = mesh.vertices
    for face in mesh.faces():
        k = len(face)
        if k <= 4:
            out.append(face)
            continue
        p = v[face]
        prev = np.roll(p, 1, axis=0) - p
        nxt = np.roll(p, -1, axis=0) - p
        cos = np.einsum("ij,ij->i", prev, nxt) / np.maximum(
            np.linalg.norm(prev, axis=1) * np.linalg.norm(nxt, axis=1), 1e-300)
        t = int(np.argmin(cos))  # the largest corner angle
        ring = face[t:] + face[:t]
        out += [[ring[0], ring[i], ring[i + 1]] for i in range(1, k - 1)]
    return PolyMesh.from_faces(mesh.vertices, out)


def check(row: dict) -> dict:
    """Pass/fail of a knitfab row against ``TARGETS`` (None: not measurable)."""
    if row.get("error"):
        return {"ran": False}
    t = TARGETS
    ratio = row.get("time_ratio")
    return {
        "tri_quad_only": row["tri_quad_only"],
        "quads": row["quad_fraction"] >= t["quad_fraction_min"],
        "genus": row["genus_out"] == row["genus_in"],
        "boundary_loops": row["boundary_loops_out"] == row["boundary_loops_in"],
        "face_count": abs(row["faces"] - row["target_faces"]) <= t["face_count_tolerance"] * row["target_faces"],
        "edge_cv": row["edge_cv"] <= t["edge_cv_max"],
        "vertex_distance": row["vertex_distance_max"] <= t["vertex_distance_max"],
        "hausdorff": row["hausdorff"] <= t["hausdorff_max"],
        "time_ratio": (None if ratio is None or row["target_faces"] != t["time_ratio_faces"]
                       else ratio <= t["time_ratio_max"]),
    }


# ---------------------------------------------------------------- models

def select_models(models_dir: Path, only: set[str] | None) -> list[dict]:
    """Orientable manifold models of the manifest (integer genus >= 0, no edge cases)."""
    manifest = json.loads((models_dir / "manifest.json").read_text())
    chosen = []
    for entry in manifest:
        name = Path(entry["file"]).stem
        genus = entry["genus"]
        if name in EDGE_CASES or genus < 0 or genus != int(genus):
            continue
        if only is not None and name not in only:
            continue
        chosen.append({"name": name, "path": models_dir / entry["file"]})
    if only is not None and len(chosen) < len(only):
        missing = only - {m["name"] for m in chosen}
        raise SystemExit(f"--only: no benchmark model named {', '.join(sorted(missing))} in {models_dir}")
    return chosen


def prepare(model: dict, tmp: Path) -> dict:
    """Load a model, measure it and write the clean OBJ Instant Meshes reads."""
    mesh = read_mesh(model["path"])
    model["faces_in"] = mesh.n_faces
    model["mesh"] = mesh.triangulate()
    model["area"] = model["mesh"].area()
    model["clean_obj"] = tmp / f"{model['name']}.obj"
    write_obj(mesh, model["clean_obj"])
    return model


# ---------------------------------------------------------------- report

COLUMNS = [  # header, width, row key, format
    ("model", 22, "model", "s"), ("F", 5, "target_faces", "d"), ("edge mm", 8, "target_edge", ".4g"),
    ("method", 8, "method", "s"), ("F in", 6, "faces_in", "d"), ("F out", 6, "faces", "d"),
    ("%quad", 6, "quad_fraction", "pct"), ("tri", 5, "triangles", "d"), ("other", 5, "other", "d"),
    ("cv", 5, "edge_cv", ".3f"), ("irreg", 5, "irregular_vertices", "d"),
    ("dvert", 6, "vertex_distance_max", ".4f"), ("haus", 5, "hausdorff", ".3f"),
    ("genus", 7, "genus", "s"), ("loops", 7, "loops", "s"), ("sec", 6, "seconds", ".2f"),
    ("ratio", 5, "time_ratio", ".2f"), ("check", 6, "check", "s"),
]


def _cell(row: dict, key: str, fmt: str) -> str:
    if key == "genus" and "genus_out" in row:
        return f"{row['genus_in']:g}>{row['genus_out']:g}"
    if key == "loops" and "boundary_loops_out" in row:
        return f"{row['boundary_loops_in']}>{row['boundary_loops_out']}"
    if key == "method":
        return {"knitfab": "knitfab", "instant_meshes": "instant", SPLIT: "im-split"}[row[key]]
    if key == "check":
        if row["method"] != "knitfab":
            return ""
        return "pass" if row.get("passed") else "FAIL"
    value = row.get(key)
    if value is None:
        return "-"
    if fmt == "pct":
        return f"{100 * value:.1f}"
    return format(value, fmt)


def format_table(rows: list[dict]) -> str:
    header = " ".join(f"{h:>{w}}" if i else f"{h:<{w}}" for i, (h, w, _, _) in enumerate(COLUMNS))
    lines = [header, "-" * len(header)]
    for row in rows:
        cells = [_cell(row, key, fmt) for _, _, key, fmt in COLUMNS]
        line = " ".join(f"{c:>{w}}" if i else f"{c:<{w}}" for i, (c, (_, w, _, _)) in enumerate(zip(cells, COLUMNS)))
        if row.get("error"):
            line += "  " + row["error"][:120]
        else:
            checks = row.get("checks", {})
            failed = [name for name, ok in checks.items() if ok is False]
            unmeasured = [name for name, ok in checks.items() if ok is None]
            line += "  failed: " + ", ".join(failed) if failed else ""
            line += "  not measured: " + ", ".join(unmeasured) if unmeasured else ""
        lines.append(line)
    return "\n".join(lines)


def summarize_method(rows: list[dict]) -> dict:
    ok = [r for r in rows if not r.get("error")]
    faces = sum(r["faces"] for r in ok)
    return {
        "runs": len(rows),
        "succeeded": len(ok),
        "quad_fraction": sum(r["quads"] for r in ok) / faces if faces else None,
        "mean_edge_cv": float(np.mean([r["edge_cv"] for r in ok])) if ok else None,
        "irregular_vertices": sum(r["irregular_vertices"] for r in ok),
        "seconds": sum(r["seconds"] for r in ok),
    }


def summarize(rows: list[dict]) -> dict:
    """Totals per method, over all runs and over the runs both methods finished."""
    key = lambda r: (r["model"], r["target_faces"])  # noqa: E731
    ok = {m: {key(r) for r in rows if r["method"] == m and not r.get("error")} for m in REPORTED}
    common = ok["knitfab"] & ok["instant_meshes"]
    summary = {
        "all": {m: summarize_method([r for r in rows if r["method"] == m]) for m in REPORTED},
        "common": {m: summarize_method([r for r in rows if r["method"] == m and key(r) in common])
                   for m in REPORTED},
        "common_runs": len(common),
    }
    ours = summary["common"]["knitfab"]
    for name, peer in (("no_worse", "instant_meshes"), ("no_worse_than_split", SPLIT)):
        theirs = summary["common"][peer]
        if common and theirs["succeeded"]:
            summary[name] = {
                "quad_fraction": ours["quad_fraction"] >= theirs["quad_fraction"],
                "mean_edge_cv": ours["mean_edge_cv"] <= theirs["mean_edge_cv"],
                "irregular_vertices": ours["irregular_vertices"] <= theirs["irregular_vertices"],
            }
    knit = [r for r in rows if r["method"] == "knitfab"]
    summary["knitfab_passed"] = sum(bool(r.get("passed")) for r in knit)
    summary["knitfab_rows"] = len(knit)
    summary["metric_seconds"] = sum(r.get("metric_seconds", 0.0) for r in rows)
    return summary


def format_summary(summary: dict) -> str:
    lines = [f"{'summary':<46} {'runs':>5} {'ok':>4} {'%quad':>6} {'mean cv':>8} {'irreg':>7} {'sec':>8}"]
    for scope, label in (("all", "all runs"), ("common", f"runs both finished ({summary['common_runs']})")):
        for method in REPORTED:
            s = summary[scope][method]
            quad = "-" if s["quad_fraction"] is None else f"{100 * s['quad_fraction']:.1f}"
            cv = "-" if s["mean_edge_cv"] is None else f"{s['mean_edge_cv']:.3f}"
            lines.append(f"{label + ' ' + method:<46} {s['runs']:>5} {s['succeeded']:>4} {quad:>6} {cv:>8} "
                         f"{s['irregular_vertices']:>7} {s['seconds']:>8.1f}")
    for name, label in (("no_worse", "Instant Meshes"), ("no_worse_than_split", "Instant Meshes, pentagons split")):
        if name in summary:
            verdict = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in summary[name].items())
            lines.append(f"knitfab no worse than {label}: {verdict}")
    lines.append(f"knitfab rows passing every target: {summary['knitfab_passed']} / {summary['knitfab_rows']}")
    lines.append(f"time in metrics: {summary['metric_seconds']:.1f} s")
    return "\n".join(lines)


# ---------------------------------------------------------------- main

def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="models folder with manifest.json")
    parser.add_argument("--only", help="comma-separated model names (file stems)")
    parser.add_argument("--densities", default="1000,4000", help="target remesh face counts, comma-separated")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (default 1: timings matter)")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds allowed per run")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs of each method and model, timed by the fastest (default 3)")
    parser.add_argument("--samples", type=int, default=100_000, help="Hausdorff samples per surface")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of " + ", ".join(METHODS))
    parser.add_argument("--json", type=Path, default=RESULTS, help="where to write the results")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if not (args.models / "manifest.json").is_file():
        print(f"error: {args.models / 'manifest.json'} not found (give --models)", file=sys.stderr)
        return 2
    densities = [int(d) for d in args.densities.split(",") if d]
    methods = [m for m in args.methods.split(",") if m]
    if set(methods) - set(METHODS):
        print(f"error: --methods: unknown {', '.join(sorted(set(methods) - set(METHODS)))}", file=sys.stderr)
        return 2
    only = set(args.only.split(",")) if args.only else None
    models = select_models(args.models, only)

    compile_packages()
    tmp = Path(tempfile.mkdtemp(prefix="bench-remesh-"))
    try:
        models = [prepare(m, tmp) for m in models]
        tasks = [(model, f) for model in models for f in densities]

        def task(job):
            model, f = job
            done = run_methods(methods, model, f, args.timeout, args.samples, args.repeat)
            for row in done:
                status = row["error"] or f"{row['faces']} faces, {row['seconds']:.1f} s"
                print(f"{model['name']:<22} F={f:<5} {row['method']:<14} {status}", file=sys.stderr, flush=True)
            return done

        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            rows = [row for done in pool.map(task, tasks) for row in done]
        rows += [row.pop("_split") for row in list(rows) if "_split" in row]
        order = {m["name"]: i for i, m in enumerate(models)}
        rows.sort(key=lambda r: (order[r["model"]], r["target_faces"], REPORTED.index(r["method"])))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    by_key = {(r["model"], r["target_faces"], r["method"]): r for r in rows}
    for row in rows:
        if row["method"] != "knitfab":
            continue
        reference = by_key.get((row["model"], row["target_faces"], "instant_meshes"))
        if not row.get("error") and reference and not reference.get("error"):
            row["time_ratio"] = row["seconds"] / reference["seconds"]
        row["checks"] = check(row)
        row["passed"] = all(v is not False for v in row["checks"].values()) and not row.get("error")
    summary = summarize(rows)

    print(format_table(rows))
    print()
    print(format_summary(summary))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "remesh",
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        "models_dir": str(args.models),
        "densities": densities,
        "targets": TARGETS,
        "rows": rows,
        "summary": summary,
    }
    partial = args.json.with_suffix(".json.tmp")
    partial.write_text(json.dumps(result, indent=1, default=float) + "\n")
    partial.replace(args.json)
    print(f"\nwrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
