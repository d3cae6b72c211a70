"""The print stage: relaxed yarns in; watertight yarn solids, gap checks, STL, 3MF and a report out.

:func:`print_yarns` sweeps every yarn into a tube (:mod:`printprep.sweep`),
builds one solid per yarn with manifold3d (:mod:`printprep.solids`), checks
that no two yarns fuse (the union of all yarns has as many bodies as there
are yarns), measures the gaps two independent ways (:mod:`printprep.gaps`)
and writes the print files (:mod:`printprep.export`) and the clearance
validation report (:mod:`printprep.report`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from knitfab.errors import InvalidInputError
from printprep.printers import PrinterProfile, get_printer


@dataclass
class PrintOptions:
    """Options of the print stage.

    Attributes
    ----------
    chord_error : float
        Largest deviation in mm of the printed mesh from the exact tubes,
        summed over two neighbouring tubes, so that gaps measured on the mesh
        agree with the exact ones to within it (0: the printer's resolution).
    fusion_check : bool
        Union all yarns and count the bodies (the slowest check, but the
        one that proves no two yarns fuse).
    device : str
        warp device for the frames and the gap searches.
    printer : str
        Printer profile (set by the run from ``--printer``).
    diameter : float
        Yarn diameter, mm (set by the run).
    gap : float
        The gap the yarns were relaxed to, mm (set by the run).
    accept : callable, optional
        A further check of the print, set by a workflow (no flag): called with
        the vertices of every yarn solid, (n, 3) float; a line it returns is a
        failure of the report (the glove's: the yarn must not cut into the
        hand). run.json records its ``describe()``.
    """

    chord_error: float = 0.0
    fusion_check: bool = True
    device: str = "cpu"
    printer: str = "fdm-pla"
    diameter: float = 0.0
    gap: float = 0.0
    accept: object = field(default=None, repr=False, metadata={"flag": False})


@dataclass(frozen=True)
class PrintResult:
    """What the print stage made.

    Attributes
    ----------
    report : dict
        The report (report.json).
    stl, threemf : bytes
        print.stl and print.3mf.
    html : str
        report.html.
    solids : list of YarnSolid
    ok : bool
        The report passes.
    """

    report: dict
    stl: bytes
    threemf: bytes
    html: str
    solids: list = field(repr=False)
    ok: bool = False


def option_problem(options: PrintOptions) -> str | None:
    """What is wrong with the options, in one line naming the flag, or None."""
    import math

    if not (math.isfinite(options.chord_error) and options.chord_error >= 0):
        return (f"--chord-error {options.chord_error:g}: the chord error must be a length in mm, or 0 for the "
                f"printer's resolution")
    if options.chord_error > 0.5 * max(options.diameter, 0.0) > 0:
        return (f"--chord-error {options.chord_error:g}: the chord error must stay under half the yarn diameter "
                f"({options.diameter:g} mm)")
    return None


def profile_of(options: PrintOptions) -> PrinterProfile:
    """The printer profile of the options, with their diameter and gap."""
    return get_printer(options.printer, yarn_diameter=options.diameter or None, gap=options.gap or None)


def print_yarns(curves, closed, options: PrintOptions, *, progress=None, version: str = "",
                source: str = "", stitch_edges: dict | None = None, stage_seconds: dict | None = None) -> PrintResult:
    """Sweep, solidify, check and export yarns.

    Parameters
    ----------
    curves : list of (k, 3) float
        Yarn control points (uniform Catmull-Rom), mm.
    closed : (n,) bool
    options : PrintOptions
    progress : callable, optional
        ``progress(fraction, message)``.
    version : str
        knitfab's version, for the file metadata.
    source : str
        The input file, for the report.
    stitch_edges : dict, optional
        The stitch mesh's edge-length statistics (``mean``, ``histogram``) for the report.
    stage_seconds : dict, optional
        Seconds of the stages before, for the report.

    Returns
    -------
    PrintResult

    Raises
    ------
    InvalidInputError
        No yarns, or a yarn diameter under the printer's minimum.
    StageError
        manifold3d refused a mesh or a union.
    """
    from printprep.export import stl_bytes, threemf_bytes
    from printprep.gaps import centreline_gaps, mesh_gaps, thresholds
    from printprep.report import build_report, report_html
    from printprep.solids import build_solids, fused_components
    from printprep.sweep import SweepOptions, sweep

    profile = profile_of(options)
    if len(curves) == 0:
        raise InvalidInputError(f"{source or 'the yarn file'}: no yarns to print")
    problem = option_problem(options)
    if problem:
        raise InvalidInputError(problem)
    chord = options.chord_error or profile.resolution
    seconds: dict[str, float] = {}

    def say(start, span, message):
        if progress is not None:
            progress(start + span, message)

    t = time.perf_counter()
    say(0.0, 0.0, "sweeping the tubes")
    sw = sweep(curves, closed, SweepOptions(profile.yarn_diameter, chord, options.device))
    seconds["sweep"] = time.perf_counter() - t

    t = time.perf_counter()
    solids, manifolds = build_solids(sw, progress=lambda f, m: say(0.05, 0.4 * f, f"solids: {m}"))
    seconds["solids"] = time.perf_counter() - t

    t = time.perf_counter()
    fused, fused_groups = None, []
    if options.fusion_check:
        say(0.45, 0.0, "union of all yarns (fusion check)")
        fused, fused_groups = fused_components(
            manifolds, lambda face: np.searchsorted(sw.curve_offsets, face, side="right") - 1)
    seconds["union"] = time.perf_counter() - t

    t = time.perf_counter()
    say(0.65, 0.0, "gaps on the centrelines")
    limits = thresholds(profile.yarn_diameter, profile.gap, chord)
    centre = centreline_gaps(curves, sw.closed, profile.yarn_diameter, limits.centreline, limits.exclude,
                             search=2.0 * limits.required, device=options.device)
    say(0.7, 0.0, "gaps on the meshes")
    mesh = mesh_gaps(solids, sw, curves, limits.mesh, limits.exclude, search=limits.required,
                     manifolds=manifolds, device=options.device)
    seconds["checks"] = time.perf_counter() - t

    t = time.perf_counter()
    say(0.85, 0.0, "writing STL and 3MF")
    meshes = [(s.vertices, s.triangles) for s in solids]
    header = f"knitfab {version} print {profile.name} yarn {profile.yarn_diameter:g} mm"
    stl = stl_bytes(meshes, header)
    metadata = {"Application": f"knitfab {version}", "Title": "knitted print",
                "printer": profile.name, "process": profile.description,
                "yarn_diameter_mm": f"{profile.yarn_diameter:g}", "gap_mm": f"{profile.gap:g}",
                "yarns": str(len(solids))}
    threemf = threemf_bytes(meshes, metadata=metadata)
    seconds["export"] = time.perf_counter() - t

    report = build_report(sw, solids, fused, centre, mesh, profile, fused_groups=fused_groups, chord=chord,
                          tolerance=limits.required - limits.centreline,
                          seconds=seconds, stage_seconds=stage_seconds, source=source, version=version,
                          stitch_edges=stitch_edges, file_sizes={"print.stl": len(stl), "print.3mf": len(threemf)})
    if options.accept is not None:
        say(0.9, 0.0, "the workflow's own check")
        vertices = np.concatenate([np.asarray(x.vertices) for x in solids]) if solids else np.zeros((0, 3))
        failure = options.accept(vertices)
        if failure:
            report["failures"].append(failure)
            report["pass"] = False
    say(0.95, 0.0, "report")
    html = report_html(report, sw, solids, centre, mesh)
    return PrintResult(report, stl, threemf, html, solids, bool(report["pass"]))
