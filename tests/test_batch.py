"""Batch runs (issue 6): parsing and validation, sweeps, workers, dask, resume; and what a hostile
or unlucky run meets (issue 17): a million lazy cases, CSV cells a spreadsheet would run, progress
files validated record by record, capped workers, two Ctrl-C, schedulers that are not one or die.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path

import pytest
from conftest import _chain, _Deadline, _env, _one_line, run

from kinsens import cli, load_chain
from kinsens.cli import main
from kinsens.core.errors import KinsensError, UsageError
from kinsens.model.chain import builtin_path
from kinsens.model.units import parse_quantity
from kinsens.studies.batch import (
    RESULT_COLUMNS,
    default_output,
    load_batch,
    partial_path,
    run_batch,
)

SMALL = """
[[runs]]
chain = "PPPP-Rt-Rz"
scenarios = ["all-fine", "tilt"]
[runs.parameters]
l2 = ["4 cm", "80 mm"]
[runs.repeatability]
tilt = ["50 urad", "113 urad"]

[[runs]]
chain = "sub/my_chain.toml"
scenarios = ["rotary"]
[runs.repeatability]
rot = "20 urad"
"""


def _write(tmp_path: Path, text: str, name: str = "batch.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _with_chain_file(tmp_path: Path) -> None:
    """A user chain file (a renamed copy of PPPP-Rz-Rt) under tmp_path/sub."""
    (tmp_path / "sub").mkdir(exist_ok=True)
    text = builtin_path("PPPP-Rz-Rt").read_text(encoding="utf-8")
    text = text.replace('name = "PPPP-Rz-Rt"', 'name = "my-chain"', 1)
    (tmp_path / "sub" / "my_chain.toml").write_text(text, encoding="utf-8")


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _expected(chain, scenario, params=None, reps=None):
    """The single worst_case call a case stands for."""
    from kinsens.analysis.worstcase.search import worst_case

    if params:
        chain = chain.with_parameters(params)
    if reps:
        chain = chain.with_repeatabilities(reps)
    return worst_case(chain, active=scenario)


# ---------------------------------------------------------------------------
# parsing


def test_expansion_order_columns_and_values(tmp_path):
    _with_chain_file(tmp_path)
    batch = load_batch(_write(tmp_path, SMALL))
    assert batch.columns == ("parameters.l2", "repeatability.tilt", "repeatability.rot")
    assert batch.header == ("chain", "scenario", *batch.columns, *RESULT_COLUMNS)
    assert len(batch.cases) == 2 * 2 * 2 + 1
    got = [(c.scenario, c.written.get("parameters.l2"), c.written.get("repeatability.tilt")) for c in batch.cases[:8]]
    # scenarios outermost, then the sweeps in the order written, the last fastest
    assert got == [
        (s, l2, t) for s in ("all-fine", "tilt") for l2 in ("4 cm", "80 mm") for t in ("50 urad", "113 urad")
    ]
    first = batch.cases[0]
    assert first.chain == "PPPP-Rt-Rz" and first.run == 0
    assert dict(first.parameters) == {"l2": parse_quantity("4 cm", "length")}
    assert dict(first.repeatability) == {"tilt": parse_quantity("50 urad", "angle")}
    assert first.parameters[0][1] == pytest.approx(0.04, rel=1e-15)
    last = batch.cases[-1]
    assert last.run == 1 and last.chain == "sub/my_chain.toml" and last.scenario == "rotary"
    assert last.written == {"repeatability.rot": "20 urad"} and last.parameters == ()
    assert [c.index for c in batch.cases] == list(range(len(batch.cases)))
    assert len({c.key for c in batch.cases}) == len(batch.cases)
    assert default_output(tmp_path / "batch.toml") == tmp_path / "batch.csv"
    assert partial_path(tmp_path / "o.csv") == tmp_path / "o.csv.partial.jsonl"


def test_no_scenarios_means_every_stage(tmp_path):
    batch = load_batch(_write(tmp_path, '[[runs]]\nchain = "PPPP-Rt-Rz"\n'))
    assert [c.scenario for c in batch.cases] == [None]
    assert batch.columns == ()


GOOD_RUN0 = '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n'

BAD = [
    ("invalid TOML", "[[runs]\nchain = 1", r"^error: {f}: invalid TOML"),
    ("unknown top key", "speed = 1\n" + GOOD_RUN0, r"^error: {f}: speed: unknown key"),
    ("no runs", "", r"^error: {f}: runs: missing"),
    ("runs not tables", "runs = [1, 2]", r"^error: {f}: runs: expected an array of tables"),
    ("unknown chain", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Zz"\nscenarios = ["tilt"]\n', r"^error: {f}: runs\[1\]\.chain: .*no such chain file"),
    ("chain not a string", GOOD_RUN0 + "[[runs]]\nchain = 3\n", r"^error: {f}: runs\[1\]\.chain: expected"),
    ("missing chain", GOOD_RUN0 + '[[runs]]\nscenarios = ["tilt"]\n', r"^error: {f}: runs\[1\]\.chain: missing"),
    ("unknown run key", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenario = ["tilt"]\n', r"^error: {f}: runs\[1\]\.scenario: unknown key"),
    ("unknown scenario", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt", "sideways"]\n', r"^error: {f}: runs\[1\]\.scenarios: unknown scenario 'sideways'.*known: all-coarse"),
    ("empty scenarios", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = []\n', r"^error: {f}: runs\[1\]\.scenarios: empty"),
    ("scenarios not a list", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = "tilt"\n', r"^error: {f}: runs\[1\]\.scenarios: expected an array"),
    ("bad unit", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\ntilt = ["50 urad", "3 blorps"]\n', r"^error: {f}: runs\[1\]\.repeatability\.tilt: item 1: unknown unit"),
    ("wrong dimension", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\ntilt = "5 um"\n', r"^error: {f}: runs\[1\]\.repeatability\.tilt: .*not an angle"),
    ("parameter not a length", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.parameters]\nl2 = ["6 cm", "1 deg"]\n', r"^error: {f}: runs\[1\]\.parameters\.l2: item 1: .*not a length"),
    ("wrong type", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.parameters]\nl2 = 6\n', r"^error: {f}: runs\[1\]\.parameters\.l2: expected a quantity"),
    ("table value", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.parameters.l2]\nx = 1\n', r"^error: {f}: runs\[1\]\.parameters\.l2: expected a quantity"),
    ("section not a table", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nparameters = ["l2"]\n', r"^error: {f}: runs\[1\]\.parameters: expected a table"),
    ("empty sweep", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\ntilt = []\n', r"^error: {f}: runs\[1\]\.repeatability\.tilt: empty sweep list"),
    ("unknown parameter", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.parameters]\nl3 = "1 cm"\n', r"^error: {f}: runs\[1\]\.parameters\.l3: unknown parameter.*known: l1, l2"),
    ("unknown stage", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\nspin = "1 urad"\n', r"^error: {f}: runs\[1\]\.repeatability\.spin: unknown stage"),
    ("zero repeatability", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\ntilt = ["0 urad"]\n', r"^error: {f}: runs\[1\]\.repeatability\.tilt: item 0: .*positive"),
    ("negative repeatability", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\nz = "-1 um"\n', r"^error: {f}: runs\[1\]\.repeatability\.z: .*positive"),
    ("duplicate value", GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.parameters]\nl2 = ["6 cm", "6 cm"]\n', r"^error: {f}: runs\[1\]\.parameters\.l2: item 1: value '6 cm' listed twice"),
    ("huge integer", "x = " + "9" * 5000 + "\n" + GOOD_RUN0, r"^error: {f}: invalid TOML"),
    ("bad chain file", GOOD_RUN0 + '[[runs]]\nchain = "broken.toml"\n', r"^error: {f}: runs\[1\]\.chain: .*broken\.toml: .*invalid TOML"),
]


@pytest.mark.parametrize("text,pattern", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_batch_file_exit_2_nothing_written(tmp_path, capsys, text, pattern, monkeypatch):
    import re

    import kinsens.studies.batch as kb

    (tmp_path / "broken.toml").write_text("name = [", encoding="utf-8")
    path = _write(tmp_path, text)
    before = sorted(os.listdir(tmp_path))
    calls = []
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: calls.append(a) or [])
    status = cli.main(["batch", str(path)])
    err = capsys.readouterr().err
    assert status == 2
    assert re.search(pattern.format(f=re.escape(str(path))), err), err
    assert len(err.strip().splitlines()) == 1
    assert calls == []
    assert sorted(os.listdir(tmp_path)) == before


def test_bad_arguments_exit_2(tmp_path, capsys):
    path = _write(tmp_path, GOOD_RUN0)
    before = sorted(os.listdir(tmp_path))
    assert cli.main(["batch", str(path), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert cli.main(["batch", str(path), "--out", str(tmp_path / "nowhere" / "x.csv")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert cli.main(["batch", str(tmp_path / "missing.toml")]) == 2
    assert "no such batch file" in capsys.readouterr().err
    assert cli.main(["batch", str(path), "--out", str(path)]) == 2
    assert "is an input of the batch" in capsys.readouterr().err
    assert path.read_text(encoding="utf-8") == GOOD_RUN0
    assert sorted(os.listdir(tmp_path)) == before


def test_scheduler_without_dask_is_a_clear_error(tmp_path, capsys, monkeypatch):
    import sys

    path = _write(tmp_path, GOOD_RUN0)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert cli.main(["batch", str(path), "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "pip install 'kinsens[dask]'" in capsys.readouterr().err
    assert not (tmp_path / "batch.csv").exists()
    assert not partial_path(tmp_path / "batch.csv").exists()


# ---------------------------------------------------------------------------
# results


def test_sweep_rows_equal_single_worst_case_calls(tmp_path, capsys):
    _with_chain_file(tmp_path)
    path = _write(tmp_path, SMALL)
    assert cli.main(["batch", str(path)]) == 0
    captured = capsys.readouterr()
    out = tmp_path / "batch.csv"
    assert "9 cases in" in captured.out and str(out) in captured.out
    assert "kinsens batch" in captured.err  # the progress bar
    assert not partial_path(out).exists()
    with open(out, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    assert header == [
        "chain", "scenario", "parameters.l2", "repeatability.tilt", "repeatability.rot",
        "sigma_r_mdeg", "sigma_p_um", "bound_r_mdeg", "bound_p_um", "certified", "stopped_by",
    ]  # fmt: skip
    rows = _read_csv(out)
    base = load_chain("PPPP-Rt-Rz")
    mine = load_chain(tmp_path / "sub" / "my_chain.toml")
    # the SI values the pinned parser gives for the texts of the batch file
    si = {t: parse_quantity(t, "length") for t in ("4 cm", "80 mm")}
    si.update({t: parse_quantity(t, "angle") for t in ("50 urad", "113 urad", "20 urad")})
    assert len(rows) == 9
    for row in rows[:8]:
        assert row["chain"] == "PPPP-Rt-Rz" and row["repeatability.rot"] == ""
        l2, tilt = si[row["parameters.l2"]], si[row["repeatability.tilt"]]
        w = _expected(base, row["scenario"], {"l2": l2}, {"tilt": tilt})
        assert float(row["sigma_r_mdeg"]) == math.degrees(w.sigma_r) * 1000
        assert float(row["sigma_p_um"]) == w.sigma_p * 1e6
        assert float(row["bound_r_mdeg"]) == math.degrees(w.bound_r) * 1000
        assert float(row["bound_p_um"]) == w.bound_p * 1e6
        assert row["certified"] == ("true" if w.certified else "false")
        if row["scenario"] == "tilt":
            # independent check that the overrides reached the search: one rotary
            # stage with a unit axis, an arm l2 from the tool -> sigma_r = rho, sigma_p = l2 rho
            assert w.sigma_r == pytest.approx(tilt, rel=1e-9)
            assert w.sigma_p == pytest.approx(l2 * tilt, rel=1e-9)
    last = rows[8]
    assert (last["chain"], last["scenario"], last["parameters.l2"], last["repeatability.tilt"]) == (
        "sub/my_chain.toml", "rotary", "", ""
    )  # fmt: skip
    w = _expected(mine, "rotary", None, {"rot": si["20 urad"]})
    assert float(last["sigma_p_um"]) == w.sigma_p * 1e6
    assert float(last["sigma_r_mdeg"]) == math.degrees(w.sigma_r) * 1000


def test_json_output(tmp_path):
    path = _write(tmp_path, GOOD_RUN0 + '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["rotary"]\n[runs.parameters]\nl2 = ["5 cm"]\n')
    out = tmp_path / "res.json"
    summary = run_batch(load_batch(path), out, progress=False)
    assert summary.out == out and summary.cases == 2 and summary.computed == 2 and summary.resumed == 0
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["columns"] == ["chain", "scenario", "parameters.l2", *RESULT_COLUMNS]
    assert [r["scenario"] for r in doc["rows"]] == ["tilt", "rotary"]
    assert doc["rows"][0]["parameters.l2"] is None and doc["rows"][1]["parameters.l2"] == "5 cm"
    w = _expected(load_chain("PPPP-Rt-Rz"), "rotary", {"l2": parse_quantity("5 cm", "length")})
    assert doc["rows"][1]["sigma_p_um"] == w.sigma_p * 1e6
    assert doc["rows"][1]["certified"] is bool(w.certified)
    assert not (tmp_path / "batch.csv").exists()


def test_identical_results_one_two_workers_and_dask(tmp_path):
    distributed = pytest.importorskip("distributed")
    _with_chain_file(tmp_path)
    batch = load_batch(_write(tmp_path, SMALL))
    one, two, dask_out = tmp_path / "one.csv", tmp_path / "two.csv", tmp_path / "dask.csv"
    run_batch(batch, one, workers=1, progress=False)
    s2 = run_batch(batch, two, workers=2, progress=False)
    assert s2.where == "2 worker processes"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        s3 = run_batch(batch, dask_out, scheduler=cluster.scheduler_address, progress=False)
    assert s3.where.startswith("dask scheduler")
    text = one.read_text(encoding="utf-8")
    assert len(text.splitlines()) == 1 + len(batch.cases)
    assert two.read_text(encoding="utf-8") == text
    assert dask_out.read_text(encoding="utf-8") == text


# ---------------------------------------------------------------------------
# interruption and resume


def _counting(monkeypatch, stop_after: int | None = None):
    """Wrap kinsens.analysis.worstcase.worst_case: record each call, interrupt after *stop_after*."""
    import kinsens.analysis.worstcase.search as ws

    real = ws.worst_case
    calls: list[tuple[float, float, str]] = []

    def wrapper(chain, active=None, **kw):
        if stop_after is not None and len(calls) >= stop_after:
            raise KeyboardInterrupt
        calls.append((chain.parameters["l2"], chain.stages[chain.stage_index("tilt")].repeatability, active))
        return real(chain, active=active, **kw)

    monkeypatch.setattr(ws, "worst_case", wrapper)
    return calls


RESUME = """
[[runs]]
chain = "PPPP-Rt-Rz"
scenarios = ["tilt"]
[runs.parameters]
l2 = ["4 cm", "6 cm", "8 cm"]
[runs.repeatability]
tilt = ["50 urad", "113 urad"]
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The output of an uninterrupted run of RESUME."""
    d = tmp_path_factory.mktemp("reference")
    out = d / "reference.csv"
    run_batch(load_batch(_write(d, RESUME)), out, progress=False)
    return out.read_text(encoding="utf-8")


def test_interrupted_run_keeps_finished_cases_and_resume_skips_them(tmp_path, monkeypatch, capsys, reference):
    path = _write(tmp_path, RESUME)
    out = tmp_path / "batch.csv"
    partial = partial_path(out)
    n = len(load_batch(path).cases)
    assert n == 6

    # interrupted after 4 cases (Ctrl-C): no output file, 4 finished cases kept
    first = _counting(monkeypatch, stop_after=4)
    assert cli.main(["batch", str(path)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert len(first) == 4
    assert not out.exists()
    lines = partial.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 4
    # the interruption may have cut a line short: resume must not trip over it
    with open(partial, "a", encoding="utf-8") as fh:
        fh.write('{"key": "abc", "resu')

    # without --resume the finished work is not thrown away silently
    assert cli.main(["batch", str(path)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert partial.exists() and not out.exists()

    monkeypatch.undo()
    second = _counting(monkeypatch)
    assert cli.main(["batch", str(path), "--resume"]) == 0
    assert "6 cases (2 computed, 4 resumed)" in capsys.readouterr().out
    assert len(second) == n - 4
    assert not set(first) & set(second)  # nothing finished was recomputed
    assert len(set(first) | set(second)) == n
    assert not partial.exists()
    assert out.read_text(encoding="utf-8") == reference


def test_resume_with_other_search_options_is_refused(tmp_path, monkeypatch, capsys):
    # results computed with one --budget are not mixed with results of another on --resume
    path = _write(tmp_path, RESUME)
    out = tmp_path / "batch.csv"
    partial = partial_path(out)
    first = _counting(monkeypatch, stop_after=2)
    assert cli.main(["batch", str(path), "--budget", "300000"]) == 130
    assert len(first) == 2 and len(partial.read_text(encoding="utf-8").splitlines()) == 2
    capsys.readouterr()
    for other in ([], ["--budget", "400000"], ["--budget", "300000", "--time-limit", "50"]):
        assert cli.main(["batch", str(path), "--resume", *other]) == 2
        err = capsys.readouterr().err
        assert "--budget or --time-limit changed" in err and str(partial) in err and len(err.strip().splitlines()) == 1
        assert len(partial.read_text(encoding="utf-8").splitlines()) == 2 and not out.exists()
    monkeypatch.undo()
    second = _counting(monkeypatch)
    assert cli.main(["batch", str(path), "--resume", "--budget", "300000"]) == 0
    assert "6 cases (4 computed, 2 resumed)" in capsys.readouterr().out
    assert len(second) == 4 and not partial.exists()


def test_resume_with_nothing_to_resume_runs_everything(tmp_path, monkeypatch):
    path = _write(tmp_path, RESUME)
    calls = _counting(monkeypatch)
    summary = run_batch(load_batch(path), resume=True, progress=False)
    assert summary.computed == 6 and summary.resumed == 0 and len(calls) == 6
    assert len(_read_csv(tmp_path / "batch.csv")) == 6


def test_resume_from_progress_file_in_any_order(tmp_path, monkeypatch, reference):
    """Entries of a killed multi-worker run arrive in any order; they are matched per case."""
    path = _write(tmp_path, RESUME)
    batch = load_batch(path)
    rows = list(csv.DictReader(reference.splitlines()))
    out = tmp_path / "batch.csv"
    from kinsens.studies.batch import CaseResult
    from kinsens.studies.batch.resume import partial_line

    keep = [batch.cases[i] for i in (5, 2)]
    with open(partial_path(out), "w", encoding="utf-8") as fh:
        for case in keep:
            r = rows[case.index]
            res = {
                "sigma_r": math.radians(float(r["sigma_r_mdeg"]) / 1000),
                "sigma_p": float(r["sigma_p_um"]) / 1e6,
                "bound_r": math.radians(float(r["bound_r_mdeg"]) / 1000),
                "bound_p": float(r["bound_p_um"]) / 1e6,
                "certified": r["certified"] == "true",
            }
            fh.write(partial_line(case.key, CaseResult(**res)))
    calls = _counting(monkeypatch)
    summary = run_batch(batch, out, resume=True, progress=False)
    assert summary.resumed == 2 and summary.computed == 4 and len(calls) == 4
    kept = {(dict(c.parameters)["l2"], dict(c.repeatability)["tilt"], c.scenario) for c in keep}
    assert not kept & set(calls)
    got = _read_csv(out)
    assert [r["scenario"] for r in got] == [r["scenario"] for r in rows]
    kept_index = {c.index for c in keep}
    for i, (a, b) in enumerate(zip(got, rows)):
        if i in kept_index:  # went through mdeg -> rad -> mdeg in this test
            for col in ("sigma_r_mdeg", "sigma_p_um", "bound_r_mdeg", "bound_p_um"):
                assert float(a[col]) == pytest.approx(float(b[col]), rel=1e-14)
            assert a["certified"] == b["certified"]
        else:
            assert a == b


def test_a_case_the_search_rejects_stops_the_batch_and_keeps_the_rest(tmp_path, monkeypatch, capsys):
    import kinsens.analysis.worstcase.search as ws
    from kinsens.core.errors import KinsensError

    real = ws.worst_case

    def picky(chain, active=None, **kw):
        if chain.parameters["l2"] == parse_quantity("6 cm", "length") and active == "tilt":
            raise KinsensError("no good")
        return real(chain, active=active, **kw)

    monkeypatch.setattr(ws, "worst_case", picky)
    path = _write(tmp_path, RESUME)
    assert cli.main(["batch", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"error: {path}: case 2 (PPPP-Rt-Rz, tilt, parameters.l2=6 cm, repeatability.tilt=50 urad): ")
    assert err.endswith("no good")
    assert not (tmp_path / "batch.csv").exists()
    assert len(partial_path(tmp_path / "batch.csv").read_text(encoding="utf-8").splitlines()) == 2


def _live_processes(field: int, value: int) -> set[int]:
    """Pids of the live processes whose ``/proc/PID/stat`` *field* (counted after the name:
    1 the parent, 2 the process group) is *value* (Linux /proc)."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[field]) == value and fields[0] != "Z":
                out.add(int(entry.name))
    return out


