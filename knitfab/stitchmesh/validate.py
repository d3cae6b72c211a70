"""Check a stitch mesh against the rules of SPEC.md (stitchmesh.json).

:func:`validate_stitchmesh` never raises on a bad mesh: failure is data, a
:class:`StitchMeshReport` whose ``violations`` name the face, edge, vertex or
yarn at fault and the rule broken, together with the counts that run.json
records (stitch types, yarns, edges, wale-direction mismatches).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from knitfab.knitmesh import Role, Stitch, StitchMesh
from knitfab.topology import (edge_topology, face_components, interior_halfedge_pairs,
                              non_manifold_vertices)

#: the rules, in the order they are checked; every violation starts with one
RULES = (
    "index",                # a vertex, face, role or stitch code out of range
    "face-size",            # a face with fewer than 3 corners
    "face-corners",         # a face that visits a vertex twice
    "non-manifold-edge",    # an edge of more than two faces
    "orientation",          # two faces running a shared edge the same way
    "non-manifold-vertex",  # the faces at a vertex form more than one fan
    "inside-out",           # a closed surface whose faces are clockwise seen from outside
    "stitch-shape",         # a face whose corner count does not fit its stitch type
    "stitch-roles",         # a face whose roles do not read as its stitch type
    "edge-roles",           # an interior edge that is wale on one side and course on the other
    "yarn-empty",           # a yarn without faces
    "yarn-cover",           # a face in no yarn, or visited more than once
    "yarn-link",            # consecutive faces of a yarn that share no wale edge
    "yarn-open-end",        # an open yarn that starts or ends away from the boundary
    "yarn-stops-early",     # an open yarn's end face has a wale neighbour off the yarn
)
#: the keys of :attr:`StitchMeshReport.counts`
COUNT_KEYS = ("vertices", "faces", *(s.json_name for s in Stitch), "yarns", "closed_yarns", "open_yarns",
              "interior_edges", "boundary_edges", "non_manifold_edges", "wale_edges", "course_edges",
              "wale_mismatches")

_W, _B, _T = int(Role.WALE), int(Role.BOTTOM), int(Role.TOP)
#: role sequences of each stitch type, read cyclically (SPEC.md)
PATTERNS = {
    Stitch.KNIT: ((_W, _B, _W, _T),),
    Stitch.INCREASE: ((_W, _B, _W, _T, _T),),
    Stitch.DECREASE: ((_W, _B, _B, _W, _T),),
    Stitch.ROW_END: ((_W, _W, _T, _B), (_W, _W, _B, _T)),
}


@dataclass(frozen=True)
class StitchMeshReport:
    """Outcome of :func:`validate_stitchmesh`.

    Attributes
    ----------
    ok : bool
        True when no rule is broken (wale-direction mismatches are allowed).
    violations : list of str
        The first ``max_violations`` violations, each ``"<rule>: <what>"``
        naming the face, edge ``(u, v)``, vertex or yarn (0-based indices).
    n_violations : int
        Total number of violations, including those not listed.
    rule_counts : dict of str to int
        Violations per rule (only rules that are broken), in :data:`RULES` order.
    counts : dict of str to int
        ``vertices``, ``faces``; faces per stitch type (``knit``,
        ``increase``, ``decrease``, ``row_end``); ``yarns``, ``closed_yarns``,
        ``open_yarns``; ``interior_edges`` (two faces), ``boundary_edges``
        (one face), ``non_manifold_edges`` (more); among interior edges
        ``wale_edges`` (wale on both sides), ``course_edges`` (top or bottom
        on both sides) and ``wale_mismatches`` (course edges that are top/top
        or bottom/bottom).
    """

    ok: bool
    violations: list[str] = field(default_factory=list)
    n_violations: int = 0
    rule_counts: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        """One line: the counts when valid, else the violations per rule and the first one."""
        c = self.counts
        if self.ok:
            stitches = ", ".join(f"{c[s.json_name]} {s.json_name}" for s in Stitch if c.get(s.json_name))
            return (f"stitch mesh ok: {c['faces']} faces ({stitches or 'none'}), {c['yarns']} yarns "
                    f"({c['closed_yarns']} closed, {c['open_yarns']} open), "
                    f"{c['wale_mismatches']} wale-direction mismatches")
        rules = ", ".join(f"{rule} {n}" for rule, n in self.rule_counts.items())
        plural = "s" if self.n_violations != 1 else ""
        return f"stitch mesh invalid: {self.n_violations} violation{plural} ({rules}); first: {self.violations[0]}"


class _Violations:
    """Collects violations per rule, keeping the text of the first ``cap`` only."""

    def __init__(self, cap: int):
        self.cap = cap
        self.messages: list[str] = []
        self.rule_counts: dict[str, int] = {}

    def add(self, rule: str, items, describe) -> None:
        """Record ``len(items)`` violations of ``rule``; ``describe(item)`` words one."""
        n = len(items)
        if n == 0:
            return
        self.rule_counts[rule] = self.rule_counts.get(rule, 0) + n
        room = max(self.cap - len(self.messages), 0)
        for item in list(items[:room]):
            self.messages.append(f"{rule}: {describe(item)}")

    def report(self, counts: dict[str, int]) -> StitchMeshReport:
        order = {rule: i for i, rule in enumerate(RULES)}
        rule_counts = dict(sorted(self.rule_counts.items(), key=lambda kv: order[kv[0]]))
        total = sum(rule_counts.values())
        return StitchMeshReport(total == 0, self.messages, total, rule_counts, counts)


def _roles_text(roles) -> str:
    return ", ".join(Role(int(r)).json_name for r in roles)


def _canonical_codes(roles: np.ndarray) -> np.ndarray:
    """(k,) int64: the smallest base-3 code over the cyclic rotations of each row of (k, s) roles."""
    s = roles.shape[1]
    weights = 3 ** np.arange(s - 1, -1, -1, dtype=np.int64)
    return np.min([np.roll(roles, -r, axis=1).astype(np.int64) @ weights for r in range(s)], axis=0)


def validate_stitchmesh(sm: StitchMesh, *, max_violations: int = 50) -> StitchMeshReport:
    """Check every rule of SPEC.md's stitchmesh.json section.

    Parameters
    ----------
    sm : StitchMesh
        vertices (n, 3) float64, face_offsets (m + 1,), face_vertices (c,),
        halfedge_role (c,), stitch (m,), yarn_offsets (y + 1,), yarn_faces.
    max_violations : int
        How many violations to word in :attr:`StitchMeshReport.violations`;
        all are counted.

    Returns
    -------
    StitchMeshReport
        ``ok``, the violations (each starting with its rule from
        :data:`RULES`) and the counts.

    Notes
    -----
    SPEC.md, "stitchmesh.json (version 1)"; the stitch-mesh faces of Stitch
    Meshing (Wu et al. 2018, Section 7). The rules:

    - every face has at least 3 distinct corners; the faces form an oriented
      manifold: no edge of more than two faces, the two faces of an edge run
      it in opposite directions, the faces at a vertex form one fan, and a
      closed surface encloses a positive volume (counter-clockwise seen from
      outside);
    - ``stitch[f]`` agrees with the roles read cyclically from some edge:
      knit = wale, bottom, wale, top; increase = wale, bottom, wale, top,
      top; decrease = wale, bottom, bottom, wale, top; row_end = wale, wale,
      top, bottom or wale, wale, bottom, top;
    - an interior edge is wale on both sides or course on both sides
      (top/top and bottom/bottom are counted as wale-direction mismatches,
      not violations);
    - every face is on exactly one yarn, once; consecutive faces of a yarn
      share a wale edge; a yarn is closed when its last and first faces
      share a wale edge too; an open yarn starts and ends at a face with a
      wale edge on the boundary, and no end face of an open yarn has a wale
      neighbour that the yarn does not visit (it would stop early).

    The work is vectorised over corners and edges; the text of a violation
    is built only for the first ``max_violations``.
    """
    found = _Violations(max_violations)
    counts = dict.fromkeys(COUNT_KEYS, 0)
    n_vertices, m = len(sm.vertices), sm.n_faces
    counts.update(vertices=n_vertices, faces=m, yarns=sm.n_yarns)
    fv, off = sm.face_vertices, sm.face_offsets
    role, stitch = sm.halfedge_role.astype(np.int64), sm.stitch.astype(np.int64)
    yarn_faces, yarn_offsets = sm.yarn_faces.astype(np.int64), sm.yarn_offsets

    # ---- indices: everything below relies on them
    bad_vertex = np.flatnonzero((fv < 0) | (fv >= n_vertices))
    found.add("index", bad_vertex, lambda c: f"corner {c} of face {_face_of(off, c)} is vertex {fv[c]}, "
                                             f"but there are {n_vertices} vertices")
    bad_role = np.flatnonzero((role < 0) | (role > max(Role)))
    found.add("index", bad_role, lambda c: f"corner {c} of face {_face_of(off, c)} has role code {role[c]}, "
                                           f"not one of {', '.join(f'{int(r)} ({r.json_name})' for r in Role)}")
    bad_stitch = np.flatnonzero((stitch < 0) | (stitch > max(Stitch)))
    found.add("index", bad_stitch, lambda f: f"face {f} has stitch code {stitch[f]}, "
                                             f"not one of {', '.join(f'{int(s)} ({s.json_name})' for s in Stitch)}")
    bad_yarn = np.flatnonzero((yarn_faces < 0) | (yarn_faces >= m))
    found.add("index", bad_yarn, lambda i: f"yarn {_face_of(yarn_offsets, i)} visits face {yarn_faces[i]}, "
                                           f"but there are {m} faces")
    if found.rule_counts:
        return found.report(counts)
    for s in Stitch:
        counts[s.json_name] = int(np.count_nonzero(stitch == s))

    # ---- faces
    sizes = np.diff(off).astype(np.int64)
    mesh = sm.mesh()
    corner_face = mesh.corner_face().astype(np.int64)
    found.add("face-size", np.flatnonzero(sizes < 3),
              lambda f: f"face {f} has {sizes[f]} corner{'s' if sizes[f] != 1 else ''}; a face needs at least 3")
    key = corner_face * max(n_vertices, 1) + fv
    order = np.argsort(key, kind="stable")
    repeat = order[1:][key[order][1:] == key[order][:-1]]
    repeat_faces, first_repeat = np.unique(corner_face[repeat], return_index=True)
    found.add("face-corners", np.arange(len(repeat_faces)),
              lambda i: f"face {repeat_faces[i]} visits vertex {fv[repeat[first_repeat[i]]]} more than once; "
                        f"the corners of a face are distinct")

    # ---- manifold and orientation
    topo = edge_topology(mesh)
    edges = topo.edges
    he_edge = topo.halfedge_edge.astype(np.int64)
    edge_count = topo.edge_count
    counts.update(interior_edges=int(np.count_nonzero(edge_count == 2)),
                  boundary_edges=int(np.count_nonzero(edge_count == 1)),
                  non_manifold_edges=int(np.count_nonzero(edge_count > 2)))

    def edge_name(e) -> str:
        return f"edge ({edges[e, 0]}, {edges[e, 1]})"

    def faces_on(e) -> str:
        return ", ".join(map(str, corner_face[np.flatnonzero(he_edge == e)].tolist()))

    found.add("non-manifold-edge", np.flatnonzero(edge_count > 2),
              lambda e: f"{edge_name(e)} is shared by {edge_count[e]} faces ({faces_on(e)}); at most 2 may share one")
    a, b = interior_halfedge_pairs(topo)
    fa, fb = corner_face[a], corner_face[b]
    same_way = np.flatnonzero(topo.halfedge_forward[a] == topo.halfedge_forward[b])
    corner_next = mesh.corner_next()

    def same_direction(i) -> str:
        u, v = fv[a[i]], fv[corner_next[a[i]]]
        return (f"faces {fa[i]} and {fb[i]} both run {u} -> {v}; faces sharing an edge run it in opposite "
                f"directions (one counter-clockwise orientation)")
    found.add("orientation", same_way, same_direction)
    found.add("non-manifold-vertex", non_manifold_vertices(mesh, topo),
              lambda v: f"vertex {v}: its faces form more than one fan around it")
    if not found.rule_counts:
        _check_outward(sm, mesh, corner_face, he_edge, edge_count, found)

    # ---- stitch types against roles
    _check_stitches(role, stitch, sizes, off, found)

    # ---- roles across interior edges
    ra, rb = role[a], role[b]
    wale_a, wale_b = ra == _W, rb == _W
    mixed = np.flatnonzero(wale_a != wale_b)
    found.add("edge-roles", mixed,
              lambda i: f"{edge_name(he_edge[a[i]])} is {Role(int(ra[i])).json_name} in face {fa[i]} but "
                        f"{Role(int(rb[i])).json_name} in face {fb[i]}; an interior edge is wale on both sides "
                        f"or course (top/bottom) on both")
    course = ~wale_a & ~wale_b
    counts.update(wale_edges=int(np.count_nonzero(wale_a & wale_b)), course_edges=int(np.count_nonzero(course)),
                  wale_mismatches=int(np.count_nonzero(course & (ra == rb))))

    # ---- yarns
    wale_pair = wale_a & wale_b
    boundary_he = edge_count[he_edge] == 1
    has_boundary_wale = np.bincount(corner_face[boundary_he & (role == _W)], minlength=m) > 0
    closed, is_open = _check_yarns(sm, fa[wale_pair], fb[wale_pair], has_boundary_wale, found)
    counts.update(closed_yarns=closed, open_yarns=is_open)
    return found.report(counts)


def _face_of(offsets: np.ndarray, i) -> int:
    """The row (face or yarn) of flat item i."""
    return int(np.searchsorted(offsets, i, side="right")) - 1


#: a closed surface whose mean thickness (2 volume / area) is under this share of its mean edge is flat:
#: two sheets lying on each other (a blade thinner than a stitch), whose volume's sign is rounding, not
#: orientation; a surface turned inside out encloses minus its whole volume
FLAT_THICKNESS_PER_EDGE = 0.05


def _check_outward(sm, mesh, corner_face, he_edge, edge_count, found: _Violations) -> None:
    """Closed components of an oriented manifold must enclose a positive volume (flat ones excepted)."""
    n_components, component = face_components(mesh)
    open_component = np.zeros(n_components, dtype=bool)
    open_component[component[corner_face[edge_count[he_edge] == 1]]] = True
    if open_component.all():
        return
    sizes = np.maximum(np.diff(sm.face_offsets).astype(np.int64) - 2, 0)
    tris = mesh.triangulate()
    p = tris.vertices[tris.faces]
    volume6 = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))
    tri_component = component[np.repeat(np.arange(sm.n_faces), sizes)]
    per_component = np.bincount(tri_component, weights=volume6, minlength=n_components) / 6.0
    area = np.bincount(tri_component, weights=np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1),
                       minlength=n_components) / 2.0
    he = mesh.halfedges()
    he_length = np.linalg.norm(mesh.vertices[he[:, 1]] - mesh.vertices[he[:, 0]], axis=1)
    he_component = component[corner_face]
    mean_edge = (np.bincount(he_component, weights=he_length, minlength=n_components)
                 / np.maximum(np.bincount(he_component, minlength=n_components), 1))
    flat = 2.0 * np.abs(per_component) < FLAT_THICKNESS_PER_EDGE * mean_edge * area
    inside_out = np.flatnonzero(~open_component & (per_component < 0) & ~flat)
    first_face = np.full(n_components, sm.n_faces, dtype=np.int64)
    np.minimum.at(first_face, component, np.arange(sm.n_faces))
    found.add("inside-out", inside_out,
              lambda k: f"the closed surface of face {first_face[k]} encloses a negative volume "
                        f"({per_component[k]:.6g} mm^3); faces are counter-clockwise seen from outside")


def _check_stitches(role, stitch, sizes, off, found: _Violations) -> None:
    """Corner counts and cyclic role sequences per stitch type."""
    expected_size = np.array([len(PATTERNS[s][0]) for s in Stitch])[stitch]
    wrong = np.flatnonzero((sizes != expected_size) & (sizes >= 3))

    def shape(f) -> str:
        s = Stitch(int(stitch[f]))
        return (f"face {f} is {s.json_name} but has {sizes[f]} corners; {s.json_name} faces have "
                f"{expected_size[f]} ({_roles_text(PATTERNS[s][0])})")
    found.add("stitch-shape", wrong, shape)
    bad_faces = []
    for size in sorted(set(expected_size.tolist())):
        faces = np.flatnonzero((sizes == size) & (expected_size == size))
        if len(faces) == 0:
            continue
        roles = role[off[faces][:, None] + np.arange(size)]
        code = _canonical_codes(roles)
        fits = np.zeros(len(faces), dtype=bool)
        for s, patterns in PATTERNS.items():
            if len(patterns[0]) != size:
                continue
            allowed = _canonical_codes(np.array(patterns))
            fits |= (stitch[faces] == s) & np.isin(code, allowed)
        bad_faces.append(faces[~fits])
    bad = np.sort(np.concatenate(bad_faces)) if bad_faces else np.zeros(0, dtype=np.int64)

    def roles_wrong(f) -> str:
        s = Stitch(int(stitch[f]))
        expected = " or ".join(_roles_text(p) for p in PATTERNS[s])
        return (f"face {f} is {s.json_name} but its edge roles read {_roles_text(role[off[f]:off[f + 1]])}; "
                f"{s.json_name} reads {expected}, cyclically")
    found.add("stitch-roles", bad, roles_wrong)


def _check_yarns(sm, wale_fa, wale_fb, has_boundary_wale, found: _Violations) -> tuple[int, int]:
    """Cover, links, closure and ends of the yarns; returns (closed, open) yarn counts.

    ``wale_fa[i]``, ``wale_fb[i]`` are the faces of interior edge i that is
    wale on both sides.
    """
    m = sm.n_faces
    yarn_faces = sm.yarn_faces.astype(np.int64)
    yarn_offsets = sm.yarn_offsets.astype(np.int64)
    length = np.diff(yarn_offsets)
    n_yarns = len(length)
    yarn_of = np.repeat(np.arange(n_yarns), length)
    found.add("yarn-empty", np.flatnonzero(length == 0), lambda y: f"yarn {y} has no faces")

    visits = np.bincount(yarn_faces, minlength=m)
    found.add("yarn-cover", np.flatnonzero(visits == 0),
              lambda f: f"face {f} is on no yarn; every face is on exactly one yarn")

    def visited_more(f) -> str:
        yarns = yarn_of[yarn_faces == f].tolist()
        return f"face {f} is visited {len(yarns)} times (by yarns {', '.join(map(str, yarns))}); once is the rule"
    found.add("yarn-cover", np.flatnonzero(visits > 1), visited_more)

    # wale adjacency as a multiset of ordered face pairs (an edge of a face with itself counts once)
    n = max(m, 1)
    keys = np.r_[wale_fa * n + wale_fb, (wale_fb * n + wale_fa)[wale_fa != wale_fb]]
    pair_keys, pair_count = np.unique(keys, return_counts=True)

    def shared(f, g) -> np.ndarray:
        """(k,) int64: wale edges shared by faces f[i] and g[i]."""
        q = np.asarray(f, dtype=np.int64) * n + np.asarray(g, dtype=np.int64)
        if len(pair_keys) == 0:
            return np.zeros(len(q), dtype=np.int64)
        at = np.minimum(np.searchsorted(pair_keys, q), len(pair_keys) - 1)
        return np.where(pair_keys[at] == q, pair_count[at], 0)

    step = np.flatnonzero(yarn_of[1:] == yarn_of[:-1]) if len(yarn_faces) else np.zeros(0, dtype=np.int64)
    unlinked = step[shared(yarn_faces[step], yarn_faces[step + 1]) == 0]
    found.add("yarn-link", unlinked,
              lambda i: f"yarn {yarn_of[i]} goes from face {yarn_faces[i]} to face {yarn_faces[i + 1]} "
                        f"(positions {i - yarn_offsets[yarn_of[i]]} and {i + 1 - yarn_offsets[yarn_of[i]]}), "
                        f"which share no wale edge")

    used = np.flatnonzero(length > 0)
    first = yarn_faces[yarn_offsets[used]]
    last = yarn_faces[yarn_offsets[used + 1] - 1]
    # a yarn of two faces closes through their second shared wale edge
    closed = shared(last, first) >= np.where(length[used] == 2, 2, 1)
    open_yarns, open_first, open_last = used[~closed], first[~closed], last[~closed]

    ends = [(open_yarns[~has_boundary_wale[open_first]], open_first[~has_boundary_wale[open_first]], "starts"),
            (open_yarns[~has_boundary_wale[open_last]], open_last[~has_boundary_wale[open_last]], "ends")]
    for yarns, faces, verb in ends:
        # a one-face yarn is reported once
        keep = np.ones(len(yarns), dtype=bool) if verb == "starts" else length[yarns] > 1
        yarns, faces = yarns[keep], faces[keep]
        found.add("yarn-open-end", np.arange(len(yarns)),
                  lambda i, yarns=yarns, faces=faces, verb=verb:
                  f"yarn {yarns[i]} is open but {verb} at face {faces[i]}, which has no wale edge on the "
                  f"boundary; an open yarn starts and ends at the boundary")

    # wale neighbours of the end faces of open yarns that are not on the yarn
    src = np.r_[wale_fa, wale_fb]
    dst = np.r_[wale_fb, wale_fa]
    yarn_at = np.full(m, -1, dtype=np.int64)
    yarn_at[yarn_faces] = yarn_of
    longer = length[open_yarns] > 1  # a one-face yarn's end is checked once
    for yarns, faces, verb in ((open_yarns, open_last, "stops early at its last"),
                               (open_yarns[longer], open_first[longer], "starts late at its first")):
        end_of = np.full(m, -1, dtype=np.int64)
        end_of[faces] = yarns
        early = np.flatnonzero((end_of[src] >= 0) & (yarn_at[dst] != end_of[src]))
        early = early[np.argsort(end_of[src[early]], kind="stable")]
        found.add("yarn-stops-early", early,
                  lambda i, end_of=end_of, verb=verb:
                  f"yarn {end_of[src[i]]} {verb} face {src[i]}, but that face's wale neighbour "
                  f"{dst[i]} is not on the yarn")
    n_closed = int(np.count_nonzero(closed))
    return n_closed, len(used) - n_closed
