"""The glove workflow (paper, Section 9): a hand scan in, a knitted glove that fits it out.

:func:`glove_surface` turns a scan into the surface to knit:

1. the scan is read (a mesh, or a point cloud that open3d turns into one:
   statistical outlier removal, normals, Poisson reconstruction with its
   low-density part trimmed), its largest component kept and its holes capped,
   so that it bounds a solid; its size is checked against a hand's;
2. the wrist is found (the narrowest single-loop cross-section along the
   hand's long axis, in the part away from the fingers) unless a cut plane is
   given;
3. the hand is enlarged as a level set of its signed distance (open3d's ray
   casting on a grid, scikit-image's marching cubes), not by moving vertices
   along normals, which folds between fingers; the offset is the ease plus
   how far the knit reaches inwards from the surface it is laid on (half a
   yarn diameter of the yarn itself, and the depth of the yarn layout), so
   the yarn keeps the ease from the hand;
4. the enlarged surface is cut at the wrist plane and the finger side kept:
   one open surface whose boundary, the cuff, becomes a course row.

:func:`check_fingers` refuses a surface with a finger too thin for the stitch
size; :func:`fit_report` measures the printed glove against the hand.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from knitfab.errors import InvalidInputError
from knitfab.geometry import loop_length
from knitfab.mesh import TriMesh
from knitfab.yarn.stage import MIN_STITCHES_AROUND, LayoutSurface, YarnOptions

log = logging.getLogger(__name__)

#: a hand is about this long, mm; a scan may hold part of the forearm too
HAND_LENGTH = (150.0, 220.0)
PLAUSIBLE_LENGTH = (100.0, 400.0)
#: the level set's grid spacing, in stitches, and its bounds in mm
GRID_PER_STITCH = 1.0 / 5.0
GRID_MM = (0.75, 1.5)
#: cross-sections taken along the hand's long axis to find the wrist and the fingers
SECTIONS = 80
#: the wrist is looked for in this share of the length at the end away from the fingers
#: (leaving out the share at the very end, where a closed scan is capped)
WRIST_ZONE = (0.03, 0.35)
#: sections still in the cap of a closed scan's end grow by more than this from one to the next
CAP_GROWTH = 1.02
#: radii (grid spacings) of the closings tried, in turn, where the level set has more handles than the hand
CLOSE_RADII = (2, 4, 8)
POINT_CLOUD_SUFFIXES = {".xyz", ".pcd", ".pts", ".xyzn", ".xyzrgb"}
UNIT_FACTORS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}


@dataclass(frozen=True)
class GloveOptions:
    """Options of the glove workflow.

    Attributes
    ----------
    ease : float
        Clearance between the hand and the inside of the yarn, mm.
    cut_plane : tuple of 6 float or None
        ``(x, y, z, nx, ny, nz)``: the glove keeps the side of the plane the normal points to;
        None: cut at the wrist, found automatically.
    grid : float or None
        Grid spacing of the level set, mm (None: a fifth of the stitch, within 0.75-1.5 mm).
    """

    ease: float = 2.0
    cut_plane: tuple | None = None
    grid: float | None = None


@dataclass
class Scan:
    """A cleaned hand scan in mm.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Closed, outward-facing surface of the hand (holes capped).
    kind : str
        ``"mesh"`` or ``"points"`` (reconstructed from a point cloud).
    input_size : dict
        Vertices, faces (0 for a point cloud) and points as read.
    notes : list of str
        What the clean-up did.
    """

    mesh: object
    kind: str
    input_size: dict
    notes: list = field(default_factory=list)


@dataclass
class GloveSurface:
    """The surface to knit and how it was made.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The enlarged, trimmed hand: one open surface, its boundary the cuff.
    cut : dict
        ``origin``, ``normal`` (mm), ``automatic``, and for a found wrist its circumference.
    offset : float
        Distance of the surface from the hand, mm.
    axis : (3,) float
        The hand's long axis, from the wrist towards the fingers.
    stats : dict
    """

    mesh: object
    cut: dict
    offset: float
    axis: np.ndarray
    stats: dict


def load_scan(path: Path, units: str = "mm", scale_to: float | None = None) -> Scan:
    """Read a hand scan (mesh: OBJ, PLY, STL, OFF; point cloud: PLY without faces, XYZ, PCD), in mm.

    Raises
    ------
    InvalidInputError
        Missing or unreadable file, no usable surface, or a size that is no hand's in these units.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such file")
    notes: list[str] = []
    suffix = path.suffix.lower()
    mesh = None
    points = None
    if suffix not in POINT_CLOUD_SUFFIXES:
        try:
            loaded = trimesh.load(path, process=False, force="mesh" if suffix != ".ply" else None)
        except Exception as exc:  # trimesh raises many kinds on a bad file
            raise InvalidInputError(f"{path}: cannot read the scan: {exc}") from None
        if isinstance(loaded, trimesh.Scene):
            loaded = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(concatenate=True)
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
            mesh = loaded
        elif hasattr(loaded, "vertices") and len(loaded.vertices):
            points = np.asarray(loaded.vertices, dtype=np.float64)
        else:
            raise InvalidInputError(f"{path}: the scan holds no faces and no points")
    else:
        points = _read_points(path)
    factor = UNIT_FACTORS[units]
    input_size = {"vertices": 0 if mesh is None else len(mesh.vertices),
                  "faces": 0 if mesh is None else len(mesh.faces),
                  "points": len(points) if points is not None else 0}
    if mesh is not None:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise InvalidInputError(f"{path}: the scan has NaN or infinite coordinates")
        mesh = trimesh.Trimesh(v * factor, np.asarray(mesh.faces), process=True)
        kind = "mesh"
    else:
        if not np.all(np.isfinite(points)):
            raise InvalidInputError(f"{path}: the scan has NaN or infinite coordinates")
        if len(points) < 100:
            raise InvalidInputError(f"{path}: {len(points)} points are too few to reconstruct a hand from")
        mesh = _reconstruct(points * factor, notes)
        kind = "points"
    scale = 1.0
    if scale_to is not None:
        extent = float(np.max(mesh.extents))
        if not extent > 0:
            raise InvalidInputError(f"{path}: the scan has zero size")
        scale = scale_to / extent
        mesh.apply_scale(scale)
    mesh = _clean(mesh, notes, path)
    _check_hand_size(mesh, path, units, scale_to, factor * scale)
    return Scan(mesh, kind, input_size, notes)