def _children(pid: int) -> set[int]:
    """Pids of the live child processes of *pid* (Linux /proc)."""
    return _live_processes(1, pid)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_killed_batch_with_workers_leaves_finished_cases_and_no_workers(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    l2 = ", ".join(f'"{30 + i} mm"' for i in range(10))
    tilt = ", ".join(f'"{50 + 10 * i} urad"' for i in range(8))
    text = f'[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["all-fine"]\n[runs.parameters]\nl2 = [{l2}]\n[runs.repeatability]\ntilt = [{tilt}]\n'
    path = _write(tmp_path, text)
    out = tmp_path / "batch.csv"
    partial = partial_path(out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinsens.cli", "batch", str(path), "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workers: set[int] = set()
    try:
        while proc.poll() is None and not (partial.exists() and partial.read_text(encoding="utf-8").count("\n") >= 1):
            workers |= _children(proc.pid)
            time.sleep(0.02)
        workers |= _children(proc.pid)
        assert proc.poll() is None, "the batch finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists()
    # pool workers notice that the batch process is gone and exit (liveness, generous wait)
    deadline = time.monotonic() + 60
    while any(Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[:1] for w in workers):
        assert time.monotonic() < deadline, "pool workers outlived the killed batch"
        time.sleep(0.1)
    finished = [json.loads(line) for line in partial.read_text(encoding="utf-8").splitlines() if line.endswith("}")]
    assert len(finished) >= 1
    batch = load_batch(path)
    summary = run_batch(batch, resume=True, progress=False)
    assert summary.resumed == len(finished) and summary.computed == len(batch.cases) - len(finished)
    assert not partial.exists()
    # the rows the killed workers finished are those of single worst_case calls
    by_key = {c.key: c for c in batch.cases}
    rows = _read_csv(out)
    assert len(rows) == len(batch.cases)
    base = load_chain("PPPP-Rt-Rz")
    for entry in finished:
        case = by_key[entry["key"]]
        w = _expected(base, case.scenario, dict(case.parameters), dict(case.repeatability))
        assert entry["result"] == {
            "sigma_r": w.sigma_r, "sigma_p": w.sigma_p, "bound_r": w.bound_r, "bound_p": w.bound_p,
            "certified": w.certified, "stopped_by": w.stopped_by,
        }  # fmt: skip
        assert float(rows[case.index]["sigma_p_um"]) == w.sigma_p * 1e6


# ---------------------------------------------------------------------------
# output formats, runs without scenarios (issue 15)


def test_batch_unknown_extension_lists_the_supported_ones(tmp_path, capsys):
    batch = tmp_path / "b.toml"
    batch.write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n')
    status, _, err = run(capsys, "batch", str(batch), "--out", str(tmp_path / "x.xlsx"))
    assert status == 2 and ".xlsx" in err and ".csv" in err and ".json" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.toml"]


def test_batch_run_without_scenarios_says_all(tmp_path, capsys):
    batch = tmp_path / "b.toml"
    batch.write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\n[runs.repeatability]\ntilt = ["1 urad"]\n')
    assert main(["batch", str(batch), "--out", str(tmp_path / "b.csv")]) == 0
    capsys.readouterr()
    header, row = (tmp_path / "b.csv").read_text().splitlines()
    assert header.split(",")[1] == "scenario" and row.split(",")[1] == "all"


# ---------------------------------------------------------------------------
# CSV cells that a spreadsheet would run are neutralised (issue 17)


def test_csv_cells_that_a_spreadsheet_would_run_are_neutralised():
    from kinsens.studies.batch import csv_cell

    for text in ("=HYPERLINK(\"http://x\")", "+1+2", "-2+3", "@SUM(A1)", "\tx", "\rx", "-5 cm"):
        assert csv_cell(text) == "'" + text
    for text, shown in (("-1.5", "-1.5"), ("+3", "+3"), ("-1e-3", "-1e-3"), ("6 cm", "6 cm"), ("PPPP-Rt-Rz", "PPPP-Rt-Rz")):
        assert csv_cell(text) == shown
    assert csv_cell(-1.5) == "-1.5" and csv_cell(None) == "" and csv_cell(True) == "true"


def fake_worst_case(chain, active=None, **kw):
    """A stand-in for worst_case in batch tests (importable by name)."""
    from types import SimpleNamespace

    return SimpleNamespace(sigma_r=1e-5, sigma_p=2e-6, bound_r=1e-5, bound_p=2e-6, certified=True)


def test_a_chain_file_named_like_a_formula_gives_a_quoted_cell(sandbox):
    import csv

    from kinsens.studies.batch import load_batch, run_batch

    name = '=HYPERLINK("example.invalid").toml'
    _chain(sandbox, name)
    (sandbox / "b.toml").write_text(f"[[runs]]\nchain = '{name}'\n[runs.parameters]\nl1 = [\"-5 cm\", \"5 cm\"]\n", encoding="utf-8")
    run_batch(load_batch(sandbox / "b.toml"), sandbox / "o.csv", progress=False, _evaluator="test_batch:fake_worst_case")
    rows = list(csv.reader((sandbox / "o.csv").read_text(encoding="utf-8").splitlines()))
    assert rows[1][0] == "'" + name and rows[2][0] == "'" + name
    assert rows[1][2] == "'-5 cm" and rows[2][2] == "5 cm"
    assert all(not cell.startswith(("=", "+", "@")) for row in rows for cell in row)
    assert float(rows[1][3]) == pytest.approx(math.degrees(1e-5) * 1000, rel=1e-15)


# ---------------------------------------------------------------------------
# progress files are validated, record by record (issue 17)


def test_progress_records_refuse_non_finite_numbers():
    from kinsens.studies.batch import CaseResult
    from kinsens.studies.batch.resume import partial_line

    with pytest.raises(ValueError):
        partial_line("k", CaseResult(**{"sigma_r": float("nan"), "sigma_p": 0.0, "bound_r": 0.0, "bound_p": 0.0, "certified": True}))


def _good_record(key: str) -> dict:
    return {"key": key, "result": {"sigma_r": 1e-5, "sigma_p": 2e-6, "bound_r": 1e-5, "bound_p": 2e-6, "certified": True}}


BAD_RECORDS = [
    ("deep nesting", "[" * 900 + "]" * 900, ""),
    ("very deep nesting", "[" * 200_000 + "]" * 200_000, "too large"),
    ("a long line", "[" * 1500 + "]" * 1500, "longer than"),
    ("0xff byte", b"\xff\n", "not UTF-8"),
    ("400-digit integer", lambda k: json.dumps(_good_record(k)).replace("1e-05", "9" * 400, 1), "not a finite number"),
    ("NaN", lambda k: json.dumps(_good_record(k)).replace("2e-06", "NaN", 1), "not JSON"),
    ("Infinity", lambda k: json.dumps(_good_record(k)).replace("2e-06", "Infinity", 1), "not JSON"),
    ("a string", lambda k: json.dumps(_good_record(k)).replace("2e-06", '"2e-06"', 1), "sigma_p is not a number"),
    ("true as a number", lambda k: json.dumps(_good_record(k)).replace("2e-06", "true", 1), "sigma_p is not a number"),
    ("negative", lambda k: json.dumps(_good_record(k)).replace("2e-06", "-2e-06", 1), ">= 0"),
    ("bound below its value", lambda k: json.dumps(_good_record(k)).replace('"bound_p": 2e-06', '"bound_p": 1e-06'), "bound is below"),
    ("certified a string", lambda k: json.dumps(_good_record(k)).replace("true", '"yes"'), "certified"),
    ("unknown case key", lambda k: json.dumps(_good_record("f" * 32)), "not in this batch"),
    ("missing key", lambda k: json.dumps({"result": _good_record(k)["result"]}), "expected"),
    ("extra result key", lambda k: json.dumps({"key": k, "result": {**_good_record(k)["result"], "x": 1}}), "exactly"),
    ("not an object", lambda k: "[1, 2]", "expected"),
]


@pytest.mark.parametrize("resume", [True, False], ids=["resume", "no-resume"])
@pytest.mark.parametrize("name,line,what", BAD_RECORDS, ids=[b[0] for b in BAD_RECORDS])
def test_a_bad_progress_file_stops_with_one_line_saying_how_to_recover(sandbox, run_cli, monkeypatch, name, line, what, resume):
    import kinsens.studies.batch as kb

    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt", "rotary"]\n', encoding="utf-8")
    batch = kb.load_batch(sandbox / "b.toml")
    key = batch.cases[0].key
    good = json.dumps(_good_record(batch.cases[1].key))
    data = line(key) if callable(line) else line
    raw = (good + "\n").encode() + (data if isinstance(data, bytes) else (data + "\n").encode())
    partial = sandbox / "b.csv.partial.jsonl"
    partial.write_bytes(raw)
    calls = []
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: calls.append(a) or [])
    with _Deadline(30):
        status, out, err = run_cli("batch", "b.toml", *(["--resume"] if resume else []))
    msg = _one_line(status, err, "progress file b.csv.partial.jsonl", what)
    assert "delete it" in msg
    assert calls == []
    assert partial.read_bytes() == raw  # left as it was, for the user to look at
    assert not (sandbox / "b.csv").exists()


def test_a_progress_file_that_is_a_fifo_or_a_link_to_dev_zero_is_refused(sandbox, run_cli, monkeypatch):
    import kinsens.studies.batch as kb

    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n', encoding="utf-8")
    partial = sandbox / "b.csv.partial.jsonl"
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: [])
    for make, what in ((lambda: os.mkfifo(partial), "FIFO"), (lambda: partial.symlink_to("/dev/zero"), "symbolic link")):
        make()
        with _Deadline(30):
            status, out, err = run_cli("batch", "b.toml", "--resume")
        _one_line(status, err, "progress file b.csv.partial.jsonl", what)
        assert not (sandbox / "b.csv").exists()
        partial.unlink()


