"""Mesh types that cross stage boundaries.

Positions are float64 millimetres, indices int32. Polygon meshes keep their
faces flat: ``face_vertices`` holds every face's corners one after another and
``face_offsets`` (length ``n_faces + 1``) says where each face starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class TriMesh:
    """A triangle mesh.

    Attributes
    ----------
    vertices : (n, 3) float64
        Vertex positions in mm.
    faces : (m, 3) int32
        Vertex indices of each triangle, counter-clockwise seen from outside.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        object.__setattr__(self, "vertices", _frozen(vertices))
        object.__setattr__(self, "faces", _frozen(faces))

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def face_normals(self, normalized: bool = True) -> np.ndarray:
        """(m, 3) float64: face normals (unit, or twice the area when not normalised)."""
        p = self.vertices[self.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        if normalized:
            length = np.linalg.norm(n, axis=1, keepdims=True)
            n = n / np.where(length > 0, length, 1.0)
        return n

    def face_areas(self) -> np.ndarray:
        """(m,) float64: triangle areas in mm^2."""
        return 0.5 * np.linalg.norm(self.face_normals(normalized=False), axis=1)

    def area(self) -> float:
        return float(self.face_areas().sum())

    def as_poly(self) -> "PolyMesh":
        return PolyMesh(self.vertices, np.arange(0, 3 * self.n_faces + 1, 3), self.faces.ravel())


@dataclass(frozen=True, eq=False)
class PolyMesh:
    """A polygon mesh with faces of any size, stored flat.

    Attributes
    ----------
    vertices : (n, 3) float64
        Vertex positions in mm.
    face_offsets : (m + 1,) int32
        Face f has corners ``face_vertices[face_offsets[f]:face_offsets[f + 1]]``.
    face_vertices : (face_offsets[-1],) int32
        Corner vertex indices, counter-clockwise seen from outside.
    """

    vertices: np.ndarray
    face_offsets: np.ndarray
    face_vertices: np.ndarray

    def __post_init__(self):
        vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        offsets = np.ascontiguousarray(self.face_offsets, dtype=np.int32).ravel()
        corners = np.ascontiguousarray(self.face_vertices, dtype=np.int32).ravel()
        if len(offsets) == 0 or offsets[0] != 0 or offsets[-1] != len(corners):
            raise ValueError("face_offsets must start at 0 and end at len(face_vertices)")
        object.__setattr__(self, "vertices", _frozen(vertices))
        object.__setattr__(self, "face_offsets", _frozen(offsets))
        object.__setattr__(self, "face_vertices", _frozen(corners))

    @classmethod
    def from_faces(cls, vertices: np.ndarray, faces) -> "PolyMesh":
        """Build from a list of index sequences (or an (m, k) array)."""
        if isinstance(faces, np.ndarray) and faces.ndim == 2:
            m, k = faces.shape
            return cls(vertices, np.arange(0, m * k + 1, k), faces.ravel())
        sizes = np.fromiter((len(f) for f in faces), dtype=np.int64, count=len(faces))
        offsets = np.zeros(len(faces) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        flat = np.fromiter((v for f in faces for v in f), dtype=np.int64, count=int(offsets[-1]))
        return cls(vertices, offsets, flat)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.face_offsets) - 1

    def face_sizes(self) -> np.ndarray:
        """(m,) int32: number of corners of each face."""
        return np.diff(self.face_offsets)

    def faces(self) -> list[list[int]]:
        """Faces as a list of corner lists (for writers and small meshes)."""
        flat = self.face_vertices.tolist()
        off = self.face_offsets.tolist()
        return [flat[off[f]:off[f + 1]] for f in range(self.n_faces)]

    def corner_face(self) -> np.ndarray:
        """(c,) int32: the face of every corner."""
        return np.repeat(np.arange(self.n_faces, dtype=np.int32), self.face_sizes())

    def corner_next(self) -> np.ndarray:
        """(c,) int32: index of the next corner around the same face."""
        idx = np.arange(len(self.face_vertices), dtype=np.int32) + 1
        ends = self.face_offsets[1:] - 1
        idx[ends] = self.face_offsets[:-1]
        return idx

    def halfedges(self) -> np.ndarray:
        """(c, 2) int32: the directed edge from every corner to the next one."""
        return np.stack([self.face_vertices, self.face_vertices[self.corner_next()]], axis=1)

    def area_vectors(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """(m, 3): each face's area vector (Newell: twice the area along the normal), at ``vertices``
        (default the mesh's own positions; the same corners at other positions)."""
        v = self.vertices if vertices is None else vertices
        fv = self.face_vertices
        cross = np.cross(v[fv], v[fv[self.corner_next()]])
        out = np.zeros((self.n_faces, 3))
        np.add.at(out, self.corner_face(), cross)
        return out

    def vertex_normals(self) -> np.ndarray:
        """(n, 3): unit vertex normals, the sum of the area vectors of the faces around each vertex."""
        n = np.zeros_like(self.vertices, dtype=np.float64)
        np.add.at(n, self.face_vertices, self.area_vectors()[self.corner_face()])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def triangulate(self) -> TriMesh:
        """Fan-triangulate every face (exact for triangles and convex quads)."""
        sizes = self.face_sizes()
        start = np.repeat(self.face_offsets[:-1], np.maximum(sizes - 2, 0))
        k = np.arange(len(start)) - np.repeat(np.cumsum(np.maximum(sizes - 2, 0)) - np.maximum(sizes - 2, 0),
                                              np.maximum(sizes - 2, 0))
        fv = self.face_vertices
        tris = np.stack([fv[start], fv[start + k + 1], fv[start + k + 2]], axis=1)
        return TriMesh(self.vertices, tris)

    def area(self) -> float:
        return self.triangulate().area()


def as_poly(mesh) -> PolyMesh:
    """A :class:`PolyMesh` view of a TriMesh or PolyMesh."""
    return mesh.as_poly() if isinstance(mesh, TriMesh) else mesh
