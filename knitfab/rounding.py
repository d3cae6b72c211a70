"""Rounding of the numbers that knitfab's advice lines give (a scale, a stitch count, a size)."""

from __future__ import annotations

import math


def round_up_2(x: float) -> float:
    """``x`` (positive) rounded up to two significant digits."""
    step = 10.0 ** (math.floor(math.log10(x)) - 1)
    return float(f"{math.ceil(x / step * (1 - 1e-12)) * step:.2g}")


def round_down_2(x: float) -> float:
    """``x`` (positive) rounded down to two significant digits."""
    step = 10.0 ** (math.floor(math.log10(x)) - 1)
    return float(f"{math.floor(x / step * (1 + 1e-12)) * step:.2g}")


def round_up_to(x: float, step: float = 10.0):
    """``x`` rounded up to a multiple of ``step`` (a whole number for steps of 1 or more)."""
    r = math.ceil(x / step - 1e-9) * step
    return int(r) if step >= 1 else round(r, 6)
