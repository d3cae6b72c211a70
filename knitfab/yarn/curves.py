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
    n_seg = len(p) if closed else len(p) - 1
    p0, p1, p2, p3 = q[:n_seg], q[1:n_seg + 1], q[2:n_seg + 2], q[3:n_seg + 3]
    s = np.arange(samples, dtype=np.float64) / samples
    if alpha == 0.0:
        # uniform: the cardinal form with tension 0.5
        m1 = 0.5 * (p2 - p0)
        m2 = 0.5 * (p3 - p1)
    else:
        d01 = np.linalg.norm(p1 - p0, axis=1) ** alpha
        d12 = np.linalg.norm(p2 - p1, axis=1) ** alpha
        d23 = np.linalg.norm(p3 - p2, axis=1) ** alpha
        d01, d12, d23 = (np.maximum(x, 1e-12)[:, None] for x in (d01, d12, d23))
        # tangents of the non-uniform parametrisation, scaled to the segment [t1, t2]
        m1 = ((p1 - p0) / d01 - (p2 - p0) / (d01 + d12) + (p2 - p1) / d12) * d12
        m2 = ((p2 - p1) / d12 - (p3 - p1) / (d12 + d23) + (p3 - p2) / d23) * d12
    s = s[None, :, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    out = (h00 * p1[:, None] + h10 * m1[:, None] + h01 * p2[:, None] + h11 * m2[:, None]).reshape(-1, 3)
    if not closed:
        out = np.concatenate([out, p[-1:]])
    return out


def arc_lengths(polyline: np.ndarray, closed: bool) -> np.ndarray:
    """Cumulative length at each point (and, closed, the total as a last entry)."""
    p = np.asarray(polyline, dtype=np.float64)
    pts = np.concatenate([p, p[:1]]) if closed else p
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]


def resample(polyline: np.ndarray, closed: bool, spacing: float) -> np.ndarray:
    """Points evenly spaced along a polyline, about ``spacing`` apart.

    An open polyline keeps both end points; a closed one is split into
    equal arcs starting at its first point. At least 3 points (closed) or 2
    (open) come back.
    """
    p = np.asarray(polyline, dtype=np.float64)
    s = arc_lengths(p, closed)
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
