"""The ``knitfab`` command line (../shared/SPEC.md).

Subcommands: ``knit`` (the chain, up to ``--until``), one per stage
(``remesh`` ... ``print``), ``glove``, ``check``, ``batch`` (``knit`` on many
models) and ``demo`` (``knit`` on the built-in model). Exit codes: 0 done, 1 error (one line on stderr naming the file and
the problem; the traceback with ``--debug``), 2 usage, 3 the result fails its
clearance check.

Only light modules are imported here; heavy ones (trimesh for PLY/STL/GLB,
the remesher's own) load when a run needs them.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import traceback
from enum import Enum
from pathlib import Path

import knitfab
from knitfab.errors import KnitfabError
from pipeline.config import DEFAULT_TIMEOUT, SEED_TRIES, RunConfig, add_option_flags, options_from_args
from pipeline.stages import STAGE_NAMES, STAGES
from printprep.printers import DEFAULT_PRINTER, PRINTERS, get_printer

UNITS = ("mm", "cm", "m", "in")
DEMO_OUTPUT = "knitfab-demo"
DEMO_SCALE_TO = 150.0

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_CHECK_FAILED = 0, 1, 2, 3


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if args.command is None:
        parser.print_usage(sys.stderr)
        print("knitfab: error: choose a command (knitfab --help lists them)", file=sys.stderr)
        return EXIT_USAGE
    if args.command == "check":
        return _check(args)
    _setup_logging(args.verbose, args.quiet)
    progress = _progress_display(args.quiet)
    if args.command == "batch":
        return _batch(args, progress)
    try:
        config = config_from_args(args)
        if args.command == "glove":
            from pipeline.glove import GloveOptions, run_glove
            summary = run_glove(config, GloveOptions(ease=args.ease, cut_plane=args.cut_plane, grid=args.grid),
                                progress=progress, command=["knitfab", *argv])
        else:
            from pipeline.runner import run
            summary = run(config, progress=progress, command=["knitfab", *argv])
    except KnitfabError as exc:
        return _error(exc, args.debug, progress)
    except KeyboardInterrupt:
        _close(progress)
        print("knitfab: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line unless --debug
        _close(progress)
        if args.debug:
            traceback.print_exc()
        where = getattr(args, "input", None) or "demo"
        print(f"knitfab: error: {where}: internal error: {type(exc).__name__}: {exc} "
              f"(run with --debug for the traceback, and please report it)", file=sys.stderr)
        return EXIT_ERROR
    _close(progress)
    if not args.quiet:
        for path in summary.outputs:
            print(f"wrote {path}")
        counts = summary.info["counts"]
        if "print" in counts:
            print(_print_line(counts["print"]))
        if "relax" in counts:
            c = counts["relax"]
            sep = c["min_separation_over_contact"]
            top = {None: "topology not checked (a yarn file on its own)", True: "every loop still caught",
                   False: "SOME LOOPS LOST"}[c["topology_ok"]]
            print(f"relax: {c['iterations']} iterations ({c['stopped']}), closest non-neighbouring yarn parts "
                  f"{'at least' if sep is None else f'{sep:.3f} x'} the contact distance {c['contact_distance_mm']:g} "
                  f"mm (diameter + gap), {top}, "
                  f"{'no pass-through (by the step bound)' if c['no_pass_through'] else 'pass-through not ruled out'}, "
                  f"{c['crossings_changed']} of {c['crossings_checked']} tight crossings turned over "
                  f"({c.get('crossings_rolled') or 0} more turned through parallel, each part on its side), yarn length "
                  f"{c['length_change_percent']:+.2f}%")
        if "yarn" in counts:
            c = counts["yarn"]
            sep = c["min_separation_over_diameter"]
            print(f"yarn: {c['curves']} yarns ({c['closed']} closed), {c['control_points']} control points, "
                  f"yarn diameter {c['diameter_mm']:g} mm, stitch edge-length CV {c['cv_before']:.3f} -> "
                  f"{c['cv_after']:.3f} after relaxation, all {c['loops']} loops caught, closest non-neighbouring "
                  f"yarn parts {'over 1' if sep is None else f'{sep:.2f}'} x the diameter"
                  f"{_attempts_note(summary.info)}")
        if "stitchmesh" in counts:
            c = counts["stitchmesh"]
            print(f"stitchmesh: {c['faces']} stitches ({c['knit']} knit, {c['increase']} increase, "
                  f"{c['decrease']} decrease, {c['row_end']} row end), {c['yarns']} yarns, "
                  f"{c['wale_mismatches']} wale-direction mismatches ({c['wale_mismatch_percent']:.1f}% of "
                  f"course edges), labelling {'optimal' if c['labelling_optimal'] else 'NOT proven optimal'}")
        if "remesh" in counts:
            c = counts["remesh"]
            print(f"remesh: {c['faces']} faces ({c['quads']} quads, {c['triangles']} triangles), "
                  f"stitch size {summary.info['parameters']['stitch_size']:.3g} mm, "
                  f"{summary.info['seconds']['total']:.1f} s{_seeds_note(summary.info)}")
    fit = summary.info.get("glove", {}).get("fit")
    if fit is not None and fit["cuts_into_hand"]:
        print(f"knitfab: {summary.output_dir / 'report.json'}: the glove cuts into the hand: its yarn comes "
              f"{-fit['clearance_min_mm']:.2f} mm inside it at ({', '.join(f'{v:.1f}' for v in fit['closest_at_mm'])}) mm "
              f"({100 * fit['share_inside_hand']:.1f}% of the yarn surface); the knit is too coarse for the "
              f"fingers there: a smaller --stitch-size (and thinner --yarn-diameter), a larger --ease, or a "
              f"cut that leaves the fingers out", file=sys.stderr)
        return EXIT_CHECK_FAILED
    printed = summary.info["counts"].get("print")
    if printed is not None and not printed["pass"]:
        failures = summary.info["stats"]["print"]["failures"]
        print(f"knitfab: {summary.output_dir / 'report.json'}: the print fails its clearance check: {failures[0]}"
              f"{f' (and {len(failures) - 1} more findings)' if len(failures) > 1 else ''}; see report.html; "
              f"{_print_advice(summary.info)}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    relax = summary.info["counts"].get("relax")
    if relax is not None and not relax["clearance_ok"]:
        sep = summary.info["stats"]["relax"]["separation"]
        (ca, pa), (cb, _) = sep["where"]
        print(f"knitfab: {summary.output_dir / 'yarn.bcc'}: the clearance check fails: yarns {ca} and {cb} come "
              f"{sep['min_mm']:.3g} mm apart at ({', '.join(f'{v:.4g}' for v in pa)}), under the contact distance "
              f"{relax['contact_distance_mm']:g} mm (diameter + gap); held stitches or a crushed stitch mesh there "
              f"(another --stitch-size or --seed gives another one)", file=sys.stderr)
        return EXIT_CHECK_FAILED
    return EXIT_OK


def _batch(args, progress) -> int:
    """``knitfab batch``: 0 when every model is ok, 3 when some fail their check only, 1 when any failed."""
    from pipeline.batch import Status, collect_inputs, run_batch

    def echo(line: str) -> None:
        if progress is not None:
            progress.close()
        if not args.quiet:
            print(line, flush=True)

    try:
        inputs = collect_inputs(args.inputs)
        summary = run_batch(inputs, Path(args.output), forwarded_arguments(args), jobs=args.jobs,
                            scheduler=args.scheduler, retry_failed=args.retry_failed, timeout=args.timeout,
                            progress=progress, echo=echo)
    except KnitfabError as exc:
        return _error(exc, args.debug, progress)
    except KeyboardInterrupt:
        _close(progress)
        print(f"knitfab: interrupted; the models that finished are in {args.output} (run the same command "
              f"again to go on)", file=sys.stderr)
        return 130
    _close(progress)
    failed = [r for r in summary.rows if r.status not in (Status.OK, Status.CHECK_FAILED)]
    checked = [r for r in summary.rows if r.status is Status.CHECK_FAILED]
    if not args.quiet:
        totals = ", ".join(f"{summary.count(s)} {s.value}" for s in Status if summary.count(s))
        n = len(summary.rows)
        print(f"batch: {n} model{'s' if n != 1 else ''}: {totals}")
        for path in summary.outputs:
            print(f"wrote {path}")
    for row in failed + checked:
        print(f"knitfab: {row.name}: {row.status.value}: {row.error}", file=sys.stderr)
    return EXIT_ERROR if failed else EXIT_CHECK_FAILED if checked else EXIT_OK


#: options of ``knitfab batch`` that are its own, not passed on to each model's ``knit``
BATCH_ONLY = ("inputs", "output", "jobs", "scheduler", "retry_failed", "timeout", "quiet", "verbose", "debug")


def forwarded_arguments(args: argparse.Namespace) -> list[str]:
    """The ``knitfab knit`` options of a parsed ``batch`` command line, given to every model.

    Only options that differ from their defaults are written, long form,
    so the list names exactly what the user chose (and is what a later run
    must match to resume).
    """
    forwarded: list[str] = []
    for action in _common_options()._actions:
        if not action.option_strings or action.dest in BATCH_ONLY or not hasattr(args, action.dest):
            continue
        value = getattr(args, action.dest)
        if value == action.default:
            continue
        flag = next((o for o in action.option_strings if o.startswith("--")), action.option_strings[0])
        if isinstance(action, argparse.BooleanOptionalAction):
            forwarded.append(flag if value else "--no-" + flag[2:])
        elif isinstance(action, argparse._StoreTrueAction):
            forwarded.append(flag)
        else:
            forwarded += [flag, str(value.value if isinstance(value, Enum) else value)]
    if args.until != STAGE_NAMES[-1]:
        forwarded += ["--until", args.until]
    return forwarded


def _error(exc: KnitfabError, debug: bool, progress=None) -> int:
    """Say a KnitfabError in one line (its traceback first with --debug); returns the exit code."""
    _close(progress)
    if debug:
        traceback.print_exc()
    print(f"knitfab: error: {exc}", file=sys.stderr)
    return EXIT_ERROR


def _gap(x) -> str:
    """A gap of a report (mm, or None when no pair came within the search) in words."""
    return "none within reach" if x is None else f"{x:.3f} mm"


def _attempts_note(info: dict) -> str:
    """The yarn line's note on a run that laid the yarn out twice (--layout-surface auto)."""
    attempts = info.get("attempts") or []
    kept = next((a for a in attempts if a["kept"]), None)
    if kept is None:
        return ""
    attempts = [a for a in attempts if a.get("seed") == kept.get("seed")]   # the kept stitch mesh's
    if len(attempts) < 2:
        return ""
    from pipeline.runner import layout_words

    def words(a: dict) -> str:
        return f"the {layout_words(a['layout_surface'], a.get('follow_surface', True))}"

    def why(a: dict, plural: bool = False) -> str:
        return "stopped" if a["outcome"] == "stopped" else f"failed {'their' if plural else 'its'} check"

    first = attempts[0]
    if kept is first:
        others = attempts[1:]
        return (f"; laid out over {words(first)} (over {_listed(words(a) for a in others)}, "
                f"tried when the first {why(first)}, {'they' if len(others) > 1 else 'it'} came out worse)")
    before = attempts[:attempts.index(kept)]
    if len({a["outcome"] for a in before}) == 1:
        plural = len(before) > 1
        return (f"; laid out over {words(kept)} (over {_listed(words(a) for a in before)}, "
                f"{'they' if plural else 'it'} {why(first, plural)})")
    return f"; laid out over {words(kept)} ({'; '.join(f'over {words(a)}, it {why(a)}' for a in before)})"


