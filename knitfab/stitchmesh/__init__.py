"""The stitch mesh (paper, Section 7): its file formats and its validity rules (SPEC.md, stitchmesh.json)."""

from knitfab.lazy import lazy_exports

#: the package's names and the submodules that define them, imported on first use: the command line
#: imports StitchMeshOptions (knitfab.stitchmesh.stage) at start-up, and a remesh run needs none of these
_EXPORTS = {
    "stitchmesh_from_json": "knitfab.stitchmesh.io",
    "stitchmesh_to_json": "knitfab.stitchmesh.io",
    "stitchmesh_to_obj": "knitfab.stitchmesh.io",
    "StitchMeshReport": "knitfab.stitchmesh.validate",
    "validate_stitchmesh": "knitfab.stitchmesh.validate",
    "build_stitch_mesh": "knitfab.stitchmesh.subdivide",
}
__all__ = list(_EXPORTS)

__getattr__ = lazy_exports(globals(), _EXPORTS)
