"""Run the stages of a :class:`~pipeline.config.RunConfig` and keep the books.

Load and validate the input, choose the stitch size, run each stage up to
``config.until`` (the remesh stage remeshes each component on its own), write
each stage's files atomically into the output folder and finish with
``run.json`` (docs/formats.md). A run that fails before writing anything
leaves the output folder as it was; one that fails after a stage wrote its
files records the failure in ``run.json``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import platform
import time
from dataclasses import dataclass
from enum import Enum
from importlib import metadata
from pathlib import Path

import numpy as np

import knitfab
from knitfab.errors import InvalidInputError, KnitfabError, StageError
from knitfab.rounding import round_up_to
from knitfab.yarn.stage import MAX_DIAMETER_PER_STITCH
from pipeline.artifacts import atomic_write, format_json
from pipeline.config import MIN_STITCHES_PER_COMPONENT as MIN_STITCHES
from pipeline.config import RunConfig, StitchPlan, plan_stitches
from pipeline.loading import load_mesh
from pipeline.stages import STAGE_NAMES, StageContext, stages_until

log = logging.getLogger(__name__)

RUN_FILE = "run.json"


@dataclass(frozen=True)
class RunSummary:
    """What a finished run produced.

    Attributes
    ----------
    output_dir : Path
        The output folder.
    outputs : tuple of Path
        Files written, run.json last.
    info : dict
        The contents of run.json.
    """

    output_dir: Path
    outputs: tuple[Path, ...]
    info: dict


def run(config: RunConfig, *, progress=None, command: list[str] | None = None) -> RunSummary:
    """Run the pipeline up to ``config.until``.

    Parameters
    ----------
    config : RunConfig
        What to run.
    progress : callable, optional
        ``progress(fraction, message)``, fraction in [0, 1] within each stage;
        messages start with the stage name.
    command : list of str, optional
        The command line, recorded in run.json.

    Returns
    -------
    RunSummary

    Raises
    ------
    InvalidInputError
        Bad input file or options (nothing is written).
    StageError
        A stage failed.
    """
    started = time.perf_counter()
    stages = stages_until(config.until, config.start)
    seconds: dict[str, float] = {}

    t = time.perf_counter()
    loaded = load_mesh(config.input_path, units=config.units, scale_to=config.scale_to)
    seconds["load"] = time.perf_counter() - t
    source = str(loaded.path)
    for warning in loaded.warnings:
        log.warning("%s: %s", source, warning)
    lo, hi = loaded.mesh.vertices.min(axis=0), loaded.mesh.vertices.max(axis=0)
    _check_input_kind(stages[0].name, loaded, source)
    if loaded.yarn is not None:  # a yarn file: no stitches to size
        plan = StitchPlan(0.0, "the yarn file")
    elif stages[0].name == STAGE_NAMES[0]:
        plan = plan_stitches(config, loaded.components, source=source, extent=float(np.max(hi - lo)))
    elif loaded.stitch_mesh is not None:  # a stitch mesh: its edges are one stitch
        from knitfab.metrics import edge_length_stats
        plan = StitchPlan(edge_length_stats(loaded.polygons)["mean"], "the stitch mesh's mean edge length")
    else:  # a later stage on its own: the input is the previous stage's mesh, its edges are two stitches
        from knitfab.metrics import edge_length_stats
        plan = StitchPlan(0.5 * edge_length_stats(loaded.mesh)["mean"], "half the input's mean edge length")
    plan = dataclasses.replace(plan, yarn_diameter=config.printer.yarn_diameter, gap=config.printer.gap,
                               printer=config.printer.name)
    holes = None
    if stages[0].name == STAGE_NAMES[0] and loaded.stitch_mesh is None and loaded.yarn is None:
        loaded, holes = _prepare_surface(loaded, plan, config.fill_holes, source)
    log.info("%s: %d components, stitch size %.4g mm (%s)", source, len(loaded.components),
             plan.stitch_size, plan.source)
    _check_output_dir(config.output_dir, loaded.path, [name for s in stages for name in s.outputs])
    if any(s.name == "yarn" for s in stages):
        _check_yarn_fits(plan, source, config, float(np.max(hi - lo)))
    for stage in stages:
        _check_device(stage.name, config.stage_options.get(stage.name))
    if config.obstacle is not None:
        config = _with_obstacle(config, stages, loaded.scale, source)
    if any(s.name == "relax" for s in stages) and config.stage_options.get("relax") is not None:
        from knitfab.yarn.simulate import option_problem

        problem = option_problem(config.stage_options["relax"])
        if problem:
            raise InvalidInputError(problem)
    if any(s.name == "print" for s in stages) and config.stage_options.get("print") is not None:
        from printprep.stage import option_problem as print_problem

        problem = print_problem(dataclasses.replace(config.stage_options["print"],
                                                    diameter=config.printer.yarn_diameter))
        if problem:
            raise InvalidInputError(problem)

    info = {
        "format": "knitfab-run",
        "version": 1,
        "status": "running",
        "command": command,
        "versions": _versions(),
        "input": {
            "path": str(loaded.path.resolve()), "format": loaded.format.value, "file_size": loaded.file_size,
            "sha256": loaded.sha256, "units": loaded.units.value, "scale_to": loaded.scale_to,
            "scale": loaded.scale, "file_vertices": loaded.file_vertices, "file_faces": loaded.file_faces,
        },
        "parameters": {
            "until": config.until, "start": config.start or stages[0].name, "stages": [s.name for s in stages],
            "printer": _plain(config.printer), "stitch_size": plan.stitch_size,
            "stitch_size_source": plan.source, "stitches": config.stitches, "seed": config.seed,
        },
        "seconds": seconds,
        "counts": {"input": {
            "vertices": loaded.mesh.n_vertices, "faces": loaded.mesh.n_faces,
            "components": len(loaded.components), "debris_dropped": len(plan.debris),
            **({} if holes is None else holes),
            "area_mm2": loaded.mesh.area(),
            "bounding_box_mm": (hi - lo).tolist(),
        }},
        "warnings": list(loaded.warnings),
        "stats": {},
        "outputs": [],
    }
    written: list[Path] = []
    results: dict = {}

    def run_stage(stage, options, done: dict, label: str = "", seed: int = config.seed) -> tuple:
        """Run one stage after the stages in ``done`` (name -> (options, output, seconds)); returns
        (options, output, seconds). Writes nothing."""
        stage_progress = None
        if progress is not None:
            def stage_progress(fraction, message, _name=stage.name + label):
                progress(fraction, f"{_name}: {message}")
        before = {name: out.value for name, (_, out, _) in done.items()}
        stats = {name: out.stats for name, (_, out, _) in done.items()}
        so_far = {**seconds, **{name: sec for name, (_, _, sec) in done.items()}}
        t = time.perf_counter()
        output = stage.run(StageContext(loaded, options, seed, stage_progress, {**results, **before},
                                        knitfab.__version__, {**info["stats"], **stats}, so_far))
        return options, output, time.perf_counter() - t

    def keep(stage, options, output, elapsed) -> None:
        """Book a stage's result and write its files."""
        seconds[stage.name] = elapsed
        results[stage.name] = output.value
        info["parameters"][stage.name] = _plain(options)
        info["counts"][stage.name] = output.counts
        info["stats"][stage.name] = output.stats
        for name, data in output.files.items():
            path = _write(config.output_dir, name, data)
            if name not in info["outputs"]:   # a later seed's stitch mesh writes the file anew
                written.append(path)
                info["outputs"].append(name)
        log.info("%s: %s done in %.2f s", source, stage.name, elapsed)

    def derived(stage):
        return stage.derive(config.stage_options.get(stage.name) or stage.options_type(), plan)

    try:
        # the stages before the yarn stage run once per seed; from the yarn stage on, a run with
        # --layout-surface auto may lay the yarn out a second time (_attempts)
        first = next((k for k, s in enumerate(stages) if s.name == "yarn"), len(stages))
        for stage in stages[:first]:
            keep(stage, *run_stage(stage, derived(stage), {}))
        if first < len(stages):
            info["attempts"] = []
            seeds = config.seed_tries if first > 0 and stages[0].name == STAGE_NAMES[0] else 1
            stop = None   # the first seed's stop, while no seed has got through
            try:
                chosen = _attempts(stages[first:], derived, run_stage, info["attempts"], source,
                                   model=loaded.stitch_mesh is None, seed=config.seed)
            except StageError as exc:
                if not (exc.another_seed and seeds > 1):
                    raise
                chosen, stop = None, exc
            kept_seed = config.seed
            # another seed, another stitch mesh: while the check fails, or the yarn stage stops, for want
            # of one (_another_seed)
            for seed in range(config.seed + 1, config.seed + seeds):
                why = _another_seed(chosen, time.perf_counter() - started, stop)
                if why is None:
                    break
                log.info("%s: %s; remeshing with --seed %d", source, why, seed)
                tried = _seed_attempt(stages, first, derived, run_stage, info["attempts"], source, seed,
                                      model=loaded.stitch_mesh is None)
                if tried is not None and (chosen is None or _score(tried) > _score(chosen)):
                    chosen, kept_seed = tried, seed
            if chosen is None:
                tried = sorted({a["seed"] for a in info["attempts"]} - {config.seed})
                raise stop.with_context(stop.detail + (f" (--seed {' and '.join(map(str, tried))} stopped too)"
                                                       if tried else ""), source=stop.source)
            for entry in info["attempts"]:
                entry["kept"] = entry["kept"] and entry["seed"] == kept_seed
            if kept_seed != config.seed:
                for stage in stages[:first]:
                    keep(stage, *chosen[stage.name])
                info["parameters"]["seed"] = kept_seed
            for stage in stages[first:]:
                keep(stage, *chosen[stage.name])
            if len(info["attempts"]) < 2:
                del info["attempts"]
            elif seeds > 1:
                info["parameters"]["seeds_tried"] = sorted({a["seed"] for a in info["attempts"]})
    except BaseException as exc:
        if written:  # what was written must not pass for a complete run
            info["status"] = "failed"
            info["error"] = str(exc) or type(exc).__name__
            seconds["total"] = time.perf_counter() - started
            _write(config.output_dir, RUN_FILE, format_json(info))
        raise
    info["status"] = "ok"
    info["outputs"].append(RUN_FILE)
    seconds["total"] = time.perf_counter() - started
    written.append(_write(config.output_dir, RUN_FILE, format_json(info)))
    return RunSummary(config.output_dir, tuple(written), info)


