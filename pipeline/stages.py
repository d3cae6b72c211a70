"""The stage registry: the stages that exist, in pipeline order.

Each :class:`Stage` names its options dataclass (the command-line flags are
generated from it), the fields the run derives itself, its output files and
the function that computes them. Stage functions compute; the runner writes
the files they return (atomically) and keeps the books in run.json. Only
stages listed here can be asked for (``--until``) or get a subcommand.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from knitfab.errors import InvalidInputError, KnitfabError, StageError
from knitfab.mesh import PolyMesh
from knitfab.remesh.options import RemeshOptions
from knitfab.stitchmesh.stage import StitchMeshOptions
from knitfab.yarn.simulate import RelaxYarnOptions
from knitfab.yarn.stage import LayoutSurface, YarnOptions
from pipeline.artifacts import format_json, format_obj
from pipeline.config import StitchPlan
from printprep.stage import PrintOptions


@dataclass
class StageContext:
    """What a stage function gets.

    Attributes
    ----------
    loaded : LoadedInput
        The input model (mm) and its components.
    options : dataclass
        The stage's options, derived fields filled in.
    seed : int
        The run's seed.
    progress : callable or None
        ``progress(fraction, message)`` for this stage, fraction in [0, 1].
    results : dict
        Values of the stages that ran before, by stage name.
    version : str
        knitfab's version, for file headers.
    stats : dict
        run.json statistics of the stages before, by stage name.
    seconds : dict
        Seconds of the steps before (``load`` and each stage).
    """

    loaded: object
    options: object
    seed: int
    progress: Callable[[float, str], None] | None
    results: dict
    version: str
    stats: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)


@dataclass
class StageOutput:
    """What a stage function returns.

    Attributes
    ----------
    value : object
        The in-memory result, for the stages after it.
    files : dict
        Output file name -> contents (str or bytes).
    counts : dict
        Counts for run.json (``vertices``, ``faces``, ...).
    stats : object
        JSON-serialisable details for run.json (per component).
    """

    value: object
    files: dict
    counts: dict
    stats: object


@dataclass(frozen=True)
class Stage:
    """One pipeline stage.

    Attributes
    ----------
    name : str
        Stage name (subcommand, ``--until`` value, run.json key).
    summary : str
        One line for ``--help``.
    options_type : type
        Its options dataclass.
    derived : tuple of str
        Option fields the run sets (no flag is generated for them).
    outputs : tuple of str
        Names of the files it writes into the output folder.
    derive : callable
        ``derive(options, plan) -> options`` fills in the derived fields.
    run : callable
        ``run(context) -> StageOutput``.
    shared : tuple of str
        Option fields that are one flag for every stage that has them
        (``--device``).
    """

    name: str
    summary: str
    options_type: type
    derived: tuple[str, ...]
    outputs: tuple[str, ...]
    derive: Callable[[object, StitchPlan], object]
    run: Callable[[StageContext], StageOutput]
    shared: tuple[str, ...] = ()


def _remesh_target(options: RemeshOptions, plan: StitchPlan) -> RemeshOptions:
    # every remesh face becomes 2 x 2 stitches
    return replace(options, target_edge=2.0 * plan.stitch_size)


def _run_remesh(context: StageContext) -> StageOutput:
    """Remesh each component on its own and concatenate the results."""
    import knitfab.remesh  # looked up at call time, so tests can substitute it

    components = context.loaded.components
    weights = np.array([c.n_faces for c in components], dtype=np.float64)
    starts = np.r_[0.0, np.cumsum(weights)[:-1]] / weights.sum()
    meshes, stats = [], []
    for i, component in enumerate(components):
        label = f"component {i + 1} of {len(components)}"
        progress = None
        if context.progress is not None:
            def progress(fraction, message, _start=starts[i], _span=weights[i] / weights.sum(), _label=label):
                context.progress(_start + _span * min(max(float(fraction), 0.0), 1.0), f"{_label}: {message}")
        try:
            result = knitfab.remesh.remesh(component, context.options, seed=context.seed, progress=progress)
        except StageError as exc:
            raise exc.with_context(f"{label}: {exc.detail}", source=str(context.loaded.path)) from exc
        except KnitfabError:
            raise
        except Exception as exc:  # a bug in the remesher: still one line, the traceback with --debug
            raise StageError("remesh", f"{label}: unexpected {type(exc).__name__}: {exc} (this is a bug; "
                                       f"please report it with the output of --debug)",
                             source=str(context.loaded.path)) from exc
        _check_remesh_result(result.mesh, label, str(context.loaded.path))
        meshes.append(result.mesh)
        stats.append(dict(result.stats))
    mesh = concatenate(meshes)
    sizes = mesh.face_sizes()
    counts = {"vertices": mesh.n_vertices, "faces": mesh.n_faces,
              "triangles": int(np.sum(sizes == 3)), "quads": int(np.sum(sizes == 4))}
    header = [f"knitfab {context.version} remesh.obj: quad-dominant remesh (triangles and quads), units mm",
              f"{counts['vertices']} vertices, {counts['faces']} faces ({counts['quads']} quads, "
              f"{counts['triangles']} triangles), {len(components)} component{'s' if len(components) != 1 else ''}, "
              f"target edge {context.options.target_edge:.6g} mm"]
    return StageOutput(mesh, {"remesh.obj": format_obj(mesh, header)}, counts, stats)


def _check_remesh_result(mesh: PolyMesh, label: str, source: str) -> None:
    """Hold the remesher to its contract: a non-empty mesh of triangles and quads."""
    if mesh.n_faces == 0:
        raise StageError("remesh", f"{label}: the remesher returned no faces", source=source)
    sizes = mesh.face_sizes()
    other = (sizes != 3) & (sizes != 4)
    if other.any():
        raise StageError("remesh", f"{label}: the remesher returned {int(other.sum())} faces that are neither "
                                   f"triangles nor quads (e.g. one with {int(sizes[other][0])} corners)",
                         source=source)
    if not np.all(np.isfinite(mesh.vertices)):
        raise StageError("remesh", f"{label}: the remesher returned NaN or infinite positions", source=source)


def concatenate(meshes: list[PolyMesh]) -> PolyMesh:
    """One PolyMesh holding ``meshes`` one after another (indices shifted)."""
    vertex_start = np.cumsum([0] + [m.n_vertices for m in meshes])
    corner_start = np.cumsum([0] + [len(m.face_vertices) for m in meshes])
    vertices = np.concatenate([m.vertices for m in meshes])
    corners = np.concatenate([m.face_vertices + vertex_start[i] for i, m in enumerate(meshes)])
    offsets = np.concatenate([[0]] + [m.face_offsets[1:] + corner_start[i] for i, m in enumerate(meshes)])
    return PolyMesh(vertices, offsets, corners)


def _keep(options, plan: StitchPlan):
    return options


def _stage_input_polygons(context: StageContext) -> PolyMesh:
    """The triangle/quad mesh a stage run on its own reads (e.g. ``knitfab stitchmesh remesh.obj``)."""
    raw = context.loaded.polygons
    source = str(context.loaded.path)
    sizes = raw.face_sizes()
    other = (sizes != 3) & (sizes != 4)
    if other.any():
        raise InvalidInputError(f"{source}: {int(other.sum())} faces are neither triangles nor quads (e.g. face "
                                f"{int(np.flatnonzero(other)[0]) + 1} with {int(sizes[other][0])} corners); "
                                f"knitfab stitchmesh needs a quad-dominant mesh such as remesh.obj "
                                f"(run knitfab knit to remesh first)")
    used = np.unique(raw.face_vertices)
    remap = np.full(raw.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return PolyMesh(raw.vertices[used], raw.face_offsets, remap[raw.face_vertices])


def _guarded(stage: str, context: StageContext, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with its errors as one line naming the input: a stage's own error gets the
    file; anything unexpected becomes a StageError that asks for a report (traceback with --debug)."""
    source = str(context.loaded.path)
    try:
        return fn(*args, **kwargs)
    except StageError as exc:
        raise exc.with_context(source=source) from exc
    except KnitfabError:
        raise
    except Exception as exc:
        raise StageError(stage, f"unexpected {type(exc).__name__}: {exc} (this is a bug; please report it with "
                                f"the output of --debug)", source=source) from exc


