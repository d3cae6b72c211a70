"""Two versions of the yarn, relax and print stages on the same stitch meshes (issue 8).

Which models print passes its check depends on the stitch mesh as much as on the stages after it,
and the stitch mesh changes with the code, the seed and, through the solvers' time limits, the
machine's load. To tell what a change to the later stages did, this benchmark makes each model's
stitch mesh once (the baseline's remesh and stitch-mesh stages, kept in ``--work``) and runs
``knitfab knit`` from there with the baseline (a git revision, checked out into ``--work``) and with
the working tree, each model in a process of its own (benchmarks/fixed_stitchmesh_run.py). Prints
per model: stitches, and for each version whether the print passed, its smallest centreline gap,
the layouts tried and the seconds; then how many passed, and the models that changed. Writes the rows
as JSON to benchmarks/results/.

Usage::

    python benchmarks/versions.py [--baseline REV] [--models DIR] [--only NAME[,NAME]]
                                  [--jobs 2] [--work DIR] [-- knit options]

The knit options default to ``--scale-to 150 --seed 0``; the files of every run stay in
``--work``/runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS  # noqa: E402
from table import format_table, save_results  # noqa: E402

DRIVER = REPO / "benchmarks" / "fixed_stitchmesh_run.py"
MESH_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb")
#: refused by the loader whatever the version (not orientable; non-manifold edges)
REFUSED = {"moebius", "triple_vierbein"}


def checkout(rev: str, work: Path) -> tuple[str, Path]:
    """(commit, folder): ``rev`` checked out (once) into ``work``."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    folder = work / f"code-{sha[:12]}"
    if not (folder / "pipeline").is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", sha], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return sha, folder


def run_one(code: Path, model: Path, out: Path, cache: Path, knit_args: list[str], timeout: float) -> dict:
    """The driver's row for ``model`` with the knitfab in ``code``."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    try:
        done = subprocess.run([sys.executable, str(DRIVER), str(model), str(out), str(cache), *knit_args],
                              cwd=code, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"model": model.stem, "error": f"timed out after {timeout:g} s", "pass": False}
    lines = done.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1])
    except (IndexError, ValueError):
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"model": model.stem, "error": f"exit {done.returncode}: {tail}", "pass": False}


def parse_args(argv):
    knit_args = ["--scale-to", "150", "--seed", "0"]
    if "--" in argv:
        cut = argv.index("--")
        argv, knit_args = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="HEAD", help="git revision to compare with (default HEAD)")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="folder of mesh files")
    parser.add_argument("--only", help="comma-separated model names (file stems)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds allowed per run")
    parser.add_argument("--work", type=Path, default=REPO / "benchmarks" / "work" / "versions",
                        help="where the checkout, the stitch meshes and the runs are kept")
    args = parser.parse_args(argv)
    return args, knit_args


def main(argv=None) -> int:
    args, knit_args = parse_args(sys.argv[1:] if argv is None else argv)
    only = None if args.only is None else set(args.only.split(","))
    models = sorted(p for p in args.models.iterdir() if p.suffix.lower() in MESH_SUFFIXES
                    and p.stem not in REFUSED and (only is None or p.stem in only))
    if not models:
        print(f"no models in {args.models}" + (f" named {args.only}" if only else ""), file=sys.stderr)
        return 1
    work = args.work.resolve()
    sha, base = checkout(args.baseline, work)
    tag = "-".join(a.lstrip("-") for a in knit_args) or "defaults"
    meshes = work / "stitchmeshes" / f"{sha[:12]}-{tag}"
    meshes.mkdir(parents=True, exist_ok=True)
    versions = {"baseline": base, "current": REPO}

    def job(model: Path, version: str) -> dict:
        out = work / "runs" / tag / version / model.stem
        return run_one(versions[version], model, out, meshes / f"{model.stem}.pkl", knit_args, args.timeout)

    print(f"{len(models)} models; baseline {args.baseline} ({sha[:12]}) against the working tree; "
          f"knit {' '.join(knit_args)}; stitch meshes in {meshes}", flush=True)
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        # the baseline first: its runs make the stitch meshes that the current code then reuses
        base_rows = list(pool.map(lambda m: job(m, "baseline"), models))
        current_rows = list(pool.map(lambda m: job(m, "current"), models))
    rows = []
    for b, c in zip(base_rows, current_rows):
        rows.append({"model": b["model"], "stitches": b.get("stitches") or c.get("stitches"),
                     "base_pass": b.get("pass"), "base_gap": b.get("min_gap_centreline"),
                     "base_layouts": "; ".join(b.get("layouts") or []), "base_s": b.get("seconds"),
                     "base_error": b.get("error"), "pass": c.get("pass"), "gap": c.get("min_gap_centreline"),
                     "layouts": "; ".join(c.get("layouts") or []), "s": c.get("seconds"), "error": c.get("error")})
    columns = [("model", 20, "model", "s"), ("stitch", 6, "stitches", "d"),
               ("base", 4, "base_pass", "b"), ("gap", 7, "base_gap", ".3f"), ("s", 5, "base_s", ".0f"),
               ("now", 4, "pass", "b"), ("gap", 7, "gap", ".3f"), ("s", 5, "s", ".0f"),
               ("layouts now", 40, "layouts", "s")]
    shown = [{k: v for k, v in r.items() if k != "error"} for r in rows]
    print(format_table(shown, columns))
    summary = {"baseline": sha, "knit": knit_args, "models": len(rows),
               "baseline_passed": sum(bool(r["base_pass"]) for r in rows),
               "current_passed": sum(bool(r["pass"]) for r in rows),
               "gained": [r["model"] for r in rows if r["pass"] and not r["base_pass"]],
               "lost": [r["model"] for r in rows if r["base_pass"] and not r["pass"]]}
    print(f"passed: baseline {summary['baseline_passed']} of {len(rows)}, working tree "
          f"{summary['current_passed']}; gained {', '.join(summary['gained']) or 'none'}; "
          f"lost {', '.join(summary['lost']) or 'none'}")
    for r in rows:
        for who, key in (("baseline", "base_error"), ("now", "error")):
            if r.get(key):
                print(f"  {r['model']} ({who}): {r[key][:300]}")
    save_results("versions", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
