"""Types that cross the knit-structure stages (paper, Sections 5-7).

Both meshes keep their faces flat like :class:`knitfab.mesh.PolyMesh`:
``face_vertices[face_offsets[f]:face_offsets[f + 1]]`` are the corners of face
f, counter-clockwise seen from outside. Per-half-edge values are stored flat
alongside the corners: the value at corner index ``c`` belongs to the edge
from ``face_vertices[c]`` to the next corner of the same face (cyclic). This
is the ``edge_roles[f][k]`` convention of stitchmesh.json (SPEC.md).

- :class:`LabelledMesh` is the labelling stage's result: triangles and quads
  whose half-edges are wale or course (:class:`Label`), every interior edge
  labelled the same from both sides.
- :class:`StitchMesh` is the stitch-mesh stage's result: knit quads,
  increase/decrease pentagons and row-end quads whose half-edges are wale,
  bottom or top (:class:`Role`), with the yarn order of the faces.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from knitfab.mesh import PolyMesh, _frozen


class Label(IntEnum):
    """Half-edge label of the labelling stage (paper, Section 5)."""

    WALE = 0
    COURSE = 1


class Role(IntEnum):
    """Half-edge role in a stitch-mesh face (SPEC.md ``edge_roles``)."""

    WALE = 0
    BOTTOM = 1
    TOP = 2

    @property
    def json_name(self) -> str:
        return self.name.lower()


class Stitch(IntEnum):
    """Stitch type of a stitch-mesh face (SPEC.md ``stitch``)."""

    KNIT = 0
    INCREASE = 1
    DECREASE = 2
    ROW_END = 3

    @property
    def json_name(self) -> str:
        return self.name.lower()


def _freeze(obj, per_corner: str, **arrays) -> None:
    """Check and freeze the flat face arrays of ``obj`` and its other arrays (name -> dtype).

    ``per_corner`` names the array that needs one value per corner.
    """
    mesh = PolyMesh(obj.vertices, obj.face_offsets, obj.face_vertices)
    values = {"vertices": mesh.vertices, "face_offsets": mesh.face_offsets, "face_vertices": mesh.face_vertices}
    for name, dtype in arrays.items():
        values[name] = _frozen(np.ascontiguousarray(getattr(obj, name), dtype=dtype).ravel())
    if len(values[per_corner]) != len(mesh.face_vertices):
        raise ValueError(f"{per_corner} needs one value per corner")
    for name, value in values.items():
        object.__setattr__(obj, name, value)


class _Polygons:
    """What the labelled and the stitch mesh share: flat polygon arrays (``vertices``,
    ``face_offsets``, ``face_vertices``) with one more value per corner."""

    @property
    def n_faces(self) -> int:
        return len(self.face_offsets) - 1

    def mesh(self) -> PolyMesh:
        """The polygons alone."""
        return PolyMesh(self.vertices, self.face_offsets, self.face_vertices)


@dataclass(frozen=True, eq=False)
class LabelledMesh(_Polygons):
    """Triangles and quads with a wale/course label on every half-edge.

    Attributes
    ----------
    vertices : (n, 3) float64
        Positions in mm.
    face_offsets : (m + 1,) int32
        Face f has corners ``face_vertices[face_offsets[f]:face_offsets[f + 1]]``.
    face_vertices : (c,) int32
        Corners, counter-clockwise seen from outside.
    halfedge_label : (c,) int8
        :class:`Label` of the edge from corner c to the next corner of its face.
    """

    vertices: np.ndarray
    face_offsets: np.ndarray
    face_vertices: np.ndarray
    halfedge_label: np.ndarray

    def __post_init__(self):
        _freeze(self, "halfedge_label", halfedge_label=np.int8)

    @classmethod
    def from_lists(cls, vertices, faces: list[list[int]], labels: list[list[int]]) -> "LabelledMesh":
        """Build from per-face corner lists and per-face label lists."""
        mesh = PolyMesh.from_faces(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), faces)
        flat = np.fromiter((int(x) for row in labels for x in row), dtype=np.int8,
                           count=int(mesh.face_offsets[-1]))
        return cls(mesh.vertices, mesh.face_offsets, mesh.face_vertices, flat)

    def to_lists(self) -> tuple[list[list[int]], list[list[int]]]:
        """(faces, labels) as per-face lists, for editing."""
        off = self.face_offsets.tolist()
        fv = self.face_vertices.tolist()
        lab = self.halfedge_label.tolist()
        return ([fv[off[f]:off[f + 1]] for f in range(self.n_faces)],
                [lab[off[f]:off[f + 1]] for f in range(self.n_faces)])


@dataclass(frozen=True, eq=False)
class StitchMesh(_Polygons):
    """A stitch mesh (SPEC.md, stitchmesh.json version 1).

    Attributes
    ----------
    vertices : (n, 3) float64
        Positions in mm.
    face_offsets : (m + 1,) int32
        Face f has corners ``face_vertices[face_offsets[f]:face_offsets[f + 1]]``.
    face_vertices : (c,) int32
        Corners, counter-clockwise seen from outside.
    halfedge_role : (c,) int8
        :class:`Role` of the edge from corner c to the next corner of its face.
    stitch : (m,) int8
        :class:`Stitch` of each face.
    yarn_offsets : (y + 1,) int32
        Yarn i visits faces ``yarn_faces[yarn_offsets[i]:yarn_offsets[i + 1]]``.
    yarn_faces : (m,) int32
        Faces in yarn order.
    """

    vertices: np.ndarray
    face_offsets: np.ndarray
    face_vertices: np.ndarray
    halfedge_role: np.ndarray
    stitch: np.ndarray
    yarn_offsets: np.ndarray
    yarn_faces: np.ndarray

    def __post_init__(self):
        _freeze(self, "halfedge_role", halfedge_role=np.int8, stitch=np.int8, yarn_offsets=np.int32,
                yarn_faces=np.int32)
        if len(self.stitch) != self.n_faces:
            raise ValueError("stitch needs one value per face")
        if len(self.yarn_offsets) == 0 or self.yarn_offsets[0] != 0 or self.yarn_offsets[-1] != len(self.yarn_faces):
            raise ValueError("yarn_offsets must start at 0 and end at len(yarn_faces)")

    @property
    def n_yarns(self) -> int:
        return len(self.yarn_offsets) - 1

    def yarns(self) -> list[list[int]]:
        """Faces of each yarn, in yarn order."""
        off = self.yarn_offsets.tolist()
        faces = self.yarn_faces.tolist()
        return [faces[off[i]:off[i + 1]] for i in range(self.n_yarns)]