def _run_stitchmesh(context: StageContext) -> StageOutput:
    from knitfab.stitchmesh import stitchmesh_to_json, stitchmesh_to_obj
    from knitfab.stitchmesh.stage import stitch_mesh

    mesh = context.results.get("remesh")
    if mesh is None:
        mesh = _stage_input_polygons(context)
    result = _guarded("stitchmesh", context, stitch_mesh, mesh, context.options, progress=context.progress)
    sm = result.stitch_mesh
    c = result.report.counts
    label_stats = result.stats["label"]["halfedge"]
    direction = result.stats["direction"]
    counts = {"faces": sm.n_faces, "knit": c["knit"], "increase": c["increase"], "decrease": c["decrease"],
              "row_end": c["row_end"], "yarns": c["yarns"], "closed_yarns": c["closed_yarns"],
              "open_yarns": c["open_yarns"], "wale_mismatches": direction["mismatches"],
              "wale_mismatch_percent": direction["mismatch_percent"],
              "disagreements": label_stats["disagreements"], "labelling_optimal": label_stats["optimal"]}
    header = [f"knitfab {context.version} stitchmesh.obj: stitch mesh, units mm, one group per stitch type",
              result.report.summary()]
    files = {"stitchmesh.json": stitchmesh_to_json(sm), "stitchmesh.obj": stitchmesh_to_obj(sm, header)}
    return StageOutput(sm, files, counts, result.stats)


