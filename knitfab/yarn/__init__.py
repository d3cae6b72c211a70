"""Yarn curves from a stitch mesh (paper, Section 8): generation, files, checks.

Work in progress (issue 4): the generator, the BCC/OBJ files and the
clearance measurement are here; the mesh-based relaxation, the topology check
and the ``yarn`` stage of the command line are not built yet.
"""

from knitfab.yarn.bcc import polylines_obj, read_bcc, write_bcc
from knitfab.yarn.check import Separation, min_separation
from knitfab.yarn.generate import StitchLayout, YarnModel, generate_yarns

__all__ = ["StitchLayout", "YarnModel", "generate_yarns", "write_bcc", "read_bcc", "polylines_obj",
           "Separation", "min_separation"]
