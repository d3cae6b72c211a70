"""The clearance validation report: report.json (figures) and a self-contained report.html (pictures).

:func:`build_report` gathers what the print stage measured; :func:`report_html`
draws it with matplotlib (Agg, no display needed): the print with every
violation marked, the histogram of gaps (both measures), the stitch mesh's
edge lengths when the run made one, and the seconds per stage. The pictures
are embedded as PNG data, so the page is one file.
"""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

REPORT_FORMAT = "knitfab-print-report"


def json_number(x):
    """A measured value for JSON, which has no infinity: rounded to 5 decimals, or None for a value not
    measured (nothing within reach)."""
    if x is None:
        return None
    x = float(x)
    return round(x, 5) if math.isfinite(x) else None


def build_report(sweep, solids, fused, centre, mesh, profile, *, chord: float, tolerance: float, seconds: dict,
                 fused_groups: list | None = None,
                 stage_seconds: dict | None = None, source: str = "", version: str = "",
                 stitch_edges: dict | None = None, file_sizes: dict | None = None) -> dict:
    """The report.json of a print (docs/formats.md)."""
    n = len(solids)
    fusion_ok = fused is None or fused == n
    all_ok = all(s.ok for s in solids)
    from printprep.solids import self_contact

    failures = []
    leaky = [s.yarn + 1 for s in solids if not (s.watertight and s.components == 1 and s.volume > 0)]
    if leaky:
        failures.append(f"{len(leaky)} yarn solids are not one watertight body (yarns "
                        f"{', '.join(map(str, leaky[:10]))}{' ...' if len(leaky) > 10 else ''})")
    touching = {}
    for s in solids:
        if s.watertight and s.components == 1 and not s.ok:
            touching[s.yarn] = self_contact(sweep, s.yarn)
    if touching:
        k, where = next(iter(touching.items()))
        place = "" if where is None else (f"; yarn {k + 1}'s centreline comes {where[1]:.3g} mm from itself at "
                                          f"({', '.join(f'{x:.4g}' for x in where[0])}) mm")
        failures.append(f"{len(touching)} yarn{'s touch themselves' if len(touching) != 1 else ' touches itself'} (a fold tighter than the yarn, closer along it "
                        f"than the gap check looks: their solids have a handle too many){place}")
    if not fusion_ok:
        groups = "; ".join(" and ".join(str(y + 1) for y in g) for g in (fused_groups or [])[:5])
        failures.append(f"the union of all yarns has {fused} bod{'y' if fused == 1 else 'ies'} instead of {n}: yarns fuse"
                        f"{f' (yarns {groups})' if groups else ''}")
    for check, what in ((centre, "centrelines"), (mesh, "mesh triangles")):
        if check.n_places:
            v = check.violations[0]
            failures.append(f"{check.n_places} place{'s' if check.n_places != 1 else ''} closer than "
                            f"{check.required:.3g} mm on the {what} (the printer's minimum gap "
                            f"{profile.gap:g} mm less the tolerance) "
                            f"(closest {v.gap:.3f} mm, yarns {v.yarns[0] + 1} and {v.yarns[1] + 1}, at "
                            f"({', '.join(f'{x:.4g}' for x in v.position)}) mm)")
    lo = np.min([s.bounds[0] for s in solids], axis=0)
    hi = np.max([s.bounds[1] for s in solids], axis=0)
    bins = np.linspace(0.0, max(2.0 * profile.gap, 1e-3), 41)
    manifold_gap = mesh.extra.get("manifold_min_gap")
    return {
        "format": REPORT_FORMAT, "version": 1, "knitfab": version, "source": source,
        "pass": bool(not failures), "failures": failures,
        "printer": {"name": profile.name, "process": profile.process.value, "description": profile.description,
                    "yarn_diameter_mm": profile.yarn_diameter, "gap_mm": profile.gap,
                    "min_gap_mm": profile.min_gap, "resolution_mm": profile.resolution},
        "required_gap_mm": profile.gap,
        "tolerance_mm": {"centreline": round(tolerance, 5), "mesh": round(tolerance + chord, 5)},
        "measured_min_gap_mm": {"centreline": json_number(centre.min_gap), "mesh": json_number(mesh.min_gap),
                                "manifold_between_yarns": json_number(manifold_gap),
                                "manifold_pairs": mesh.extra.get("manifold_pairs"),
                                "manifold_differs_from_mesh_mm": mesh.extra.get("manifold_differs_mm"),
                                "searched_up_to": {"centreline": centre.search, "mesh": mesh.search}},
        "closest": {"centreline": {"position_mm": centre.where, "yarns": _yarns(centre.yarns)},
                    "mesh": {"position_mm": mesh.where, "yarns": _yarns(mesh.yarns)}},
        "measures_agree_within_mm": chord,
        # overlapping tubes: a negative gap on the centrelines, 0 (triangles that cross) on the mesh
        "measures_differ_mm": (None if not (math.isfinite(centre.min_gap) and math.isfinite(mesh.min_gap))
                               else round(abs(mesh.min_gap - max(centre.min_gap, 0.0)), 5)),
        "specks_dropped": int(sum(s.slivers for s in solids)),
        "sweep": {"sides": sweep.sides, "chord_error_mm": chord, "samples_per_interval_max": sweep.samples,
                  "centreline_samples": int(len(sweep.points)), "pieces": int(sweep.n_pieces),
                  "straight_segments": int(np.sum(sweep.piece_kind == 1))},
        "yarns": n,
        "watertight": all(s.watertight for s in solids),
        "yarns_clean": all_ok,
        "fusion": {"checked": fused is not None, "bodies": fused, "yarns": n, "ok": fusion_ok,
                   "fused_yarns": [[y + 1 for y in g] for g in (fused_groups or [])]},
        "violations": {c.method: {"count": c.n_places, "listed": [v.as_dict() for v in c.violations]}
                       for c in (centre, mesh)},
        "triangles": int(sum(len(s.triangles) for s in solids)),
        "volume_mm3": round(float(sum(s.volume for s in solids)), 3),
        "bounding_box_mm": {"min": lo.round(4).tolist(), "max": hi.round(4).tolist(),
                            "size": (hi - lo).round(4).tolist()},
        "per_yarn": [{"yarn": s.yarn + 1, "closed": s.closed, "triangles": int(len(s.triangles)),
                      "volume_mm3": round(s.volume, 3), "genus": s.genus, "bodies": s.components,
                      "watertight": s.watertight, "ok": s.ok, "specks_dropped": s.slivers,
                      "touches_itself_at_mm": (None if s.yarn not in touching or touching[s.yarn] is None
                                               else [round(x, 4) for x in touching[s.yarn][0]]),
                      "min_gap_mm": {"centreline": json_number(centre.per_yarn[k]), "mesh": json_number(mesh.per_yarn[k])}}
                     for k, s in enumerate(solids)],
        "gap_histogram": {"bin_edges_mm": bins.round(5).tolist(),
                          "centreline_segments": np.histogram(centre.gaps, bins)[0].tolist(),
                          "mesh_triangles": np.histogram(mesh.gaps, bins)[0].tolist()},
        "stitch_edges": stitch_edges,
        "files": file_sizes or {},
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        "stage_seconds": {k: round(v, 3) for k, v in (stage_seconds or {}).items()},
    }