def _yarn_diameter(options: YarnOptions, plan: StitchPlan) -> YarnOptions:
    return replace(options, diameter=plan.yarn_diameter, stitch_size=plan.stitch_size, stitches=plan.stitches,
                   gap=plan.gap)


def _run_yarn(context: StageContext) -> StageOutput:
    from knitfab.yarn import write_bcc
    from knitfab.yarn.stage import yarn_curves

    sm = context.results.get("stitchmesh")
    surface = context.loaded.mesh
    if context.options.layout_surface is LayoutSurface.STITCHMESH:
        surface = None   # relaxed on, and laid out over, the stitch mesh itself
    if sm is None:   # the stage on its own: the runner has made sure the input is a stitch mesh
        sm = context.loaded.stitch_mesh
        surface = None   # the stitch mesh is all there is of the surface
    result = _guarded("yarn", context, yarn_curves, sm, surface, context.options, progress=context.progress)
    model = result.model
    st = result.stats
    sep = st["separation"]
    counts = {"stitches": sm.n_faces, "curves": model.n_curves, "closed": int(model.closed.sum()),
              "open": int((~model.closed).sum()), "control_points": model.n_points,
              "diameter_mm": context.options.diameter, "layout_diameter_mm": round(st["layout_diameter_mm"], 4),
              "cv_before": round(st["relaxation"]["before"]["cv"], 4),
              "cv_after": round(st["relaxation"]["after"]["cv"], 4),
              "folded_faces_before": st["relaxation"]["folded"]["before"],
              "folded_faces_after": st["relaxation"]["folded"]["after"],
              "min_separation_over_diameter": sep["min_over_diameter"],
              "loops_caught": st["topology"]["caught"], "loops": st["topology"]["loops"],
              "loops_caught_by_one_leg": st["topology"]["one_leg"]}
    text = f"knitfab {context.version}"[:40]
    files = {"yarn_initial.bcc": write_bcc(model.curves, model.closed, text=text)}
    return StageOutput(model, files, counts, st)


def _printer_yarn(options: RelaxYarnOptions, plan: StitchPlan) -> RelaxYarnOptions:
    return replace(options, diameter=plan.yarn_diameter, gap=plan.gap)


