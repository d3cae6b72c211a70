"""What a run is asked to do, and how the stitch size follows from it.

:class:`RunConfig` holds every parameter of a run; :func:`plan_stitches`
turns the stitch size options and the loaded model into the stitch size and
checks that every component is large enough to knit. :func:`add_option_flags`
and :func:`options_from_args` generate command-line flags from a stage's
options dataclass, so that flags and fields never drift apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math
import re
import typing
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from knitfab.errors import InvalidInputError
from knitfab.rounding import round_down_2, round_up_2
from printprep.printers import PrinterProfile, get_printer

#: A component must hold at least this many stitches to be knitted.
MIN_STITCHES_PER_COMPONENT = 20
#: a component too small to knit is debris, dropped with a warning, when it is under this share of the model's area
DEBRIS_AREA_SHARE = 0.005


@dataclass(frozen=True)
class RunConfig:
    """Every parameter of one run.

    Attributes
    ----------
    input_path : Path
        The mesh file.
    output_dir : Path
        Folder for the outputs (created when needed).
    until : str
        Last stage to run.
    units : str
        Units of the input's coordinates (``mm``, ``cm``, ``m``, ``in``).
    scale_to : float or None
        Longest bounding-box side after scaling, in mm.
    printer : PrinterProfile
        Printer profile, overrides applied.
    stitch_size : float or None
        Stitch width in mm; None: from ``stitches`` or the printer profile.
    stitches : int or None
        Target number of stitches over the whole model, instead of ``stitch_size``.
    seed : int
        Seed of every random choice; the same seed gives the same output (the labelling's and the
        knitting directions' programs are bounded by work, not seconds; their time limits are
        safety nets that an ordinary run does not reach).
    seed_tries : int
        Seeds to try, ``seed`` and those after it, while the print (or the relaxation, when it is
        the last stage) fails its check for want of another stitch mesh: each seed remeshes anew.
        Not when a stage stops, nor when the check's diagnosis is that the model is thinner than
        the knit (no stitch mesh clears that), nor once the run has taken
        ``pipeline.runner.SEED_RETRY_SECONDS``. 1: the one seed.
    stage_options : dict
        Options dataclass of each stage by stage name; fields the run
        derives (the remesh ``target_edge``) are filled in by the runner.
    start : str or None
        First stage to run (a stage subcommand runs only its stage, on the
        previous stage's file); None: the first stage.
    fill_holes : bool
        Close the holes (boundary loops) of the input before remeshing.
    obstacle : Path or None
        A mesh file (in the input's units and frame: it is scaled as the input is) that the relax
        stage's yarn keeps ``obstacle_clearance`` from, such as the body a garment rests on.
    obstacle_clearance : float or None
        Millimetres from the obstacle to the yarn's centrelines; None: half the yarn diameter (the
        yarn's surface touches it).
    """

    input_path: Path
    output_dir: Path
    until: str
    units: str = "mm"
    scale_to: float | None = None
    printer: PrinterProfile = field(default_factory=get_printer)
    stitch_size: float | None = None
    stitches: int | None = None
    seed: int = 0
    seed_tries: int = 1
    stage_options: dict = field(default_factory=dict)
    start: str | None = None
    fill_holes: bool = False
    obstacle: Path | None = None
    obstacle_clearance: float | None = None


#: seeds the command line tries (``RunConfig.seed_tries``) when no --seed is given
SEED_TRIES = 3
#: default wall-clock limit of one model in a batch, seconds
DEFAULT_TIMEOUT = 1800.0


@dataclass(frozen=True)
class StitchPlan:
    """The stitch size of a run and where it came from.

    Attributes
    ----------
    stitch_size : float
        Stitch width in mm.
    source : str
        ``"--stitch-size"``, ``"--stitches"`` or ``"printer <name>"``.
    yarn_diameter, gap : float
        The printer profile's (overrides applied), mm; 0 where unknown.
    printer : str
        The printer profile's name.
    stitches : int
        The ``--stitches`` count the stitch size came from (0: it did not).
    debris : tuple of int
        Components (0-based, in the loaded order) too small to knit and
        too small a part of the model to matter, dropped with a warning.
    """

    stitch_size: float
    source: str
    yarn_diameter: float = 0.0
    gap: float = 0.0
    printer: str = "fdm-pla"
    stitches: int = 0
    debris: tuple[int, ...] = ()


def plan_stitches(config: RunConfig, components, *, source: str, extent: float) -> StitchPlan:
    """Choose the stitch size and check that every component can be knitted.

    Parameters
    ----------
    config : RunConfig
        The run's options (``stitch_size``, ``stitches``, ``printer``).
    components : sequence of TriMesh
        The model's connected components, in mm.
    source : str
        Name of the input file, for messages.
    extent : float
        Longest bounding-box side of the whole model in mm.

    Returns
    -------
    StitchPlan
        ``--stitch-size`` if given; else ``sqrt(total area / stitches)`` when
        ``--stitches`` is given; else the printer profile's default.

    Raises
    ------
    InvalidInputError
        A component would hold fewer than ``MIN_STITCHES_PER_COMPONENT``
        stitches; the message names the smallest one and the ``--scale-to``,
        ``--stitch-size`` (or ``--stitches``) that would work. Debris (a
        component that small and under ``DEBRIS_AREA_SHARE`` of the model's
        area) is not an error: the plan lists it to be dropped.
    """
    areas = [c.area() for c in components]
    total = sum(areas)
    # debris: a bit of the file (a speck, a stray shell) under DEBRIS_AREA_SHARE of the model
    debris_mask = [a < DEBRIS_AREA_SHARE * total for a in areas]
    if all(debris_mask):
        debris_mask = [False] * len(areas)
    knitted = sum(a for a, d in zip(areas, debris_mask) if not d)
    if config.stitch_size is not None:
        plan = StitchPlan(float(config.stitch_size), "--stitch-size")
    elif config.stitches is not None:
        plan = StitchPlan(math.sqrt(knitted / config.stitches), "--stitches", stitches=config.stitches)
    else:
        plan = StitchPlan(config.printer.default_stitch_size, f"printer {config.printer.name}")
    s = plan.stitch_size
    capacity = [a / s**2 for a in areas]
    debris = tuple(i for i, k in enumerate(capacity) if k < MIN_STITCHES_PER_COMPONENT and debris_mask[i])
    plan = dataclasses.replace(plan, debris=debris)
    small = [i for i, k in enumerate(capacity) if k < MIN_STITCHES_PER_COMPONENT and i not in debris]
    if not small:
        return plan
    worst = min(small, key=lambda i: capacity[i])
    n = len(components)
    vertices = components[worst].vertices
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    what = ("the model" if n == 1 else
            f"{len(small)} of {n} components are too small to knit; the smallest, component {worst + 1}")
    grow = math.sqrt(MIN_STITCHES_PER_COMPONENT / capacity[worst])
    if plan.source == "--stitches":
        fix = f"use --stitches {math.ceil(round_up_2(config.stitches * grow**2))} or more"
    else:
        fix = (f"use --scale-to {round_up_2(extent * grow):g} or more, or --stitch-size "
               f"{round_down_2(s / grow):g} or less")
    if n > 1:
        fix += " (or remove that part)"
    centre_text = ", ".join(f"{x:.4g}" for x in centre)
    raise InvalidInputError(
        f"{source}: {what} (area {areas[worst]:.4g} mm^2, centred at ({centre_text})) would hold only "
        f"{capacity[worst]:.1f} stitches of {s:.3g} mm (at least {MIN_STITCHES_PER_COMPONENT} needed): {fix}")


# --------------------------------------------------------------------------- options dataclass <-> flags

SHARED_PREFIX = "shared_"


def add_option_flags(parser, options_type, *, dest_prefix: str, exclude=(), shared=(), added=None) -> None:
    """Add one flag per field of an options dataclass.

    ``--field-name`` for each field (booleans get ``--name/--no-name``; Enums
    get their values as choices); help text from the class's numpydoc
    ``Attributes`` section, default from the field's default.

    Parameters
    ----------
    parser : argparse.ArgumentParser or argument group
    options_type : dataclass type
    dest_prefix : str
        Prefix of the argparse destinations (``"remesh_"``), so that stages
        can share field names.
    exclude : iterable of str
        Fields the run sets itself. Fields with ``metadata={"flag": False}``
        (set by a workflow, such as the glove's obstacle) get no flag either.
    shared : iterable of str
        Fields that are one flag for all stages (destination ``shared_<name>``).
    added : set, optional
        Shared fields already added (by an earlier stage); updated.
    """
    docs = _field_docs(options_type)
    hints = typing.get_type_hints(options_type)
    for f in dataclasses.fields(options_type):
        if f.name in exclude or not f.metadata.get("flag", True):
            continue        # the run sets it, or a workflow (``field(metadata={"flag": False})``)
        kind = hints[f.name]
        flag = "--" + f.name.replace("_", "-")
        dest = dest_prefix + f.name
        if f.name in shared:
            if added is not None and f.name in added:
                continue
            if added is not None:
                added.add(f.name)
            dest = SHARED_PREFIX + f.name
        # argparse formats help with %: a literal percent sign in a docstring must be doubled
        kwargs = dict(dest=dest, default=f.default, help=docs.get(f.name, "").replace("%", "%%"))
        if kind is bool:
            kwargs["help"] += f" (default: {flag if f.default else '--no-' + flag[2:]})"
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        kwargs["help"] += " (default: %(default)s)"
        if isinstance(kind, type) and issubclass(kind, Enum):
            metavar = "{" + ",".join(e.value for e in kind) + "}"
            parser.add_argument(flag, type=kind, choices=list(kind), metavar=metavar, **kwargs)
        elif kind in (int, float, str):
            parser.add_argument(flag, type=_finite if kind is float else kind, metavar=kind.__name__.upper(),
                                **kwargs)
        else:
            raise TypeError(f"{options_type.__name__}.{f.name}: no command-line flag for type {kind}")


def options_from_args(options_type, args: argparse.Namespace, *, dest_prefix: str, shared=(), **fixed):
    """Build an options dataclass from parsed flags (see :func:`add_option_flags`).

    Fields absent from ``args`` (excluded from the flags) take ``fixed`` values
    or their defaults.
    """
    values = {}
    for f in dataclasses.fields(options_type):
        if f.name in fixed:
            values[f.name] = fixed[f.name]
        elif f.name in shared and hasattr(args, SHARED_PREFIX + f.name):
            values[f.name] = getattr(args, SHARED_PREFIX + f.name)
        elif hasattr(args, dest_prefix + f.name):
            values[f.name] = getattr(args, dest_prefix + f.name)
    return options_type(**values)


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _field_docs(options_type) -> dict[str, str]:
    """Field descriptions from a numpydoc ``Attributes`` section, one line each."""
    doc = inspect.cleandoc(options_type.__doc__ or "")
    match = re.search(r"^Attributes\n-+\n(.*?)(?:\n\S[^\n]*\n-+\n|\Z)", doc, re.S | re.M)
    if not match:
        return {}
    docs: dict[str, str] = {}
    name = None
    for line in match.group(1).splitlines():
        head = re.match(r"^(\w+)\s*:", line)
        if head:
            name = head.group(1)
            docs[name] = ""
        elif name and line.strip():
            docs[name] = (docs[name] + " " + line.strip()).strip()
    return docs
