"""``knitfab batch``: inputs, one folder per model, resuming, crashes, the summary, and Dask."""

import csv
import dataclasses
import json
import re
import signal
from pathlib import Path
from types import SimpleNamespace

import pytest

from knitfab.errors import InvalidInputError
from pipeline import batch
from pipeline.batch import ModelTask, Status, collect_inputs, folder_names, run_model
from pipeline.cli import build_parser, forwarded_arguments, main

QUICK = ("--until", "remesh")


def cli(capsys, *args):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return SimpleNamespace(code=code, out=captured.out, err=captured.err)


def summary_rows(folder: Path) -> dict:
    with open(folder / "summary.csv", newline="") as stream:
        return {row["model"]: row for row in csv.DictReader(stream)}


@pytest.fixture
def models(tmp_path, shapes, obj_file):
    """A folder of three models: a sphere and a torus that knit, and a Moebius strip that cannot."""
    folder = tmp_path / "models"
    folder.mkdir()
    for name, mesh in (("ball", shapes.sphere(2, radius=40)), ("ring", shapes.torus(major=40, minor=15)),
                       ("strip", shapes.moebius(radius=40, width=20))):
        obj_file(mesh, f"models/{name}.obj")
    (folder / "notes.txt").write_text("not a model\n")
    return folder


# --------------------------------------------------------------------------- inputs

def test_collect_inputs_from_a_folder_a_list_and_files(tmp_path, models):
    assert [p.name for p in collect_inputs([models])] == ["ball.obj", "ring.obj", "strip.obj"]
    listing = tmp_path / "list.txt"
    listing.write_text("# two models\nmodels/ring.obj\n\n  models/ball.obj\nmodels/ring.obj\nmissing.obj\n")
    found = collect_inputs([listing, models / "ball.obj"])
    assert [p.name for p in found] == ["ring.obj", "ball.obj", "missing.obj"]  # in order, each once
    assert all(p.is_absolute() for p in found)


def test_collect_inputs_refuses_what_holds_no_models(tmp_path):
    with pytest.raises(InvalidInputError, match="no such file or folder"):
        collect_inputs([tmp_path / "nowhere"])
    with pytest.raises(InvalidInputError, match="no mesh files"):
        collect_inputs([tmp_path])
    empty = tmp_path / "list.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(InvalidInputError, match="no models to knit"):
        collect_inputs([empty])


def test_folder_names_are_unique():
    paths = [Path("a/bunny.obj"), Path("b/bunny.ply"), Path("c/bunny.obj"), Path("kitten.obj")]
    names = folder_names(paths)
    assert names == ["bunny-obj", "bunny-ply", "bunny-obj-2", "kitten"]


def test_forwarded_arguments_name_exactly_what_was_chosen():
    args = build_parser().parse_args(["batch", "d", "-o", "o", "--scale-to", "100", "--printer", "sls-pa12",
                                      "--no-align-boundaries", "--extrinsic", "--until", "yarn", "-q",
                                      "--jobs", "3", "--seed", "2"])
    assert forwarded_arguments(args) == ["--scale-to", "100.0", "--printer", "sls-pa12", "--extrinsic",
                                         "--no-align-boundaries", "--seed", "2", "--until", "yarn"]
    plain = build_parser().parse_args(["batch", "d", "-o", "o"])
    assert forwarded_arguments(plain) == []
    # what is forwarded parses back to the same options
    again = build_parser().parse_args(["knit", "x.obj", "-o", "o", *forwarded_arguments(args)])
    assert (again.scale_to, again.printer, again.until, again.seed) == (100.0, "sls-pa12", "yarn", 2)


# --------------------------------------------------------------------------- a batch, end to end

