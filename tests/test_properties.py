"""Property tests (hypothesis): the parser, invariances of sigma, worst case, kernels, atomic writes."""

from __future__ import annotations

import ast
import math
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import sympy
from conftest import (
    build,
    chain_rows,
    complex_step_jacobian,
    dumps,
    random_q,
    too_large,
    valid_chain_data,
)
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from kinsens.core.errors import ChainError
from kinsens.model.expr import parse_expression

# ---------------------------------------------------------------------------
# the expression parser never executes anything

_EVENTS: list[tuple[str, tuple]] = []
_WATCHING = False
#: audit events that would mean code ran, a module was imported or the system was touched
_FORBIDDEN_PREFIXES = ("exec", "import", "os.", "subprocess.", "open", "builtins.", "ctypes.", "socket.",
                       "shutil.", "pty.", "webbrowser.", "code.", "marshal.", "pickle.")


def _hook(event: str, args: tuple) -> None:
    if _WATCHING:
        _EVENTS.append((event, args if event != "compile" else args[1:]))


sys.addaudithook(_hook)


def watched_parse(text, allowed=("l1", "q")):
    """parse_expression with the audit hook recording; returns (result or exception, events)."""
    global _WATCHING
    _EVENTS.clear()
    _WATCHING = True
    try:
        try:
            result = parse_expression(text, allowed, file="f", where="w")
        except Exception as exc:  # noqa: BLE001 - the type is the property under test
            result = exc
    finally:
        _WATCHING = False
    return result, list(_EVENTS)


def check_parse(text):
    result, events = watched_parse(text)
    for event, args in events:
        if event == "compile":
            # ast.parse compiles to an AST only (filename "<unknown>"); nothing is executed
            assert args == ("<unknown>",), (event, args)
            continue
        assert not event.startswith(_FORBIDDEN_PREFIXES), (text, event, args)
    if isinstance(result, Exception):
        assert type(result) is ChainError, (text, repr(result))
        assert "\n" not in str(result) and str(result).startswith("f: w: ")
    else:
        assert isinstance(result, sympy.Expr)
        assert result.free_symbols <= {sympy.Symbol("l1", real=True), sympy.Symbol("q", real=True)}
        assert not result.has(sympy.I, sympy.zoo, sympy.nan, sympy.oo)


watched_parse("pi/2 + q + 1 mm")  # warm up sympy's lazy imports and the unit registry outside the watched calls


def test_the_audit_hook_sees_execution():
    """Positive control: the hook does catch exec and import when they happen in the window."""
    global _WATCHING
    _EVENTS.clear()
    _WATCHING = True
    try:
        exec("try:\n    import kinsens_no_such_module\nexcept ImportError:\n    pass")  # noqa: S102
    finally:
        _WATCHING = False
    names = {e for e, _ in _EVENTS}
    assert "exec" in names and "import" in names


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=60))
def test_parser_arbitrary_text(text):
    check_parse(text)


_TOKENS = ["q", "l1", "pi", "x", "1", "0", "2", "16", "0.5", "1e9", "1e-30", "+", "-", "*", "/", "**", "(", ")",
           "(", ")", ".", ",", "[", "]", "lambda", ":", "__import__", "'os'", "sin", "if", "else", "not", "@",
           "%", "//", "==", "j", "_", "e", "E"]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(_TOKENS), min_size=1, max_size=30))
def test_parser_random_tokens(tokens):
    check_parse(" ".join(tokens))
    check_parse("".join(tokens))


_atoms = st.sampled_from(["q", "l1", "pi", "1", "2", "3", "1/2", "0", "7.5", "16", "17", "-1"])


def _expr_strategy():
    return st.recursive(
        _atoms,
        lambda sub: st.one_of(
            st.tuples(sub, st.sampled_from(["+", "-", "*", "/", "**"]), sub).map(lambda t: f"({t[0]}{t[1]}{t[2]})"),
            sub.map(lambda s: f"-{s}"),
        ),
        max_leaves=25,
    )


@settings(max_examples=200, deadline=None)
@given(_expr_strategy())
def test_parser_random_arithmetic(text):
    check_parse(text)
    result, _ = watched_parse(text)
    if not isinstance(result, Exception) and len(text) <= 200:
        # an accepted expression means what Python arithmetic means (checked at a sample point)
        # (values may be complex at this point, e.g. (q - l1)**(3/2): the chain
        # validation evaluates entries at the parameter values and travel ends)
        try:
            expected = _python_value(text)
        except (ZeroDivisionError, OverflowError, ValueError, TypeError):
            return
        if isinstance(expected, complex) or not math.isfinite(expected):
            return
        value = complex(result.subs({sympy.Symbol("q", real=True): 0.3, sympy.Symbol("l1", real=True): 0.7}).evalf())
        assert abs(value - expected) <= 1e-9 * max(1.0, abs(expected))


