"""``kinsens import-urdf``: URDF serial chains as stack chain files.

FK and J are checked against an independent product of 4x4 transforms written
from the URDF semantics here and, where pinocchio is installed (extra
``bench``), against pinocchio's own URDF loader on the same file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy

from kinsens.cli import main
from kinsens.core.errors import ChainError
from kinsens.model.chain import load_chain, parse_chain
from kinsens.model.symbolic import derive
from kinsens.model.urdf import parse_urdf

DATA = Path(__file__).parent / "data"
XYZ = DATA / "xyz_goniometer.urdf"
ARM = DATA / "arm6r.urdf"


def imported(tmp_path, urdf, tip, *extra):
    out = tmp_path / "imported.toml"
    assert main(["import-urdf", str(urdf), "--tip", tip, "--out", str(out), *extra]) == 0
    return load_chain(out)


def kinematics(chain):
    model = derive(chain, simplify=False)
    env = {sympy.Symbol(k, real=True): sympy.Float(v) for k, v in chain.parameters.items()}
    f = sympy.lambdify(list(chain.symbols), [m.xreplace(env) for m in (model.position, model.rotation, model.jacobian)], "numpy")
    def call(q):
        p, r, j = (np.asarray(x, dtype=float) for x in f(*q))
        return p.ravel(), r, j

    return call


# ---------------------------------------------------------------------------
# an independent reference from the URDF semantics: T = prod origin(xyz, rpy) * motion


def _rot(rpy):
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _pose(xyz, rpy):
    m = np.eye(4)
    m[:3, :3] = _rot(rpy)
    m[:3, 3] = xyz
    return m


def _motion(kind, axis, q):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    m = np.eye(4)
    if kind == "prismatic":
        m[:3, 3] = axis * q
    else:
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        m[:3, :3] = np.eye(3) + np.sin(q) * k + (1 - np.cos(q)) * k @ k
    return m


# the xyz_goniometer.urdf joints, base to sample: (type, xyz, rpy, axis)
XYZ_JOINTS = [
    ("prismatic", (0, 0, 0.02), (0, 0, 0), (1, 0, 0)),
    ("prismatic", (0, 0, 0.03), (0, 0, 0), (0, 1, 0)),
    ("prismatic", (0, 0, 0.04), (0, 0, 0), (0, 0, 1)),
    ("fixed", (0, 0, 0.035), (0, 0, np.pi / 2), None),
    ("revolute", (0, 0, 0), (0, 0, 0), (1, 0, 0)),
    ("revolute", (0, 0, 0.025), (0, 0, 0), (0, 0, 1)),
    ("fixed", (0.001, 0, 0.05), (0.1, 0, 0), None),
]


def urdf_forward(joints, q):
    t, k = np.eye(4), 0
    for kind, xyz, rpy, axis in joints:
        t = t @ _pose(xyz, rpy)
        if kind != "fixed":
            t = t @ _motion(kind, axis, q[k])
            k += 1
    return t


def test_xyz_goniometer_matches_the_urdf_semantics(tmp_path):
    chain = imported(tmp_path, XYZ, "sample")
    assert chain.stage_names == ("x", "y", "z", "tilt", "rot")
    assert [s.joint for s in chain.stages] == ["prismatic"] * 3 + ["revolute"] * 2
    assert chain.ranges[0] == (0.0, 0.4) and chain.ranges[3] == (-0.349, 0.349)
    assert chain.ranges[4] == (-np.pi, np.pi)  # continuous: -180..180 deg
    assert chain.repeatabilities == (1e-6, 1e-6, 1e-6, 1e-5, 1e-5)
    f = kinematics(chain)
    rng = np.random.default_rng(2)
    for _ in range(5):
        q = np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])
        p, r, j = f(q)
        t = urdf_forward(XYZ_JOINTS, q)
        np.testing.assert_allclose(p, t[:3, 3], atol=1e-14)
        np.testing.assert_allclose(r, t[:3, :3], atol=1e-14)
        h = 1e-7  # J_v by central differences of the reference (J_w below, by the rotation)
        for i in range(len(q)):
            dq = np.zeros(len(q))
            dq[i] = h
            dp = (urdf_forward(XYZ_JOINTS, q + dq)[:3, 3] - urdf_forward(XYZ_JOINTS, q - dq)[:3, 3]) / (2 * h)
            np.testing.assert_allclose(j[:3, i], dp, atol=1e-8)


def test_options_repeatability_and_base(tmp_path):
    chain = imported(tmp_path, XYZ, "sample", "--base", "z_carriage",
                     "--repeatability-prismatic", "0.2 um", "--repeatability-revolute", "5 urad")
    assert chain.stage_names == ("tilt", "rot")
    assert chain.repeatabilities == (5e-6, 5e-6)
    # the frame of z_carriage is the base frame: the fixed mount folds into the tilt stage
    p, r, _ = kinematics(chain)([0.0, 0.0])
    # mount turns 90 deg about z: the sample's x offset 0.001 becomes y
    np.testing.assert_allclose(p, [0.0, 0.001, 0.035 + 0.025 + 0.05], atol=1e-14)


def test_printed_without_out(capsys):
    assert main(["import-urdf", str(XYZ), "--tip", "rotary"]) == 0
    text = capsys.readouterr().out
    chain = parse_chain(text, "printed.toml")
    assert chain.layout == "stack" and chain.stage_names == ("x", "y", "z", "tilt", "rot")
    assert "[tool]" not in text


# ---------------------------------------------------------------------------
# against pinocchio's URDF loader


def _pinocchio_case(urdf: Path, tip: str, chain, trials=5):
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromXML(urdf.read_text())
    data = model.createData()
    fid = model.getFrameId(tip)
    stages = parse_urdf(urdf.read_bytes(), tip).stages
    f = kinematics(chain)
    rng = np.random.default_rng(11)
    for _ in range(trials):
        q = np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])
        qp = pin.neutral(model)
        cols = []
        for st, value in zip(stages, q):
            jid = model.getJointId(st.joint_name)
            joint = model.joints[jid]
            if joint.nq == 2:  # continuous: (cos, sin)
                qp[joint.idx_q : joint.idx_q + 2] = [np.cos(value), np.sin(value)]
            else:
                qp[joint.idx_q] = value
            cols.append(joint.idx_v)
        pin.forwardKinematics(model, data, qp)
        pin.updateFramePlacements(model, data)
        placement = data.oMf[fid]
        jac = pin.computeFrameJacobian(model, data, qp, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        p, r, j = f(q)
        np.testing.assert_allclose(p, placement.translation, atol=1e-12)
        np.testing.assert_allclose(r, placement.rotation, atol=1e-12)
        np.testing.assert_allclose(j, jac[:, cols], atol=1e-12)


def test_xyz_goniometer_equals_pinocchio(tmp_path):
    _pinocchio_case(XYZ, "sample", imported(tmp_path, XYZ, "sample"))


def test_6r_arm_with_fixed_joints_and_rpy_offsets_equals_pinocchio(tmp_path):
    chain = imported(tmp_path, ARM, "tcp")
    assert chain.stage_names == ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
    _pinocchio_case(ARM, "tcp", chain)


def test_6r_arm_converted_to_dh_equals_pinocchio(tmp_path):
    """The D-H file kinsens dh writes for the imported arm: still pinocchio's FK and J."""
    stack = tmp_path / "arm.toml"
    assert main(["import-urdf", str(ARM), "--tip", "tcp", "--out", str(stack)]) == 0
    out = tmp_path / "arm_dh.toml"
    assert main(["dh", str(stack), "--convention", "modified", "--out", str(out)]) == 0
    _pinocchio_case(ARM, "tcp", load_chain(out), trials=3)