def test_a_progress_file_too_large_for_its_batch_is_refused(sandbox, run_cli, monkeypatch):
    import kinsens.studies.batch as kb

    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n', encoding="utf-8")
    partial = sandbox / "b.csv.partial.jsonl"
    partial.write_bytes(b"\n" * (kb.PARTIAL_BYTES_PER_CASE + (1 << 16) + 1))
    monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda *a, **k: [])
    status, out, err = run_cli("batch", "b.toml", "--resume")
    _one_line(status, err, "progress file b.csv.partial.jsonl", "too large", "delete it")


def test_a_valid_progress_file_resumes_exactly(sandbox):
    import csv

    import kinsens.studies.batch as kb

    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt", "rotary"]\n', encoding="utf-8")
    batch = kb.load_batch(sandbox / "b.toml")
    rec = _good_record(batch.cases[1].key)
    rec["result"].update(sigma_p=3e-6, bound_p=3.5e-6, certified=False)
    (sandbox / "b.csv.partial.jsonl").write_text(json.dumps(rec) + "\n" + '{"key": "cut sh', encoding="utf-8")
    summary = kb.run_batch(batch, resume=True, progress=False, _evaluator="test_batch:fake_worst_case")
    assert summary.resumed == 1 and summary.computed == 1
    rows = list(csv.DictReader((sandbox / "b.csv").read_text(encoding="utf-8").splitlines()))
    assert float(rows[1]["sigma_p_um"]) == pytest.approx(3.0, rel=1e-15)
    assert rows[1]["certified"] == "false" and rows[0]["certified"] == "true"


