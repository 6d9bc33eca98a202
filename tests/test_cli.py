"""The command line's shared parts (kinsens.cli and cli/options.py): every option's help states
its default, the ``--set`` and ``--repeatability`` overrides that sigma, mc and plot take (with
one-line errors, exit 2), and the JSON writer, which refuses numbers that are not finite.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from conftest import _tilt_sigma_p, run

from kinsens.cli import build_parser
from kinsens.core.errors import KinsensError
from kinsens.model.chain import load_chain


# ---------------------------------------------------------------------------
# help of every option (issue 15)


def _subparsers():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def test_help_describes_every_option_and_its_default():
    for name, p in _subparsers().items():
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, (name, action.dest)
            if action.option_strings and not action.required:
                assert "default" in action.help, (name, action.option_strings)


# ---------------------------------------------------------------------------
# --set and --repeatability (issue 15)


@pytest.mark.parametrize("value", ["8cm", "8 cm", "80 mm", "0.08m"])
def test_set_and_repeatability_overrides(capsys, value):
    status, out, err = run(capsys, "sigma", "PPPP-Rt-Rz", "--scenario", "tilt", "--set", f"l2={value}",
                           "--repeatability", "tilt=50urad", "--json")
    assert status == 0, err
    assert json.loads(out)["sigma_p_um"] == pytest.approx(_tilt_sigma_p(0.08, 50e-6) * 1e6, rel=1e-12)


def test_overrides_on_mc_and_plot(tmp_path, capsys):
    status, out, err = run(capsys, "mc", "PPPP-Rt-Rz", "--scenario", "tilt", "--samples", "500",
                           "--set", "l2=8 cm", "--repeatability", "tilt=50 urad", "--json")
    assert status == 0, err
    assert json.loads(out)["sigma_p_um"] == pytest.approx(4.0, rel=1e-12)
    from kinsens import plots

    args = build_parser().parse_args(["plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--out", "x.png",
                                      "--set", "l2=8cm", "--repeatability", "tilt=50urad"])
    from kinsens.cli.options import apply_overrides

    chain = apply_overrides(load_chain("PPPP-Rt-Rz"), args)
    fig = plots.plot_index(chain, "tilt", index="sigma_p")
    (ax,) = [a for a in fig.axes if a.lines]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), 4.0, rtol=1e-12)
    status, _, err = run(capsys, "plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--set", "l2=8cm", "--out", str(tmp_path / "p.png"))
    assert status == 0, err


@pytest.mark.parametrize("option, text, words", [
    ("--set", "l9=1cm", "unknown parameter 'l9'"),
    ("--set", "l2=8 deg", "not a length"),
    ("--set", "l2", "expected NAME=VALUE"),
    ("--set", "l2=8", "has no unit"),
    ("--repeatability", "tilt=1um", "not an angle"),
    ("--repeatability", "nope=1um", "unknown stage 'nope'"),
    ("--repeatability", "z=-1um", "must be finite, positive"),
])
def test_bad_overrides_exit_2(capsys, option, text, words):
    status, out, err = run(capsys, "sigma", "PPPP-Rt-Rz", option, text)
    assert status == 2 and out == "" and words in err and len(err.splitlines()) == 1, err


# ---------------------------------------------------------------------------
# JSON output never holds NaN or Infinity (issue 17)


def test_json_writer_refuses_non_finite_numbers():
    from kinsens.cli import json_text

    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(KinsensError, match="not finite"):
            json_text({"sigma_p_um": bad})
    assert json.loads(json_text({"x": 1.5})) == {"x": 1.5}
