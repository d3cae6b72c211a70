"""Print files: binary STL of the whole print, and 3MF with one mesh object per yarn.

The 3MF package follows the 3MF Core Specification (1.3): millimetre units,
one ``<object>`` with a ``<mesh>`` per yarn, and one more object made of
``<components>`` that reference them all, the only ``<item>`` of the
``<build>``. A slicer therefore loads the yarns as parts of one object and
cannot arrange them apart (they are interlocked: moving one alone would pull
it through the others). The knitfab version and the printer profile are in
the model's metadata (namespaced, as the specification asks of names it does
not define).

Both writers format all numbers in bulk (one C-level ``%`` over the whole
array), since a 4K-stitch print has millions of triangles.
"""

from __future__ import annotations

import io
import zipfile
from xml.sax.saxutils import escape, quoteattr

import numpy as np

CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""

RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""

CORE_NS = "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"
KNITFAB_NS = "https://knitfab.dev/3mf/2026"


def stl_bytes(meshes: list, header: str = "") -> bytes:
    """Binary STL of several meshes together.

    Parameters
    ----------
    meshes : list of (vertices (v, 3) float, triangles (t, 3) int)
    header : str
        Up to 80 ASCII characters (it must not start with "solid", which marks ASCII STL).

    Returns
    -------
    bytes
    """
    from printprep.solids import combine_meshes

    V, F, _ = combine_meshes(meshes)
    T = V.astype(np.float32)[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.maximum(length, 1e-30), 0.0)
    record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    data = np.zeros(len(T), dtype=record)
    data["normal"] = n
    data["v"] = T
    text = header.encode("ascii", "replace")[:80]
    if text.lower().startswith(b"solid"):
        text = b"binary " + text
    return text[:80].ljust(80, b" ") + np.uint32(len(T)).tobytes() + data.tobytes()


def _vertices_xml(vertices: np.ndarray) -> str:
    v = np.asarray(vertices, dtype=np.float64).reshape(-1)
    return ('<vertex x="%.6g" y="%.6g" z="%.6g"/>' * (len(v) // 3)) % tuple(v.tolist())


def _triangles_xml(triangles: np.ndarray) -> str:
    t = np.asarray(triangles, dtype=np.int64).reshape(-1)
    return ('<triangle v1="%d" v2="%d" v3="%d"/>' * (len(t) // 3)) % tuple(t.tolist())


#: where the build item puts the middle of the print's footprint: the middle of a 200 x 200 mm bed
BED_CENTRE = (100.0, 100.0)


def threemf_bytes(meshes: list, *, names: list[str] | None = None, metadata: dict | None = None,
                  object_name: str = "knit", place: bool = True) -> bytes:
    """A 3MF package: each mesh its own object, all of them components of one object, one build item.

    Parameters
    ----------
    meshes : list of (vertices (v, 3) float, triangles (t, 3) int)
        In mm, counter-clockwise from outside.
    names : list of str, optional
        Name of each mesh's object (default "yarn 1", "yarn 2", ...).
    metadata : dict, optional
        Name -> text. Names of the 3MF specification (``Title``, ``Designer``, ``Application``,
        ``CreationDate``, ...) are written as they are; others get the ``knitfab:`` namespace.
    object_name : str
        Name of the object that holds all meshes.
    place : bool
        Give the build item a translation that puts the print's lowest point on the bed (z = 0) and the
        middle of its footprint at :data:`BED_CENTRE`; the meshes keep the model's own coordinates.

    Returns
    -------
    bytes
        The zip package.
    """
    well_known = {"Title", "Designer", "Description", "Copyright", "LicenseTerms", "Rating", "CreationDate",
                  "ModificationDate", "Application"}
    names = names or [f"yarn {k + 1}" for k in range(len(meshes))]
    parts = [f'<?xml version="1.0" encoding="UTF-8"?>\n<model unit="millimeter" xml:lang="en-US" '
             f'xmlns="{CORE_NS}" xmlns:knitfab="{KNITFAB_NS}">\n']
    for key, value in (metadata or {}).items():
        name = key if key in well_known or ":" in key else f"knitfab:{key}"
        parts.append(f" <metadata name={quoteattr(name)}>{escape(str(value))}</metadata>\n")
    parts.append(" <resources>\n")
    for k, (v, t) in enumerate(meshes):
        parts.append(f'  <object id="{k + 1}" type="model" name={quoteattr(names[k])}><mesh><vertices>')
        parts.append(_vertices_xml(v))
        parts.append("</vertices><triangles>")
        parts.append(_triangles_xml(t))
        parts.append("</triangles></mesh></object>\n")
    whole = len(meshes) + 1
    parts.append(f'  <object id="{whole}" type="model" name={quoteattr(object_name)}><components>')
    parts.append("".join(f'<component objectid="{k + 1}"/>' for k in range(len(meshes))))
    parts.append("</components></object>\n </resources>\n")
    transform = ""
    if place and meshes:
        lo = np.min([np.min(v, axis=0) for v, _ in meshes], axis=0)
        hi = np.max([np.max(v, axis=0) for v, _ in meshes], axis=0)
        move = (BED_CENTRE[0] - 0.5 * (lo[0] + hi[0]), BED_CENTRE[1] - 0.5 * (lo[1] + hi[1]), -lo[2])
        transform = ' transform="1 0 0 0 1 0 0 0 1 %.6g %.6g %.6g"' % move
    parts.append(f' <build><item objectid="{whole}"{transform}/></build>\n</model>\n')
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("[Content_Types].xml", CONTENT_TYPES)
        z.writestr("_rels/.rels", RELS)
        z.writestr("3D/3dmodel.model", "".join(parts).encode("utf-8"))
    return buffer.getvalue()
