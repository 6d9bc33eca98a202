"""Shared test helpers: an independent numeric forward kinematics, random D-H chains, the CLI
(in process and in a subprocess), a working folder of its own, chain files as data.

Kept small on purpose; test modules import the plain functions with
``from conftest import ...`` (pytest puts this folder on ``sys.path``).
"""

from __future__ import annotations

import copy
import functools
import os
import shutil
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
import sympy
from hypothesis import strategies as st

import kinsens
from kinsens.model.chain import Chain, chain_from_rows

BUILTINS = ("PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt")


def _tilt_sigma_p(l2: float, rho: float) -> float:
    """sigma_p of PPPP-Rt-Rz with only the tilt stage moving: the tool point sits l2 from the tilt axis."""
    return l2 * rho


# ---------------------------------------------------------------------------
# nothing outside temporary folders: the kernel cache and matplotlib's folder

_SESSION_TMP: str | None = None


def pytest_configure(config):
    """Point ``KINSENS_CACHE`` and ``MPLCONFIGDIR`` at a temporary folder before collection.

    Test modules import matplotlib at collection time (it writes its font cache
    under ``MPLCONFIGDIR``), so this happens before any fixture; the session
    fixture below then moves both into pytest's own temporary folder.
    """
    global _SESSION_TMP, _HOME_CACHE_BEFORE
    _HOME_CACHE_BEFORE = _home_cache_listing()
    _SESSION_TMP = tempfile.mkdtemp(prefix="kinsens-tests-")
    os.environ["KINSENS_CACHE"] = os.path.join(_SESSION_TMP, "kinsens-cache")
    os.environ["MPLCONFIGDIR"] = os.path.join(_SESSION_TMP, "matplotlib")


def _home_cache_listing():
    """(name, size, mtime) of everything in the user's kinsens cache, None when it does not exist."""
    import platformdirs

    home = platformdirs.user_cache_dir("kinsens")
    if not os.path.isdir(home):
        return None
    out = []
    for root, _, files in os.walk(home):
        for f in files:
            st = os.stat(os.path.join(root, f))
            out.append((os.path.relpath(os.path.join(root, f), home), st.st_size, st.st_mtime_ns))
    return sorted(out)


_HOME_CACHE_BEFORE = None


def pytest_sessionfinish(session, exitstatus):
    """The whole run must leave ``~/.cache/kinsens`` as it found it: otherwise the run fails."""
    if _home_cache_listing() != _HOME_CACHE_BEFORE:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.ensure_newline()
            reporter.write_line("error: the test run changed the user's kinsens cache (~/.cache/kinsens)", red=True)
        session.exitstatus = 1


def pytest_unconfigure(config):
    if _SESSION_TMP is not None:
        shutil.rmtree(_SESSION_TMP, ignore_errors=True)


@pytest.fixture(scope="session", autouse=True)
def _private_folders(tmp_path_factory):
    """Session-wide: the kernel cache and matplotlib's config folder are temporary folders.

    Tests never write into the user's ``~/.cache/kinsens`` (see
    ``test_kernels.py::test_suite_leaves_the_home_cache_alone``).
    """
    base = tmp_path_factory.getbasetemp()
    os.environ["KINSENS_CACHE"] = str(base / "kinsens-cache")
    os.environ["MPLCONFIGDIR"] = str(base / "matplotlib")
    yield base


# ---------------------------------------------------------------------------
# an independent forward kinematics (numpy, complex-safe), straight from the D-H rows


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    z, o = 0 * t, 0 * t + 1
    return np.array([[c, -s, z, z], [s, c, z, z], [z, z, o, z], [z, z, z, o]])


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    z, o = 0 * t, 0 * t + 1
    return np.array([[o, z, z, z], [z, c, -s, z], [z, s, c, z], [z, z, z, o]])


def _tr(x=0.0, z=0.0):
    m = np.eye(4, dtype=complex)
    m[0, 3], m[2, 3] = x, z
    return m


#: D-H rows as written (text), per chain structure: the oracle reads the rows, never the chain's model.
_DH_TEXT: dict = {}


