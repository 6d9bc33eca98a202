"""``kinsens dh``: the Markdown table, and chain files that reload to the same d, R, J."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy

from kinsens.cli import main
from kinsens.model.chain import load_chain
from kinsens.model.symbolic import derive

DATA = Path(__file__).parent / "data"
EXAMPLE = Path(__file__).parent.parent / "examples" / "xyz_tilt_rot.toml"
CHAINS = ["PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt", str(EXAMPLE), str(DATA / "pppp_rz_rt_stack.toml")]


def numeric(chain):
    """d, R, J in the base frame as one numpy function of q (the chain's parameter values)."""
    model = derive(chain, simplify=False).in_base()
    env = {sympy.Symbol(k, real=True): sympy.Float(v) for k, v in chain.parameters.items()}
    parts = [model.position.xreplace(env), model.rotation.xreplace(env), model.jacobian.xreplace(env)]
    f = sympy.lambdify(list(chain.symbols), parts, "numpy")
    return lambda q: [np.asarray(x, dtype=float) for x in f(*q)]


@pytest.mark.parametrize("convention", ["standard", "modified"])
@pytest.mark.parametrize("chain", CHAINS)
def test_written_file_reloads_to_the_same_kinematics(tmp_path, capsys, chain, convention):
    out = tmp_path / "dh.toml"
    assert main(["dh", chain, "--convention", convention, "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    original, reloaded = load_chain(chain), load_chain(out)
    assert reloaded.convention == convention and reloaded.layout == "dh"
    assert reloaded.stage_names == original.stage_names and reloaded.variables == original.variables
    assert reloaded.ranges == original.ranges  # written as repr of the doubles: exact round trip
    assert reloaded.repeatabilities == original.repeatabilities
    assert dict(reloaded.scenarios) == dict(original.scenarios)
    f, g = numeric(original), numeric(reloaded)
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = [rng.uniform(lo, hi) for lo, hi in original.ranges]
        for a, b in zip(f(q), g(q)):
            np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)


def test_markdown_table(capsys):
    assert main(["dh", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "| stage | joint | variable | a | alpha | d | theta |" in out
    assert "| tilt | revolute | theta_t | `0` | `pi/2` | `0` | `theta_t + pi` |" in out
    assert "tool (after the last D-H frame): origin = [0, 0, h_r + 1/20]" in out


def test_bad_out_suffix_is_a_usage_error(tmp_path, capsys):
    assert main(["dh", "PPPP-Rt-Rz", "--out", str(tmp_path / "x.txt")]) == 2
    assert "must name a .toml file" in capsys.readouterr().err
    assert not (tmp_path / "x.txt").exists()


def test_nearly_parallel_axes_are_refused_in_one_line_and_nothing_is_written(tmp_path, capsys):
    """SO-101's pitch axes are parallel to about 1e-5 rad: D-H cannot hold it well, and says why."""
    chain = tmp_path / "so101.toml"
    urdf = DATA / "urdf" / "so101_new_calib.urdf"
    assert main(["import-urdf", str(urdf), "--tip", "gripper_frame_link", "--out", str(chain)]) == 0
    capsys.readouterr()
    out = tmp_path / "dh.toml"
    for convention in ("standard", "modified"):
        assert main(["dh", str(chain), "--convention", convention, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"error: {chain}: stages: "), err
        assert "nearly parallel" in err and "keep the chain as a stack" in err, err
        assert not out.exists()


def test_a_slight_tilt_is_written_when_the_table_reproduces_the_chain(tmp_path, capsys):
    """Axes 1e-3 rad from parallel, 10 mm apart: the common normal is 10 m away, within reach; the table
    is written only because it reproduces the chain to 1e-9 (checked against the reloaded file here)."""
    text = """name = "tilted"
convention = "stack"
[[stages]]
name = "a"
joint = "revolute"
variable = "q0"
axis = [0, 0, 1]
range = ["-1 rad", "1 rad"]
repeatability = "1 urad"
[[stages]]
name = "b"
joint = "revolute"
variable = "q1"
origin = ["10 mm", "0", "0"]
rpy = ["1 mrad", "0", "0"]
axis = [0, 0, 1]
range = ["-1 rad", "1 rad"]
repeatability = "1 urad"
[tool]
origin = ["20 mm", "0", "5 mm"]
"""
    src = tmp_path / "tilted.toml"
    src.write_text(text)
    out = tmp_path / "dh.toml"
    assert main(["dh", str(src), "--out", str(out)]) == 0
    capsys.readouterr()
    a, b = load_chain(src), load_chain(out)
    fa, fb = numeric(a), numeric(b)
    for q in ([0.0, 0.0], [0.7, -0.9], [-1.0, 1.0]):
        for x, y in zip(fa(q), fb(q)):
            np.testing.assert_allclose(x, y, atol=1e-9)


def test_out_under_a_regular_file_says_the_folder_is_a_file(tmp_path, capsys, monkeypatch):
    """Not the raw OSError ("error: file: File exists"): the output folder is named as a file."""
    monkeypatch.chdir(tmp_path)
    Path("file").write_text("x\n")
    assert main(["dh", "PPPP-Rt-Rz", "--out", "file/x.toml"]) == 2
    err = capsys.readouterr().err
    assert err == "error: --out 'file/x.toml': the output folder 'file' is a regular file, not a folder\n", err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_out_needs_an_existing_folder_and_takes_any_letter_case(tmp_path, capsys):
    assert main(["dh", "PPPP-Rt-Rz", "--out", str(tmp_path / "nodir" / "x.toml")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert not (tmp_path / "nodir").exists()
    assert main(["dh", "PPPP-Rt-Rz", "--out", str(tmp_path / "X.TOML")]) == 0
    assert load_chain(tmp_path / "X.TOML").n == 6