def _yarns(pair):
    return None if pair is None else [int(pair[0]) + 1, int(pair[1]) + 1]


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    _pyplot().close(fig)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def render_print(sweep, violations: list, *, run: int = 4, **kwargs):
    """A picture of the yarns (centrelines drawn at the yarn's width, far ones first, shaded by depth)
    with the violations ringed in red, seen across the model's thinnest extent; ``run`` segments in a
    row are drawn as one stroke. Returns a matplotlib figure."""
    paths, seg_yarn = [], []
    for k in range(sweep.n_yarns):
        a, b = int(sweep.curve_offsets[k]), int(sweep.curve_offsets[k + 1])
        idx = np.r_[np.arange(a, b), a] if sweep.closed[k] else np.arange(a, b)
        starts = np.arange(0, max(len(idx) - 1, 0), run)
        # strokes of run + 1 points; the last of a yarn repeats its end point to the same length
        paths.append(idx[np.minimum(starts[:, None] + np.arange(run + 1), len(idx) - 1)])
        seg_yarn.append(np.full(len(starts), k))
    return render_paths(sweep.points, np.concatenate(paths), np.concatenate(seg_yarn), sweep.diameter, violations,
                        **kwargs)


def render_segments(P: np.ndarray, A: np.ndarray, B: np.ndarray, Y: np.ndarray, width_mm: float, violations: list,
                    **kwargs):
    """:func:`render_paths` of the single segments P[A]-P[B]."""
    return render_paths(P, np.stack([A, B], 1), Y, width_mm, violations, **kwargs)


