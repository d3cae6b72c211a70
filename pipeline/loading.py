"""Read a mesh file into a cleaned, validated triangle mesh in millimetres.

OBJ and OFF are read by the numpy parsers below (start-up time matters: the
CLI is timed as a whole process); PLY, STL and GLB go through trimesh, which
is imported only when such a file is read. Input files are only ever read.
"""

from __future__ import annotations

import hashlib
import io
import math
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from knitfab.errors import InvalidInputError
from knitfab.mesh import PolyMesh, TriMesh
from knitfab.validate import clean_and_validate, split_components, triangulate_polygons


class Units(Enum):
    """Length unit of an input file's coordinates."""

    MM = "mm"
    CM = "cm"
    M = "m"
    IN = "in"

    @property
    def mm_per_unit(self) -> float:
        return {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}[self.value]


class MeshFormat(Enum):
    """Mesh file formats knitfab reads, by file extension."""

    OBJ = "obj"
    OFF = "off"
    PLY = "ply"
    STL = "stl"
    GLB = "glb"
    JSON = "json"   # a stitch mesh (stitchmesh.json), for the stages after it
    BCC = "bcc"     # yarn curves (yarn_initial.bcc), for the relax stage

    @classmethod
    def from_path(cls, path: Path) -> "MeshFormat":
        suffix = path.suffix.lower().lstrip(".")
        try:
            return cls(suffix)
        except ValueError:
            known = ", ".join("." + f.value for f in cls)
            what = f"'.{suffix}'" if suffix else "(no file extension)"
            raise InvalidInputError(f"{path}: unknown mesh format {what}; knitfab reads {known}") from None


@dataclass(frozen=True, eq=False)
class LoadedInput:
    """A mesh file read, cleaned, validated and scaled to millimetres.

    Attributes
    ----------
    path : Path
        The file as given.
    format : MeshFormat
        The format it was read as.
    file_size : int
        Size of the file in bytes.
    sha256 : str
        Hex digest of the file's bytes.
    file_vertices, file_faces : int
        Vertex and face (polygon) records in the file, before cleaning.
    units : Units
        Units of the file's coordinates.
    scale_to : float or None
        Requested longest bounding-box side in mm, if any.
    scale : float
        Factor applied to the file's coordinates (mm per file unit, or the
        factor that makes the longest side ``scale_to``); about the origin.
    mesh : TriMesh
        The cleaned surface in mm, consistently oriented, closed parts outward.
    components : tuple of TriMesh
        ``mesh`` split into connected components.
    warnings : tuple of str
        What cleaning changed, one line each.
    polygons : PolyMesh
        The file's own polygons, scaled like ``mesh`` but not cleaned (a stage
        run on its own, such as ``knitfab stitchmesh remesh.obj``, needs them).
    stitch_mesh : StitchMesh or None
        For a stitchmesh.json input: the stitch mesh, scaled like ``mesh``.
    yarn : YarnModel or None
        For a .bcc input: its curves (scaled like ``mesh``, without
        provenance); ``mesh`` then holds their control points and no faces.
    """

    path: Path
    format: MeshFormat
    file_size: int
    sha256: str
    file_vertices: int
    file_faces: int
    units: Units
    scale_to: float | None
    scale: float
    mesh: TriMesh
    components: tuple[TriMesh, ...]
    warnings: tuple[str, ...]
    polygons: PolyMesh
    stitch_mesh: object = None
    yarn: object = None


