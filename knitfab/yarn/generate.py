"""Yarn curves from a stitch mesh (paper, Section 8; Fig. 15).

Every face gets the yarn of its stitch type, laid out in a *reference
polygon* (a unit square for knit and row-end quads, a pentagon with unit
edges for increases and decreases) and carried onto the face by a smooth map
(bilinear for quads, mean value coordinates for pentagons), with an offset
along the interpolated vertex normal for the depth. Yarn parts that cross
sit on opposite sides of the surface by more than a yarn diameter.

The layout of a knit stitch, in its face (x from the left wale edge to the
right one, y from the bottom course edge to the top one), front = outside:

- the row's yarn crosses each wale edge once, low, in front (``+depth``);
- it passes *over* the side of the loop that comes up from the stitch below,
  dives behind it at the stitch's *neck*, rises behind as the left leg,
  leaves through the top edge and forms this stitch's loop head in the face
  above, comes back down as the right leg and out over the other side;
- the head of the stitch below, in this face: it enters through the bottom
  edge behind (``-depth``), widens, comes to the front above the neck and
  closes over the legs. So the legs pass under the head and the row's yarn
  passes over its lower sides: the new loop is pulled through the old one.

An increase pulls one loop with two heads through the loop below (its
legs pass through the old loop; between the heads the yarn dips behind, just
above the old crown); a decrease passes its left leg through the left loop
below and its right leg through the right one, so both are caught. A row-end quad joins its two wale edges (the row turns to the
next one) and passes the loop from below straight through to its top edge.

Yarn parts meet exactly at face edges: each edge's crossing points are
computed once, per edge, and both faces use them. The key points of a yarn,
in the order it visits them, are joined by a centripetal Catmull-Rom curve
(continuous position and tangent) and resampled at about half a yarn
diameter.

Where a top edge sends its loop nowhere (an open boundary, or a
wale-direction mismatch where the face across has its top there too) the
loop turns inside the face; where a bottom edge receives none, the row's
yarn takes the same path with nothing to pass through.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from knitfab.errors import StageError
from knitfab.knitmesh import Role, Stitch, StitchMesh
from knitfab.topology import edge_topology, halfedge_twins
from knitfab.yarn.curves import arc_lengths, catmull_rom, resample

_W, _B, _T = int(Role.WALE), int(Role.BOTTOM), int(Role.TOP)
_KNIT, _INC, _DEC, _END = (int(s) for s in (Stitch.KNIT, Stitch.INCREASE, Stitch.DECREASE, Stitch.ROW_END))


@dataclass(frozen=True)
class StitchLayout:
    """Where the yarn runs inside a stitch, in fractions of the stitch and yarn diameters.

    The defaults were chosen by maximising the smallest distance between
    non-neighbouring yarn parts of a flat stockinette with yarn diameter /
    stitch width = 0.208 (``printprep.printers``: a stitch is 4 x (diameter +
    gap)); ``benchmarks/yarn.py`` measures it on real models.

    Attributes
    ----------
    wale_height : float
        Height of the wale-edge crossing above the bottom edge.
    over_x, over_y : float
        Point where the row's yarn passes over the side of the loop below
        (from the left wale edge), in the bottom edge's frame.
    neck_half_width, neck_height : float
        The neck: where the legs pass behind the loop below.
    edge_half_width : float
        Half the distance between the two legs where they cross a course edge.
    head_half_width, head_widest : float
        Half width of a loop head and the height of its widest point above
        the bottom edge of the face it lies in.
    head_height : float
        Height of the crown of a loop head above that edge.
    depth : float
        Distance of the yarn parts in front and behind from the surface, in
        yarn diameters.
    """

    wale_height: float = 0.098
    over_x: float = 0.269
    over_y: float = 0.154
    neck_half_width: float = 0.123
    neck_height: float = 0.286
    edge_half_width: float = 0.354
    head_half_width: float = 0.373
    head_widest: float = 0.297
    head_height: float = 0.662
    depth: float = 0.697


@dataclass(frozen=True, eq=False)
class YarnModel:
    """Yarn centrelines.

    Attributes
    ----------
    curves : list of (k, 3) float64
        Control points of each curve (uniform Catmull-Rom, as in BCC), mm.
    closed : (n,) bool
        True for closed curves.
    diameter : float
        Yarn diameter in mm.
    stats : dict
        Counts and seconds.
    provenance : Provenance or None
        Where each stitch's parts lie along the curves (for the topology
        check); None for curves read from a file.
    """

    curves: list
    closed: np.ndarray
    diameter: float
    stats: dict = field(default_factory=dict)
    provenance: "Provenance | None" = None

    @property
    def n_curves(self) -> int:
        return len(self.curves)

    @property
    def n_points(self) -> int:
        return int(sum(len(c) for c in self.curves))


@dataclass(frozen=True, eq=False)
class Provenance:
    """Where the parts of each stitch lie along the yarn curves, as arc lengths.

    Arc lengths are measured along the curves as built (before resampling).
    The resampled control points are evenly spaced in that arc length, so
    arc length / ``spacing`` is the parameter of a point on the output
    curve: control point i at parameter i.

    Attributes
    ----------
    loops : (k, 5) float
        Per loop received through a bottom edge: curve, arc length where it
        crosses that edge going up, where it crosses it coming back, the
        face that receives it and its bottom half-edge (corner).
    own : (m, 3) float
        Per face: curve, first and last arc length of the face's own yarn
        (from its entry wale crossing to its exit wale crossing).
    spacing : (n,) float
        Arc length between consecutive control points of each curve.
    stitch : (m,) int8
        Stitch type of each face.
    """

    loops: np.ndarray
    own: np.ndarray
    spacing: np.ndarray
    stitch: np.ndarray


# ---------------------------------------------------------------- reference polygons

#: canonical role sequences and their reference polygons (counter-clockwise)
_CANONICAL = {
    _KNIT: ((_W, _B, _W, _T), np.array([[0, 1], [0, 0], [1, 0], [1, 1]], dtype=np.float64)),
    _INC: ((_W, _B, _W, _T, _T), np.array([[-0.5, 1], [0, 0], [1, 0], [1.5, 1], [0.5, 1]], dtype=np.float64)),
    _DEC: ((_W, _B, _B, _W, _T), np.array([[0, 1], [-0.5, 0], [0.5, 0], [1.5, 0], [1, 1]], dtype=np.float64)),
}
#: samples per control interval of the dense Catmull-Rom curve a yarn is resampled from
_DENSE = 8

_ROW_END_SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)


def _canonical_rotation(roles: list[int], stitch: int) -> int:
    """Offset r such that ``roles[(i + r) % n]`` is the canonical pattern of ``stitch``."""
    n = len(roles)
    if stitch == _END:
        for r in range(n):
            if roles[r] == _W and roles[(r + 1) % n] == _W:
                return r
    else:
        want = _CANONICAL[stitch][0]
        for r in range(n):
            if tuple(roles[(i + r) % n] for i in range(n)) == want:
                return r
    raise StageError("yarn", f"a {Stitch(stitch).json_name} face has edge roles {roles} that do not match "
                             f"its stitch type (the stitch mesh is invalid; run knitfab check on it)")


def canonical_corners(sm: StitchMesh) -> tuple[np.ndarray, np.ndarray]:
    """Every face's corners in the canonical role order of its stitch type.

    Returns
    -------
    rot : (m,) int64
        Offset r such that corner ``r + i`` (cyclic) of the face is canonical corner i.
    canon : (m, 5) int64
        Vertex of each canonical corner, -1 past the face's size.

    Raises
    ------
    StageError
        A face whose roles do not match its stitch type (names it).

    Notes
    -----
    Vectorised over the faces and the five possible offsets.
    """
    off = sm.face_offsets.astype(np.int64)
    fv = sm.face_vertices.astype(np.int64)
    role = sm.halfedge_role.astype(np.int64)
    sizes = np.diff(off)
    stitch = sm.stitch.astype(np.int64)
    m = len(sizes)
    col = np.arange(5)[None, :]
    rot = np.full(m, -1, dtype=np.int64)
    for r in range(5):
        rolled = role[off[:-1, None] + (r + col) % sizes[:, None]]
        free = rot < 0
        for kind, (pattern, _) in _CANONICAL.items():
            n = len(pattern)
            hit = free & (stitch == kind) & (sizes == n) & np.all(rolled[:, :n] == np.array(pattern), axis=1)
            rot[hit & (r < n)] = r
        end = free & (stitch == _END) & (rolled[:, 0] == _W) & (rolled[:, 1] == _W) & (r < sizes)
        rot[end] = r
    bad = np.flatnonzero(rot < 0)
    if len(bad):
        f = int(bad[0])
        _canonical_rotation(role[off[f]:off[f + 1]].tolist(), int(stitch[f]))   # raises, naming it
    pos = (rot[:, None] + col) % sizes[:, None]
    canon = np.where(col < sizes[:, None], fv[np.minimum(off[:-1, None] + pos, len(fv) - 1)], -1)
    return rot, canon


def _mean_value_weights(poly: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(k, n) mean value coordinates of points x (k, 2) in a polygon (n, 2), or each in its own (k, n, 2)."""
    poly = poly if poly.ndim == 3 else poly[None]
    d = poly - x[:, None, :]
    r = np.linalg.norm(d, axis=2)
    n = poly.shape[1]
    nxt = np.roll(np.arange(n), -1)
    cross = d[:, :, 0] * d[:, nxt, 1] - d[:, :, 1] * d[:, nxt, 0]
    dot = np.einsum("kij,kij->ki", d, d[:, nxt])
    angle = np.arctan2(cross, dot)
    tan_half = np.tan(0.5 * angle)
    prev = np.roll(np.arange(n), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (tan_half[:, prev] + tan_half) / r
    on_vertex = r < 1e-12
    w = np.where(on_vertex.any(axis=1, keepdims=True), on_vertex.astype(np.float64), w)
    # on an edge (angle = pi): linear interpolation between its two ends
    on_edge = np.abs(np.abs(angle) - np.pi) < 1e-9
    if on_edge.any():
        k, i = np.nonzero(on_edge)
        j = nxt[i]
        t = r[k, i] / (r[k, i] + r[k, j])
        w[k] = 0.0
        w[k, i] = 1 - t
        w[k, j] = t
    total = w.sum(axis=1, keepdims=True)
    # far outside a non-convex polygon the weights can cancel: fall back to inverse distances there
    bad = ~np.isfinite(total[:, 0]) | (np.abs(total[:, 0]) < 1e-9) | ~np.all(np.isfinite(w), axis=1)
    if bad.any():
        inv = 1.0 / np.maximum(r[bad], 1e-12) ** 2
        w[bad] = inv
        total[bad] = inv.sum(axis=1, keepdims=True)
    return w / total


def _bilinear_rows(squares: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(k, 4) bilinear weights of points x (k, 2), each in its own unit square (k, 4, 2)."""
    return np.clip(1 - np.abs(x[:, None, 0] - squares[:, :, 0]), 0, None) * \
        np.clip(1 - np.abs(x[:, None, 1] - squares[:, :, 1]), 0, None)


# ---------------------------------------------------------------- the mesh, prepared

class _Mesh:
    """Faces in canonical order, reference polygons, edge crossings."""

    def __init__(self, sm: StitchMesh, diameter: float, layout: StitchLayout, normals: np.ndarray | None = None):
        self.sm = sm
        self.layout = layout
        self.depth = layout.depth * diameter
        poly = sm.mesh()
        self.V = sm.vertices
        off = sm.face_offsets.astype(np.int64)
        self.off = off
        fv = sm.face_vertices.astype(np.int64)
        self.fv = fv
        topo = edge_topology(poly)
        self.edge_of = topo.halfedge_edge.astype(np.int64)
        self.twin = halfedge_twins(topo)
        self.corner_face = poly.corner_face().astype(np.int64)
        self.role = sm.halfedge_role.astype(np.int64)
        self.normals = poly.vertex_normals() if normals is None else np.asarray(normals, dtype=np.float64)
        m = sm.n_faces
        sizes = np.diff(off)
        stitch = sm.stitch.astype(np.int64)
        self.rot, self.canon = canonical_corners(sm)
        self.ref_array = np.zeros((m, 5, 2))
        self.ref_array[stitch == _KNIT, :4] = _CANONICAL[_KNIT][1]
        self.ref_array[stitch == _END, :4] = _ROW_END_SQUARE
        # a pentagon's shape varies (a knit quad with half a quad merged into it): its reference is
        # the face itself, flattened, so the map is close to an isometry
        for f in np.flatnonzero(sizes == 5).tolist():
            self.ref_array[f] = _flattened(self.V[self.canon[f]])
        self.ref = [self.ref_array[f, :n] for f, n in enumerate(sizes.tolist())]
        self._wale_bottom = self._wale_bottom_ends()
        self._cache: dict = {}
        self._templates = None
        self._crossing_tables()
        # the loop head, in the frame of the bottom edge it enters by: (sigma, tau, depth) per key point
        L = layout
        mid = 0.5 * (L.head_widest + L.head_height) + 0.05
        self.head = ((0.5 - L.head_half_width, 0.5 - 0.7 * L.head_half_width, 0.5,
                      0.5 + 0.7 * L.head_half_width, 0.5 + L.head_half_width),
                     (L.head_widest, mid, L.head_height, mid, L.head_widest),
                     tuple(x * self.depth for x in (-0.6, 1.0, 1.0, 1.0, -0.6)))

    def knit_templates(self) -> dict:
        """Key points of a knit's own yarn in its reference square, as (x, y, depth): "loop" (before and
        after the loop head above), "turn" (before and after the middle of a loop that turns inside),
        and "head" (a loop head in a knit above, in that knit's square). Laid out once, by the general
        builder on a knit face of this mesh."""
        if self._templates is None:
            knit = np.flatnonzero(self.sm.stitch == _KNIT)
            self._templates = {}
            if len(knit):
                f = int(knit[0])
                b = _Builder(self)
                for case, loop in (("loop", True), ("turn", False)):
                    b.points, b.marks, b._neck = [], [], None
                    b._last = (f, self.wale_ref(f, 0), self.depth)
                    b._pierce(f, 1, left=True)
                    b._knit_top(f, loop)
                    n1 = len(b.points)
                    b._pierce(f, 1, left=False)
                    rows = [(x, y, w) for _, x, y, w in b.points]
                    self._templates[case] = (rows[:n1], rows[n1:])
                sigma, tau, w = self.head
                self._templates["head"] = [(x, y, d) for (x, y), d in zip(self.edge_frame(f, 1, sigma, tau), w)]
        return self._templates

    # corners in canonical order: canonical corner i of face f is corner rot + i
    def corner(self, f: int, i: int) -> int:
        n = self.off[f + 1] - self.off[f]
        return int(self.off[f] + (self.rot[f] + i) % n)

    def canonical_index(self, f: int, c: int) -> int:
        n = self.off[f + 1] - self.off[f]
        return int((c - self.off[f] - self.rot[f]) % n)

    def size(self, f: int) -> int:
        return int(self.off[f + 1] - self.off[f])

    def resolve(self, rows: np.ndarray) -> np.ndarray:
        """3D points of builder rows (face, a, b, c): face -1 holds a 3D point, a face index holds a
        reference point (a, b) of that face at depth c. Vectorised over all rows."""
        out = rows[:, 1:4].copy()
        ref = rows[:, 0] >= 0
        if not ref.any():
            return out
        idx = np.flatnonzero(ref)
        f = rows[idx, 0].astype(np.int64)
        xy, w = rows[idx, 1:3], rows[idx, 3]
        size = np.diff(self.off)[f]
        lam = np.zeros((len(idx), 5))
        quad = size == 4
        if quad.any():
            lam[quad, :4] = _bilinear_rows(self.ref_array[f[quad], :4], xy[quad])
        if (~quad).any():
            lam[~quad] = _mean_value_weights(self.ref_array[f[~quad]], xy[~quad])
        corners = self.canon[f]                           # (k, 5), -1 padded
        safe = np.maximum(corners, 0)
        p = np.einsum("kn,knj->kj", lam, self.V[safe])
        nrm = np.einsum("kn,knj->kj", lam, self.normals[safe])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        out[idx] = p + w[:, None] * nrm
        return out

    def _wale_bottom_ends(self) -> np.ndarray:
        """(e,) per undirected edge, the bottom vertex of a wale edge (shared with a bottom edge of a
        face beside it), where the faces that have one agree; -1 elsewhere. Vectorised."""
        c = np.arange(len(self.fv))
        face = self.corner_face
        size = np.diff(self.off)[face]
        nxt = self.off[face] + (c - self.off[face] + 1) % size
        prv = self.off[face] + (c - self.off[face] - 1) % size
        votes = (self.role == _W) & (self.sm.stitch[face] != _END)
        vote = np.where(self.role[nxt] == _B, self.fv[nxt], np.where(self.role[prv] == _B, self.fv, -1))
        vote = np.where(votes, vote, -1)
        n_e = int(self.edge_of.max()) + 1 if len(c) else 0
        lo = np.full(n_e, np.iinfo(np.int64).max)
        hi = np.full(n_e, -1)
        cast = vote >= 0
        np.minimum.at(lo, self.edge_of[cast], vote[cast])
        np.maximum.at(hi, self.edge_of[cast], vote[cast])
        return np.where(lo == hi, hi, -1)

    def _crossing_tables(self) -> None:
        """Every half-edge's crossing points at once: the wale crossing of wale half-edges, the left and
        right crossings of course ones (computed per undirected edge, so both sides agree exactly)."""
        c = np.arange(len(self.fv))
        nxt = self.off[self.corner_face] + (c - self.off[self.corner_face] + 1) % np.diff(self.off)[self.corner_face]
        a, b = self.fv, self.fv[nxt]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        wale = self.role == _W
        # wale: from the bottom end when the faces beside it agree on one, else the middle
        bottom = self._wale_bottom[self.edge_of]
        has = wale & (bottom >= 0)
        start = np.where(has, bottom, lo)
        end = np.where(has, np.where(bottom == a, b, a), hi)
        t = np.where(has, self.layout.wale_height, 0.5)
        self.wale_point = self._edge_points(start, end, t, self.depth)
        # the same crossing as a fraction along each half-edge, from its own start vertex
        self.wale_fraction = np.where(start == a, t, 1 - t)
        e = self.layout.edge_half_width
        near_lo = self._edge_points(lo, hi, np.full(len(c), 0.5 - e), -self.depth)
        near_hi = self._edge_points(lo, hi, np.full(len(c), 0.5 + e), -self.depth)
        a_lo = (a == lo)[:, None]
        near_a = np.where(a_lo, near_lo, near_hi)
        near_b = np.where(a_lo, near_hi, near_lo)
        is_bottom = (self.role == _B)[:, None]
        self.course_left = np.where(is_bottom, near_a, near_b)
        self.course_right = np.where(is_bottom, near_b, near_a)

    def _edge_points(self, a, b, t, w) -> np.ndarray:
        t = t[:, None]
        p = (1 - t) * self.V[a] + t * self.V[b]
        n = (1 - t) * self.normals[a] + t * self.normals[b]
        return p + w * n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def wale_crossing(self, c: int) -> np.ndarray:
        """The 3D point where the yarn crosses the wale edge of half-edge c (same from both sides)."""
        return self.wale_point[c]

    def wale_ref(self, f: int, i: int) -> np.ndarray:
        """Reference point of the crossing on canonical wale edge i of face f."""
        return self.edge_ref(f, i, float(self.wale_fraction[self.corner(f, i)]))

    def course_crossings(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) 3D crossings of course half-edge c, left/right as seen from its face with the
        edge at the bottom (a bottom edge runs left to right, a top edge right to left)."""
        return self.course_left[c], self.course_right[c]

    def _next(self, c: int) -> int:
        f = int(self.corner_face[c])
        n = self.off[f + 1] - self.off[f]
        return int(self.off[f] + (c - self.off[f] + 1) % n)

    def edge_ref(self, f: int, i: int, t: float) -> np.ndarray:
        """Reference point at fraction t along canonical edge i of face f."""
        ref = self.ref[f]
        return ref[i] + t * (ref[(i + 1) % len(ref)] - ref[i])

    def edge_frame(self, f: int, i: int, sigma, tau, *, top: bool = False) -> list:
        """Reference points (a list of (x, y)) of canonical edge i of face f in the edge's frame: sigma
        along the edge from the left (as seen from inside with the edge at the bottom; for a top edge,
        seen with it at the top, so left is still the face's left), tau towards the inside, in units of
        the edge length."""
        frame = self._cache.get(("f", f, i, top))
        if frame is None:
            ref = self.ref[f]
            p, q = ref[i], ref[(i + 1) % len(ref)]
            along = q - p
            inward = np.array([-along[1], along[0]])
            start, direction = (q, -along) if top else (p, along)
            frame = self._cache[("f", f, i, top)] = (tuple(start.tolist()), tuple(direction.tolist()),
                                                      tuple(inward.tolist()))
        (sx, sy), (dx, dy), (nx, ny) = frame
        return [(sx + a * dx + b * nx, sy + a * dy + b * ny) for a, b in zip(sigma, tau)]


def _flattened(points: np.ndarray) -> np.ndarray:
    """(n, 2) a polygon's corners in its best-fitting plane, counter-clockwise, in units of its mean
    edge length (about one stitch)."""
    c = points.mean(axis=0)
    q = points - c
    normal = np.sum(np.cross(q, np.roll(q, -1, axis=0)), axis=0)
    normal /= max(np.linalg.norm(normal), 1e-300)
    u = q[0] - normal * (q[0] @ normal)
    u /= max(np.linalg.norm(u), 1e-300)
    v = np.cross(normal, u)
    flat = np.stack([q @ u, q @ v], axis=1)
    edge = np.linalg.norm(np.roll(flat, -1, axis=0) - flat, axis=1).mean()
    return flat / max(edge, 1e-300)


# ---------------------------------------------------------------- key points of one yarn

class _Builder:
    """Key points of one yarn, appended in the order the yarn visits them.

    ``own`` lays out a face's own yarn in canonical order (from its left wale
    edge to its right one) into a scratch builder, then appends it, reversed
    when the yarn crosses the face from right to left. The loop heads above
    the face's top edges are laid out in the faces across, where they lie.
    """

    def __init__(self, mesh: _Mesh):
        self.m = mesh
        self.points: list[np.ndarray] = []
        self.marks: list = []   # per point: None, ("loop", bottom half-edge) or ("own", face)
        self._last = None   # (face, reference point, depth) of the last key point laid out in the face
        self.own_ranges: list = []   # (face, first key point, last key point) of each face's own yarn

    def add(self, p: np.ndarray, mark=None) -> None:
        """3D points (k, 3) or one (3,)."""
        if np.ndim(p) == 1:
            x, y, z = p.tolist()
            self.points.append((-1.0, x, y, z))
            self.marks.append(mark)
            return
        p = np.atleast_2d(p)
        self.points.extend((-1.0, x, y, z) for x, y, z in p.tolist())
        self.marks.extend([mark] + [None] * (len(p) - 1))

    def face_points(self, f: int, xy, w) -> None:
        """Reference points of face f at depths w (one or one each), carried into 3D later, all at once
        (:meth:`_Mesh.resolve`). ``xy``: a list of (x, y), or an array (k, 2) or (2,)."""
        pts = xy if isinstance(xy, list) else np.atleast_2d(xy).tolist()
        ws = [w] * len(pts) if isinstance(w, float) else \
            ([float(w)] * len(pts) if np.ndim(w) == 0 else [float(v) for v in w])
        ff = float(f)
        self.points.extend((ff, x, y, d) for (x, y), d in zip(pts, ws))
        self.marks.extend([None] * len(pts))
        self._last = (f, tuple(pts[-1]), ws[-1])

    def between(self, f: int, xy, w: float) -> None:
        """A key point halfway from the last one laid out in face f to ``xy`` (reference), at depth w."""
        if self._last is not None and self._last[0] == f:
            a = self._last[1]
            self.face_points(f, [(0.5 * (a[0] + xy[0]), 0.5 * (a[1] + xy[1]))], w)

    # -- the own yarn of a face
    def own(self, f: int, entry_c: int | None, exit_c: int | None, visited: set) -> None:
        m = self.m
        stitch = int(m.sm.stitch[f])
        if entry_c is not None:
            self.add(m.wale_crossing(entry_c))
        if stitch == _END:
            start = len(self.points) - (1 if entry_c is not None else 0)
            self._row_end_turn(f, entry_c, exit_c)
            self.own_ranges.append((f, start, len(self.points) - 1))
            return
        left_wale = 0
        right_wale = 2 if stitch in (_KNIT, _INC) else 3
        if entry_c is not None:
            reverse = m.canonical_index(f, entry_c) == right_wale
        else:
            reverse = exit_c is not None and m.canonical_index(f, exit_c) == left_wale
        sub = _Builder(m)
        # the wale crossing, as a reference point, is where the legs next to it aim
        fast = self._knit(f, visited) if stitch == _KNIT else None
        if fast is not None:
            sub.points, sub.marks = fast
        elif stitch == _KNIT:
            sub._last = (f, m.wale_ref(f, left_wale), m.depth)
            sub._pierce(f, 1, left=True)
            sub._up(f, 3, visited)
            sub._pierce(f, 1, left=False)
        elif stitch == _INC:
            sub._last = (f, m.wale_ref(f, left_wale), m.depth)
            # one loop through the loop below with two heads: down between them to a valley
            # above the old crown, behind it
            sub._pierce(f, 1, left=True)
            sub._up(f, 4, visited)
            ref = m.ref[f]
            bottom_mid = 0.5 * (ref[1] + ref[2])
            sub.face_points(f, ref[4] + 0.2 * (bottom_mid - ref[4]), -m.depth)
            sub._up(f, 3, visited)
            sub._pierce(f, 1, left=False)
        else:
            sub._last = (f, m.wale_ref(f, left_wale), m.depth)
            sub._pierce(f, 1, left=True)
            sub._up(f, 4, visited)
            sub._pierce(f, 2, left=False)
        pts, marks = (sub.points[::-1], sub.marks[::-1]) if reverse else (sub.points, sub.marks)
        start = len(self.points) - (1 if entry_c is not None else 0)
        self.points.extend(pts)
        self.marks.extend(marks)
        self.own_ranges.append((f, start, len(self.points) - 1))

    def _knit(self, f: int, visited: set):
        """The own yarn of knit quad f as (points, marks), from templates: a knit's reference polygon is
        the unit square, so its key points in it are the same for every knit, and so are those of the
        loop head it lays into a knit above. None where the loop goes into a row-end quad (the general
        path then lays it out)."""
        m = self.m
        c = m.corner(f, 3)
        t = self._loop_target(c)
        g = -1 if t is None else int(m.corner_face[t])
        if g >= 0 and int(m.sm.stitch[g]) == _END:
            return None
        ff = float(f)
        templates = m.knit_templates()
        if t is None:
            first, second = templates["turn"]
            return ([(ff, x, y, w) for x, y, w in first + second], [None] * (len(first) + len(second)))
        _visit(visited, t, g)
        if int(m.sm.stitch[g]) == _KNIT:
            head = templates["head"]
        else:
            sigma, tau, w = m.head
            head = [(x, y, d) for (x, y), d in zip(m.edge_frame(g, m.canonical_index(g, t), sigma, tau), w)]
        first, second = templates["loop"]
        left, right = m.course_crossings(c)
        gg = float(g)
        (lx, ly, lz), (rx, ry, rz) = left.tolist(), right.tolist()
        pts = [(ff, x, y, w) for x, y, w in first]
        pts.append((-1.0, lx, ly, lz))
        pts.extend((gg, x, y, w) for x, y, w in head)
        pts.append((-1.0, rx, ry, rz))
        pts.extend((ff, x, y, w) for x, y, w in second)
        mark = ("loop", t)
        marks = [None] * len(first) + [mark] + [None] * len(head) + [mark] + [None] * len(second)
        return pts, marks

    def _knit_top(self, f: int, loop: bool) -> None:
        """The reference key points :meth:`_up` lays out in knit f below its top edge (canonical edge 3),
        without the crossings and the loop head: for a knit's templates."""
        m, e = self.m, self.m.layout.edge_half_width
        if not loop:
            inside = m.edge_frame(f, 3, (0.5 - e, 0.5, 0.5 + e), (0.2, 0.14, 0.2), top=True)
            self._rise(f, self._neck[1], self._neck[2], inside[0])
            self.face_points(f, inside, -m.depth)
        else:
            legs = m.edge_frame(f, 3, (0.5 - e, 0.5 + e), (0.0, 0.0), top=True)
            self._rise(f, self._neck[1], self._neck[2], legs[0])
            self._last = (f, legs[1], -m.depth)
        self._neck = None

    def _pierce(self, f: int, i: int, *, left: bool) -> None:
        """Over the side of the loop from below at canonical bottom edge i and behind it at the neck
        (left side: in that order; right side: neck first)."""
        L, m = self.m.layout, self.m
        if left:
            sx, ty, w = (L.over_x, 0.5 - L.neck_half_width), (L.over_y, L.neck_height), (m.depth, -m.depth)
        else:
            sx, ty, w = (0.5 + L.neck_half_width, 1 - L.over_x), (L.neck_height, L.over_y), (-m.depth, m.depth)
        pts = m.edge_frame(f, i, sx, ty)
        ref = m.ref[f]
        along = ref[(i + 1) % len(ref)] - ref[i]
        if left:
            self.face_points(f, pts, w)
            self._neck = (f, pts[1], along)
        else:
            self._rise(f, pts[0], along, self._last[1] if self._last is not None else None)
            self.face_points(f, pts, w)
            self._neck = None

    def _up(self, f: int, i: int, visited: set) -> None:
        """A leg up to canonical top edge i, the loop head beyond it, the other leg back down."""
        m, L = self.m, self.m.layout
        c = m.corner(f, i)
        e = L.edge_half_width
        legs = m.edge_frame(f, i, (0.5 - e, 0.5 + e), (0.0, 0.0), top=True)
        if self._loop_target(c) is None:
            # no face takes the loop: it turns inside this face, below the edge (above the crown of
            # the loop below; the face across, if it turns too, keeps as far on its side)
            inside = m.edge_frame(f, i, (0.5 - e, 0.5, 0.5 + e), (0.2, 0.14, 0.2), top=True)
            if self._neck is not None and self._neck[0] == f:
                self._rise(f, self._neck[1], self._neck[2], inside[0])
            else:
                self.between(f, inside[0], -m.depth)
            self._neck = None
            self.face_points(f, inside, -m.depth)
            return
        if self._neck is not None and self._neck[0] == f:
            self._rise(f, self._neck[1], self._neck[2], legs[0])
        else:
            self.between(f, legs[0], -m.depth)
        self._neck = None
        left, right = m.course_crossings(c)
        t = int(m.twin[c])
        self.add(left, ("loop", t))
        self._loop_beyond(c, visited, from_left=True)
        self.add(right, ("loop", t))
        self._last = (f, legs[1], -m.depth)

    _neck = None

    def _rise(self, f: int, neck: np.ndarray, along: np.ndarray, top) -> None:
        """The leg's point between a neck and a top-edge crossing. The leg rises nearly straight from
        the neck past the sides of the loop below (to a little under its crown, where that loop is in
        front) and only then leans towards its crossing, however far to the side that is (in an
        increase, half a stitch)."""
        if top is None:
            return
        L = self.m.layout
        ax, ay = float(along[0]), float(along[1])
        length = (ax * ax + ay * ay) ** 0.5
        ex, ey = ax / max(length, 1e-300), ay / max(length, 1e-300)
        nx, ny = -ey, ex
        dx, dy = float(top[0] - neck[0]), float(top[1] - neck[1])
        side, up = dx * ex + dy * ey, dx * nx + dy * ny
        rise = min(max(0.5 * up, (0.6 * L.head_height / 0.662 - L.neck_height) * length), 0.8 * up)
        side = min(max(side, -0.12 * length), 0.12 * length)
        point = (float(neck[0]) + side * ex + rise * nx, float(neck[1]) + side * ey + rise * ny)
        self.face_points(f, np.array([point]), -self.m.depth)

    def _loop_target(self, c: int):
        """The half-edge across top half-edge c that takes the loop (a bottom edge), or None."""
        t = int(self.m.twin[c])
        if t < 0 or self.m.role[t] != _B:
            return None
        return t

    def _loop_beyond(self, c: int, visited: set, *, from_left: bool) -> None:
        """The loop head across top half-edge c, between its crossings (not included); left to right
        as seen from the face below (which is also left to right seen from the face above)."""
        m = self.m
        t = int(m.twin[c])
        g = int(m.corner_face[t])
        _visit(visited, t, g)
        i = m.canonical_index(g, t)
        if int(m.sm.stitch[g]) == _END:
            self._through_row_end(g, i, visited, from_left=from_left)
            return
        sigma, tau, w = m.head
        if not from_left:
            sigma, tau, w = sigma[::-1], tau[::-1], w[::-1]
        self.face_points(g, m.edge_frame(g, i, sigma, tau), w)

    def _through_row_end(self, g: int, i_b: int, visited: set, *, from_left: bool) -> None:
        """Up through a row-end quad from its bottom edge i_b to its top edge and the loop beyond,
        and back down; the two legs run in arcs around the corner the two edges share."""
        m = self.m
        roles = [int(m.role[m.corner(g, k)]) for k in range(4)]
        i_t = next(k for k in range(4) if roles[k] == _T)
        ref = m.ref[g]
        C = ref[i_b] if (i_t + 1) % 4 == i_b else ref[(i_b + 1) % 4]
        e = m.layout.edge_half_width
        # bottom crossings: left (seen from below) is near the bottom edge's start
        b_left, b_right = m.edge_ref(g, i_b, 0.5 - e), m.edge_ref(g, i_b, 0.5 + e)
        # top crossings as course_crossings names them for g: left near the top edge's end
        t_left, t_right = m.edge_ref(g, i_t, 0.5 + e), m.edge_ref(g, i_t, 0.5 - e)
        c_top = m.corner(g, i_t)
        p_left, p_right = m.course_crossings(c_top)
        first_b, second_b = (b_left, b_right) if from_left else (b_right, b_left)
        r = np.linalg.norm(first_b - C)
        up_left = abs(np.linalg.norm(t_left - C) - r) <= abs(np.linalg.norm(t_right - C) - r)
        first_t, second_t = (t_left, t_right) if up_left else (t_right, t_left)
        self.face_points(g, _arc(C, first_b, first_t), -m.depth)
        if self._loop_target(c_top) is None:
            centre = ref.mean(axis=0)
            turn = np.stack([0.7 * first_t + 0.3 * centre, 0.35 * (first_t + second_t) + 0.3 * centre,
                             0.7 * second_t + 0.3 * centre])
            self.face_points(g, turn, -m.depth)
        else:
            t = int(m.twin[c_top])
            self.add(p_left if up_left else p_right, ("loop", t))
            self._loop_beyond(c_top, visited, from_left=up_left)
            self.add(p_right if up_left else p_left, ("loop", t))
        self.face_points(g, _arc(C, second_t, second_b), -m.depth)

    def _row_end_turn(self, f: int, entry_c: int | None, exit_c: int | None) -> None:
        """The row's yarn in a row-end quad: from one wale edge to the other around their shared
        corner, in front."""
        m = self.m
        roles = [int(m.role[m.corner(f, k)]) for k in range(4)]
        w0 = next(k for k in range(4) if roles[k] == _W and roles[(k + 1) % 4] == _W)
        C = m.ref[f][(w0 + 1) % 4]
        self.face_points(f, _arc(C, m.wale_ref(f, w0), m.wale_ref(f, (w0 + 1) % 4)), m.depth)


def _visit(visited: set, t: int, g: int) -> None:
    """Mark bottom half-edge t (of face g) as having received its loop; twice means a cycle."""
    if t in visited:
        raise StageError("yarn", f"the loop through face {g} runs in a circle through row ends "
                                 f"(the stitch mesh is invalid; run knitfab check on it)")
    visited.add(t)


def _arc(C: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The point halfway along a round arc around corner C from p to q (reference coordinates)."""
    a, b = p - C, q - C
    ra, rb = np.linalg.norm(a), np.linalg.norm(b)
    u = a / max(ra, 1e-12) + b / max(rb, 1e-12)
    u /= max(np.linalg.norm(u), 1e-12)
    return (C + 0.5 * (ra + rb) * u)[None]


# ---------------------------------------------------------------- assembly

def generate_yarns(sm: StitchMesh, diameter: float, layout: StitchLayout | None = None, *,
                   spacing: float | None = None, normals: np.ndarray | None = None) -> YarnModel:
    """Yarn centrelines for every yarn of a stitch mesh.

    Parameters
    ----------
    sm : StitchMesh
        A valid stitch mesh (``validate_stitchmesh``), vertices in mm.
    diameter : float
        Yarn diameter in mm (sets the depth of the yarn parts).
    layout : StitchLayout, optional
    spacing : float, optional
        Distance between control points; default half the yarn diameter.
    normals : (n, 3) float, optional
        Unit normals at the stitch-mesh vertices for the depth offsets, e.g.
        the model surface's (:func:`knitfab.yarn.relax.surface_normals`);
        default the stitch mesh's own (sums of its faces' area vectors).

    Returns
    -------
    YarnModel
        One curve per yarn of ``sm``, in the same order; closed where the
        yarn is (a yarn that ends at a boundary wale edge is open, its ends
        on that edge).
    """
    t0 = time.perf_counter()
    layout = layout or StitchLayout()
    spacing = 0.5 * diameter if spacing is None else spacing
    m = _Mesh(sm, diameter, layout, normals)
    curves, closed = [], []
    visited: set = set()
    loops: list = []
    own = np.full((sm.n_faces, 3), np.nan)
    lengths: list = []
    ends_inside = 0
    for faces in sm.yarns():
        b = _Builder(m)
        n = len(faces)
        # wale half-edges between consecutive faces
        links = []
        for k in range(n - 1):
            links.append(_shared_wale(m, faces[k], faces[k + 1]))
        cyclic = n > 1 and _shared_wale(m, faces[-1], faces[0], required=False) is not None
        if cyclic:
            links.append(_shared_wale(m, faces[-1], faces[0]))
        for k, f in enumerate(faces):
            entry = None
            if k > 0 or cyclic:
                prev = links[k - 1]          # (corner in the previous face, corner in this one)
                entry = prev[1]
            exit_ = links[k][0] if k < len(links) else None
            if entry is None:
                entry = _boundary_wale(m, f, exclude=exit_)
            if exit_ is None and not cyclic:
                exit_ = _boundary_wale(m, f, exclude=entry)
            b.own(f, entry, exit_, visited)
        if not cyclic:
            if exit_ is not None:
                b.add(m.wale_crossing(exit_))
            ends_inside += int(_boundary_wale(m, faces[0], exclude=None) is None) + \
                int(_boundary_wale(m, faces[-1], exclude=None) is None)
        key = m.resolve(np.asarray(b.points, dtype=np.float64))
        dense = catmull_rom(key, cyclic, samples=_DENSE, alpha=0.5)
        s_dense = arc_lengths(dense, cyclic)
        s_key = s_dense[_DENSE * np.arange(len(key))]
        yi = len(curves)
        ends: dict = {}
        for k, mark in enumerate(b.marks):
            if mark is not None and mark[0] == "loop":
                ends.setdefault(mark[1], []).append(s_key[k])
        for t, ss in ends.items():
            g = int(m.corner_face[t])
            loops.append((yi, min(ss), max(ss), g, t))
        for f, a, z in b.own_ranges:
            # up to the exit crossing (the next face's entry, or around a closed yarn its start)
            end = s_key[z + 1] if z + 1 < len(key) else (s_dense[-1] if cyclic else s_key[z])
            own[f] = (yi, s_key[a], end)
        curve = resample(dense, cyclic, spacing)
        lengths.append(_parameter_length(s_dense[-1], len(curve), cyclic))
        curves.append(curve)
        closed.append(cyclic)
    closed = np.asarray(closed, dtype=bool)
    stats = {"curves": len(curves), "closed": int(closed.sum()), "open": int((~closed).sum()),
             "control_points": int(sum(len(c) for c in curves)), "ends_inside": ends_inside,
             "diameter": diameter, "seconds": round(time.perf_counter() - t0, 3)}
    provenance = Provenance(np.asarray(loops, dtype=np.float64).reshape(-1, 5), own,
                            np.asarray(lengths, dtype=np.float64), sm.stitch.copy())
    return YarnModel(curves, closed, diameter, stats, provenance)


def respaced(model: YarnModel, spacing: float, most: float = 1.25) -> tuple[YarnModel, list[int]]:
    """The model with every curve whose control points have drifted more than ``most`` x ``spacing``
    apart (the separation pass stretches yarn it pushes out of a crowded place) resampled at
    ``spacing`` along its own curve, so that every yarn is again sampled at about half a diameter:
    the relaxation measures clearance on two samples per control interval, and the print check
    samples an interval longer than a diameter more finely, so that on a stretched yarn the two
    would measure different polylines. The provenance follows: each loop end and stitch range keeps
    its place on the curve (its arc length on the moved curve, over the new spacing).

    Returns
    -------
    model : YarnModel
        The same model when no curve needed it.
    resampled : list of int
        The curves resampled.
    """
    prov = model.provenance
    curves = list(model.curves)
    loops = None if prov is None else prov.loops.copy()
    own = None if prov is None else prov.own.copy()
    per = None if prov is None else prov.spacing.copy()
    done = []
    for c, (P, closed) in enumerate(zip(model.curves, model.closed)):
        P = np.asarray(P, dtype=np.float64)
        closed = bool(closed)
        if len(P) < 3:
            continue
        if np.diff(arc_lengths(P, closed)).max() <= most * spacing:
            continue
        dense = catmull_rom(P, closed, samples=_DENSE)
        s = arc_lengths(dense, closed)
        new = resample(dense, closed, spacing)
        if prov is not None:
            grid = np.arange(len(s), dtype=np.float64)
            for table in (loops, own):
                rows = table[:, 0] == c
                table[rows, 1:3] = np.interp(_DENSE * table[rows, 1:3] / per[c], grid, s)
            per[c] = _parameter_length(s[-1], len(new), closed)
        curves[c] = new
        done.append(c)
    if not done:
        return model, done
    stats = dict(model.stats, control_points=int(sum(len(c) for c in curves)))
    provenance = None if prov is None else replace(prov, loops=loops, own=own, spacing=per)
    return replace(model, curves=curves, stats=stats, provenance=provenance), done


def _parameter_length(total: float, n: int, closed: bool) -> float:
    """Arc length per unit of the parameter (control point index) of a curve ``total`` long resampled
    into ``n`` evenly spaced points: arc lengths on it over this are control point parameters."""
    return total / (n if closed else max(n - 1, 1))


def _shared_wale(m: _Mesh, f: int, g: int, required: bool = True):
    """(corner of f, corner of g) of the wale edge f and g share."""
    for c in range(m.off[f], m.off[f + 1]):
        t = int(m.twin[c])
        if t >= 0 and m.role[c] == _W and m.corner_face[t] == g:
            return int(c), t
    if required:
        raise StageError("yarn", f"faces {f} and {g} follow each other in a yarn but share no wale edge "
                                 f"(the stitch mesh is invalid; run knitfab check on it)")
    return None


def _boundary_wale(m: _Mesh, f: int, exclude) -> int | None:
    """A wale half-edge of face f on the boundary (where an open yarn starts or ends)."""
    for c in range(m.off[f], m.off[f + 1]):
        if m.role[c] == _W and m.twin[c] < 0 and c != exclude:
            return int(c)
    return None
