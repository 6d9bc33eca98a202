"""``kinsens compare`` (kinsens.studies.compare): the table and JSON of several chains over their
scenarios, missing cells, the best value of each scenario marked, exit statuses, and the chart.

Numbers are checked against a closed form: with only the tilt stage moving, sigma_p is the arm
from the tilt axis to the tool point times the tilt's repeatability.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from conftest import _tilt_sigma_p, dumps, run, valid_chain_data

from kinsens.model.chain import load_chain


# ---------------------------------------------------------------------------
# kinsens compare (issue 15)


def _other_chain(tmp_path) -> Path:
    path = tmp_path / "two.toml"
    path.write_text(dumps(valid_chain_data()))
    return path


def test_compare_table_json_and_missing_cells(tmp_path, capsys):
    other = _other_chain(tmp_path)
    status, out, err = run(capsys, "compare", "PPPP-Rt-Rz", str(other), "--scenario", "tilt", "--scenario", "tilt-only", "--json")
    assert status == 0, err
    doc = json.loads(out)
    assert doc["scenarios"] == ["tilt", "tilt-only"] and doc["units"] == {"sigma_r": "mdeg", "sigma_p": "um"}
    rows = {(r["chain"], r["scenario"]): r for r in doc["rows"]}
    assert len(rows) == 4
    tilt = rows[("PPPP-Rt-Rz", "tilt")]
    assert tilt["sigma_p_um"] == pytest.approx(_tilt_sigma_p(0.06, 113e-6) * 1e6, rel=1e-9)
    assert tilt["bound_p_um"] >= tilt["sigma_p_um"] and tilt["certified"] == {"sigma_r": True, "sigma_p": True}
    missing = rows[("PPPP-Rt-Rz", "tilt-only")]
    assert missing["present"] is False and missing["sigma_p_um"] is None and "no scenario 'tilt-only'" in missing["note"]
    # the two-stage chain: sigma_p of the tilt alone is l1 * 100 urad (the arm is l1 = 10 cm)
    assert rows[("two-stage", "tilt-only")]["sigma_p_um"] == pytest.approx(0.1 * 100e-6 * 1e6, rel=1e-9)
    status, out, _ = run(capsys, "compare", "PPPP-Rt-Rz", str(other), "--scenario", "tilt", "--scenario", "tilt-only")
    assert status == 0 and "[1] PPPP-Rt-Rz has no scenario 'tilt-only'" in out


def test_compare_marks_the_best_of_each_scenario(capsys):
    from kinsens.studies.compare import compare

    chains = [load_chain(n) for n in ("PPPP-Rt-Rz", "PPPP-Rz-Rt")]
    result = compare(chains, ["all-fine", "tilt"])
    fine = {c.chain: c for c in result.cells if c.scenario == "all-fine"}
    low = min(fine.values(), key=lambda c: c.values["sigma_p"])
    assert "sigma_p" in low.best and all("sigma_p" not in c.best for c in fine.values() if c is not low)
    # tilt alone: both are l2 * rho_tilt, a tie: nothing marked
    assert all(not c.best for c in result.cells if c.scenario == "tilt")
    assert all(c.values["sigma_p"] == pytest.approx(_tilt_sigma_p(0.06, 113e-6), rel=1e-9) for c in result.cells if c.scenario == "tilt")
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.cells[0].chain = "x"  # type: ignore[misc]


def test_compare_exit_statuses(tmp_path, capsys, monkeypatch):
    assert run(capsys, "compare", "PPPP-Rt-Rz")[0] == 2
    status, _, err = run(capsys, "compare", "PPPP-Rt-Rz", "PPPP-Rz-Rt", "--scenario", "nope")
    assert status == 2 and "in none of the chains" in err
    assert run(capsys, "compare", "PPPP-Rt-Rz", "pppp-rt-rz")[0] == 2  # the same chain twice
    assert run(capsys, "compare", "PPPP-Rt-Rz", "PPPP-Rz-Rt", "--plot", str(tmp_path / "c.jpg"))[0] == 2
    import kinsens.analysis.worstcase as wc

    real = wc.worst_case

    def uncertified(chain, active):
        w = real(chain, active)
        return dataclasses.replace(w, certified=False, p=dataclasses.replace(w.p, certified=False))

    monkeypatch.setattr(wc, "worst_case", uncertified)
    status, out, _ = run(capsys, "compare", "PPPP-Rt-Rz", "PPPP-Rz-Rt", "--scenario", "tilt")
    assert status == 1 and "NO (sigma_p)" in out


def test_compare_chart(tmp_path, capsys):
    other = _other_chain(tmp_path)
    out = tmp_path / "c.png"
    status, _, err = run(capsys, "compare", "PPPP-Rt-Rz", str(other), "--scenario", "tilt", "--scenario", "tilt-only", "--plot", str(out))
    assert status == 0, err
    assert out.read_bytes()[:4] == b"\x89PNG"
    from kinsens import plots
    from kinsens.studies.compare import compare

    result = compare([load_chain("PPPP-Rt-Rz"), load_chain(other)], ["tilt", "tilt-only"])
    fig = plots.compare_chart(result)
    for ax in fig.axes:
        assert len(ax.patches) == 2  # one bar per present cell
        assert sum(t.get_text() == "n/a" for t in ax.texts) == 2