def _read_points(path: Path) -> np.ndarray:
    import open3d as o3d

    try:
        cloud = o3d.io.read_point_cloud(str(path))
    except Exception as exc:
        raise InvalidInputError(f"{path}: cannot read the point cloud: {exc}") from None
    points = np.asarray(cloud.points, dtype=np.float64)
    if not len(points):
        raise InvalidInputError(f"{path}: the scan holds no points")
    return points


def _reconstruct(points: np.ndarray, notes: list) -> object:
    """A closed surface through a point cloud (mm): outliers removed, normals, Poisson, low density trimmed."""
    import open3d as o3d
    import trimesh

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    kept, index = cloud.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
    if len(index) < len(points):
        notes.append(f"removed {len(points) - len(index)} outlier points of {len(points)}")
    cloud = kept
    spacing = float(np.mean(np.asarray(cloud.compute_nearest_neighbor_distance())))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=6 * spacing, max_nn=30))
    cloud.orient_normals_consistent_tangent_plane(20)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        rec, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=8)
    density = np.asarray(density)
    low = density < np.quantile(density, 0.02)
    rec.remove_vertices_by_mask(low)
    notes.append(f"Poisson reconstruction from {len(cloud.points)} points ({int(low.sum())} low-density "
                 f"vertices trimmed)")
    return trimesh.Trimesh(np.asarray(rec.vertices), np.asarray(rec.triangles), process=True)


def _clean(mesh, notes: list, path: Path):
    """Largest component, degenerate faces gone, holes capped, normals outwards."""
    import trimesh

    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if not len(mesh.faces):
        raise InvalidInputError(f"{path}: the scan has no faces with area")
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        areas = [p.area for p in parts]
        mesh = parts[int(np.argmax(areas))]
        notes.append(f"kept the largest of {len(parts)} components ({max(areas) / sum(areas):.1%} of the area)")
    loops = _boundary_loops(mesh.faces)
    if loops:
        mesh = _cap(mesh, loops)
        notes.append(f"capped {len(loops)} hole{'s' if len(loops) > 1 else ''} "
                     f"(the largest {max(len(lp) for lp in loops)} edges round)")
    trimesh.repair.fix_normals(mesh)
    if mesh.volume < 0:
        mesh.invert()
    if not mesh.is_watertight:
        notes.append("the surface is still not closed after capping its holes; the inside is found by "
                     "ray casting")
    return mesh


