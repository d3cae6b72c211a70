"""stitchmesh.json and stitchmesh.obj: the stitch mesh as files.

:func:`stitchmesh_to_json` and :func:`stitchmesh_from_json` write and read
the stitch-mesh file of SPEC.md (``stitchmesh.json``, version 1);
:func:`stitchmesh_to_obj` writes the polygons for mesh viewers, one group per
stitch type. The functions only turn text into a :class:`StitchMesh` and back:
the reader refuses what it cannot represent (a bad key, a length that
disagrees, an unknown name, an index out of range, a non-finite coordinate);
whether the mesh obeys the stitch-mesh rules is
:func:`knitfab.stitchmesh.validate.validate_stitchmesh`'s job.
"""

from __future__ import annotations

import json
import os
from itertools import chain
from pathlib import Path

import numpy as np

from knitfab.errors import InvalidInputError
from knitfab.knitmesh import Role, Stitch, StitchMesh

#: the ``format`` and ``version`` values of the file
FORMAT = "knitfab-stitchmesh"
VERSION = 1
#: every key of a version-1 file, in the order they are written
KEYS = ("format", "version", "units", "vertices", "faces", "edge_roles", "stitch", "yarns")
#: stitch names per line of the ``stitch`` list
_STITCHES_PER_LINE = 16

_ROLE_NAMES = tuple(role.json_name for role in Role)
_STITCH_NAMES = tuple(stitch.json_name for stitch in Stitch)
_ROLE_CODES = {name: code for code, name in enumerate(_ROLE_NAMES)}
_STITCH_CODES = {name: code for code, name in enumerate(_STITCH_NAMES)}


# --------------------------------------------------------------------------- writing

def stitchmesh_to_json(sm: StitchMesh) -> str:
    """The stitch mesh as stitchmesh.json text (version 1).

    Parameters
    ----------
    sm : StitchMesh
        Vertices (n, 3) float64 in mm, flat faces with one :class:`Role` per
        corner, one :class:`Stitch` per face and the yarns' face orders.

    Returns
    -------
    str
        One JSON object with the keys of SPEC.md in the order ``format``,
        ``version``, ``units``, ``vertices``, ``faces``, ``edge_roles``,
        ``stitch``, ``yarns``; one vertex, face, role list or yarn per line,
        16 stitch names per line, a final newline. Coordinates are written as
        the shortest decimal that reads back to the same float64, so a
        round trip through :func:`stitchmesh_from_json` is exact.

    Raises
    ------
    ValueError
        When a coordinate is NaN or infinite (JSON has no such numbers), or a
        role or stitch code is not one of :class:`Role` / :class:`Stitch`.

    Notes
    -----
    SPEC.md, "stitchmesh.json (version 1)"; the stitch mesh of Stitch
    Meshing (Wu et al. 2018, Section 7).
    """
    vertices = np.asarray(sm.vertices, dtype=np.float64)
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        raise ValueError(f"vertex {int(np.argmin(finite))} has a non-finite coordinate; JSON cannot hold it")
    roles = _names(sm.halfedge_role, _ROLE_NAMES, "halfedge_role")
    stitches = _names(sm.stitch, _STITCH_NAMES, "stitch")
    faces = _split(sm.face_vertices.tolist(), sm.face_offsets)
    edge_roles = _split(roles, sm.face_offsets)
    yarns = _split(sm.yarn_faces.tolist(), sm.yarn_offsets)
    stitch_lines = [stitches[i:i + _STITCHES_PER_LINE] for i in range(0, len(stitches), _STITCHES_PER_LINE)]
    parts = [f'{{"format": {json.dumps(FORMAT)}, "version": {VERSION}, "units": "mm",\n',
             ' "vertices": ', _rows(vertices.tolist()), ",\n",
             ' "faces": ', _rows(faces), ",\n",
             ' "edge_roles": ', _rows(edge_roles), ",\n",
             ' "stitch": ', _rows(stitch_lines, flatten=True), ",\n",
             ' "yarns": ', _rows(yarns), "}\n"]
    return "".join(parts)