def _listed(items) -> str:
    """``[0, 1, 2]`` as "0, 1 and 2"."""
    words = [str(x) for x in items]
    return " and ".join(filter(None, (", ".join(words[:-1]), words[-1])))


def _seeds_note(info: dict) -> str:
    """The remesh line's note on a run that tried other seeds (other stitch meshes)."""
    tried = info["parameters"].get("seeds_tried") or []
    if len(tried) < 2:
        return ""
    seed = info["parameters"]["seed"]
    listed = _listed(s for s in tried if s != seed)
    if seed == tried[0]:
        return f"; --seed {seed} (--seed {listed}, tried when its check failed, came out worse)"
    return f"; --seed {seed} (--seed {listed} failed)"


def _print_advice(info: dict) -> str:
    """What to change when the print of a run fails its check: the levers of the stages that ran."""
    stages = info["parameters"]["stages"]
    thin = ((info.get("stats") or {}).get("print") or {}).get("thin")
    if thin:
        from knitfab.yarn.stage import thin_advice

        return (f"at {thin['thin_places']} of the {thin['places']} closest places, "
                f"{thin_advice(thin, where='')} (thinnest at "
                f"({', '.join(f'{v:.4g}' for v in thin['at_mm'])}) mm)")
    narrow = ((info.get("stats") or {}).get("print") or {}).get("narrow")
    if narrow:
        from knitfab.yarn.stage import narrow_advice

        parameters = info["parameters"]
        stitches = (parameters.get("stitches") or 0) if parameters.get("stitch_size_source") == "--stitches" else 0
        diameter = (parameters.get("printer") or {}).get("yarn_diameter") or 0.0
        return (f"at {narrow['narrow_places']} of the {narrow['places']} closest places, "
                f"{narrow_advice(narrow, where='', stitches=stitches, diameter=diameter)} (narrowest at "
                f"({', '.join(f'{v:.4g}' for v in narrow['at_mm'])}) mm)")
    if "stitchmesh" in stages:
        held = (info["counts"].get("relax") or {}).get("held_points") or 0
        why = (f" (the relaxation held {held} yarn points where their loops would have slipped)" if held else "")
        attempts = info.get("attempts") or []
        kept = next((a for a in attempts if a.get("kept")), {})
        if sum(1 for a in attempts if a.get("seed") == kept.get("seed")) > 1:
            why += ", laid out over the model's surface and over the stitch mesh itself"
        tried = info["parameters"].get("seeds_tried") or []
        if len(tried) > 1:
            return (f"the stitch meshes of --seed {_listed(tried)} are all too crushed or folded for the yarn to clear (the "
                    f"files are --seed {info['parameters']['seed']}'s){why}; another --stitch-size gives other stitch "
                    f"meshes, which may clear it")
        return (f"the stitch mesh is too crushed or folded there for the yarn to clear{why}; another --seed or "
                f"--stitch-size gives another stitch mesh, which may clear it")
    room = "a thinner --yarn-diameter or a smaller --gap (not under the printer's minimum) leaves"
    if "relax" in stages:
        return f"the relaxation could not clear it; {room} the yarn more room"
    return f"relax the yarns first (knitfab relax), or {room} them more room"


