"""``kinsens draw``: the 3-D drawing of a chain and the frames it shows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinsens.cli import main
from kinsens.model.chain import load_chain
from kinsens.plots import chain_pose, draw_chain

EXAMPLE = Path(__file__).parent.parent / "examples" / "xyz_tilt_rot.toml"


def _ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_pose_frames_are_the_stack_frames():
    """Stage frames, axes and tool of the example at a configuration, from its geometry written here."""
    chain = load_chain(EXAMPLE)
    q = [0.1, 0.05, 0.01, 0.2, -0.7]
    pose = chain_pose(chain, q)
    z_top = 0.02 + 0.03 + 0.04 + 0.01 + 0.035  # tilt axis height
    np.testing.assert_allclose(pose.frames[0][:3, 3], [0.1, 0, 0.02], atol=1e-15)
    np.testing.assert_allclose(pose.frames[3][:3, 3], [0.1, 0.05, z_top], atol=1e-15)
    np.testing.assert_allclose(pose.frames[3][:3, :3], _ry(0.2), atol=1e-15)
    np.testing.assert_allclose(pose.frames[4][:3, :3], _ry(0.2) @ _rz(-0.7), atol=1e-15)
    np.testing.assert_allclose(pose.tool[:3, 3], [0.1, 0.05, z_top] + _ry(0.2) @ [0, 0, 0.075], atol=1e-15)
    point, d = pose.axes[3]
    np.testing.assert_allclose(d, [0, 1, 0], atol=1e-15)  # tilt about y
    assert abs(point[0] - 0.1) < 1e-15 and abs(point[2] - z_top) < 1e-15
    np.testing.assert_allclose(pose.axes[4][1], _ry(0.2) @ [0, 0, 1], atol=1e-15)


def test_pose_of_a_dh_chain_is_in_the_base_frame():
    """PPPP-Rt-Rz: the tool frame drawn equals the model in the base frame (base_rotation applied)."""
    import sympy

    from kinsens.model.symbolic import derive

    chain = load_chain("PPPP-Rt-Rz")
    q = [0.1, 0.02, 0.01, 0.005, 0.3, 1.0]
    pose = chain_pose(chain, q)
    model = derive(chain).in_base()
    env = {sympy.Symbol(k, real=True): v for k, v in chain.parameters.items()}
    env.update({s: v for s, v in zip(chain.symbols, q)})
    np.testing.assert_allclose(pose.tool[:3, 3], np.array(model.position.xreplace(env), dtype=float).ravel(), atol=1e-14)
    np.testing.assert_allclose(pose.tool[:3, :3], np.array(model.rotation.xreplace(env), dtype=float), atol=1e-14)


@pytest.mark.parametrize("suffix", ["png", "svg", "pdf"])
def test_command_writes_each_format(tmp_path, capsys, suffix):
    out = tmp_path / f"chain.{suffix}"
    assert main(["draw", str(EXAMPLE), "--at", "theta_t=10 deg, d_x=5 cm", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    head = out.read_bytes()[:8]
    assert head.startswith({"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}[suffix])


def test_figure_has_two_equal_scale_panels_and_names_every_joint():
    chain = load_chain(EXAMPLE)
    fig = draw_chain(chain)
    axes = fig.axes
    assert len(axes) == 2
    for ax in axes:
        spans = [np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
        assert max(spans) - min(spans) < 1e-12 * max(spans)
        texts = {t.get_text() for t in ax.texts}
        assert {f"{s.name} ({s.variable})" for s in chain.stages} <= texts
        assert {"base", "tool"} <= texts


@pytest.mark.parametrize(
    "at, words",
    [
        ("theta_t", "expected var=VALUE"),
        ("nope=1 mm", "unknown variable 'nope'"),
        ("d_x=1 deg", "not a length"),
        ("d_x=1 m", "outside the travel"),
        ("d_x=1 mm,d_x=2 mm", "given twice"),
    ],
)
def test_bad_at_is_one_line(tmp_path, capsys, at, words):
    out = tmp_path / "x.png"
    assert main(["draw", str(EXAMPLE), "--at", at, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not out.exists()


def test_bad_suffix(tmp_path, capsys):
    assert main(["draw", str(EXAMPLE), "--out", str(tmp_path / "x.jpg")]) == 2
    assert "must name a .png, .svg or .pdf file" in capsys.readouterr().err
