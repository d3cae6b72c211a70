"""Yarn solids with manifold3d: the union of each yarn's swept pieces.

Each piece of :class:`printprep.sweep.Sweep` is a closed mesh that does not
overlap itself, so manifold3d can take it as it is; a whole yarn is the
batch union of its pieces. manifold3d does not reject every bad mesh (NOTES:
an inside-out or self-intersecting mesh gets status ``NoError``), so
:func:`build_solids` checks, besides ``status()`` after every operation,
that every piece has a positive volume and that every yarn comes out as one
body of the genus its curve has (1 for a closed yarn, 0 for an open one).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from knitfab.errors import StageError
from printprep.sweep import Sweep

#: bodies of a yarn's union smaller than this share of its volume are specks, not yarn
SLIVER_SHARE = 1e-3


@dataclass(frozen=True)
class YarnSolid:
    """One yarn's solid.

    Attributes
    ----------
    yarn : int
    vertices : (v, 3) float64
        mm.
    triangles : (t, 3) int64
        Counter-clockwise from outside.
    samples : (t,) int64
        The centreline sample (index into ``Sweep.points``) each triangle was swept from.
    volume : float
        mm^3.
    genus : int
    components : int
        Bodies in the solid (1 for a good yarn).
    watertight : bool
        Every edge shared by exactly two triangles, consistently oriented.
    closed : bool
        The yarn's curve is closed.
    slivers : int
        Specks the union left beside the yarn (bodies of under :data:`SLIVER_SHARE` of its volume),
        dropped.
    """

    yarn: int
    vertices: np.ndarray
    triangles: np.ndarray
    samples: np.ndarray
    volume: float
    genus: int
    components: int
    watertight: bool
    closed: bool
    slivers: int = 0

    @property
    def ok(self) -> bool:
        """Watertight, one body, the genus of its curve, a positive volume."""
        return (self.watertight and self.components == 1 and self.volume > 0
                and self.genus == (1 if self.closed else 0))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def _check(manifold, what: str):
    import manifold3d

    status = manifold.status()
    if status != manifold3d.Error.NoError:
        raise StageError("print", f"manifold3d refused {what}: {status.name}")
    return manifold


def to_manifold(vertices: np.ndarray, triangles: np.ndarray, what: str, face_id: np.ndarray | None = None):
    """A ``manifold3d.Manifold`` of a closed triangle mesh, its status checked; ``face_id`` (t,) is
    carried by every triangle through later booleans."""
    import manifold3d

    extra = {} if face_id is None else {"face_id": np.ascontiguousarray(face_id, dtype=np.uint32)}
    mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
                           tri_verts=np.ascontiguousarray(triangles, dtype=np.uint32), **extra)
    return _check(manifold3d.Manifold(mesh), what)


def mesh_of(manifold) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (v, 3) float64, triangles (t, 3) int64, face_id (t,) int64) of a manifold."""
    mesh = manifold.to_mesh()
    return (np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64),
            np.asarray(mesh.face_id, dtype=np.int64))


def combine_meshes(meshes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One mesh of several: (vertices (v, 3) float64, triangles (t, 3) int64, owner (t,) int64), where
    ``owner`` is the index of the mesh each triangle came from. ``meshes``: (vertices, triangles) pairs."""
    meshes = list(meshes)
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes])
    V = np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in meshes])
    F = np.concatenate([np.asarray(t, dtype=np.int64) + offsets[k] for k, (_, t) in enumerate(meshes)])
    owner = np.repeat(np.arange(len(meshes)), [len(t) for _, t in meshes])
    return V, F, owner


def watertight(triangles: np.ndarray) -> bool:
    """Every directed edge appears once and its reverse once: closed and consistently oriented."""
    if len(triangles) == 0:
        return False
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    n = int(t.max()) + 1
    key = np.sort(e[:, 0] * n + e[:, 1])
    rev = np.sort(e[:, 1] * n + e[:, 0])
    return bool(np.all(key[1:] != key[:-1]) and np.array_equal(key, rev))


def piece_manifolds(sweep: Sweep, yarn: int) -> list:
    """The checked manifolds of yarn ``yarn``'s pieces, in order along it."""
    out = []
    for q in np.flatnonzero(sweep.piece_yarn == yarn):
        v, t, samples = sweep.piece_mesh(int(q))
        m = to_manifold(v, t, f"yarn {yarn + 1}, piece {int(q) + 1}", face_id=samples)
        if not m.volume() > 0:
            raise StageError("print", f"yarn {yarn + 1}, piece {int(q) + 1}: the swept mesh is inside out "
                                      f"(volume {m.volume():.3g} mm^3); this is a bug, please report it")
        out.append(m)
    return out


def yarn_solid(sweep: Sweep, yarn: int) -> tuple[YarnSolid, object]:
    """(YarnSolid, manifold) of one yarn: the batch union of its pieces."""
    import manifold3d

    pieces = piece_manifolds(sweep, yarn)
    if not pieces:
        raise StageError("print", f"yarn {yarn + 1} has no samples to sweep")
    solid = _check(manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add),
                   f"the union of yarn {yarn + 1}'s {len(pieces)} pieces")
    v, t, samples = mesh_of(solid)
    labels = body_labels(t, len(v))
    slivers = 0
    if len(labels) and labels.max() > 0:
        # where a yarn runs into itself the union can leave specks of a few triangles beside the yarn:
        # bodies of under SLIVER_SHARE of its volume are dropped (and counted)
        volume = np.bincount(labels, weights=signed_volumes(v, t))
        keep_body = volume > SLIVER_SHARE * volume.sum()
        slivers = int((~keep_body).sum())
        if slivers:
            keep = keep_body[labels]
            solid = _check(to_manifold(v, t[keep], f"yarn {yarn + 1} without its specks", face_id=samples[keep]),
                           f"yarn {yarn + 1} without its specks")
            v, t, samples = mesh_of(solid)
            labels = body_labels(t, len(v))
    parts = int(labels.max()) + 1 if len(labels) else 0
    return YarnSolid(yarn, v, t, samples, float(solid.volume()), int(solid.genus()), parts, watertight(t),
                     bool(sweep.closed[yarn]), slivers), solid


