"""Turn the triangles read from a file into a valid knitfab input surface, or
say precisely why that is impossible.

A valid input is a triangle mesh whose every edge borders one or two faces,
whose every vertex has one fan of faces around it, and whose faces are
consistently oriented, with closed parts facing outward. The remesh stage
(paper, Section 4) takes one connected component of such a mesh at a time.

Everything here is a pure function of arrays: no file I/O, no printing.
Recoverable oddities come back as warning strings; anything else raises
:class:`~knitfab.errors.InvalidInputError` naming ``source``.
"""

from __future__ import annotations

import numpy as np

from knitfab import topology
from knitfab.errors import InvalidInputError
from knitfab.mesh import PolyMesh, TriMesh

#: Vertices closer than this fraction of the bounding-box diagonal are one
#: point, and a face with an area under (WELD_TOLERANCE x diagonal)^2 has none.
WELD_TOLERANCE = 1e-9


def clean_and_validate(vertices, faces, *, source: str) -> tuple[TriMesh, list[str]]:
    """Clean a triangle mesh and check that knitfab can work on it.

    Cleaning, each step reported in the warnings: drop vertices no face uses;
    weld coincident vertices (exact duplicates, and those within
    ``WELD_TOLERANCE`` of the bounding-box diagonal); drop degenerate faces
    (a repeated vertex or zero area) and duplicate faces; make the face
    orientation consistent within each component; turn closed components
    whose normals point inward outside-out (signed volume > 0). A vertex
    where parts of the surface touch only at a point (a non-manifold vertex)
    is split, one copy per part: the repair is local and unambiguous. A
    non-manifold edge has no such repair (which faces pair up?): it is
    refused.

    Welding a collapsed edge (coincident vertices joined by zero-area faces)
    is an edge collapse: the faces that lose a corner go, the surface stays
    manifold. A set of coincident vertices that are each already enclosed by
    faces, and whose welding would leave a non-manifold vertex or edge, is
    kept apart: the file evidently meant distinct surface points there (such
    as where two parts of a CAD model touch).

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions, in the file's units.
    faces : (m, 3) int
        Vertex indices of each triangle (0-based).
    source : str
        Name of the file, for messages.

    Returns
    -------
    mesh : TriMesh
        The cleaned mesh, in the same units and frame as ``vertices``.
    warnings : list of str
        One line per cleaning step that changed something.

    Raises
    ------
    InvalidInputError
        When there are no faces, a face refers to a missing vertex, a used
        vertex has a NaN or infinite coordinate, the total area is zero, an
        edge is shared by three or more faces, or the surface is not
        orientable.
        The message names ``source``, the count and one location.
    """
    vertices, faces = _as_arrays(vertices, faces, source)
    warnings: list[str] = []
    n_input_vertices = len(vertices)
    if len(faces) == 0:
        raise InvalidInputError(f"{source}: no faces (read {_count(n_input_vertices, 'vertex', 'vertices')} "
                                f"and no face)")
    _check_indices(faces, n_input_vertices, source)

    used_mask = np.zeros(n_input_vertices, dtype=bool)
    used_mask[faces.ravel()] = True
    bad_mask = used_mask & ~np.isfinite(vertices).all(axis=1)
    if bad_mask.any():
        first = int(np.flatnonzero(bad_mask)[0])
        raise InvalidInputError(
            f"{source}: {_count(int(bad_mask.sum()), 'vertex has', 'vertices have')} NaN or infinite coordinates, "
            f"e.g. vertex {first + 1} (counting from 1 in file order)")
    n_unused = n_input_vertices - int(used_mask.sum())
    if n_unused:
        warnings.append(f"dropped {_count(n_unused, 'vertex', 'vertices')} that no face uses")
    vertices, faces = _compact(vertices, faces)

    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    area_tol = (WELD_TOLERANCE * diagonal) ** 2
    if diagonal == 0.0 or not np.any(_triangle_areas(vertices, faces) > area_tol):
        which = "its only face is" if len(faces) == 1 else f"all {len(faces)} faces are"
        raise InvalidInputError(f"{source}: the surface has zero area ({which} degenerate)")

    is_soup = len(vertices) == 3 * len(faces)
    faces, weld_warnings = _weld(vertices, faces, WELD_TOLERANCE * diagonal, quiet=is_soup)
    warnings += weld_warnings
    faces, face_warnings = _drop_bad_faces(vertices, faces, area_tol)
    warnings += face_warnings
    vertices, faces = _compact(vertices, faces)

    mesh = TriMesh(vertices, faces)
    topo = topology.edge_topology(mesh)
    _check_manifold(mesh, topo, source)
    vertices, faces, split = topology.split_non_manifold_vertices(mesh, topo)
    if len(split):
        n_split = _count(len(split), "non-manifold vertex", "non-manifold vertices")
        warnings.append(f"split {n_split} where parts of the surface touch only at a point, e.g. at "
                        f"{_point(mesh.vertices[split[0]])}: each part there has its own copy of the vertex "
                        f"(the parts are knitted apart; their yarns may come close there)")
        mesh = TriMesh(vertices, faces)
        topo = topology.edge_topology(mesh)
    faces, orient_warnings = _orient(mesh, topo, source)
    warnings += orient_warnings
    return TriMesh(vertices, faces), warnings


