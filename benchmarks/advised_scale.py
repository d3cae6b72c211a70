"""Every shared model at a stitch count, scaled as knitfab's own refusal advises.

Issue 8 asks for the whole chain on every model at ``--stitches 4000``. Most of the shared models
are about one unit across, and knitfab reads them in mm, so ``knitfab knit MODEL --stitches 4000``
stops at once: its line says which ``--scale-to`` gives stitches the printer's yarn fits. This
takes that advice, as a user would: it reads the ``--scale-to`` from each model's refusal (the
models it does not refuse run as they are), then runs ``knitfab knit MODEL --stitches N
--scale-to S`` in a process of its own per model (``knitfab batch``'s worker, with its time limit),
``--jobs`` at a time, and prints per model the scale, the outcome and its line, stitches, yarns,
the smallest centreline gap, the seed kept, and seconds per stage; then the tally. Writes the
rows as JSON to benchmarks/results/ after every model, so a run cut short keeps what finished.

Usage::

    python benchmarks/advised_scale.py [--stitches 4000] [--jobs 2] [--only NAME[,NAME]]
                                       [--advice-only] [--keep DIR] [--timeout S] [-- more knit options]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS  # noqa: E402
from table import format_table, save_results, select_models, split_passthrough  # noqa: E402

SCALE_ADVICE = re.compile(r"--scale-to (\d+(?:\.\d+)?) or more")


def advice(model: Path, knit_args: list[str]) -> tuple[float | None, str]:
    """The ``--scale-to`` the model's refusal at these options advises (None: it is not refused), and
    the refusal's line ('' when there is none or it advises no scale)."""
    from knitfab.errors import KnitfabError
    from pipeline.cli import build_parser, config_from_args
    from pipeline.runner import run

    with tempfile.TemporaryDirectory() as scratch:
        try:
            config = config_from_args(build_parser().parse_args(
                ["knit", str(model), "-o", str(Path(scratch) / "out"), "-q", "--until", "yarn", *knit_args]))
            run(config)
        except KnitfabError as exc:
            found = SCALE_ADVICE.search(str(exc))
            return (float(found.group(1)), str(exc)) if found else (None, str(exc))
    return None, ""


def main(argv=None) -> int:
    argv, extra = split_passthrough(sys.argv[1:] if argv is None else argv, [])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="folder of mesh files")
    parser.add_argument("--only", help="comma-separated model names (file stems)")
    parser.add_argument("--stitches", type=int, default=4000, help="the stitch count (default 4000)")
    parser.add_argument("--jobs", type=int, default=2, help="models run at once (default 2)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds one model may run (default 1800)")
    parser.add_argument("--advice-only", action="store_true", help="only read and print the advised scales")
    parser.add_argument("--keep", type=Path, help="keep each finished run's files in KEEP/<model>/")
    args = parser.parse_args(argv)
    models = select_models(args.models, args.only)
    if not models:
        print(f"no models in {args.models}" + (f" named {args.only}" if args.only else ""), file=sys.stderr)
        return 1

    from pipeline.batch import ModelTask, Status, commit, figures, run_model
    from pipeline.stages import STAGE_NAMES

    knit_args = ["--stitches", str(args.stitches), *extra]
    rows: dict[str, dict] = {}
    tasks = []
    for model in models:
        scale, line = advice(model, knit_args)
        row = {"model": model.stem, "scale_to": scale, "refusal": line}
        rows[model.stem] = row
        if scale is None and line:  # refused for another reason than its size (not orientable, ...)
            row.update(status="refused", line=line)
            continue
        arguments = [*knit_args, *(["--scale-to", f"{scale:g}"] if scale is not None else []), "-q"]
        tasks.append(ModelTask(model.stem, str(model), tuple(arguments), args.timeout,
                               output_folder=None if args.keep is None else str(args.keep / model.stem)))
    print("advised scales: " + ", ".join(f"{r['model']} {r['scale_to']:g}" if r["scale_to"] else
                                          f"{r['model']} -" for r in rows.values()), file=sys.stderr)

    saved: list[Path] = []

    def save() -> None:
        done = [r for r in rows.values() if "status" in r]
        tally = {s: sum(r["status"] == s for r in done) for s in sorted({r["status"] for r in done})}
        saved[:] = [save_results(f"advised_scale_{args.stitches}", list(rows.values()),
                                 {"knit": knit_args, "models": len(rows), "finished": len(done), **tally},
                                 saved[0] if saved else None)]

    if not args.advice_only:
        started = time.perf_counter()
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = {pool.submit(run_model, task): task.arguments for task in tasks}
            for future in as_completed(futures):
                result = future.result()
                row = rows[result.name]
                info = json.loads(result.files["run.json"]) if "run.json" in result.files else None
                if args.keep is not None and result.files:
                    args.keep.mkdir(parents=True, exist_ok=True)
                    commit(result, args.keep, {"arguments": list(futures[future]), "status": result.status.value,
                                               "error": result.error, "seconds": result.seconds})
                row.update(status=result.status.value, line=result.error if result.status is not Status.OK else "",
                           **figures(info, {"seconds": round(result.seconds, 1)}))
                print(f"{result.name}: {row['status']} in {result.seconds:.0f} s "
                      f"({time.perf_counter() - started:.0f} s in all)", file=sys.stderr, flush=True)
                save()
    columns = [("model", 20, "model", "s"), ("scale", 6, "scale_to", "g"), ("status", 12, "status", "s"),
               ("stitches", 8, "stitches", "d"), ("yarns", 5, "yarns", "d"), ("gap mm", 7, "min_gap_mm", ".3f"),
               ("seed", 4, "seed", "d"), *((stage, 7, f"seconds_{stage}", ".1f") for stage in STAGE_NAMES),
               ("s", 6, "seconds_total", ".0f")]
    print(format_table(list(rows.values()), columns))
    for row in rows.values():
        if row.get("line"):
            print(f"{row['model']}: {row['line']}")
    if not args.advice_only:
        save()
        statuses = [r.get("status", "not run") for r in rows.values()]
        print("tally: " + ", ".join(f"{s} {statuses.count(s)}" for s in sorted(set(statuses))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