def test_batch_knits_each_model_into_its_folder_and_summarises(capsys, tmp_path, models):
    out = tmp_path / "out"
    result = cli(capsys, "batch", models, "-o", out, "--jobs", "2", *QUICK)
    assert result.code == 1  # the strip cannot be knitted
    assert sorted(p.name for p in out.iterdir()) == ["ball", "ring", "strip", "summary.csv", "summary.html"]
    rows = summary_rows(out)
    assert [rows[n]["status"] for n in ("ball", "ring", "strip")] == ["ok", "ok", "error"]
    assert "not orientable" in rows["strip"]["error"] and str(models / "strip.obj") in rows["strip"]["error"]
    assert rows["ball"]["error"] == "" and float(rows["ball"]["seconds_remesh"]) > 0 and rows["ball"]["seed"] == "0"
    # each model's folder: its run's files, its log and how it ended
    ball = out / "ball"
    assert {"remesh.obj", "run.json", "batch.json", "knitfab.log"} <= {p.name for p in ball.iterdir()}
    record = json.loads((ball / "batch.json").read_text())
    assert record["status"] == "ok" and record["arguments"] == list(QUICK)
    info = json.loads((ball / "run.json").read_text())
    assert info["input"]["path"] == str((models / "ball.obj").resolve())
    assert info["command"][info["command"].index("-o") + 1] == str(ball)  # not the worker's scratch folder
    assert {p.name for p in (out / "strip").iterdir()} == {"batch.json", "knitfab.log"}
    assert "not orientable" in (out / "strip" / "knitfab.log").read_text()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no scratch left behind
    # the terminal: one line per model, totals, and the failure again on stderr
    assert "ball: ok" in result.out and "strip: error" in result.out
    assert "batch: 3 models: 2 ok, 1 error" in result.out
    assert result.err.strip().splitlines() == [f"knitfab: strip: error: {rows['strip']['error']}"]
    page = (out / "summary.html").read_text()
    assert page.count("<tr style") == 3 and 'href="ball/report.html"' in page and 'href="strip/knitfab.log"' in page


def test_batch_resumes_and_retries_failed_models_on_request(capsys, tmp_path, models):
    out = tmp_path / "out"
    cli(capsys, "batch", models, "-o", out, *QUICK)
    finished = {n: json.loads((out / n / "batch.json").read_text())["finished"] for n in ("ball", "ring", "strip")}
    marker = out / "ball" / "remesh.obj"
    stamp = marker.stat().st_mtime_ns

    again = cli(capsys, "batch", models, "-o", out, *QUICK)
    assert again.out.count("(earlier run)") == 3
    assert marker.stat().st_mtime_ns == stamp
    rows = summary_rows(out)
    assert all(rows[n]["resumed"] == "True" for n in rows) and rows["strip"]["status"] == "error"

    retried = cli(capsys, "batch", models, "-o", out, "--retry-failed", *QUICK)
    assert retried.out.count("(earlier run)") == 2 and "strip: error:" in retried.out
    assert json.loads((out / "strip" / "batch.json").read_text())["finished"] >= finished["strip"]
    assert summary_rows(out)["strip"]["resumed"] == "False"

    # other options run again
    other = cli(capsys, "batch", models / "ball.obj", "-o", out, "--until", "remesh", "--seed", "1")
    assert "(earlier run)" not in other.out and marker.stat().st_mtime_ns != stamp
    assert json.loads((out / "ball" / "batch.json").read_text())["arguments"] == ["--seed", "1", "--until", "remesh"]


def test_an_incomplete_earlier_run_is_not_taken_as_done(capsys, tmp_path, models):
    out = tmp_path / "out"
    cli(capsys, "batch", models / "ball.obj", "-o", out, *QUICK)
    (out / "ball" / "remesh.obj").unlink()  # run.json lists it
    again = cli(capsys, "batch", models / "ball.obj", "-o", out, *QUICK)
    assert again.code == 0 and "(earlier run)" not in again.out and (out / "ball" / "remesh.obj").is_file()