def _print_line(c: dict) -> str:
    fusion = ("fusion not checked" if c["fusion_bodies"] is None else
              f"{'no two yarns fuse' if c['fusion_bodies'] == c['yarns'] else 'YARNS FUSE'} ({c['fusion_bodies']} "
              f"bodies after the union)")
    return (f"print: {c['yarns']} yarns, {c['triangles']:,} triangles ({c['sides']}-sided tubes, chord error "
            f"{c['chord_error_mm']:g} mm), {'every yarn one watertight solid' if c['watertight'] else 'NOT WATERTIGHT'}, "
            f"{fusion}; smallest gap {_gap(c['min_gap_centreline_mm'])} on the centrelines, "
            f"{_gap(c['min_gap_mesh_mm'])} on the mesh (required {c['required_gap_mm']:g} mm{_tolerances(c)}): "
            f"{'PASS' if c['pass'] else 'FAIL'}")


def _tolerances(c: dict) -> str:
    """What the gap checks allow under the printer's gap: the relaxation's tolerance on the centrelines,
    that and the chord error on the mesh."""
    return (f", less {c['tolerance_centreline_mm']:.3g} mm on the centrelines and {c['tolerance_mesh_mm']:.3g} mm "
            f"on the mesh for the relaxation's and the tessellation's tolerance")