# ---------------------------------------------------------------------------
# workers capped; two Ctrl-C on a batch with workers: no traceback, every process ends (issue 17)


@pytest.mark.parametrize("workers", ["10000", "99999999999999999999", "9" * 5000])
def test_too_many_workers_are_refused_in_one_short_line(sandbox, run_cli, workers):
    from kinsens.studies.batch import max_workers

    (sandbox / "b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n', encoding="utf-8")
    status, out, err = run_cli("batch", "b.toml", "--workers", workers)
    line = _one_line(status, err)
    assert len(line) < 300
    if len(workers) < 100:
        assert f"limit of {max_workers()}" in line
    assert max_workers() == max(1, min(64, 4 * (os.cpu_count() or 1)))
    assert sorted(p.name for p in sandbox.iterdir()) == ["b.toml"]


def _group_members(pgid: int) -> set[int]:
    """Pids of the live processes of the process group *pgid* (Linux /proc)."""
    return _live_processes(2, pgid)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_two_ctrl_c_end_a_batch_with_workers_cleanly(tmp_path):
    l2 = ", ".join(f'"{30 + i} mm"' for i in range(10))
    tilt = ", ".join(f'"{50 + 10 * i} urad"' for i in range(8))
    path = tmp_path / "b.toml"
    path.write_text(
        f'[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["all-fine"]\n[runs.parameters]\nl2 = [{l2}]\n[runs.repeatability]\ntilt = [{tilt}]\n',
        encoding="utf-8",
    )
    partial = tmp_path / "b.csv.partial.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinsens", "batch", str(path), "--workers", "2"],
        env=_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and not (partial.exists() and partial.read_text(encoding="utf-8").count("\n") >= 1):
            assert time.monotonic() < deadline, "the batch never started"
            time.sleep(0.02)
        assert proc.poll() is None, "the batch finished before it could be interrupted"
        assert len(_group_members(proc.pid)) >= 3  # the batch and its 2 workers
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole group
        time.sleep(0.05)
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "error: interrupted"
    deadline = time.monotonic() + 10
    while _group_members(proc.pid):
        assert time.monotonic() < deadline, f"processes left: {_group_members(proc.pid)}"
        time.sleep(0.05)
    assert not (tmp_path / "b.csv").exists()


