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
from knitfab.geometry import rowdot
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

def _bubble(lam: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """A face's bubble at the points of weights lam (k, 5) of faces of ``sizes`` corners: the products of
    the weights of corners that are not neighbours, 0 on every edge (quads: 0.125 at the centre)."""
    return lam[:, 0] * lam[:, 2] + lam[:, 1] * lam[:, 3] + lam[:, 2] * lam[:, 4] + \
        lam[:, 3] * lam[:, 0] * (sizes == 5) + lam[:, 4] * lam[:, 1]


class _Mesh:
    """Faces in canonical order, reference polygons, edge crossings."""

    def __init__(self, sm: StitchMesh, diameter: float, layout: StitchLayout, normals: np.ndarray | None = None,
                 lift: SurfaceLift | None = None):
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
        pentagons = np.flatnonzero(sizes == 5)
        self.ref_array[pentagons] = _flattened(self.V[self.canon[pentagons]])
        self.ref = [self.ref_array[f, :n] for f, n in enumerate(sizes.tolist())]
        self._lift(lift)
        self._wale_bottom = self._wale_bottom_ends()
        self._cache: dict = {}
        self._templates = None
        self._knit_rows = None
        self._wale_links = None   # see shared_wales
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
                    b.points, b._neck = [], None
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

    def knit_rows(self) -> dict:
        """Every knit's own yarn from the templates, built at once on first use: a knit's reference
        polygon is the unit square, so its key points in it are the templates' for every knit, and so
        are those of the loop head it lays into a knit above (into an increase or decrease above, the
        head's in the frame of that face's bottom edge). Not for a knit whose loop goes into a row-end
        quad: the general builder lays that out.

        Returns
        -------
        dict
            ``fast`` (m,) bool, the knits laid out here; ``start``, ``length`` (m,) int64, their rows
            in ``table`` (k, 4) (see :meth:`resolve`); ``target`` (m,) int64, the bottom half-edge of
            the loop each lays its head into, -1 where the loop turns inside; ``marks``, the two rows
            of a face's own that cross into that loop and out of it.
        """
        if self._knit_rows is not None:
            return self._knit_rows
        m = self.sm.n_faces
        out = {"fast": np.zeros(m, dtype=bool), "start": np.zeros(m, dtype=np.int64),
               "length": np.zeros(m, dtype=np.int64), "target": np.full(m, -1, dtype=np.int64),
               "table": np.zeros((0, 4)), "marks": (0, 0)}
        self._knit_rows = out
        knit = np.flatnonzero(self.sm.stitch == _KNIT)
        if not len(knit):
            return out
        templates = self.knit_templates()
        c = self.off[knit] + (self.rot[knit] + 3) % 4
        t = self.twin[c]
        has = t >= 0
        has[has] = self.role[t[has]] == _B
        g = np.where(has, self.corner_face[np.maximum(t, 0)], -1)
        loops = has & (self.sm.stitch[np.maximum(g, 0)] != _END)
        turn, loop = knit[~has], knit[loops]
        c, t, g = c[loops], t[loops], g[loops]
        first, second = (np.array(part, dtype=np.float64).reshape(-1, 3) for part in templates["turn"])
        block = np.concatenate([first, second])
        turn_rows = np.empty((len(turn), len(block), 4))
        turn_rows[:, :, 0], turn_rows[:, :, 1:] = turn[:, None], block
        # a loop: first part, left crossing, the head in the face above, right crossing, second part
        first, second = (np.array(part, dtype=np.float64).reshape(-1, 3) for part in templates["loop"])
        sigma, tau, _ = self.head
        n1, nh = len(first), len(sigma)
        head = np.empty((len(loop), nh, 3))
        head[:] = np.array(templates["head"], dtype=np.float64)   # the depths are the same in every face
        for k in np.flatnonzero(self.sm.stitch[g] != _KNIT).tolist():   # an increase or decrease above
            gk, tk = int(g[k]), int(t[k])
            head[k, :, :2] = self.edge_frame(gk, self.canonical_index(gk, tk), sigma, tau)
        loop_rows = np.empty((len(loop), n1 + nh + 2 + len(second), 4))
        loop_rows[:, :n1, 0], loop_rows[:, :n1, 1:] = loop[:, None], first
        loop_rows[:, n1, 0], loop_rows[:, n1, 1:] = -1.0, self.course_left[c]
        loop_rows[:, n1 + 1:n1 + 1 + nh, 0], loop_rows[:, n1 + 1:n1 + 1 + nh, 1:] = g[:, None], head
        loop_rows[:, n1 + 1 + nh, 0], loop_rows[:, n1 + 1 + nh, 1:] = -1.0, self.course_right[c]
        loop_rows[:, n1 + 2 + nh:, 0], loop_rows[:, n1 + 2 + nh:, 1:] = loop[:, None], second
        out["fast"][turn] = out["fast"][loop] = True
        out["length"][turn], out["length"][loop] = turn_rows.shape[1], loop_rows.shape[1]
        out["start"][turn] = np.arange(len(turn)) * turn_rows.shape[1]
        out["start"][loop] = turn_rows.size // 4 + np.arange(len(loop)) * loop_rows.shape[1]
        out["target"][loop] = t
        out["table"] = np.concatenate([turn_rows.reshape(-1, 4), loop_rows.reshape(-1, 4)])
        out["marks"] = (n1, n1 + 1 + nh)
        return out

    def shared_wales(self, f: np.ndarray, g: np.ndarray, required: bool = True):
        """(corners of f, corners of g) of the wale edges faces f[k] and g[k] share (the first in f's
        corner order), -1 where they share none."""
        if self._wale_links is None:   # (face, face across) -> wale corner, sorted by key then corner
            c = np.flatnonzero((self.role == _W) & (self.twin >= 0))
            key = self.corner_face[c] * self.sm.n_faces + self.corner_face[self.twin[c]]
            order = np.lexsort((c, key))
            self._wale_links = (key[order], c[order])
        keys, corners = self._wale_links
        want = f * self.sm.n_faces + g
        at = np.minimum(np.searchsorted(keys, want), max(len(keys) - 1, 0))
        found = (keys[at] == want) if len(keys) else np.zeros(len(want), dtype=bool)
        if required and not found.all():
            k = int(np.flatnonzero(~found)[0])
            raise StageError("yarn", f"faces {int(f[k])} and {int(g[k])} follow each other in a yarn but "
                                     f"share no wale edge (the stitch mesh is invalid; run knitfab check on it)")
        c = np.where(found, corners[at] if len(keys) else -1, -1)
        return c, np.where(found, self.twin[np.maximum(c, 0)], -1)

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
        if self.edge_height is not None:
            w = w + self._patch_height(f, lam)
        out[idx] = p + w[:, None] * nrm
        return out

    def _lift(self, lift: SurfaceLift | None) -> None:
        """The surface's heights over the faces (:class:`SurfaceLift`): ``edge_height`` per undirected
        edge at its middle, ``face_height`` per face, what the face's centre adds to its edges'
        patches; None without a lift."""
        self.edge_height = self.face_height = None
        if lift is None:
            return
        n_e = int(self.edge_of.max()) + 1 if len(self.edge_of) else 0
        c = np.arange(len(self.fv))
        nxt = self.off[self.corner_face] + (c - self.off[self.corner_face] + 1) % np.diff(self.off)[self.corner_face]
        first = np.full(n_e, -1)
        first[self.edge_of[::-1]] = c[::-1]
        a, b = self.fv[first], self.fv[nxt[first]]
        n = self.normals[a] + self.normals[b]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.face_height = np.zeros(self.sm.n_faces)      # the edges' patches alone, for the centres
        self.edge_height = lift.heights(0.5 * (self.V[a] + self.V[b]), n,
                                        0.5 * np.linalg.norm(self.V[b] - self.V[a], axis=1))
        f = np.arange(self.sm.n_faces)
        sizes = np.diff(self.off)
        lam = np.zeros((len(f), 5))
        quad = sizes == 4
        lam[quad, :4] = 0.25
        if (~quad).any():
            centre = self.ref_array[~quad].sum(axis=1) / sizes[~quad, None]
            lam[~quad] = _mean_value_weights(self.ref_array[~quad], centre)
        safe = np.maximum(self.canon, 0)
        p = np.einsum("kn,knj->kj", lam, self.V[safe])
        nrm = np.einsum("kn,knj->kj", lam, self.normals[safe])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        corners = self.V[safe]
        live = self.canon >= 0
        span = np.linalg.norm(corners[:, :, None] - corners[:, None, :], axis=3)
        span = np.where(live[:, :, None] & live[:, None, :], span, 0.0).max(axis=(1, 2))
        wanted = lift.heights(p, nrm, 0.5 * span)
        self.face_height = wanted - self._patch_height(f, lam)

    def _patch_height(self, f: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Height of the surface's patch over faces f at the points of weights lam (k, 5): each edge's
        height times 4 lam_i lam_i+1, plus the face's times a bubble that is 1 at its centre and 0 on
        its edges."""
        sizes = np.diff(self.off)[f]
        n = sizes[:, None]
        col = np.arange(5)[None, :]
        # a point the layout places outside the face (a loop head reaching into the face above) takes
        # the height of the nearest place inside: the weights clipped, which bounds the patch
        lam = np.clip(lam, 0.0, None)
        lam = lam / np.maximum(lam.sum(axis=1, keepdims=True), 1e-300)
        corner = self.off[f][:, None] + (self.rot[f][:, None] + col) % n
        edge = self.edge_of[np.minimum(corner, len(self.edge_of) - 1)]
        following = np.take_along_axis(lam, (col + 1) % n, axis=1)
        live = col < n
        h = np.sum(np.where(live, 4.0 * lam * following * self.edge_height[edge], 0.0), axis=1)
        return h + self.face_height[f] * _bubble(lam, sizes) / np.where(sizes == 4, 0.125, self._pentagon_bubble(f))

    def _pentagon_bubble(self, f: np.ndarray) -> np.ndarray:
        """The bubble's value at the centre of each face of f that is a pentagon (1 elsewhere)."""
        if not hasattr(self, "_bubble_at_centre"):
            sizes = np.diff(self.off)
            out = np.ones(self.sm.n_faces)
            five = np.flatnonzero(sizes == 5)
            if len(five):
                centre = self.ref_array[five].mean(axis=1)
                out[five] = _bubble(_mean_value_weights(self.ref_array[five], centre), sizes[five])
            self._bubble_at_centre = out
        return self._bubble_at_centre[f]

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
        if self.edge_height is not None:
            # a, b are the ends of every half-edge's edge, in the order of the half-edges
            w = w + 4.0 * t * (1.0 - t) * self.edge_height[self.edge_of]
        t = t[:, None]
        p = (1 - t) * self.V[a] + t * self.V[b]
        n = (1 - t) * self.normals[a] + t * self.normals[b]
        return p + np.reshape(w, (-1, 1)) * n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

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
    """(k, n, 2) polygons' corners (k, n, 3) each in its best-fitting plane, counter-clockwise, in units
    of its mean edge length (about one stitch)."""
    q = points - points.mean(axis=1, keepdims=True)
    normal = np.sum(np.cross(q, np.roll(q, -1, axis=1)), axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    u = q[:, 0] - normal * rowdot(q[:, 0], normal)[:, None]
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    v = np.cross(normal, u)
    flat = np.stack([np.einsum("knj,kj->kn", q, u), np.einsum("knj,kj->kn", q, v)], axis=2)
    edge = np.linalg.norm(np.roll(flat, -1, axis=1) - flat, axis=2).mean(axis=1)
    return flat / np.maximum(edge, 1e-300)[:, None, None]


# ---------------------------------------------------------------- key points of one yarn

class _Builder:
    """Key points of a yarn, appended in the order the yarn visits them.

    ``own`` lays out a face's own yarn in canonical order (from its left wale
    edge to its right one) into a scratch builder, then appends it, reversed
    when the yarn crosses the face from right to left. The loop heads above
    the face's top edges are laid out in the faces across, where they lie.
    Most knits do not come through here: :func:`_yarn_rows` takes theirs from
    templates (:meth:`_Mesh.knit_rows`).
    """

    def __init__(self, mesh: _Mesh):
        self.m = mesh
        self.points: list = []   # rows (face, a, b, c) (see _Mesh.resolve) not yet in _blocks
        self._blocks: list[np.ndarray] = []   # rows laid out before them, as arrays
        self._laid = 0   # rows in _blocks
        self.loops: list = []   # (row, bottom half-edge) where the yarn crosses into a loop and out of it
        self._last = None   # (face, reference point, depth) of the last key point laid out in the face

    @property
    def count(self) -> int:
        return self._laid + len(self.points)

    def rows(self) -> np.ndarray:
        """(n, 4) every row laid out, in order."""
        self._block(None)
        return np.concatenate(self._blocks) if self._blocks else np.zeros((0, 4))

    def _block(self, rows: np.ndarray | None) -> None:
        """Append rows (k, 4), after those pending as tuples."""
        if self.points:
            self._blocks.append(np.array(self.points, dtype=np.float64))
            self._laid += len(self.points)
            self.points = []
        if rows is not None and len(rows):
            self._blocks.append(rows)
            self._laid += len(rows)

    def add(self, p: np.ndarray, loop: int | None = None) -> None:
        """One 3D point (3,); ``loop``: the bottom half-edge of the loop the yarn crosses into or out of
        there."""
        if loop is not None:
            self.loops.append((self.count, loop))
        x, y, z = p.tolist()
        self.points.append((-1.0, x, y, z))

    def face_points(self, f: int, xy, w) -> None:
        """Reference points of face f at depths w (one or one each), carried into 3D later, all at once
        (:meth:`_Mesh.resolve`). ``xy``: a list of (x, y), or an array (k, 2) or (2,)."""
        pts = xy if isinstance(xy, list) else np.atleast_2d(xy).tolist()
        ws = [w] * len(pts) if isinstance(w, float) else \
            ([float(w)] * len(pts) if np.ndim(w) == 0 else [float(v) for v in w])
        ff = float(f)
        self.points.extend((ff, x, y, d) for (x, y), d in zip(pts, ws))
        self._last = (f, tuple(pts[-1]), ws[-1])

    def between(self, f: int, xy, w: float) -> None:
        """A key point halfway from the last one laid out in face f to ``xy`` (reference), at depth w."""
        if self._last is not None and self._last[0] == f:
            a = self._last[1]
            self.face_points(f, [(0.5 * (a[0] + xy[0]), 0.5 * (a[1] + xy[1]))], w)

    # -- the own yarn of a face
    def own(self, f: int, entry_c: int | None, reverse: bool, visited: set) -> None:
        """The own yarn of face f, after the crossing of its entry wale half-edge (None: no entry), from
        its right wale edge to its left one where ``reverse``."""
        m = self.m
        stitch = int(m.sm.stitch[f])
        if entry_c is not None:
            self.add(m.wale_crossing(entry_c))
        if stitch == _END:
            self._row_end_turn(f)
            return
        sub = _Builder(m)
        # the wale crossing, as a reference point, is where the legs next to it aim
        sub._last = (f, m.wale_ref(f, 0), m.depth)
        if stitch == _KNIT:
            sub._pierce(f, 1, left=True)
            sub._up(f, 3, visited)
            sub._pierce(f, 1, left=False)
        elif stitch == _INC:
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
            sub._pierce(f, 1, left=True)
            sub._up(f, 4, visited)
            sub._pierce(f, 2, left=False)
        rows, loops = sub.rows(), sub.loops
        base = self.count
        if reverse:
            rows = rows[::-1]
            loops = [(len(rows) - 1 - k, t) for k, t in loops[::-1]]
        self._block(rows)
        self.loops.extend((base + k, t) for k, t in loops)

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
        self.add(left, t)
        self._loop_beyond(c, visited, from_left=True)
        self.add(right, t)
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
            self.add(p_left if up_left else p_right, t)
            self._loop_beyond(c_top, visited, from_left=up_left)
            self.add(p_right if up_left else p_left, t)
        self.face_points(g, _arc(C, second_t, second_b), -m.depth)

    def _row_end_turn(self, f: int) -> None:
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

def _yarn_rows(m: _Mesh, faces: np.ndarray, entries: np.ndarray, reverse: np.ndarray, last_exit: int,
               visited: set) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Builder rows (see :meth:`_Mesh.resolve`) of one yarn through ``faces``: per face the crossing of
    its entry wale half-edge (-1: none) and its own yarn, from its right wale edge to its left one
    where ``reverse``; then the crossing of the last face's exit (-1: none). Knits come from the
    templates (:meth:`_Mesh.knit_rows`), all at once; the other faces from the general builder.

    Returns
    -------
    rows : (k, 4)
    loops : (j, 2) int64
        (row, bottom half-edge) where the yarn crosses into a loop and out of it.
    own : (len(faces), 2) int64
        Each face's first and last row (its entry crossing included).
    """
    table = m.knit_rows()
    fast = table["fast"][faces]
    general = np.flatnonzero(~fast).tolist()
    parts = []
    for k in general:
        b = _Builder(m)
        b.own(int(faces[k]), int(entries[k]) if entries[k] >= 0 else None, bool(reverse[k]), visited)
        parts.append((b.rows(), b.loops))
    quick = np.flatnonzero(fast)
    f = faces[quick]
    targets = table["target"][f]
    taken = targets[targets >= 0].tolist()
    if len(set(taken)) < len(taken) or not visited.isdisjoint(taken):
        for t in taken:   # raises at the first loop taken twice
            _visit(visited, t, int(m.corner_face[t]))
    visited.update(taken)
    entry = (entries[quick] >= 0).astype(np.int64)
    length = table["length"][f]
    size = np.zeros(len(faces), dtype=np.int64)
    size[quick] = length + entry
    size[general] = [len(r) for r, _ in parts]
    at = np.cumsum(size) - size
    rows = np.empty((int(size.sum()) + (last_exit >= 0), 4))
    if last_exit >= 0:
        rows[-1, 0], rows[-1, 1:] = -1.0, m.wale_point[last_exit]
    # the knits: entry crossings, then the template rows, back to front where reversed
    start = at[quick]
    crossing = start[entry > 0]
    rows[crossing, 0], rows[crossing, 1:] = -1.0, m.wale_point[entries[quick][entry > 0]]
    face = np.repeat(np.arange(len(f)), length)
    j = np.arange(len(face)) - np.repeat(np.cumsum(length) - length, length)
    back = reverse[quick][face]
    rows[start[face] + entry[face] + j] = table["table"][table["start"][f][face] +
                                                         np.where(back, length[face] - 1 - j, j)]
    marks = []
    looped = np.flatnonzero(targets >= 0)
    for k in table["marks"]:
        pos = np.where(reverse[quick][looped], length[looped] - 1 - k, k)
        marks.append(np.stack([start[looped] + entry[looped] + pos, targets[looped]], axis=1))
    for k, (part, loops) in zip(general, parts):
        rows[at[k]:at[k] + len(part)] = part
        if loops:
            marks.append(np.asarray(loops, dtype=np.int64) + [at[k], 0])
    marks = np.concatenate(marks) if marks else np.zeros((0, 2), dtype=np.int64)
    return rows, marks, np.stack([at, at + size - 1], axis=1)


class SurfaceLift:
    """Heights of the model's surface over the stitch mesh's flat faces, along the layout's normals.

    A face of the stitch mesh is flat between corners that lie on the
    surface, so across a part that curves strongly within a stitch (a
    finger, a tip, the rim of an ear) its middle lies inside the surface, by
    up to half an edge at a tip, and a layout over the flat faces puts the
    yarn that much deeper than its depth: on a glove, into the hand. The
    layout lifts each point it places on a face by the surface's height
    there before its depth: a quadratic patch over the face, from the height
    at each edge's middle and at the face's centre (one ray each way along
    the normal there, the nearest hit on a sheet that faces along it, at
    most half the edge, or half the face's longest diagonal, away: no
    farther than a chord that long can sag from a surface). Each edge's
    height is shared by its two faces, so they still meet at the same
    crossings, and the lift varies smoothly over a face even where the
    model has detail finer than a stitch.
    """

    #: tilts (degrees) between the sheet a ray hits and the ray: the height counts in full up to the
    #: first, not at all from the second, linearly between
    TILT = (20.0, 40.0)

    def __init__(self, surface, closest=None):
        from knitfab.yarn.relax import _Closest

        self._closest = closest or _Closest(surface)

    def heights(self, points: np.ndarray, normals: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Signed distance along each (unit) normal from the point to the nearest sheet facing along
        it, within ``reach`` (per point); 0 where there is none. Where that sheet is tilted to the
        normal (a chord across a sharp edge of the model, whose ray meets one of the edge's two faces
        obliquely), the height fades out over :attr:`TILT`: lifting a chord onto an edge folds the
        layout round it, and the yarns the fold brings together do not relax apart (block, wingnut)."""
        best = np.full(len(points), np.inf)
        out = np.zeros(len(points))
        cos = np.zeros(len(points))
        for sign in (1.0, -1.0):
            t, hit_normals = self._closest.cast_rays(points, sign * normals)
            dots = np.einsum("ij,ij->i", hit_normals, normals)
            ok = np.isfinite(t) & (t <= reach) & (dots > 0) & (t < best)
            best[ok] = t[ok]
            out[ok] = sign * t[ok]
            cos[ok] = dots[ok]
        tilt = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        full, none = self.TILT
        return out * np.clip((none - tilt) / (none - full), 0.0, 1.0)


def generate_yarns(sm: StitchMesh, diameter: float, layout: StitchLayout | None = None, *,
                   spacing: float | None = None, normals: np.ndarray | None = None,
                   surface=None) -> YarnModel:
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
    surface : TriMesh or SurfaceLift, optional
        The model's surface: the points the layout places on the flat faces
        are carried onto it before their depth (:class:`SurfaceLift`), so
        the yarn keeps its depth about the surface rather than about the
        faces' chords. A ``SurfaceLift`` is reused as it is (its ray scene
        is built once for many layouts).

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
    lift = surface if surface is None or isinstance(surface, SurfaceLift) else SurfaceLift(surface)
    m = _Mesh(sm, diameter, layout, normals, lift)
    curves, closed = [], []
    visited: set = set()
    loops: list = []
    own = np.full((sm.n_faces, 3), np.nan)
    lengths: list = []
    ends_inside = 0
    size = np.diff(m.off)
    for faces in sm.yarns():
        faces = np.asarray(faces, dtype=np.int64)
        n = len(faces)
        # the wale half-edges between consecutive faces: (corner in the first, corner in the second)
        out_of, into = m.shared_wales(faces[:-1], faces[1:])
        close_out, close_in = m.shared_wales(faces[-1:], faces[:1], required=False) if n > 1 else ((-1,), (-1,))
        cyclic = bool(close_out[0] >= 0)
        entries = np.concatenate([close_in[:1] if cyclic else [-1], into]).astype(np.int64)
        exits = np.concatenate([out_of, close_out[:1] if cyclic else [-1]]).astype(np.int64)
        if not cyclic:
            entries[0] = _boundary_wale(m, int(faces[0]), exclude=int(exits[0]) if exits[0] >= 0 else None)
            exits[-1] = _boundary_wale(m, int(faces[-1]), exclude=int(entries[-1]) if entries[-1] >= 0 else None)
        # from the right wale edge to the left one: entered by the right, or left by the left (canonical 0)
        right = np.where((m.sm.stitch[faces] == _KNIT) | (m.sm.stitch[faces] == _INC), 2, 3)
        base = m.off[faces] + m.rot[faces]
        reverse = np.where(entries >= 0, (entries - base) % size[faces] == right,
                           (exits >= 0) & ((exits - base) % size[faces] == 0))
        if not cyclic:
            ends_inside += int(_boundary_wale(m, int(faces[0]), exclude=None) < 0) + \
                int(_boundary_wale(m, int(faces[-1]), exclude=None) < 0)
        rows, marks, own_rows = _yarn_rows(m, faces, entries, reverse, -1 if cyclic else int(exits[-1]), visited)
        key = m.resolve(rows)
        dense = catmull_rom(key, cyclic, samples=_DENSE, alpha=0.5)
        s_dense = arc_lengths(dense, cyclic)
        s_key = s_dense[_DENSE * np.arange(len(key))]
        yi = len(curves)
        if len(marks):
            # per loop the first and last place the yarn crosses it, loops in the order it meets them
            marks = marks[np.argsort(marks[:, 0], kind="stable")]
            taken, first, which = np.unique(marks[:, 1], return_index=True, return_inverse=True)
            low, high = np.full(len(taken), np.inf), np.full(len(taken), -np.inf)
            np.minimum.at(low, which, s_key[marks[:, 0]])
            np.maximum.at(high, which, s_key[marks[:, 0]])
            seq = np.argsort(first, kind="stable")
            loops.append(np.stack([np.full(len(seq), yi), low[seq], high[seq], m.corner_face[taken[seq]],
                                   taken[seq]], axis=1))
        # each face's own yarn, up to its exit crossing (the next face's entry, or around a closed yarn
        # its start)
        a, z = own_rows[:, 0], own_rows[:, 1]
        after = z + 1 < len(key)
        end = np.where(after, s_key[np.minimum(z + 1, len(key) - 1)], s_dense[-1] if cyclic else s_key[z])
        own[faces] = np.stack([np.full(len(faces), yi), s_key[a], end], axis=1)
        curve = resample(dense, cyclic, spacing, s_dense)
        lengths.append(_parameter_length(s_dense[-1], len(curve), cyclic))
        curves.append(curve)
        closed.append(cyclic)
    closed = np.asarray(closed, dtype=bool)
    stats = {"curves": len(curves), "closed": int(closed.sum()), "open": int((~closed).sum()),
             "control_points": int(sum(len(c) for c in curves)), "ends_inside": ends_inside,
             "diameter": diameter, "seconds": round(time.perf_counter() - t0, 3)}
    loops = np.concatenate(loops).astype(np.float64) if loops else np.zeros((0, 5))
    provenance = Provenance(loops, own,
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
        new = resample(dense, closed, spacing, s)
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


def _boundary_wale(m: _Mesh, f: int, exclude) -> int:
    """A wale half-edge of face f on the boundary (where an open yarn starts or ends), -1 where none."""
    for c in range(m.off[f], m.off[f + 1]):
        if m.role[c] == _W and m.twin[c] < 0 and c != exclude:
            return int(c)
    return -1