def _run_relax(context: StageContext) -> StageOutput:
    from knitfab.yarn import polylines_obj, write_bcc
    from knitfab.yarn.simulate import relax_model

    model = context.results.get("yarn")
    if model is None:   # the stage on its own: the runner has made sure the input is a yarn file
        model = context.loaded.yarn
    o = context.options
    relaxed, st = _guarded("relax", context, relax_model, model, o, progress=context.progress)
    sep, solver = st["separation"], st["solver"]
    top, cross = st["topology"], st["crossings"]
    counts = {"curves": relaxed.n_curves, "control_points": relaxed.n_points, "diameter_mm": o.diameter,
              "gap_mm": o.gap, "contact_distance_mm": st["contact_distance_mm"],
              "iterations": solver["iterations"], "converged": solver["converged"], "stopped": solver["stopped"],
              "min_separation_over_contact": sep["min_over_contact"],
              "clearance_ok": sep["ok"],
              "held_points": solver["held_points"], "length_change_percent": solver["length_change_percent"],
              "topology_ok": None if top is None else top["ok"],
              "no_pass_through": solver["no_pass_through"],
              "crossings_checked": None if cross is None else cross["crossings"],
              "crossings_changed": None if cross is None else cross["changed"],
              "crossings_rolled": None if cross is None else cross["rolled"]}
    text = f"knitfab {context.version} relaxed"[:40]
    header = [f"knitfab {context.version} yarn.obj: yarn centrelines after yarn-level relaxation, units mm",
              f"{relaxed.n_curves} curves ({int(relaxed.closed.sum())} closed), {relaxed.n_points} control "
              f"points, yarn diameter {o.diameter:g} mm, contact distance {st['contact_distance_mm']:g} mm"]
    files = {"yarn.bcc": write_bcc(relaxed.curves, relaxed.closed, text=text),
             "yarn.obj": polylines_obj(relaxed.curves, relaxed.closed, header)}
    return StageOutput(relaxed, files, counts, st)


def _printer_print(options: PrintOptions, plan: StitchPlan) -> PrintOptions:
    return replace(options, printer=plan.printer, diameter=plan.yarn_diameter, gap=plan.gap)