def _boundary_loops(faces: np.ndarray) -> list:
    """Boundary loops (vertex lists, in the faces' boundary direction) of a triangle mesh."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = {tuple(x) for x in e.tolist()}
    nxt = {}
    for a, b in e.tolist():
        if (b, a) not in key:
            nxt[a] = b
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if len(loop) >= 3:
            loops.append(loop)
    return loops


def _cap(mesh, loops):
    """Close each boundary loop with a fan round its centroid (:func:`knitfab.validate.fill_holes`)."""
    import trimesh

    from knitfab.validate import fill_holes

    capped, _ = fill_holes(TriMesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)),
                           [np.asarray(loop) for loop in loops])
    return trimesh.Trimesh(capped.vertices, capped.faces, process=True)


def _check_hand_size(mesh, path: Path, units: str, scale_to, factor: float) -> None:
    length = _long_extent(mesh)
    lo, hi = PLAUSIBLE_LENGTH
    if lo <= length <= hi:
        return
    raw = length / factor
    fits = [u for u, f in UNIT_FACTORS.items() if HAND_LENGTH[0] * 0.8 <= raw * f <= HAND_LENGTH[1] * 1.3]
    if scale_to is not None:
        advice = f"a --scale-to of about {190.0 * float(np.max(mesh.extents)) / length:.0f} would make it hand-sized"
    elif fits:
        advice = f"--units {fits[0]} would make it {raw * UNIT_FACTORS[fits[0]]:.0f} mm long"
    else:
        advice = (f"no unit makes it hand-sized; --scale-to {190.0 * float(np.max(mesh.extents)) / length:.0f} "
                  f"would make it 190 mm long")
    raise InvalidInputError(f"{path}: the scan is {length:.3g} mm long in {units}, but a hand is about "
                            f"{HAND_LENGTH[0]:.0f}-{HAND_LENGTH[1]:.0f} mm long: {advice}")


def _principal_axes(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(centre, axes as rows, longest first) of the surface, weighted by area."""
    centres = mesh.triangles_center
    w = mesh.area_faces / max(mesh.area, 1e-300)
    c = (centres * w[:, None]).sum(axis=0)
    d = centres - c
    cov = (d * w[:, None]).T @ d
    vals, vecs = np.linalg.eigh(cov)
    return c, vecs[:, ::-1].T


def _long_extent(mesh) -> float:
    _, axes = _principal_axes(mesh)
    t = mesh.vertices @ axes[0]
    return float(t.max() - t.min())


def _sections(mesh, origin: np.ndarray, axis: np.ndarray, ts: np.ndarray) -> list:
    """Per position t along ``axis`` from ``origin``: the closed loops of the cross-section as
    (perimeter mm, centroid) pairs."""
    out = []
    for t in ts:
        try:
            path = mesh.section(plane_origin=origin + t * axis, plane_normal=axis)
        except Exception:  # noqa: BLE001 - a degenerate section is an empty one
            path = None
        loops = []
        if path is not None:
            for poly in path.discrete:
                poly = np.asarray(poly)
                if len(poly) < 3 or np.linalg.norm(poly[0] - poly[-1]) > 1e-6 * (1 + np.ptp(poly)):
                    continue
                perimeter = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
                loops.append((perimeter, poly[:-1].mean(axis=0)))
        out.append(loops)
    return out


def find_wrist(mesh) -> dict:
    """The wrist of a hand: the narrowest single-loop cross-section along the long axis, in the part
    away from the fingers (the end whose sections split into the most loops).

    Returns
    -------
    dict
        ``origin``, ``normal`` (towards the fingers), ``circumference_mm``, ``axis``, ``length_mm``.
    """
    centre, axes = _principal_axes(mesh)
    axis = axes[0]
    t = mesh.vertices @ axis
    t0, t1 = float(t.min()), float(t.max())
    length = t1 - t0
    ts = np.linspace(t0, t1, SECTIONS + 2)[1:-1]
    origin = centre - (centre @ axis) * axis
    sections = _sections(mesh, origin, axis, ts)
    counts = np.array([len(s) for s in sections])
    third = len(ts) // 3
    if counts[-third:].max(initial=0) < counts[:third].max(initial=0):
        # the fingers lie at the low end: turn the axis round
        axis = -axis
        ts = -ts[::-1]
        sections = sections[::-1]
        counts = counts[::-1]
        t0 = -t1
    rel = (ts - t0) / length
    zone = (rel >= WRIST_ZONE[0]) & (rel <= WRIST_ZONE[1]) & (counts == 1)
    if not zone.any():
        raise InvalidInputError("could not find the wrist: no cross-section near the end away from the "
                                "fingers is a single loop; give the cut with --cut-plane X,Y,Z,NX,NY,NZ")
    candidates = np.flatnonzero(zone)
    perimeters = [sections[i][0][0] for i in candidates]
    # a closed scan's end is capped: the sections grow from the very end until the cap turns into the
    # arm; the wrist is the narrowest section after that
    first = 0
    while first + 1 < len(candidates) and candidates[first + 1] == candidates[first] + 1 \
            and perimeters[first + 1] > CAP_GROWTH * perimeters[first]:
        first += 1
    k = candidates[first + int(np.argmin(perimeters[first:]))]
    perimeter, point = sections[k][0]
    return {"origin": np.asarray(point, dtype=np.float64), "normal": axis.copy(),
            "circumference_mm": perimeter, "axis": axis.copy(), "length_mm": length,
            "position": float(rel[k]), "finger_loops": int(counts.max(initial=0))}


