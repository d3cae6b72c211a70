"""One `knitfab knit` run whose remesh and stitch-mesh stages are taken from a pickle, for
benchmarks/versions.py: whatever knitfab is on PYTHONPATH runs the yarn, relax and print stages on
the same stitch mesh, over the same model. The first run of a model makes the pickle.

Usage (the code under test on PYTHONPATH)::

    python benchmarks/fixed_stitchmesh_run.py MODEL OUT CACHE.pkl [knit options...]

Prints one JSON line: status, error line, pass, smallest centreline gap, stitches, the layouts tried,
seconds. This file only uses what every version of the pipeline since the layouts has
(pipeline.stages.STAGES, pipeline.runner.run, pipeline.cli), so it can drive an older checkout.
"""

from __future__ import annotations

import json
import os
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

FIXED = ("remesh", "stitchmesh")


def main(argv: list[str]) -> dict:
    model, out, cache, *knit_args = argv
    import pipeline.stages as stages
    from knitfab.errors import KnitfabError
    from pipeline.cli import build_parser, config_from_args
    from pipeline.runner import run

    cache = Path(cache)
    kept = pickle.loads(cache.read_bytes()) if cache.exists() else {}
    made = {}

    def fixed(stage):
        def run_stage(context):
            if stage.name in kept:
                return kept[stage.name]
            made[stage.name] = output = stage.run(context)
            return output
        return replace(stage, run=run_stage)

    stages.STAGES = tuple(fixed(s) if s.name in FIXED else s for s in stages.STAGES)
    row: dict = {"model": Path(model).stem, "cached": bool(kept)}
    t = time.perf_counter()
    try:
        config = config_from_args(build_parser().parse_args(["knit", model, "-o", out, "-q", *knit_args]))
        # one seed: another seed's remesh would be served the same cached stitch mesh (a version
        # from before the seed retries has no seed_tries)
        run(replace(config, seed_tries=1) if hasattr(config, "seed_tries") else config)
    except KnitfabError as exc:
        row["error"] = str(exc)
    row["seconds"] = round(time.perf_counter() - t, 1)
    if not kept and set(made) == set(FIXED):
        part = cache.with_suffix(f".{os.getpid()}.part")
        part.write_bytes(pickle.dumps(made))
        part.replace(cache)
    try:
        info = json.loads((Path(out) / "run.json").read_text())
        row["status"] = info.get("status")
        row["stitches"] = (info.get("counts") or {}).get("stitchmesh", {}).get("faces")
        row["layouts"] = [f"{a.get('layout_surface')}: {a.get('outcome', '')}" for a in info.get("attempts") or []]
    except (OSError, ValueError):
        pass
    try:
        report = json.loads((Path(out) / "report.json").read_text())
        row["pass"] = bool(report["pass"])
        row["min_gap_centreline"] = report["measured_min_gap_mm"]["centreline"]
    except (OSError, ValueError, KeyError):
        row.setdefault("pass", False)
    return row


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:])))