def _run_print(context: StageContext) -> StageOutput:
    from printprep.stage import print_yarns

    model = context.results.get("relax")
    if model is None:   # the stage on its own: the runner has made sure the input is a yarn file
        model = context.loaded.yarn
    relaxation = (context.stats.get("yarn") or {}).get("relaxation")
    edges = None if not relaxation else {k: relaxation[k] for k in ("before", "after") if k in relaxation}
    result = _guarded("print", context, print_yarns, model.curves, model.closed, context.options,
                      progress=context.progress, version=context.version, source=str(context.loaded.path),
                      stitch_edges=edges, stage_seconds=context.seconds)
    r = result.report
    m = r["measured_min_gap_mm"]
    counts = {"yarns": r["yarns"], "triangles": r["triangles"], "pass": r["pass"], "watertight": r["watertight"],
              "fusion_bodies": r["fusion"]["bodies"], "required_gap_mm": r["required_gap_mm"],
              "tolerance_centreline_mm": r["tolerance_mm"]["centreline"],
              "tolerance_mesh_mm": r["tolerance_mm"]["mesh"],
              "min_gap_centreline_mm": m["centreline"], "min_gap_mesh_mm": m["mesh"],
              "min_gap_manifold_mm": m["manifold_between_yarns"],
              "violations_centreline": r["violations"]["centreline"]["count"],
              "violations_mesh": r["violations"]["mesh"]["count"],
              "volume_mm3": r["volume_mm3"], "stl_bytes": len(result.stl), "threemf_bytes": len(result.threemf),
              "sides": r["sweep"]["sides"], "chord_error_mm": r["sweep"]["chord_error_mm"]}
    files = {"print.stl": result.stl, "print.3mf": result.threemf, "report.json": format_json(r),
             "report.html": result.html}
    stats = {"seconds": r["seconds"], "sweep": r["sweep"], "failures": r["failures"], "fusion": r["fusion"]}
    if not r["pass"] and context.results.get("yarn") is not None:
        # from a model: is it thinner than the knit where the yarns come too close?
        from knitfab.yarn.stage import narrow_places, stitch_length, thin_places

        # the places the check names: on both measures, and where yarns touch themselves
        places = [v["position_mm"] for measure in ("centreline", "mesh") for v in r["violations"][measure]["listed"]]
        places += [y["touches_itself_at_mm"] for y in r["per_yarn"] if y.get("touches_itself_at_mm") is not None]
        closest = (r.get("closest") or {}).get("centreline") or {}
        if closest.get("position_mm") is not None:
            places.append(closest["position_mm"])
        places = list({tuple(p): p for p in places}.values())
        # the yarn reaches as far to either side as the diameter the yarn stage laid it out for
        laid = (context.stats.get("yarn") or {}).get("layout_diameter_mm")
        thin = thin_places(context.loaded.mesh, places, context.options.diameter, laid=laid) if places else None
        if thin is not None and 2 * thin["thin_places"] >= thin["places"]:
            stats["thin"] = thin
        elif places:
            # or too narrow round for the stitch, where the stitch mesh folds
            remeshed = context.stats.get("remesh") or [{}]
            stitch = 0.5 * remeshed[0].get("target_edge", 0.0)   # the remesh's faces are 2 x 2 stitches
            if not stitch > 0:
                stitch = stitch_length(context.results.get("stitchmesh") or context.loaded.stitch_mesh)
            narrow = narrow_places(context.loaded.mesh, places, stitch)
            if narrow is not None and 2 * narrow["narrow_places"] >= narrow["places"]:
                stats["narrow"] = narrow
    return StageOutput(result, files, counts, stats)


STAGES: tuple[Stage, ...] = (
    Stage(name="remesh",
          summary="field-aligned quad-dominant remesh of the input (remesh.obj)",
          options_type=RemeshOptions, derived=("target_edge",), outputs=("remesh.obj",),
          derive=_remesh_target, run=_run_remesh),
    Stage(name="stitchmesh",
          summary="course/wale labels, knitting directions and the stitch mesh (stitchmesh.json, stitchmesh.obj)",
          options_type=StitchMeshOptions, derived=(), outputs=("stitchmesh.json", "stitchmesh.obj"),
          derive=_keep, run=_run_stitchmesh),
    Stage(name="yarn",
          summary="mesh-based relaxation and yarn curves of every stitch (yarn_initial.bcc)",
          options_type=YarnOptions, derived=("diameter", "stitch_size", "stitches", "gap"),
          outputs=("yarn_initial.bcc",),
          derive=_yarn_diameter, run=_run_yarn, shared=("device",)),
    Stage(name="relax",
          summary="yarn-level relaxation to the printer's clearance, keeping the knit (yarn.bcc, yarn.obj)",
          options_type=RelaxYarnOptions, derived=("diameter", "gap"), outputs=("yarn.bcc", "yarn.obj"),
          derive=_printer_yarn, run=_run_relax, shared=("device",)),
    Stage(name="print",
          summary="tubes, watertight yarn solids, gap checks, print files and a clearance report (print.stl, "
                  "print.3mf, report.json, report.html)",
          options_type=PrintOptions, derived=("printer", "diameter", "gap"),
          outputs=("print.stl", "print.3mf", "report.json", "report.html"),
          derive=_printer_print, run=_run_print, shared=("device",)),
)

STAGE_NAMES: tuple[str, ...] = tuple(s.name for s in STAGES)


def stages_until(name: str, start: str | None = None) -> tuple[Stage, ...]:
    """The stages from ``start`` (default: the first) up to and including ``name``."""
    first = STAGE_NAMES.index(start) if start else 0
    return STAGES[first:STAGE_NAMES.index(name) + 1]
