"""Yarn curves from a stitch mesh (paper, Section 8): generation, files, checks.

The generator (:mod:`knitfab.yarn.generate`), the mesh-based relaxation
(:mod:`knitfab.yarn.relax`), the separation pass (:mod:`knitfab.yarn.separate`),
the BCC/OBJ files, and the checks (:mod:`knitfab.yarn.check`: clearance,
knit topology, crossing order); :mod:`knitfab.yarn.stage` runs them as the
``yarn`` stage.
"""

from knitfab.lazy import lazy_exports

#: the package's names and the submodules that define them, imported on first use: the command line
#: imports the yarn stage's options (knitfab.yarn.stage) at start-up, and runs before the yarn stage need
#: neither the generator nor the checks
_EXPORTS = {
    "StitchLayout": "knitfab.yarn.generate",
    "YarnModel": "knitfab.yarn.generate",
    "generate_yarns": "knitfab.yarn.generate",
    "write_bcc": "knitfab.yarn.bcc",
    "read_bcc": "knitfab.yarn.bcc",
    "polylines_obj": "knitfab.yarn.bcc",
    "Separation": "knitfab.yarn.check",
    "min_separation": "knitfab.yarn.check",
}
__all__ = list(_EXPORTS)

__getattr__ = lazy_exports(globals(), _EXPORTS)