def _attempts(stages, derived, run_stage, record: list, source: str, *, model: bool = True, seed: int = 0,
              base: dict | None = None) -> dict:
    """Run ``stages`` (the yarn stage and those after it) once per layout the yarn options allow: with
    ``auto``, over the model's surface and, should that fail (the yarn stage stops, or the last stage's
    check fails), once more over the stitch mesh itself (not when there is no ``model``: a stitch mesh
    given on its own is all there is of the surface). A layout over the model that follows its surface
    (``follow_surface``) and fails its check is first tried again on the stitch mesh's flat faces along
    the model's normals: lifting the yarn onto the surface can bring yarns together that the relaxation
    does not part (wingnut for sls-pa12). Returns the chosen attempt (stage name -> (options, output,
    seconds)): the first that passes, else the one that came closest (the larger smallest gap);
    ``record`` gets one entry per attempt. Re-raises the first attempt's error when every attempt
    stopped with one. Every stage runs with ``seed``; ``base``: the stages before the yarn stage, when
    not those the run kept (another seed's); the chosen attempt includes them."""
    from knitfab.yarn.stage import LayoutSurface

    yarn_options = derived(stages[0])
    wanted = yarn_options.layout_surface
    follow = yarn_options.follow_surface
    if wanted is LayoutSurface.AUTO:
        layouts = [(LayoutSurface.MODEL, follow), (LayoutSurface.STITCHMESH, follow)] if model else \
            [(LayoutSurface.STITCHMESH, follow)]
    else:
        layouts = [(wanted, follow)]
    base = base or {}
    best, best_score, first_error = None, None, None
    k = 0
    while k < len(layouts):
        surface, lifted = layouts[k]
        words = layout_words(surface.value, lifted)
        notes = ([f"seed {seed}"] if base else []) + ([f"again, over the {words}"] if k else [])
        label = f" ({', '.join(notes)})" if notes else ""
        done: dict = dict(base)
        t = time.perf_counter()
        entry = {"seed": seed, "layout_surface": surface.value, "follow_surface": lifted}
        try:
            for stage in stages:
                options = derived(stage)
                if stage.name == "yarn":
                    options = dataclasses.replace(options, layout_surface=surface, follow_surface=lifted)
                done[stage.name] = run_stage(stage, options, done, label, seed=seed)
        except StageError as exc:
            record.append({**entry, "outcome": "stopped", "error": str(exc),
                           "seconds": round(time.perf_counter() - t, 3), "kept": False})
            first_error = first_error or exc
            if k + 1 < len(layouts):
                log.info("%s; laying the yarn out again over the %s", exc, layout_words(layouts[k + 1][0].value,
                                                                                      layouts[k + 1][1]))
            k += 1
            continue
        passed, measure, gap = _outcome(done)
        record.append({**entry, "outcome": "passed" if passed else "check failed",
                       **({} if measure is None else {measure: gap}), "seconds": round(time.perf_counter() - t, 3),
                       "kept": False})
        score = _score(done)
        if best is None or score > best_score:
            best, best_score = done, score
        if passed:
            break
        if surface is LayoutSurface.MODEL and lifted and wanted is LayoutSurface.AUTO and measure is not None:
            layouts.insert(k + 1, (LayoutSurface.MODEL, False))
        if k + 1 < len(layouts):
            log.info("%s: with the yarn laid out over the %s, the check fails; laying it out again over the %s",
                     source, words, layout_words(layouts[k + 1][0].value, layouts[k + 1][1]))
        k += 1
    if best is None:
        raise first_error
    chosen = best["yarn"][0]
    for entry in record:
        if entry["seed"] == seed:
            entry["kept"] = (entry["layout_surface"] == chosen.layout_surface.value
                             and entry["follow_surface"] == chosen.follow_surface and entry["outcome"] != "stopped")
    if len(record) > 1:
        log.info("%s: kept the yarn laid out over the %s", source,
                 layout_words(chosen.layout_surface.value, chosen.follow_surface))
    return best


