"""kinsens design: assembly, constraints, grouping, ranking, workers, resume, bad inputs."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinsens.cli import main
from kinsens.model.chain import load_chain
from kinsens.studies.design import design, load_design, parse_design

SPEC = """
name = "small"
[parameters]
L = "60 mm"

[[stages]]
name = "x"
joint = "prismatic"
variable = "d_x"
axis = [1, 0, 0]
height = "40 mm"
range = ["0 mm", "300 mm"]
repeatability = "3 um"

[[stages]]
name = "z"
joint = "prismatic"
variable = "d_z"
axis = [0, 0, 1]
height = "30 mm"
range = ["0 mm", "25 mm"]
repeatability = "0.1 um"

[[stages]]
name = "tilt"
joint = "revolute"
variable = "theta_t"
axis = [0, 1, 0]
height = "25 mm"
axis_height = "35 mm"
range = ["-20 deg", "20 deg"]
repeatability = "20 urad"

[[stages]]
name = "rot"
joint = "revolute"
variable = "theta_z"
axis = [0, 0, 1]
height = "20 mm"
axis_height = "1 cm"
range = ["-180 deg", "180 deg"]
repeatability = "35 urad"

[tool]
origin = ["5 mm", "0", "L"]

[scenarios]
all = ["x", "z", "tilt", "rot"]
rotary = ["tilt", "rot"]
"""

# SI values of the spec above, written independently of the parser
H = {"x": 0.040, "z": 0.030, "tilt": 0.025, "rot": 0.020}
A = {"x": 0.0, "z": 0.0, "tilt": 0.035, "rot": 0.010}
AXIS = {"x": (1, 0, 0), "z": (0, 0, 1), "tilt": (0, 1, 0), "rot": (0, 0, 1)}
KIND = {"x": "P", "z": "P", "tilt": "R", "rot": "R"}
TOOL = (0.005, 0.0, 0.060)


def _write(tmp_path: Path, text: str = SPEC, name: str = "d.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _tf(order, q):
    """Tool position by an explicit product of 4x4 transforms (Rodrigues), the issue's assembly rule."""

    def T(v):
        m = np.eye(4)
        m[:3, 3] = v
        return m

    def R(u, t):
        u = np.array(u, float)
        K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        m = np.eye(4)
        m[:3, :3] = np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K
        return m

    F = np.eye(4)
    for k, n in enumerate(order):
        z = A[n] if k == 0 else H[order[k - 1]] - A[order[k - 1]] + A[n]
        F = F @ T([0, 0, z])
        F = F @ (T(np.array(AXIS[n]) * q[n]) if KIND[n] == "P" else R(AXIS[n], q[n]))
    top = order[-1]
    F = F @ T([TOOL[0], TOOL[1], H[top] - A[top] + TOOL[2]])
    return F[:3, 3]


@settings(max_examples=12, deadline=None)
@given(perm=st.permutations(["x", "z", "tilt", "rot"]), seed=st.integers(0, 2**31 - 1))
def test_assembly_matches_product_of_transforms(tmp_path_factory, perm, seed):
    from kinsens.codegen.kernels import load

    spec = parse_design(SPEC, file="d.toml")
    chain = spec.chain(perm)
    rng = np.random.default_rng(seed)
    q = {"x": rng.uniform(0, 0.3), "z": rng.uniform(0, 0.025), "tilt": rng.uniform(-0.3, 0.3), "rot": rng.uniform(-3, 3)}
    Q = np.array([[q[s.name] for s in chain.stages]])
    p = load(chain).position(Q, dict(chain.parameters))[0]
    ref = _tf(perm, q)
    assert np.allclose(p, ref, rtol=0, atol=1e-12)
    # J_v by central differences of the independent product
    J = load(chain).jacobian(Q, dict(chain.parameters))[0]
    for k, s in enumerate(chain.stages):
        h = 1e-6
        qp, qm = dict(q), dict(q)
        qp[s.name] += h
        qm[s.name] -= h
        fd = (_tf(perm, qp) - _tf(perm, qm)) / (2 * h)
        assert np.allclose(J[:3, k], fd, rtol=0, atol=1e-7)


def test_origins_written_as_the_user_wrote_them():
    spec = parse_design(SPEC, file="d.toml")
    text = spec.chain_text(("tilt", "rot", "x", "z"))
    assert 'origin = ["0", "0", "35 mm"]' in text
    assert 'origin = ["0", "0", "25 mm - 35 mm + 1 cm"]' in text
    assert 'origin = ["0", "0", "20 mm - 1 cm"]' in text
    assert 'origin = ["5 mm", "0", "30 mm + L"]' in text


def _constraint_spec(extra: str) -> str:
    return SPEC + "\n[search]\n" + extra


