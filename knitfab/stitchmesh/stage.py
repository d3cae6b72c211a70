"""The stitch-mesh stage: labelling, knitting direction, subdivision, validation.

``stitch_mesh(mesh)`` is the convenience wrapper over the three calls of
paper Sections 5-7 (:func:`knitfab.label.label`,
:func:`knitfab.orient.assign_directions`,
:func:`knitfab.stitchmesh.build_stitch_mesh`), followed by the validator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from knitfab.errors import StageError
from knitfab.knitmesh import LabelledMesh, StitchMesh
from knitfab.mesh import PolyMesh


@dataclass(frozen=True)
class StitchMeshOptions:
    """Options of :func:`stitch_mesh`.

    Attributes
    ----------
    label_time_limit : float
        About the seconds the half-edge labelling's whole-program solver may
        spend, counted in CP-SAT's deterministic time (so the same input
        gives the same labels under any load; see
        :class:`knitfab.label.HalfedgeOptions`); past it the best labelling
        found is used and run.json says so.
    direction_work_limit : int
        Work the knitting-direction solver may do (HiGHS interrupt checks, a
        few milliseconds each); a bound that ends at the same point on every
        run, so the same input gives the same stitch mesh on any machine and
        under any load.
    direction_time_limit : float
        Seconds the knitting-direction solver may spend: a safety net above
        the work limit (on genus 4 at 4,000 faces its handle walk alone takes
        ~20 s on a loaded machine).
    boundary_course : bool
        Prefer course edges along open boundaries, so cuffs and rims become course rows.
    triangulate_odd : bool
        Split the quads around odd-valence vertices before labelling (paper, Fig. 5).
    direction_repair : bool
        Among the labellings with fewest disagreements, move toward one whose
        rows admit a consistent wale direction (:mod:`knitfab.label.direction`:
        odd vertices paired, wale fans undone, seams cancelled by token
        flows): over the 46 benchmark runs a median 1.0 % of course edges
        are mismatched instead of about 12 %, for 2-45 s more labelling.
    """

    label_time_limit: float = 30.0
    direction_work_limit: int = 1000
    direction_time_limit: float = 60.0
    boundary_course: bool = True
    triangulate_odd: bool = True
    direction_repair: bool = True


@dataclass(frozen=True, eq=False)
class StitchMeshResult:
    """Result of :func:`stitch_mesh`.

    Attributes
    ----------
    stitch_mesh : StitchMesh
    labelled : LabelledMesh
        The labelled triangle/quad mesh it was subdivided from.
    report : StitchMeshReport
        The validator's verdict (always ok: the stage raises otherwise).
    stats : dict
        ``label``, ``direction``, ``subdivision``, ``validation`` figures and seconds.
    """

    stitch_mesh: StitchMesh
    labelled: LabelledMesh
    report: object
    stats: dict = field(default_factory=dict)


def stitch_mesh(mesh: PolyMesh, options: StitchMeshOptions | None = None, *, progress=None) -> StitchMeshResult:
    """Turn a triangle/quad remesh into a valid stitch mesh.

    Parameters
    ----------
    mesh : PolyMesh
        Triangles and quads, an oriented manifold (the remesh stage's output).
    options : StitchMeshOptions, optional
    progress : callable, optional
        ``progress(fraction, message)``.

    Returns
    -------
    StitchMeshResult

    Raises
    ------
    StageError
        The result breaks a rule of SPEC.md (names the first violations).

    Notes
    -----
    Paper, Sections 5, 6 and 7.
    """
    from knitfab.label import HalfedgeOptions, label
    from knitfab.orient import OrientOptions, assign_directions
    from knitfab.stitchmesh.subdivide import build_stitch_mesh
    from knitfab.stitchmesh.validate import validate_stitchmesh

    options = options or StitchMeshOptions()

    def say(fraction, message):
        if progress is not None:
            progress(fraction, message)

    t0 = time.perf_counter()
    labelled = label(mesh, HalfedgeOptions(time_limit=options.label_time_limit,
                                           boundary_course=options.boundary_course,
                                           triangulate_odd=options.triangulate_odd),
                     direction_repair=options.direction_repair, progress=lambda f, message: say(0.7 * f, message))
    t1 = time.perf_counter()
    say(0.7, "knitting directions")
    directed = assign_directions(labelled.mesh, OrientOptions(time_limit=options.direction_time_limit,
                                                                   work_limit=options.direction_work_limit))
    t2 = time.perf_counter()
    say(0.85, "subdividing")
    result = build_stitch_mesh(directed)
    t3 = time.perf_counter()
    report = validate_stitchmesh(result)
    t4 = time.perf_counter()
    if not report.ok:
        raise StageError("stitchmesh", f"the stitch mesh breaks {report.n_violations} rules of SPEC.md "
                                       f"(this is a bug; please report it): {'; '.join(report.violations[:3])}")
    say(1.0, "done")
    stats = {
        "label": labelled.stats,
        "direction": directed.stats,
        "subdivision": {"faces": result.n_faces, "seconds": round(t3 - t2, 3)},
        "validation": {"ok": report.ok, "counts": report.counts, "seconds": round(t4 - t3, 3)},
        "seconds": {"label": round(t1 - t0, 3), "direction": round(t2 - t1, 3),
                    "subdivision": round(t3 - t2, 3), "validation": round(t4 - t3, 3)},
    }
    return StitchMeshResult(result, labelled.mesh, report, stats)