#: no other seed is tried once a run has taken this long (s): each seed costs about as much again
SEED_RETRY_SECONDS = 600.0


def _score(done: dict) -> tuple:
    """How good an attempt's result is: passed first, then the larger figure of :func:`_outcome`."""
    passed, _, gap = _outcome(done)
    return passed, -np.inf if gap is None else gap


def _another_seed(chosen: dict | None, elapsed: float, stop=None) -> str | None:
    """Why another seed (another stitch mesh) may clear what ``chosen`` failed, or, with no attempt
    chosen yet, get past ``stop`` (the first seed's StageError, one whose ``another_seed`` is set);
    None when it passed, when its check finds the model thinner than the knit where the yarns come
    too close (no stitch mesh helps), or when the run has already taken :data:`SEED_RETRY_SECONDS`.
    A part too narrow round for the stitch is tried again: some stitch meshes fold less there
    (elephant at the defaults: 4.2 stitches round its legs, the check fails with --seed 0 and 1,
    passes with 2)."""
    if elapsed > SEED_RETRY_SECONDS:
        return None
    if chosen is None:
        return f"the {stop.stage} stage stops on this stitch mesh"
    passed, _, gap = _outcome(chosen)
    if passed:
        return None
    if "print" in chosen:
        if chosen["print"][1].stats.get("thin"):
            return None
        return f"the print fails its check (smallest gap {gap:.3f} mm)"
    return f"the relaxation's clearance check fails (closest pair {gap:.3f} x the contact distance)"


