"""Small yarn curves for the print-stage tests (control points of uniform Catmull-Rom curves, mm)."""

from __future__ import annotations

import numpy as np


def ring(radius: float = 10.0, n: int = 64, centre=(0.0, 0.0, 0.0), axis: str = "z") -> np.ndarray:
    """A circle of ``n`` control points in the plane normal to ``axis``."""
    t = 2 * np.pi * np.arange(n) / n
    a, b = radius * np.cos(t), radius * np.sin(t)
    zero = np.zeros(n)
    p = {"z": (a, b, zero), "y": (a, zero, b), "x": (zero, a, b)}[axis]
    return np.stack(p, 1) + np.asarray(centre, dtype=np.float64)


def hopf_link(radius: float = 6.0, n: int = 48) -> list:
    """Two interlocked rings: each passes through the other's middle, ``radius`` from its centreline."""
    return [ring(radius, n), ring(radius, n, centre=(radius, 0.0, 0.0), axis="y")]


def line(start, end, n: int = 41) -> np.ndarray:
    return np.linspace(np.asarray(start, float), np.asarray(end, float), n)


def hairpin(gap_between_legs: float, length: float = 20.0, spacing: float = 1.0) -> np.ndarray:
    """An open U: two straight legs ``gap_between_legs`` apart (centre to centre), joined by a half circle."""
    r = 0.5 * gap_between_legs
    leg = np.arange(0.0, length, spacing)
    down = np.stack([leg[::-1], np.full_like(leg, r), np.zeros_like(leg)], 1)
    t = np.linspace(0.5 * np.pi, 1.5 * np.pi, max(3, int(np.pi * r / spacing)) + 1)[1:-1]
    turn = np.stack([r * np.cos(t), r * np.sin(t), np.zeros_like(t)], 1)
    up = np.stack([leg, np.full_like(leg, -r), np.zeros_like(leg)], 1)
    return np.concatenate([down, turn, up])
