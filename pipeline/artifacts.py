"""Output files: atomic writes and the text formats of docs/formats.md.

Every output goes through :func:`atomic_write`: the bytes land under a
temporary name in the same folder and are renamed over the output name only
once complete, so a failed or interrupted run never leaves a half-written
file under an output name.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from knitfab.mesh import PolyMesh


def atomic_write(path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    Parameters
    ----------
    path : str or Path
        The output file; its folder must exist.
    data : bytes or str
        The whole contents (str is written as UTF-8).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; outputs get the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def current_umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def format_obj(mesh: PolyMesh, header: list[str] = ()) -> str:
    """A polygon mesh as Wavefront OBJ text.

    Parameters
    ----------
    mesh : PolyMesh
        Vertices (written with 9 significant digits) and faces of any size.
    header : list of str
        Comment lines written first (without the ``#``).

    Returns
    -------
    str
        ``# ...`` lines, then one ``v x y z`` per vertex, then one ``f a b c
        [d ...]`` per face with 1-based indices, faces in mesh order.
    """
    parts = [f"# {line}\n" for line in header]
    parts.append(("v %.9g %.9g %.9g\n" * mesh.n_vertices) % tuple(mesh.vertices.ravel().tolist()))
    sizes = mesh.face_sizes()
    lines = np.empty(mesh.n_faces, dtype=object)
    for size in np.unique(sizes).tolist():
        faces = np.flatnonzero(sizes == size)
        corners = mesh.face_vertices[mesh.face_offsets[faces][:, None] + np.arange(size)] + 1
        text = (("f" + " %d" * size + "\n") * len(faces)) % tuple(corners.ravel().tolist())
        lines[faces] = text.splitlines()
    if mesh.n_faces:
        parts.append("\n".join(lines.tolist()) + "\n")
    return "".join(parts)


def format_json(value) -> str:
    """``value`` as indented JSON; numpy scalars and arrays become plain numbers and lists."""
    return json.dumps(value, indent=2, default=_json_default) + "\n"


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")
