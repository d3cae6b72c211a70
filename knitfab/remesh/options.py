"""Options and result of the remesh stage."""

from __future__ import annotations

from dataclasses import dataclass, field

from knitfab.mesh import PolyMesh


@dataclass(frozen=True)
class RemeshOptions:
    """Options of :func:`knitfab.remesh.remesh`.

    Attributes
    ----------
    target_edge : float
        Edge length of the output mesh in mm (twice the stitch size: every
        remesh face becomes 2 x 2 stitches). Required.
    extrinsic : bool
        Smooth the orientation field extrinsically (compare directions in 3D)
        instead of intrinsically (parallel transport between tangent planes).
    align_boundaries : bool
        Make the orientation field follow open boundaries, so that cuffs and
        rims become course rows, and keep boundary lattice points on the boundary.
    orientation_iterations : int
        Smoothing sweeps of the orientation field per hierarchy level.
    position_iterations : int
        Smoothing sweeps of the position field per hierarchy level.
    smoothing_iterations : int
        Sweeps of tangential spring relaxation (rest length: the target edge)
        of the extracted vertices, kept on the surface.
    """

    target_edge: float = 0.0
    extrinsic: bool = False
    align_boundaries: bool = True
    orientation_iterations: int = 12
    position_iterations: int = 12
    smoothing_iterations: int = 6


@dataclass(frozen=True, eq=False)
class RemeshResult:
    """Output of :func:`knitfab.remesh.remesh`.

    Attributes
    ----------
    mesh : PolyMesh
        Triangles and quads only, consistently oriented, vertices on the input surface.
    stats : dict
        Counts and timings of the sub-steps (JSON-serialisable).
    """

    mesh: PolyMesh
    stats: dict = field(default_factory=dict)