def _write_reports(out: Path | None, report: dict, html_text: str | None) -> list:
    """report.json (and report.html) into ``out`` when given; returns the paths written."""
    if out is None:
        return []
    from pipeline.artifacts import atomic_write, format_json

    if out.exists() and not out.is_dir():
        raise KnitfabError(f"{out}: the output folder is a file; choose another -o")
    out.mkdir(parents=True, exist_ok=True)
    written = [atomic_write(out / "report.json", format_json(report))]
    if html_text is not None:
        written.append(atomic_write(out / "report.html", html_text))
    return written


def _check_print(args, path: Path) -> int:
    """``knitfab check yarn.bcc|print.3mf|print.stl``: the print's clearance report; 0 pass, 3 fail."""
    out = Path(args.output) if args.output else None
    try:
        if not path.is_file():
            raise KnitfabError(f"{path}: no such file")
        printer = get_printer(args.printer, yarn_diameter=args.yarn_diameter, gap=args.gap)
        if path.suffix.lower() == ".bcc":
            from knitfab.yarn import read_bcc
            from printprep.stage import PrintOptions, print_yarns

            curves, closed, _ = read_bcc(path.read_bytes(), source=str(path))
            options = PrintOptions(printer=printer.name, diameter=printer.yarn_diameter, gap=printer.gap)
            result = print_yarns(curves, closed, options, version=knitfab.__version__, source=str(path))
            report, html_text = result.report, result.html
        else:
            from printprep.report import solid_report_html
            from printprep.validate import check_solid, read_solid

            meshes = read_solid(path)
            report, listed = check_solid(meshes, printer, source=str(path), version=knitfab.__version__)
            html_text = solid_report_html(report, meshes, listed) if out is not None else None
        written = _write_reports(out, report, html_text)
    except KnitfabError as exc:
        return _error(exc, args.debug)
    m = report["measured_min_gap_mm"]
    kind = "yarn file" if path.suffix.lower() == ".bcc" else "solid"
    print(f"{path}: {kind}, {report['yarns']} yarns, {report['triangles']:,} triangles; {printer.name}: yarn "
          f"{printer.yarn_diameter:g} mm, required gap {report['required_gap_mm']:g} mm")
    if "centreline" in m:
        print(f"  smallest gap {_gap(m['centreline'])} on the centrelines, {_gap(m['mesh'])} on the mesh, "
              f"{_gap(m['manifold_between_yarns'])} between yarns (manifold3d)")
    else:
        print(f"  smallest gap between yarns {_gap(m['mesh'])} on the mesh, {_gap(m['manifold_between_yarns'])} "
              f"(manifold3d); gaps within one yarn need its centreline (check the .bcc file)")
    for line in report["failures"]:
        print(f"  FAIL: {line}")
    if report["pass"]:
        print(f"  clearance ok: {'every yarn one watertight solid, ' if report['watertight'] else ''}no two yarns fuse, "
              f"every gap at least {report['required_gap_mm']:g} mm (within "
              f"{report['tolerance_mm'].get('mesh', 0):.3g} mm on the mesh)")
    for p in written:
        print(f"wrote {p}")
    return EXIT_OK if report["pass"] else EXIT_CHECK_FAILED


