"""BCC yarn files and OBJ polylines.

BCC (SPEC.md, "Yarn files"): a 64-byte header, then per curve an int32
point count (negative for a closed curve) and its float32 xyz triples. The
header: ``b"BCC"``, byte 0x44 (4-byte integers and floats), the curve type
``b"C0"`` (uniform Catmull-Rom), the dimension 3, an up-axis byte, the
curve count and the total control-point count (uint64 each) and 40 bytes of
free text. Little-endian throughout.
"""

from __future__ import annotations

import struct

import numpy as np

from knitfab.errors import InvalidInputError

HEADER_SIZE = 64
_HEADER = struct.Struct("<3sB2sBBQQ40s")
assert _HEADER.size == HEADER_SIZE
UP_AXIS = {"x": 0, "y": 1, "z": 2}


def write_bcc(curves, closed, *, text: str = "", up: str = "z") -> bytes:
    """The bytes of a BCC file holding ``curves``.

    Parameters
    ----------
    curves : sequence of (k, 3) float
        Control points, mm (stored as float32).
    closed : sequence of bool
    text : str
        Free text for the header (ASCII, cut at 40 bytes).
    up : {"x", "y", "z"}
        Up axis recorded in the header.
    """
    closed = list(closed)
    if len(closed) != len(curves):
        raise ValueError("one closed flag per curve")
    total = sum(len(c) for c in curves)
    head = _HEADER.pack(b"BCC", 0x44, b"C0", 3, UP_AXIS[up], len(curves), total,
                        text.encode("ascii", "replace")[:40].ljust(40, b"\0"))
    parts = [head]
    for c, cl in zip(curves, closed):
        c = np.asarray(c, dtype="<f4")
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError("curves must be (k, 3) arrays")
        parts.append(struct.pack("<i", -len(c) if cl else len(c)))
        parts.append(c.tobytes())
    return b"".join(parts)


def read_bcc(data: bytes, *, source: str = "yarn.bcc") -> tuple[list[np.ndarray], np.ndarray, str]:
    """Curves of a BCC file.

    Returns
    -------
    curves : list of (k, 3) float64
    closed : (n,) bool
    text : str
        The header's free text.

    Raises
    ------
    InvalidInputError
        Not a BCC file of 4-byte values, 3D uniform Catmull-Rom curves; or its
        counts disagree with its length (one line naming the problem).
    """
    if len(data) < HEADER_SIZE:
        raise InvalidInputError(f"{source}: too short for a BCC file ({len(data)} bytes, the header alone is 64)")
    magic, size_byte, kind, dims, _up, n_curves, n_points, text = _HEADER.unpack_from(data)
    if magic != b"BCC":
        raise InvalidInputError(f"{source}: not a BCC file (it does not start with 'BCC')")
    if size_byte != 0x44:
        raise InvalidInputError(f"{source}: BCC with value size byte 0x{size_byte:02x}; knitfab reads 0x44 "
                                f"(4-byte integers and floats)")
    if kind != b"C0" or dims != 3:
        raise InvalidInputError(f"{source}: BCC curves of type {kind!r} in {dims} dimensions; knitfab reads "
                                f"uniform Catmull-Rom ('C0') in 3")
    curves, closed = [], []
    pos = HEADER_SIZE
    for i in range(n_curves):
        if pos + 4 > len(data):
            raise InvalidInputError(f"{source}: the file ends inside curve {i} of {n_curves}")
        (count,) = struct.unpack_from("<i", data, pos)
        pos += 4
        k = abs(count)
        end = pos + 12 * k
        if end > len(data):
            raise InvalidInputError(f"{source}: curve {i} claims {k} points but the file ends first")
        pts = np.frombuffer(data, dtype="<f4", count=3 * k, offset=pos).reshape(k, 3).astype(np.float64)
        if not np.all(np.isfinite(pts)):
            raise InvalidInputError(f"{source}: curve {i} has a NaN or infinite coordinate")
        curves.append(pts)
        closed.append(count < 0)
        pos = end
    if pos != len(data):
        raise InvalidInputError(f"{source}: {len(data) - pos} bytes after the last of {n_curves} curves")
    total = sum(len(c) for c in curves)
    if total != n_points:
        raise InvalidInputError(f"{source}: the header counts {n_points} control points, the curves hold {total}")
    return curves, np.asarray(closed, dtype=bool), text.rstrip(b"\0").decode("ascii", "replace")


def polylines_obj(curves, closed, header: list[str] | None = None) -> str:
    """An OBJ file with one ``l`` record per curve (closed curves repeat their first point index)."""
    lines = [f"# {h}" for h in (header or [])]
    base = 1
    records = []
    for c, cl in zip(curves, closed):
        c = np.asarray(c, dtype=np.float64)
        lines.extend(f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in c.tolist())
        idx = list(range(base, base + len(c)))
        if cl:
            idx.append(base)
        records.append("l " + " ".join(map(str, idx)))
        base += len(c)
    return "\n".join(lines + records) + "\n"
