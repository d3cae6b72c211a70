"""Printer profiles: the yarn diameter and the clearance a printing process
can hold between yarns that must not fuse.

The figures are typical values of the kind published in vendor design guides
for interlocking parts and print-in-place joints (FDM printer makers, SLS and
MJF print services). They are defaults to start from, not guarantees: check
your own printer's or service's guide and override them with
``yarn_diameter`` / ``gap``; the minimums are where parts start to break or
fuse, and are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

from knitfab.errors import InvalidInputError

#: A stitch is about this many (yarn diameter + gap) wide: a loop holds two
#: yarn crossings side by side, each with its clearance.
STITCH_SIZE_PER_YARN = 4.0


class Process(Enum):
    """Additive manufacturing process of a printer profile."""

    FDM = "fdm"
    SLS = "sls"
    MJF = "mjf"


@dataclass(frozen=True)
class PrinterProfile:
    """What a printing process needs from a knitted model.

    Attributes
    ----------
    name : str
        Profile name (``"fdm-pla"``, ...).
    process : Process
        The printing process.
    description : str
        Machine and material, in words.
    yarn_diameter : float
        Diameter of the printed yarn tube in mm.
    min_yarn_diameter : float
        Thinnest yarn the process prints reliably, in mm.
    gap : float
        Clear distance in mm between the tube surfaces of any two yarn parts
        that are not neighbours along the same yarn: the relaxation holds the
        yarns this far apart and the print's gap check requires it.
    min_gap : float
        Smallest gap the process keeps open (unfused), in mm: ``--gap``
        cannot go under it.
    resolution : float
        Chord error in mm the print files are written at: the tube meshes
        stay within half of it inside the exact tubes, so gaps measured on
        them differ from the exact ones by at most this.
    """

    name: str
    process: Process
    description: str
    yarn_diameter: float
    min_yarn_diameter: float
    gap: float
    min_gap: float
    resolution: float = 0.1

    @property
    def default_stitch_size(self) -> float:
        """Stitch width in mm: ``STITCH_SIZE_PER_YARN x (yarn_diameter + gap)``."""
        return STITCH_SIZE_PER_YARN * (self.yarn_diameter + self.gap)

    def with_overrides(self, *, yarn_diameter: float | None = None, gap: float | None = None) -> "PrinterProfile":
        """A copy with another yarn diameter and/or gap.

        Raises
        ------
        InvalidInputError
            A value that is not a finite number, or is under the profile's minimum.
        """
        changes = {}
        if yarn_diameter is not None:
            changes["yarn_diameter"] = self._checked("yarn diameter", "--yarn-diameter", yarn_diameter,
                                                     self.min_yarn_diameter)
        if gap is not None:
            changes["gap"] = self._checked("gap", "--gap", gap, self.min_gap)
        return replace(self, **changes) if changes else self

    def _checked(self, what: str, flag: str, value: float, minimum: float) -> float:
        value = float(value)
        if not math.isfinite(value) or value <= 0:
            raise InvalidInputError(f"{flag} {value:g}: the {what} must be a positive length in mm")
        if value < minimum:
            raise InvalidInputError(f"{flag} {value:g} mm is under the {self.name} minimum of {minimum:g} mm: "
                                    f"{self.description} cannot hold it; use {minimum:g} or more, or another "
                                    f"--printer")
        return value


PRINTERS: dict[str, PrinterProfile] = {
    p.name: p for p in (
        PrinterProfile("fdm-pla", Process.FDM, "FDM, 0.4 mm nozzle, PLA/PETG with soluble support",
                       yarn_diameter=2.0, min_yarn_diameter=1.6, gap=0.4, min_gap=0.4),
        PrinterProfile("fdm-tpu", Process.FDM, "FDM, TPU",
                       yarn_diameter=2.4, min_yarn_diameter=2.0, gap=0.6, min_gap=0.6),
        PrinterProfile("sls-pa12", Process.SLS, "SLS, nylon PA12",
                       yarn_diameter=1.5, min_yarn_diameter=1.0, gap=0.6, min_gap=0.5),
        PrinterProfile("mjf-pa12", Process.MJF, "MJF, nylon PA12",
                       yarn_diameter=1.5, min_yarn_diameter=1.0, gap=0.7, min_gap=0.5),
    )
}

DEFAULT_PRINTER = "fdm-pla"


def get_printer(name: str = DEFAULT_PRINTER, *, yarn_diameter: float | None = None,
                gap: float | None = None) -> PrinterProfile:
    """The printer profile ``name``, with optional overrides.

    Parameters
    ----------
    name : str
        One of :data:`PRINTERS` (``fdm-pla``, ``fdm-tpu``, ``sls-pa12``, ``mjf-pa12``).
    yarn_diameter, gap : float, optional
        Replace the profile's values (mm); refused under the profile's minimums.

    Raises
    ------
    InvalidInputError
        Unknown name, or an override that is not allowed.
    """
    try:
        profile = PRINTERS[name]
    except KeyError:
        raise InvalidInputError(f"unknown printer '{name}'; choose one of {', '.join(PRINTERS)}") from None
    return profile.with_overrides(yarn_diameter=yarn_diameter, gap=gap)
