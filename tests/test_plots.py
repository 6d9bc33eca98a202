"""Tests of kinsens.plots and ``kinsens plot``: valid PNGs of the promised size (and SVG, PDF),
the plotted numbers against the worst case and closed forms, labels that name only what the index
depends on, state its variation and cover no data, whole stars, zero-based axes, bad arguments ->
``error:`` and exit 2."""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import build, run

from kinsens import load_chain
from kinsens.cli import main
from kinsens.core.errors import UsageError
from kinsens.model.chain import chain_from_rows

plots = pytest.importorskip("kinsens.plots")

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk, after checking the signature; also decoded by PIL/matplotlib."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    try:
        from PIL import Image

        with Image.open(path) as im:
            im.load()  # decodes the whole image: catches truncated files
            assert im.size == (width, height)
    except ImportError:  # pragma: no cover - PIL ships with matplotlib
        import matplotlib.image

        assert matplotlib.image.imread(path).shape[:2] == (height, width)
    return width, height


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ---------------------------------------------------------------------------
# the command


@pytest.mark.parametrize(
    ("chain", "scenario", "index"),
    [
        ("PPPP-Rt-Rz", "all-coarse", "sigma_p"),  # one variable: line
        ("PPPP-Rz-Rt", "all-coarse", "sigma_p"),  # two variables: heat map
        ("PPPP-Rt-Rz", "linear-coarse", "sigma_p"),  # none: constant
        ("PPP-Rz-P-Rt", "rotary", "sigma_r"),
    ],
)
def test_plot_writes_png_of_expected_size(tmp_path, capsys, chain, scenario, index):
    out = tmp_path / "map.png"
    code, stdout, err = run_cli(capsys, "plot", chain, "--scenario", scenario, "--index", index, "--out", str(out))
    assert code == 0, err
    assert str(out) in stdout
    w, h = png_size(out)
    assert w >= 600 and h >= 400
    # written atomically: nothing but the picture is left in the folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]


