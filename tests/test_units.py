"""Quantities: "value unit" strings read with pint, stored in SI, dimension checked; and the units
results are shown in (``--units`` on text, JSON and batch output, a plot's length axis)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import _tilt_sigma_p, run

from kinsens.cli import main
from kinsens.core.errors import ChainError
from kinsens.model.chain import load_chain
from kinsens.model.units import format_quantity, parse_quantity


@pytest.mark.parametrize(
    "text, dimension, si",
    [
        ("3 um", "length", 3e-6),
        ("3 µm", "length", 3e-6),
        ("0.15 um", "length", 0.15e-6),
        ("45 cm", "length", 0.45),
        ("-45 deg", "angle", -math.pi / 4),
        ("113 urad", "angle", 113e-6),
        ("180 degree", "angle", math.pi),
        ("1 turn", "angle", 2 * math.pi),
        ("2 inch", "length", 0.0508),
        ("1 mm/m*m", "length", 1e-3),
        ("1e-3 m", "length", 1e-3),
        (".5 rad", "angle", 0.5),
        ("0", "length", 0.0),
        ("0", "angle", 0.0),
        (0, "angle", 0.0),
        ("  300 mm  ", "length", 0.3),
    ],
)
def test_si_values(text, dimension, si):
    assert parse_quantity(text, dimension) == pytest.approx(si, rel=1e-15, abs=0)


@pytest.mark.parametrize(
    "text, dimension, what",
    [
        ("3 um", "angle", "not an angle"),
        ("3 deg", "length", "not a length"),
        ("3 m*rad", "length", "not a length"),
        ("3 m/rad", "length", "not a length"),
        ("3 rad*m", "angle", "not an angle"),
        ("3 sr", "angle", "not an angle"),
        ("3 percent", "angle", "not an angle"),
        ("3 m/m", "angle", "not an angle"),
        ("3 s", "length", "not a length"),
        ("3 kg", "length", "not a length"),
        ("3 degC", "angle", "not an angle"),
        ("3 foo", "length", "unknown unit 'foo'"),
        ("3 furlongz", "length", "unknown unit"),
        ("3", "length", "has no unit"),
        ("1e999 m", "length", "not finite"),
        ("inf m", "length", "not a quantity"),
        ("nan m", "length", "not a quantity"),
        ("3 m**2", "length", "not a quantity"),
        ("2**2**2**99 m", "length", "not a quantity"),
        ("3 __import__('os')", "length", "not a quantity"),
        ("3 m.__class__", "length", "not a quantity"),
        ("m 3", "length", "not a quantity"),
        ("", "length", "not a quantity"),
        ("3 m" + " " * 80, "length", "longer than"),
        (3, "length", "got int"),
        (3.5, "length", "got float"),
        (True, "length", "got bool"),
        (["3 m"], "length", "got list"),
        (None, "angle", "got NoneType"),
    ],
)
def test_rejected(text, dimension, what):
    with pytest.raises(ChainError) as info:
        parse_quantity(text, dimension, file="c.toml", where="stages[0].repeatability")
    assert str(info.value).startswith("c.toml: stages[0].repeatability: ")
    assert what in str(info.value), str(info.value)


@pytest.mark.parametrize("value, dimension", [(3e-6, "length"), (-0.7853981633974483, "angle"), (0.0, "angle")])
def test_format_round_trip(value, dimension):
    assert parse_quantity(format_quantity(value, dimension), dimension) == value


# ---------------------------------------------------------------------------
# issue 32: the rule of every typed number


@pytest.mark.parametrize(
    "text, what",
    [
        ("\uff11\uff12 mm", r"is not plain ASCII \(character '\uff11', U\+FF11\)"),
        ("1\u0662 deg", r"is not plain ASCII \(character .*U\+0662\)"),
        ("1e-400 mm", r"too small"),
        ("1e-320 nm", r"too small"),
        ("1e-999999999 m", r"too small"),
    ],
)
def test_numbers_follow_the_one_rule(text, what):
    """Look-alike digits are refused by name, as in expressions; tiny values are refused, not zeroed."""
    with pytest.raises(ChainError, match=what):
        parse_quantity(text, "angle" if "deg" in text else "length", file="c.toml", where="stages[0].range[0]")


# ---------------------------------------------------------------------------
# the message of a missing unit (issue 15)


@pytest.mark.parametrize("dimension, words", [("angle", "expected an angle"), ("length", "expected a length")])
def test_no_unit_message_grammar(dimension, words):
    from kinsens.model.units import parse_quantity

    with pytest.raises(ChainError, match=words):
        parse_quantity("3", dimension)


# ---------------------------------------------------------------------------
# --units: the units results are shown in (issue 15)


def test_units_in_text_json_and_batch(tmp_path, capsys):
    status, out, _ = run(capsys, "sigma", "PPPP-Rt-Rz", "--scenario", "tilt", "--json")
    ref = json.loads(out)
    status, out, _ = run(capsys, "sigma", "PPPP-Rt-Rz", "--scenario", "tilt", "--units", "nm,arcsec", "--json")
    data = json.loads(out)
    assert data["sigma_p_nm"] == pytest.approx(ref["sigma_p_um"] * 1000, rel=1e-12)
    assert data["sigma_r_arcsec"] == pytest.approx(ref["sigma_r_mdeg"] / 1000 * 3600, rel=1e-12)
    status, out, _ = run(capsys, "sigma", "PPPP-Rt-Rz", "--scenario", "tilt", "--units", "mm", "--units", "urad")
    assert " mm " in out and " urad " in out
    batch = tmp_path / "b.toml"
    batch.write_text('[[runs]]\nchain = "PPPP-Rt-Rz"\nscenarios = ["tilt"]\n')
    assert main(["batch", str(batch), "--out", str(tmp_path / "b.csv"), "--units", "nm,urad"]) == 0
    capsys.readouterr()
    header, row = (tmp_path / "b.csv").read_text().splitlines()
    cols = dict(zip(header.split(","), row.split(",")))
    assert float(cols["sigma_p_nm"]) == pytest.approx(ref["sigma_p_um"] * 1000, rel=1e-12)
    assert float(cols["sigma_r_urad"]) == pytest.approx(math.radians(ref["sigma_r_mdeg"] / 1000) * 1e6, rel=1e-12)
    status, _, err = run(capsys, "sigma", "PPPP-Rt-Rz", "--units", "furlong")
    assert status == 2 and "furlong" in err
    status, _, err = run(capsys, "sigma", "PPPP-Rt-Rz", "--units", "nm,mm")
    assert status == 2 and "two length units" in err


def test_plot_units():
    from kinsens import plots

    fig = plots.plot_index(load_chain("PPPP-Rt-Rz"), "tilt", index="sigma_p", length_unit="nm")
    (ax,) = [a for a in fig.axes if a.lines]
    assert "[nm]" in ax.get_ylabel()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), _tilt_sigma_p(0.06, 113e-6) * 1e9, rtol=1e-12)
