"""2-RoSy orientation field (a line field) smoothed on the hierarchy.

A line direction at a point is stored as the complex number ``u = exp(2i theta)``
where ``theta`` is its angle in the point's tangent basis: the sign ambiguity
of a line vanishes under the doubling, so neighbouring lines are compared by a
complex multiplication with the connection between their tangent planes.
Smoothing is then a normalised sparse matrix-vector product per sweep, run
coarse to fine (prolongation) and finally restricted back up so every level
holds the smoothed field (Instant Meshes, Section 3; 2-RoSy as in Stitch
Meshing, Section 4).
"""

from __future__ import annotations

import numpy as np

from knitfab.geometry import normalize, rotate_between, rowdot, tangent_frames
from knitfab.remesh.hierarchy import Level

SYMMETRY = 2  # 2-RoSy: a line field


def _angle_in_frame(vec, t1, t2):
    return np.arctan2(rowdot(vec, t2), rowdot(vec, t1))


def _transport(vec, n_from, n_to, extrinsic: bool):
    """Carry tangent vectors from one tangent plane to another."""
    if extrinsic:
        return vec - n_to * rowdot(n_to, vec)[:, None]
    return rotate_between(vec, n_from, n_to)


def _connection(frames_src, normals_src, frames_dst, normals_dst, src, dst, extrinsic):
    """exp(i N phi): rotation taking a line in ``src``'s basis into ``dst``'s basis."""
    t1s, _ = frames_src
    t1d, t2d = frames_dst
    moved = _transport(t1s[src], normals_src[src], normals_dst[dst], extrinsic)
    phi = _angle_in_frame(moved, t1d[dst], t2d[dst])
    return np.exp(1j * SYMMETRY * phi)


def smooth_orientation(levels: list[Level], *, iterations: int, extrinsic: bool,
                       align_boundaries: bool, rng: np.random.Generator,
                       finest_iterations: int | None = None) -> list[np.ndarray]:
    """Smooth a line field over every level of ``levels``.

    Parameters
    ----------
    levels : list of Level
        Finest first.
    iterations : int
        Sweeps per level.
    finest_iterations : int, optional
        Sweeps on the finest level (default ``iterations``): the coarse levels
        have already settled the field, so a few sweeps there suffice.
    extrinsic : bool
        Compare lines by projection instead of parallel transport.
    align_boundaries : bool
        Hold the field along open boundaries.
    rng : numpy.random.Generator
        Seeds the coarsest level.

    Returns
    -------
    list of (n, 3) float64
        Per level, one unit tangent vector of each point's line.
    """
    if finest_iterations is None:
        finest_iterations = iterations
    frames = [tangent_frames(lv.normals) for lv in levels]
    ops = []
    constraints = []
    for lv, fr in zip(levels, frames):
        # the reverse half of the edges carries the inverse rotation
        half = len(lv.edge_i) // 2
        rot = _connection(fr, lv.normals, fr, lv.normals, lv.edge_j[:half], lv.edge_i[:half], extrinsic)
        coeff = lv.edge_w * np.r_[rot, np.conj(rot)]
        ops.append(_Transport(lv.edge_i, lv.edge_j, coeff, lv.n))
        if align_boundaries:
            mask = lv.boundary_mask
            theta = _angle_in_frame(lv.boundary_dir[mask], fr[0][mask], fr[1][mask])
            constraints.append((mask, np.exp(1j * SYMMETRY * theta)))
        else:
            constraints.append(None)

    coarsest = len(levels) - 1
    u = np.exp(1j * rng.uniform(0.0, 2.0 * np.pi, levels[coarsest].n))
    fields = [None] * len(levels)
    for li in range(coarsest, -1, -1):
        if li < coarsest:
            child, parent = levels[li], levels[li + 1]
            idx = np.arange(child.n)
            rot = _connection(frames[li + 1], parent.normals, frames[li], child.normals,
                              child.parent, idx, extrinsic)
            u = fields[li + 1][child.parent] * rot
        u = _smooth_level(ops[li], u, constraints[li], iterations if li else finest_iterations)
        fields[li] = u
    # restrict the finest solution back up, so that coarse levels agree with it
    for li in range(1, len(levels)):
        child, parent = levels[li - 1], levels[li]
        rot = _connection(frames[li - 1], child.normals, frames[li], parent.normals,
                          np.arange(child.n), child.parent, extrinsic)
        acc = np.bincount(child.parent, weights=(fields[li - 1] * rot * child.areas).real, minlength=parent.n) \
            + 1j * np.bincount(child.parent, weights=(fields[li - 1] * rot * child.areas).imag, minlength=parent.n)
        fields[li] = _unit(acc, fields[li])
        if constraints[li] is not None:
            mask, target = constraints[li]
            fields[li][mask] = target
    out = []
    for u, (t1, t2) in zip(fields, frames):
        theta = np.angle(u) / SYMMETRY
        out.append(normalize(np.cos(theta)[:, None] * t1 + np.sin(theta)[:, None] * t2))
    return out


def _unit(z: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    mag = np.abs(z)
    return np.where(mag > 1e-12, z / np.maximum(mag, 1e-300), fallback)


class _Transport:
    """The sparse operator u -> sum_j w_ij r_ij u_j, applied with bincount."""

    def __init__(self, i, j, coeff, n):
        self.i, self.j, self.coeff, self.n = i, j, coeff, n
        self.weight_sum = np.bincount(i, weights=np.abs(coeff), minlength=n)

    def __matmul__(self, u):
        z = self.coeff * u[self.j]
        return np.bincount(self.i, weights=z.real, minlength=self.n) \
            + 1j * np.bincount(self.i, weights=z.imag, minlength=self.n)


def _smooth_level(op, u, constraint, iterations):
    if constraint is not None:
        mask, target = constraint
        u = u.copy()
        u[mask] = target
    # the point's own value keeps the sweep from oscillating between two states
    self_weight = 0.5 * op.weight_sum
    for _ in range(iterations):
        u = _unit(op @ u + self_weight * u, u)
        if constraint is not None:
            u[mask] = target
    return u
