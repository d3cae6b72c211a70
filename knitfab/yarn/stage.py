"""The yarn stage: mesh-based relaxation, yarn curves, clearance and topology checks.

``yarn_curves(stitch_mesh, surface, options)`` is the convenience wrapper
over :func:`knitfab.yarn.relax.relax_stitch_mesh`,
:func:`knitfab.yarn.generate_yarns`, :func:`knitfab.yarn.min_separation` and
:func:`knitfab.yarn.check.check_topology`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from knitfab.errors import StageError
from knitfab.knitmesh import StitchMesh
from knitfab.mesh import TriMesh
from knitfab.rounding import round_up_2, round_up_to


class LayoutSurface(Enum):
    """The surface the yarn stage relaxes the stitch mesh on and lays the yarn out over.

    ``model``: the input model's surface (its normals give the yarn's depth).
    ``stitchmesh``: the stitch mesh itself, as the stitch-mesh stage made it
    (its own vertex normals): smoother than the model wherever the model has
    detail finer than a stitch. ``auto``: the model's surface; should the run's
    check then fail (or the yarn stage stop), the run lays the yarn out again
    over the stitch mesh and keeps the better result (``pipeline.runner``).
    """

    AUTO = "auto"
    MODEL = "model"
    STITCHMESH = "stitchmesh"


@dataclass(frozen=True)
class YarnOptions:
    """Options of :func:`yarn_curves`.

    Attributes
    ----------
    relax_iterations : int
        Steps of the mesh-based relaxation of the stitch mesh (0: none).
    untangle_rounds : int
        Rounds of local smoothing around stitches that do not catch their
        loop, each followed by a new layout (0: none).
    diameter : float
        Yarn diameter in mm; from the printer profile (``--yarn-diameter``).
    separate : bool
        Push apart the yarn parts the layout leaves closer than a diameter
        (:func:`knitfab.yarn.separate.separate_yarns`), keeping every loop
        caught.
    device : str
        warp device of the yarn kernels (the separation pass and the
        yarn-level relaxation): cpu, cuda or cuda:N.
    layout_surface : LayoutSurface
        What the stitch mesh is relaxed on and the yarn laid out over: the
        model's surface, the stitch mesh itself, or auto (the model's; if the
        print then fails its check, the stitch mesh's too, keeping the
        better print).
    stitch_size : float
        The run's stitch size, mm, for what the stage says of a part too narrow
        round for it (set by the run; 0: the median edge of the stitch mesh).
    stitches : int
        The stitch count the run's stitch size came from (``--stitches``; set
        by the run), so that the advice for a part too narrow round asks for
        more stitches rather than a larger model; 0: the stitch size was given.
    gap : float
        The printer's gap, mm, that the relaxation will hold the yarns to (set
        by the run; 0: none given). A gap wider than LAYOUT_GAP_SHARE
        diameters is laid out for (:func:`layout_diameter`).
    follow_surface : bool
        Lay the yarn out about the model's surface rather than the stitch
        mesh's flat faces, where there is a model (docs/yarn.md, "Over the
        surface").
    regional_rounds : int
        Rounds of the choice per region (:func:`choose_per_region`) when no
        layout of the whole mesh catches every loop (0: none).
    """

    relax_iterations: int = 30
    untangle_rounds: int = 4
    diameter: float = 0.0
    separate: bool = True
    device: str = "cpu"
    layout_surface: LayoutSurface = LayoutSurface.AUTO
    stitch_size: float = 0.0
    stitches: int = 0
    gap: float = 0.0
    follow_surface: bool = True
    regional_rounds: int = 3


@dataclass(frozen=True, eq=False)
class YarnResult:
    """Result of :func:`yarn_curves`.

    Attributes
    ----------
    model : YarnModel
    relaxed : StitchMesh
        The stitch mesh after the mesh-based relaxation.
    stats : dict
        ``relaxation`` (edge lengths before and after, with histograms),
        ``generation``, ``separation``, ``topology`` and ``seconds``.
    """

    model: object
    relaxed: StitchMesh
    stats: dict = field(default_factory=dict)


def yarn_curves(sm: StitchMesh, surface: TriMesh | None, options: YarnOptions, *, progress=None,
                strict: bool = True, crossings: bool = False) -> YarnResult:
    """Relax a stitch mesh and lay out its yarns; check them.

    Parameters
    ----------
    sm : StitchMesh
        A valid stitch mesh.
    surface : TriMesh, optional
        The model's surface to relax on (default: the stitch mesh itself).
    options : YarnOptions
        ``diameter`` must be positive.
    progress : callable, optional
        ``progress(fraction, message)``.
    strict : bool
        Raise when the topology check fails (the stage does); False returns
        the last layout tried, with the check's figures in the stats (for
        benchmarks and diagnosis).
    crossings : bool
        Also check that the separation pass keeps every crossing's over /
        under order (:func:`knitfab.yarn.check.crossing_changes`, in each
        round's stats under ``crossings``; a few seconds more per round).

    Returns
    -------
    YarnResult

    Raises
    ------
    StageError
        A loop that no stitch catches, a stitch without yarn or a yarn ending
        inside the surface (the message names the first stitch).
    """
    from knitfab.yarn.check import check_topology, min_separation
    from knitfab.yarn.generate import SurfaceLift, generate_yarns, respaced
    from knitfab.yarn.relax import (RelaxOptions, _Closest, edge_length_stats, folded_faces, relax_stitch_mesh,
                                    surface_normals, untangle)

    if not options.diameter > 0:
        raise StageError("yarn", f"the yarn diameter must be positive, got {options.diameter}")
    if not options.gap >= 0:
        raise StageError("yarn", f"the gap must not be negative, got {options.gap}")
    # the layout, the separation pass and the resampling work at the diameter laid out for; the
    # clearance is reported against the yarn's own
    laid = layout_diameter(options.diameter, options.gap, options.stitch_size or stitch_length(sm))
    if options.separate:
        from knitfab.kernels import device

        try:
            device(options.device)
        except ValueError as exc:
            raise StageError("yarn", f"--device: {exc}") from None

    def say(fraction, message):
        if progress is not None:
            progress(fraction, message)

    say(0.0, "relaxing the stitch mesh")
    t0 = time.perf_counter()
    relaxed, relax_stats = relax_stitch_mesh(sm, surface, RelaxOptions(iterations=options.relax_iterations))
    t1 = time.perf_counter()
    say(0.4, "laying out the yarns")
    # depth along the model's own normals where there is a model (a coarse stitch mesh's vertex
    # normals can point the wrong way next to a folded face). Should a stitch not catch its loop, the
    # stitch mesh is smoothed locally around the stitches that fail (a few rounds), then the model's
    # normals with the stitch mesh's where the two part, then the stitch mesh's own normals, then the
    # unrelaxed mesh, are tried; without success, the layout that catches the most loops is kept
    # one ray scene of the model for every layout, normal and local smoothing below
    closest = None if surface is None else _Closest(surface)
    lift = SurfaceLift(surface, closest) if surface is not None and options.follow_surface else None

    def normals_of(mesh):
        return None if surface is None else surface_normals(mesh.vertices, surface, closest=closest)

    def blended_normals(mesh):
        """The model's normals, but the stitch mesh's own at the vertices where the model's turn more
        than PARTED_NORMALS_DEG from them: a stitch across a sharp edge or a thin part of the model
        (horse_quad's, 62 to 123 degrees off at the corners of two knits whose legs then missed
        their loop), where depth along the model's normals lies nearly in the stitch's plane."""
        n, own = normals_of(mesh), mesh.mesh().vertex_normals()
        parted = np.sum(n * own, axis=1) < math.cos(math.radians(PARTED_NORMALS_DEG))
        n[parted] = own[parted]
        return n

    def stitch_mesh_normals(mesh):
        return None      # generate_yarns then takes the stitch mesh's own vertex normals

    # what a layout's name says of its normals
    normals_names = {normals_of: "", blended_normals: ", stitch-mesh normals where the model's part",
                     stitch_mesh_normals: ", stitch-mesh normals"}
    tried = []

    def lay_out(mesh, normals):
        """The yarn laid out on ``mesh`` with the normals ``normals(mesh)``, and its topology check."""
        model = replace(generate_yarns(mesh, laid, normals=normals(mesh), surface=lift), diameter=options.diameter)
        return model, check_topology(model)

    def attempt(mesh, normals, name, best):
        """Lay the yarn out on ``mesh`` with the normals ``normals(mesh)``; the better of that and
        ``best``, as (mesh, model, topology, name, normals)."""
        model, top = lay_out(mesh, normals)
        tried.append({"layout": name, "loops": top.loops, "caught": top.caught})
        if best is None or top.caught - top.loops > best[2].caught - best[2].loops:
            best = (mesh, model, top, name, normals)
        return top, best

    def layout(start, smoothings, fallbacks, normals=normals_of):
        """The best layout on ``start`` (already smoothed locally ``smoothings`` times), smoothing it
        locally around failing stitches while that is needed."""
        def name(k):
            return ("relaxed" if k == 0 else f"relaxed, smoothed locally {k} times") + normals_names[normals]
        top, best = attempt(start, normals, name(smoothings), None)
        smoothed = start
        for round_ in range(options.untangle_rounds):
            if top.ok:
                break
            smoothed = untangle(smoothed, surface, top.not_caught, closest=closest)
            smoothings += 1
            top, best = attempt(smoothed, normals, name(smoothings), best)
        if fallbacks and not top.ok and surface is not None:
            top, best = attempt(start, blended_normals, "relaxed" + normals_names[blended_normals], best)
        if fallbacks and not top.ok and surface is not None:
            top, best = attempt(start, stitch_mesh_normals, "relaxed" + normals_names[stitch_mesh_normals], best)
        if fallbacks and not best[2].ok and best[4] is not normals:
            # other normals catch more loops: smooth locally around the stitches they still miss, with
            # those normals (plane_holes: one loop missed with the stitch mesh's own, none after one round)
            other, smoothed, top = best[4], best[0], best[2]
            for k in range(1, options.untangle_rounds + 1):
                smoothed = untangle(smoothed, surface, top.not_caught, closest=closest)
                before = best
                top, best = attempt(smoothed, other, f"relaxed, smoothed locally {k} times{normals_names[other]}",
                                    best)
                if best is not before:
                    smoothings = k
                if top.ok:
                    break
        if fallbacks and not top.ok:
            top, best = attempt(sm, normals_of, "unrelaxed", best)
        return best, smoothings

    (mesh, model, top, used, normals), smoothings = layout(relaxed, 0, True)

    def per_region(mesh, normals, model, top, used):
        """The layout with the normals and local smoothing chosen per region round the stitches that miss
        their loop (:func:`choose_per_region`), where that catches more of them; as (mesh, normals,
        model, top, used)."""
        if top.ok or options.regional_rounds <= 0:
            return mesh, normals, model, top, used
        if _mostly(thin_places(surface, stitch_centres(mesh, top.not_caught), options.diameter, laid=laid),
                   "thin_places"):
            # the knits of the part's two sides pass through each other whatever the layout: a layout that
            # caught those loops would only move the failure to the print, slower and less plainly said
            # (plane_holes at --scale-to 150, 2.6 mm thick, went from this stage's "scale up about 2 times"
            # in 5 s to a failed print check in 135 s)
            tried.append({"layout": f"{used}; per region", "skipped": "the stitches lie on a part thinner than "
                                                                     "the knit"})
            return mesh, normals, model, top, used
        say(0.5, "choosing the layout per region round the stitches that miss their loop")

        def evaluate(vertices, share):
            again, mixed = replace(mesh, vertices=vertices), MixedNormals(share, normals_of)
            return (again, mixed, *lay_out(again, mixed))

        regional = choose_per_region(mesh, model_share(normals, mesh, normals_of), (model, top), surface,
                                     evaluate, rounds=options.regional_rounds, model_normals=surface is not None,
                                     closest=closest)
        tried.append({"layout": f"{used}; per region", "loops": regional["top"].loops,
                      "caught": regional["top"].caught, "rounds": regional["rounds"],
                      "layouts_tried": regional["evaluations"], "regions_changed": regional["regions_changed"]})
        if regional["top"].caught <= top.caught:
            return mesh, normals, model, top, used
        normals_names[regional["normals"]] = f"{normals_names[normals]}, chosen per region in " \
                                             f"{regional['regions_changed']} places"
        return (regional["mesh"], regional["normals"], regional["model"], regional["top"],
                f"{used}; chosen per region in {regional['regions_changed']} places")

    mesh, normals, model, top, used = per_region(mesh, normals, model, top, used)
    t2 = time.perf_counter()
    failure = None if top.ok else _failure(top, mesh, sm, surface, options, laid)
    if failure is not None and strict:
        message, another_seed, _ = failure
        raise StageError("yarn", message, another_seed=another_seed)
    separation_pass = None
    if options.separate and top.ok:
        # the pass holds back stitches whose loop would slip (jammed, distorted stitches): the stitch
        # mesh is then smoothed around them and laid out and separated again, while that helps
        say(0.55, "pushing apart yarn parts that come too close")
        rounds = []
        best = None
        for round_ in range(1 + options.untangle_rounds // 2):
            moved, stats, held = _separate(model, laid, options.device, check_topology)
            if crossings:
                from knitfab.yarn.check import crossing_changes, crossings as find_crossings

                before = find_crossings(model.curves, model.closed, laid, device=options.device)
                stats["crossings"] = crossing_changes(moved.curves, moved.closed, before,
                                                      touching=0.1 * laid)
            rounds.append({"layout": used, **stats})
            score = (stats["used"], stats.get("closest_after") or 0.0)
            if best is None or score > best[0]:
                best = (score, mesh, moved, top, used, len(rounds) - 1)
            if not held or round_ == options.untangle_rounds // 2:
                break
            # the stitch mesh smoothed around the stitches held back, laid out with the normals that worked
            (again, model_again, top_again, used_again, normals_again), smoothings = layout(
                untangle(mesh, surface, held, closest=closest), smoothings + 1, False, normals)
            again, normals_again, model_again, top_again, used_again = per_region(
                again, normals_again, model_again, top_again, used_again)
            if not top_again.ok:
                break
            mesh, model, top, used, normals = again, model_again, top_again, used_again, normals_again
        _, mesh, model, top, used, chosen = best
        separation_pass = dict(rounds[chosen], rounds=rounds, chosen_round=chosen)
    if mesh is sm:
        relax_stats = dict(relax_stats, after=relax_stats["before"],
                           folded=dict(relax_stats["folded"], after=relax_stats["folded"]["before"]),
                           used="unrelaxed: the relaxed layout did not catch every loop")
    elif mesh is not relaxed:
        relax_stats = dict(relax_stats, after=edge_length_stats(mesh), used=used,
                           folded=dict(relax_stats["folded"], after=folded_faces(mesh, surface)))
    relaxed = mesh
    # a yarn the separation pass stretched is sampled again at half a diameter (kept only while
    # every loop stays caught)
    resampled = []
    again, curves_done = respaced(model, 0.5 * laid)
    if curves_done:
        top_again = check_topology(again)
        if top_again.ok or not top.ok:
            model, top, resampled = again, top_again, curves_done
    t3 = time.perf_counter()
    say(0.7, "measuring the clearance")
    sep = min_separation(model.curves, model.closed, options.diameter)
    t4 = time.perf_counter()
    say(1.0, "done")
    stats = {
        "relaxation": relax_stats,
        "generation": model.stats,
        "layout_diameter_mm": laid,
        "separation": {"min_mm": None if sep.where is None else sep.distance,
                       "min_over_diameter": None if sep.where is None else sep.ratio,
                       "at_least_over_diameter": 1.0 if sep.where is None else None,
                       "fraction_under_0.9_diameter": sep.fraction_below,
                       "where": sep.where},
        "separation_pass": separation_pass,
        "topology": {"ok": top.ok, "loops": top.loops, "caught": top.caught, "one_leg": len(top.one_leg),
                     "one_leg_stitches": top.one_leg[:50], "layout": used, "attempts": tried,
                     "failure": None if failure is None else {"message": failure[0], **failure[2]}},
        "resampled_curves": resampled,
        "seconds": {"relaxation": round(t1 - t0, 3), "generation_and_topology": round(t2 - t1, 3),
                    "separation_pass": round(t3 - t2, 3), "clearance": round(t4 - t3, 3)},
    }
    return YarnResult(model, relaxed, stats)


#: the model's normals' share in the normals each region may take (the rest: the stitch mesh's own),
#: on the mesh as it is and on the mesh smoothed round the stitches that miss their loop
REGION_SHARES = (1.0, 0.0, 0.5, 0.75, 0.25)
REGION_SHARES_SMOOTHED = (1.0, 0.0, 0.5)


@dataclass(frozen=True, eq=False)
class MixedNormals:
    """Normals that take, at each stitch-mesh vertex, ``share`` of the model's normals and the rest of
    the stitch mesh's own: ``unit(share * model + (1 - share) * own)``.

    ``model_normals(mesh)`` gives the model's (None without a model: then
    the stitch mesh's own everywhere). Called with a stitch mesh, like the
    stage's other normals.
    """

    share: np.ndarray
    model_normals: object

    def __call__(self, mesh: StitchMesh) -> np.ndarray:
        own = mesh.mesh().vertex_normals()
        model = self.model_normals(mesh)
        if model is None:
            return own
        w = self.share[:, None]
        n = w * model + (1.0 - w) * own
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(norm > 1e-12, n / np.maximum(norm, 1e-300), model)


def model_share(normals, mesh: StitchMesh, model_normals) -> np.ndarray:
    """The model's share (:class:`MixedNormals`) at each vertex of ``mesh`` in the normals ``normals(mesh)``
    (1 where they are the model's, 0 where the stitch mesh's own, or in between)."""
    if isinstance(normals, MixedNormals):
        return normals.share.copy()
    n, model = normals(mesh), model_normals(mesh)
    if model is None or n is None:          # no model, or the stitch mesh's own normals everywhere
        return np.zeros(len(mesh.vertices))
    return (np.sum(n * model, axis=1) > 1.0 - 1e-9).astype(np.float64)


def _regions(mesh: StitchMesh, failing) -> list[tuple[np.ndarray, set]]:
    """The places round the stitches ``failing``: each stitch with the stitches that share a vertex with
    it, overlapping ones joined; as (its vertices, the stitches within two more rings, where what it
    changes is counted)."""
    off, fv = mesh.face_offsets, mesh.face_vertices
    corners = [fv[off[f]:off[f + 1]].tolist() for f in range(mesh.n_faces)]
    around: list = [[] for _ in range(len(mesh.vertices))]
    for f, vs in enumerate(corners):
        for v in vs:
            around[v].append(f)

    def ring(faces):
        return {g for f in faces for v in corners[f] for g in around[v]}

    places: list = []
    for f in sorted(failing):
        faces = ring([f])
        for p in [p for p in places if p & faces]:
            faces |= p
            places.remove(p)
        places.append(faces)
    out = []
    for faces in places:
        verts = np.unique(np.concatenate([fv[off[f]:off[f + 1]] for f in faces]))
        out.append((verts, ring(ring(faces))))
    return out


def choose_per_region(mesh: StitchMesh, share: np.ndarray, start, surface, evaluate, *, rounds: int,
                      model_normals: bool = True, closest=None) -> dict:
    """Choose, round each place where stitches miss their loop, the normals and the local smoothing
    that catch them there, keeping the layout elsewhere.

    No one layout of the whole mesh need catch every loop: on dragon at
    about 4,000 stitches the best left 5 loops, and the 19 that the model's
    normals missed were caught, each place by one of the others (the stitch
    mesh's own normals, a mix of the two, the mesh smoothed round them), with
    no stitch missed by all. Each round tries every candidate
    (``REGION_SHARES`` on the mesh as it is, ``REGION_SHARES_SMOOTHED`` on the
    mesh smoothed round the stitches that miss their loop) in every place at
    once, gives each place the candidate that leaves fewest stitches there
    missing their loop (if fewer than now), and lays out with all those
    choices; the round is kept only if fewer loops are missed in all.

    Parameters
    ----------
    mesh : StitchMesh
        The layout's mesh.
    share : (n,) float
        The model's share of its normals (:class:`MixedNormals`).
    start : (model, topology)
        Its yarn and topology check.
    surface : TriMesh or None
        What local smoothing projects onto (None: the stitch mesh).
    evaluate : callable
        ``evaluate(vertices, share)`` -> (mesh, normals, model, topology) laid out.
    rounds : int
    model_normals : bool
        Whether there are model normals to mix (else only the smoothing is chosen).
    closest : optional
        A ``_Closest`` of ``surface`` for the smoothing to reuse.

    Returns
    -------
    dict
        ``mesh``, ``normals`` (a :class:`MixedNormals`), ``model``, ``top`` of
        the best layout; ``rounds`` run, ``evaluations`` (layouts tried),
        ``regions_changed`` (places given another candidate).
    """
    from knitfab.yarn.relax import untangle

    shares = REGION_SHARES if model_normals else (0.0,)
    smoothed_shares = REGION_SHARES_SMOOTHED if model_normals else (0.0,)
    positions, share = mesh.vertices.copy(), np.asarray(share, dtype=np.float64).copy()
    model, top = start
    best = {"mesh": mesh, "normals": None, "model": model, "top": top}
    failing = set(top.not_caught)
    evaluations, changed, done = 0, 0, 0
    for _ in range(rounds):
        if not failing:
            break
        done += 1
        places = _regions(mesh, failing)
        touched = np.unique(np.concatenate([verts for verts, _ in places]))
        smoothed = untangle(replace(mesh, vertices=positions), surface, sorted(failing), closest=closest).vertices
        chosen: dict = {}       # place -> (stitches missing there, positions, share)
        for where, candidates in ((positions, shares), (smoothed, smoothed_shares)):
            for w in candidates:
                if where is positions and np.all(share[touched] == w):
                    continue       # what the places have now
                trial_positions, trial_share = positions.copy(), share.copy()
                trial_positions[touched], trial_share[touched] = where[touched], w
                _, _, _, trial = evaluate(trial_positions, trial_share)
                evaluations += 1
                missed = set(trial.not_caught)
                for i, (_, zone) in enumerate(places):
                    left = len(missed & zone)
                    if left < len(failing & zone) and (i not in chosen or left < chosen[i][0]):
                        chosen[i] = (left, where, w)
        if not chosen:
            break
        trial_positions, trial_share = positions.copy(), share.copy()
        for i, (_, where, w) in chosen.items():
            verts = places[i][0]
            trial_positions[verts], trial_share[verts] = where[verts], w
        new_mesh, normals, model, top = evaluate(trial_positions, trial_share)
        evaluations += 1
        if len(top.not_caught) >= len(failing):
            break
        positions, share, failing = trial_positions, trial_share, set(top.not_caught)
        changed += len(chosen)
        best = {"mesh": new_mesh, "normals": normals, "model": model, "top": top}
    return dict(best, rounds=done, evaluations=evaluations, regions_changed=changed)


def stitch_centres(mesh: StitchMesh, faces) -> np.ndarray:
    """(k, 3): the centres (corner means) of the stitches ``faces``."""
    off = mesh.face_offsets
    return np.array([mesh.vertices[mesh.face_vertices[off[f]:off[f + 1]]].mean(axis=0)
                     for f in faces]).reshape(-1, 3)


def _mostly(finding: dict | None, key: str) -> bool:
    """Whether a :func:`thin_places` or :func:`narrow_places` finding holds at half the places or more."""
    return finding is not None and 2 * finding[key] >= finding["places"]


def _failure(top, mesh: StitchMesh, sm: StitchMesh, surface, options: YarnOptions,
             laid: float | None = None) -> tuple[str, bool, dict]:
    """Why a layout does not knit (laid out for a yarn of ``laid`` mm; default the yarn's diameter),
    as (the stage's error message, whether another seed may help, {"cause": "thin" | "narrow" |
    "distorted", "thin": ..., "narrow": ...})."""
    centres = stitch_centres(mesh, top.not_caught)
    where = " at ({:.4g}, {:.4g}, {:.4g})".format(*centres[0]) if len(centres) else ""
    # the stitches lie (most of them) on a part thinner than the knit: no other stitch mesh helps
    thin = thin_places(surface, centres, options.diameter, laid=laid)
    if _mostly(thin, "thin_places"):
        return f"{top.summary()}{where}: {thin_advice(thin)}", False, {"cause": "thin", "thin": thin}
    # or on a part too narrow round for the stitch, where the stitch mesh folds
    narrow = narrow_places(surface, centres, options.stitch_size or stitch_length(sm))
    # (another stitch mesh may fold less there, or not crush that stitch)
    if _mostly(narrow, "narrow_places"):
        advice = narrow_advice(narrow, stitches=options.stitches, diameter=options.diameter)
        return f"{top.summary()}{where}: {advice}", True, {"cause": "narrow", "narrow": narrow}
    return (f"{top.summary()}{where}: the stitch mesh is too distorted there for the yarn (a crushed or "
            f"folded stitch, where the surface has detail or sharp edges); another --stitch-size or --seed "
            f"gives another stitch mesh", True, {"cause": "distorted", "thin": thin, "narrow": narrow})


def thin_places(surface, points, diameter: float, *, laid: float | None = None) -> dict | None:
    """Where the model is thinner than a knit of ``diameter`` yarn needs, among the surface points
    closest to ``points``. The yarn of a stitch lies up to (layout depth + a radius) to either side
    of the surface, so the knits of the two sides of a thinner part pass through each other. ``laid``:
    the diameter the yarn is laid out for (:func:`layout_diameter`; default ``diameter``).

    Returns
    -------
    dict or None
        ``thickness_mm`` (the thinnest), ``at_mm`` (its point), ``needed_mm``, ``side_mm`` (how far
        the yarn reaches to one side), ``places`` and ``thin_places`` (how many of ``points`` were
        measured, and how many of them are too thin); None when none is (or without a surface).
    """
    from knitfab.yarn.generate import StitchLayout
    from knitfab.yarn.relax import _Closest

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if surface is None or not len(points):
        return None
    thickness = _Closest(surface).thickness(points)
    side = (StitchLayout().depth + 0.5) * (laid or diameter)
    need = 2.0 * side
    thin = np.isfinite(thickness) & (thickness < need)
    if not thin.any():
        return None
    k = int(np.flatnonzero(thin)[np.argmin(thickness[thin])])
    return {"thickness_mm": round(float(thickness[k]), 4), "at_mm": [round(float(v), 4) for v in points[k]],
            "needed_mm": round(need, 4), "side_mm": round(side, 4), "diameter_mm": diameter,
            "places": len(points), "thin_places": int(thin.sum())}


def thin_advice(thin: dict, where: str = " there") -> str:
    """The sentence for a :func:`thin_places` finding: how thin (``where``), what the knit needs, what
    to do."""
    t, need = thin["thickness_mm"], thin["needed_mm"]
    return (f"the model is only {t:.2g} mm thick{where}, and a knit of {thin['diameter_mm']:g} mm yarn needs "
            f"{need:.2g} mm (its yarn lies up to {thin['side_mm']:.2g} mm to either side of the surface, so the "
            f"knits of the two sides pass through each other); thicken that part of the model, or scale the "
            f"model up about {max(2, math.ceil(need / max(t, 1e-9)))} times (--scale-to); another --stitch-size "
            f"or --seed does not help")


#: the layout's fallback takes the stitch mesh's own normal at a vertex where the model's turns more
#: than this many degrees from it (yarn_curves' blended_normals)
PARTED_NORMALS_DEG = 80.0
#: a knitted part needs at least this many stitches round: the remesh's faces are two stitches
#: wide, and a tube of fewer than four of them folds (a glove finger, pipeline.glove, the same)
MIN_STITCHES_AROUND = 8
#: the yarn layout holds a yarn of up to this fraction of the stitch size (the default is 1 / 4.8)
MAX_DIAMETER_PER_STITCH = 0.25
#: the layout spaces its yarns for a contact distance of up to (1 + this) diameters: fdm-pla's 2.0 mm
#: yarn and 0.4 mm gap, at which the relaxation holds the contact distance on every model that knits
LAYOUT_GAP_SHARE = 0.2


def layout_diameter(diameter: float, gap: float, stitch: float) -> float:
    """The yarn diameter, mm, that the layout and the separation pass space the yarns for.

    Up to a gap of LAYOUT_GAP_SHARE diameters, the yarn's own. A wider gap (sls-pa12's 0.6 mm for a
    1.5 mm yarn, 0.4 diameters) is laid out as a thicker yarn that the gap is that share of,
    (diameter + gap) / (1 + LAYOUT_GAP_SHARE), but at most MAX_DIAMETER_PER_STITCH of the ``stitch``:
    the relaxation, which pushes every pair to the contact distance, then starts from a layout as
    close to it as at fdm-pla's proportions. Laid out for the yarn itself, sls-pa12's joint and block
    relaxed to 0.933 and 0.990 contact distances, with loops slipping on the way (2026-12-25).
    """
    if not gap > LAYOUT_GAP_SHARE * diameter * (1.0 + 1e-9):
        return diameter
    widened = (diameter + gap) / (1.0 + LAYOUT_GAP_SHARE)
    held = MAX_DIAMETER_PER_STITCH * stitch if stitch > 0 else math.inf
    return max(diameter, min(widened, held))


def stitch_length(sm: StitchMesh) -> float:
    """The stitch mesh's stitch size, mm: the median length of its edges."""
    off, fv = np.asarray(sm.face_offsets), np.asarray(sm.face_vertices)
    nxt = np.arange(len(fv)) + 1
    nxt[off[1:] - 1] = off[:-1]               # each face's last corner goes back to its first
    return float(np.median(np.linalg.norm(sm.vertices[fv[nxt]] - sm.vertices[fv], axis=1)))


def narrow_places(surface, points, stitch: float) -> dict | None:
    """Where the model is too narrow round for a knit of ``stitch`` mm stitches, among the surface
    points closest to ``points``: a part under MIN_STITCHES_AROUND stitches round (its girth:
    :class:`knitfab.geometry.SectionGirth`), around which the remesh's faces, two stitches wide,
    fold onto each other.

    Returns
    -------
    dict or None
        ``girth_mm`` (the median over the narrow places, so that a spike or a whisker among them, a
        detail far finer than the part, does not set the advice), ``narrowest_mm`` and ``at_mm``
        (the narrowest and its point), ``stitches_around`` (at the median), ``needed_mm``,
        ``stitch_mm``, ``scale_to_mm`` (the longest side of the model's bounding box that would give
        that girth the stitches it needs), ``scale_to_narrowest_mm`` (the same for the narrowest:
        a run at ``scale_to_mm`` may stop again there), ``extent_mm`` (that side now), ``places`` and
        ``narrow_places``; None when none is narrow (or without a surface).
    """
    from knitfab.geometry import SectionGirth
    from knitfab.yarn.relax import _Closest

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if surface is None or not len(points) or not stitch > 0:
        return None
    need = MIN_STITCHES_AROUND * stitch
    closest = _Closest(surface)
    on, normals = closest.project(points), closest.normals(points)
    girth = SectionGirth(surface).around(on, normals, reach=0.55 * need)
    narrow = girth < need
    if not narrow.any():
        return None
    k = int(np.flatnonzero(narrow)[np.argmin(girth[narrow])])
    typical = float(np.median(girth[narrow]))
    extent = float(np.max(np.ptp(np.asarray(surface.vertices), axis=0)))
    return {"girth_mm": round(typical, 3), "narrowest_mm": round(float(girth[k]), 3),
            "at_mm": [round(float(v), 4) for v in on[k]], "stitches_around": round(typical / stitch, 2),
            "needed_mm": round(need, 3), "stitch_mm": round(stitch, 4),
            "scale_to_mm": round_up_to(extent * need / max(typical, 1e-9)),
            "scale_to_narrowest_mm": round_up_to(extent * need / max(float(girth[k]), 1e-9)),
            "extent_mm": round(extent, 3), "places": len(points), "narrow_places": int(narrow.sum())}


#: a narrowest part under this share of the median girth of the narrow places is named on its own in the advice
NARROWEST_APART = 0.5


def narrow_advice(narrow: dict, where: str = " there", *, stitches: int = 0, diameter: float = 0.0) -> str:
    """The sentence for a :func:`narrow_places` finding: how far round (``where``), what the knit
    needs, what to do. With ``stitches`` (the ``--stitches`` count the stitch size came from), a
    larger model only gets larger stitches: the fix is more stitches, and the model scaled up so that
    a yarn of ``diameter`` mm still fits them."""
    narrowest = narrow.get("narrowest_mm", narrow["girth_mm"])
    spread = (f" at the median ({narrow['stitches_around']:.1f} stitches of {narrow['stitch_mm']:.3g} mm; "
              f"{narrowest:.3g} mm at the narrowest)" if f"{narrowest:.3g}" != f"{narrow['girth_mm']:.3g}" else
              f" ({narrow['stitches_around']:.1f} stitches of {narrow['stitch_mm']:.3g} mm)")
    found = (f"the model is only {narrow['girth_mm']:.3g} mm round{where}{spread}, and a knitted part needs at least "
             f"{MIN_STITCHES_AROUND} stitches round ({narrow['needed_mm']:.3g} mm), or the stitch mesh folds "
             f"around it")
    # the median sets the advice; where the narrowest part is much narrower still, a run that takes the
    # advice stops again there (dragon at --scale-to 150: 300 for the median, then its whiskers ask 1200)
    narrowest_too = narrowest < NARROWEST_APART * narrow["girth_mm"]
    if not stitches:
        also = (f" (the narrowest part needs --scale-to {narrow['scale_to_narrowest_mm']}: thicken it, or leave "
                f"it out of the model)"
                if narrowest_too and "scale_to_narrowest_mm" in narrow else "")
        return (f"{found}; scale the model up to --scale-to {narrow['scale_to_mm']} or more{also}, or knit smaller "
                f"stitches (a smaller --stitch-size, with a thinner --yarn-diameter)")
    # with the count fixed, the stitch grows with the model: how many go round does not change
    more = math.ceil(round_up_2(stitches * (narrow["needed_mm"] / narrow["girth_mm"]) ** 2))
    if narrowest_too:
        most = math.ceil(round_up_2(stitches * (narrow["needed_mm"] / max(narrowest, 1e-9)) ** 2))
        found += f" (the narrowest part needs --stitches {most}: thicken it, or leave it out of the model)"
    smaller = narrow["stitch_mm"] * math.sqrt(stitches / more)
    grow = max(1.0, diameter / MAX_DIAMETER_PER_STITCH / smaller) if diameter > 0 else 1.0
    extent = narrow.get("extent_mm")
    scale = (f", with --scale-to {round_up_to(extent * grow)} or more so that the {diameter:g} mm yarn "
             f"fits their {smaller:.3g} mm" if grow > 1.0 and extent else "")
    return (f"{found}; at a fixed --stitches a larger model only gets larger stitches, so knit more, smaller "
            f"ones: --stitches {more} or more{scale} (or a thinner --yarn-diameter)")


def _separate(model, diameter: float, device: str, check_topology):
    """The separation pass on a layout that knits. Every 5 steps the topology is checked: the yarn
    of a stitch whose loop slipped (its own yarn and the loops it receives) goes back to where it
    was at the last check and stays there. Should a loop still not be caught at the end, the layout
    is kept as it was. Returns (model, stats, the stitches held back)."""
    from knitfab.yarn.separate import separate_yarns

    held = set()

    def guard(points):
        top = check_topology(replace(model, curves=_split(points, model.curves)))
        if top.ok:
            return None
        held.update(top.not_caught)
        return stitch_points(model, top.not_caught)

    curves, stats = separate_yarns(model.curves, model.closed, diameter, device=device, guard=guard)
    moved = replace(model, curves=curves)
    top = check_topology(moved)
    stats = {**stats, "held_stitches": sorted(held)[:50]}
    if top.ok:
        return moved, {"used": True, **stats}, sorted(held)
    return model, {"used": False, **stats, "why": f"after pushing the yarn apart, {top.summary()}; "
                                                 f"the layout is kept as laid out"}, sorted(held)


def _split(points, curves) -> list:
    sizes = np.cumsum([len(c) for c in curves])[:-1]
    return np.split(points, sizes)


def stitch_points(model, faces) -> np.ndarray:
    """(n_points,) bool: the control points of the own yarn of ``faces`` and of the loops they receive
    (by the model's provenance), over the flat array of all curves' points."""
    prov = model.provenance
    sizes = np.array([len(c) for c in model.curves], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    mask = np.zeros(int(starts[-1]), dtype=bool)
    faces = set(int(f) for f in faces)
    spans = [prov.own[f] for f in faces if not np.isnan(prov.own[f, 0])]
    spans += [row[:3] for row in prov.loops if int(row[3]) in faces]
    for curve, s0, s1 in spans:
        c = int(curve)
        lo = int(np.floor(s0 / prov.spacing[c])) - 1
        hi = int(np.ceil(s1 / prov.spacing[c])) + 1
        idx = np.arange(lo, hi + 1) % sizes[c] if model.closed[c] else np.arange(max(lo, 0), min(hi, sizes[c] - 1) + 1)
        mask[starts[c] + idx] = True
    return mask