# ---------------------------------------------------------------------------
# a million cases cost nothing before the first runs (issue 17)


MILLION = """
[[runs]]
chain = "PPPP-Rt-Rz"
scenarios = ["all-coarse", "all-fine", "linear-coarse", "linear-fine", "rotary"]
[runs.parameters]
l1 = [{l1}]
l2 = [{l2}]
[runs.repeatability]
tilt = [{tilt}]
"""


def test_a_million_case_batch_is_expanded_lazily(tmp_path, monkeypatch):
    import kinsens.studies.batch as kb

    text = MILLION.format(
        l1=", ".join(f'"{400 + i} mm"' for i in range(40)),
        l2=", ".join(f'"{30 + i} mm"' for i in range(50)),
        tilt=", ".join(f'"{50 + i} urad"' for i in range(100)),
    )
    path = tmp_path / "big.toml"
    path.write_text(text, encoding="utf-8")
    assert len(text) < 30_000
    tracemalloc.start()
    try:
        with _Deadline(120):
            batch = kb.load_batch(path)
            loaded = tracemalloc.get_traced_memory()[1]
            assert len(batch.cases) == 1_000_000
            # cases are made on demand, with the right values (scenarios outermost, last key fastest)
            last = batch.cases[-1]
            assert last.index == 999_999 and last.scenario == "rotary"
            assert last.written == {"parameters.l1": "439 mm", "parameters.l2": "79 mm", "repeatability.tilt": "149 urad"}
            k = 3 * 200_000 + 12 * 5_000 + 34 * 100 + 56
            case = batch.cases[k]
            assert case.index == k and case.scenario == "linear-fine"
            assert case.written == {"parameters.l1": "412 mm", "parameters.l2": "64 mm", "repeatability.tilt": "106 urad"}
            # run it: the first case fails at once; everything allocated before is bounded
            monkeypatch.setattr(kb.worker, "evaluate_chunk", lambda tasks, evaluator=None: [kb.Outcome(tasks[0].index, error="stop")])
            tracemalloc.reset_peak()
            with pytest.raises(KinsensError, match="case 0 .*stop"):
                kb.run_batch(batch, tmp_path / "o.csv", progress=False)
            running = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert loaded < 20 * 2**20, loaded
    assert running < 80 * 2**20, running  # flat result arrays: 34 bytes per case


