"""Shared fixtures: the real test models and small procedural meshes.

The real models live in ``../shared/models`` next to the checkout (override
with the environment variable ``KNITFAB_MODELS``); tests that need them are
marked ``models`` and skip, with the reason shown, when the folder is absent.
"""

from __future__ import annotations

import os
import types
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
MODELS_DIR = Path(os.environ.get("KNITFAB_MODELS", REPO.parent / "shared" / "models"))


@pytest.fixture
def models_dir() -> Path:
    """The folder of real test models (skips when absent)."""
    if not (MODELS_DIR / "README.md").is_file():
        pytest.skip(f"test models not found at {MODELS_DIR} (set KNITFAB_MODELS)")
    return MODELS_DIR


# --------------------------------------------------------------------------- procedural meshes
# Each builder returns (vertices (n, 3) float64, faces (m, 3) int64), faces
# counter-clockwise seen from outside.

def _grid(n_u: int, n_v: int, point, *, wrap_u=False, wrap_v=False, twist=False):
    """Triangulated parameter grid; ``point(u, v)`` maps [0, 1)^2 (or [0, 1]) to 3D.

    ``twist`` glues the u seam with v reversed (a Moebius strip).
    """
    cols = n_u if wrap_u else n_u + 1
    rows = n_v if wrap_v else n_v + 1
    u, v = np.meshgrid(np.arange(cols) / n_u, np.arange(rows) / n_v, indexing="ij")
    vertices = point(u.ravel(), v.ravel())
    i, j = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    i, j = i.ravel(), j.ravel()

    def index(a, b):
        wrapped = a >= cols
        a = np.where(wrapped, a - cols, a)
        if twist:
            b = np.where(wrapped, rows - 1 - b, b)
        return a * rows + (b % rows if wrap_v else b)

    v00, v10, v11, v01 = index(i, j), index(i + 1, j), index(i + 1, j + 1), index(i, j + 1)
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return vertices, faces.astype(np.int64)


def plane_patch(n: int = 8, size: float = 10.0):
    """A flat square of side ``size`` in z = 0, normals +z: open, one boundary loop."""
    return _grid(n, n, lambda u, v: np.stack([u * size, v * size, 0 * u], 1))


def open_cylinder(n_around: int = 24, n_up: int = 8, radius: float = 5.0, height: float = 10.0):
    """A tube without caps, normals outward: open, two boundary loops."""
    def point(u, v):
        t = 2 * np.pi * u
        return np.stack([radius * np.cos(t), radius * np.sin(t), height * v], 1)
    vertices, faces = _grid(n_around, n_up, point, wrap_u=True)
    return vertices, faces


def torus(n_around: int = 32, n_tube: int = 16, major: float = 10.0, minor: float = 3.0):
    """A closed torus (genus 1), normals outward."""
    def point(u, v):
        t, p = 2 * np.pi * u, 2 * np.pi * v
        r = major + minor * np.cos(p)
        return np.stack([r * np.cos(t), r * np.sin(t), minor * np.sin(p)], 1)
    return _grid(n_around, n_tube, point, wrap_u=True, wrap_v=True)


def sphere(subdivisions: int = 2, radius: float = 10.0, center=(0.0, 0.0, 0.0)):
    """A closed icosphere (genus 0), normals outward."""
    t = (1 + 5 ** 0.5) / 2
    vertices = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                      [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = len(vertices) + inverse.reshape(3, -1).T
        vertices = np.concatenate([vertices, vertices[unique].mean(axis=1)])
        a, b, c = faces.T
        ab, bc, ca = mid.T
        faces = np.concatenate([np.stack(f, 1) for f in ([a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca])])
    vertices = vertices / np.linalg.norm(vertices, axis=1, keepdims=True) * radius + np.asarray(center)
    return vertices, faces.astype(np.int64)


def voxel_surface(occupied, size: float = 10.0):
    """Boundary of a union of unit cubes, triangulated, normals outward.

    ``occupied`` is a list of (i, j, k) cells. Cells that touch only along an
    edge or at a corner give non-manifold edges or vertices.
    """
    occupied = {tuple(c) for c in occupied}
    # corner offsets of the outward face in each of the six directions, counter-clockwise from outside
    quads = {(1, 0, 0): [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
             (-1, 0, 0): [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
             (0, 1, 0): [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
             (0, -1, 0): [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
             (0, 0, 1): [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
             (0, 0, -1): [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)]}
    corner_index: dict = {}
    faces = []
    for cell in sorted(occupied):
        for direction, corners in quads.items():
            if tuple(np.add(cell, direction)) in occupied:
                continue
            ids = [corner_index.setdefault(tuple(np.add(cell, c)), len(corner_index)) for c in corners]
            faces += [[ids[0], ids[1], ids[2]], [ids[0], ids[2], ids[3]]]
    vertices = np.array(sorted(corner_index, key=corner_index.get), dtype=float) * size
    return vertices, np.array(faces, dtype=np.int64)


def genus2():
    """A plate with two holes (genus 2, closed), from unit cubes."""
    cells = [(i, j, 0) for i in range(5) for j in range(3) if (i, j) not in ((1, 1), (3, 1))]
    return voxel_surface(cells)


def moebius(n_around: int = 24, n_across: int = 4, radius: float = 10.0, width: float = 4.0):
    """A Moebius strip: a manifold surface with no consistent orientation."""
    def point(u, v):
        t = 2 * np.pi * u
        s = (v - 0.5) * width
        r = radius + s * np.cos(t / 2)
        return np.stack([r * np.cos(t), r * np.sin(t), s * np.sin(t / 2)], 1)
    return _grid(n_around, n_across, point, wrap_u=True, twist=True)


def fins():
    """Three triangles sharing one edge (a non-manifold edge)."""
    vertices = np.array([[0, 0, 0], [0, 0, 10], [10, 0, 5], [-5, 8, 5], [-5, -8, 5]], float)
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    return vertices, faces


def hourglass():
    """Two closed cubes sharing one corner vertex (a non-manifold vertex)."""
    return voxel_surface([(0, 0, 0), (1, 1, 1)])


def merge(*meshes):
    """Several meshes as one (disjoint components)."""
    vertices, faces, start = [], [], 0
    for v, f in meshes:
        vertices.append(v)
        faces.append(f + start)
        start += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


@pytest.fixture
def shapes():
    """The procedural mesh builders, as ``shapes.sphere()`` etc."""
    return types.SimpleNamespace(
        plane_patch=plane_patch, open_cylinder=open_cylinder, torus=torus, sphere=sphere, genus2=genus2,
        voxel_surface=voxel_surface, moebius=moebius, fins=fins, hourglass=hourglass, merge=merge)


def write_obj(path: Path, vertices, faces) -> Path:
    """Write a minimal OBJ (1-based ``f`` records)."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, float).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in face) for face in np.asarray(faces).tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def obj_file(tmp_path):
    """``obj_file(mesh, name="mesh.obj")`` writes (vertices, faces) to an OBJ in tmp_path."""
    def make(mesh, name: str = "mesh.obj") -> Path:
        return write_obj(tmp_path / name, *mesh)
    return make
