"""The glove workflow on the hands of ../shared/models, with a picture of each (matplotlib, headless).

Usage::

    python examples/glove.py [--models DIR] [--out DIR] [--printer sls-pa12]

For each hand (``hand_smpl_closed.obj``, closed, and ``hand_smpl_lowres.obj``, open at the wrist):
``knitfab glove HAND -o OUT/NAME --scale-to 190 --printer sls-pa12 --yarn-diameter 1 --gap 0.5`` (the
models are in no unit: 190 mm is a hand's length; the thinnest yarn of the SLS profile, since the
profile's default stitch of 8.4 mm is too coarse for these fingers and the command says so), then
``OUT/NAME.png``: the hand in grey, the glove's yarns in colour, the cut in red (from above, from the
side, and a close-up of the fingers).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HANDS = ("hand_smpl_closed.obj", "hand_smpl_lowres.obj")
OPTIONS = ["--scale-to", "190", "--yarn-diameter", "1", "--gap", "0.5"]


def picture(hand_path: Path, out: Path, png: Path) -> None:
    import trimesh

    from knitfab.yarn import read_bcc
    from knitfab.yarn.curves import catmull_rom

    info = json.loads((out / "run.json").read_text())
    glove = info["glove"]
    scale = 190.0 / float(np.max(trimesh.load(hand_path, process=False).extents))
    hand = trimesh.load(hand_path, process=False)
    hand.apply_scale(scale)
    curves, closed, _ = read_bcc((out / "yarn.bcc").read_bytes())
    fig = plt.figure(figsize=(15, 6))
    pts = hand.sample(4000, seed=0)
    for k, (elev, azim, zoom) in enumerate(((90, -90, 1.0), (20, -70, 1.0), (90, -90, 0.45))):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.computed_zorder = False   # the yarn over the hand, in the order drawn
        ax.scatter(*pts.T, s=0.2, c="0.75", alpha=0.5, depthshade=False)
        colours = plt.cm.tab20(np.linspace(0, 1, 20))
        for i, (c, cl) in enumerate(zip(curves, closed)):
            p = catmull_rom(np.asarray(c), bool(cl), samples=2)
            ax.plot(*p.T, lw=0.4 if zoom == 1 else 0.8, color=colours[i % 20])
        o, n = np.asarray(glove["cut"]["origin"]), np.asarray(glove["cut"]["normal"])
        u = np.cross(n, [0, 0, 1.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        t = np.linspace(0, 2 * np.pi, 60)
        ring = o + 35 * (np.outer(np.cos(t), u) + np.outer(np.sin(t), v))
        ax.plot(*ring.T, color="red", lw=1.0)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c, r = 0.5 * (lo + hi), 0.5 * zoom * np.max(hi - lo)
        if zoom < 1:   # a close-up of the fingers' end
            c = c + 0.3 * (hi - lo) * n
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
    fit = glove.get("fit", {})
    fig.suptitle(f"{hand_path.name}: {info['counts']['stitchmesh']['faces']} stitches, "
                 f"{info['counts']['yarn']['curves']} yarns; clearance to the hand min "
                 f"{fit.get('clearance_min_mm', float('nan')):.1f} mm, median "
                 f"{fit.get('clearance_median_mm', float('nan')):.1f} mm", fontsize=10)
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=REPO.parent / "shared" / "models")
    parser.add_argument("--out", type=Path, default=Path("gloves"))
    parser.add_argument("--printer", default="sls-pa12")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in HANDS:
        out = args.out / Path(name).stem
        cmd = [sys.executable, "-m", "pipeline.cli", "glove", str(args.models / name), "-o", str(out),
               "--printer", args.printer, *OPTIONS]
        print(" ".join(cmd[2:]), flush=True)
        code = subprocess.call(cmd)
        if not (out / "yarn.bcc").exists():
            print(f"{name}: no yarns (exit code {code})")
            continue
        png = args.out / f"{Path(name).stem}.png"
        picture(args.models / name, out, png)
        print(f"wrote {png} (exit code {code})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