def _python_value(text: str) -> float:
    """Evaluate the generated arithmetic with a tiny AST interpreter (our own test data, never eval)."""
    names = {"q": 0.3, "l1": 0.7, "pi": math.pi}

    def ev(node):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            return names[node.id]
        if isinstance(node, ast.UnaryOp):
            return -ev(node.operand) if isinstance(node.op, ast.USub) else ev(node.operand)
        a, b = ev(node.left), ev(node.right)
        return {ast.Add: lambda: a + b, ast.Sub: lambda: a - b, ast.Mult: lambda: a * b,
                ast.Div: lambda: a / b, ast.Pow: lambda: a**b}[type(node.op)]()

    return ev(ast.parse(text, mode="eval").body)


# ---------------------------------------------------------------------------
# invariances of sigma


def _flip(row: dict) -> dict:
    """The same stage driven in the opposite direction (d -> -d for the variable, theta likewise)."""
    row = dict(row)
    key = "d" if row["joint"] == "prismatic" else "theta"
    offset, move = row[key].rsplit(" + ", 1)  # chain_rows writes "<offset> + <sign><variable>"
    assert move.endswith(row["variable"])
    row[key] = f"{offset} - ({move})"
    lo, hi = row["range"]
    row["range"] = [hi.replace("-", "") if hi.startswith("-") else f"-{hi}",
                    lo.replace("-", "") if lo.startswith("-") else f"-{lo}"]
    return row


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=chain_rows(1, 5), which=st.integers(0, 4), k=st.sampled_from([0.5, 3.0, 1e-3, 17.0]))
def test_sigma_invariances(spec, which, k):
    from kinsens.analysis.sensitivity import sigma, sigma_from_jacobian

    rows, convention = spec
    chain = build(rows, convention)
    rng = np.random.default_rng(len(rows) + which)
    Q = np.array([random_q(chain, rng) for _ in range(3)])
    sr, sp = sigma(chain, Q)

    # reversing one joint's direction: the same configuration has q_i -> -q_i
    i = which % chain.n
    flipped = build([_flip(r) if j == i else r for j, r in enumerate(rows)], convention)
    Qf = Q.copy()
    Qf[:, i] = -Qf[:, i]
    fr, fp = sigma(flipped, Qf)
    np.testing.assert_allclose(fr, sr, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(fp, sp, rtol=1e-12, atol=1e-18)

    # scaling every repeatability by k scales sigma by k
    scaled = chain.with_repeatabilities({s.name: k * s.repeatability for s in chain.stages})
    kr, kp = sigma(scaled, Q)
    np.testing.assert_allclose(kr, k * sr, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(kp, k * sp, rtol=1e-12, atol=1e-18)

    # a rigid change of base frame: in_base rotates J, sigma does not change
    axis = rng.normal(size=3)
    angle = rng.uniform(-np.pi, np.pi)
    b = _rotation(axis, angle)
    rotated = build(rows, convention, base_rotation=b.tolist())
    from kinsens import derive, jacobian

    J = jacobian(chain, Q)
    JB = np.einsum("ab,nbk->nak", np.kron(np.eye(2), b), J)
    base = derive(rotated, simplify=False).in_base()
    f = sympy.lambdify([*rotated.symbols, *rotated.parameter_symbols], base.jacobian, "numpy", cse=True)
    for q, jb in zip(Q, JB):
        np.testing.assert_allclose(np.array(f(*q, *rotated.parameters.values()), float), jb, atol=1e-12)
    rho = np.array(chain.rho())
    np.testing.assert_allclose(sigma_from_jacobian(JB, rho), np.stack([sr, sp], axis=1), rtol=1e-12, atol=1e-18)


def _rotation(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=chain_rows(1, 8))
def test_sigma_equals_brute_force(spec):
    from kinsens.analysis.sensitivity import brute_force_sigma, sigma

    rows, convention = spec
    chain = build(rows, convention)
    rng = np.random.default_rng(chain.n)
    Q = np.array([random_q(chain, rng) for _ in range(3)])
    try:
        sr, sp = sigma(chain, Q)
    except ChainError as exc:  # general twists on many stages: refused by size, by design
        assert too_large(exc), exc
        reject()
    J = np.array([complex_step_jacobian(chain, q) for q in Q])
    ref = brute_force_sigma(J, np.array(chain.rho()))
    np.testing.assert_allclose(np.stack([sr, sp], axis=1), ref, rtol=1e-9, atol=1e-18)


# ---------------------------------------------------------------------------
# worst case over the workspace: at least every sample, bound at least value


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=chain_rows(1, 3))
def test_worst_case_dominates_samples(spec):
    from kinsens.analysis.sensitivity import sigma
    from kinsens.analysis.worstcase.search import worst_case

    rows, convention = spec
    chain = build(rows, convention)
    w = worst_case(chain, time_budget=3.0)
    rng = np.random.default_rng(0)
    lo, hi = np.array(chain.ranges).T
    Q = rng.uniform(lo, hi, size=(200, chain.n))
    Q = np.vstack([Q, lo, hi])
    sr, sp = sigma(chain, Q)
    tol = 1e-12
    assert w.sigma_r >= sr.max() * (1 - tol) - 1e-18
    assert w.sigma_p >= sp.max() * (1 - tol) - 1e-18
    assert w.bound_r >= w.sigma_r * (1 - tol) and w.bound_p >= w.sigma_p * (1 - tol)
    # the reported configurations attain the reported values and lie in the travels
    qr = np.array([w.q_r[v] for v in chain.variables])
    qp = np.array([w.q_p[v] for v in chain.variables])
    assert np.all(qr >= lo) and np.all(qr <= hi) and np.all(qp >= lo) and np.all(qp <= hi)
    assert sigma(chain, qr)[0] == pytest.approx(w.sigma_r, rel=1e-9, abs=1e-18)
    assert sigma(chain, qp)[1] == pytest.approx(w.sigma_p, rel=1e-9, abs=1e-18)


# ---------------------------------------------------------------------------
# generated kernels against complex step


@pytest.fixture(scope="module", autouse=True)
def kernel_cache(tmp_path_factory):
    """Kernels generated for random chains go to a temporary cache, not the user's."""
    path = tmp_path_factory.mktemp("kernel-cache")
    old = os.environ.get("KINSENS_CACHE")
    os.environ["KINSENS_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("KINSENS_CACHE", None)
    else:
        os.environ["KINSENS_CACHE"] = old


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(spec=chain_rows(1, 10))
def test_kernel_jacobian_equals_complex_step(spec, kernel_cache):
    from kinsens.codegen import kernels

    rows, convention = spec
    chain = build(rows, convention)
    try:
        kernel = kernels.load(chain)
    except ChainError as exc:  # general twists on many stages: refused by size, by design
        assert too_large(exc), exc
        reject()
    rng = np.random.default_rng(chain.n)
    Q = np.array([random_q(chain, rng) for _ in range(3)])
    J = kernel.jacobian(Q)
    assert J.shape == (3, 6, chain.n)
    for q, j in zip(Q, J):
        np.testing.assert_allclose(j, complex_step_jacobian(chain, q), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------
# atomic writes: a generate killed at any moment leaves the old module or the new one

_SLOW_GENERATE = r"""
import os, sys, time
real_fsync = os.fsync
def slow_fsync(fd):
    print("fsync", flush=True)  # the new text is written to the temporary file, not yet renamed
    time.sleep(float(os.environ["SLOW_FSYNC"]))
    real_fsync(fd)
os.fsync = slow_fsync
import kinsens.codegen.render, kinsens.model.symbolic  # imports done before we say ready
from kinsens.cli import main
print("ready", flush=True)
sys.exit(main(["generate", sys.argv[1], "--out", sys.argv[2]]))
"""


def test_generate_killed_leaves_old_or_new(tmp_path):
    from kinsens.codegen import render as codegen
    from kinsens.model.chain import load_chain

    old_data = valid_chain_data()
    new_data = valid_chain_data()
    new_data["stages"][0]["alpha"] = "pi/3"  # another kinematic form, the same module name
    (tmp_path / "old.toml").write_text(dumps(old_data))
    (tmp_path / "new.toml").write_text(dumps(new_data))
    out = tmp_path / "out"
    old_chain, new_chain = load_chain(tmp_path / "old.toml"), load_chain(tmp_path / "new.toml")
    old_text, new_text = codegen.render(old_chain), codegen.render(new_chain)
    assert old_text != new_text
    module = codegen.module_path(old_chain, out)
    script = tmp_path / "slow_generate.py"
    script.write_text(_SLOW_GENERATE)
    env = dict(os.environ, KINSENS_CACHE=str(tmp_path / "cache"))
    rnd = random.Random(1234)
    # how each attempt ends: run to completion; SIGKILL between the write and the
    # rename (signalled by the patched fsync); SIGKILL at random moments
    plans = ["finish", "at-fsync", "random", "random"]
    outcomes = []
    for plan in plans:
        codegen.generate(old_chain, out)
        assert module.read_text() == old_text
        env["SLOW_FSYNC"] = "0.2" if plan == "finish" else "3"
        proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "new.toml"), str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        assert proc.stdout.readline().strip() == "ready"
        if plan == "finish":
            assert proc.wait(timeout=120) == 0, proc.stderr.read()
        else:
            if plan == "at-fsync":
                assert proc.stdout.readline().strip() == "fsync"
            else:
                time.sleep(rnd.uniform(0.0, 1.0))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
        text = module.read_text()
        assert text in (old_text, new_text), f"torn module ({plan})"
        outcomes.append("new" if text == new_text else "old")
        for path in out.glob("*.py"):
            ast.parse(path.read_text())
            header = codegen.read_header(path)
            assert header is not None and header["body-ok"] == "yes", path
        for stray in out.glob(".*.tmp"):  # a temporary file killed before its rename is not a module
            stray.unlink()
    assert outcomes[0] == "new"  # the unkilled run did replace the module
    assert outcomes[1] == "old"  # killed after writing the temporary file, before the rename