def _seed_attempt(stages, first: int, derived, run_stage, record: list, source: str, seed: int, *,
                  model: bool) -> dict | None:
    """``stages`` again with ``seed``: those before the yarn stage (index ``first``) once, then the
    layouts of :func:`_attempts`. Returns the chosen attempt, every stage in it; None when a stage
    stopped (``record`` says so)."""
    t = time.perf_counter()
    base: dict = {}
    try:
        for stage in stages[:first]:
            base[stage.name] = run_stage(stage, derived(stage), base, f" (seed {seed})", seed=seed)
        return _attempts(stages[first:], derived, run_stage, record, source, model=model, seed=seed, base=base)
    except StageError as exc:
        if not any(entry["seed"] == seed for entry in record):   # stopped before the yarn stage
            record.append({"seed": seed, "layout_surface": None, "outcome": "stopped", "error": str(exc),
                           "seconds": round(time.perf_counter() - t, 3), "kept": False})
        log.info("%s: with --seed %d: %s", source, seed, exc)
        return None


#: what each layout surface is called in messages ("laid out over the ...")
SURFACE_WORDS = {"model": "model's surface", "stitchmesh": "stitch mesh itself"}


def layout_words(surface: str, follow_surface: bool = True) -> str:
    """What a layout is called in messages ("laid out over the ..."): its surface's words, or, over the
    model without following its surface, the stitch mesh's flat faces along the model's normals."""
    if surface == "model" and not follow_surface:
        return "stitch mesh's flat faces along the model's normals"
    return SURFACE_WORDS[surface]


