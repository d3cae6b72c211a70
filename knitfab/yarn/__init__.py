"""Yarn curves from a stitch mesh (paper, Section 8): generation, files, checks.

The generator (:mod:`knitfab.yarn.generate`), the mesh-based relaxation
(:mod:`knitfab.yarn.relax`), the separation pass (:mod:`knitfab.yarn.separate`),
the BCC/OBJ files, and the checks (:mod:`knitfab.yarn.check`: clearance,
knit topology, crossing order); :mod:`knitfab.yarn.stage` runs them as the
``yarn`` stage.
"""

from knitfab.lazy import lazy_exports

#: the package's names, imported on first use: the command line imports the yarn stage's options
#: (knitfab.yarn.stage) at start-up, and runs before the yarn stage need neither the generator nor the checks
__getattr__, __all__ = lazy_exports(globals(), {
    "knitfab.yarn.generate": ("StitchLayout", "YarnModel", "generate_yarns"),
    "knitfab.yarn.bcc": ("write_bcc", "read_bcc", "polylines_obj"),
    "knitfab.yarn.check": ("Separation", "min_separation"),
})
