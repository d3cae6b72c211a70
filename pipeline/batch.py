"""``knitfab batch``: knit many models, one output folder each, resumable, with a summary table.

Each model runs ``knitfab knit`` in a process of its own (a crash, a memory
kill or a hang in one model cannot take the others down) under a wall-clock
limit, into a scratch folder; the client moves the finished files into
``OUTDIR/<model>/`` in one rename, so a model's folder is always a complete
run or absent. The processes run on a local pool (``jobs`` at a time) or on
the workers of a Dask distributed cluster (``scheduler``). Next to each
model's files, ``batch.json`` records what ran and how it ended, and
``knitfab.log`` holds what the run printed; ``summary.csv`` and
``summary.html`` in OUTDIR hold one row per model.

A model whose folder holds a ``batch.json`` for the same input file
(by its SHA-256) and the same options, and whose ``run.json`` is complete,
is not run again; one that failed is run again only with ``retry_failed``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import hashlib
import html
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path

from knitfab.errors import InvalidInputError
from pipeline.artifacts import atomic_write, current_umask, format_json
from pipeline.config import DEFAULT_TIMEOUT
from pipeline.runner import RUN_FILE
from pipeline.stages import STAGE_NAMES

#: the mesh files a folder contributes to a batch
MESH_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb")
BATCH_FILE = "batch.json"
LOG_FILE = "knitfab.log"
SUMMARY_CSV = "summary.csv"
SUMMARY_HTML = "summary.html"


class Status(Enum):
    """How one model's run ended."""

    OK = "ok"
    CHECK_FAILED = "check failed"   # it ran, and the result fails its clearance check (exit 3)
    ERROR = "error"                 # knitfab stopped with its one-line error (exit 1)
    CRASHED = "crashed"             # killed by a signal, an unexpected exit code or a lost worker
    TIMED_OUT = "timed out"         # over the wall-clock limit


@dataclass(frozen=True)
class ModelTask:
    """One model of a batch, as sent to a worker.

    Attributes
    ----------
    name : str
        The model's output folder name.
    input_path : str
        The input file, as the client sees it.
    arguments : tuple of str
        The ``knitfab knit`` options (without the input and ``-o``).
    timeout : float
        Wall-clock limit, seconds.
    input_bytes : bytes or None
        The input's contents, for workers that do not share the client's files
        (used only when ``input_path`` is not a file on the worker).
    output_folder : str or None
        Where the client puts the model's files: named in place of the
        worker's scratch folder in what the run printed.
    processes : int or None
        The most processes the model's run may use (``KNITFAB_PROCESSES``):
        1 where several models run at once, so a run does not take a second
        CPU another model is using; None leaves it to the run.
    option_files : tuple of (str, bytes)
        The files the ``arguments`` name (:data:`FILE_OPTIONS`: ``--obstacle``),
        path as the client sees it and contents, for workers that do not share
        the client's files (used only where the path is not a file there).
    """

    name: str
    input_path: str
    arguments: tuple[str, ...]
    timeout: float = DEFAULT_TIMEOUT
    input_bytes: bytes | None = None
    output_folder: str | None = None
    processes: int | None = None
    option_files: tuple[tuple[str, bytes], ...] = ()


#: the ``knitfab knit`` options whose value is a file the run reads (sent to workers with the input)
FILE_OPTIONS = ("--obstacle",)


def _named_files(arguments) -> list[str]:
    """The paths :data:`FILE_OPTIONS` name in ``arguments``."""
    return [arguments[i + 1] for i, a in enumerate(arguments[:-1]) if a in FILE_OPTIONS]


def _local_arguments(arguments, option_files, scratch: Path) -> tuple[list[str], dict[str, str]]:
    """``arguments`` with each file of ``option_files`` that is not a file here written under ``scratch``
    (keeping its name) and named there instead; and {path written: the client's path}."""
    sent = dict(option_files)
    out = list(arguments)
    written = {}
    for i, a in enumerate(out[:-1]):
        if a in FILE_OPTIONS and not Path(out[i + 1]).is_file() and sent.get(out[i + 1]) is not None:
            used = scratch / "files" / str(i) / Path(out[i + 1]).name
            used.parent.mkdir(parents=True)
            used.write_bytes(sent[out[i + 1]])
            written[str(used)] = out[i + 1]
            out[i + 1] = str(used)
    return out, written


