"""knitfab: any 3D shape to a knitted yarn model.

The knit library. One module per pipeline stage; no command line, no printing.
Stages take and return small frozen dataclasses of numpy arrays (see
:mod:`knitfab.mesh`).
"""

__version__ = "0.1.0"

from knitfab.errors import KnitfabError, InvalidInputError, StageError  # noqa: E402,F401