def signed_volumes(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) each triangle's signed volume with the origin (they sum to a closed mesh's volume)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def build_solids(sweep: Sweep, *, progress=None, threads: int = 2) -> tuple[list[YarnSolid], list]:
    """The solid of every yarn.

    Parameters
    ----------
    sweep : Sweep
    progress : callable, optional
        ``progress(fraction, message)``.
    threads : int
        Yarns built at once (manifold3d releases the GIL).

    Returns
    -------
    solids : list of YarnSolid
    manifolds : list of manifold3d.Manifold
        The same solids, for the checks.

    Raises
    ------
    StageError
        manifold3d refused a mesh or a union, or a piece came out inside out.
    """
    n = sweep.n_yarns
    results = [None] * n
    done = 0
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        futures = {pool.submit(yarn_solid, sweep, k): k for k in range(n)}
        for future in futures:
            k = futures[future]
            results[k] = future.result()
            done += 1
            if progress is not None:
                progress(done / max(n, 1), f"yarn {done} of {n}")
    return [r[0] for r in results], [r[1] for r in results]


def body_labels(triangles: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """(t,) the connected body of each triangle (triangles sharing a vertex are one body), numbered 0, 1, ..."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0:
        return np.zeros(0, dtype=np.int64)
    n = int(t.max()) + 1 if n_vertices is None else n_vertices
    rows = np.concatenate([t[:, 0], t[:, 1]])
    cols = np.concatenate([t[:, 1], t[:, 2]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    return np.unique(label[t[:, 0]], return_inverse=True)[1].reshape(-1)


def bodies(triangles: np.ndarray, n_vertices: int | None = None) -> int:
    """Connected bodies of a triangle mesh (triangles sharing a vertex are one body)."""
    labels = body_labels(triangles, n_vertices)
    return int(labels.max()) + 1 if len(labels) else 0


def self_contact(sweep: Sweep, yarn: int) -> tuple | None:
    """Where yarn ``yarn``'s tube touches itself (two samples closer than the diameter though more than
    half a turn of the radius apart along it): the midpoint (3,) and the distance, or None."""
    from printprep.sweep import far_pairs

    P = sweep.centreline(yarn)
    if len(P) < 3:
        return None
    pairs = far_pairs(P, bool(sweep.closed[yarn]), sweep.diameter, 0.5 * np.pi * sweep.diameter)
    if len(pairs) == 0:
        return None
    d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
    k = int(np.argmin(d))
    return tuple((0.5 * (P[pairs[k, 0]] + P[pairs[k, 1]])).tolist()), float(d[k])


def fused_components(manifolds: list, yarn_of_face=None) -> tuple[int, list]:
    """Bodies in the union of all yarn solids (as many as there are yarns when none fuses with another),
    and, with ``yarn_of_face`` (a function from the triangles' face ids to their yarns), the groups of
    yarns that came out as one body (lists of 0-based yarns, at most 20 groups)."""
    import manifold3d

    if not manifolds:
        return 0, []
    union = _check(manifold3d.Manifold.batch_boolean(list(manifolds), manifold3d.OpType.Add),
                   "the union of all yarns")
    _, triangles, face_id = mesh_of(union)
    labels = body_labels(triangles)
    n = int(labels.max()) + 1 if len(labels) else 0
    groups = []
    if yarn_of_face is not None and n < len(manifolds):
        yarn = np.asarray(yarn_of_face(face_id))
        pairs = np.unique(np.stack([labels, yarn], 1), axis=0)
        body, count = np.unique(pairs[:, 0], return_counts=True)
        for b in body[count > 1][:20]:
            groups.append(sorted(int(y) for y in pairs[pairs[:, 0] == b, 1]))
    return n, groups
