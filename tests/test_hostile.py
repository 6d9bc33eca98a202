"""Hostile and malformed input on the command line (issue 7).

Every command that reads a chain file, given a malformed or hostile one,
prints exactly one line ``error: <file>: <where>: <what>`` on stderr, exits
with status 2, shows no traceback and writes nothing: no generated module in
``--out``, no kernel in the cache, no PNG, nothing in the working folder.
"""

from __future__ import annotations

import ast
import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    BAD_CHAIN_CASES,
    build,
    complex_step_jacobian,
    dumps,
    valid_chain_data,
)

#: command -> argv after the chain file (paths relative to the working folder)
COMMANDS = {
    "derive": ["derive", "{file}"],
    "generate": ["generate", "{file}", "--out", "out"],
    "sigma": ["sigma", "{file}"],
    "mc": ["mc", "{file}", "--samples", "100"],
    "plot": ["plot", "{file}", "--out", "out/plot.png"],
}


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working folder and an empty kernel cache; returns a function listing what was written."""
    work = tmp_path / "work"
    cache = tmp_path / "cache"
    work.mkdir()
    cache.mkdir()
    (work / "out").mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("KINSENS_CACHE", str(cache))
    monkeypatch.setenv("MPLBACKEND", "Agg")

    def written(*inputs: str) -> list[str]:
        found = [str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file()]
        return sorted(f for f in found if Path(f).name not in inputs)

    return written


def expect_one_error_line(status, out, err, file: str, where: str | None, what: str | None):
    assert status == 2, (status, out, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    prefix = f"error: {file}: " + (f"{where}: " if where else "")
    assert line.startswith(prefix), line
    if what:
        assert what in line, line
    assert "Traceback" not in err and "Traceback" not in out


def _bad_file(case) -> str:
    name, mutate, _, _ = case
    data = copy.deepcopy(valid_chain_data())
    mutate(data)
    return dumps(data)


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("case", BAD_CHAIN_CASES, ids=[c[0] for c in BAD_CHAIN_CASES])
def test_bad_chain_file(case, command, run_cli, sandbox):
    name, _, where, what = case
    Path("bad.toml").write_text(_bad_file(case), encoding="utf-8")
    argv = [a.format(file="bad.toml") for a in COMMANDS[command]]
    status, out, err = run_cli(*argv)
    expect_one_error_line(status, out, err, "bad.toml", where, what)
    assert sandbox("bad.toml") == []


RAW_FILES = {
    "empty": ("", None, "empty chain file"),
    "blank": ("\n\n  \n", None, "empty chain file"),
    "invalid-toml": ("name = \n[[stages]\n", None, "invalid TOML"),
    "binary": ("\x00\x01\x02", None, "invalid TOML"),
    "deep-arrays": ("name = " + "[" * 200_000, None, "invalid TOML"),
    "deep-tables": ("name = " + "{a = " * 100_000, None, "invalid TOML"),
    "huge-integer": ("name = " + "9" * 100_000, None, "invalid TOML"),
    "wrong-type-stages": ('name = "x"\nstages = "all of them"\n', "stages", "expected an array of tables"),
    "array-of-arrays": ('name = "x"\nstages = [[1, 2], [3]]\n', "stages[0]", "expected a table"),
    "stages-table": ('name = "x"\n[stages]\nname = "s"\n', "stages", "got a table"),
    "date-name": ("name = 1979-05-27\n", "name", "expected a string"),
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("key", list(RAW_FILES))
def test_raw_malformed_files(key, command, run_cli, sandbox):
    text, where, what = RAW_FILES[key]
    Path("bad.toml").write_text(text, encoding="utf-8")
    argv = [a.format(file="bad.toml") for a in COMMANDS[command]]
    status, out, err = run_cli(*argv)
    expect_one_error_line(status, out, err, "bad.toml", where, what)
    assert sandbox("bad.toml") == []


@pytest.mark.parametrize("command", ["derive", "generate", "sigma", "mc", "plot"])
def test_missing_file_and_directory(command, run_cli, sandbox):
    for target, what in (("nope.toml", "no such chain file"), ("out", "is a directory")):
        argv = [a.format(file=target) for a in COMMANDS[command]]
        status, out, err = run_cli(*argv)
        expect_one_error_line(status, out, err, target, None, what)
    assert sandbox() == []


def test_not_utf8_and_too_big(run_cli, sandbox):
    Path("latin.toml").write_bytes(b"name = '\xe9'\n")
    expect_one_error_line(*run_cli("derive", "latin.toml"), "latin.toml", None, "not UTF-8")
    Path("big.toml").write_bytes(b"# " + b"x" * (1 << 21))
    expect_one_error_line(*run_cli("generate", "big.toml", "--out", "out"), "big.toml", None, "larger than")
    assert sandbox("latin.toml", "big.toml") == []


def test_the_sandbox_sees_writes(run_cli, sandbox):
    """Positive control: a good file does produce a module, so the emptiness checks can fail."""
    Path("good.toml").write_text(dumps(valid_chain_data()))
    status, out, err = run_cli("generate", "good.toml", "--out", "out")
    assert status == 0, err
    assert sandbox("good.toml") == ["work/out/two_stage.py"]


def test_generate_writes_nothing_when_one_of_several_files_is_bad(run_cli, sandbox):
    Path("good.toml").write_text(dumps(valid_chain_data()))
    data = valid_chain_data()
    data["stages"][1]["repeatability"] = "-3 urad"
    Path("bad.toml").write_text(dumps(data))
    status, out, err = run_cli("generate", "good.toml", "bad.toml", "--out", "out")
    expect_one_error_line(status, out, err, "bad.toml", "stages[1] (tilt).repeatability", "must be positive")
    assert sandbox("good.toml", "bad.toml") == []


def test_unknown_scenario_and_stage_on_the_command_line(run_cli, sandbox):
    Path("good.toml").write_text(dumps(valid_chain_data()))
    for argv in (
        ["sigma", "good.toml", "--scenario", "nope"],
        ["sigma", "good.toml", "--active", "x,zz"],
        ["mc", "good.toml", "--scenario", "nope", "--samples", "10"],
        ["plot", "good.toml", "--scenario", "nope", "--out", "out/p.png"],
    ):
        status, out, err = run_cli(*argv)
        assert status == 2, (argv, err)
        assert len(err.splitlines()) == 1 and err.startswith("error: "), err
        assert "nope" in err or "zz" in err
    assert not Path("out/p.png").exists()


# ---------------------------------------------------------------------------
# in a real process: no traceback, bounded time


def _run(*argv: str, cwd: Path, env_cache: Path, timeout: float = 120):
    env = dict(os.environ, KINSENS_CACHE=str(env_cache), MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "kinsens.cli", *argv], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "text, where",
    [
        ("name = " + "[" * 500_000, None),
        ("x = 1\n" * 10 + "name = " + "{a=" * 200_000, None),
        (None, "stages[1] (tilt).a"),  # a 10^6-character expression
        ('name = "a\\nimport os"\n', "name"),
        ("syntax-warning", "stages[1] (tilt).a"),  # "1if 1 else 0": Python warns on stderr unless silenced
    ],
    ids=["deep-arrays", "deep-tables", "million-char-expression", "newline-name", "syntax-warning"],
)
def test_subprocess_no_traceback(text, where, tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    if text is None:
        data = valid_chain_data()
        data["stages"][1]["a"] = "(" * 500_000 + "1" + ")" * 499_000
        text = dumps(data)
    elif text == "syntax-warning":
        data = valid_chain_data()
        data["stages"][1]["a"] = "1if 1 else 0"
        text = dumps(data)
    (tmp_path / "bad.toml").write_text(text)
    # one real process per case (each costs an interpreter start); the in-process tests cover every command
    argv = ["generate", "bad.toml", "--out", "out"] if len(text) % 2 else ["derive", "bad.toml"]
    for argv in (argv,):
        proc = _run(*argv, cwd=tmp_path, env_cache=cache)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
        lines = proc.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: bad.toml: " + (f"{where}: " if where else "")), lines
    assert not (tmp_path / "out").exists() and list(cache.iterdir()) == []


def test_console_script_usage_errors(tmp_path):
    proc = _run("sigma", cwd=tmp_path, env_cache=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and proc.stderr.startswith("error: ")


# ---------------------------------------------------------------------------
# valid but awkward names never break generated code


def test_names_that_shadow_kernel_locals(tmp_path, monkeypatch):
    """Variables and parameters named like the kernel's own locals still give correct kernels."""
    monkeypatch.setenv("KINSENS_CACHE", str(tmp_path / "cache"))
    from kinsens.codegen import kernels

    names = ["Q", "params", "out", "np", "rho", "N"]
    rows = []
    for i, v in enumerate(names):
        revolute = i % 2 == 1
        rows.append(dict(
            name=["position", "jacobian", "sigma", "self", "float", "print"][i],
            joint="revolute" if revolute else "prismatic", variable=v,
            a="math", alpha="pi/3" if i % 3 else "pi/2",
            d="0" if revolute else f"{v} + len", theta=f"{v} - 1/5" if revolute else "pi/4",
            range=["-1 rad", "1 rad"] if revolute else ["-1 mm", "1 mm"],
            repeatability="10 urad" if revolute else "1 um",
        ))
    chain = build(rows, parameters={"math": "5 cm", "len": "2 cm"})
    kernel = kernels.load(chain)
    rng = np.random.default_rng(3)
    Q = rng.uniform(-0.5, 0.5, size=(3, chain.n)) * 1e-3
    J = kernel.jacobian(Q)
    for q, j in zip(Q, J):
        np.testing.assert_allclose(j, complex_step_jacobian(chain, q), rtol=1e-10, atol=1e-13)