def _names(codes: np.ndarray, names: tuple[str, ...], what: str) -> list[str]:
    codes = np.asarray(codes)
    bad = (codes < 0) | (codes >= len(names))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{what}[{i}] is {int(codes[i])}, not one of 0..{len(names) - 1}")
    return np.asarray(names, dtype=object)[codes].tolist()


def _split(flat: list, offsets: np.ndarray) -> list[list]:
    off = np.asarray(offsets).tolist()
    return [flat[a:b] for a, b in zip(off[:-1], off[1:])]


def _rows(rows: list[list], *, flatten: bool = False) -> str:
    """A JSON list of lists with one inner list per line (its items inline).

    ``flatten`` writes the items of all rows as one flat list, still broken
    into lines row by row.
    """
    if not rows:
        return "[]"
    # the compact dump has "],[" only between rows: the items are numbers or fixed names
    text = json.dumps(rows, separators=(", ", ": "), allow_nan=False)
    if flatten:
        return "[" + text[2:-2].replace("], [", ",\n  ") + "]"
    return "[\n  " + text[1:-1].replace("], [", "],\n  [") + "]"


def stitchmesh_to_obj(sm: StitchMesh, header_lines=()) -> str:
    """The stitch mesh's polygons as Wavefront OBJ text, grouped by stitch type.

    Parameters
    ----------
    sm : StitchMesh
        The stitch mesh; only vertices, faces and stitch types are written.
    header_lines : sequence of str
        Comment lines written first (without the ``#``).

    Returns
    -------
    str
        ``# ...`` lines, one ``v x y z`` per vertex (mm, 9 significant
        digits), then for each stitch type that occurs, in the order knit,
        increase, decrease, row_end, a ``g <name>`` line followed by one
        ``f a b c ...`` record (1-based, counter-clockwise) per face of that
        type, in stitchmesh.json order. Viewers can colour the groups.

    Notes
    -----
    SPEC.md, "The output folder": ``stitchmesh.obj`` is the stitch mesh's
    polygons for viewers; stitchmesh.json is the file that holds roles and
    yarns.
    """
    parts = [f"# {line}\n" for line in header_lines]
    parts.append(("v %.9g %.9g %.9g\n" * len(sm.vertices)) % tuple(np.asarray(sm.vertices).ravel().tolist()))
    faces = _split((sm.face_vertices.astype(np.int64) + 1).tolist(), sm.face_offsets)
    stitch = np.asarray(sm.stitch)
    for kind in Stitch:
        members = np.flatnonzero(stitch == kind).tolist()
        if members:
            parts.append(f"g {kind.json_name}\n")
            parts.append("".join("f " + " ".join(map(str, faces[f])) + "\n" for f in members))
    return "".join(parts)


# --------------------------------------------------------------------------- reading

