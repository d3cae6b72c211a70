"""Fixed-width tables for the benchmarks' console output."""

from __future__ import annotations

import json
import time
from pathlib import Path


def cell(row: dict, key: str, fmt: str) -> str:
    """One value: ``-`` when missing, yes/NO for booleans (``fmt == "b"``), else ``format(value, fmt)``."""
    value = row.get(key)
    if value is None:
        return "-"
    if fmt == "b":
        return "yes" if value else "NO"
    return format(value, fmt)


def format_table(rows: list[dict], columns: list[tuple], error_prefix=lambda row: f"{row['model']:<20}") -> str:
    """A header and one line per row; ``columns`` holds (header, width, key, format); a row with an
    ``error`` prints it instead of its values."""
    lines = [" ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w, _, _) in enumerate(columns))]
    for row in rows:
        if "error" in row:
            lines.append(f"{error_prefix(row)} error: {row['error']}")
            continue
        lines.append(" ".join(cell(row, k, f).rjust(w) if i else cell(row, k, f).ljust(w)
                              for i, (_, w, k, f) in enumerate(columns)))
    return "\n".join(lines)


def save_results(kind: str, rows: list[dict], summary: dict, path: Path | None = None) -> Path:
    """Write ``{"rows", "summary"}`` to benchmarks/results/<kind>-<date>-<time>.json, or over ``path``
    (a benchmark that saves as it goes); print the path the first time and return it."""
    if path is None:
        results = Path(__file__).resolve().parent / "results"
        results.mkdir(parents=True, exist_ok=True)
        path = results / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}.json"
        print(f"wrote {path}")
    path.write_text(json.dumps({"rows": rows, "summary": summary}, indent=1, default=float))
    return path



def split_passthrough(argv: list[str], default: list[str]) -> tuple[list[str], list[str]]:
    """The benchmark's own arguments, and the knit options after ``--`` (``default`` without one)."""
    if "--" not in argv:
        return argv, list(default)
    cut = argv.index("--")
    return argv[:cut], argv[cut + 1:]


def select_models(folder: Path, only: str | None, skip=()) -> list[Path]:
    """The mesh files of ``folder`` by name, those of ``only`` (comma-separated stems) if given, less ``skip``."""
    from pipeline.batch import MESH_SUFFIXES

    wanted = None if only is None else set(only.split(","))
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.stem not in skip
                  and (wanted is None or p.stem in wanted))