def render_paths(P: np.ndarray, paths: np.ndarray, Y: np.ndarray, width_mm: float, violations: list,
                 *, size=(8.0, 6.0), elevation: float = 15.0, azimuth: float = 25.0):
    """Polylines P[paths[i]] ((k, L) point indices, of yarn Y[i]) drawn ``width_mm`` wide, far ones
    first, shaded by depth, seen across the points' thinnest extent turned by ``azimuth`` and
    ``elevation`` degrees; violations ringed in red. Returns a matplotlib figure."""
    from matplotlib.collections import LineCollection

    plt = _pyplot()

    order = np.argsort(-np.ptp(P, axis=0))          # widest, then tallest, then thinnest axis of the model
    axes = np.eye(3)[order]
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
    el, az = math.radians(elevation), math.radians(azimuth)
    turn_y = np.array([[math.cos(az), 0, math.sin(az)], [0, 1, 0], [-math.sin(az), 0, math.cos(az)]])
    turn_x = np.array([[1, 0, 0], [0, math.cos(el), -math.sin(el)], [0, math.sin(el), math.cos(el)]])
    right, up, view = (turn_x @ turn_y) @ axes       # view points towards the eye
    centre = 0.5 * (P.min(axis=0) + P.max(axis=0))
    Q = P - centre
    x, y, z = Q @ right, Q @ up, Q @ view
    depth = z[paths].mean(axis=1)
    order = np.argsort(depth)
    fig, ax = plt.subplots(figsize=size)
    ax.set_aspect("equal")
    ax.axis("off")
    span = max(np.ptp(x), np.ptp(y), 1e-9)
    ax.set_xlim(x.min() - 0.05 * span, x.max() + 0.05 * span)
    ax.set_ylim(y.min() - 0.05 * span, y.max() + 0.05 * span)
    fig.tight_layout()
    # the width in points: data units to inches on the axes, 72 points per inch
    bbox = ax.get_window_extent().transformed(fig.dpi_scale_trans.inverted())
    per_mm = min(bbox.width / (1.1 * np.ptp(x) + 1e-9), bbox.height / (1.1 * np.ptp(y) + 1e-9)) * 72.0
    width = max(0.3, width_mm * per_mm)
    palette = plt.get_cmap("tab20")(np.arange(20) % 20)[:, :3]
    shade = 0.45 + 0.55 * (depth - depth.min()) / max(np.ptp(depth), 1e-9)
    colours = np.clip(palette[Y % 20] * shade[:, None], 0.0, 1.0)   # (rounding may pass 1)
    lines = np.stack([x[paths[order]], y[paths[order]]], -1)
    ax.add_collection(LineCollection(lines, colors=colours[order], linewidths=width, capstyle="round",
                                     joinstyle="round"))
    if violations:
        V = np.array([v.position for v in violations]) - centre
        ax.scatter(V @ right, V @ up, s=220, facecolors="none", edgecolors="red", linewidths=2.0, zorder=3)
    return fig


