"""Batch runs (issue 6): parsing and validation, sweeps, workers, dask, resume."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import pytest

from kinsens import cli, load_chain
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


def _children(pid: int) -> set[int]:
    """Pids of the live child processes of *pid* (Linux /proc)."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.add(int(entry.name))
    return out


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