def test_the_lazy_cases_equal_a_plain_expansion(tmp_path):
    import itertools

    import kinsens.studies.batch as kb

    path = tmp_path / "b.toml"
    path.write_text(
        '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt", "rotary"]\n[runs.parameters]\nl2 = ["4 cm", "6 cm", "8 cm"]\n'
        '[runs.repeatability]\ntilt = ["50 urad", "113 urad"]\n[[runs]]\nchain = "PPPP-Rz-Rt"\n',
        encoding="utf-8",
    )
    batch = kb.load_batch(path)
    expected = [("tilt", a, b) for a, b in itertools.product(["4 cm", "6 cm", "8 cm"], ["50 urad", "113 urad"])]
    expected += [("rotary", a, b) for a, b in itertools.product(["4 cm", "6 cm", "8 cm"], ["50 urad", "113 urad"])]
    got = [(c.scenario, c.written.get("parameters.l2"), c.written.get("repeatability.tilt")) for c in batch.cases]
    assert got[:12] == expected and got[12] == (None, None, None) and len(got) == 13
    assert [batch.cases[i] for i in range(13)] == list(batch.cases) == batch.cases[:]
    assert [c.index for c in batch.cases] == list(range(13))
    assert len({c.key for c in batch.cases}) == 13
    # every case is sent once
    sent = [t.index for chunk in kb.execution.chunks(batch, lambda i: False, 2) for t in chunk]
    assert sorted(sent) == list(range(13))