def _histogram_figure(report: dict):
    plt = _pyplot()
    h = report["gap_histogram"]
    edges = np.array(h["bin_edges_mm"])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    centres = 0.5 * (edges[1:] + edges[:-1])
    w = np.diff(edges)
    ax.bar(centres - w / 4, h["centreline_segments"], width=w / 2, label="centreline (per segment)")
    ax.bar(centres + w / 4, h["mesh_triangles"], width=w / 2, label="mesh (per triangle)")
    ax.axvline(report["required_gap_mm"], color="red", linestyle="--", label="required gap")
    ax.set_xlabel("gap to the nearest other yarn part (mm)")
    ax.set_ylabel("count")
    if max(h["centreline_segments"] + h["mesh_triangles"], default=0) > 0:
        ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _edges_figure(stitch_edges: dict):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.0))
    for key, label in (("before", "stitch mesh as built"), ("after", "after mesh-based relaxation")):
        part = stitch_edges.get(key)
        if not part or "histogram" not in part:
            continue
        edges = np.array(part["histogram"]["bin_edges_over_mean"]) * part["mean"]
        ax.stairs(part["histogram"]["counts"], edges, label=f"{label} (CV {part['cv']:.3f})")
    ax.set_xlabel("stitch edge length (mm)")
    ax.set_ylabel("edges")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _seconds_figure(report: dict):
    plt = _pyplot()
    items = [(k, v) for k, v in report["stage_seconds"].items() if k not in ("total", "print")]
    items += [(f"print: {k}", v) for k, v in report["seconds"].items()]
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(items) + 1.0))
    ax.barh([k for k, _ in items][::-1], [v for _, v in items][::-1], color="#4c72b0")
    ax.set_xlabel("seconds")
    fig.tight_layout()
    return fig


def _page(report: dict, rows: list, pictures: list) -> str:
    """One self-contained HTML page: verdict, failures, the figures ``rows``, violations, ``pictures``."""
    e = html.escape
    verdict = "PASS" if report["pass"] else "FAIL"
    colour = "#1a7f37" if report["pass"] else "#cf222e"
    table = "".join(f"<tr><th>{e(k)}</th><td>{e(str(v))}</td></tr>" for k, v in rows)
    vrows = []
    for method, part in report["violations"].items():
        for v in part["listed"][:50]:
            vrows.append(f"<tr><td>{e(method)}</td><td>{v['yarns'][0]} / {v['yarns'][1]}</td>"
                         f"<td>{v['gap_mm']:.3f}</td><td>{', '.join(f'{x:.2f}' for x in v['position_mm'])}</td></tr>")
    violations = ("<p>None: every gap holds the required gap.</p>" if not vrows else
                  "<table><tr><th>measure</th><th>yarns</th><th>gap (mm)</th><th>position (mm)</th></tr>"
                  + "".join(vrows) + "</table>")
    failures = "".join(f"<li>{e(f)}</li>" for f in report["failures"])
    figs = "".join(f"<h2>{e(t)}</h2><p>{e(c)}</p><img alt='{e(t)}' src='data:image/png;base64,{d}'>"
                   for t, c, d in pictures)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>knitfab clearance report</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}}