def test_a_model_over_the_time_limit_is_stopped_and_the_others_finish(capsys, tmp_path, models):
    out = tmp_path / "out"
    result = cli(capsys, "batch", models / "ball.obj", models / "ring.obj", "-o", out, "--timeout", "0.05",
                 *QUICK)
    assert result.code == 1
    rows = summary_rows(out)
    assert {r["status"] for r in rows.values()} == {"timed out"}
    assert "stopped after 0.05 s" in rows["ball"]["error"]
    assert {p.name for p in (out / "ball").iterdir()} == {"batch.json", "knitfab.log"}  # no half-written run


def test_a_crash_is_a_row_not_a_lost_batch(monkeypatch, capsys, tmp_path, models):
    real = batch.run_model

    def flaky(task):
        if task.name == "ring":
            raise MemoryError("worker ran out of memory")
        return real(task)

    monkeypatch.setattr(batch, "run_model", flaky)
    result = cli(capsys, "batch", models / "ball.obj", models / "ring.obj", "-o", tmp_path / "out", *QUICK)
    rows = summary_rows(tmp_path / "out")
    assert result.code == 1 and rows["ball"]["status"] == "ok" and rows["ring"]["status"] == "crashed"
    assert "MemoryError: worker ran out of memory" in rows["ring"]["error"]


@pytest.mark.parametrize("jobs, processes", [(1, None), (2, 1)])
def test_models_run_at_once_each_get_one_process(monkeypatch, capsys, tmp_path, models, jobs, processes):
    seen = []

    def record(task):
        seen.append(task.processes)
        return batch.ModelResult(task.name, Status.ERROR, 1, "not run", 0.0, {}, "", "here")

    monkeypatch.setattr(batch, "run_model", record)
    cli(capsys, "batch", models / "ball.obj", models / "ring.obj", "-o", tmp_path / "out", "--jobs", jobs, *QUICK)
    assert seen == [processes, processes]


def test_a_run_limited_to_one_process_forks_nothing(monkeypatch):
    import knitfab.label.edges as E

    monkeypatch.setenv("KNITFAB_PROCESSES", "1")
    assert E._cpus() == 1 and not E._may_fork()
    monkeypatch.setenv("KNITFAB_PROCESSES", "64")
    assert E._cpus() >= 1


@pytest.mark.parametrize("code, status, words", [
    (0, Status.OK, ""),
    (3, Status.CHECK_FAILED, "fails its clearance check"),
    (1, Status.ERROR, "no faces"),
    (-signal.SIGSEGV, Status.CRASHED, "killed by SIGSEGV"),
    (-signal.SIGKILL, Status.CRASHED, "out of memory"),
    (7, Status.CRASHED, "exit code 7: Segmentation"),
])
def test_each_way_a_run_ends_has_its_status_and_line(code, status, words):
    stderr = {3: "knitfab: warning: x\nknitfab: out/report.json: the print fails its clearance check: ...\n",
              1: "Traceback ...\nknitfab: error: a.obj: no faces\n", 7: "Segmentation fault\n"}.get(code, "")
    got, line = batch._outcome(code, stderr, Path("a.obj"))
    assert got is status and words in line
    assert not line.startswith("knitfab:")


def test_a_worker_without_the_file_knits_the_bytes_sent_along(tmp_path, models):
    data = (models / "ball.obj").read_bytes()
    task = ModelTask("ball", str(tmp_path / "elsewhere" / "ball.obj"), QUICK, timeout=600, input_bytes=data)
    result = run_model(task)
    assert result.status is Status.OK, result.log
    info = json.loads(result.files["run.json"])
    assert info["input"]["path"] == str(tmp_path / "elsewhere" / "ball.obj")
    missing = run_model(ModelTask("gone", str(tmp_path / "gone.obj"), QUICK, timeout=600))
    assert missing.status is Status.ERROR and "gone.obj" in missing.error and not missing.files