# ---------------------------------------------------------------------------
# refused files: one line naming the file


def _urdf(joints: str) -> bytes:
    import re

    names = sorted(set(re.findall(r'link="([a-z])"', joints)))
    body = "".join(f'<link name="{n}"/>' for n in names) + joints
    return f'<?xml version="1.0"?><robot name="r">{body}</robot>'.encode()


_J = '<joint name="{n}" type="{t}"><parent link="{p}"/><child link="{c}"/><axis xyz="0 0 1"/>' \
     '<limit lower="-1" upper="1"/>{extra}</joint>'


def j(n, t, p, c, extra=""):
    return _J.format(n=n, t=t, p=p, c=c, extra=extra)


@pytest.mark.parametrize(
    "data, tip, words",
    [
        (_urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "b", "c", '<mimic joint="j1"/>')), "c", "mimic"),
        (_urdf(j("j1", "planar", "a", "b")), "b", "planar joints are not supported"),
        (_urdf(j("j1", "floating", "a", "b")), "b", "floating joints are not supported"),
        (_urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "a", "c")), "zz", "unknown tip link 'zz'"),
        (_urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "c", "d")), "d", "several root links"),
        (_urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "b", "c") + j("j3", "revolute", "a", "c")), "c",
         "child of two joints"),
        (_urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "b", "a") + j("j3", "revolute", "c", "d")
               .replace('"c"', '"d"', 1).replace('<child link="d"/>', '<child link="c"/>')), "b", "loop"),
        (_urdf(j("j1", "revolute", "a", "b", ).replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>')), "b", "zero vector"),
        (_urdf(j("j1", "revolute", "a", "b").replace('<limit lower="-1" upper="1"/>', "")), "b", "needs <limit"),
        (_urdf(j("j1", "revolute", "a", "b").replace('lower="-1"', 'lower="nan"')), "b", "not a number: 'nan'"),
        (_urdf(j("j1", "prismatic", "a", "b").replace('upper="1"', 'upper="-2"')), "b", "lower must be less"),
        (_urdf(j("j1", "revolute", "a", "b", '<origin xyz="1e300 0 0"/>')), "b", "not a finite number of magnitude"),
        (_urdf(j("j1", "fixed", "a", "b")), "b", "no movable joint"),
        (_urdf(j("j1", "screw", "a", "b")), "b", "unknown type 'screw'"),
        (b"<robot><link name='a'/>", "a", "not well-formed XML"),
        (b"<model/>", "a", "expected <robot>"),
        (b'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;">]><robot name="&b;"/>', "a",
         "refused XML"),
        (b'<?xml version="1.0"?><!DOCTYPE r SYSTEM "file:///etc/passwd"><robot name="r"/>', "a", "refused XML"),
    ],
)
def test_refused_urdfs(tmp_path, capsys, data, tip, words):
    path = tmp_path / "bad.urdf"
    path.write_bytes(data)
    out = tmp_path / "out.toml"
    assert main(["import-urdf", str(path), "--tip", tip, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: ") and err.count("\n") == 1, err
    assert words in err, err
    assert not out.exists()


def test_tip_not_below_base_and_size_limit(tmp_path):
    data = _urdf(j("j1", "revolute", "a", "b") + j("j2", "revolute", "a", "c"))
    with pytest.raises(ChainError, match="tip link 'c' is not below base link 'b'"):
        parse_urdf(data, "c", "b", file="f.urdf")
    with pytest.raises(ChainError, match="file larger than"):
        parse_urdf(b" " * (5 << 20), "c", file="f.urdf")


# ---------------------------------------------------------------------------
# issue 32: numbers judged from their text first, special files, tiny numbers


def _run_import(path, *extra, timeout=20):
    import os
    import subprocess
    import sys

    import kinsens

    src = str(Path(kinsens.__file__).resolve().parent.parent)  # the kinsens under test, installed or not
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
    return subprocess.run(
        [sys.executable, "-m", "kinsens.cli", "import-urdf", path.name, "--tip", "b", *extra],
        cwd=path.parent, env=env, capture_output=True, text=True, timeout=timeout,
    )


@pytest.mark.parametrize("number", ["1e-999999999", "1e-500000", "1e5000000", "-1e+0999999999"])
def test_huge_exponents_are_refused_from_the_text(tmp_path, number):
    """The exponent is read before the exact value is built: no billion-digit power of ten."""
    import time

    data = _urdf(j("j1", "revolute", "a", "b", f'<origin xyz="0 0 {number}"/>'))
    path = tmp_path / "bad.urdf"
    path.write_bytes(data)
    proc = _run_import(path, "--out", "out.toml")  # a hang fails here, after 20 s
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("error: bad.urdf: joint 'j1' origin xyz: ")
    assert not (tmp_path / "out.toml").exists()
    t0 = time.perf_counter()
    with pytest.raises(ChainError, match="too (small|large)|magnitude at most"):
        parse_urdf(data, "b", file="f.urdf")
    assert time.perf_counter() - t0 < 1.0


def test_a_fifo_is_refused_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "robot.urdf"
    os.mkfifo(fifo)
    proc = _run_import(fifo, "--out", "out.toml")  # blocked on open before: fails after 20 s
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("error: robot.urdf: ") and "FIFO" in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.urdf"]


@pytest.mark.parametrize("attr, value", [("xyz", "0 0 1e-400"), ("xyz", "0 1e-41 0"), ("rpy", "0 0 -1e-60")])
def test_tiny_numbers_are_refused_as_in_a_chain_file(tmp_path, capsys, attr, value):
    """One rule: a number a chain file refuses as too small is refused in a URDF too, never zeroed."""
    path = tmp_path / "tiny.urdf"
    path.write_bytes(_urdf(j("j1", "revolute", "a", "b", f'<origin {attr}="{value}"/>')))
    out = tmp_path / "out.toml"
    assert main(["import-urdf", str(path), "--tip", "b", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: joint 'j1' origin {attr}: ") and err.count("\n") == 1, err
    assert "too small (its exact value needs more than 40 digits)" in err, err
    assert not out.exists()
    tiny = value.split()[[i for i, x in enumerate(value.split()) if x != "0"][0]]
    with pytest.raises(ChainError, match=r"too small \(its exact value needs more than 40 digits\)"):
        parse_chain(dumps_origin(tiny), "c.toml")


def dumps_origin(number: str) -> str:
    return (
        'name = "c"\nconvention = "stack"\n[[stages]]\nname = "x"\njoint = "prismatic"\nvariable = "d"\n'
        f'origin = ["0", "0", "{number}"]\naxis = [1, 0, 0]\nrange = ["0 mm", "1 mm"]\nrepeatability = "1 um"\n'
    )


@pytest.mark.parametrize("value", ["0 0 \uff11", "0 0 1\u0662", "0 0 0x10", "0 0 1_0", "0 0 inf"])
def test_urdf_numbers_are_plain_ascii_decimals(value):
    data = _urdf(j("j1", "revolute", "a", "b", f'<origin xyz="{value}"/>'))
    with pytest.raises(ChainError, match="not plain ASCII|not a number"):
        parse_urdf(data, "b", file="f.urdf")


def test_ordinary_urdf_numbers_stay_exact():
    data = _urdf(j("j1", "revolute", "a", "b", '<origin xyz="0.1 -2.5E-3 1e-20" rpy="0 0 1.5707963267948966"/>'))
    stage = parse_urdf(data, "b", file="f.urdf").stages[0]
    assert stage.placement[:3, 3].T.tolist() == [[sympy.Rational(1, 10), sympy.Rational(-1, 400), sympy.Rational(1, 10**20)]]


def test_import_description_says_which_repeatabilities_were_given(tmp_path, capsys):
    """The written description names the repeatability each kind of stage got, and whether it was given."""
    import tomllib

    from kinsens.cli import main

    urdf = str(Path(__file__).parent / "data" / "urdf" / "ur5_robot.urdf")
    main(["import-urdf", urdf, "--tip", "tool0", "--repeatability-revolute", "3 urad"])
    given = tomllib.loads(capsys.readouterr().out)
    assert "3e-06 rad per revolute stage (given)" in given["description"]
    assert "default" not in given["description"]
    assert {st["repeatability"] for st in given["stages"]} == {"3e-06 rad"}
    main(["import-urdf", urdf, "--tip", "tool0"])
    default = tomllib.loads(capsys.readouterr().out)
    assert "1e-05 rad per revolute stage (the default)" in default["description"]
    assert "prismatic" not in default["description"]  # UR5 has no prismatic stage