table{{border-collapse:collapse}}th,td{{text-align:left;padding:.2em .8em;border-bottom:1px solid #ddd}}
img{{max-width:100%}}.verdict{{color:{colour};font-size:1.6em;font-weight:bold}}</style></head><body>
<h1>Clearance validation</h1>
<p class="verdict">{verdict}</p><ul>{failures}</ul>
<p>{e(report['source'])}, knitfab {e(report['knitfab'])}</p>
<table>{table}</table>
<h2>Violations</h2>{violations}
{figs}
</body></html>
"""


def _mm(x) -> str:
    return "not within reach" if x is None else f"{x:.3f} mm"


def report_html(report: dict, sweep, solids, centre, mesh) -> str:
    """report.html: the figures of ``report`` and its pictures, in one self-contained page."""
    listed = centre.violations or mesh.violations
    pictures = [("The print", "violations ringed in red" if listed else "no violations",
                 _png(render_print(sweep, listed))),
                ("Gaps", "nearest other yarn part of every centreline segment and mesh triangle, up to the "
                         "measured range", _png(_histogram_figure(report)))]
    if report.get("stitch_edges"):
        pictures.append(("Stitch edge lengths", "", _png(_edges_figure(report["stitch_edges"]))))
    pictures.append(("Seconds per stage", "", _png(_seconds_figure(report))))
    p = report["printer"]
    m = report["measured_min_gap_mm"]
    rows = [("Printer", f"{p['name']}: {p['description']}"),
            ("Yarn diameter", f"{p['yarn_diameter_mm']:g} mm"),
            ("Required gap", f"{report['required_gap_mm']:g} mm (tolerance "
                             f"{report['tolerance_mm']['centreline']:.3g} mm on the centrelines, "
                             f"{report['tolerance_mm']['mesh']:.3g} mm on the mesh)"),
            ("Smallest gap, centrelines", _mm(m["centreline"])),
            ("Smallest gap, mesh triangles", _mm(m["mesh"])),
            ("Smallest gap between yarns, manifold3d", _mm(m["manifold_between_yarns"])),
            ("Yarns", f"{report['yarns']} ({'all' if report['watertight'] else 'NOT all'} watertight, "
                      f"{'none' if report['yarns_clean'] else 'some'} touching itself)"),
            ("Fusion check", "not run" if not report["fusion"]["checked"] else
             f"union of all yarns: {report['fusion']['bodies']} bodies for {report['yarns']} yarns"),
            ("Triangles", f"{report['triangles']:,}"),
            ("Volume", f"{report['volume_mm3']:,.1f} mm³"),
            ("Bounding box", " x ".join(f"{v:.1f}" for v in report["bounding_box_mm"]["size"]) + " mm"),
            ("Cross-section", f"{report['sweep']['sides']} sides, chord error {report['sweep']['chord_error_mm']:g} mm")]
    return _page(report, rows, pictures)


def solid_report_html(report: dict, meshes: list, violations: list) -> str:
    """report.html of a finished solid (``knitfab check print.3mf``): its figures and a picture of its
    triangles' edges, each yarn its own colour, with the violations ringed."""
    from printprep.solids import combine_meshes

    P, F, Y = combine_meshes((V, T) for _, V, T in meshes)
    keep = np.arange(0, len(F), max(1, len(F) // 400_000))      # enough edges to cover the surface
    fig = render_segments(P, F[keep, 0], F[keep, 1], Y[keep], 0.25 * report["printer"]["yarn_diameter_mm"],
                          violations)
    m = report["measured_min_gap_mm"]
    p = report["printer"]
    rows = [("Printer", f"{p['name']}: {p['description']}"),
            ("Required gap", f"{report['required_gap_mm']:g} mm (tolerance {report['tolerance_mm']['mesh']:.3g} mm)"),
            ("Smallest gap between yarns, mesh triangles", _mm(m["mesh"])),
            ("Smallest gap between yarns, manifold3d", _mm(m["manifold_between_yarns"])),
            ("Within one yarn", m["within_one_yarn"]),
            ("Yarns", f"{report['yarns']} ({'all' if report['watertight'] else 'NOT all'} watertight)"),
            ("Fusion check", "not run" if not report["fusion"]["checked"] else
             f"union of all yarns: {report['fusion']['bodies']} bodies for {report['yarns']} yarns"),
            ("Triangles", f"{report['triangles']:,}"),
            ("Volume", f"{report['volume_mm3']:,.1f} mm³"),
            ("Bounding box", " x ".join(f"{v:.1f}" for v in report["bounding_box_mm"]["size"]) + " mm")]
    return _page(report, rows, [("The solid", "violations ringed in red" if violations else "no violations",
                                 _png(fig))])
