"""Hardening (issue 17): hostile expressions, the kernel cache, outputs, progress files,
schedulers, signals.

Each test is one defect of the red-team pass, kept fixed.  Where the defect was a
hang, the command runs in a subprocess with a timeout (or under ``signal.alarm``),
so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import _chain, _one_line, dumps, valid_chain_data

import kinsens
from kinsens.core.errors import ChainError, KinsensError, UsageError
from kinsens.model.chain import load_chain, parse_chain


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


# ---------------------------------------------------------------------------
# 9. workers capped


# ---------------------------------------------------------------------------
# 10. two Ctrl-C on a batch with workers: no traceback, every process ends


# ---------------------------------------------------------------------------
# 11. a million cases cost nothing before the first runs; mc --samples is capped


@pytest.mark.parametrize("samples", ["10000001", "99999999999999999999999"])
def test_mc_samples_are_capped(sandbox, run_cli, samples):
    from kinsens.analysis.montecarlo import MAX_SAMPLES

    status, out, err = run_cli("mc", "PPPP-Rt-Rz", "--samples", samples)
    _one_line(status, err, f"limit of {MAX_SAMPLES}")
    assert MAX_SAMPLES == 10_000_000


# ---------------------------------------------------------------------------
# 12. the dask scheduler: bounded handshake, one line for every failure, nothing left behind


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


