"""Clearance validation of a finished solid (``knitfab check print.3mf`` / ``print.stl``).

A solid has no centrelines, so only the mesh measures apply: each yarn is one
3MF mesh object, or one connected body of an STL; each must be watertight
(every edge shared by two triangles, consistently oriented) with a positive
volume; the union of all of them must have as many bodies as there are
yarns (none fuses with another); and manifold3d's ``min_gap`` and the exact
triangle-triangle search measure the clear distance between every two yarns.
Gaps between two parts of one yarn need its centreline to tell neighbours
along it from contacts, so they are checked on yarn files, not on solids.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from knitfab.errors import InvalidInputError
from printprep.gaps import PLACE_DIAMETERS, manifold_min_gaps, thresholds, triangle_check
from printprep.printers import PrinterProfile
from printprep.report import json_number
from printprep.solids import combine_meshes, fused_components, to_manifold, watertight


def read_3mf(path: Path) -> list:
    """The mesh objects of a 3MF file: list of (name, vertices (v, 3) float64, triangles (t, 3) int64), with
    the unit scaled to mm, in each object's own coordinates (the build item's placement on the bed is
    not applied, so positions match the yarn files')."""
    from lxml import etree

    try:
        with zipfile.ZipFile(path) as z:
            names = [n for n in z.namelist() if n.lower().endswith(".model")]
            if not names:
                raise InvalidInputError(f"{path}: not a 3MF package (no 3D model part)")
            root = etree.fromstring(z.read(names[0]))
    except (zipfile.BadZipFile, etree.XMLSyntaxError) as exc:
        raise InvalidInputError(f"{path}: not a readable 3MF file ({exc})") from None
    ns = {"m": root.nsmap.get(None, "http://schemas.microsoft.com/3dmanufacturing/core/2015/02")}
    scale = {"micron": 0.001, "millimeter": 1.0, "centimeter": 10.0, "meter": 1000.0, "inch": 25.4,
             "foot": 304.8}.get(root.get("unit", "millimeter"), 1.0)
    out = []
    for obj in root.iterfind(".//m:resources/m:object", ns):
        mesh = obj.find("m:mesh", ns)
        if mesh is None:
            continue
        V = np.array([[float(v.get("x")), float(v.get("y")), float(v.get("z"))]
                      for v in mesh.iterfind("m:vertices/m:vertex", ns)], dtype=np.float64).reshape(-1, 3)
        T = np.array([[int(t.get("v1")), int(t.get("v2")), int(t.get("v3"))]
                      for t in mesh.iterfind("m:triangles/m:triangle", ns)], dtype=np.int64).reshape(-1, 3)
        out.append((obj.get("name") or f"object {obj.get('id')}", V * scale, T))
    if not out:
        raise InvalidInputError(f"{path}: the 3MF file has no mesh objects")
    return out