def yarn_reach(diameter: float, gap: float = 0.0, stitch: float = math.inf) -> float:
    """How far the knit reaches inwards from the surface it is laid on, mm: the layout's depth (for the
    diameter the yarn stage lays it out for, :func:`knitfab.yarn.stage.layout_diameter`) plus the
    yarn's radius."""
    from knitfab.yarn.generate import StitchLayout
    from knitfab.yarn.stage import layout_diameter

    laid = layout_diameter(diameter, gap, stitch) if gap > 0 else diameter
    return StitchLayout().depth * laid + 0.5 * diameter


def glove_surface(scan: Scan, options: GloveOptions, *, stitch_size: float, diameter: float,
                  gap: float = 0.0) -> GloveSurface:
    """The enlarged hand, cut at the wrist: the surface the glove is knitted on.

    Raises
    ------
    InvalidInputError
        No wrist found, or the cut leaves no single open surface.
    """
    import trimesh

    hand = scan.mesh
    if options.cut_plane is not None:
        x = np.asarray(options.cut_plane, dtype=np.float64)
        normal = x[3:] / np.linalg.norm(x[3:])
        cut = {"origin": x[:3], "normal": normal, "automatic": False}
        _, axes = _principal_axes(hand)
        axis = axes[0] if axes[0] @ normal >= 0 else -axes[0]
    else:
        wrist = find_wrist(hand)
        cut = {"origin": wrist["origin"], "normal": wrist["normal"], "automatic": True,
               "circumference_mm": wrist["circumference_mm"], "position_along_hand": wrist["position"]}
        axis = wrist["axis"]
    offset = options.ease + yarn_reach(diameter, gap, stitch_size)
    spacing = options.grid or float(np.clip(GRID_PER_STITCH * stitch_size, *GRID_MM))
    enlarged = offset_surface(hand, offset, spacing)
    # where the level set opened handles the hand does not have (windows in the web between fingers),
    # close it, by a growing radius
    genus = (2 - hand.euler_number) // 2
    closed_by = 0.0
    for factor in CLOSE_RADII:
        if (2 - enlarged.euler_number) // 2 <= genus:
            break
        closed_by = factor * spacing
        enlarged = offset_surface(hand, offset, spacing, close=closed_by)
    sliced = trimesh.intersections.slice_faces_plane(enlarged.vertices, enlarged.faces, plane_normal=cut["normal"],
                                                     plane_origin=cut["origin"])
    kept = trimesh.Trimesh(sliced[0], sliced[1], process=True) if len(sliced[1]) else None
    if kept is None or not len(kept.faces):
        raise InvalidInputError("the cut plane leaves nothing of the hand on its normal's side")
    parts = kept.split(only_watertight=False)
    if len(parts) > 1:
        kept = parts[int(np.argmax([p.area for p in parts]))]
    kept.merge_vertices()
    loops = _boundary_loops(np.asarray(kept.faces))
    if len(loops) != 1:
        raise InvalidInputError(f"the cut leaves the glove surface with {len(loops)} boundary loops, not the "
                                f"one cuff; move it with --cut-plane X,Y,Z,NX,NY,NZ")
    cuff = kept.vertices[loops[0]]
    cuff_length = loop_length(cuff)
    stats = {"offset_mm": offset, "grid_mm": spacing, "closed_by_mm": closed_by,
             "genus": int((2 - kept.euler_number - len(loops)) // 2), "faces": int(len(kept.faces)), "area_mm2": float(kept.area),
             "boundary_loops": len(loops), "cuff_circumference_mm": cuff_length,
             "euler": int(kept.euler_number)}
    cut = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in cut.items()}
    return GloveSurface(kept, cut, offset, axis, stats)