def _outcome(done: dict) -> tuple[bool, str | None, float | None]:
    """Whether an attempt's last check passes, what measures how close it came and that figure: the
    print's smallest centreline gap (mm), else the relaxation's closest pair (share of the contact
    distance; None when at least 1); (True, None, None) when the attempt ends with the yarn stage."""
    if "print" in done:
        c = done["print"][1].counts
        return bool(c["pass"]), "min_gap_centreline_mm", c["min_gap_centreline_mm"]
    if "relax" in done:
        c = done["relax"][1].counts
        return bool(c["clearance_ok"]), "min_separation_over_contact", c["min_separation_over_contact"]
    return True, None, None


#: a hole under this many stitches round cannot be knitted as a rim of its own: a warning, or --fill-holes
SMALL_HOLE_STITCHES = 8


def _prepare_surface(loaded, plan: StitchPlan, fill: bool, source: str):
    """The surface the stages knit: debris dropped, small holes filled (``fill``) or named in a warning.

    Returns ``(loaded, figures)``: ``loaded`` with its components, mesh and
    warnings updated (each warning also logged), and the holes' figures for
    run.json.
    """
    from knitfab import topology
    from knitfab.geometry import loop_length
    from knitfab.validate import clean_and_validate, fill_holes
    from pipeline.stages import concatenate

    warnings = []
    components = list(loaded.components)
    if plan.debris:
        warnings.append(_debris_warning(components, plan))
        components = [c for i, c in enumerate(components) if i not in plan.debris]
    limit = SMALL_HOLE_STITCHES * plan.stitch_size
    perimeters, small, filled = [], [], 0
    for k, part in enumerate(components):
        loops = topology.boundary_loops(part)
        lengths = [loop_length(part.vertices[loop]) for loop in loops]
        perimeters += lengths
        tiny = [i for i, length in enumerate(lengths) if length < limit]
        small += [(lengths[i], part.vertices[loops[i]].mean(axis=0)) for i in tiny]
        if fill and tiny:
            capped, _ = fill_holes(part, [loops[i] for i in tiny])
            components[k], _ = clean_and_validate(capped.vertices, capped.faces, source=source)
            filled += len(tiny)
    if small:
        n = len(small)
        length, centre = min(small, key=lambda x: x[0])
        holes = (f"{n} hole{'s' if n != 1 else ''} under {SMALL_HOLE_STITCHES} stitches round (the smallest "
                 f"{length:.3g} mm round, at ({', '.join(f'{v:.4g}' for v in centre)}) mm)")
        warnings.append(f"filled {holes} (--fill-holes)" if fill else
                        f"{holes}: too small to knit round as rims; --fill-holes closes them")
    for warning in warnings:
        log.warning("%s: %s", source, warning)
    figures = {"boundary_loops": len(perimeters), "small_holes": len(small), "holes_filled": filled,
               "boundary_perimeters_mm": sorted(perimeters, reverse=True)[:20]}
    if not warnings:
        return loaded, figures
    mesh = loaded.mesh
    if plan.debris or filled:
        mesh = concatenate([c.as_poly() for c in components]).triangulate()
    return dataclasses.replace(loaded, components=tuple(components), mesh=mesh,
                               warnings=loaded.warnings + tuple(warnings)), figures