def read_solid(path: Path) -> list:
    """The yarn meshes of a .3mf (one per mesh object) or .stl (one per connected body) file."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such file")
    if path.suffix.lower() == ".3mf":
        return read_3mf(path)
    import trimesh

    try:
        mesh = trimesh.load(io.BytesIO(path.read_bytes()), file_type="stl", process=True)
    except Exception as exc:
        raise InvalidInputError(f"{path}: not a readable STL file ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InvalidInputError(f"{path}: the STL file has no triangles")
    bodies = mesh.split(only_watertight=False)
    return [(f"body {k + 1}", np.asarray(b.vertices, dtype=np.float64), np.asarray(b.faces, dtype=np.int64))
            for k, b in enumerate(bodies)]


def check_solid(meshes: list, profile: PrinterProfile, *, source: str = "", version: str = "",
                device: str = "cpu") -> tuple[dict, list]:
    """The clearance report of a solid made of yarn meshes.

    Parameters
    ----------
    meshes : list of (name, vertices, triangles)
    profile : PrinterProfile
        Its ``gap`` is required between any two yarns.
    source, version : str
        For the report.
    device : str

    Returns
    -------
    report : dict
        ``pass``, ``failures``, per-yarn figures, the smallest gap, violations (docs/formats.md).
    violations : list of Violation
    """
    required = profile.gap
    # the same allowance as the print stage's mesh check: the relaxation's tolerance and the mesh's chord error
    least = thresholds(profile.yarn_diameter, profile.gap, profile.resolution).mesh
    tolerance = required - least
    per_yarn, manifolds = [], []
    for k, (name, V, T) in enumerate(meshes):
        tight = watertight(T)
        volume, genus, m = float("nan"), None, None
        if tight:
            try:
                m = to_manifold(V, T, name)
                volume, genus = float(m.volume()), int(m.genus())
            except Exception:
                m = None
        manifolds.append(m)
        per_yarn.append({"yarn": k + 1, "name": name, "triangles": int(len(T)), "watertight": tight,
                         "manifold": m is not None, "volume_mm3": None if m is None else round(volume, 3),
                         "genus": genus})
    failures = []
    broken = [p["yarn"] for p in per_yarn if not (p["watertight"] and p["manifold"] and (p["volume_mm3"] or 0) > 0)]
    if broken:
        failures.append(f"{len(broken)} of {len(meshes)} yarn meshes are not watertight solids "
                        f"(e.g. {meshes[broken[0] - 1][0]})")
    fused = None
    if not broken:
        fused, _ = fused_components(manifolds)
        if fused != len(meshes):
            failures.append(f"the union of all yarns has {fused} bod{'y' if fused == 1 else 'ies'} instead of {len(meshes)}: yarns fuse")
    V, F, tri_yarn = combine_meshes((V, T) for _, V, T in meshes)
    # no centrelines: two triangles of one yarn are always neighbours
    check, _ = triangle_check(V, F, tri_yarn, np.zeros(len(F)), np.zeros(len(meshes)), required=least,
                              exclude=np.inf, search=1.5 * required,
                              place_radius=PLACE_DIAMETERS * profile.yarn_diameter, device=device)
    listed, n_places = check.violations, check.n_places
    if n_places:
        v = listed[0]
        failures.append(f"{n_places} places where two yarns come closer than {least:.3g} mm (the gap {required:g} "
                        f"mm less the tolerance; closest "
                        f"{v.gap:.3f} mm, yarns {v.yarns[0] + 1} and {v.yarns[1] + 1})")
    best = float("inf")
    lo, hi = V.min(axis=0), V.max(axis=0)
    if all(m is not None for m in manifolds):
        bounds = [np.stack([V0.min(axis=0), V0.max(axis=0)]) for _, V0, _ in meshes]
        best = manifold_min_gaps(bounds, manifolds, 1.5 * required)["manifold_min_gap"]
    low = check.min_gap
    return {"format": "knitfab-print-report", "version": 1, "knitfab": version, "source": source,
            "kind": "solid", "pass": not failures, "failures": failures,
            "printer": {"name": profile.name, "process": profile.process.value, "description": profile.description,
                        "yarn_diameter_mm": profile.yarn_diameter, "gap_mm": profile.gap},
            "required_gap_mm": required, "tolerance_mm": {"mesh": round(tolerance, 5)},
            "measured_min_gap_mm": {"mesh": json_number(low), "manifold_between_yarns": json_number(best),
                                    "within_one_yarn": "not measured: a solid has no centrelines"},
            "yarns": len(meshes), "watertight": not broken,
            "fusion": {"checked": fused is not None, "bodies": fused, "yarns": len(meshes),
                       "ok": fused == len(meshes)},
            "violations": {"mesh": {"count": n_places, "listed": [v.as_dict() for v in listed]}},
            "triangles": int(len(F)),
            "volume_mm3": round(float(sum(p["volume_mm3"] or 0.0 for p in per_yarn)), 3),
            "bounding_box_mm": {"min": lo.round(4).tolist(), "max": hi.round(4).tolist(),
                                "size": (hi - lo).round(4).tolist()},
            "per_yarn": per_yarn}, listed