def fill_holes(mesh: TriMesh, loops=None) -> tuple[TriMesh, list[np.ndarray]]:
    """Close boundary loops with a fan of triangles round each loop's centroid.

    A cap is one new vertex and one triangle per loop edge, oriented like the
    faces around the loop; the remesh stage resamples it like the rest of the
    surface. Meant for the holes of scans (missing patches); a rim meant to be
    open is closed as well.

    Parameters
    ----------
    mesh : TriMesh
        A manifold, consistently oriented mesh (as :func:`clean_and_validate`
        returns).
    loops : list of (k,) int, optional
        The loops to close (from :func:`knitfab.topology.boundary_loops`);
        default: every one.

    Returns
    -------
    mesh : TriMesh
        The mesh with its holes capped (``mesh`` itself when it has none).
    loops : list of (k,) int
        The boundary loops that were closed, as vertex indices of ``mesh``.
    """
    loops = topology.boundary_loops(mesh) if loops is None else list(loops)
    if not loops:
        return mesh, []
    vertices = [np.asarray(mesh.vertices)]
    faces = [np.asarray(mesh.faces)]
    n = mesh.n_vertices
    for ring in loops:
        vertices.append(mesh.vertices[ring].mean(axis=0)[None])
        # the loop runs along its faces' edges a -> b: the cap's faces take b -> a
        faces.append(np.c_[np.roll(ring, -1), ring, np.full(len(ring), n)])
        n += 1
    return TriMesh(np.concatenate(vertices), np.concatenate(faces)), loops


def triangulate_polygons(mesh: PolyMesh) -> np.ndarray:
    """Split the faces of a polygon mesh into triangles without making new edges twice.

    A quad is split along its diagonal 0-2 unless that diagonal already is
    an edge of the mesh or another quad's diagonal (two quads with the same
    pair of opposite corners); it is then split along 1-3. Larger polygons
    are fan-triangulated from their first corner. Orientation is kept.

    Parameters
    ----------
    mesh : PolyMesh
        Faces of 3 or more corners.

    Returns
    -------
    (t, 3) int64
        Triangles, face by face in mesh order (a k-gon gives k - 2).
    """
    triangles = mesh.triangulate().faces.astype(np.int64)
    sizes = mesh.face_sizes().astype(np.int64)
    quads = np.flatnonzero(sizes == 4)
    if len(quads) == 0:
        return triangles
    n = max(mesh.n_vertices, 1)

    def key(a, b):
        return np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)

    halfedges = mesh.halfedges()
    corners = mesh.face_vertices[mesh.face_offsets[quads][:, None] + np.arange(4)].astype(np.int64)
    diagonal = key(corners[:, 0], corners[:, 2])
    keep = ~np.isin(diagonal, key(halfedges[:, 0], halfedges[:, 1]))
    first = np.zeros(len(quads), dtype=bool)
    first[np.flatnonzero(keep)[np.unique(diagonal[keep], return_index=True)[1]]] = True
    switch = ~first
    row = (np.cumsum(sizes - 2) - (sizes - 2))[quads[switch]]
    c = corners[switch]
    triangles[row] = c[:, [1, 2, 3]]
    triangles[row + 1] = c[:, [1, 3, 0]]
    return triangles


def split_components(mesh: TriMesh) -> list[TriMesh]:
    """Split a mesh into its connected components.

    Parameters
    ----------
    mesh : TriMesh
        Any triangle mesh.

    Returns
    -------
    list of TriMesh
        One mesh per component (faces joined through shared vertices), in the
        order of each component's first face; each keeps only its own
        vertices, in their original order.
    """
    n_components, face_label = topology.face_components(mesh)
    if n_components <= 1:
        return [mesh] if mesh.n_faces else []
    order = np.argsort(face_label, kind="stable")
    ends = np.cumsum(np.bincount(face_label, minlength=n_components))
    parts = []
    for face_index in np.split(order, ends[:-1]):
        used, local = np.unique(mesh.faces[face_index], return_inverse=True)
        parts.append(TriMesh(mesh.vertices[used], local.reshape(-1, 3)))
    return parts


