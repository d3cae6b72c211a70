"""Smooth curves through points: Catmull-Rom evaluation and arc-length resampling.

The yarn files (BCC, SPEC.md) hold *uniform* Catmull-Rom control points: the
curve passes through every point, with the tangent at point i parallel to
``p[i + 1] - p[i - 1]``. :func:`catmull_rom` evaluates that curve (and the
centripetal variant, used while the yarns are built, which does not overshoot
between unevenly spaced key points); :func:`resample` spaces points evenly
along a curve.
"""

from __future__ import annotations

import numpy as np

from knitfab.geometry import rowdot


def _padded(points: np.ndarray, closed: bool) -> np.ndarray:
    if closed:
        return np.concatenate([points[-1:], points, points[:2]])
    # open: reflect the end points so that the end tangents follow the end chords
    return np.concatenate([2 * points[:1] - points[1:2], points, 2 * points[-1:] - points[-2:-1]])


def catmull_rom(points: np.ndarray, closed: bool, samples: int = 8, alpha: float = 0.0) -> np.ndarray:
    """Points on the Catmull-Rom curve through ``points``.

    Parameters
    ----------
    points : (k, 3) float
        Control points (k >= 2).
    closed : bool
        The curve returns from the last point to the first.
    samples : int
        Points per segment (the segment's start included, its end not; the
        last point of an open curve is appended).
    alpha : float
        0 uniform (the BCC curve), 0.5 centripetal.

    Returns
    -------
    (k * samples, 3) for a closed curve, ((k - 1) * samples + 1, 3) for an open one.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    q = _padded(p, closed)
    n = len(p) if closed else len(p) - 1
    chord = np.diff(q, axis=0)
    a, b, c = chord[:n], chord[1:n + 1], chord[2:n + 2]          # p1 - p0, p2 - p1, p3 - p2
    # per segment p1 -> p2 the Hermite form: its ends and its end tangents
    ends_tangents = np.empty((n, 4, 3))
    ends_tangents[:, 0], ends_tangents[:, 2] = q[1:n + 1], q[2:n + 2]
    if alpha == 0.0:
        # uniform: the cardinal form with tension 0.5
        ends_tangents[:, 1] = 0.5 * (a + b)
        ends_tangents[:, 3] = 0.5 * (b + c)
    else:
        length = np.sqrt(rowdot(chord, chord))
        length = np.sqrt(length) if alpha == 0.5 else length ** alpha
        length = np.maximum(length, 1e-12)[:, None]
        d01, d12, d23 = length[:n], length[1:n + 1], length[2:n + 2]
        # tangents of the non-uniform parametrisation, scaled to the segment [t1, t2]
        ends_tangents[:, 1] = (a / d01 - (a + b) / (d01 + d12) + b / d12) * d12
        ends_tangents[:, 3] = (b / d12 - (b + c) / (d12 + d23) + c / d23) * d12
    s = np.arange(samples, dtype=np.float64) / samples
    basis = np.stack([2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2], axis=1)
    out = np.matmul(basis, ends_tangents).reshape(-1, 3)
    if not closed:
        out = np.concatenate([out, p[-1:]])
    return out


def arc_lengths(polyline: np.ndarray, closed: bool) -> np.ndarray:
    """Cumulative length at each point (and, closed, the total as a last entry)."""
    p = np.asarray(polyline, dtype=np.float64)
    pts = np.concatenate([p, p[:1]]) if closed else p
    step = np.diff(pts, axis=0)
    out = np.zeros(len(step) + 1)
    np.cumsum(np.sqrt(rowdot(step, step)), out=out[1:])
    return out


def resample(polyline: np.ndarray, closed: bool, spacing: float, lengths: np.ndarray | None = None) -> np.ndarray:
    """Points evenly spaced along a polyline, about ``spacing`` apart.

    An open polyline keeps both end points; a closed one is split into
    equal arcs starting at its first point. At least 3 points (closed) or 2
    (open) come back. ``lengths``: the polyline's :func:`arc_lengths`, where
    the caller has them.
    """
    p = np.asarray(polyline, dtype=np.float64)
    s = arc_lengths(p, closed) if lengths is None else lengths
    total = s[-1]
    pts = np.concatenate([p, p[:1]]) if closed else p
    if closed:
        n = max(3, int(round(total / spacing)))
        t = np.arange(n) * (total / n)
    else:
        n = max(1, int(round(total / spacing)))
        t = np.linspace(0.0, total, n + 1)
    i = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(s) - 2)
    seg = np.maximum(s[i + 1] - s[i], 1e-300)
    f = ((t - s[i]) / seg)[:, None]
    return pts[i] * (1 - f) + pts[i + 1] * f