def load_mesh(path, *, units: Units | str = Units.MM, scale_to: float | None = None) -> LoadedInput:
    """Read, clean, validate and scale a mesh file.

    Parameters
    ----------
    path : str or Path
        An OBJ, OFF, PLY, STL (ASCII or binary) or GLB file. Polygons are
        split into triangles (:func:`knitfab.validate.triangulate_polygons`).
    units : Units or str
        Units of the file's coordinates (``"mm"``, ``"cm"``, ``"m"``, ``"in"``).
    scale_to : float, optional
        Scale uniformly about the origin so that the longest side of the
        bounding box is this many mm (``units`` then has no effect).

    Returns
    -------
    LoadedInput

    Raises
    ------
    InvalidInputError
        The file is missing, unreadable, of an unknown format, does not
        parse, or is not a surface knitfab can work on (see
        :func:`knitfab.validate.clean_and_validate`); an option is invalid.
    """
    path = Path(path)
    units = _units(units)
    if scale_to is not None and not (math.isfinite(scale_to) and scale_to > 0):
        raise InvalidInputError(f"scale_to must be a positive length in mm, got {scale_to}")
    data = _read_bytes(path)
    fmt = MeshFormat.from_path(path)
    source = str(path)
    if not data.strip():
        raise InvalidInputError(f"{source}: the file is empty")
    stitch_mesh = None
    if fmt is MeshFormat.BCC:
        return _load_yarn(path, data, units, scale_to)
    if fmt is MeshFormat.JSON:
        from knitfab.stitchmesh import stitchmesh_from_json

        stitch_mesh = stitchmesh_from_json(data, source=source)
        raw = stitch_mesh.mesh()
    elif fmt is MeshFormat.OBJ:
        raw = parse_obj(data, source=source)
    elif fmt is MeshFormat.OFF:
        raw = parse_off(data, source=source)
    else:
        raw = _read_with_trimesh(data, fmt, source)
    mesh, warnings = clean_and_validate(raw.vertices, triangulate_polygons(raw), source=source)

    if scale_to is not None:
        extent = float(np.max(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)))
        scale = scale_to / extent
        if units is not Units.MM:
            warnings.append(f"units '{units.value}' have no effect: scale_to sets the size")
    else:
        scale = units.mm_per_unit
    if scale != 1.0:
        mesh = TriMesh(mesh.vertices * scale, mesh.faces)
        if stitch_mesh is not None:
            from dataclasses import replace

            stitch_mesh = replace(stitch_mesh, vertices=stitch_mesh.vertices * scale)
    return LoadedInput(
        path=path, format=fmt, file_size=len(data), sha256=hashlib.sha256(data).hexdigest(),
        file_vertices=raw.n_vertices, file_faces=raw.n_faces, units=units, scale_to=scale_to,
        scale=scale, mesh=mesh, components=tuple(split_components(mesh)), warnings=tuple(warnings),
        polygons=PolyMesh(raw.vertices * scale, raw.face_offsets, raw.face_vertices), stitch_mesh=stitch_mesh)


def _load_yarn(path: Path, data: bytes, units: Units, scale_to: float | None) -> LoadedInput:
    """A BCC yarn file as a LoadedInput: its curves, and their control points as a mesh without faces."""
    from knitfab.yarn import read_bcc
    from knitfab.yarn.generate import YarnModel

    source = str(path)
    curves, closed, _ = read_bcc(data, source=source)
    if not curves:
        raise InvalidInputError(f"{source}: the yarn file holds no curves")
    points = np.concatenate(curves)
    if not np.all(np.isfinite(points)):
        raise InvalidInputError(f"{source}: the yarn file has NaN or infinite coordinates")
    warnings = []
    if scale_to is not None:
        extent = float(np.max(points.max(axis=0) - points.min(axis=0)))
        if not extent > 0:
            raise InvalidInputError(f"{source}: the yarns have no extent to scale (--scale-to)")
        scale = scale_to / extent
        if units is not Units.MM:
            warnings.append(f"units '{units.value}' have no effect: scale_to sets the size")
    else:
        scale = units.mm_per_unit
    curves = [c * scale for c in curves]
    model = YarnModel(curves, np.asarray(closed, dtype=bool), diameter=0.0)   # the diameter comes from the printer
    mesh = TriMesh(points * scale, np.zeros((0, 3), np.int32))
    return LoadedInput(
        path=path, format=MeshFormat.BCC, file_size=len(data), sha256=hashlib.sha256(data).hexdigest(),
        file_vertices=len(points), file_faces=0, units=units, scale_to=scale_to, scale=scale, mesh=mesh,
        components=(), warnings=tuple(warnings),
        polygons=PolyMesh(mesh.vertices, np.zeros(1, np.int64), np.zeros(0, np.int64)), yarn=model)


def _units(units: Units | str) -> Units:
    if isinstance(units, Units):
        return units
    try:
        return Units(str(units).lower())
    except ValueError:
        known = ", ".join(u.value for u in Units)
        raise InvalidInputError(f"unknown units '{units}'; use one of {known}") from None


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InvalidInputError(f"{path}: is a folder, not a mesh file") from None
    except PermissionError:
        raise InvalidInputError(f"{path}: cannot read the file (permission denied)") from None
    except OSError as exc:
        raise InvalidInputError(f"{path}: cannot read the file ({exc.strerror or exc})") from None