# ---------------------------------------------------------------------------
# the dask scheduler: bounded handshake, one line for every failure, nothing left behind (issue 17)


def _cli(tmp_path: Path, *argv: str, timeout: float = 60, env: dict[str, str] | None = None):
    """Run ``python -m kinsens ARGV`` in *tmp_path*; returns (status, stdout, stderr)."""
    proc = subprocess.run(
        [sys.executable, "-m", "kinsens", *argv],
        cwd=tmp_path,
        env=env or _env(tmp_path),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return proc.returncode, proc.stdout, proc.stderr


class _Peer:
    """A loopback TCP server for the test: silent (accepts, never answers) or sending garbage."""

    def __init__(self, garbage: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.garbage = garbage
        self.conns: list[socket.socket] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            self.conns.append(conn)
            if self.garbage is not None:
                try:
                    conn.sendall(self.garbage)
                except OSError:
                    pass

    def close(self):
        self.stop.set()
        self.thread.join(5)
        for c in self.conns:
            c.close()
        self.sock.close()


BATCH_TILT = '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n'


@pytest.mark.parametrize(
    "garbage,what",
    [(None, "no answer within 10 s"), (b"\xff" * 64 + b"not a dask frame" * 64, "cannot connect")],
    ids=["silent", "bogus-frames"],
)
def test_a_peer_that_is_not_a_scheduler_fails_in_bounded_time(tmp_path, garbage, what):
    pytest.importorskip("distributed")
    (tmp_path / "b.toml").write_text(BATCH_TILT, encoding="utf-8")
    peer = _Peer(garbage)
    try:
        t0 = time.monotonic()
        status, out, err = _cli(tmp_path, "batch", "b.toml", "--scheduler", peer.address, timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        peer.close()
    _one_line(status, err, f"dask scheduler at {peer.address}", what)
    assert elapsed < 25, elapsed  # 10 s for the handshake, plus start-up
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.toml", "kcache"]


@pytest.mark.parametrize(
    "address,what",
    [
        ("tls://127.0.0.1:8786", "only tcp://"),
        ("ucx://127.0.0.1:8786", "only tcp://"),
        ("tcp://:::", "tcp://HOST:PORT"),
        ("tcp://127.0.0.1:99999", "not in 1-65535"),
        ("127.0.0.1", "tcp://HOST:PORT"),
        ("tcp://127.0.0.1:8786/x", "tcp://HOST:PORT"),
        ("x" * 5000, "needs an address"),
    ],
)
def test_unsupported_or_malformed_scheduler_addresses_are_one_line(sandbox, run_cli, address, what):
    (sandbox / "b.toml").write_text(BATCH_TILT, encoding="utf-8")
    t0 = time.monotonic()
    status, out, err = run_cli("batch", "b.toml", "--scheduler", address)
    _one_line(status, err, what)
    assert time.monotonic() - t0 < 5
    assert sorted(p.name for p in sandbox.iterdir()) == ["b.toml"]


def test_a_malformed_address_leaves_nothing_behind(tmp_path):
    pytest.importorskip("distributed")
    (tmp_path / "b.toml").write_text(BATCH_TILT, encoding="utf-8")
    status, out, err = _cli(tmp_path, "batch", "b.toml", "--scheduler", "tls://127.0.0.1:1", timeout=60)
    _one_line(status, err, "only tcp://")  # exactly one line: no "Exception ignored in Client.__del__"


def slow_worst_case(chain, active=None, **kw):
    """fake_worst_case, a quarter of a second each (for the scheduler that dies mid-run)."""
    time.sleep(0.25)
    return fake_worst_case(chain, active)


_CLUSTER = """
import sys, time
from distributed import LocalCluster
cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                       host="127.0.0.1", scheduler_port=0, dashboard_address=None)
print(cluster.scheduler_address, flush=True)
time.sleep(600)
"""


_DRIVER = """
import sys
from kinsens.cli import _one_line
from kinsens.core.errors import KinsensError
from kinsens.studies.batch import load_batch, run_batch
try:
    run_batch(load_batch(sys.argv[1]), scheduler=sys.argv[2], progress=False, _evaluator="test_batch:slow_worst_case")
except KinsensError as exc:
    sys.stderr.write(f"error: {_one_line(str(exc))}\\n")
    sys.exit(2)
"""


def test_a_scheduler_that_dies_mid_run_is_one_line_and_the_finished_cases_are_kept(tmp_path):
    pytest.importorskip("distributed")
    l2 = ", ".join(f'"{30 + i} mm"' for i in range(40))
    (tmp_path / "b.toml").write_text(BATCH_TILT + f"[runs.parameters]\nl2 = [{l2}]\n", encoding="utf-8")
    env = _env(tmp_path)
    cluster = subprocess.Popen([sys.executable, "-c", _CLUSTER], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    driver = None
    try:
        address = cluster.stdout.readline().strip()
        assert address.startswith("tcp://127.0.0.1:"), address
        driver = subprocess.Popen(
            [sys.executable, "-c", _DRIVER, str(tmp_path / "b.toml"), address],
            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        partial = tmp_path / "b.csv.partial.jsonl"
        deadline = time.monotonic() + 60
        while not (partial.exists() and partial.read_text(encoding="utf-8").count("\n") >= 2):
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "no case finished on the cluster"
            time.sleep(0.05)
        cluster.kill()
        cluster.wait(10)
        out, err = driver.communicate(timeout=90)
    finally:
        for proc in (cluster, driver):
            if proc is not None and proc.poll() is None:
                proc.kill()
    lines = [line for line in err.splitlines() if line.strip()]
    assert driver.returncode == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "--resume" in lines[0] and "Traceback" not in err
    assert not (tmp_path / "b.csv").exists()
    assert (tmp_path / "b.csv.partial.jsonl").read_text(encoding="utf-8").count("\n") >= 2


def test_the_scheduler_probe_works_inside_a_running_event_loop():
    """As in a Jupyter kernel: the probe runs its own loop in a thread of its own."""
    pytest.importorskip("distributed")
    import asyncio

    import kinsens.studies.batch as kb

    for garbage, what in ((None, "no answer within 1 s"), (b"\xff" * 64, "cannot connect")):
        peer = _Peer(garbage)
        try:
            async def inside():
                kb.scheduler.probe(peer.address, 1.0)

            t0 = time.monotonic()
            with pytest.raises(UsageError, match=what) as info:
                asyncio.run(inside())
            assert "RuntimeError" not in str(info.value)
            assert time.monotonic() - t0 < 8
        finally:
            peer.close()