def test_plot_replaces_existing_file(tmp_path, capsys):
    out = tmp_path / "again.png"
    out.write_bytes(b"old contents")
    code, _, err = run_cli(capsys, "plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--out", str(out))
    assert code == 0, err
    png_size(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.png"]


def test_unknown_scenario_lists_known_ones(tmp_path, capsys):
    out = tmp_path / "x.png"
    code, _, err = run_cli(capsys, "plot", "PPPP-Rt-Rz", "--scenario", "nope", "--out", str(out))
    assert code == 2
    assert err.startswith("error:") and "unknown scenario" in err and "all-coarse" in err
    assert not out.exists()


def test_bad_outputs_are_usage_errors(tmp_path, capsys):
    cases = [
        (str(tmp_path / "x.jpg"), ".png"),
        (str(tmp_path / "x"), ".png"),
        (str(tmp_path / "missing" / "x.png"), "does not exist"),
    ]
    folder = tmp_path / "dir.png"
    folder.mkdir()
    cases.append((str(folder), "folder"))
    for out, fragment in cases:
        code, _, err = run_cli(capsys, "plot", "PPPP-Rt-Rz", "--out", out)
        assert code == 2, out
        assert err.startswith("error:") and fragment in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.png"]


def test_unknown_chain_and_index(tmp_path, capsys):
    code, _, err = run_cli(capsys, "plot", "NO-SUCH-CHAIN", "--out", str(tmp_path / "x.png"))
    assert code == 2 and err.startswith("error:")
    with pytest.raises(SystemExit) as exc:
        main(["plot", "PPPP-Rt-Rz", "--index", "sigma_q", "--out", str(tmp_path / "x.png")])
    assert exc.value.code == 2
    assert capsys.readouterr().err.startswith("error:")
    with pytest.raises(UsageError):
        plots.plot_index(load_chain("PPPP-Rt-Rz"), index="sigma_q")


@pytest.mark.skipif(not hasattr(__import__("os"), "geteuid") or __import__("os").geteuid() == 0, reason="root can write anywhere")
def test_unwritable_folder(tmp_path, capsys):  # pragma: no cover - CI runs as a user
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    code, _, err = run_cli(capsys, "plot", "PPPP-Rt-Rz", "--out", str(ro / "x.png"))
    assert code == 2 and "not writable" in err


def test_check_figure_path_rejects_unwritable_folder(tmp_path, monkeypatch):
    # os.access is what the check consults (root would pass a chmod test)
    monkeypatch.setattr(os, "access", lambda *a, **k: False)
    with pytest.raises(UsageError, match="not writable"):
        plots.check_figure_path(tmp_path / "x.png")


# ---------------------------------------------------------------------------
# the numbers on the pictures


def test_dependencies_read_off_the_jacobian():
    from kinsens.analysis.worstcase.search import worst_case

    a, b = load_chain("PPPP-Rt-Rz"), load_chain("PPPP-Rz-Rt")
    assert plots.index_dependencies(a, "all-coarse", "sigma_p") == ("theta_t",)
    assert plots.index_dependencies(a, "linear-coarse", "sigma_p") == ()
    assert plots.index_dependencies(a, "linear-coarse", "sigma_r") == ()
    assert plots.index_dependencies(b, "all-coarse", "sigma_p") == ("theta_z", "theta_t")
    assert plots.index_dependencies(b, "rotary", "sigma_r") == ("theta_z",)
    # the same variables the worst-case search reads off
    for chain, scen in ((a, "all-coarse"), (b, "all-fine"), (b, "rotary")):
        w = worst_case(chain, scen)
        assert plots.index_dependencies(chain, scen, "sigma_p") == tuple(w.p.column_dependencies)
        assert plots.index_dependencies(chain, scen, "sigma_r") == tuple(w.r.column_dependencies)


def test_tilt_line_is_l2_times_tilt_repeatability():
    """PPPP-Rt-Rz, tilt only: sigma_p = l2 * rho_tilt everywhere (|J_v tilt column| = l2)."""
    chain = load_chain("PPPP-Rt-Rz")
    fig = plots.plot_index(chain, "tilt", index="sigma_p")
    (ax,) = [a for a in fig.axes if a.lines]
    y = np.asarray(ax.lines[0].get_ydata())
    expected = chain.parameters["l2"] * chain.stages[chain.stage_index("tilt")].repeatability * 1e6
    assert expected == pytest.approx(6.78, abs=0.005)
    np.testing.assert_allclose(y, expected, rtol=1e-12)
    x = np.asarray(ax.lines[0].get_xdata())
    assert x[0] == pytest.approx(-45.0) and x[-1] == pytest.approx(45.0)  # degrees


def test_heat_map_within_bound_and_star_at_worst_case():
    from kinsens.analysis.worstcase.search import worst_case

    chain = load_chain("PPPP-Rz-Rt")
    w = worst_case(chain, "all-coarse")
    fig = plots.plot_index(chain, "all-coarse", index="sigma_p", worst=w, resolution=61)
    ax = fig.axes[0]
    z = np.asarray(ax._kinsens_mesh.get_array())
    assert z.max() <= w.bound_p * 1e6 * (1 + 1e-9)
    assert z.max() >= 0.99 * w.sigma_p * 1e6  # a 61 x 61 grid comes close to the maximum
    star = [ln for ln in ax.lines if ln.get_marker() == "*"]
    assert len(star) == 1
    sx, sy = star[0].get_xdata()[0], star[0].get_ydata()[0]
    assert sx == pytest.approx(math.degrees(w.q_p["theta_z"]))
    assert sy == pytest.approx(math.degrees(w.q_p["theta_t"]))
    labels = " ".join(t.get_text() for t in ax.texts)
    assert f"{w.sigma_p * 1e6:.2f} µm" in labels
    assert ax.get_xlabel().endswith("[deg]") and "µm" in fig.axes[1].get_ylabel()
    assert "PPPP-Rz-Rt" in ax.get_title() and "all-coarse" in ax.get_title()


def test_constant_statement_has_the_value():
    chain = load_chain("PPPP-Rt-Rz")
    fig = plots.plot_index(chain, "linear-coarse", index="sigma_p")
    texts = " ".join(t.get_text() for a in fig.axes for t in a.texts)
    # three orthogonal unit columns: sqrt(3^2 + 0.15^2 + 0.1^2) um
    assert f"{math.sqrt(3**2 + 0.15**2 + 0.1**2):.2f} µm" in texts
    assert "constant" in texts
    fig = plots.plot_index(chain, "linear-coarse", index="sigma_r")
    assert "0.00 mdeg" in " ".join(t.get_text() for a in fig.axes for t in a.texts)


def test_length_axis_in_mm_and_closed_form_maximum():
    """A rotary base carrying a radial slide: sigma_p = sqrt((rho_q (r0 + d2))^2 + rho_d^2), largest at full extension."""
    rows = [
        dict(name="base", joint="revolute", variable="q1", a="0", alpha="pi/2", d="0", theta="q1", range=["-90 deg", "90 deg"], repeatability="20 urad"),
        dict(name="slide", joint="prismatic", variable="d2", a="0", alpha="0", d="r0 + d2", theta="0", range=["0 mm", "100 mm"], repeatability="1 um"),
    ]
    chain = chain_from_rows("RP", rows, parameters={"r0": "50 mm"})
    fig = plots.plot_index(chain, None, index="sigma_p", resolution=41)
    ax = fig.axes[0]
    assert ax.get_xlabel().endswith("[deg]") and ax.get_ylabel().endswith("[mm]")
    exact = math.hypot(20e-6 * 0.15, 1e-6) * 1e6
    assert f"{exact:.2f} µm" in " ".join(t.get_text() for t in ax.texts)
    assert "d_{2}$ = 100.0 mm" in " ".join(t.get_text() for t in ax.texts)
    z = np.asarray(ax._kinsens_mesh.get_array()).reshape(41, 41)
    d2 = np.linspace(0.0, 0.1, 41)
    np.testing.assert_allclose(z[:, 0], np.hypot(20e-6 * (0.05 + d2), 1e-6) * 1e6, rtol=1e-12)  # every row of the map


def _three_joint_chain():
    def rev(name, var, a, alpha, d):
        return dict(name=name, joint="revolute", variable=var, a=a, alpha=alpha, d=d, theta=var, range=["-60 deg", "60 deg"], repeatability="50 urad")

    return chain_from_rows("R3", [rev("r1", "q1", "0.1", "pi/3", "0"), rev("r2", "q2", "0.2", "pi/4", "0.05"), rev("r3", "q3", "0.1", "pi/2", "0")])


def test_more_than_two_variables_gives_slices(tmp_path):
    from kinsens.analysis.worstcase.search import worst_case

    chain = _three_joint_chain()
    deps = plots.index_dependencies(chain, None, "sigma_p")
    assert len(deps) == 3
    w = worst_case(chain, None, time_budget=5.0)
    fig = plots.plot_index(chain, None, index="sigma_p", worst=w, resolution=31)
    maps = [a for a in fig.axes if hasattr(a, "_kinsens_mesh")]
    assert len(maps) == 3  # every pair of the three variables
    for ax in maps:
        assert ax.get_title().startswith("slice at")
        assert np.asarray(ax._kinsens_mesh.get_array()).max() <= w.bound_p * 1e6 * (1 + 1e-9)
    out = plots.save_figure(fig, tmp_path / "slices.png")
    width, height = png_size(out)
    assert width >= 600 and height >= 400


def test_many_variables_give_line_slices_through_the_point(tmp_path):
    """Five variables: one line per variable, each through the marked point (drawing only:
    the point is given, a certified search over five angles is the workspace tests' business)."""
    from types import SimpleNamespace

    from kinsens.analysis.sensitivity import sigma

    def rev(i, alpha):
        return dict(name=f"r{i}", joint="revolute", variable=f"q{i}", a="0.1", alpha=alpha, d="0.02", theta=f"q{i}", range=["-90 deg", "90 deg"], repeatability="50 urad")

    chain = chain_from_rows("R5", [rev(i, a) for i, a in enumerate(("pi/3", "pi/4", "pi/2", "pi/5", "pi/7"), 1)])
    q = np.linspace(-0.4, 0.4, chain.n)
    sr, sp = sigma(chain, q)
    point = dict(zip(chain.variables, q))
    part = SimpleNamespace(certified=False, column_dependencies=chain.variables)
    given = SimpleNamespace(sigma_r=float(sr), sigma_p=float(sp), q_r=point, q_p=point, bound_r=2 * float(sr), bound_p=2 * float(sp), certified=False, p=part, r=part)
    fig = plots.plot_index(chain, None, index="sigma_p", worst=given, resolution=401)
    panels = [a for a in fig.axes if a.lines]
    assert len(panels) == chain.n
    for ax, v in zip(panels, chain.variables):
        curve, star = ax.lines[0], [ln for ln in ax.lines if ln.get_marker() == "*"][0]
        x, y = np.asarray(curve.get_xdata()), np.asarray(curve.get_ydata())
        sx, sy = star.get_xdata()[0], star.get_ydata()[0]
        assert sx == pytest.approx(math.degrees(point[v]))
        assert sy == pytest.approx(sp * 1e6)
        assert np.interp(sx, x, y) == pytest.approx(sy, rel=1e-3)  # the slice passes through the point
    assert "not certified" in fig.get_suptitle()
    width, height = png_size(plots.save_figure(fig, tmp_path / "lines.png"))
    assert width >= 600 and height >= 400


# ---------------------------------------------------------------------------
# the reproduce chart


def _rows():
    return [
        {"arrangement": "PPPP-Rt-Rz", "scenario": "all-coarse", "paper": {"sigma_r_mdeg": 6.8, "sigma_p_um": 9.78}, "computed": {"sigma_r_mdeg": 6.8091, "sigma_p_um": 9.7811}, "status": "match", "note": ""},
        {"arrangement": "PPPP-Rz-Rt", "scenario": "all-coarse", "paper": {"sigma_r_mdeg": 6.8, "sigma_p_um": 10.04}, "computed": {"sigma_r_mdeg": 6.8091, "sigma_p_um": 9.79}, "status": "differs", "note": "identical kinematics"},
        {"arrangement": "PPPP-Rt-Rz", "scenario": "linear-fine", "paper": {"sigma_r_mdeg": 0.0, "sigma_p_um": 0.23}, "computed": {"sigma_r_mdeg": 0.0, "sigma_p_um": 0.2291}, "status": "match", "note": ""},
    ]


def test_reproduce_chart_writes_png(tmp_path):
    out = tmp_path / "chart.png"
    fig = plots.reproduce_chart(_rows(), out)
    w, h = png_size(out)
    assert w >= 600 and h >= 400
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chart.png"]
    ax_r, ax_p = fig.axes[:2]
    # one paper bar and one computed bar per row, with the row's values
    widths_p = sorted(round(p.get_width(), 4) for p in ax_p.patches)
    assert widths_p == sorted([9.78, 9.7811, 10.04, 9.79, 0.23, 0.2291])
    labels = [t.get_text() for t in ax_r.get_yticklabels()]
    assert any("PPPP-Rz-Rt" in s and "≠" in s for s in labels)
    assert sum("≠" in s for s in labels) == 1
    # the {"rows": [...]} form of --json is accepted as well
    plots.reproduce_chart({"rows": _rows()})


def test_reproduce_chart_bad_path(tmp_path):
    with pytest.raises(UsageError):
        plots.reproduce_chart(_rows(), tmp_path / "chart.jpg")
    with pytest.raises(UsageError):
        plots.reproduce_chart(_rows(), tmp_path / "no" / "chart.png")
    with pytest.raises(UsageError):
        plots.reproduce_chart([], tmp_path / "chart.png")
    assert list(tmp_path.iterdir()) == []


def test_reproduce_plot_command(tmp_path, capsys):
    out = tmp_path / "reproduce.png"
    code, stdout, err = run_cli(capsys, "reproduce", "--json", "--plot", str(out))
    assert code == 0, err
    w, h = png_size(out)
    assert w >= 600 and h >= 400
    code, _, err = run_cli(capsys, "reproduce", "--plot", str(tmp_path / "r.jpg"))
    assert code == 2 and err.startswith("error:")


# ---------------------------------------------------------------------------
# matplotlib's global state


def test_plots_leave_pyplot_and_backend_alone(tmp_path):
    """Making and saving a picture imports no pyplot and selects no backend (notebooks keep inline)."""
    code = (
        "import sys, matplotlib\n"
        "before = dict.__getitem__(matplotlib.rcParams, 'backend')\n"
        "from kinsens import load_chain, plots\n"
        "fig = plots.plot_index(load_chain('PPPP-Rt-Rz'), 'tilt')\n"
        f"plots.save_figure(fig, {str(tmp_path / 'p.png')!r})\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
        "assert dict.__getitem__(matplotlib.rcParams, 'backend') == before, 'backend changed'\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok"
    png_size(tmp_path / "p.png")


def test_unwritable_place_names_the_png_not_a_temporary_file(capsys):
    # /proc accepts no new files, even for root: the error must name the requested PNG
    assert main(["plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--out", "/proc/kinsens-plot.png"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert "/proc/kinsens-plot.png" in err and ".tmp" not in err


# ---------------------------------------------------------------------------
# PNG, SVG and PDF (issue 15)


@pytest.mark.parametrize("suffix, magic", [(".svg", b"<?xml"), (".pdf", b"%PDF"), (".png", b"\x89PNG")])
def test_plot_writes_png_svg_pdf(tmp_path, capsys, suffix, magic):
    out = tmp_path / f"tilt{suffix}"
    status, _, err = run(capsys, "plot", "PPPP-Rt-Rz", "--scenario", "tilt", "--out", str(out))
    assert status == 0, err
    assert out.read_bytes()[:8].startswith(magic)
    status, _, err = run(capsys, "plot", "PPPP-Rt-Rz", "--out", str(tmp_path / "x.gif"))
    assert status == 2 and ".png" in err and ".svg" in err and ".pdf" in err


def test_reproduce_chart_writes_svg(tmp_path):
    from kinsens import plots

    rows = [{"arrangement": "A", "scenario": "s", "status": "match", "paper": {"sigma_r_mdeg": 1.0, "sigma_p_um": 2.0},
             "computed": {"sigma_r_mdeg": 1.0, "sigma_p_um": 2.0}}]
    plots.reproduce_chart(rows, tmp_path / "r.svg")
    assert (tmp_path / "r.svg").read_bytes().startswith(b"<?xml")


# ---------------------------------------------------------------------------
# only the variables an index depends on are named (issue 15)


def test_plot_label_says_any_for_a_constant_line():
    from kinsens import plots

    fig = plots.plot_index(load_chain("PPPP-Rt-Rz"), "tilt", index="sigma_p")
    text = " ".join(t.get_text() for a in fig.axes for t in a.texts)
    assert "any $\\theta_{t}$" in text and "=" not in text.split("worst case")[1].split("\n")[0]


# ---------------------------------------------------------------------------
# variation stated, zero-based axes, whole stars, labels off the data (issue 15)


def _render(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def test_line_plot_states_the_variation_and_keeps_labels_off_the_data():
    from kinsens import plots

    fig = plots.plot_index(load_chain("PPPP-Rt-Rz"), None, index="sigma_p")
    (ax,) = [a for a in fig.axes if a.lines]
    y = np.asarray(ax.lines[0].get_ydata())
    pct = 100 * (y.max() - y.min()) / y.max()
    texts = [t for t in ax.texts]
    assert any(f"varies by {pct:.1f} %" in t.get_text() for t in texts)
    renderer = _render(fig)
    box = ax.get_window_extent(renderer)
    for t in texts:
        assert t.get_window_extent(renderer).y0 >= box.y1 - 0.5, t.get_text()  # above the axes: covers no data
    (star,) = [ln for ln in ax.lines if ln.get_marker() == "*"]
    assert star.get_clip_on() is False
    x0, x1 = ax.get_xlim()
    sx = star.get_xdata()[0]
    assert x0 < sx < x1


def test_star_on_the_end_of_the_travel_is_whole():
    from kinsens import plots

    rows = [dict(name="base", joint="revolute", variable="q1", a="0", alpha="pi/2", d="0", theta="q1", range=["-90 deg", "90 deg"], repeatability="20 urad"),
            dict(name="slide", joint="prismatic", variable="d2", a="0", alpha="0", d="r0 + d2", theta="0", range=["0 mm", "100 mm"], repeatability="1 um")]
    chain = build(rows, name="RP", parameters={"r0": "50 mm"})
    fig = plots.plot_index(chain, ["slide", "base"], index="sigma_p", resolution=41)
    ax = fig.axes[0]
    (star,) = [ln for ln in ax.lines if ln.get_marker() == "*"]
    renderer = _render(fig)
    star_box = star.get_window_extent(renderer)
    fig_box = fig.bbox
    assert star.get_clip_on() is False
    assert fig_box.x0 <= star_box.x0 and star_box.x1 <= fig_box.x1 and fig_box.y0 <= star_box.y0 and star_box.y1 <= fig_box.y1
    for t in ax.texts:
        box = t.get_window_extent(renderer)
        assert box.y0 >= ax.get_window_extent(renderer).y1 - 0.5
        assert not box.overlaps(star_box), t.get_text()  # the label does not cover the star


def test_zero_based(capsys, tmp_path):
    from kinsens import plots

    fig = plots.plot_index(load_chain("PPPP-Rt-Rz"), None, index="sigma_p", zero_based=True)
    (ax,) = [a for a in fig.axes if a.lines]
    assert ax.get_ylim()[0] == 0.0
    fig = plots.plot_index(load_chain("PPPP-Rz-Rt"), "all-coarse", index="sigma_p", zero_based=True, resolution=31)
    assert fig.axes[0]._kinsens_mesh.norm.vmin == 0.0
    status, _, err = run(capsys, "plot", "PPPP-Rt-Rz", "--zero-based", "--out", str(tmp_path / "z.png"))
    assert status == 0, err


@pytest.mark.parametrize("suffix", [".svg", ".pdf", ".png"])
def test_the_same_figure_gives_the_same_bytes(tmp_path, capsys, suffix):
    """docs/cli.md: no dates in the metadata, and SVG element ids from a fixed salt, not a random one."""
    from kinsens.cli import main

    outs = []
    for k in range(2):
        out = tmp_path / f"map{k}{suffix}"
        assert main(["plot", "PPPP-Rt-Rz", "--out", str(out)]) == 0
        outs.append(out.read_bytes())
    capsys.readouterr()
    assert outs[0] == outs[1]