# ---------------------------------------------------------------------------
# batch files (a few hostile cases; helper "batch" owns the full coverage)

BAD_BATCH = {
    "unknown-chain": ('[[runs]]\nchain = "NOPE-1"\nscenarios = ["tilt"]\n', "runs[0].chain", "no such chain file"),
    "unknown-scenario": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["nope"]\n', "runs[0].scenarios", "nope"),
    "bad-sweep-unit": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n[runs.parameters]\nl2 = ["4 deg"]\n',
                       "runs[0].parameters.l2", "not a length"),
    "bad-sweep-nan": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n[runs.repeatability]\ntilt = ["nan urad"]\n',
                      "runs[0].repeatability.tilt", None),
    "bad-sweep-negative": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n[runs.repeatability]\n'
                           'tilt = ["-5 urad"]\n', "runs[0].repeatability.tilt", None),
    "unknown-stage": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n[runs.repeatability]\nwobble = ["5 urad"]\n',
                      "runs[0].repeatability.wobble", None),
    "unknown-parameter": ('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n[runs.parameters]\nl9 = ["5 cm"]\n',
                          "runs[0].parameters.l9", None),
    "invalid-toml": ("[[runs]\n", None, "invalid TOML"),
    "empty": ("", None, None),
    "deep-arrays": ("runs = " + "[" * 200_000, None, None),
    "bad-chain-file": ('[[runs]]\nchain = "bad.toml"\nscenarios = ["tilt-only"]\n', "runs[0].chain",
                       "bad.toml: stages[0] (x).repeatability: must be positive"),
}