def _dh_source(chain: Chain):
    """``(rows, convention)`` of a D-H chain as its file or :func:`build` wrote them (text, not the model)."""
    import tomllib
    from pathlib import Path

    from kinsens.model.chain import builtin_name, builtin_path

    import chains_suite

    key = chain.structure_key()
    for known in (_DH_TEXT, chains_suite.ROWS_TEXT):
        if key in known:
            return known[key]
    if chain.source and Path(chain.source).is_file():
        data = tomllib.loads(Path(chain.source).read_text(encoding="utf-8"))
    elif builtin_name(chain.name):
        data = tomllib.loads(builtin_path(chain.name).read_text(encoding="utf-8"))
    else:
        raise LookupError(f"no D-H text recorded for chain {chain.name}")
    return data["stages"], data.get("convention", "standard")


def row_functions(chain: Chain, params=None):
    """Per stage, numeric functions ``q_i -> (a, alpha, d, theta)`` with the parameter values bound.

    The rows are read from the text the chain was written in (its file, or the
    rows given to :func:`build`) and parsed entry by entry: independent of the
    kinematic model kinsens builds from them.
    """
    from kinsens.model.expr import parse_expression

    rows, _ = _dh_source(chain)
    values = dict(chain.parameters)
    values.update(params or {})
    env = {sympy.Symbol(k, real=True): v for k, v in values.items()}
    out = []
    for s, raw in zip(chain.stages, rows):
        allowed = set(values) | {raw["variable"]}
        exprs = [parse_expression(str(raw[k]), allowed) for k in ("a", "alpha", "d", "theta")]
        out.append(sympy.lambdify([s.symbol], [e.subs(env) for e in exprs], "numpy"))
    return out


def forward(chain: Chain, q, params=None, funcs=None) -> np.ndarray:
    """4x4 transform of the last D-H frame in D-H frame 0 at *q* (may be complex), from the rows directly.

    Each row's entries are evaluated with their own lambdified expression,
    parsed from the row's text (not the derived model), so this is an
    independent reference for :func:`kinsens.derive` and the kernels.
    """
    funcs = funcs or row_functions(chain, params)
    _, convention = _dh_source(chain)
    t = np.eye(4, dtype=complex)
    for f, qi in zip(funcs, q):
        a, alpha, d, theta = (complex(x) + 0j for x in f(qi))
        if convention == "standard":
            m = _rz(theta) @ _tr(z=d) @ _tr(x=a) @ _rx(alpha)
        else:
            m = _rx(alpha) @ _tr(x=a) @ _rz(theta) @ _tr(z=d)
        t = t @ m
    return t


def complex_step_jacobian(chain: Chain, q, h: float = 1e-20) -> np.ndarray:
    """6 x n Jacobian by complex step of :func:`forward` (J_w = vee(dR/dq R^T))."""
    q = np.asarray(q, dtype=float)
    funcs = row_functions(chain)
    r0 = forward(chain, q, funcs=funcs).real[:3, :3]
    cols = []
    for i in range(len(q)):
        qc = q.astype(complex)
        qc[i] += 1j * h
        t = forward(chain, qc, funcs=funcs)
        dp = t[:3, 3].imag / h
        dr = t[:3, :3].imag / h
        w = dr @ r0.T
        cols.append(np.concatenate([dp, [w[2, 1], w[0, 2], w[1, 0]]]))
    return np.array(cols).T


def random_q(chain: Chain, rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])


# ---------------------------------------------------------------------------
# random D-H chains (hypothesis)

_ANGLES = ["0", "pi", "pi/2", "-pi/2", "pi/3", "3*pi/4", "-pi/6", "1/3", "-7/5"]
_LENGTHS = ["0", "1/10", "-3/20", "l1", "-l1", "l1/2 + 1/50", "7/100"]


@st.composite
def chain_rows(draw, min_stages: int = 1, max_stages: int = 8):
    """(rows, convention): random prismatic/revolute D-H rows, exact offsets, random signs."""
    n = draw(st.integers(min_stages, max_stages))
    convention = draw(st.sampled_from(["standard", "modified"]))
    rows = []
    for i in range(n):
        joint = draw(st.sampled_from(["prismatic", "revolute"]))
        v = f"q{i}"
        sign = draw(st.sampled_from(["", "-", "2*", "-1/2*"]))
        a = draw(st.sampled_from(_LENGTHS))
        alpha = draw(st.sampled_from(_ANGLES))
        if joint == "prismatic":
            d = f"{draw(st.sampled_from(_LENGTHS))} + {sign}{v}"
            theta = draw(st.sampled_from(_ANGLES))
            rng, rep = ["-50 mm", "50 mm"], f"{draw(st.integers(1, 30)) / 10} um"
        else:
            d = draw(st.sampled_from(_LENGTHS))
            theta = f"{draw(st.sampled_from(_ANGLES))} + {sign}{v}"
            rng, rep = ["-90 deg", "90 deg"], f"{draw(st.integers(1, 300))} urad"
        rows.append(dict(name=f"s{i}", joint=joint, variable=v, a=a, alpha=alpha, d=d, theta=theta,
                         range=rng, repeatability=rep))
    return rows, convention