def stitchmesh_from_json(text_or_path, *, source: str | None = None) -> StitchMesh:
    """Read a stitchmesh.json file (version 1) or its text.

    Parameters
    ----------
    text_or_path : str, bytes or path-like
        A path (``os.PathLike``, or a ``str`` that does not start with
        ``{``), or the JSON text itself (``bytes``, or a ``str`` starting
        with ``{`` after white space).
    source : str, optional
        The name used in error messages; default the path, or
        ``"stitchmesh.json"`` for text.

    Returns
    -------
    StitchMesh
        vertices (n, 3) float64 mm, face_offsets (m + 1,) int32,
        face_vertices (c,) int32, halfedge_role (c,) int8, stitch (m,) int8,
        yarn_offsets (y + 1,) int32, yarn_faces int32, as in the file. Keys
        other than those of version 1 are ignored.

    Raises
    ------
    InvalidInputError
        With one line ``"<source>: <problem>"`` when the file cannot be read,
        is not JSON, is not a knitfab stitch mesh of version 1 in mm, lacks
        a key, holds a value of the wrong kind, has lengths that disagree
        (roles per face corner, one stitch per face), names an unknown role
        or stitch, has an index out of range or a non-finite coordinate. The
        problem names the key and the element (``faces[3][1]``).

    Notes
    -----
    SPEC.md, "stitchmesh.json (version 1)". The stitch-mesh rules (face
    shapes, roles, yarns) are checked by
    :func:`knitfab.stitchmesh.validate.validate_stitchmesh`, not here.
    """
    text, source = _read(text_or_path, source)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise InvalidInputError(f"{source}: not JSON ({err.msg} at line {err.lineno} column {err.colno})") from None
    except RecursionError:
        raise InvalidInputError(f"{source}: not JSON (nested too deeply)") from None

    def fail(problem: str):
        return InvalidInputError(f"{source}: {problem}")

    if not isinstance(data, dict):
        raise fail(f"not a knitfab stitch mesh: expected a JSON object, got {_kind(data)}")
    if data.get("format") != FORMAT:
        got = f"format is {json.dumps(data['format'])}" if "format" in data else "no \"format\" key"
        raise fail(f"not a knitfab stitch mesh ({got}, expected \"{FORMAT}\")")
    version = data.get("version")
    if type(version) is not int or version != VERSION:
        raise fail(f"unsupported stitch-mesh version {json.dumps(version)} (this knitfab reads version {VERSION})")
    missing = [key for key in KEYS if key not in data]
    if missing:
        plural = "s" if len(missing) > 1 else ""
        raise fail(f"missing key{plural} " + ", ".join(f'"{key}"' for key in missing))
    if data["units"] != "mm":
        raise fail(f"units are {json.dumps(data['units'])}; version {VERSION} stitch meshes are in \"mm\"")

    vertices = _read_vertices(data["vertices"], fail)
    face_offsets, face_flat = _ragged(data["faces"], "faces", fail)
    face_vertices = _indices(face_flat, face_offsets, len(vertices), "faces", "vertex", "vertices", fail)
    n_faces = len(face_offsets) - 1

    role_offsets, role_flat = _ragged(data["edge_roles"], "edge_roles", fail)
    if len(role_offsets) != len(face_offsets):
        raise fail(f"edge_roles has {len(role_offsets) - 1} entries for {n_faces} faces")
    if not np.array_equal(role_offsets, face_offsets):
        f = int(np.argmax(np.diff(role_offsets) != np.diff(face_offsets)))
        n_roles, n_corners = int(role_offsets[f + 1] - role_offsets[f]), int(face_offsets[f + 1] - face_offsets[f])
        raise fail(f"edge_roles[{f}] has {n_roles} roles for the {n_corners} corners of faces[{f}]")
    roles = _codes(role_flat, _ROLE_CODES, lambda i: _at("edge_roles", face_offsets, i), fail)

    stitch = data["stitch"]
    if not isinstance(stitch, list):
        raise fail(f"stitch must be a list of names, got {_kind(stitch)}")
    if len(stitch) != n_faces:
        raise fail(f"stitch has {len(stitch)} entries for {n_faces} faces")
    stitches = _codes(stitch, _STITCH_CODES, lambda i: f"stitch[{i}]", fail)

    yarn_offsets, yarn_flat = _ragged(data["yarns"], "yarns", fail)
    yarn_faces = _indices(yarn_flat, yarn_offsets, n_faces, "yarns", "face", "faces", fail)
    return StitchMesh(vertices, face_offsets, face_vertices, roles, stitches, yarn_offsets, yarn_faces)