@pytest.mark.parametrize("key", list(BAD_BATCH))
def test_bad_batch_file(key, run_cli, sandbox):
    text, where, what = BAD_BATCH[key]
    data = valid_chain_data()
    data["stages"][0]["repeatability"] = "0 um"
    Path("bad.toml").write_text(dumps(data))
    Path("batch.toml").write_text(text)
    status, out, err = run_cli("batch", "batch.toml", "--out", "out/results.csv")
    expect_one_error_line(status, out, err, "batch.toml", where, what)
    assert sandbox("bad.toml", "batch.toml") == []


# ---------------------------------------------------------------------------
# bad arguments and unwritable outputs: one line, exit 2, no traceback


@pytest.mark.parametrize(
    "argv, what",
    [
        (["mc", "PPPP-Rt-Rz", "--seed", "-1", "--samples", "10"], "--seed"),
        (["mc", "PPPP-Rt-Rz", "--samples", "0"], "--samples"),
        (["generate", "PPPP-Rt-Rz", "--out", "a-file"], "a-file"),
        (["generate", "PPPP-Rt-Rz", "--out", "a-file/sub"], "a-file"),
        (["plot", "PPPP-Rt-Rz", "--out", "a-file/p.png"], "a-file"),
        (["plot", "PPPP-Rt-Rz", "--out", "p.txt"], ".png"),
        (["sigma", "PPPP-Rt-Rz", "--active", ",,"], "--active"),
        (["derive", "PPPP-Rt-Rz", "--latex", "--json"], "--json"),
        (["sigma"], "CHAIN"),
    ],
)
def test_bad_arguments(argv, what, run_cli, sandbox):
    Path("a-file").write_text("not a folder\n")
    status, out, err = run_cli(*argv)
    assert status == 2, (status, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and what in lines[0], err
    assert "Traceback" not in err
    assert sandbox("a-file") == []


def test_chain_file_path_with_code_in_its_name(run_cli, sandbox):
    """A path is data: a newline and code in a chain file's name never reach the generated source."""
    name = 'x\nimport os; open("INJECTED", "w")\n.toml'
    Path(name).write_text(dumps(valid_chain_data()))
    status, out, err = run_cli("generate", name, "--out", "out")
    assert status == 0, err
    module = Path("out/two_stage.py")
    tree = ast.parse(module.read_text())
    assert not [n for n in ast.walk(tree) if type(n).__name__ in ("Import", "ImportFrom") and
                any(a.name == "os" for a in n.names)]
    import importlib.util

    spec = importlib.util.spec_from_file_location("two_stage_injection_check", module)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
    assert not Path("INJECTED").exists()



def test_long_general_chain_is_composed_in_bounded_time(run_cli, sandbox):
    """64 stages with general twists: the closed form would explode; it is kept composed, in bounded time."""
    import time

    rows = [dict(name=f"s{i}", joint="revolute", variable=f"q{i}", a="1/10", alpha="pi/3", d="1/10",
                 theta=f"q{i} + 1", range=["0 rad", "1 rad"], repeatability="1 urad") for i in range(64)]
    Path("long.toml").write_text(dumps({"name": "long", "stages": rows}))
    t0 = time.perf_counter()
    status, out, err = run_cli("derive", "long.toml")
    assert status == 0 and err == "" and "structured (composed) form" in out
    status, out, err = run_cli("generate", "long.toml", "--out", "out")
    assert status == 0, err
    assert time.perf_counter() - t0 < 60
    assert sandbox("long.toml") == ["work/out/long.py"]
    assert "# kernel-form: composed" in Path("out/long.py").read_text()


# ---------------------------------------------------------------------------
# issue 32: one output-path rule for every command

_URDF = str(Path(__file__).parent / "data" / "xyz_goniometer.urdf")
_BATCH = '[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n'

#: command -> argv writing OUT (a file) or, for generate, into the folder OUT
OUTPUT_COMMANDS = {
    "dh": (["dh", "PPPP-Rt-Rz", "--out", "{out}.toml"], ".toml"),
    "import-urdf": (["import-urdf", _URDF, "--tip", "sample", "--out", "{out}.toml"], ".toml"),
    "draw": (["draw", "PPPP-Rt-Rz", "--out", "{out}.png"], ".png"),
    "plot": (["plot", "PPPP-Rt-Rz", "--out", "{out}.png"], ".png"),
    "budget": (["budget", "PPPP-Rt-Rz", "--scenario", "tilt", "--at", "theta_t=1deg", "--plot", "{out}.png"], ".png"),
    "compare": (["compare", "PPPP-Rt-Rz", "PPPP-Rz-Rt", "--scenario", "tilt", "--plot", "{out}.png"], ".png"),
    "reproduce": (["reproduce", "--plot", "{out}.png"], ".png"),
    "batch": (["batch", "b.toml", "--out", "{out}.csv"], ".csv"),
    "generate": (["generate", "PPPP-Rt-Rz", "--out", "{out}"], ""),
}


def _output_argv(command: str, out: str) -> list[str]:
    argv, _ = OUTPUT_COMMANDS[command]
    return [a.format(out=out) for a in argv]


@pytest.mark.parametrize("command", list(OUTPUT_COMMANDS))
def test_a_missing_output_folder_is_refused_by_every_command(command, run_cli, sandbox):
    """dh --out nodir/x.toml created nodir while draw refused nodir2/x.png: one rule, refused, nothing made."""
    Path("b.toml").write_text(_BATCH)
    status, out, err = run_cli(*_output_argv(command, "nodir/x"))
    assert status == 2, (status, out, err)
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and "Traceback" not in err, err
    assert "no such folder 'nodir'" in err, err
    assert not Path("nodir").exists()
    assert sandbox("b.toml") == []


@pytest.mark.parametrize("command", list(OUTPUT_COMMANDS))
def test_an_output_folder_that_is_a_file_is_named_so(command, run_cli, sandbox):
    Path("b.toml").write_text(_BATCH)
    Path("a-file").write_text("not a folder\n")
    status, out, err = run_cli(*_output_argv(command, "a-file/x"))
    assert status == 2, (status, out, err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "the output folder 'a-file' is a regular file, not a folder" in err, err
    assert sandbox("b.toml", "a-file") == []


@pytest.mark.parametrize("command", ["dh", "import-urdf", "draw", "batch"])
def test_output_extensions_in_any_letter_case(command, run_cli, sandbox):
    Path("b.toml").write_text(_BATCH)
    argv = _output_argv(command, "out/x")
    argv[-1] = argv[-1][:-4] + argv[-1][-4:].upper()  # x.TOML, x.PNG, x.CSV
    status, out, err = run_cli(*argv)
    assert status == 0, err
    assert Path(argv[-1]).is_file()


def test_compare_unknown_scenario_lists_the_implicit_all(run_cli, sandbox):
    """Chains without scenarios: 'known: none' was wrong, 'all' (every stage) works."""
    data = valid_chain_data()
    data.pop("scenarios", None)
    Path("a.toml").write_text(dumps(data))
    Path("b.toml").write_text(dumps(dict(data, name="other")))
    status, out, err = run_cli("compare", "a.toml", "b.toml", "--scenario", "nope")
    assert status == 2 and len(err.splitlines()) == 1, err
    assert err == "error: scenario 'nope' is in none of the chains (known: all (every stage))\n", err
    status, out, err = run_cli("compare", "PPPP-Rt-Rz", "PPPP-Rz-Rt", "--scenario", "nope")
    assert status == 2 and "known: all (every stage), all-coarse," in err, err
    assert sandbox("a.toml", "b.toml") == []


@pytest.mark.parametrize(
    "argv, what",
    [
        (["mc", "PPPP-Rt-Rz", "--samples", "\uff11\uff10"], "--samples"),
        (["mc", "PPPP-Rt-Rz", "--seed", "\uff17", "--samples", "10"], "--seed"),
        (["mc", "PPPP-Rt-Rz", "--samples", "10", "--vertex-fraction", "0.\uff15"], "--vertex-fraction"),
        (["sigma", "PPPP-Rt-Rz", "--time-limit", "\uff15"], "--time-limit"),
        (["batch", "b.toml", "--workers", "\uff12"], "--workers"),
        (["draw", "PPPP-Rt-Rz", "--at", "theta_t=\uff11\uff10deg", "--out", "out/x.png"], "--at theta_t"),
        (["draw", "PPPP-Rt-Rz", "--at", "", "--out", "out/x.png"], "--at"),
        (["sigma", "PPPP-Rt-Rz", "--set", "l2=\uff18cm"], "--set"),
    ],
)
def test_numbers_typed_on_the_command_line_are_plain_ascii(argv, what, run_cli, sandbox):
    """One rule for every number a user types: int('１０') is 10 in Python, not in kinsens."""
    Path("b.toml").write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n')
    status, out, err = run_cli(*argv)
    assert status == 2 and len(err.splitlines()) == 1 and err.startswith("error: "), (status, err)
    assert what in err, err
    assert "empty" in err or "not plain ASCII" in err, err
    assert sandbox("b.toml") == []