def _check(args) -> int:
    """``knitfab check FILE``: validate a stitchmesh.json, or a yarn file's clearance; 0 valid, 3 not, 1 unreadable."""
    path = Path(args.input)
    if path.suffix.lower() in (".bcc", ".stl", ".3mf"):
        return _check_print(args, path)
    if path.suffix.lower() != ".json":
        print(f"knitfab: error: {path}: knitfab check reads stitchmesh.json, yarn files (.bcc) and solids (.stl, "
              f".3mf), not {path.suffix or 'files without an extension'}", file=sys.stderr)
        return EXIT_ERROR
    try:
        from knitfab.stitchmesh import stitchmesh_from_json, validate_stitchmesh
        if not path.is_file():
            raise KnitfabError(f"{path}: no such file")
        report = validate_stitchmesh(stitchmesh_from_json(path, source=str(path)))
    except KnitfabError as exc:
        return _error(exc, args.debug)
    print(f"{path}: {report.summary()}")
    for line in report.violations:
        print(f"  {line}")
    if report.n_violations > len(report.violations):
        print(f"  ... and {report.n_violations - len(report.violations)} more")
    return EXIT_OK if report.ok else EXIT_CHECK_FAILED


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``knitfab`` (one subparser per command)."""
    parser = argparse.ArgumentParser(
        prog="knitfab",
        description="Turn a 3D surface into a knitted yarn model (Stitch Meshing, Wu et al. 2018). "
                    f"Stages so far: {', '.join(STAGE_NAMES)}.",
        epilog="exit codes: 0 done, 1 error (one line on stderr), 2 usage, 3 the result fails its clearance check")
    parser.add_argument("--version", action="version", version=f"knitfab {knitfab.__version__}")
    common = _common_options()
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    knit = commands.add_parser("knit", parents=[common], help="run the chain of stages on a mesh file",
                               description="Run the stages in order, up to --until (default: the last).")
    knit.add_argument("input", metavar="INPUT", help="mesh file: .obj, .off, .ply, .stl or .glb")
    knit.add_argument("-o", "--output", metavar="DIR", required=True, help="output folder")
    _until_option(knit)

    for i, stage in enumerate(STAGES):
        if i == 0:
            description = f"{stage.summary}; the same as knit --until {stage.name}."
            what = "mesh file: .obj, .off, .ply, .stl or .glb"
        else:
            previous = STAGES[i - 1]
            description = (f"{stage.summary}, from the {previous.name} stage's file "
                           f"({', '.join(previous.outputs)}); only this stage runs.")
            what = f"the {previous.name} stage's output ({previous.outputs[0]})"
        sub = commands.add_parser(stage.name, parents=[common], help=stage.summary, description=description)
        sub.add_argument("input", metavar="INPUT", help=what)
        sub.add_argument("-o", "--output", metavar="DIR", required=True, help="output folder")
        sub.set_defaults(until=stage.name, start=stage.name if i else None)

    glove = commands.add_parser(
        "glove", parents=[common], help="knit a glove that fits a hand scan",
        description="The glove workflow: clean the scan (a mesh, or a point cloud reconstructed with open3d), "
                    "cut it at the wrist (found automatically, or --cut-plane), enlarge it by --ease plus the "
                    "knit's own thickness as a level set of its signed distance, knit the enlarged surface "
                    "with the cuff as a course row, print it, and measure the fit to the hand. Writes what "
                    "knit writes, glove_surface.ply (the surface knitted) and the fit in run.json and the "
                    "report.")
    glove.add_argument("input", metavar="SCAN", help="hand scan: a mesh (.obj, .ply, .stl, .off) or a point "
                                                     "cloud (.ply without faces, .xyz, .pcd), in --units")
    glove.add_argument("-o", "--output", metavar="DIR", required=True, help="output folder")
    _until_option(glove)
    glove.add_argument("--ease", metavar="MM", type=_positive(float, zero=True), default=2.0,
                       help="clearance between the hand and the inside of the yarn, mm (default: %(default)s)")
    glove.add_argument("--cut-plane", metavar="X,Y,Z,NX,NY,NZ", type=_cut_plane, default=None,
                       help="cut the glove open at this plane (a point and a normal, mm, in the scan's frame "
                            "after --units / --scale-to), keeping the side the normal points to (default: "
                            "at the wrist, found automatically)")
    glove.add_argument("--grid", metavar="MM", type=_positive(float), default=None,
                       help="grid spacing of the level set that enlarges the hand, mm (default: a fifth of the "
                            "stitch, within 0.75-1.5 mm)")

    check = commands.add_parser("check", help="validate a stitchmesh.json, or the clearance of yarns or a solid",
                                description="Check a stitch mesh (stitchmesh.json) against every rule of "
                                            "SPEC.md and name each face or edge that breaks one; or validate "
                                            "the clearance of a yarn file (.bcc: swept at the yarn diameter, "
                                            "the same checks as the print stage) or of a solid (.3mf, .stl: "
                                            "watertight yarns, no fusion, the gap between every two yarns). "
                                            "Exit code 0 when valid, 3 when not.")
    check.add_argument("input", metavar="FILE", help="stitchmesh.json, a yarn file (.bcc) or a solid (.3mf, .stl)")
    check.add_argument("-o", "--output", metavar="DIR",
                       help="write report.json and report.html into this folder")
    _printer_flags(check, profile="printer profile for yarns and solids", limits="")
    check.add_argument("--debug", action="store_true", help="show tracebacks of errors")

    batch = commands.add_parser(
        "batch", parents=[common], help="knit many models, resumable, with a summary table",
        description="Run knit on every model: each in a process of its own, into OUTDIR/<model>/ (written "
                    "whole when the model finishes), with batch.json (how it ended) and knitfab.log (what it "
                    "printed) beside its files; then summary.csv and summary.html, one row per model. Run "
                    "the same command again to go on: a model already done with the same input and options "
                    "is skipped, a failed one is run again with --retry-failed. The options of knit apply "
                    "to every model.")
    batch.add_argument("inputs", metavar="DIR_OR_LIST", nargs="+",
                       help="a folder (its .obj, .off, .ply, .stl and .glb files), a mesh file, or a text file "
                            "listing one model path per line (relative to the list's folder; # comments)")
    batch.add_argument("-o", "--output", metavar="OUTDIR", required=True, help="output folder of the batch")
    _until_option(batch)
    batch.add_argument("--jobs", metavar="N", type=_positive(int), default=1,
                       help="models run at once on this machine (default: %(default)s)")
    batch.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run the models on the workers of this Dask distributed scheduler "
                            "(tcp://host:8786; needs knitfab[cluster] on every worker), instead of locally")
    batch.add_argument("--retry-failed", action="store_true",
                       help="run again the models whose earlier run in OUTDIR failed")
    batch.add_argument("--timeout", metavar="S", type=_positive(float), default=DEFAULT_TIMEOUT,
                       help="wall-clock limit of one model, seconds (default: %(default)s)")

    demo = commands.add_parser("demo", parents=[common], help="knit the built-in model (Spot the cow)",
                               description=f"Run knit on the model that ships with knitfab, scaled to "
                                           f"--scale-to {DEMO_SCALE_TO:g} unless --scale-to or --units is given.")
    demo.add_argument("-o", "--output", metavar="DIR", default=DEMO_OUTPUT,
                      help="output folder (default: ./%(default)s)")
    _until_option(demo)
    return parser


def _until_option(parser) -> None:
    """--until: the last stage of the chain to run."""
    parser.add_argument("--until", choices=STAGE_NAMES, default=STAGE_NAMES[-1],
                        help="last stage to run (default: %(default)s)")


def _printer_flags(parser, *, profile: str, limits: str) -> None:
    """--printer, --yarn-diameter and --gap (``limits``: what the help adds about the profile's minimums)."""
    parser.add_argument("--printer", choices=list(PRINTERS), default=DEFAULT_PRINTER,
                        help=f"{profile} (default: %(default)s)")
    parser.add_argument("--yarn-diameter", metavar="MM", type=_positive(float),
                        help=f"yarn diameter in mm (default: the printer's{limits})")
    parser.add_argument("--gap", metavar="MM", type=_positive(float),
                        help=f"clear gap between yarns in mm (default: the printer's{limits})")


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    size = common.add_argument_group("size")
    stitch = size.add_mutually_exclusive_group()
    stitch.add_argument("--stitch-size", metavar="MM", type=_positive(float),
                        help="stitch width in mm (default: 4 x (yarn diameter + gap) of the printer)")
    stitch.add_argument("--stitches", metavar="N", type=_positive(int),
                        help="target number of stitches over the model, instead of --stitch-size")
    size.add_argument("--units", choices=UNITS, default=None,
                      help="units of the input's coordinates (default: mm); a pure scale, the frame is kept")
    size.add_argument("--scale-to", metavar="MM", type=_positive(float),
                      help="scale about the origin so that the longest bounding-box side is MM")
    size.add_argument("--fill-holes", action="store_true",
                      help="close the holes of the input too small to knit round (open boundaries under 8 "
                           "stitches round, as in a scan with missing patches); larger openings stay rims")

    _printer_flags(common.add_argument_group("printer"), profile="printer profile",
                   limits="; not under its minimum")

    added: set = set()
    for stage in STAGES:
        group = common.add_argument_group(f"{stage.name} stage")
        add_option_flags(group, stage.options_type, dest_prefix=f"{stage.name}_", exclude=stage.derived,
                         shared=stage.shared, added=added)

    rest = common.add_argument_group("obstacle (relax stage)")
    rest.add_argument("--obstacle", metavar="FILE", type=lambda text: Path(text).expanduser().resolve(),
                      help="a closed mesh the relaxed yarn rests on and keeps out of (a body the knit is worn "
                           "on), in the input's units and frame: it is scaled as the input is")
    rest.add_argument("--obstacle-clearance", metavar="MM", type=_positive(float),
                      help="distance from the obstacle to the yarn's centrelines (default: half the yarn "
                           "diameter, the yarn's surface touching it)")

    run = common.add_argument_group("run")
    run.add_argument("--seed", metavar="N", type=_non_negative_int, default=None,
                     help="seed of every random choice; the same seed gives the same output on an idle machine "
                          "(default: 0, and while the print fails its check, or the yarn stage stops, for want of another "
                          f"stitch mesh, up to {SEED_TRIES - 1} seeds more)")
    talk = run.add_mutually_exclusive_group()
    talk.add_argument("-q", "--quiet", action="store_true", help="print errors only")
    talk.add_argument("-v", "--verbose", action="count", default=0, help="say more (-vv: debug detail)")
    run.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return common


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """The RunConfig of parsed arguments (the demo's input is the built-in model)."""
    if args.command == "demo":
        input_path = _demo_model()
        scale_to = args.scale_to if (args.scale_to is not None or args.units is not None) else DEMO_SCALE_TO
    else:
        input_path = Path(args.input)
        scale_to = args.scale_to
    printer = get_printer(args.printer, yarn_diameter=args.yarn_diameter, gap=args.gap)
    stage_options = {
        stage.name: options_from_args(stage.options_type, args, dest_prefix=f"{stage.name}_", shared=stage.shared)
        for stage in STAGES
    }
    return RunConfig(input_path=input_path, output_dir=Path(args.output), until=args.until,
                     units=args.units or "mm", scale_to=scale_to, printer=printer,
                     stitch_size=args.stitch_size, stitches=args.stitches,
                     seed=0 if args.seed is None else args.seed, seed_tries=SEED_TRIES if args.seed is None else 1,
                     stage_options=stage_options, start=getattr(args, "start", None),
                     fill_holes=getattr(args, "fill_holes", False), obstacle=getattr(args, "obstacle", None),
                     obstacle_clearance=getattr(args, "obstacle_clearance", None))


def _demo_model() -> Path:
    from importlib.resources import files
    return Path(str(files("knitfab") / "data" / "spot.obj"))


def _positive(kind, *, zero: bool = False):
    """An argparse type: a finite number of ``kind`` over 0 (``zero``: 0 or more)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (value >= 0 if zero else value > 0) or not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be {'0 or more' if zero else 'positive'}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def _cut_plane(text: str) -> tuple:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give six numbers X,Y,Z,NX,NY,NZ") from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: give six numbers X,Y,Z,NX,NY,NZ")
    if not any(values[3:]):
        raise argparse.ArgumentTypeError(f"{text!r}: the normal NX,NY,NZ must not be zero")
    return values


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {text}")
    return value


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno == logging.INFO else record.levelname.lower() + ": "
        return f"knitfab: {level}{record.getMessage()}"


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    for name in ("knitfab", "pipeline", "printprep"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level)
        logger.propagate = False


def _progress_display(quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None
    from pipeline.progress import TerminalProgress
    return TerminalProgress(sys.stderr)


def _close(progress) -> None:
    if progress is not None:
        progress.close()


if __name__ == "__main__":
    sys.exit(main())
