"""Tests of kinsens reproduce: the paper's Eqs. 11-16 and Table 3 recomputed."""

from __future__ import annotations

import json
import math

import pytest
import sympy

from kinsens.cli import main
from kinsens.model.chain import load_chain
from kinsens.model.symbolic import derive
from kinsens.studies.reproduce import PAPER, kinematically_identical, reproduce_rows

ROW_KEYS = {"arrangement", "scenario", "paper", "computed", "status", "note"}
VALUE_KEYS = {"sigma_r_mdeg", "sigma_p_um"}


@pytest.fixture(scope="module")
def rows():
    return reproduce_rows(notes=True)


def test_sixteen_rows_certified(rows):
    assert len(rows) == 16
    assert {(r["arrangement"], r["scenario"]) for r in rows} == {(p.arrangement, p.scenario) for p in PAPER}
    for r in rows:
        assert ROW_KEYS <= set(r)
        assert set(r["paper"]) == VALUE_KEYS and set(r["computed"]) == VALUE_KEYS
        assert r["certified"] is True
        assert r["bound"]["sigma_p_um"] >= r["computed"]["sigma_p_um"]
        assert r["bound"]["sigma_r_mdeg"] >= r["computed"]["sigma_r_mdeg"]


def test_status_is_rounding_of_computed_values(rows):
    for r in rows:
        same = round(r["computed"]["sigma_r_mdeg"], 1) == r["paper"]["sigma_r_mdeg"] and round(
            r["computed"]["sigma_p_um"], 2
        ) == r["paper"]["sigma_p_um"]
        assert r["status"] == ("match" if same else "differs")
        if r["status"] == "differs":
            assert "computed" in r["note"] and "printed" in r["note"]


def test_every_pppp_rt_rz_figure_of_eqs_11_16_reproduced(rows):
    main_rows = [r for r in rows if r["arrangement"] == "PPPP-Rt-Rz"]
    assert {r["scenario"] for r in main_rows} == {"all-coarse", "all-fine", "linear-coarse", "linear-fine", "rotary", "tilt"}
    for r in main_rows:
        assert r["status"] == "match", r


def test_all_fine_note_mentions_the_tilt_travel(rows):
    (r,) = [r for r in rows if r["arrangement"] == "PPPP-Rt-Rz" and r["scenario"] == "all-fine"]
    assert "tilt travel" in r["note"] and "Table 1" in r["note"]
    # the maximum is inside the assumed +-45 deg travel, near 33.7 deg = atan(0.1 / 0.15) (z and x_fine repeatabilities)
    theta = abs(r["argmax"]["q_p"]["theta_t"])
    assert theta == pytest.approx(math.atan2(0.1, 0.15), abs=1e-4)


def test_identical_arrangements_have_identical_rows(rows):
    by = {(r["arrangement"], r["scenario"]): r for r in rows}
    for scenario in ("all-coarse", "all-fine", "linear-coarse", "linear-fine", "rotary"):
        a, b = by[("PPPP-Rz-Rt", scenario)], by[("PPP-Rz-P-Rt", scenario)]
        assert a["computed"]["sigma_p_um"] == pytest.approx(b["computed"]["sigma_p_um"], rel=1e-9)
        assert a["computed"]["sigma_r_mdeg"] == pytest.approx(b["computed"]["sigma_r_mdeg"], rel=1e-9, abs=1e-15)
    # the paper prints different sigma_p for them (all-coarse): the note says why they cannot both hold
    for name in ("PPPP-Rz-Rt", "PPP-Rz-P-Rt"):
        note = by[(name, "all-coarse")]["note"]
        assert "kinematically identical" in note


def test_kinematic_identity_by_stage_name():
    a, b, c = load_chain("PPPP-Rz-Rt"), load_chain("PPP-Rz-P-Rt"), load_chain("PPPP-Rt-Rz")
    assert kinematically_identical(a, b)
    assert kinematically_identical(b, a)
    assert not kinematically_identical(a, c)  # rotation stage on top vs below the tilt: different J
    # independent check of the identity: d and J columns by stage name, numerically at a random point
    ma, mb = derive(a), derive(b)
    subs = {s.symbol: v for s, v in zip(a.stages, (0.1, 0.02, 0.003, 0.004, 0.7, -0.3))}
    subs_b = {b.stages[b.stage_index(s.name)].symbol: subs[s.symbol] for s in a.stages}
    params = {sympy.Symbol(k, real=True): v for k, v in a.parameters.items()}
    for r in range(3):
        assert float(ma.position[r].subs(subs).subs(params)) == pytest.approx(float(mb.position[r].subs(subs_b).subs(params)))
    for s in a.stages:
        ia, ib = a.stage_index(s.name), b.stage_index(s.name)
        for r in range(3):
            va = float(ma.jacobian_v[r, ia].subs(subs).subs(params))
            vb = float(mb.jacobian_v[r, ib].subs(subs_b).subs(params))
            assert va == pytest.approx(vb, abs=1e-15)


def test_cli_reproduce_json_and_markdown(capsys):
    assert main(["reproduce", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"rows", "units"}  # every JSON document has its units table
    assert len(data["rows"]) == 16
    for r in data["rows"]:
        assert ROW_KEYS <= set(r)
        assert r["status"] in ("match", "differs")
    assert main(["reproduce", "--markdown"]) == 0
    md = capsys.readouterr().out
    assert md.startswith("| arrangement |") and md.count("\n") >= 17


def test_cli_reproduce_plot_needs_png(capsys, tmp_path):
    assert main(["reproduce", "--plot", str(tmp_path / "x.jpg")]) == 2  # .png, .svg and .pdf are the figure formats
    err = capsys.readouterr().err
    assert err.startswith("error:") and ".png" in err and ".svg" in err and ".pdf" in err


def test_cli_reproduce_plot_calls_reproduce_chart(monkeypatch, capsys, tmp_path, rows):
    import kinsens.plots
    import kinsens.studies.reproduce

    calls = []
    monkeypatch.setattr(kinsens.studies.reproduce, "reproduce_rows", lambda: rows)
    monkeypatch.setattr(kinsens.plots, "reproduce_chart", lambda r, path: calls.append((r, path)))
    out = tmp_path / "chart.png"
    assert main(["reproduce", "--plot", str(out)]) == 0
    assert calls == [(rows, str(out))]
    assert "PPPP-Rt-Rz" in capsys.readouterr().out


def test_cli_reproduce_plot_without_chart_function_exits_2(monkeypatch, capsys, tmp_path, rows):
    import kinsens.plots
    import kinsens.studies.reproduce

    monkeypatch.setattr(kinsens.studies.reproduce, "reproduce_rows", lambda: rows)
    monkeypatch.delattr(kinsens.plots, "reproduce_chart")
    assert main(["reproduce", "--plot", str(tmp_path / "chart.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "reproduce_chart" in err
