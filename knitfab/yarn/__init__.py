"""Yarn curves from a stitch mesh (paper, Section 8): generation, files, checks.

The generator (:mod:`knitfab.yarn.generate`), the mesh-based relaxation
(:mod:`knitfab.yarn.relax`), the separation pass (:mod:`knitfab.yarn.separate`),
the BCC/OBJ files, and the checks (:mod:`knitfab.yarn.check`: clearance,
knit topology, crossing order); :mod:`knitfab.yarn.stage` runs them as the
``yarn`` stage.
"""

from knitfab.yarn.bcc import polylines_obj, read_bcc, write_bcc
from knitfab.yarn.check import Separation, min_separation
from knitfab.yarn.generate import StitchLayout, YarnModel, generate_yarns

__all__ = ["StitchLayout", "YarnModel", "generate_yarns", "write_bcc", "read_bcc", "polylines_obj",
           "Separation", "min_separation"]