def _as_arrays(vertices, faces, source: str) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.size == 0:
        vertices = vertices.reshape(0, 3)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InvalidInputError(f"{source}: vertices must be 3D points, got an array of shape {vertices.shape}")
    faces = np.asarray(faces)
    if faces.size == 0:
        faces = faces.reshape(0, 3)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InvalidInputError(f"{source}: faces must be triangles, got an array of shape {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise InvalidInputError(f"{source}: face vertex indices must be integers, got {faces.dtype}")
    return vertices, faces.astype(np.int64)


def _check_indices(faces: np.ndarray, n_vertices: int, source: str) -> None:
    bad = (faces < 0) | (faces >= n_vertices)
    if bad.any():
        face, corner = np.argwhere(bad)[0]
        n_bad = _count(int(bad.any(axis=1).sum()), "face refers", "faces refer")
        raise InvalidInputError(
            f"{source}: {n_bad} to missing vertices, e.g. triangle {face + 1} uses vertex index "
            f"{faces[face, corner]}, but there are {n_vertices} vertices")


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unused vertices, keeping the others in order."""
    used, local = np.unique(faces, return_inverse=True)
    if len(used) == len(vertices):
        return vertices, faces
    return vertices[used], local.reshape(-1, 3)


def _row_groups(rows: np.ndarray) -> np.ndarray:
    """(n,) int64: a label per row of an (n, k) int array, equal rows alike,
    labels numbered in sorted row order (a fast ``unique(axis=0)``)."""
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    new_row = np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)]
    group = np.empty(len(rows), dtype=np.int64)
    group[order] = np.cumsum(new_row) - 1
    return group


def _triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    return TriMesh(vertices, faces).face_areas()


def _count(n: int, singular: str, plural: str) -> str:
    return f"{n} {singular if n == 1 else plural}"


def _point(p) -> str:
    return "(" + ", ".join(f"{float(x):.6g}" for x in p) + ")"


def _weld(vertices: np.ndarray, faces: np.ndarray, tol: float, *, quiet: bool) -> tuple[np.ndarray, list[str]]:
    """Give coincident vertices one index (see :func:`clean_and_validate`).

    Welding a collapsed edge (two coincident vertices joined by zero-area
    faces) is an edge collapse and keeps the surface manifold. A set of
    coincident vertices whose welding leaves a non-manifold vertex or edge,
    and whose members were each enclosed by faces, is kept apart. ``quiet``
    suppresses the merge warning for triangle soups (STL), where every vertex
    is duplicated by design.
    """
    n = len(vertices)
    # grid cells of size tol, counted from the box corner (at most 1 / WELD_TOLERANCE per axis)
    group = _row_groups(np.floor((vertices - vertices.min(axis=0)) / tol + 0.5).astype(np.int64))
    group_size = np.bincount(group)
    duplicate_mask = group_size[group] > 1
    if not duplicate_mask.any():
        return faces, []
    topo = topology.edge_topology(TriMesh(vertices, faces))
    open_mask = np.zeros(n, dtype=bool)
    open_mask[topo.edges[topo.edge_count != 2].ravel()] = True
    # groups whose every member is enclosed by faces may be kept apart
    enclosed_group = np.bincount(group, weights=open_mask, minlength=len(group_size)) == 0
    apart_group = np.zeros(len(group_size), dtype=bool)
    for _ in range(2):
        key = np.where(apart_group[group], len(group_size) + np.arange(n), group)
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        representative = first[inverse.ravel()]
        welded = representative[faces]
        welded = welded[~_repeated_vertex(welded)]
        bad = _non_manifold_points(TriMesh(vertices, welded))
        newly_apart = np.unique(group[bad])
        newly_apart = newly_apart[enclosed_group[newly_apart] & (group_size[newly_apart] > 1)
                                  & ~apart_group[newly_apart]]
        if len(newly_apart) == 0:
            break
        apart_group[newly_apart] = True
    warnings = []
    n_merged = n - len(first)
    if n_merged and not quiet:
        warnings.append(f"merged {_count(n_merged, 'duplicate vertex', 'duplicate vertices')} (coincident within "
                        f"{WELD_TOLERANCE:g} of the model size)")
    if apart_group.any():
        example = vertices[np.flatnonzero(apart_group[group])[0]]
        n_sets = _count(int(apart_group.sum()), "set", "sets")
        warnings.append(f"kept {n_sets} of coincident vertices apart, e.g. at {_point(example)}: "
                        f"welding them would make the surface touch itself there")
    return representative[faces], warnings


def _repeated_vertex(faces: np.ndarray) -> np.ndarray:
    return (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])


def _non_manifold_points(mesh: TriMesh) -> np.ndarray:
    """Vertices that are non-manifold or lie on a non-manifold edge."""
    topo = topology.edge_topology(mesh)
    on_bad_edge = topo.edges[topology.non_manifold_edges(mesh, topo)].ravel()
    return np.union1d(on_bad_edge, topology.non_manifold_vertices(mesh, topo))


def _drop_bad_faces(vertices: np.ndarray, faces: np.ndarray, area_tol: float) -> tuple[np.ndarray, list[str]]:
    """Drop degenerate faces (repeated vertex or zero area), then duplicate faces."""
    warnings = []
    degenerate = _repeated_vertex(faces) | (_triangle_areas(vertices, faces) <= area_tol)
    if degenerate.any():
        example = vertices[faces[np.flatnonzero(degenerate)[0], 0]]
        n_bad = _count(int(degenerate.sum()), "degenerate face", "degenerate faces")
        warnings.append(f"dropped {n_bad} (a repeated vertex or zero area), e.g. at {_point(example)}")
        faces = faces[~degenerate]
    group = _row_groups(np.sort(faces, axis=1))
    keep = np.zeros(len(faces), dtype=bool)
    keep[np.unique(group, return_index=True)[1]] = True
    if not keep.all():
        example = vertices[faces[np.flatnonzero(~keep)[0], 0]]
        n_bad = _count(int((~keep).sum()), "duplicate face", "duplicate faces")
        warnings.append(f"dropped {n_bad} (the same three vertices as another face), e.g. at {_point(example)}")
        faces = faces[keep]
    return faces, warnings


def _check_manifold(mesh: TriMesh, topo: topology.EdgeTopology, source: str) -> None:
    bad_edges = topology.non_manifold_edges(mesh, topo)
    if len(bad_edges):
        a, b = mesh.vertices[topo.edges[bad_edges[0]]]
        n_bad = _count(len(bad_edges), "non-manifold edge", "non-manifold edges")
        raise InvalidInputError(
            f"{source}: {n_bad} (shared by 3 or more faces), e.g. the edge from {_point(a)} to {_point(b)}; "
            f"every edge must border at most two faces")


def _orient(mesh: TriMesh, topo: topology.EdgeTopology, source: str) -> tuple[np.ndarray, list[str]]:
    """Consistent orientation per component, closed components facing outward."""
    flip, orientable = topology.orient_faces(mesh)
    faces = mesh.faces.astype(np.int64)
    if not orientable:
        flipped = np.where(flip[:, None], faces[:, ::-1], faces)
        conflicts = topology.orientation_conflicts(TriMesh(mesh.vertices, flipped))
        where = ""
        if len(conflicts):
            edge = topology.edge_topology(TriMesh(mesh.vertices, flipped)).edges[conflicts[0]]
            a, b = mesh.vertices[edge]
            where = f", e.g. around the edge from {_point(a)} to {_point(b)}"
        raise InvalidInputError(
            f"{source}: the surface is not orientable (like a Moebius strip): its faces cannot all be "
            f"given one consistent side{where}; knitting needs a two-sided surface")
    n_components, face_label = topology.face_components(mesh, topo)
    component_size = np.bincount(face_label, minlength=n_components)
    # flip the minority of each component, so that a mostly right file stays as it was
    n_flip = np.bincount(face_label, weights=flip, minlength=n_components)
    flip = flip ^ (n_flip > component_size / 2)[face_label]
    warnings = []
    if flip.any():
        touched = np.unique(face_label[flip])
        warnings.append(f"made face orientation consistent: flipped {_count(int(flip.sum()), 'face', 'faces')} in "
                        f"{_components_text(touched, n_components)}")
    faces = np.where(flip[:, None], faces[:, ::-1], faces)

    # closed components: outward normals (positive signed volume)
    corner_face = np.repeat(np.arange(len(faces)), 3)
    open_component = np.zeros(n_components, dtype=bool)
    open_component[face_label[corner_face[topo.edge_count[topo.halfedge_edge] == 1]]] = True
    p = mesh.vertices[faces]
    volume = np.bincount(face_label, weights=np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0,
                         minlength=n_components)
    inward = ~open_component & (volume < 0)
    if inward.any():
        faces = np.where(inward[face_label][:, None], faces[:, ::-1], faces)
        warnings.append(f"turned {_components_text(np.flatnonzero(inward), n_components)} outside-out "
                        f"(closed, normals pointed inward)")
    return faces, warnings


def _components_text(indices: np.ndarray, n_components: int) -> str:
    if n_components == 1:
        return "the surface"
    shown = ", ".join(str(int(i) + 1) for i in indices[:5])
    more = f" and {len(indices) - 5} more" if len(indices) > 5 else ""
    return f"{'component' if len(indices) == 1 else 'components'} {shown}{more} of {n_components}"