def offset_surface(mesh, offset: float, spacing: float, close: float = 0.0):
    """The level set at ``offset`` mm outside a closed surface, on a grid of ``spacing`` mm; with
    ``close`` > 0, closed morphologically by that radius (grown by ``close`` more, then shrunk back by
    it), which shuts gaps narrower than twice it: the thin windows a level set leaves in the web
    between two fingers that almost touch."""
    from skimage.measure import marching_cubes

    pad = offset + close + 3 * spacing
    lo = mesh.bounds[0] - pad
    hi = mesh.bounds[1] + pad
    shape = np.ceil((hi - lo) / spacing).astype(int) + 1
    if np.prod(shape) > 60_000_000:
        raise InvalidInputError(f"the level set of the enlarged hand needs a {shape[0]} x {shape[1]} x {shape[2]} "
                                f"grid at {spacing:g} mm; give a coarser grid")
    axes = [lo[i] + spacing * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)
    sdf = _signed_distance(mesh, grid).reshape(tuple(shape))
    level = offset
    if close > 0:
        grown = _largest(_marching(marching_cubes, sdf, offset + close, spacing, lo))
        sdf = _signed_distance(grown, grid).reshape(tuple(shape))
        level = -close
    surf = _largest(_marching(marching_cubes, sdf, level, spacing, lo))
    return surf


def _marching(marching_cubes, sdf, level, spacing, lo):
    import trimesh

    # no grid value exactly at the level (flat parts of a scan along the grid would give zero-area
    # triangles, whose removal opens holes)
    v = sdf - np.float32(level)
    tiny = np.float32(1e-4 * spacing)
    v[np.abs(v) < tiny] = tiny
    verts, faces, _, _ = marching_cubes(v, level=0.0, spacing=(spacing,) * 3)
    return trimesh.Trimesh(verts + lo, faces, process=True)


def _largest(surf):
    import trimesh

    parts = surf.split(only_watertight=False)
    if len(parts) > 1:
        surf = parts[int(np.argmax([p.area for p in parts]))]
    trimesh.repair.fix_normals(surf)
    if surf.volume < 0:
        surf.invert()
    return surf


def _signed_distance(mesh, points: np.ndarray) -> np.ndarray:
    """Signed distance (positive outside) of float32 points to a closed surface, by open3d."""
    import open3d as o3d

    scene = _scene(mesh)
    out = np.empty(len(points), dtype=np.float32)
    chunk = 4_000_000
    # the inside test casts rays; a closed surface needs one, one with holes left the vote of three
    samples = 1 if mesh.is_watertight else 3
    for s in range(0, len(points), chunk):
        q = o3d.core.Tensor(points[s:s + chunk])
        out[s:s + chunk] = scene.compute_signed_distance(q, nsamples=samples).numpy()
    return out