# --------------------------------------------------------------------------- OBJ

_OBJ_VERTEX = re.compile(rb"^[ \t]*v[ \t]+([^\r\n]*)", re.M)
_OBJ_FACE = re.compile(rb"^[ \t]*f[ \t]+([^\r\n]*)", re.M)
_COMMENT = re.compile(rb"#[^\n]*")
_OBJ_FACE_SUFFIX = re.compile(rb"/[^ \t\n]*")


def parse_obj(data: bytes, *, source: str) -> PolyMesh:
    """Parse the ``v`` and ``f`` records of a Wavefront OBJ file.

    Parameters
    ----------
    data : bytes
        The file's contents.
    source : str
        Name of the file, for messages.

    Returns
    -------
    PolyMesh
        Vertices (x, y, z of each ``v`` record; extra values such as colours
        are ignored) and faces (vertex indices of each ``f`` record, 0-based,
        negative OBJ indices resolved, texture/normal indices dropped).
        Indices are not range-checked against the vertex count here unless
        they are relative.

    Raises
    ------
    InvalidInputError
        A record does not parse; the message gives its line number.
    """
    if b"\0" in data:
        raise InvalidInputError(f"{source}: not a text OBJ file (it contains binary data)")
    vertex_lines = _OBJ_VERTEX.findall(data)
    face_lines = _OBJ_FACE.findall(data)
    if not vertex_lines and not face_lines:
        return PolyMesh(np.zeros((0, 3)), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int32))
    vertices = _obj_vertices(data, vertex_lines, source)
    face_offsets, face_vertices = _obj_faces(data, face_lines, source)
    return PolyMesh(vertices, face_offsets, face_vertices)


def _numbers(blob: bytes, dtype, count: int) -> np.ndarray:
    """The ``count`` whitespace-separated numbers of ``blob``; ValueError where one does not parse."""
    values = np.fromstring(blob, dtype=dtype, sep=" ")   # numpy >= 2 raises at a token that is no number
    if len(values) != count:
        raise ValueError("not all numbers")
    return values


def _obj_vertices(data: bytes, lines: list[bytes], source: str) -> np.ndarray:
    if len(lines) == 0:
        return np.zeros((0, 3))
    blob = _COMMENT.sub(b"", b"\n".join(lines))
    counts = _tokens_per_line(blob, len(lines))
    short = np.flatnonzero(counts < 3)
    if len(short):
        raise _record_error(data, b"v", short[0], source, f"a vertex needs 3 coordinates, found {counts[short[0]]}")
    try:
        if np.all(counts == 3):
            return _numbers(blob, np.float64, 3 * len(lines)).reshape(-1, 3)
        starts = np.cumsum(counts) - counts   # extra values (colours, w) follow x, y, z: need not be numbers
        return np.array(blob.split())[starts[:, None] + np.arange(3)].astype(np.float64)
    except ValueError:
        bad = _first_bad_line(blob, lambda t: [float(x) for x in t[:3]])
        raise _record_error(data, b"v", bad, source, "vertex coordinates are not numbers") from None