def _read(text_or_path, source: str | None) -> tuple[str, str]:
    if isinstance(text_or_path, (bytes, bytearray)):
        source = source or "stitchmesh.json"
        try:
            return bytes(text_or_path).decode("utf-8"), source
        except UnicodeDecodeError as err:
            raise InvalidInputError(f"{source}: not UTF-8 text (byte {err.start})") from None
    if isinstance(text_or_path, str) and text_or_path.lstrip().startswith("{"):
        return text_or_path, source or "stitchmesh.json"
    if not isinstance(text_or_path, (str, os.PathLike)):
        raise TypeError(f"expected JSON text or a path, got {type(text_or_path).__name__}")
    path = Path(text_or_path)
    source = source or str(path)
    try:
        return path.read_text(encoding="utf-8"), source
    except UnicodeDecodeError as err:
        raise InvalidInputError(f"{source}: not UTF-8 text (byte {err.start})") from None
    except OSError as err:
        raise InvalidInputError(f"{source}: cannot read ({err.strerror or err})") from None


def _kind(value) -> str:
    if isinstance(value, bool):
        return json.dumps(value)
    return {dict: "an object", list: "a list", str: "a string", int: "a number", float: "a number",
            type(None): "null"}.get(type(value), type(value).__name__)


def _at(key: str, offsets: np.ndarray, i: int) -> str:
    """``key[row][k]`` of flat item i."""
    row = int(np.searchsorted(offsets, i, side="right")) - 1
    return f"{key}[{row}][{i - int(offsets[row])}]"


def _read_vertices(value, fail) -> np.ndarray:
    if not isinstance(value, list):
        raise fail(f"vertices must be a list of [x, y, z], got {_kind(value)}")
    for i, row in enumerate(value):
        if not (isinstance(row, list) and len(row) == 3):
            raise fail(f"vertices[{i}] is not an [x, y, z] triple")
    flat = list(chain.from_iterable(value))
    for i, x in enumerate(flat):
        if type(x) not in (int, float):
            raise fail(f"vertices[{i // 3}][{i % 3}] is {_kind(x)}, not a coordinate")
    vertices = np.array(flat, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(vertices)
    if not finite.all():
        i, k = np.argwhere(~finite)[0]
        raise fail(f"vertices[{i}][{k}] is {vertices[i, k]}, not a finite coordinate")
    return vertices


def _ragged(value, key: str, fail) -> tuple[np.ndarray, list]:
    """(offsets (rows + 1,) int64, flat items) of a JSON list of lists."""
    if not isinstance(value, list):
        raise fail(f"{key} must be a list of lists, got {_kind(value)}")
    sizes = np.zeros(len(value) + 1, dtype=np.int64)
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise fail(f"{key}[{i}] must be a list, got {_kind(row)}")
        sizes[i + 1] = len(row)
    return np.cumsum(sizes), list(chain.from_iterable(value))


def _indices(flat: list, offsets: np.ndarray, n: int, key: str, item: str, items: str, fail) -> np.ndarray:
    """(len(flat),) int64 indices in [0, n), or a failure naming the first bad one."""
    for i, x in enumerate(flat):
        if type(x) is not int:
            raise fail(f"{_at(key, offsets, i)} is {_kind(x)}, not a {item} index")
    if not flat:
        return np.zeros(0, dtype=np.int64)
    # ints beyond int64 are out of range anyway: clip them to n before numpy sees them
    index = np.array([x if -1 <= x <= n else n for x in flat], dtype=np.int64)
    bad = (index < 0) | (index >= n)
    if bad.any():
        i = int(np.argmax(bad))
        raise fail(f"{_at(key, offsets, i)} is {item} {flat[i]}, but there are {n} {items}")
    return index


def _codes(names: list, codes: dict[str, int], where, fail) -> np.ndarray:
    """(len(names),) int8 codes of JSON names, or a failure naming the first unknown one."""
    out = [codes.get(x, -1) if isinstance(x, str) else -1 for x in names]
    array = np.array(out, dtype=np.int8)
    bad = array < 0
    if bad.any():
        i = int(np.argmax(bad))
        expected = ", ".join(f'"{name}"' for name in codes)
        raise fail(f"{where(i)} is {json.dumps(names[i])}, expected one of {expected}")
    return array
