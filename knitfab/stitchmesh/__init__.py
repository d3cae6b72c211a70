"""The stitch mesh (paper, Section 7): its file formats and its validity rules (SPEC.md, stitchmesh.json)."""

from knitfab.stitchmesh.io import stitchmesh_from_json, stitchmesh_to_json, stitchmesh_to_obj
from knitfab.stitchmesh.subdivide import build_stitch_mesh
from knitfab.stitchmesh.validate import StitchMeshReport, validate_stitchmesh

__all__ = ["stitchmesh_from_json", "stitchmesh_to_json", "stitchmesh_to_obj", "StitchMeshReport",
           "validate_stitchmesh", "build_stitch_mesh"]