def _obj_faces(data: bytes, lines: list[bytes], source: str):
    if len(lines) == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    blob = _OBJ_FACE_SUFFIX.sub(b"", _COMMENT.sub(b"", b"\n".join(lines)))
    counts = _tokens_per_line(blob, len(lines))
    short = np.flatnonzero(counts < 3)
    if len(short):
        raise _record_error(data, b"f", short[0], source,
                            f"a face needs at least 3 vertices, found {counts[short[0]]}")
    try:
        corners = _numbers(blob, np.int64, int(counts.sum()))
    except ValueError:
        bad = _first_bad_line(blob, lambda t: [int(x) for x in t])
        raise _record_error(data, b"f", bad, source, "face vertex indices are not integers") from None
    corner_face = np.repeat(np.arange(len(lines)), counts)
    if np.any(corners == 0):
        bad = corner_face[np.flatnonzero(corners == 0)[0]]
        raise _record_error(data, b"f", bad, source, "vertex index 0 (OBJ counts vertices from 1)")
    relative = corners < 0
    if relative.any():
        before = _vertices_before_faces(data)[corner_face]
        too_far = relative & (-corners > before)
        if too_far.any():
            k = np.flatnonzero(too_far)[0]
            raise _record_error(data, b"f", corner_face[k], source,
                                f"relative vertex index {corners[k]}, but only {before[k]} vertices precede it")
        corners = np.where(relative, before + corners, corners - 1)
    else:
        corners -= 1
    offsets = np.zeros(len(lines) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, corners


def _vertices_before_faces(data: bytes) -> np.ndarray:
    """Per ``f`` record, how many ``v`` records precede it (for relative indices)."""
    vertex_starts = [m.start() for m in _OBJ_VERTEX.finditer(data)]
    face_starts = [m.start() for m in _OBJ_FACE.finditer(data)]
    return np.searchsorted(vertex_starts, face_starts)


def _record_error(data: bytes, kind: bytes, index: int, source: str, problem: str) -> InvalidInputError:
    """An error naming the line of the ``index``-th record of ``kind``."""
    for k, match in enumerate((_OBJ_VERTEX if kind == b"v" else _OBJ_FACE).finditer(data)):
        if k == index:
            line = data.count(b"\n", 0, match.start()) + 1
            return InvalidInputError(f"{source}: line {line}: {problem}")
    return InvalidInputError(f"{source}: {problem}")


# --------------------------------------------------------------------------- OFF

def parse_off(data: bytes, *, source: str) -> PolyMesh:
    """Parse an ASCII OFF file (also COFF, NOFF, STOFF: extra values are ignored).

    Parameters
    ----------
    data : bytes
        The file's contents.
    source : str
        Name of the file, for messages.

    Returns
    -------
    PolyMesh
        Vertices and faces (0-based indices, not range-checked).

    Raises
    ------
    InvalidInputError
        The header or a record does not parse, or the file ends early.
    """
    if b"\0" in data:
        raise InvalidInputError(f"{source}: binary OFF files are not supported; save it as ASCII OFF")
    blob = _COMMENT.sub(b"", data)
    all_counts = _tokens_per_line(blob, blob.count(b"\n") + 1)
    line_number = np.flatnonzero(all_counts) + 1
    counts = all_counts[all_counts > 0]
    tokens = blob.split()
    line_start = np.cumsum(counts) - counts
    if len(tokens) == 0:
        return PolyMesh(np.zeros((0, 3)), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int32))
    header = tokens[0].upper()
    first_line = 0
    if header.endswith(b"OFF"):
        if header[:-3].strip(b"STCN"):
            raise InvalidInputError(f"{source}: OFF variant {header.decode(errors='replace')} is not supported "
                                    f"(knitfab reads OFF, COFF, NOFF and STOFF)")
        if len(tokens) > 1 and tokens[1].upper() == b"BINARY":
            raise InvalidInputError(f"{source}: binary OFF files are not supported; save it as ASCII OFF")
        if counts[0] == 1:
            first_line = 1
        else:  # "OFF nv nf ne" on one line
            line_start[0] += 1
            counts[0] -= 1
    elif not header.isdigit():
        raise InvalidInputError(f"{source}: not an OFF file (it does not start with OFF)")
    if first_line >= len(counts) or counts[first_line] < 2:
        raise InvalidInputError(f"{source}: line {line_number[min(first_line, len(counts) - 1)]}: "
                                f"expected the vertex and face counts")
    try:
        n_vertices, n_faces = (int(t) for t in tokens[line_start[first_line]:line_start[first_line] + 2])
    except ValueError:
        raise InvalidInputError(f"{source}: line {line_number[first_line]}: the vertex and face counts "
                                f"are not integers") from None
    if n_vertices < 0 or n_faces < 0:
        raise InvalidInputError(f"{source}: line {line_number[first_line]}: negative vertex or face count")
    vertex_lines = np.arange(first_line + 1, first_line + 1 + n_vertices)
    face_lines = np.arange(first_line + 1 + n_vertices, first_line + 1 + n_vertices + n_faces)
    if len(counts) < first_line + 1 + n_vertices + n_faces:
        found_v = min(n_vertices, len(counts) - first_line - 1)
        found_f = max(0, len(counts) - first_line - 1 - n_vertices)
        raise InvalidInputError(f"{source}: the file ends early: the header promises {n_vertices} vertices and "
                                f"{n_faces} faces, found {found_v} vertex and {found_f} face lines")
    token_array = np.array(tokens)
    short = vertex_lines[counts[vertex_lines] < 3]
    if len(short):
        raise InvalidInputError(f"{source}: line {line_number[short[0]]}: a vertex needs 3 coordinates")
    try:
        vertices = token_array[line_start[vertex_lines][:, None] + np.arange(3)].astype(np.float64)
    except ValueError:
        bad = _first_bad_index(token_array, line_start[vertex_lines], np.full(n_vertices, 3), float)
        raise InvalidInputError(f"{source}: line {line_number[vertex_lines[bad]]}: vertex coordinates are "
                                f"not numbers") from None
    try:
        sizes = token_array[line_start[face_lines]].astype(np.int64)
    except ValueError:
        bad = _first_bad_index(token_array, line_start[face_lines], np.ones(n_faces, dtype=np.int64), int)
        raise InvalidInputError(f"{source}: line {line_number[face_lines[bad]]}: a face must start with its "
                                f"number of vertices") from None
    wrong = np.flatnonzero((sizes < 3) | (sizes > counts[face_lines] - 1))
    if len(wrong):
        k = wrong[0]
        raise InvalidInputError(f"{source}: line {line_number[face_lines[k]]}: a face of {sizes[k]} vertices "
                                f"with {counts[face_lines[k]] - 1} indices (a face needs at least 3)")
    offsets = np.zeros(n_faces + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    corner_token = np.repeat(line_start[face_lines] + 1 - offsets[:-1], sizes) + np.arange(offsets[-1])
    try:
        corners = token_array[corner_token].astype(np.int64)
    except ValueError:
        bad = _first_bad_index(token_array, line_start[face_lines] + 1, sizes, int)
        raise InvalidInputError(f"{source}: line {line_number[face_lines[bad]]}: face vertex indices are "
                                f"not integers") from None
    return PolyMesh(vertices, offsets, corners)


# --------------------------------------------------------------------------- shared helpers

def _tokens_per_line(blob: bytes, n_lines: int) -> np.ndarray:
    """(n_lines,) int64: whitespace-separated tokens on each line of ``blob``."""
    chars = np.frombuffer(blob, dtype=np.uint8)
    space = (chars == 32) | ((chars >= 9) & (chars <= 13))
    token_start = ~space
    token_start[1:] &= space[:-1]
    line = np.cumsum(chars == 10)
    return np.bincount(line[token_start], minlength=n_lines)[:n_lines]


def _first_bad_line(blob: bytes, parse) -> int:
    """Index of the first line whose tokens ``parse`` rejects (error path only)."""
    for k, line in enumerate(blob.split(b"\n")):
        try:
            parse(line.split())
        except ValueError:
            return k
    return 0


def _first_bad_index(tokens: np.ndarray, starts: np.ndarray, lengths: np.ndarray, kind) -> int:
    """Index of the first run ``tokens[starts[k]:starts[k] + lengths[k]]`` that ``kind`` rejects."""
    for k, (start, length) in enumerate(zip(starts.tolist(), lengths.tolist())):
        try:
            [kind(t) for t in tokens[start:start + length]]
        except ValueError:
            return k
    return 0


# --------------------------------------------------------------------------- trimesh formats

def _read_with_trimesh(data: bytes, fmt: MeshFormat, source: str) -> PolyMesh:
    try:
        import trimesh
    except ImportError:
        raise InvalidInputError(f"{source}: reading .{fmt.value} files needs trimesh (pip install trimesh)") from None
    try:
        scene = trimesh.load_scene(io.BytesIO(data), file_type=fmt.value, process=False)
        loaded = scene.to_mesh()
    except Exception as exc:  # trimesh raises many types on malformed files
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InvalidInputError(f"{source}: cannot read as {fmt.value.upper()}: {detail}") from None
    vertices = np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:  # a point cloud has vertices but no faces: say how many points were read
        points = [g.vertices for g in scene.geometry.values() if len(getattr(g, "vertices", ())) > 0]
        if not points:
            raise InvalidInputError(f"{source}: cannot read as {fmt.value.upper()}: found no mesh data in it")
        vertices = np.concatenate(points)
    return PolyMesh.from_faces(vertices, faces)