def test_batch_refuses_an_output_folder_that_is_a_file(capsys, tmp_path, models):
    target = tmp_path / "taken"
    target.write_text("")
    result = cli(capsys, "batch", models, "-o", target, *QUICK)
    assert result.code == 1 and "is a file" in result.err and len(result.err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- Dask

def test_batch_runs_through_a_dask_scheduler_and_two_workers(capsys, tmp_path, models):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        workers = set(cluster.scheduler_info["workers"])
        out = tmp_path / "out"
        result = cli(capsys, "batch", models, "-o", out, "--scheduler", cluster.scheduler_address, *QUICK)
    assert result.code == 1, result.err
    rows = summary_rows(out)
    assert [rows[n]["status"] for n in ("ball", "ring", "strip")] == ["ok", "ok", "error"]
    ran_on = {json.loads((out / n / "batch.json").read_text())["worker"].split()[-1] for n in rows}
    assert ran_on <= workers and ran_on


def test_an_unreachable_scheduler_is_one_clear_line(capsys, tmp_path, models):
    pytest.importorskip("distributed")
    result = cli(capsys, "batch", models / "ball.obj", "-o", tmp_path / "out", "--scheduler",
                 "tcp://127.0.0.1:9", *QUICK)
    assert result.code == 1 and "cannot reach the Dask scheduler" in result.err
    assert len(result.err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- real models

@pytest.mark.models
def test_a_batch_over_real_models_repairs_refuses_and_summarises(capsys, tmp_path, models_dir):
    listing = tmp_path / "models.txt"
    names = ["spot_lowres.obj", "hourglass_ico.obj", "moebius.obj", "triple_vierbein.obj", "3holes.off"]
    listing.write_text("".join(f"{models_dir / n}\n" for n in names))
    out = tmp_path / "out"
    result = cli(capsys, "batch", listing, "-o", out, "--scale-to", "150", "--until", "stitchmesh", "--jobs", "2")
    assert result.code == 1
    rows = summary_rows(out)
    assert {n: rows[n]["status"] for n in rows} == {
        "spot_lowres": "ok", "hourglass_ico": "ok", "moebius": "error", "triple_vierbein": "error", "3holes": "ok"}
    assert "not orientable" in rows["moebius"]["error"]
    assert re.search(r"20 non-manifold edges .* e\.g\. the edge from \(", rows["triple_vierbein"]["error"])
    assert int(rows["spot_lowres"]["stitches"]) > 100 and int(rows["3holes"]["yarns"]) > 0
    run = json.loads((out / "hourglass_ico" / "run.json").read_text())
    assert run["counts"]["input"]["components"] == 2  # split at the point where the two parts touch
    assert any(w.startswith("split 1 non-manifold vertex") for w in run["warnings"])
    again = cli(capsys, "batch", listing, "-o", out, "--scale-to", "150", "--until", "stitchmesh")
    assert again.out.count("(earlier run)") == len(names)


def test_a_worker_without_the_obstacle_file_uses_the_bytes_sent_along(tmp_path, models):
    from pipeline.batch import _local_arguments, _named_files

    theirs = str(tmp_path / "client" / "body.stl")
    arguments = ("--seed", "1", "--obstacle", theirs)
    assert _named_files(arguments) == [theirs]
    local, written = _local_arguments(arguments, ((theirs, b"solid body"),), tmp_path)
    assert local[:3] == ["--seed", "1", "--obstacle"] and local[3] != theirs
    assert Path(local[3]).name == "body.stl" and Path(local[3]).read_bytes() == b"solid body"
    assert written == {local[3]: theirs}
    here = tmp_path / "here.stl"
    here.write_bytes(b"x")   # a file the worker has is used as it is
    assert _local_arguments(("--obstacle", str(here)), ((str(here), b"other"),), tmp_path / "b")[0][1] == str(here)
    # through a run: the bytes sent (here not a mesh) are what the run reads, named by the client's path
    task = ModelTask("ball", str(models / "ball.obj"), ("--obstacle", theirs), timeout=600,
                     option_files=((theirs, b"not a mesh"),))
    result = run_model(task)
    assert result.status is Status.ERROR and f"--obstacle: {theirs}: cannot read as STL" in result.error, result.error
    unsent = run_model(dataclasses.replace(task, option_files=()))
    assert f"--obstacle: {theirs}: no such file" in unsent.error, unsent.error
