"""check-paper and derive: statuses come from symbolic comparisons, JSON layout is pinned."""

from __future__ import annotations

import json

import pytest
import sympy

import kinsens
from kinsens.cli import main
from kinsens.model.expr import symbol
from kinsens.studies import paper

PINNED_CHECKS = {"eq1", "eq2", "eq3", "eq4_v", "eq4_w", "table2_printed"}


@pytest.fixture(scope="module")
def result():
    return paper.check_paper()


def test_statuses_of_the_builtin(result):
    checks = result["checks"]
    assert result["chain"] == "PPPP-Rt-Rz"
    assert set(checks) == PINNED_CHECKS
    assert checks["eq1"]["status"] == "match"
    assert checks["eq3"]["status"] == "match"
    assert checks["eq4_v"]["status"] == "match"
    assert checks["eq4_w"]["status"] == "match-up-to-signs"
    assert checks["eq2"]["status"] == "differs"
    assert checks["table2_printed"]["status"] == "differs"
    for check in checks.values():
        assert set(check) == {"status", "detail"} and check["detail"]


def test_eq2_explained_by_a_base_frame_change(result):
    # Eq. 2 = A R B with axis-aligned A != I: verify the claim independently
    model = kinsens.derive(kinsens.load_chain("PPPP-Rt-Rz"))
    r_paper = paper.paper_equations()["eq2"]
    frames = paper._constant_frame_changes(r_paper, model.rotation, (symbol("theta_t"), symbol("theta_z")))
    assert frames, "some constant frame change exists"
    assert all(a != sympy.eye(3) for a, _ in frames), "no tool-frame change alone maps R onto Eq. 2"
    a, b = frames[0]
    assert sympy.simplify(a * model.rotation * b - r_paper) == sympy.zeros(3, 3)
    assert "base frame other than" in result["checks"]["eq2"]["detail"]


def test_printed_table2_position(result):
    printed = paper.table2_printed_chain(kinsens.load_chain("PPPP-Rt-Rz"))
    d = kinsens.derive(printed).position
    s = {n: symbol(n) for n in ("d_x1", "d_y", "d_x2", "d_z", "theta_t", "l1", "l2")}
    expected = sympy.Matrix(
        [s["d_z"] + s["l1"], s["d_y"] - s["l2"] * sympy.cos(s["theta_t"]), s["d_x1"] + s["d_x2"] + s["l2"] * sympy.sin(s["theta_t"])]
    )
    assert sympy.simplify(d - expected) == sympy.zeros(3, 1)
    assert "link 4 alpha" in result["checks"]["table2_printed"]["detail"]


def test_status_follows_the_comparison():
    # the printed table used as the chain must make eq1 and eq4_v differ
    printed = paper.table2_printed_chain(kinsens.load_chain("PPPP-Rt-Rz"))
    checks = paper.check_paper(printed)["checks"]
    assert checks["eq1"]["status"] == "differs"
    assert checks["eq4_v"]["status"] != "match"


def test_check_paper_cli_json(capsys):
    assert main(["check-paper", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"chain", "checks", "units"}  # every JSON document has its units table (empty here)
    assert set(data["checks"]) == PINNED_CHECKS


def test_check_paper_cli_text(capsys):
    assert main(["check-paper"]) == 0
    out = capsys.readouterr().out
    assert "Eq. 2 (orientation)" in out and "differs" in out


@pytest.mark.parametrize("flag", [[], ["--json"], ["--latex"], ["--base", "--json"]])
def test_derive_cli(capsys, flag):
    assert main(["derive", "PPPP-Rz-Rt", *flag]) == 0
    out = capsys.readouterr().out
    if "--json" in flag:
        data = json.loads(out)
        assert data["chain"] == "PPPP-Rz-Rt"
        assert data["depends_on"] == ["theta_z", "theta_t"]
        assert data["frame"] == ("base" if "--base" in flag else "dh0")
        assert len(data["jacobian_v"]) == 3 and len(data["jacobian_v"][0]) == 6
    elif "--latex" in flag:
        assert "\\cos" in out and "J_{v} &=" in out and out.rstrip().endswith("\\end{align*}")
    else:
        assert "Jacobian depends on: theta_z, theta_t" in out


def test_derive_cli_bad_file(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[stages]]\nname = "s"\n')
    assert main(["derive", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(bad) in err and err.count("\n") == 1