def too_large(exc: Exception) -> bool:
    """Whether *exc* is derive()'s documented refusal of a closed form beyond MAX_TRANSFORM_OPS."""
    from kinsens.core.errors import ChainError

    return isinstance(exc, ChainError) and "closed-form kinematics exceed" in str(exc)


def build(rows, convention="standard", name="random", **kw) -> Chain:
    kw.setdefault("parameters", {"l1": "12 cm"})
    chain = chain_from_rows(name, rows, convention=convention, **kw)
    _DH_TEXT[chain.structure_key()] = ([dict(r) for r in rows], convention)
    return chain


# ---------------------------------------------------------------------------
# the command line, in process and in a subprocess


def run(capsys, *argv):
    """``run(capsys, *argv) -> (status, stdout, stderr)`` through :func:`kinsens.cli.main`."""
    from kinsens.cli import main

    try:
        status = main(list(argv))
    except SystemExit as exc:  # argparse errors
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def run_cli(capsys):
    """``run_cli(*argv) -> (status, stdout, stderr)``: :func:`run` with this test's *capsys*."""
    return functools.partial(run, capsys)


def _one_line(status, err, *parts):
    """Assert exit status 2 and one ``error: `` line on *err* holding every one of *parts*; return the line."""
    assert status == 2, (status, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


#: The source tree and the tests folder, put on a subprocess's path by :func:`_env`.
SRC = str(Path(kinsens.__file__).resolve().parents[1])
TESTS = str(Path(__file__).resolve().parent)


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """Environment of a ``python -m kinsens`` subprocess: this source tree and the tests on its path,
    a private kernel cache in *tmp_path*, matplotlib's Agg, no bytecode written; *extra* added."""
    cache = tmp_path / "kcache"
    cache.mkdir(mode=0o700, exist_ok=True)
    env = dict(os.environ)
    env.update(
        PYTHONPATH=os.pathsep.join([SRC, TESTS]),
        KINSENS_CACHE=str(cache),
        MPLBACKEND="Agg",
        PYTHONDONTWRITEBYTECODE="1",
    )
    env.update(extra)
    return env


# ---------------------------------------------------------------------------
# a working folder of its own, and a deadline for what could hang


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """Work in *tmp_path*/work with an empty private kernel cache.

    (``test_hostile.py`` overrides it with one that also lists what was written.)
    """
    work = tmp_path / "work"
    work.mkdir()
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    monkeypatch.chdir(work)
    monkeypatch.setenv("KINSENS_CACHE", str(cache))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    return work


class _Deadline:
    """``with _Deadline(s):`` raises TimeoutError in this (main) thread after *s* seconds: a hang fails."""

    def __init__(self, seconds: int):
        self.seconds = seconds

    def __enter__(self):
        def expire(signum, frame):
            raise TimeoutError(f"still running after {self.seconds} s")

        self.previous = signal.signal(signal.SIGALRM, expire)
        signal.alarm(self.seconds)

    def __exit__(self, *exc):
        signal.alarm(0)
        signal.signal(signal.SIGALRM, self.previous)
        return False


# ---------------------------------------------------------------------------
# chain files as data, and a minimal TOML writer for them


def valid_chain_data() -> dict:
    """A small valid chain (2 stages, one parameter, one scenario) as parsed TOML."""
    return {
        "name": "two-stage",
        "convention": "standard",
        "parameters": {"l1": "10 cm"},
        "stages": [
            {"name": "x", "joint": "prismatic", "variable": "d_x", "a": "0", "alpha": "pi/2", "d": "d_x",
             "theta": "0", "range": ["0 mm", "100 mm"], "repeatability": "1 um"},
            {"name": "tilt", "joint": "revolute", "variable": "theta_t", "a": "l1", "alpha": "0", "d": "0",
             "theta": "pi/2 + theta_t", "range": ["-45 deg", "45 deg"], "repeatability": "100 urad"},
        ],
        "scenarios": {"tilt-only": ["tilt"]},
    }


def _value(v) -> str:
    import json
    import math

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if v != v else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(data: dict) -> str:
    """TOML text of *data*: scalars and arrays inline, tables and arrays of tables as sections."""
    import json

    lines, sections = [], []
    for k, v in data.items():
        key = json.dumps(k)
        if isinstance(v, dict):
            sections.append(f"[{key}]")
            sections += [f"{json.dumps(a)} = {_value(b)}" for a, b in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for table in v:
                sections.append(f"[[{key}]]")
                sections += [f"{json.dumps(a)} = {_value(b)}" for a, b in table.items()]
        else:
            lines.append(f"{key} = {_value(v)}")
    return "\n".join(lines + sections) + "\n"


def _chain(tmp_path: Path, name: str = "c.toml", **stage_changes) -> Path:
    """The conftest chain with entries of stage 1 (tilt) or 0 (x) changed: key 'x.d' or 'tilt.theta'."""
    data = copy.deepcopy(valid_chain_data())
    for key, value in stage_changes.items():
        stage, entry = key.split("__")
        index = {"x": 0, "tilt": 1}[stage]
        data["stages"][index][entry] = value
    path = tmp_path / name
    path.write_text(dumps(data), encoding="utf-8")
    return path


def _set(path, value):
    """Mutator setting data[path...] = value (``...`` deletes the key)."""

    def mutate(data):
        target = data
        for key in path[:-1]:
            target = target[key]
        if value is ...:
            del target[path[-1]]
        else:
            target[path[-1]] = value

    return mutate


def _rename_var(data):
    data["stages"][1]["variable"] = "l1"


def _dup_var(data):
    data["stages"][1]["variable"] = "d_x"
    data["stages"][1]["theta"] = "d_x"


S0, S1 = ("stages", 0), ("stages", 1)

#: (id, mutator of valid_chain_data(), where the error is reported, words of the message)
BAD_CHAIN_CASES = [
    ("unknown-top-key", _set(("colour",), "red"), "colour", "unknown key"),
    ("missing-name", _set(("name",), ...), "name", "missing required key"),
    ("missing-stages", _set(("stages",), ...), "stages", "missing required key"),
    ("no-stages", _set(("stages",), []), "stages", "at least one stage"),
    ("stages-not-array", _set(("stages",), "x"), "stages", "expected an array of tables"),
    ("stage-not-table", _set(("stages",), [1, 2]), "stages[0]", "expected a table"),
    ("name-not-string", _set(("name",), 3), "name", "expected a string, got an integer"),
    ("name-with-quote", _set(("name",), 'a"; import os; "'), "name", "must be 1-64 characters"),
    ("name-with-newline", _set(("name",), "a\nimport os"), "name", "must be 1-64 characters"),
    ("convention", _set(("convention",), "craig"), "convention", 'must be "standard", "modified" or "stack"'),
    ("description-type", _set(("description",), ["x"]), "description", "expected a string"),
    ("parameters-type", _set(("parameters",), ["l1"]), "parameters", "expected a table"),
    ("parameter-name", _set(("parameters",), {"l 1": "1 m"}), "parameters.l 1", "must be an identifier"),
    ("parameter-pi", _set(("parameters",), {"pi": "1 m"}), "parameters.pi", "must be an identifier"),
    ("parameter-unit", _set(("parameters", "l1"), "10 s"), "parameters.l1", "neither a length nor an angle"),
    ("parameter-dimension", _set(("parameters", "l1"), "10 deg"), "stages[1] (tilt).a", "term 'l1' is an angle, but this field needs a length"),
    ("parameter-unknown-unit", _set(("parameters", "l1"), "10 parsec2"), "parameters.l1", "unknown unit"),
    ("unknown-stage-key", _set((*S0, "colour"), "red"), "stages[0] (x).colour", "unknown key"),
    ("missing-stage-key", _set((*S1, "repeatability"), ...), "stages[1] (tilt).repeatability", "missing required key"),
    ("missing-range", _set((*S0, "range"), ...), "stages[0] (x).range", "missing required key"),
    ("joint-kind", _set((*S0, "joint"), "spherical"), "stages[0] (x).joint", 'must be "prismatic" or "revolute"'),
    ("joint-type", _set((*S0, "joint"), 1), "stages[0] (x).joint", "expected a string"),
    ("stage-name-quote", _set((*S0, "name"), "x'"), "stages[0].name", "is not an identifier"),
    ("stage-name-newline", _set((*S0, "name"), "x\nimport os"), "stages[0].name", "is not an identifier"),
    ("stage-name-code", _set((*S0, "name"), "__import__('os')"), "stages[0].name", "is not an identifier"),
    ("stage-name-keyword", _set((*S0, "name"), "lambda"), "stages[0].name", "is not an identifier"),
    ("variable-not-identifier", _set((*S0, "variable"), "d-x"), "stages[0] (x).variable", "is not an identifier"),
    ("variable-pi", _set((*S1, "variable"), "pi"), "stages[1] (tilt).variable", "is not an identifier"),
    ("variable-is-parameter", _rename_var, "stages[1] (tilt).variable", "has the name of a parameter"),
    ("variable-absent", _set((*S0, "d"), "1/10"), "stages[0] (x).d", "must appear in d"),
    ("variable-absent-revolute", _set((*S1, "theta"), "pi/2"), "stages[1] (tilt).theta", "must appear in theta"),
    ("variable-misplaced-prismatic", _set((*S0, "theta"), "d_x/l1"), "stages[0] (x).theta", "may appear only in d"),
    ("variable-misplaced-revolute", _set((*S1, "a"), "l1*sin(theta_t)"), "stages[1] (tilt).a", "may appear only in theta"),
    ("variable-cancels", _set((*S0, "d"), "d_x - d_x + 1"), "stages[0] (x).d", "must appear in d"),
    ("other-stage-variable", _set((*S1, "d"), "d_x"), "stages[1] (tilt).d", "unknown name 'd_x'"),
    ("unknown-symbol", _set((*S1, "a"), "l7"), "stages[1] (tilt).a", "unknown name 'l7'"),
    ("expr-call", _set((*S1, "a"), "__import__('os').system('true')"), "stages[1] (tilt).a", "a function call"),
    ("expr-attribute", _set((*S1, "a"), "l1.real"), "stages[1] (tilt).a", "attribute access"),
    ("expr-subscript", _set((*S1, "a"), "l1[0]"), "stages[1] (tilt).a", "subscripting"),
    ("expr-lambda", _set((*S1, "a"), "lambda: 0"), "stages[1] (tilt).a", "a lambda"),
    ("expr-bool", _set((*S1, "a"), True), "stages[1] (tilt).a", "boolean"),
    ("expr-list", _set((*S1, "a"), ["l1"]), "stages[1] (tilt).a", "expected an expression string"),
    ("expr-huge-power", _set((*S1, "a"), "9**9**9**9"), "stages[1] (tilt).a", "exponent"),
    ("expr-tower", _set((*S1, "a"), "((2**16)**16)**16"), "stages[1] (tilt).a", "too large"),
    ("expr-nested", _set((*S1, "a"), "(" * 10000 + "1" + ")" * 10000), "stages[1] (tilt).a", "longer than"),
    ("expr-long", _set((*S1, "a"), "1+" * 500_000 + "1"), "stages[1] (tilt).a", "longer than"),
    ("expr-complex", _set((*S1, "a"), "(-1)**(1/2)"), "stages[1] (tilt).a", "not real"),
    ("duplicate-stage", _set((*S1, "name"), "x"), "stages[1] (x).name", "duplicate stage name"),
    ("duplicate-variable", _dup_var, "stages[1] (tilt).variable", "duplicate variable name"),
    ("range-type", _set((*S0, "range"), "0 mm"), "stages[0] (x).range", "expected an array"),
    ("range-length", _set((*S0, "range"), ["0 mm"]), "stages[0] (x).range", "must be [low, high]"),
    ("range-reversed", _set((*S0, "range"), ["100 mm", "0 mm"]), "stages[0] (x).range", "low must be less than high"),
    ("range-empty", _set((*S0, "range"), ["1 mm", "1 mm"]), "stages[0] (x).range", "low must be less than high"),
    ("range-infinite", _set((*S0, "range"), ["0 mm", "1e999 mm"]), "stages[0] (x).range[1]", "not finite"),
    ("range-float-inf", _set((*S0, "range"), ["0 mm", float("inf")]), "stages[0] (x).range[1]", "got float"),
    ("range-unit", _set((*S1, "range"), ["-1 mm", "1 mm"]), "stages[1] (tilt).range[0]", "not an angle"),
    ("range-unknown-unit", _set((*S1, "range"), ["-1 blorp", "1 deg"]), "stages[1] (tilt).range[0]", "unknown unit"),
    ("repeatability-negative", _set((*S0, "repeatability"), "-1 um"), "stages[0] (x).repeatability", "must be positive"),
    ("repeatability-zero", _set((*S0, "repeatability"), "0 um"), "stages[0] (x).repeatability", "must be positive"),
    ("repeatability-bare-zero", _set((*S0, "repeatability"), 0), "stages[0] (x).repeatability", "must be positive"),
    ("repeatability-nan", _set((*S0, "repeatability"), float("nan")), "stages[0] (x).repeatability", "quantity string"),
    ("repeatability-nan-text", _set((*S0, "repeatability"), "nan um"), "stages[0] (x).repeatability", "not a quantity"),
    ("repeatability-inf", _set((*S0, "repeatability"), "1e400 um"), "stages[0] (x).repeatability", "not finite"),
    ("repeatability-unit", _set((*S1, "repeatability"), "1 um"), "stages[1] (tilt).repeatability", "not an angle"),
    ("repeatability-dimension", _set((*S0, "repeatability"), "1 urad"), "stages[0] (x).repeatability", "not a length"),
    ("scenario-unknown-stage", _set(("scenarios",), {"s": ["x", "zz"]}), "scenarios.s[1]", "unknown stage 'zz'"),
    ("scenario-empty", _set(("scenarios",), {"s": []}), "scenarios.s", "at least one stage"),
    ("scenario-twice", _set(("scenarios",), {"s": ["x", "x"]}), "scenarios.s[1]", "listed twice"),
    ("scenario-type", _set(("scenarios",), {"s": "x"}), "scenarios.s", "expected an array"),
    ("scenario-name", _set(("scenarios",), {"a b": ["x"]}), "scenarios.a b", "scenario name"),
    ("parameter-huge", _set(("parameters", "l1"), "2000 km"), "parameters.l1", "magnitude larger than"),
    ("range-huge", _set((*S0, "range"), ["0 m", "1e300 m"]), "stages[0] (x).range[1]", "magnitude larger than"),
    ("repeatability-huge", _set((*S1, "repeatability"), "1e300 rad"), "stages[1] (tilt).repeatability", "larger than"),
    ("entry-division-by-zero-parameter", lambda d: (d["parameters"].update(l1="0 m"),
                                                    d["stages"][1].update(a="1 mm * 1 mm/l1")),
     "stages[1] (tilt).a", "not a finite real number"),
    ("entry-root-of-negative-parameter", lambda d: (d["parameters"].update(l1="-1 m"),
                                                    d["stages"][1].update(a="sqrt(l1 * 1 m)")),
     "stages[1] (tilt).a", "not a finite real number"),
    ("entry-pole-in-travel", _set((*S0, "d"), "1 mm * 1 mm/(d_x - 1/20)"), "stages[0] (x).d", "not a finite real number with the parameter values at d_x = 0.05"),
    ("entry-huge-over-travel", _set((*S1, "theta"), "theta_t**16 * 10**12 / (1 rad)**15"), "stages[1] (tilt).theta", "magnitude larger"),
    ("base-rotation-shape", _set(("base_rotation",), [[1, 0], [0, 1]]), "base_rotation", "3x3"),
    ("base-rotation-row", _set(("base_rotation",), [[1, 0, 0], [0, 1], [0, 0, 1]]), "base_rotation[1]", "3 numbers"),
    ("base-rotation-type", _set(("base_rotation",), [[1, 0, 0], [0, "1", 0], [0, 0, 1]]), "base_rotation[1][1]", "a number"),
    ("base-rotation-nan", _set(("base_rotation",), [[1, 0, 0], [0, float("nan"), 0], [0, 0, 1]]), "base_rotation[1][1]", "finite"),
    ("base-rotation-scaled", _set(("base_rotation",), [[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "base_rotation", "not a rotation"),
    ("base-rotation-skewed", _set(("base_rotation",), [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "base_rotation", "not a rotation"),
    ("base-rotation-reflection", _set(("base_rotation",), [[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "base_rotation", "reflection"),
]