@dataclass(frozen=True)
class ModelResult:
    """What a worker sends back: the files of the run and how it ended.

    Attributes
    ----------
    name : str
    status : Status
    exit_code : int or None
        The process's exit code (negative: killed by that signal; None: it
        never ran or was stopped at the time limit).
    error : str
        The one-line reason when the status is not OK ('' otherwise).
    seconds : float
        Wall-clock seconds of the run.
    files : dict of str to bytes
        The output files of a finished run (none for a crash or a time-out).
    log : str
        What the run printed (stdout, then stderr).
    worker : str
        The host that ran it.
    """

    name: str
    status: Status
    exit_code: int | None
    error: str
    seconds: float
    files: dict
    log: str
    worker: str


@dataclass(frozen=True)
class BatchRow:
    """One row of the summary: a model, how it ended, and its figures from run.json."""

    name: str
    input: str
    status: Status
    error: str
    resumed: bool
    figures: dict


@dataclass(frozen=True)
class BatchSummary:
    """A finished batch: its rows (in input order) and the summary files."""

    output_dir: Path
    rows: tuple[BatchRow, ...]
    outputs: tuple[Path, ...]

    def count(self, status: Status) -> int:
        return sum(row.status is status for row in self.rows)


def collect_inputs(sources) -> list[Path]:
    """The model files of a batch, in order, without repeats.

    Parameters
    ----------
    sources : iterable of str or Path
        Each a folder (its mesh files, by name, not recursing), a mesh file, or
        a list file: one path per line, relative to the list's folder; blank
        lines and lines starting with ``#`` are skipped.

    Returns
    -------
    list of Path

    Raises
    ------
    InvalidInputError
        A source that does not exist, a folder without mesh files, or nothing
        to run at all. (A missing file named in a list is not an error here:
        its run fails with knitfab's own message and the batch goes on.)
    """
    found: list[Path] = []
    for source in map(Path, sources):
        if source.is_dir():
            meshes = sorted(p for p in source.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
            if not meshes:
                raise InvalidInputError(f"{source}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
            found.extend(meshes)
        elif source.is_file() and source.suffix.lower() in MESH_SUFFIXES:
            found.append(source)
        elif source.is_file():
            try:
                text = source.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as exc:
                raise InvalidInputError(f"{source}: not a mesh file, and not readable as a list of model files "
                                        f"({exc})") from None
            for line in text.splitlines():
                line = line.strip()
                if line and not line.startswith("#"):
                    path = Path(line).expanduser()
                    found.append(path if path.is_absolute() else source.parent / path)
        else:
            raise InvalidInputError(f"{source}: no such file or folder")
    unique = list(dict.fromkeys(p.absolute() for p in found))
    if not unique:
        raise InvalidInputError(f"{', '.join(map(str, sources))}: no models to knit")
    return unique


def folder_names(paths: list[Path]) -> list[str]:
    """One output folder name per input: the file's stem, made unique with its suffix, then a number."""
    names = [p.stem for p in paths]
    counts = {n: names.count(n) for n in names}
    names = [f"{n}-{p.suffix.lstrip('.').lower()}" if counts[n] > 1 else n for n, p in zip(names, paths)]
    seen: dict[str, int] = {}
    unique = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        unique.append(name if seen[name] == 1 else f"{name}-{seen[name]}")
    return unique


def run_model(task: ModelTask) -> ModelResult:
    """Run ``knitfab knit`` on one model in a process of its own; the worker's side of a batch.

    The run writes into a scratch folder; its files come back in the result.
    When the input is not a file here (a worker that does not share the
    client's files), the contents sent along are knitted under the same file
    name, and the scratch path is replaced by the client's in what comes back.
    """
    started = time.perf_counter()
    worker = socket.gethostname()
    with contextlib.suppress(ImportError, ValueError):  # on a Dask worker: name it by its address too
        from distributed import get_worker
        worker = f"{worker} {get_worker().address}"
    with tempfile.TemporaryDirectory(prefix="knitfab-batch-") as scratch:
        input_path = Path(task.input_path)
        used = input_path
        if not input_path.is_file() and task.input_bytes is not None:
            used = Path(scratch) / "input" / input_path.name
            used.parent.mkdir()
            used.write_bytes(task.input_bytes)
        out = Path(scratch) / "out"
        arguments, sent = _local_arguments(task.arguments, task.option_files, Path(scratch))
        command = [sys.executable, "-m", "pipeline.cli", "knit", str(used), "-o", str(out), "--debug", *arguments]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        if task.processes is not None:
            env["KNITFAB_PROCESSES"] = str(task.processes)

        def unmask(text: str) -> str:
            """What the run printed, naming the client's input and output folder rather than the scratch."""
            text = _unmask(text, used, input_path)
            for local, theirs in sent.items():
                text = text.replace(local, theirs)
            return text if task.output_folder is None else text.replace(str(out), task.output_folder)

        try:
            done = subprocess.run(command, capture_output=True, text=True, errors="replace",
                                  timeout=task.timeout, env=env, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            log = _text(exc.stdout) + _text(exc.stderr)
            return ModelResult(task.name, Status.TIMED_OUT, None,
                               f"{input_path}: stopped after {task.timeout:g} s, the batch's --timeout",
                               time.perf_counter() - started, {}, unmask(log), worker)

        log = unmask(done.stdout + done.stderr)
        status, error = _outcome(done.returncode, unmask(done.stderr), input_path)
        files = {}
        if status in (Status.OK, Status.CHECK_FAILED) and out.is_dir():
            for path in sorted(out.iterdir()):
                if path.is_file() and not path.name.startswith("."):
                    data = path.read_bytes()
                    if path.name == RUN_FILE:  # its command and input name the client's paths
                        text = _unmask(data.decode("utf-8"), used, input_path, json_escaped=True)
                        if task.output_folder is not None:
                            text = text.replace(json.dumps(str(out))[1:-1], json.dumps(task.output_folder)[1:-1])
                        for local, theirs in sent.items():
                            text = text.replace(json.dumps(local)[1:-1], json.dumps(theirs)[1:-1])
                        data = text.encode("utf-8")
                    files[path.name] = data
        return ModelResult(task.name, status, done.returncode, error, time.perf_counter() - started, files,
                           log, worker)


def _text(value) -> str:
    if value is None:
        return ""
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else value


def _unmask(text: str, used: Path, original: Path, *, json_escaped: bool = False) -> str:
    """``text`` with the scratch copy's path replaced by the client's."""
    if used == original:
        return text
    pairs = [(str(used.resolve()), str(original)), (str(used), str(original))]
    for old, new in pairs:
        if json_escaped:
            old, new = json.dumps(old)[1:-1], json.dumps(new)[1:-1]
        text = text.replace(old, new)
    return text


def _outcome(code: int, stderr: str, input_path: Path) -> tuple[Status, str]:
    """The status and one-line reason of a finished process."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    said = [line for line in lines if line.startswith("knitfab: ") and not line.startswith("knitfab: warning")]
    if code == 0:
        return Status.OK, ""
    if code == 3:
        return Status.CHECK_FAILED, _strip(said[-1] if said else f"{input_path}: the result fails its check")
    if code == 1 and said:
        return Status.ERROR, _strip(said[-1])
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        memory = " (SIGKILL: often the machine running out of memory)" if -code == signal.SIGKILL else ""
        return Status.CRASHED, f"{input_path}: the run was killed by {name}{memory}; see {LOG_FILE}"
    last = lines[-1] if lines else "no message"
    return Status.CRASHED, f"{input_path}: the run stopped with exit code {code}: {last}"


def _strip(line: str) -> str:
    for prefix in ("knitfab: error: ", "knitfab: "):
        if line.startswith(prefix):
            return line[len(prefix):]
    return line


def file_sha256(path: Path) -> str | None:
    """SHA-256 of a file's bytes (None when it cannot be read)."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def completed_run(folder: Path) -> dict | None:
    """The run.json of a complete run in ``folder`` (status ok, every output it lists present), else None."""
    try:
        info = json.loads((folder / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or info.get("format") != "knitfab-run" or info.get("status") != "ok":
        return None
    outputs = info.get("outputs")
    if not isinstance(outputs, list) or not all(isinstance(n, str) and (folder / n).is_file() for n in outputs):
        return None
    return info


def previous_result(folder: Path, input_sha256: str | None, arguments: list[str]) -> tuple[dict, dict | None] | None:
    """The batch.json and run.json of an earlier run of the same input with the same options in ``folder``.

    None when there is none. A run that ended ok or failed its check counts only when its run.json
    is complete (:func:`completed_run`); the run.json is None for a run that did not finish.
    """
    try:
        record = json.loads((folder / BATCH_FILE).read_text(encoding="utf-8"))
        status = Status(record["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if input_sha256 is None or record.get("input_sha256") != input_sha256 or record.get("arguments") != arguments:
        return None
    info = completed_run(folder)
    if status in (Status.OK, Status.CHECK_FAILED) and info is None:
        return None
    return record, info


def commit(result: ModelResult, output_dir: Path, record: dict) -> Path:
    """Move a result into ``output_dir/<name>`` in one rename (the old folder goes only after)."""
    final = output_dir / result.name
    staging = Path(tempfile.mkdtemp(prefix=f".{result.name}.", suffix=".partial", dir=output_dir))
    try:
        for name, data in result.files.items():
            (staging / name).write_bytes(data)
        (staging / LOG_FILE).write_text(result.log, encoding="utf-8")
        (staging / BATCH_FILE).write_text(format_json(record), encoding="utf-8")
        os.chmod(staging, 0o777 & ~current_umask())
        old = None
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{result.name}.", suffix=".old", dir=output_dir))
            os.replace(final, old / result.name)
        os.replace(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return final


def figures(info: dict | None, record: dict) -> dict:
    """A model's summary figures from its run.json (None where a stage did not run) and batch.json."""
    counts = (info or {}).get("counts", {})
    seconds = (info or {}).get("seconds", {})
    stitchmesh, yarn, printed = counts.get("stitchmesh", {}), counts.get("yarn", {}), counts.get("print", {})
    row = {
        "stitches": stitchmesh.get("faces"),
        "yarns": printed.get("yarns", yarn.get("curves", stitchmesh.get("yarns"))),
        "min_gap_mm": printed.get("min_gap_centreline_mm"),
        "min_gap_mesh_mm": printed.get("min_gap_mesh_mm"),
        "required_gap_mm": printed.get("required_gap_mm"),
        "print_pass": printed.get("pass"),
        # the seed of the files kept: a run without --seed tries others when its check fails
        "seed": (info or {}).get("parameters", {}).get("seed"),
    }
    for stage in ("load", *STAGE_NAMES):
        row[f"seconds_{stage}"] = seconds.get(stage)
    row["seconds_total"] = record.get("seconds")
    return row


SUMMARY_COLUMNS = ("model", "status", "error", "stitches", "yarns", "min_gap_mm", "min_gap_mesh_mm", "required_gap_mm",
                   "print_pass", "seed",
                   *(f"seconds_{s}" for s in ("load", *STAGE_NAMES)), "seconds_total", "resumed", "input")


def _cells(row: BatchRow) -> dict:
    cells = {"model": row.name, "status": row.status.value, "error": row.error, "resumed": row.resumed,
             "input": row.input, **row.figures}
    for key, value in cells.items():
        if isinstance(value, float):
            cells[key] = round(value, 4) if key.endswith("_mm") else round(value, 2)
    return cells


def summary_csv(rows) -> str:
    """The summary as CSV text, one row per model (columns: :data:`SUMMARY_COLUMNS`)."""
    stream = io.StringIO()
    writer = csv.DictWriter(stream, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in _cells(row).items()})
    return stream.getvalue()


def summary_html(rows, *, title: str) -> str:
    """The summary as a self-contained HTML page: totals, then the table (links to each model's report)."""
    counts = {s: sum(r.status is s for r in rows) for s in Status}
    totals = ", ".join(f"{n} {s.value}" for s, n in counts.items() if n)
    colour = {Status.OK: "#dff0d8", Status.CHECK_FAILED: "#fcf8e3", Status.ERROR: "#f2dede",
              Status.CRASHED: "#f2dede", Status.TIMED_OUT: "#f2dede"}
    head = "".join(f"<th>{html.escape(c.replace('_', ' '))}</th>" for c in SUMMARY_COLUMNS if c != "input")
    body = []
    for row in rows:
        cells = _cells(row)
        tds = []
        for column in SUMMARY_COLUMNS:
            if column == "input":
                continue
            value = cells[column]
            text = "" if value is None else html.escape(str(value))
            if column == "model":
                target = f"{row.name}/report.html" if row.status in (Status.OK, Status.CHECK_FAILED) \
                    else f"{row.name}/{LOG_FILE}"
                text = f'<a href="{html.escape(target)}" title="{html.escape(row.input)}">{text}</a>'
            tds.append(f"<td>{text}</td>")
        body.append(f'<tr style="background:{colour[row.status]}">{"".join(tds)}</tr>')
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>" + html.escape(title) + "</title>"
            "<style>body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse;font-size:13px}"
            "td,th{border:1px solid #bbb;padding:3px 6px;text-align:left;vertical-align:top}"
            "td:nth-child(3){max-width:40em}</style></head><body>"
            f"<h1>{html.escape(title)}</h1><p>{len(rows)} models: {html.escape(totals)}. "
            "Times in seconds, gaps in mm; a model's name links to its report (or its log when it did not "
            "finish).</p>"
            f"<table><tr>{head}</tr>\n" + "\n".join(body) + "\n</table></body></html>\n")


def run_batch(inputs: list[Path], output_dir: Path, arguments: list[str], *, jobs: int = 1,
              scheduler: str | None = None, retry_failed: bool = False, timeout: float = DEFAULT_TIMEOUT,
              progress=None, echo=None) -> BatchSummary:
    """Knit every input into ``output_dir/<name>`` and write the summary.

    Parameters
    ----------
    inputs : list of Path
        The model files (see :func:`collect_inputs`).
    output_dir : Path
        The batch's folder: one folder per model, summary.csv, summary.html.
    arguments : list of str
        ``knitfab knit`` options given to every model.
    jobs : int
        Models run at once on the local pool (ignored with ``scheduler``).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``); its
        workers run the models (each needs knitfab installed).
    retry_failed : bool
        Run again the models whose earlier run in ``output_dir`` failed.
    timeout : float
        Wall-clock limit of one model, seconds.
    progress : callable, optional
        ``progress(fraction, message)`` over the models.
    echo : callable, optional
        ``echo(line)`` once per model as it finishes (or is found done).

    Returns
    -------
    BatchSummary

    Raises
    ------
    InvalidInputError
        The output folder cannot be used, or the scheduler cannot be reached.
    """
    if output_dir.exists() and not output_dir.is_dir():
        raise InvalidInputError(f"{output_dir}: the output folder is a file; choose another -o")
    output_dir.mkdir(parents=True, exist_ok=True)
    names = folder_names(inputs)
    path_of = dict(zip(names, inputs))
    position = {name: i + 1 for i, name in enumerate(names)}
    total = len(inputs)
    rows: dict[str, BatchRow] = {}
    tasks: list[ModelTask] = []
    digests: dict[str, str | None] = {}
    for path, name in zip(inputs, names):
        digests[name] = file_sha256(path)
        earlier = previous_result(output_dir / name, digests[name], arguments)
        if earlier is not None and (Status(earlier[0]["status"]) is Status.OK or not retry_failed):
            rows[name] = _row(name, path, *earlier, resumed=True)
            if echo is not None:
                echo(_line(rows[name], position[name], total))
            continue
        tasks.append(ModelTask(name, str(path), tuple(arguments), timeout, output_folder=str(output_dir / name),
                               processes=1 if jobs > 1 or scheduler is not None else None))

    def report(text: str) -> None:
        if progress is not None:
            progress(len(rows) / total, text)

    running = [t.name for t in tasks]  # submitted and not finished (running or queued)
    report(f"batch: {len(rows)} of {total} models done, {len(tasks)} to run")
    try:
        for result in _execute(tasks, jobs=jobs, scheduler=scheduler):
            record = {
                "format": "knitfab-batch-model", "version": 1, "input": str(path_of[result.name]),
                "input_sha256": digests[result.name], "arguments": arguments, "status": result.status.value,
                "exit_code": result.exit_code, "error": result.error, "seconds": result.seconds,
                "worker": result.worker, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            }
            folder = commit(result, output_dir, record)
            rows[result.name] = _row(result.name, path_of[result.name], record, completed_run(folder),
                                     resumed=False)
            running.remove(result.name)
            if echo is not None:
                echo(_line(rows[result.name], position[result.name], total))
            report(f"batch: {len(rows)} of {total} models done"
                   + (f", left: {', '.join(running[:3])}{' ...' if len(running) > 3 else ''}" if running else ""))
    finally:
        ordered = tuple(rows[n] for n in names if n in rows)
        outputs = (atomic_write(output_dir / SUMMARY_CSV, summary_csv(ordered)),
                   atomic_write(output_dir / SUMMARY_HTML,
                                summary_html(ordered, title=f"knitfab batch: {output_dir.name or output_dir}")))
    return BatchSummary(output_dir, ordered, outputs)


def _row(name: str, path: Path, record: dict, info: dict | None, *, resumed: bool) -> BatchRow:
    return BatchRow(name, str(path), Status(record["status"]), record.get("error") or "", resumed,
                    figures(info, record))


def _line(row: BatchRow, index: int, total: int) -> str:
    """The one line a finished model prints."""
    f = row.figures
    head = f"[{index}/{total}] {row.name}: {row.status.value}{' (earlier run)' if row.resumed else ''}"
    if row.status is Status.OK or row.status is Status.CHECK_FAILED:
        parts = []
        if f["stitches"] is not None:
            parts.append(f"{f['stitches']} stitches")
        if f["yarns"] is not None:
            parts.append(f"{f['yarns']} yarns")
        if f["min_gap_mm"] is not None:
            parts.append(f"smallest gap {f['min_gap_mm']:.3f} mm on the centrelines")
        if f["seconds_total"] is not None:
            parts.append(f"{f['seconds_total']:.0f} s")
        head += ", " + ", ".join(parts) if parts else ""
    if row.error:
        head += f": {row.error}"
    return head


def _execute(tasks: list[ModelTask], *, jobs: int, scheduler: str | None):
    """Yield the results of ``tasks`` as they finish, on the local pool or on Dask."""
    if not tasks:
        return
    if scheduler is not None:
        yield from _execute_dask(tasks, scheduler)
        return
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        # each thread waits on one model's process: the pool runs ``jobs`` processes at a time
        futures = {pool.submit(run_model, task): task for task in tasks}
        try:
            for future in concurrent.futures.as_completed(futures):
                yield _result_of(future, futures[future])
        finally:
            for future in futures:
                future.cancel()


def _execute_dask(tasks: list[ModelTask], scheduler: str):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InvalidInputError("--scheduler needs Dask distributed: pip install 'knitfab[cluster]'") from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InvalidInputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
    with client:
        # workers may not see the client's files: send each input along (used only where the path is absent),
        # and the files the options name
        files = tuple((path, _read(path)) for path in _named_files(tasks[0].arguments)) if tasks else ()
        tasks = [dataclasses.replace(t, input_bytes=_read(t.input_path), option_files=files) for t in tasks]
        futures = {client.submit(run_model, task, pure=False, key=f"knitfab-{task.name}-{os.urandom(4).hex()}"):
                   task for task in tasks}
        try:
            for future in as_completed(list(futures)):
                yield _result_of(future, futures[future])
        finally:
            client.cancel(list(futures))


def _read(path: str) -> bytes | None:
    try:
        return Path(path).read_bytes()
    except OSError:
        return None


def _result_of(future, task: ModelTask) -> ModelResult:
    """A future's result; a worker that raised or was lost becomes a crashed model, not a lost batch."""
    try:
        return future.result()
    except Exception as exc:  # the worker failed, not knitfab: the model is recorded, the batch goes on
        return ModelResult(task.name, Status.CRASHED, None,
                           f"{task.input_path}: the worker failed: {type(exc).__name__}: {exc}", 0.0, {},
                           f"worker failed: {type(exc).__name__}: {exc}\n", "")
