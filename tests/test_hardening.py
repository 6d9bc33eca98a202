"""Hardening (issue 17): hostile expressions, the kernel cache, outputs, progress files,
schedulers, signals.

Each test is one defect of the red-team pass, kept fixed.  Where the defect was a
hang, the command runs in a subprocess with a timeout (or under ``signal.alarm``),
so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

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

import numpy as np
import pytest
from conftest import _chain, _Deadline, _env, _one_line, dumps, valid_chain_data

import kinsens
from kinsens.core.errors import ChainError, KinsensError, UsageError
from kinsens.model.chain import load_chain, parse_chain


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


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() or p.is_symlink())


# ---------------------------------------------------------------------------
# 2. abs via (x**2)**(1/2): refused at load, on every command


@pytest.mark.parametrize(
    "argv",
    [
        ["derive", "c.toml"],
        ["sigma", "c.toml"],
        ["sigma", "c.toml", "--json"],
        ["mc", "c.toml", "--samples", "10"],
        ["plot", "c.toml", "--out", "p.png"],
        ["batch", "b.toml"],
    ],
    ids=lambda a: "-".join(a[:2]),
)
# (dimensionally consistent, so that the absolute value is what is refused)
@pytest.mark.parametrize("theta", ["(theta_t**2)**(1/2)", "(theta_t**2)**(3/2)/(1 rad)**2", "pi/2 + (l1**2)**(1/2)*theta_t/(1 m)"])
def test_absolute_value_is_refused_at_load(sandbox, run_cli, argv, theta):
    _chain(sandbox, tilt__theta=theta)
    (sandbox / "b.toml").write_text('[[runs]]\nchain = "c.toml"\n', encoding="utf-8")
    before = _files(sandbox)
    status, out, err = run_cli(*argv)
    _one_line(status, err, "c.toml: stages[1] (tilt).theta: ", "absolute value")
    assert _files(sandbox) == before  # no PNG, no batch output, no empty progress file


# ---------------------------------------------------------------------------
# 3. Jacobian entries proven finite over the travel; JSON never holds NaN/Infinity


@pytest.mark.parametrize(
    "low,where",
    [("0 mm", "d_x = 0.0"), ("1e-300 m", "d_x = 1e-300")],
)
def test_a_derivative_that_is_infinite_in_the_travel_is_refused(sandbox, run_cli, low, where):
    path = _chain(sandbox, x__d="d_x**(1/2) * (1 m)**(1/2)", x__range=[low, "100 mm"])
    for argv in (["sigma", str(path)], ["sigma", str(path), "--json"], ["mc", str(path), "--samples", "10"]):
        status, out, err = run_cli(*argv)
        _one_line(status, err, "stages[0] (x).d: ", "derivative", where)
        assert out == ""


def test_a_pole_of_the_derivative_between_the_sample_points_is_found(sandbox):
    # |d_x - 0.03| written as the root of a square sympy does not recognise: the entry is
    # finite everywhere, its slope is +-1 at the three sampled points (1 mm, 50.5 mm,
    # 100 mm) but undefined at 30 mm; only the interval enclosure of the slope sees it
    path = _chain(sandbox, x__d="(d_x**2 - 6 cm*d_x + (3 cm)**2)**(1/2)", x__range=["1 mm", "100 mm"])
    with pytest.raises(ChainError, match=r"stages\[0\] \(x\)\.d: its derivative .* not provably finite .*over the travel"):
        load_chain(path)
    # the same entry over a travel that stays on one side of the kink is accepted
    load_chain(_chain(sandbox, "ok.toml", x__d="(d_x**2 - 6 cm*d_x + (3 cm)**2)**(1/2)", x__range=["40 mm", "100 mm"]))


def _brute_sigma_p(chain, d_values, t_values):
    """Largest ||J_v diag(rho) s|| over a grid and the 4 sign vectors; J_v by complex step of the rows."""
    from conftest import forward, row_functions

    funcs = row_functions(chain)
    rho = np.array(chain.rho())
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    best = 0.0
    h = 1e-20
    for d in d_values:
        for t in t_values:
            cols = []
            for i in range(2):
                q = np.array([d, t], dtype=complex)
                q[i] += 1j * h
                cols.append(forward(chain, q, funcs=funcs)[:3, 3].imag / h)
            Jv = np.array(cols).T
            best = max(best, float(np.max(np.linalg.norm((Jv * rho) @ signs.T, axis=0))))
    return best


def test_a_finite_derivative_gives_valid_json(sandbox, run_cli):
    path = _chain(sandbox, x__d="d_x**(1/2) * (1 m)**(1/2)", x__range=["1 mm", "100 mm"])
    status, out, err = run_cli("sigma", str(path), "--json")
    assert status == 0, err

    def refuse(name):
        raise AssertionError(f"{name} in JSON")

    doc = json.loads(out, parse_constant=refuse)
    assert doc["certified"] is True
    # the slope 1/(2 sqrt(d_x)) is largest at the low end: a grid there and over the tilt
    chain = load_chain(path)
    grid = _brute_sigma_p(chain, [1e-3, 2e-3, 5e-2], np.radians(np.linspace(-45, 45, 361)))
    assert grid * (1 - 1e-9) <= doc["sigma_p_um"] * 1e-6 <= grid * (1 + 1e-4)


def test_json_writer_refuses_non_finite_numbers():
    from kinsens.cli import json_text

    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(KinsensError, match="not finite"):
            json_text({"sigma_p_um": bad})
    assert json.loads(json_text({"x": 1.5})) == {"x": 1.5}


def test_progress_records_refuse_non_finite_numbers():
    from kinsens.studies.batch import CaseResult
    from kinsens.studies.batch.resume import partial_line

    with pytest.raises(ValueError):
        partial_line("k", CaseResult(**{"sigma_r": float("nan"), "sigma_p": 0.0, "bound_r": 0.0, "bound_p": 0.0, "certified": True}))
# ---------------------------------------------------------------------------
# 4. the kernel cache runs exactly the bytes it checked, from a folder only the user can write


# ---------------------------------------------------------------------------
# 5. outputs that exist and are not regular files, or inside the package, are refused


def test_generate_over_a_file_that_is_not_utf8_replaces_it(sandbox, run_cli):
    gen = sandbox / "gen"
    gen.mkdir()
    (gen / "pppp_rt_rz.py").write_bytes(b"\xff\xfe garbage")
    status, out, err = run_cli("generate", "PPPP-Rt-Rz", "--out", "gen")
    assert status == 0, err
    assert (gen / "pppp_rt_rz.py").read_text(encoding="utf-8").startswith("# Generated by kinsens")


# ---------------------------------------------------------------------------
# 6. CSV injection guard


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
    run_batch(load_batch(sandbox / "b.toml"), sandbox / "o.csv", progress=False, _evaluator="test_hardening:fake_worst_case")
    rows = list(csv.reader((sandbox / "o.csv").read_text(encoding="utf-8").splitlines()))
    assert rows[1][0] == "'" + name and rows[2][0] == "'" + name
    assert rows[1][2] == "'-5 cm" and rows[2][2] == "5 cm"
    assert all(not cell.startswith(("=", "+", "@")) for row in rows for cell in row)
    assert float(rows[1][3]) == pytest.approx(math.degrees(1e-5) * 1000, rel=1e-15)


# ---------------------------------------------------------------------------
# 7. messages name the user's files and are cut


def test_an_unknown_key_of_half_a_million_characters_gives_a_short_line(sandbox, run_cli):
    key = "k" * 500_000
    data = valid_chain_data()
    text = dumps(data) + f'\n[x]\n{key} = 1\n'
    (sandbox / "c.toml").write_text(text.replace("[x]\n", ""), encoding="utf-8")
    status, out, err = run_cli("derive", "c.toml")
    line = _one_line(status, err, "c.toml: ")
    assert len(line) < 1100
    assert "..." in line


# ---------------------------------------------------------------------------
# 8. progress files are validated, record by record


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
    summary = kb.run_batch(batch, resume=True, progress=False, _evaluator="test_hardening:fake_worst_case")
    assert summary.resumed == 1 and summary.computed == 1
    rows = list(csv.DictReader((sandbox / "b.csv").read_text(encoding="utf-8").splitlines()))
    assert float(rows[1]["sigma_p_um"]) == pytest.approx(3.0, rel=1e-15)
    assert rows[1]["certified"] == "false" and rows[0]["certified"] == "true"


# ---------------------------------------------------------------------------
# 9. workers capped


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


# ---------------------------------------------------------------------------
# 10. two Ctrl-C on a batch with workers: no traceback, every process ends


def _group_members(pgid: int) -> set[int]:
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                out.add(int(entry.name))
    return out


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
# 11. a million cases cost nothing before the first runs; mc --samples is capped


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


@pytest.mark.parametrize("samples", ["10000001", "99999999999999999999999"])
def test_mc_samples_are_capped(sandbox, run_cli, samples):
    from kinsens.analysis.montecarlo import MAX_SAMPLES

    status, out, err = run_cli("mc", "PPPP-Rt-Rz", "--samples", samples)
    _one_line(status, err, f"limit of {MAX_SAMPLES}")
    assert MAX_SAMPLES == 10_000_000


# ---------------------------------------------------------------------------
# 12. the dask scheduler: bounded handshake, one line for every failure, nothing left behind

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
    run_batch(load_batch(sys.argv[1]), scheduler=sys.argv[2], progress=False, _evaluator="test_hardening:slow_worst_case")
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


# ---------------------------------------------------------------------------
# 13. file types checked before reading; odd files are one line, exit 2


def test_a_4001_digit_integer_in_base_rotation_is_one_line(sandbox, run_cli):
    data = valid_chain_data()
    data["base_rotation"] = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    text = dumps(data).replace("[1, 0, 0]", "[" + "9" * 4001 + ", 0, 0]", 1)
    (sandbox / "c.toml").write_text(text, encoding="utf-8")
    status, out, err = run_cli("derive", "c.toml")
    _one_line(status, err, "c.toml: base_rotation[0][0]: ", "[-1, 1]")


# ---------------------------------------------------------------------------
# 14. look-alike names, tiny numbers, a byte-order mark


@pytest.mark.parametrize("text", ["\u2113" + "1", "\U0001d425" + "1", "\uff4c" + "1", "\uff50\uff49", "l1 + \u03c0"])
def test_look_alike_identifiers_are_refused(text):
    from kinsens.model.expr import parse_expression

    with pytest.raises(ChainError, match="ASCII|unknown name"):
        parse_expression(text, ["l1"], file="f.toml", where="stages[0].a")
    if text != "l1 + \u03c0":
        with pytest.raises(ChainError, match=r"is not plain ASCII \(character .*U\+"):
            parse_expression(text, ["l1"], file="f.toml", where="stages[0].a")


def test_look_alikes_in_a_chain_file_on_the_command_line(sandbox, run_cli):
    _chain(sandbox, tilt__a="\uff4c" + "1")
    status, out, err = run_cli("sigma", "c.toml")
    _one_line(status, err, "c.toml: stages[1] (tilt).a: ", "not plain ASCII")


@pytest.mark.parametrize("text", ["1e-300", "(1/1e12)**4", "l1*1e-41", "1e-300 + l1"])
def test_tiny_numbers_are_called_too_small(text):
    from kinsens.model.expr import parse_expression

    with pytest.raises(ChainError, match="too small") as info:
        parse_expression(text, ["l1"])
    assert "too large" not in str(info.value)


def test_a_utf8_byte_order_mark_is_accepted(sandbox, run_cli):
    text = dumps(valid_chain_data())
    (sandbox / "plain.toml").write_text(text, encoding="utf-8")
    (sandbox / "bom.toml").write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert load_chain(sandbox / "bom.toml").content_hash() == load_chain(sandbox / "plain.toml").content_hash()
    assert parse_chain("\ufeff" + text).content_hash() == load_chain(sandbox / "plain.toml").content_hash()
    status, out, err = run_cli("derive", "bom.toml")
    assert status == 0, err
    (sandbox / "b.toml").write_bytes(b"\xef\xbb\xbf" + b'[[runs]]\nchain = "bom.toml"\n')
    from kinsens.studies.batch import load_batch

    assert len(load_batch(sandbox / "b.toml").cases) == 1


# ---------------------------------------------------------------------------
# 15. the Python API takes real finite float arrays only


BAD_ARRAYS = [
    ("NaN", lambda q: np.where(np.arange(q.size).reshape(q.shape) == 1, np.nan, q), "finite"),
    ("inf", lambda q: q + np.inf, "finite"),
    ("complex", lambda q: q + 1e-3j, "complex"),
    ("datetime64", lambda q: np.zeros(q.shape, dtype="datetime64[s]"), "dates"),
    ("timedelta64", lambda q: np.zeros(q.shape, dtype="timedelta64[s]"), "time spans"),
    ("string", lambda q: q.astype(str), "strings"),
    ("bool", lambda q: q > 0, "booleans"),
    ("object", lambda q: q.astype(object), "objects"),
]


@pytest.mark.parametrize("name,make,what", BAD_ARRAYS, ids=[b[0] for b in BAD_ARRAYS])
def test_the_api_refuses_arrays_that_are_not_real_finite_numbers(name, make, what):
    chain = load_chain("PPPP-Rt-Rz")
    q = np.tile(np.array([0.01, 0.02, 0.0, 0.01, 0.1, 0.2]), (4, 1))
    bad = make(q)
    for call in (
        lambda: kinsens.sigma(chain, bad),
        lambda: kinsens.sigma(chain, bad[0]),
        lambda: kinsens.sigma(chain, dict(zip(chain.variables, bad.T))),
        lambda: kinsens.jacobian(chain, bad),
        lambda: __import__("kinsens.codegen.kernels", fromlist=["load"]).load(chain).position(bad),
        lambda: __import__("kinsens.analysis.sensitivity", fromlist=["x"]).sigma_from_jacobian(
            make(np.ones((2, 6, 6))), np.ones(6)
        ),
    ):
        with pytest.raises(ValueError, match=what):
            call()


def test_nan_is_refused_also_beyond_the_fused_kernel():
    from kinsens.codegen import kernels

    chain = load_chain("PPPP-Rt-Rz")
    assert kernels.load(chain).SIGMA_ENUMERATED < chain.n  # more moving columns than the fused sigma enumerates
    q = np.zeros((3, chain.n))
    q[1, 4] = np.nan  # it gave sigma 0 for that row
    with pytest.raises(UsageError, match="NaN"):
        kinsens.sigma(chain, q, "all-fine")


@pytest.mark.parametrize("value,what", [("abc", "real number"), (float("inf"), "finite"), (float("nan"), "finite"),
                                        (1 + 2j, "real number"), (True, "real number"), (None, "real number")])
def test_bad_parameter_values_are_clear_errors(value, what):
    chain = load_chain("PPPP-Rt-Rz")
    q = np.zeros(6)
    with pytest.raises(ValueError, match=f"parameter 'l1'.*{what}"):
        kinsens.sigma(chain, q, params={"l1": value})
    from kinsens.codegen import kernels

    with pytest.raises(ValueError, match=f"parameter 'l1'.*{what}"):
        kernels.load(chain).jacobian(q, {"l1": value})
    with pytest.raises(ValueError, match="unknown parameter 'l9'"):
        kernels.load(chain).jacobian(q, {"l9": 0.1})
    # good values still work, as numbers of any real kind
    assert kinsens.sigma(chain, q, params={"l1": np.float32(0.45)}) == kinsens.sigma(chain, q, params={"l1": 0.45})


def test_mc_refuses_bad_counts(sandbox):
    from kinsens.analysis.montecarlo import monte_carlo

    chain = load_chain("PPPP-Rt-Rz")
    for kwargs, what in (({"samples": True}, "integer"), ({"samples": 1.5}, "integer"),
                         ({"vertex_fraction": float("nan")}, "vertex fraction"), ({"seed": -1}, "seed")):
        with pytest.raises(UsageError, match=what):
            monte_carlo(chain, "tilt", **kwargs)


# ---------------------------------------------------------------------------
# 16. mc: the rounding allowance grows with the joint values


BIG_ROTATION = """
name = "big-rotation"
parameters = { l1 = "10 cm" }
[[stages]]
name = "x"
joint = "prismatic"
variable = "d_x"
a = "0"
alpha = "pi/2"
d = "d_x"
theta = "0"
range = ["0 mm", "100 mm"]
repeatability = "1 um"
[[stages]]
name = "tilt"
joint = "revolute"
variable = "theta_t"
a = "l1"
alpha = "0"
d = "0"
theta = "pi/2 + theta_t"
range = ["99990 rad", "100000 rad"]
repeatability = "100 urad"
[[stages]]
name = "rot"
joint = "revolute"
variable = "theta_z"
a = "l1"
alpha = "pi/3"
d = "0"
theta = "theta_z"
range = ["-99990 rad", "-99900 rad"]
repeatability = "100 urad"
"""


def test_mc_has_no_false_alarm_for_a_revolute_range_near_1e5_rad(sandbox, run_cli):
    from kinsens.analysis.montecarlo import rounding_allowance
    from kinsens.codegen import kernels

    (sandbox / "big.toml").write_text(BIG_ROTATION, encoding="utf-8")
    chain = load_chain(sandbox / "big.toml")
    for seed in ("0", "1", "2"):
        status, out, err = run_cli("mc", "big.toml", "--samples", "5000", "--workspace", "--seed", seed)
        assert status == 0, out + err
        assert "within the linear worst case" in out
    # the rounding an independent measurement sees: the same error box applied at q and at
    # q shifted by 2 pi (the same pose) differs by about eps |q| per joint
    k = kernels.load(chain)
    rng = np.random.default_rng(0)
    q = np.array([0.05, 99_995.0, -99_950.0])
    E = rng.uniform(-1, 1, size=(2000, 3)) * np.array(chain.rho())
    shift = np.array([0.0, 2 * np.pi, 2 * np.pi])
    d0 = k.position(q + E)
    d1 = k.position(q + shift + E)
    measured = float(np.max(np.linalg.norm(d1 - d0, axis=-1)))
    r, p = rounding_allowance(k, q[None], np.array(chain.rho()), dict(chain.parameters))
    assert measured > 64 * np.finfo(float).eps * 1.1  # the old fixed allowance is too small for it
    assert measured <= 2 * float(p[0])  # both poses are rounded: twice the allowance covers them
    assert float(r[0]) > 1e5 * np.finfo(float).eps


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