def _debris_warning(components, plan: StitchPlan) -> str:
    """The warning that says which tiny components ``plan`` drops."""
    areas = [c.area() for c in components]
    gone = [components[i] for i in plan.debris]
    lo = np.min([c.vertices.min(axis=0) for c in gone], axis=0)
    hi = np.max([c.vertices.max(axis=0) for c in gone], axis=0)
    share = sum(areas[i] for i in plan.debris) / sum(areas)
    n = len(gone)
    return (f"dropped {n} tiny component{'s' if n != 1 else ''} ({100 * share:.2g}% of the area, "
            f"{sum(c.n_faces for c in gone)} faces, within ({', '.join(f'{v:.4g}' for v in lo)}) - "
            f"({', '.join(f'{v:.4g}' for v in hi)}) mm): too small to hold {MIN_STITCHES} stitches of "
            f"{plan.stitch_size:.3g} mm")


def _write(output_dir: Path, name: str, data) -> Path:
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
        return atomic_write(output_dir / name, data)
    except OSError as exc:
        raise KnitfabError(f"{output_dir / name}: cannot write the file ({exc.strerror or exc})") from None


def _check_yarn_fits(plan: StitchPlan, source: str, config: RunConfig, extent: float) -> None:
    """Refuse, before any stage runs, stitches too small for the yarn, with the numbers of the
    options that would fit them (``extent``: the model's longest bounding-box side, mm)."""
    d = plan.yarn_diameter
    if not (d > 0 and plan.stitch_size * MAX_DIAMETER_PER_STITCH < d):
        return
    s, need = plan.stitch_size, d / MAX_DIAMETER_PER_STITCH
    fixes = []
    if plan.source == "--stitches":
        # the stitch grows with the model and shrinks with the count: size ~ extent / sqrt(count)
        fewer = math.floor(config.stitches * (s / need) ** 2)
        if fewer >= MIN_STITCHES:
            fixes.append(f"--stitches {fewer} or fewer")
        if extent > 0:
            fixes.append(f"--scale-to {round_up_to(extent * need / s)} or more")
    elif plan.source == "--stitch-size":
        fixes.append(f"--stitch-size {round_up_to(need, 0.1):g} or more")
    else:
        fixes.append("a larger --stitch-size")
    thinnest = config.printer.min_yarn_diameter
    fits = math.floor(100 * s * MAX_DIAMETER_PER_STITCH) / 100
    if fits >= thinnest:
        fixes.append(f"--yarn-diameter {fits:g} or less")
    else:
        fixes.append(f"a thinner yarn than {config.printer.name} prints (its thinnest, {thinnest:g} mm, "
                     f"needs stitches of {thinnest / MAX_DIAMETER_PER_STITCH:.3g} mm)")
    last = ", or " if len(fixes) > 2 else " or "
    raise InvalidInputError(
        f"{source}: stitches of {s:.3g} mm ({plan.source}) are too small for a {d:g} mm yarn: the yarn needs "
        f"stitches of at least {need:.3g} mm; use {', '.join(fixes[:-1])}{last if len(fixes) > 1 else ''}{fixes[-1]}")