@pytest.mark.parametrize(
    "extra, keep",
    [
        ("fixed = { x = 1 }", lambda o: o[0] == "x"),
        ("fixed = { x = 1, rot = 4 }", lambda o: o[0] == "x" and o[3] == "rot"),
        ('above = [["rot", "tilt"]]', lambda o: o.index("rot") > o.index("tilt")),
        ('above = [["rot", "tilt"], ["tilt", "z"]]', lambda o: o.index("rot") > o.index("tilt") > o.index("z")),
        ('fixed = { z = 2 }\nabove = [["x", "rot"]]', lambda o: o[1] == "z" and o.index("x") > o.index("rot")),
    ],
)
def test_constraint_counts_against_itertools(extra, keep):
    spec = parse_design(_constraint_spec(extra), file="d.toml")
    expected = [o for o in itertools.permutations(["x", "z", "tilt", "rot"]) if keep(o)]
    assert list(spec.orderings()) == expected
    assert spec.count() == len(expected)


@pytest.mark.parametrize(
    "text, needle",
    [
        (_constraint_spec("fixed = { nope = 1 }"), "search.fixed.nope: unknown stage"),
        (_constraint_spec('above = [["rot", "nope"]]'), "search.above[0]: unknown stage 'nope'"),
        (_constraint_spec('above = [["rot", "tilt"], ["tilt", "rot"]]'), "search: the constraints are contradictory"),
        (_constraint_spec("fixed = { x = 1, z = 1 }"), "search.fixed.z: position 1 is already given to x"),
        (_constraint_spec("fixed = { x = 5 }"), "search.fixed.x: position 5 out of range 1-4"),
        (_constraint_spec("fixed = { x = 0 }"), "search.fixed.x: position 0 out of range"),
        (_constraint_spec('fixed = { x = 4 }\nabove = [["rot", "x"]]'), "search: the constraints are contradictory"),
        (SPEC.replace('name = "z"', 'name = "x"'), "stages[1].name: duplicate stage name 'x'"),
        (SPEC.replace('axis_height = "35 mm"\n', ""), "stages[2].axis_height: missing required key"),
        (SPEC.replace('height = "40 mm"', 'height = "-4 mm"'), "stages[0].height: negative height"),
        (SPEC.replace('height = "40 mm"', 'height = "4 deg"'), "stages[0].height: "),
        (SPEC.replace('height = "25 mm"', 'height = "2 * Q"'), "stages[2].height: "),
        (SPEC.replace('L = "60 mm"', 'L = "60 parsecs"'), "parameters.L"),
        (SPEC.replace('origin = ["5 mm", "0", "L"]', 'origin = ["5 mm", "0", "1 deg"]'), "tool.origin[2]"),
    ],
)
def test_bad_inputs_one_line_exit_2_nothing_written(tmp_path, capsys, text, needle):
    p = _write(tmp_path, text)
    assert main(["design", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "d.toml" in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d.toml"]


def test_write_refuses_an_ordering_against_the_constraints(tmp_path, capsys):
    p = _write(tmp_path, _constraint_spec("fixed = { x = 1 }"))
    assert main(["design", str(p), "--write", "z>x>tilt>rot", "--out", str(tmp_path / "c.toml")]) == 2
    assert "fixed puts x at position 1" in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()


@pytest.fixture(scope="module")
def run_small(tmp_path_factory):
    d = tmp_path_factory.mktemp("design")
    p = _write(d)
    rc = main(["design", str(p), "--top", "2"])
    with open(d / "d.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return d, p, rc, rows


def test_rows_ranked_grouped_and_equal_to_the_written_chain(run_small, capsys):
    from kinsens.studies.reproduce import kinematically_identical

    d, p, rc, rows = run_small
    assert rc == 0
    assert [r["scenario"] for r in rows] == ["all"] * 24 + ["rotary"] * 24
    assert {r["order"] for r in rows[:24]} == {">".join(o) for o in itertools.permutations(["x", "z", "tilt", "rot"])}
    for scen in ("all", "rotary"):
        part = [r for r in rows if r["scenario"] == scen]
        assert [int(r["rank"]) for r in part] == list(range(1, 25))
        keys = [(float(r["sigma_p_um"]), float(r["sigma_r_mdeg"]), r["order"]) for r in part]
        assert keys == sorted(keys)
        assert all(r["certified"] == "true" for r in part)
    # every row against the chain --write gives for that ordering (sigma of that chain)
    chains = {}
    for r in rows:
        if r["order"] not in chains:
            out = d / f"c{len(chains)}.toml"
            assert main(["design", str(p), "--write", r["order"], "--out", str(out)]) == 0
            chains[r["order"]] = load_chain(out)
        capsys.readouterr()
        assert main(["sigma", str(d / f"c{list(chains).index(r['order'])}.toml"), "--scenario", r["scenario"], "--json"]) == 0
        s = json.loads(capsys.readouterr().out)
        for col in ("sigma_p_um", "sigma_r_mdeg", "bound_p_um", "bound_r_mdeg"):
            assert math.isclose(float(r[col]), s[col], rel_tol=1e-9, abs_tol=1e-12), (r, col, s[col])
        assert s["certified"] is True
    # groups: identical kinematics inside, different between (checked symbolically on samples)
    part = rows[:24]
    by_group: dict[str, list[str]] = {}
    for r in part:
        by_group.setdefault(r["group"], []).append(r["order"])
    assert len(by_group) < 24
    for members in by_group.values():
        if len(members) > 1:
            assert kinematically_identical(chains[members[0]], chains[members[-1]])
    reps = [m[0] for m in by_group.values()]
    for a, b in list(itertools.combinations(reps, 2))[:6]:
        assert not kinematically_identical(chains[a], chains[b])


def test_two_workers_and_resume_give_identical_output(run_small, tmp_path):
    d, p, _, rows = run_small
    q = _write(tmp_path, p.read_text())
    assert main(["design", str(q), "--workers", "2", "--out", str(tmp_path / "w2.csv")]) == 0
    assert (tmp_path / "w2.csv").read_text() == (d / "d.csv").read_text()
    # an interrupted run: keep the first 5 records of a progress file, then resume
    assert main(["design", str(q), "--out", str(tmp_path / "r.json")]) == 0
    full = json.loads((tmp_path / "r.json").read_text())
    assert [r["order"] for r in full["rows"]] == [r["order"] for r in rows]
    import kinsens

    res = kinsens.design(load_design(q), ["rotary"])
    partial = tmp_path / "r2.csv.partial.jsonl"
    from kinsens.studies.batch import execution as batch_mod

    # write a progress file of the first cases of a real run, as an interrupted run leaves it
    lines = []
    orig = batch_mod.Recorder.add

    def add(self, items):
        orig(self, items)
        if self.fh is not None and len(self.results) >= 5:
            raise KeyboardInterrupt

    batch_mod.Recorder.add = add
    try:
        with pytest.raises(KeyboardInterrupt):
            design(load_design(q), out=tmp_path / "r2.csv")
    finally:
        batch_mod.Recorder.add = orig
    lines = partial.read_text().splitlines()
    assert len(lines) >= 5 and not (tmp_path / "r2.csv").exists()
    assert main(["design", str(q), "--out", str(tmp_path / "r2.csv")]) == 2  # refuses without --resume
    res2 = design(load_design(q), out=tmp_path / "r2.csv", resume=True)
    assert res2.resumed >= 5 and res2.computed + res2.resumed == res2.groups * 2
    assert (tmp_path / "r2.csv").read_text() == (d / "d.csv").read_text()
    assert not partial.exists()
    assert res.scenarios == ("rotary",) and res.orderings == 24


def test_errors_give_budget_columns_equal_to_the_written_chains_budget(tmp_path, capsys):
    import kinsens
    from kinsens.model.chain import load_chain

    text = SPEC.replace('repeatability = "20 urad"', 'repeatability = "20 urad"\nerrors = { rx = "10 urad", dx = "1 um" }')
    p = _write(tmp_path, text)
    out = tmp_path / "rows.json"
    assert main(["design", str(p), "--scenario", "all", "--objective", "budget_p", "--out", str(out)]) in (0, 1)
    doc = json.loads(out.read_text())
    assert "budget_p_um" in doc["columns"] and "rss_p_um" in doc["columns"]
    rows = doc["rows"]
    assert [r["rank"] for r in rows] == list(range(1, len(rows) + 1))
    assert all(a["budget_p_um"] <= b["budget_p_um"] for a, b in zip(rows, rows[1:]))
    # two rows: the budget of the chain --write gives for that ordering, computed directly
    for row in (rows[0], rows[-1]):
        chain_file = tmp_path / "one.toml"
        assert main(["design", str(p), "--write", row["order"], "--out", str(chain_file)]) == 0
        capsys.readouterr()
        b = kinsens.budget(load_chain(chain_file), "all")
        assert row["budget_p_um"] == pytest.approx(b.position.worst_case * 1e6, rel=1e-9)
        assert row["budget_r_mdeg"] == pytest.approx(math.degrees(b.rotation.worst_case) * 1e3, rel=1e-9)
    # a budget objective needs a stage with errors in the scenario
    p = _write(tmp_path, SPEC, "e.toml")
    assert main(["design", str(p), "--objective", "budget_p"]) == 2
    assert "no stage with [stages.errors]" in capsys.readouterr().err


def test_scenarios_in_the_order_given_top_k_printed(tmp_path, capsys):
    p = _write(tmp_path)
    out = tmp_path / "o.json"
    rc = main(["design", str(p), "--scenario", "rotary", "--scenario", "all", "--top", "2", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert text.index("scenario rotary") < text.index("scenario all")
    assert sum(1 for line in text.splitlines() if line.strip().startswith(("1 ", "2 "))) == 4
    doc = json.loads(out.read_text())
    assert [r["scenario"] for r in doc["rows"]] == ["rotary"] * 24 + ["all"] * 24
    assert doc["columns"][:4] == ["scenario", "rank", "order", "group"]
    assert main(["design", str(p), "--scenario", "nope"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, needle",
    [
        (SPEC + "\n[search]\nbelow = []\n", "search.below: unknown key"),
        (SPEC.replace('height = "40 mm"', 'height = "40 mm"\ncolour = "red"'), "stages[0].colour: unknown key"),
        (SPEC.replace('height = "40 mm"\n', ""), "stages[0].height: missing required key"),
        (SPEC.replace('height = "30 mm"', 'height = "30 mm"\naxis_height = "1 mm"'), "stages[1].axis_height: only revolute"),
        (SPEC.replace('axis = [0, 1, 0]', 'axis = [0, 0, 0]'), "stages[2].axis: the axis is the zero vector"),
    ],
)
def test_more_bad_inputs(tmp_path, capsys, text, needle):
    p = _write(tmp_path, text)
    assert main(["design", str(p)]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d.toml"]


def test_dask_scheduler_gives_the_same_rows(run_small, tmp_path):
    distributed = pytest.importorskip("distributed")
    d, p, _, _ = run_small
    spec = load_design(p)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        res = design(spec, out=tmp_path / "dask.csv", scheduler=cluster.scheduler_address)
    assert res.where.startswith("dask scheduler")
    assert (tmp_path / "dask.csv").read_text() == (d / "d.csv").read_text()


def test_exit_status_1_when_a_row_is_not_certified(tmp_path, monkeypatch, capsys):
    import dataclasses

    from kinsens.studies.batch import worker as batch_mod

    real = batch_mod.search_result

    def uncertified(w):
        out = real(w)
        return dataclasses.replace(out, certified=out.certified and "tilt" not in w.active)

    monkeypatch.setattr(batch_mod, "search_result", uncertified)
    p = _write(tmp_path)
    assert main(["design", str(p), "--scenario", "rotary", "--top", "1"]) == 1
    with open(tmp_path / "d.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 24 and all(r["certified"] == "false" for r in rows)
    assert "NO" in capsys.readouterr().out


# ---------------------------------------------------------------------------
# issue 32: the limit is on the orderings the constraints allow, not on the stage count


def _linear_spec(n: int, search: str = "") -> str:
    axes = ["[1, 0, 0]", "[0, 1, 0]", "[0, 0, 1]"]
    stages = "".join(
        f'[[stages]]\nname = "s{i}"\njoint = "prismatic"\nvariable = "d{i}"\naxis = {axes[i % 3]}\n'
        f'height = "{10 + i} mm"\nrange = ["0 mm", "10 mm"]\nrepeatability = "1 um"\n\n'
        for i in range(n)
    )
    return f'name = "long"\n\n{stages}[scenarios]\nall = [{", ".join(f"{chr(34)}s{i}{chr(34)}" for i in range(n))}]\n' + search


def test_ten_stages_with_eight_fixed_leave_two_orderings():
    import time

    fixed = ", ".join(f"s{i} = {i + 1}" for i in range(8))
    t0 = time.perf_counter()
    spec = parse_design(_linear_spec(10, f"[search]\nfixed = {{ {fixed} }}\n"), file="d.toml")
    assert spec.count() == 2
    assert [o[8:] for o in spec.orderings()] == [("s8", "s9"), ("s9", "s8")]
    assert time.perf_counter() - t0 < 10


@pytest.mark.parametrize(
    "n, search, count",
    [
        (10, "", 3628800),
        (11, "[search]\nfixed = { s0 = 1 }\n", 3628800),
        (12, '[search]\nfixed = { s0 = 1, s1 = 2 }\nabove = [["s2", "s3"]]\n', 1814400),
    ],
)
def test_too_many_orderings_one_line_with_the_count(tmp_path, capsys, n, search, count):
    p = _write(tmp_path, _linear_spec(n, search))
    assert main(["design", str(p)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "d.toml" in err, err
    assert f"{count} orderings" in err and "at most 362880" in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d.toml"]


def test_constraint_counts_match_itertools_on_six_stages():
    search = '[search]\nfixed = { s1 = 3 }\nabove = [["s0", "s4"], ["s5", "s0"]]\n'
    spec = parse_design(_linear_spec(6, search), file="d.toml")
    names = [f"s{i}" for i in range(6)]
    expected = [o for o in itertools.permutations(names)
                if o[2] == "s1" and o.index("s0") > o.index("s4") and o.index("s5") > o.index("s0")]
    assert list(spec.orderings()) == expected and spec.count() == len(expected)
