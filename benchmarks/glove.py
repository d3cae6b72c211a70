"""Benchmark of the glove workflow (issue 7): scan to printed glove on the hands of ../shared/models.

For each hand (the manifest's category ``hand``), ``knitfab glove`` in a process of its own, timed
whole: first at the printer's defaults in the scan's own units (mm), to see what the command says
about them, then as the command advises, until it runs or it gives no advice it can follow (the
hands come in no unit: a hand's length, ``--scale-to 190``; the fingers then want a thinner yarn).
Prints per hand: input size, the units check, cut position (share of the hand's length from the
wrist end) and the wrist's circumference, glove surface area and genus, stitches, yarns, the
clearance of the yarn surface to the hand (min / median), the cuff against the hand's widest
section, the print's gap check, and seconds per stage (glove surface, remesh, stitchmesh, yarn,
relax, print, fit, the whole process). Writes the rows as JSON to benchmarks/results/.

Usage::

    python benchmarks/glove.py [--models DIR] [--printer sls-pa12] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from remesh import DEFAULT_MODELS  # noqa: E402
from table import format_table as _format_table, save_results  # noqa: E402

COLUMNS = [  # header, width, key, format
    ("model", 18, "model", "s"), ("faces in", 8, "input_faces", "d"), ("units", 24, "units", "s"),
    ("cut at", 6, "cut_position", ".3f"), ("wrist", 5, "wrist_mm", ".0f"), ("area", 7, "area_mm2", ".0f"),
    ("genus", 5, "genus", "d"), ("stitch", 6, "stitches", "d"), ("yarns", 5, "yarns", "d"),
    ("clr min", 7, "clearance_min", ".2f"), ("clr med", 7, "clearance_median", ".2f"),
    ("ease ok", 7, "ease_ok", "b"),
    ("cuff", 5, "cuff_mm", ".0f"), ("widest", 6, "widest_mm", ".0f"), ("gap ok", 6, "gap_ok", "b"),
    ("t surf", 6, "t_surface", ".1f"), ("t mesh", 6, "t_mesh", ".1f"), ("t yarn", 6, "t_yarn", ".1f"),
    ("t relax", 7, "t_relax", ".1f"), ("t print", 7, "t_print", ".1f"), ("t fit", 5, "t_fit", ".1f"),
    ("total", 6, "t_total", ".0f"),
]
#: follow the command's advice at most this many times
TRIES = 4


def hands(models: Path) -> list[dict]:
    manifest = json.loads((models / "manifest.json").read_text())
    return [{"name": Path(e["file"]).stem, "path": models / e["file"], "faces": e.get("faces")}
            for e in manifest if e.get("category") == "hand"]


def advice(error: str) -> list[str]:
    """The options a refusal advises, as arguments (the last flag suggestion in the line)."""
    found = re.findall(r"(--[a-z-]+) ([0-9.]+)", error)
    out: list[str] = []
    for flag, value in found:
        if flag in ("--scale-to", "--units", "--yarn-diameter", "--gap"):
            out += [flag, value]
    return out


def run_one(hand: dict, printer: str, work: Path) -> dict:
    row = {"model": hand["name"], "printer": printer, "tries": []}
    extra: list[str] = []
    for _ in range(TRIES):
        out = work / hand["name"]
        cmd = [sys.executable, "-m", "pipeline.cli", "glove", str(hand["path"]), "-o", str(out), "--printer",
               printer, "-q", *extra]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        seconds = time.perf_counter() - t0
        line = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
        row["tries"].append({"options": shlex.join(extra), "code": proc.returncode, "seconds": seconds,
                             "message": line})
        if proc.returncode == 1:
            more = advice(line)
            if not more or all(m in extra for m in more):
                row["error"] = line
                return row
            for flag, value in zip(more[::2], more[1::2]):
                if flag in extra:
                    extra[extra.index(flag) + 1] = value
                else:
                    extra += [flag, value]
            continue
        info = json.loads((out / "run.json").read_text())
        g = info["glove"]
        fit = g.get("fit", {})
        s = info["seconds"]
        row.update({
            "input_faces": g["scan"]["faces"], "options": shlex.join(extra),
            "units": "mm" if not extra else " ".join(extra[:2]),
            "cut_position": g["cut"].get("position_along_hand"), "wrist_mm": g["cut"].get("circumference_mm"),
            "area_mm2": g["surface"]["area_mm2"], "genus": g["surface"]["genus"],
            "stitches": info["counts"]["stitchmesh"]["faces"], "yarns": info["counts"]["yarn"]["curves"],
            "clearance_min": fit.get("clearance_min_mm"), "clearance_median": fit.get("clearance_median_mm"),
            "ease_ok": fit.get("clearance_at_least_ease"), "ease_tolerance": fit.get("ease_tolerance_mm"),
            "cuff_mm": fit.get("cuff_circumference_mm"), "widest_mm": fit.get("hand_widest_section_mm"),
            "gap_ok": info["counts"]["print"]["pass"], "exit_code": proc.returncode,
            "t_surface": s["glove"]["scan"] + s["glove"]["surface"], "t_mesh": s["remesh"] + s["stitchmesh"],
            "t_yarn": s["yarn"], "t_relax": s["relax"], "t_print": s["print"], "t_fit": s["glove"].get("fit"),
            "t_total": seconds, "fingers": g["fingers"], "print_failures": info["stats"]["print"]["failures"],
        })
        return row
    row["error"] = "the advice did not converge: " + row["tries"][-1]["message"]
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--printer", default="sls-pa12")
    parser.add_argument("--work", type=Path, help="folder for the outputs (default: a temporary one)")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for hand in hands(args.models):
            row = run_one(hand, args.printer, work)
            rows.append(row)
            for t in row["tries"]:
                print(f"{hand['name']}: knitfab glove ... {t['options']}: exit {t['code']} in {t['seconds']:.0f} s"
                      + (f": {t['message']}" if t["message"] else ""), flush=True)
    print()
    print(_format_table(rows, COLUMNS))
    ok = [r for r in rows if "error" not in r]
    summary = {"hands": len(rows), "ran": len(ok), "gap_ok": sum(1 for r in ok if r["gap_ok"]),
               "clearance_at_least_ease": sum(1 for r in ok if r.get("ease_ok")),
               "under_10_minutes": sum(1 for r in ok if r["t_total"] <= 600)}
    print(f"\n{summary['hands']} hands, {summary['ran']} knitted; print passes its gap check on {summary['gap_ok']}, "
          f"clearance to the hand at least the ease (2 mm, less the print's mesh tolerance) on "
          f"{summary['clearance_at_least_ease']}, under 10 "
          f"minutes on {summary['under_10_minutes']}")
    save_results("glove", rows, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
