"""Chain files: loading the built-ins (in any letter case) and changed copies of them, and a
failing example for each validation rule, each one short line naming the file (among them entries
whose derivative is not provably finite over the travel, huge numbers, very long keys)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
from conftest import BAD_CHAIN_CASES, BUILTINS, _chain, _one_line, _tilt_sigma_p, dumps, run, valid_chain_data

from kinsens import ChainError, load_chain
from kinsens.core.errors import UsageError
from kinsens.model.chain import (
    BUILTIN_FILES,
    MAX_FILE_BYTES,
    MAX_STAGES,
    builtin_chains,
    chain_from_rows,
    module_name,
    parse_chain,
)

NOTES_REPEATABILITY = {
    "x_coarse": 3e-6, "y": 0.15e-6, "x_fine": 0.15e-6, "z": 0.1e-6, "tilt": 113e-6, "rot": 35e-6,
}
NOTES_SCENARIOS = {
    "all-coarse": {"x_coarse", "y", "z", "tilt", "rot"},
    "all-fine": {"y", "x_fine", "z", "tilt", "rot"},
    "linear-coarse": {"x_coarse", "y", "z"},
    "linear-fine": {"y", "x_fine", "z"},
    "rotary": {"tilt", "rot"},
    "tilt": {"tilt"},
}
VARIABLES = {"x_coarse": "d_x1", "y": "d_y", "x_fine": "d_x2", "z": "d_z", "tilt": "theta_t", "rot": "theta_z"}


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins(name):
    chain = load_chain(name)
    assert chain.name == name and chain.n == 6
    assert set(chain.stage_names) == set(NOTES_REPEATABILITY)
    assert dict(chain.parameters) == pytest.approx({"l1": 0.45, "l2": 0.06}, rel=1e-15)
    for stage in chain.stages:
        assert stage.variable == VARIABLES[stage.name]
        assert stage.repeatability == pytest.approx(NOTES_REPEATABILITY[stage.name], rel=1e-12)
        assert stage.joint == ("revolute" if stage.name in ("tilt", "rot") else "prismatic")
        lo, hi = stage.range
        assert lo < hi and math.isfinite(lo) and math.isfinite(hi)
    assert {k: set(v) for k, v in chain.scenarios.items()} == NOTES_SCENARIOS
    assert chain.source and chain.source.endswith(BUILTIN_FILES[name])
    assert chain.description  # travels are assumptions, said so in the description
    assert load_chain(chain.source) == chain


def test_builtin_names_and_modules():
    assert builtin_chains() == BUILTINS
    assert module_name("PPPP-Rt-Rz") == "pppp_rt_rz"
    assert module_name("PPP-Rz-P-Rt") == "ppp_rz_p_rt"
    assert module_name("3-axis") == "chain_3_axis"


def test_resolve_active_and_rho():
    chain = load_chain("PPPP-Rt-Rz")
    assert chain.resolve_active(None) == chain.stage_names
    assert chain.resolve_active("rotary") == ("tilt", "rot")
    assert chain.resolve_active(["rot", "y"]) == ("y", "rot")  # stage order
    rho = chain.rho("tilt")
    assert rho == tuple(113e-6 if n == "tilt" else 0.0 for n in chain.stage_names)
    with pytest.raises(UsageError, match="unknown scenario 'nope'.*known: all-coarse"):
        chain.resolve_active("nope")
    with pytest.raises(UsageError, match="unknown stage 'q'.*known: x_coarse"):
        chain.resolve_active(["q"])


def test_with_parameters_and_repeatabilities():
    chain = load_chain("PPPP-Rt-Rz")
    other = chain.with_parameters({"l2": 0.1})
    assert other.parameters["l2"] == 0.1 and chain.parameters["l2"] == 0.06
    assert other.structure_hash() == chain.structure_hash()
    assert other.content_hash() != chain.content_hash()
    rep = chain.with_repeatabilities({"tilt": 1e-6})
    assert rep.stages[chain.stage_index("tilt")].repeatability == 1e-6
    for bad in (0.0, -1e-6, math.nan, math.inf):
        with pytest.raises(UsageError):
            chain.with_repeatabilities({"tilt": bad})
    with pytest.raises(UsageError):
        chain.with_parameters({"l3": 1.0})
    with pytest.raises(UsageError):
        chain.with_parameters({"l1": math.nan})


def test_structure_hash_sees_the_form_only():
    a, b, c = (load_chain(n) for n in BUILTINS)
    assert len({a.structure_hash(), b.structure_hash(), c.structure_hash()}) == 3


def test_valid_example_loads(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(dumps(valid_chain_data()))
    chain = load_chain(path)
    assert chain.stage_names == ("x", "tilt") and chain.scenarios == {"tilt-only": ("tilt",)}
    assert chain.stages[0].range == (0.0, pytest.approx(0.1, rel=1e-15))


@pytest.mark.parametrize("case", BAD_CHAIN_CASES, ids=[c[0] for c in BAD_CHAIN_CASES])
def test_each_rule_has_a_failing_example(case, tmp_path):
    _, mutate, where, what = case
    data = copy.deepcopy(valid_chain_data())
    mutate(data)
    path = tmp_path / "bad.toml"
    path.write_text(dumps(data), encoding="utf-8")
    with pytest.raises(ChainError) as info:
        load_chain(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {where}: "), message
    assert what in message, message
    assert "\n" not in message and "\r" not in message
    assert info.value.file == str(path) and info.value.where == where
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "text, what",
    [
        ("", "empty chain file"),
        ("# only a comment\n", "empty chain file"),
        ("name = ", "invalid TOML"),
        ("name = 'a'\nname = 'b'\n", "invalid TOML"),
        ("[[stages]\n", "invalid TOML"),
        ("x = " + "[" * 100_000, "invalid TOML"),
        ("x = " + "{a = " * 50_000, "invalid TOML"),
        ("x = " + "1" * 5000, "invalid TOML"),
        ("\x00", "invalid TOML"),
    ],
)
def test_not_toml(text, what):
    with pytest.raises(ChainError, match=what) as info:
        parse_chain(text, "t.toml")
    assert str(info.value).startswith("t.toml: ")


def test_file_problems(tmp_path):
    with pytest.raises(ChainError, match="no such chain file.*PPPP-Rt-Rz"):
        load_chain(tmp_path / "missing.toml")
    with pytest.raises(ChainError, match="is a directory"):
        load_chain(tmp_path)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(ChainError, match="larger than"):
        load_chain(big)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b"name = '\xe9'\n")
    with pytest.raises(ChainError, match="not UTF-8"):
        load_chain(latin)
    with pytest.raises(ChainError, match="not a valid file path"):
        load_chain("a\x00b.toml")


def test_too_many_stages():
    row = valid_chain_data()["stages"][0]
    rows = [dict(row, name=f"s{i}", variable=f"q{i}", d=f"q{i}") for i in range(MAX_STAGES + 1)]
    with pytest.raises(ChainError, match=f"more than {MAX_STAGES} stages"):
        chain_from_rows("long", rows)
    assert chain_from_rows("ok", rows[:MAX_STAGES]).n == MAX_STAGES


def test_chain_from_rows_validates_like_a_file():
    data = valid_chain_data()
    chain = chain_from_rows("t", data["stages"], parameters=data["parameters"], scenarios=data["scenarios"])
    assert chain.stage_names == ("x", "tilt")
    with pytest.raises(ChainError, match=r"<t>: stages\[0\] \(x\).joint"):
        chain_from_rows("t", [dict(data["stages"][0], joint="ball")])
    with pytest.raises(ChainError, match="reflection"):
        chain_from_rows("t", data["stages"][:1], base_rotation=[[1, 0, 0], [0, -1, 0], [0, 0, 1]])


def test_messages_escape_control_characters():
    """A key holding a terminal escape or a tab is shown escaped, on one line."""
    with pytest.raises(ChainError) as info:
        parse_chain('"\\u001b[2Jx\\ty\\nz" = 1\nname = "a"\n', "f.toml")
    message = str(info.value)
    assert message == "f.toml: \\x1b[2Jx\\ty z: unknown key (allowed: base, base_rotation, convention, description, " \
                      "name, parameters, scenarios, stages, tool)"
    assert message.isprintable()


def test_pole_between_the_sampled_points_is_refused():
    # 1/(q - 0.03) is finite at 0, 0.05 and 0.1 m but has a pole at 0.03 m inside the travel
    rows = [
        {
            "name": "s",
            "joint": "prismatic",
            "variable": "q",
            "a": "0",
            "alpha": "0",
            "d": "1 mm * 1 mm/(q - 3/100)",
            "theta": "0",
            "range": ["0 m", "0.1 m"],
            "repeatability": "1 um",
        }
    ]
    with pytest.raises(ChainError, match=r"stages\[0\] \(s\)\.d: not provably finite over the travel"):
        chain_from_rows("pole", rows)
    rows[0]["range"] = ["0.04 m", "0.1 m"]  # the same entry away from the pole is fine
    assert chain_from_rows("pole", rows).n == 1


# ---------------------------------------------------------------------------
# issue 32: a joint axis is dimensionless and exact


def _stack_with_axis(axis: str) -> str:
    return (
        'name = "s"\nconvention = "stack"\n[parameters]\nh = "35 mm"\n'
        '[[stages]]\nname = "x"\njoint = "prismatic"\nvariable = "d"\norigin = ["0", "0", "h"]\n'
        f'axis = {axis}\nrange = ["0 mm", "1 mm"]\nrepeatability = "1 um"\n'
    )


@pytest.mark.parametrize(
    "axis, where, what",
    [
        ('["1 m", "0", "1000 mm"]', "stages[0].axis[0]", "'1 m' has a unit"),
        ('["0", "1", "1 deg"]', "stages[0].axis[2]", "'1 deg' has a unit"),
        ('["0", "1", "sin(30 deg)"]', "stages[0].axis[2]", "'30 deg' has a unit"),
        ('["0", "1 m/1 mm", "0"]', "stages[0].axis[1]", "has a unit"),
    ],
)
def test_units_in_an_axis_are_refused(axis, where, what):
    with pytest.raises(ChainError) as info:
        parse_chain(_stack_with_axis(axis), "s.toml")
    message = str(info.value)
    assert message.startswith(f"s.toml: {where}: ") and what in message, message
    assert "pure number" in message, message


def test_an_axis_stays_exact():
    import sympy

    chain = parse_chain(_stack_with_axis('["1", 0, 1.0]'), "s.toml")
    for matrix in (chain.base_transform, chain.tool_transform, *(st.placement for st in chain.stages)):
        assert not sympy.Matrix(matrix).atoms(sympy.Float), matrix
    for st in chain.stages:
        for e in (*st.axis, st.motion):
            assert not sympy.sympify(e).atoms(sympy.Float), e
    half = sympy.sqrt(2) / 2
    assert any(st.axis == (half, 0, half) for st in chain.stages)  # (1, 0, 1.0) normalized exactly


def test_a_tiny_axis_is_below_the_smallest_accepted_norm():
    with pytest.raises(ChainError) as info:
        parse_chain(_stack_with_axis("[0, 1e-20, 0]"), "s.toml")
    message = str(info.value)
    assert message.startswith("s.toml: stages[0].axis: ") and "below the smallest accepted norm" in message, message
    assert "zero vector" not in message
    with pytest.raises(ChainError, match=r"stages\[0\].axis: the axis is the zero vector"):
        parse_chain(_stack_with_axis("[0, 0, 0]"), "s.toml")


# ---------------------------------------------------------------------------
# stages listed in chain order, built-in names in any letter case (issue 15)


def test_unknown_scenario_stage_listed_in_chain_order(tmp_path):
    data = valid_chain_data()
    data["scenarios"] = {"s": ["zz"]}
    path = tmp_path / "c.toml"
    path.write_text(dumps(data))
    with pytest.raises(ChainError, match=r"\(stages: x, tilt\)"):
        load_chain(path)


def test_builtin_names_in_any_letter_case(capsys):
    assert load_chain("pppp-rt-rz") == load_chain("PPPP-Rt-Rz")
    status, out, _ = run(capsys, "sigma", "ppp-rz-p-rt", "--scenario", "tilt")
    assert status == 0 and out.startswith("PPP-Rz-P-Rt")


# ---------------------------------------------------------------------------
# the README's sweep of changed chains, from Python, runs as printed (issue 15)


def test_readme_sweep_example_runs(capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### Changed chains from Python", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(code, "README.md", "exec"), {})  # the README's own example, not file input
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 6 and all(line.endswith("(certified)") for line in lines)
    # the tilt-only part is l2 * rho; with every fine stage moving sigma_p is larger
    for line in lines:
        l2 = float(line.split("l2 = ")[1].split(" cm")[0]) / 100
        rho = float(line.split("tilt ")[1].split(" urad")[0]) * 1e-6
        value = float(line.split("sigma_p = ")[1].split(" um")[0])
        assert value >= _tilt_sigma_p(l2, rho) * 1e6 - 5e-4


# ---------------------------------------------------------------------------
# Jacobian entries proven finite over the travel (issue 17)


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


# ---------------------------------------------------------------------------
# odd files are one short line naming the file (issue 17)


def test_a_4001_digit_integer_in_base_rotation_is_one_line(sandbox, run_cli):
    data = valid_chain_data()
    data["base_rotation"] = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    text = dumps(data).replace("[1, 0, 0]", "[" + "9" * 4001 + ", 0, 0]", 1)
    (sandbox / "c.toml").write_text(text, encoding="utf-8")
    status, out, err = run_cli("derive", "c.toml")
    _one_line(status, err, "c.toml: base_rotation[0][0]: ", "[-1, 1]")


def test_an_unknown_key_of_half_a_million_characters_gives_a_short_line(sandbox, run_cli):
    key = "k" * 500_000
    data = valid_chain_data()
    text = dumps(data) + f'\n[x]\n{key} = 1\n'
    (sandbox / "c.toml").write_text(text.replace("[x]\n", ""), encoding="utf-8")
    status, out, err = run_cli("derive", "c.toml")
    line = _one_line(status, err, "c.toml: ")
    assert len(line) < 1100
    assert "..." in line
