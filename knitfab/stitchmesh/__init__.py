"""The stitch mesh (paper, Section 7): its file formats and its validity rules (SPEC.md, stitchmesh.json)."""

from knitfab.lazy import lazy_exports

#: the package's names, imported on first use: the command line imports StitchMeshOptions
#: (knitfab.stitchmesh.stage) at start-up, and a remesh run needs none of these
__getattr__, __all__ = lazy_exports(globals(), {
    "knitfab.stitchmesh.io": ("stitchmesh_from_json", "stitchmesh_to_json", "stitchmesh_to_obj"),
    "knitfab.stitchmesh.validate": ("StitchMeshReport", "validate_stitchmesh"),
    "knitfab.stitchmesh.subdivide": ("build_stitch_mesh",),
})