def _check_input_kind(first: str, loaded, source: str) -> None:
    """Refuse, before any stage runs, an input that is not what the first stage reads."""
    if first == "yarn" and loaded.stitch_mesh is None:
        raise InvalidInputError(f"{source}: knitfab yarn reads a stitch mesh (stitchmesh.json, from knitfab "
                                f"stitchmesh or knit --until stitchmesh)")
    if first == "relax" and loaded.yarn is None:
        raise InvalidInputError(f"{source}: knitfab relax reads a yarn file (yarn_initial.bcc, from knitfab yarn "
                                f"or knit --until yarn)")
    if first == "print" and loaded.yarn is None:
        raise InvalidInputError(f"{source}: knitfab print reads a yarn file (yarn.bcc, from knitfab relax or knit "
                                f"--until relax)")
    if first not in ("relax", "print") and loaded.yarn is not None:
        raise InvalidInputError(f"{source}: a yarn file is the input of the relax and print stages (knitfab relax "
                                f"{source}, knitfab print {source}); knitfab "
                                f"{first if first != STAGE_NAMES[0] else 'knit'} reads a mesh")


def _check_device(stage: str, options) -> None:
    """Refuse, before any stage runs, a warp device this machine does not have."""
    if options is None or not hasattr(options, "device"):
        return
    if stage == "yarn" and not getattr(options, "separate", False):
        return
    from knitfab.kernels import device

    try:
        device(options.device)
    except ValueError as exc:
        raise InvalidInputError(f"--device: {exc}") from None


def _check_output_dir(output_dir: Path, input_path: Path, names: list[str]) -> None:
    if output_dir.exists() and not output_dir.is_dir():
        raise InvalidInputError(f"{output_dir}: the output folder is a file; choose another -o")
    for name in names + [RUN_FILE]:
        target = output_dir / name
        if target.exists() and target.resolve() == input_path.resolve():
            raise InvalidInputError(f"{input_path}: the output {name} would overwrite the input; "
                                    f"choose another -o folder")
    probe = output_dir
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise InvalidInputError(f"{output_dir}: cannot create the output folder ({probe} is a file)")


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version(), "knitfab": knitfab.__version__}
    for package in ("numpy", "scipy", "highspy", "ortools"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return versions


def _with_obstacle(config: RunConfig, stages, scale: float, source: str) -> RunConfig:
    """``config`` with its obstacle file loaded into the relax stage's options (scaled by ``scale``, the
    input's factor, so the two stay registered); refuses an obstacle without a relax stage to use it,
    or one that does not load. (The glove, which sets its own, refuses ``--obstacle`` before this.)"""
    from knitfab.yarn.simulate import Obstacle, RelaxYarnOptions

    path = Path(config.obstacle)
    if not any(s.name == "relax" for s in stages):
        raise InvalidInputError(f"{source}: --obstacle is for the relax stage, which this run does not reach "
                                f"(--until {config.until})")
    try:
        body = load_mesh(path, units="mm").mesh
    except InvalidInputError as exc:
        raise InvalidInputError(f"--obstacle: {exc}") from None
    relax = config.stage_options.get("relax") or RelaxYarnOptions()
    clearance = config.obstacle_clearance if config.obstacle_clearance is not None \
        else 0.5 * config.printer.yarn_diameter
    obstacle = Obstacle(body.vertices * scale, body.faces, clearance, name=path.name)
    log.info("%s: the yarn relaxes outside %s (%d triangles), %.3g mm from it", source, path.name,
             len(body.faces), clearance)
    return dataclasses.replace(config, stage_options={**config.stage_options,
                                                      "relax": dataclasses.replace(relax, obstacle=obstacle)})


def _plain(options) -> dict:
    """A dataclass as a JSON-ready dict (Enums by value, an obstacle by what it is)."""
    return {k: (v.value if isinstance(v, Enum) else v.describe() if hasattr(v, "describe") else v)
            for k, v in dataclasses.asdict(options).items()}
