"""Rotation-minimising frames along polylines, one warp thread per curve.

:func:`rotation_minimising_frames` propagates a normal along each polyline by
the double reflection method (Wang, Juettler, Zheng and Liu, "Computation of
rotation minimizing frames", ACM TOG 27(1), 2008): reflect the frame in the
bisector plane of the chord to the next point, then in the plane that maps
the reflected tangent onto the next tangent. Along a closed curve the frame
that comes back to the start is generally turned by some angle (the curve's
total torsion); that angle is spread evenly over the arc length, so the frame
closes without a seam while still twisting as little as a closed frame can.
"""

from __future__ import annotations

import numpy as np

from knitfab.kernels import warp

wp = warp()


@wp.func
def _reflect(v: wp.vec3, axis: wp.vec3, c: float) -> wp.vec3:
    return v - (2.0 / c) * wp.dot(axis, v) * axis


@wp.func
def _transport(r: wp.vec3, t: wp.vec3, t_next: wp.vec3, chord: wp.vec3) -> wp.vec3:
    """The normal r at a point with tangent t carried along ``chord`` to the next point (tangent
    ``t_next``) by two reflections, then made exactly perpendicular to ``t_next``."""
    c1 = wp.dot(chord, chord)
    out = r
    if c1 > 0.0:
        rl = _reflect(r, chord, c1)
        tl = _reflect(t, chord, c1)
        v2 = t_next - tl
        c2 = wp.dot(v2, v2)
        out = rl
        if c2 > 1.0e-20:
            out = _reflect(rl, v2, c2)
    return wp.normalize(out - wp.dot(out, t_next) * t_next)


@wp.func
def _any_normal(t: wp.vec3) -> wp.vec3:
    a = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(t[0]) > 0.6:
        a = wp.vec3(0.0, 1.0, 0.0)
    return wp.normalize(a - wp.dot(a, t) * t)


@wp.kernel
def _frames(X: wp.array(dtype=wp.vec3), T: wp.array(dtype=wp.vec3), starts: wp.array(dtype=wp.int32),
            closed: wp.array(dtype=wp.int32), R: wp.array(dtype=wp.vec3)):
    c = wp.tid()
    a = starts[c]
    b = starts[c + 1]
    if b <= a:
        return
    t0 = T[a]
    r = _any_normal(t0)
    R[a] = r
    total = float(0.0)
    for i in range(a, b - 1):
        v1 = X[i + 1] - X[i]
        r = _transport(r, T[i], T[i + 1], v1)
        R[i + 1] = r
        total += wp.length(v1)
    if closed[c] == 0:
        return
    # one more step, from the last point back to the first: the frame the loop brings back
    v1 = X[a] - X[b - 1]
    r = _transport(r, T[b - 1], t0, v1)
    total += wp.length(v1)
    # the angle from the returned frame to the starting one, about t0, spread along the arc
    r0 = R[a]
    angle = wp.atan2(wp.dot(wp.cross(r, r0), t0), wp.dot(r, r0))
    s = float(0.0)
    for i in range(a + 1, b):
        s += wp.length(X[i] - X[i - 1])
        phi = angle * s / total
        ti = T[i]
        ri = R[i]
        R[i] = (wp.cos(phi) * ri + wp.sin(phi) * wp.cross(ti, ri))


def rotation_minimising_frames(points: np.ndarray, tangents: np.ndarray, starts: np.ndarray,
                               closed: np.ndarray, device: str = "cpu") -> np.ndarray:
    """A unit normal per point, perpendicular to its tangent, turning as little as possible along
    each curve.

    Parameters
    ----------
    points : (p, 3) float
        The curves' points one after another.
    tangents : (p, 3) float
        Unit tangents at the points.
    starts : (n + 1,) int
        First point of each curve; curve k is ``points[starts[k]:starts[k + 1]]``.
    closed : (n,) bool
        Closed curves get a frame without a seam where the loop closes.
    device : str
        warp device.

    Returns
    -------
    (p, 3) float64
        The normals; ``cross(tangent, normal)`` completes each right-handed frame.
    """
    p = len(points)
    if p == 0:
        return np.zeros((0, 3))
    d = device
    X = wp.array(np.asarray(points, dtype=np.float32), dtype=wp.vec3, device=d)
    T = wp.array(np.asarray(tangents, dtype=np.float32), dtype=wp.vec3, device=d)
    S = wp.array(np.asarray(starts, dtype=np.int32), dtype=wp.int32, device=d)
    C = wp.array(np.asarray(closed, dtype=np.int32), dtype=wp.int32, device=d)
    R = wp.zeros(p, dtype=wp.vec3, device=d)
    wp.launch(_frames, dim=len(starts) - 1, inputs=[X, T, S, C, R], device=d)
    return R.numpy().astype(np.float64)