def _scene(mesh):
    """An open3d ray-casting scene of a trimesh surface."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    return scene


def check_fingers(surface: GloveSurface, stitch_size: float, *, printer=None) -> dict:
    """Refuse a glove surface with a finger too thin to knit at ``stitch_size``.

    The fingers are the loops of the cross-sections along the hand's axis where they split into
    several; a finger is too thin when its narrowest loop is under MIN_STITCHES_AROUND stitches round.

    Returns
    -------
    dict
        ``narrowest_mm`` (circumference), ``at`` (its centre, mm), ``stitches_around``.

    Raises
    ------
    InvalidInputError
        Naming the finger (where its narrowest section is), its circumference and the largest stitch
        size that would knit it (with ``printer``, the yarn that gives that stitch by default).
    """
    mesh = surface.mesh
    axis = np.asarray(surface.axis)
    t = mesh.vertices @ axis
    ts = np.linspace(t.min(), t.max(), SECTIONS + 2)[1:-1]
    sections = _sections(mesh, np.zeros(3), axis, ts)
    chains = _finger_chains(sections, ts)
    if not chains:
        return {"narrowest_mm": None, "at": None, "stitches_around": None, "fingers": 0}
    # a finger ends in a cap about its radius long, where the sections shrink to nothing: its
    # circumference is the smallest section before that
    narrowest = []
    for chain in chains:
        radius = float(np.median([p for p, _, _ in chain])) / (2 * np.pi)
        end = chain[-1][2]
        body = [x for x in chain if x[2] <= end - radius] or chain[:1]
        narrowest.append(min(body, key=lambda x: x[0]))
    p, c, _ = min(narrowest, key=lambda x: x[0])
    around = p / stitch_size
    out = {"narrowest_mm": p, "at": np.asarray(c).tolist(), "stitches_around": around, "fingers": len(chains),
           "finger_circumferences_mm": sorted(round(x[0], 1) for x in narrowest)}
    if around < MIN_STITCHES_AROUND:
        largest = p / MIN_STITCHES_AROUND
        extra = ""
        if printer is not None:
            thinnest = 4.0 * (printer.min_yarn_diameter + printer.min_gap)
            if thinnest <= largest:
                extra = (f" (the stitch is 4 x (yarn diameter + gap) by default: --yarn-diameter "
                         f"{printer.min_yarn_diameter:g} --gap {printer.min_gap:g} give {thinnest:.3g} mm)")
            else:
                extra = (f", under the {thinnest:.3g} mm that the thinnest yarn of {printer.name} needs: scale "
                         f"the hand up, or knit it with another --printer")
        raise InvalidInputError(
            f"the finger at ({', '.join(f'{v:.0f}' for v in c)}) mm is {p:.0f} mm round at its narrowest, "
            f"{around:.1f} stitches of {stitch_size:.3g} mm; a glove finger needs at least {MIN_STITCHES_AROUND}: "
            f"--stitch-size {math.floor(largest * 100) / 100:.2f} or smaller would knit it{extra}")
    return out


def _finger_chains(sections: list, ts: np.ndarray) -> list:
    """The fingers: loops of the sections, chained from section to section
    (a loop continues the chain whose last loop, one section before, lies nearest, within half its
    perimeter, unless several loops do: the chain splits there), kept where the chain ends in a tip (no loop near its last
    one in the next section; a chain of the palm ends where it splits into fingers). Per finger,
    (perimeter, centroid, position along the axis) from the palm towards the tip."""
    chains: list = []
    open_: list = []   # chains that reached the previous section
    for k, loops in enumerate(sections):
        claims = []
        for p, c in loops:
            best = None
            for i, chain in enumerate(open_):
                q, d, _, _ = chain[-1]
                gap = float(np.linalg.norm(c - d))
                if gap < 0.5 * q and p < 1.6 * q and (best is None or gap < best[0]):
                    best = (gap, i)
            claims.append(None if best is None else best[1])
        now = []
        for (p, c), i in zip(loops, claims):
            if i is None or claims.count(i) > 1:   # new, or one of the branches of a split
                chain = []
                chains.append(chain)
            else:
                chain = open_[i]
            chain.append((p, c, float(ts[k]), k))
            now.append(chain)
        open_ = now

    def tip(chain) -> bool:
        q, d, _, k = chain[-1]
        after = sections[k + 1] if k + 1 < len(sections) else []
        return not any(np.linalg.norm(c - d) < 0.5 * q for _, c in after)
    return [[x[:3] for x in c] for c in chains if len(c) >= 2 and tip(c)]


def fit_report(hand, solid_vertices: np.ndarray, surface: GloveSurface, ease: float,
               tolerance: float = 0.0) -> dict:
    """How the printed glove fits the hand: clearance of the yarn surface to the hand (signed: negative
    inside it) and the cuff against the hand's widest section. The clearance is measured on the
    print's mesh, which lies within ``tolerance`` mm of the tubes it stands for (the print report's
    mesh tolerance), so it keeps the ease where it is at least the ease less that."""
    d = _signed_distance(hand, np.asarray(solid_vertices, dtype=np.float32)).astype(np.float64)
    axis = np.asarray(surface.axis)
    origin = np.asarray(surface.cut["origin"])
    t = hand.vertices @ axis
    start = float(origin @ axis)
    ts = np.linspace(start, t.max(), SECTIONS + 2)[1:-1]
    widest = max((lp[0][0] for lp in _sections(hand, np.zeros(3), axis, ts) if len(lp) == 1), default=None)
    cuff = surface.stats["cuff_circumference_mm"]
    at = np.asarray(solid_vertices, dtype=np.float64)[int(np.argmin(d))] if len(d) else None
    return {"ease_mm": ease, "clearance_min_mm": float(d.min()), "clearance_median_mm": float(np.median(d)),
            "closest_at_mm": None if at is None else at.tolist(),
            "share_under_ease": float(np.mean(d < ease)), "share_inside_hand": float(np.mean(d < 0)),
            "clearance_at_least_ease": bool(d.min() >= ease - tolerance - 1e-9 * max(ease, 1.0)),
            "ease_tolerance_mm": tolerance, "cuts_into_hand": bool(d.min() < 0),
            "cuff_circumference_mm": cuff, "hand_widest_section_mm": widest,
            "cuff_over_widest": None if not widest else cuff / widest,
            "points_measured": int(len(d))}


class HandFit:
    """The print stage's check of a glove (``PrintOptions.accept``): its yarn must not cut into the hand.

    Part of each attempt's check, so that a run whose glove cuts into the hand tries its other seeds, as
    it does for a print whose gaps fail (the glove of hand_smpl_closed at --seed 0 cut 4.3 mm into a
    finger, at seed 1 it kept 1.98 mm from the hand).
    """

    def __init__(self, hand):
        self.hand = hand

    def __call__(self, vertices: np.ndarray) -> str | None:
        if not len(vertices):
            return None
        d = _signed_distance(self.hand, np.asarray(vertices, dtype=np.float32))
        k = int(np.argmin(d))
        if d[k] >= 0:
            return None
        at = ", ".join(f"{v:.1f}" for v in np.asarray(vertices)[k])
        return (f"the glove cuts into the hand: its yarn comes {-float(d[k]):.2f} mm inside it at ({at}) mm "
                f"({100 * float(np.mean(d < 0)):.1f}% of the yarn surface)")

    def describe(self) -> dict:
        """What run.json records of it."""
        return {"check": "the yarn does not cut into the hand", "hand_triangles": int(len(self.hand.faces))}

    def __deepcopy__(self, memo):
        return self     # immutable in use: dataclasses.asdict copies the options


GLOVE_FILE = "glove_surface.ply"


def run_glove(config, options: GloveOptions, *, progress=None, command: list | None = None):
    """The whole glove workflow: scan -> glove surface (``glove_surface.ply``) -> the knit chain of
    :func:`pipeline.runner.run` on it -> the fit of the print to the hand, added to run.json and
    the report.

    Parameters
    ----------
    config : RunConfig
        ``input_path`` is the scan; ``units`` and ``scale_to`` apply to it; the stitch size comes from
        ``stitch_size``, ``stitches`` (over the glove surface) or the printer.
    options : GloveOptions

    Returns
    -------
    RunSummary
        Of the knit run, with ``glove`` in its info.
    """
    import dataclasses
    import io
    import json
    import time

    from pipeline.artifacts import atomic_write, format_json
    from pipeline.runner import RunSummary, run

    if config.obstacle is not None:
        raise InvalidInputError(f"--obstacle: the glove relaxes onto the scanned hand ({config.input_path}); "
                                f"give no other obstacle")

    if not options.ease >= 0:
        raise InvalidInputError(f"--ease must be 0 or more mm, got {options.ease:g}")
    if options.cut_plane is not None:
        x = np.asarray(options.cut_plane, dtype=np.float64)
        if x.shape != (6,) or not np.all(np.isfinite(x)) or not np.linalg.norm(x[3:]) > 0:
            raise InvalidInputError("--cut-plane takes X,Y,Z,NX,NY,NZ: a point and a non-zero normal, mm")
    source = str(config.input_path)
    seconds = {}

    def say(fraction, message):
        if progress is not None:
            progress(fraction, f"glove: {message}")

    t = time.perf_counter()
    say(0.0, "reading and cleaning the scan")
    scan = load_scan(config.input_path, config.units, config.scale_to)
    for note in scan.notes:
        log.info("%s: %s", source, note)
    seconds["scan"] = time.perf_counter() - t
    printer = config.printer
    stitch = config.stitch_size or printer.default_stitch_size
    t = time.perf_counter()
    say(0.3, "enlarging the hand and cutting it at the wrist")
    surface = glove_surface(scan, options, stitch_size=stitch, diameter=printer.yarn_diameter, gap=printer.gap)
    if config.stitch_size is None and config.stitches is not None:
        stitch = math.sqrt(surface.stats["area_mm2"] / config.stitches)
    seconds["surface"] = time.perf_counter() - t
    cut = surface.cut
    log.info("%s: cut at (%s) mm, normal (%s)%s", source, ", ".join(f"{v:.1f}" for v in cut["origin"]),
             ", ".join(f"{v:.3f}" for v in cut["normal"]),
             f", the wrist, {cut['circumference_mm']:.0f} mm round" if cut["automatic"] else "")
    try:
        fingers = check_fingers(surface, stitch, printer=printer)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{source}: {exc}") from None
    out = Path(config.output_dir)
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"{out}: the output folder is a file; choose another -o")
    if (out / GLOVE_FILE).exists() and (out / GLOVE_FILE).resolve() == Path(config.input_path).resolve():
        raise InvalidInputError(f"{source}: the output {GLOVE_FILE} would overwrite the scan; choose another -o folder")
    out.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    surface.mesh.export(buffer, file_type="ply")
    glove_path = atomic_write(out / GLOVE_FILE, buffer.getvalue())
    # the knit relaxes onto the hand, as a worn glove does: its yarn keeps the ease from it
    from knitfab.yarn.simulate import Obstacle, RelaxYarnOptions

    relax = config.stage_options.get("relax") or RelaxYarnOptions()
    hand = Obstacle(scan.mesh.vertices, scan.mesh.faces, options.ease + 0.5 * printer.yarn_diameter, name="hand")
    stage_options = {**config.stage_options, "relax": dataclasses.replace(relax, obstacle=hand)}
    # and its print is checked for cutting into the hand with its gaps: a stitch mesh that does is one
    # more reason to try the next seed
    from printprep.stage import PrintOptions

    printing = config.stage_options.get("print") or PrintOptions()
    stage_options["print"] = dataclasses.replace(printing, accept=HandFit(scan.mesh))
    yarn = config.stage_options.get("yarn") or YarnOptions()
    if yarn.layout_surface is LayoutSurface.AUTO:
        # the yarn is laid out over the glove surface only: over the stitch mesh's flat faces (the other
        # layout surface) every glove tried failed its check, 0.7-3.5 minutes a try (docs/glove.md)
        stage_options["yarn"] = dataclasses.replace(yarn, layout_surface=LayoutSurface.MODEL)
    knit = dataclasses.replace(config, input_path=glove_path, units="mm", scale_to=None, stitch_size=stitch,
                               stitches=None, stage_options=stage_options)
    summary = run(knit, progress=progress, command=command)
    info = summary.info
    glove = {"scan": {"path": str(Path(config.input_path).resolve()), "kind": scan.kind, **scan.input_size,
                      "units": config.units, "scale_to": config.scale_to, "notes": scan.notes,
                      "length_mm": _long_extent(scan.mesh)},
             "cut": cut, "ease_mm": options.ease, "surface": surface.stats, "fingers": fingers,
             "seconds": seconds}
    solid = out / "print.stl"
    if "print" in info["counts"] and solid.exists():
        import trimesh

        t = time.perf_counter()
        say(0.95, "measuring the fit to the hand")
        printed = trimesh.load(solid, process=False)
        report_path = out / "report.json"
        report = json.loads(report_path.read_text()) if report_path.exists() else None
        tolerance = float(((report or {}).get("tolerance_mm") or {}).get("mesh") or 0.0)
        glove["fit"] = fit_report(scan.mesh, np.asarray(printed.vertices), surface, options.ease, tolerance)
        seconds["fit"] = time.perf_counter() - t
        if report is not None:
            report["glove"] = glove
            atomic_write(report_path, format_json(report))
            page = out / "report.html"
            if page.exists():
                atomic_write(page, _with_fit(page.read_text(), glove))
    info["glove"] = glove
    info["seconds"]["glove"] = seconds
    atomic_write(out / "run.json", format_json(info))
    outputs = (glove_path, *summary.outputs)
    return RunSummary(summary.output_dir, outputs, info)


def _with_fit(page: str, glove: dict) -> str:
    """report.html with a section on the fit of the glove."""
    import html

    fit = glove["fit"]
    cut = glove["cut"]
    rows = [("Ease asked", f"{glove['ease_mm']:g} mm"),
            ("Clearance, yarn surface to hand", f"smallest {fit['clearance_min_mm']:.2f} mm, median "
                                                f"{fit['clearance_median_mm']:.2f} mm"
                                                + (f" (the ease kept, within the print mesh's {fit['ease_tolerance_mm']:g} mm)"
                                                   if fit["clearance_at_least_ease"] else " (UNDER THE EASE)")),
            ("Cut", f"at ({', '.join(f'{v:.1f}' for v in cut['origin'])}) mm"
                    + (f", the wrist ({cut['circumference_mm']:.0f} mm round)" if cut["automatic"] else ", as given")),
            ("Cuff", f"{fit['cuff_circumference_mm']:.0f} mm round; the hand's widest section "
                     + ("-" if fit["hand_widest_section_mm"] is None else f"{fit['hand_widest_section_mm']:.0f} mm")),
            ("Narrowest finger", "-" if glove["fingers"]["narrowest_mm"] is None else
             f"{glove['fingers']['narrowest_mm']:.0f} mm round, {glove['fingers']['stitches_around']:.1f} stitches")]
    table = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    section = f"<h2>Glove fit</h2><table>{table}</table>\n"
    return page.replace("</body>", section + "</body>", 1) if "</body>" in page else page + section
