"""Render the yarn curves of a knitfab run to a PNG (matplotlib, headless).

Usage::

    python examples/render_yarn.py OUT_DIR/yarn_initial.bcc picture.png [--elev 15 --azim -70]

Each yarn gets its own colour; the curves are drawn as the uniform
Catmull-Rom curves of the BCC file, sorted back to front.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from knitfab.yarn import read_bcc  # noqa: E402
from knitfab.yarn.curves import catmull_rom  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bcc", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--elev", type=float, default=12.0)
    parser.add_argument("--azim", type=float, default=-75.0)
    parser.add_argument("--size", type=float, default=9.0, help="figure size in inches")
    parser.add_argument("--near", metavar="X,Y,Z,R", help="only the yarn within R mm of the point (a close-up)")
    args = parser.parse_args(argv)
    curves, closed, _ = read_bcc(args.bcc.read_bytes(), source=str(args.bcc))
    fig = plt.figure(figsize=(args.size, args.size))
    ax = fig.add_subplot(projection="3d")
    colours = plt.cm.tab20(np.linspace(0, 1, 20))
    segments, colour = [], []
    for i, (c, cl) in enumerate(zip(curves, closed)):
        p = catmull_rom(c, bool(cl), samples=2)
        if cl:
            p = np.concatenate([p, p[:1]])
        segments.append(np.stack([p[:-1], p[1:]], axis=1))
        colour.append(np.repeat(colours[i % 20][None], len(p) - 1, axis=0))
    seg = np.concatenate(segments)
    colour = np.concatenate(colour)
    width = 0.35
    if args.near:
        x, y, z, r = (float(v) for v in args.near.split(","))
        keep = np.linalg.norm(seg.mean(axis=1) - [x, y, z], axis=1) < r
        seg, colour, width = seg[keep], colour[keep], 1.6
    ax.add_collection(Line3DCollection(seg, colors=colour, linewidths=width))
    pts = seg.reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=args.elev, azim=args.azim, vertical_axis="y")
    ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"wrote {args.png}: {len(curves)} yarns, {sum(len(c) for c in curves)} control points")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
