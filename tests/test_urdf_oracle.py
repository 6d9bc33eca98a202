"""Published robot arms, imported as a user would, against pinocchio's URDF loader.

Every URDF in ``tests/data/urdf/`` (public files, kinematics only; sources and
licences in that folder's README.md) is imported with ``kinsens import-urdf``
into a chain file, loaded with :func:`kinsens.load_chain`, and its generated
kernel's tool position, orientation and 6 x n Jacobian ``[v; w]`` are compared
with pinocchio's at 1000 random configurations within the joint limits.

The expected values come from pinocchio alone, built from the URDF text: the
joints between the two links are found in pinocchio's model (not from
kinsens's import), the joint limits are read from the XML here, and joints off
the chain (fingers, the joints above a base that is not the root) are set at
random too, since the pose of the tip in the base link's frame must not depend
on them.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin  # the test extra installs it (PyPI: pin): no skipping the oracle
import pytest

from kinsens import derive, load_chain
from kinsens.cli import main
from kinsens.codegen import kernels
from kinsens.model.urdf import parse_urdf

DATA = Path(__file__).parent / "data" / "urdf"
TRIALS = 1000
ATOL = 1e-10


@dataclass(frozen=True)
class Case:
    file: str
    tip: str
    base: str | None = None  # None: the root link (the CLI's default)

    @property
    def id(self) -> str:
        return Path(self.file).stem + ("" if self.base is None else f"@{self.base}")


# one case per file of the corpus (its published base and tool links), and one
# with a base link that is not the root (the arm's own base under its mount)
CASES = [
    Case("ur5_robot.urdf", "tool0"),
    Case("panda.urdf", "panda_hand_tcp"),
    Case("kinova.urdf", "j2s6s200_end_effector"),
    Case("kinova.urdf", "j2s6s200_end_effector", base="j2s6s200_link_base"),
    Case("so101_new_calib.urdf", "gripper_frame_link"),  # nearly parallel pitch axes
    Case("iiwa14_no_collision.urdf", "iiwa_link_ee"),
    Case("irb2400.urdf", "tool0"),
]
PARAMS = [pytest.param(c, id=c.id) for c in CASES]


def test_every_file_of_the_corpus_has_a_case():
    assert {c.file for c in CASES} == {p.name for p in DATA.glob("*.urdf")}


# ---------------------------------------------------------------------------
# the reference: pinocchio, and the URDF's own limits


def _limits(text: str) -> dict[str, tuple[float, float]]:
    """Travel of every movable joint as the URDF states it (continuous: one turn, -pi..pi)."""
    out = {}
    for el in ET.fromstring(text).findall("joint"):
        kind = el.get("type")
        if kind == "continuous":
            out[el.get("name")] = (-np.pi, np.pi)
        elif kind in ("revolute", "prismatic"):
            limit = el.find("limit")
            out[el.get("name")] = (float(limit.get("lower")), float(limit.get("upper")))
    return out


class Reference:
    """Pinocchio's model of one URDF, and the joints from *base* to *tip* in it."""

    def __init__(self, case: Case):
        self.text = (DATA / case.file).read_text(encoding="utf-8")
        self.model = pin.buildModelFromXML(self.text)
        self.data = self.model.createData()
        self.limits = _limits(self.text)
        body = pin.FrameType.BODY
        self.tip = self.model.getFrameId(case.tip, body)
        assert self.tip < len(self.model.frames), f"pinocchio has no link {case.tip!r}"
        if case.base is None:
            self.base = None
            stop = 0  # the universe: pinocchio's world frame is the URDF's root link
        else:
            self.base = self.model.getFrameId(case.base, body)
            assert self.base < len(self.model.frames), f"pinocchio has no link {case.base!r}"
            stop = self.model.frames[self.base].parentJoint
        chain, j = [], self.model.frames[self.tip].parentJoint
        while j != stop:
            assert j != 0, f"{case.tip!r} is not below {case.base!r} in pinocchio's model"
            chain.append(j)
            j = self.model.parents[j]
        self.joints = chain[::-1]  # base to tip
        self.names = [self.model.names[j] for j in self.joints]
        for j in self.joints:
            assert self.model.joints[j].nv == 1, self.model.names[j]

    def sample(self, seed: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(Q, off): *count* configurations of the chain's joints and of every other joint."""
        rng = np.random.default_rng(seed)
        names = list(self.model.names)[1:]
        lo = np.array([self.limits[n][0] for n in names])
        hi = np.array([self.limits[n][1] for n in names])
        every = lo + (hi - lo) * rng.random((count, len(names)))
        cols = [names.index(n) for n in self.names]
        return every[:, cols], every

    def q(self, every: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector (continuous joints as cos, sin) for joint values *every*."""
        q = pin.neutral(self.model)
        for k, joint in enumerate(self.model.joints[1:]):
            if joint.nq == 2:  # continuous (unbounded revolute): cos, sin
                q[joint.idx_q : joint.idx_q + 2] = np.cos(every[k]), np.sin(every[k])
            else:
                assert joint.nq == 1
                q[joint.idx_q] = every[k]
        return q

    def evaluate(self, every: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, R, J): the tip link origin's position, its orientation and J = [v; w] in the base link frame."""
        q = self.q(every)
        pin.framesForwardKinematics(self.model, self.data, q)
        tip = self.data.oMf[self.tip]
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        jac = jac[:, [self.model.joints[j].idx_v for j in self.joints]]
        if self.base is None:
            return tip.translation.copy(), tip.rotation.copy(), jac
        base = self.data.oMf[self.base]  # fixed with respect to the chain's joints
        rel = base.actInv(tip)
        rt = base.rotation.T
        return rel.translation.copy(), rel.rotation.copy(), np.vstack([rt @ jac[:3], rt @ jac[3:]])


def _seed(case: Case) -> int:
    return zlib.crc32(case.id.encode())


# ---------------------------------------------------------------------------
# kinsens, the way a user imports a URDF


def _import(tmp_path: Path, case: Case, capsys) -> Path:
    out = tmp_path / (Path(case.file).stem + ".toml")
    args = ["import-urdf", str(DATA / case.file), "--tip", case.tip, "--out", str(out)]
    if case.base is not None:
        args += ["--base", case.base]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 0, f"kinsens import-urdf {case.file} --tip {case.tip}: exit {code}: {err}"
    return out


@pytest.mark.parametrize("case", PARAMS)
def test_import_follows_the_urdf_joints_and_limits(case, tmp_path, capsys):
    """The stages are the URDF's movable joints base..tip in order, with the URDF's travels."""
    ref = Reference(case)
    urdf = parse_urdf((DATA / case.file).read_bytes(), case.tip, case.base, file=case.file)
    assert [s.joint_name for s in urdf.stages] == ref.names
    chain = load_chain(_import(tmp_path, case, capsys))
    assert chain.layout == "stack" and chain.n == len(ref.names)
    np.testing.assert_array_equal(np.array(chain.ranges), np.array([ref.limits[n] for n in ref.names]))


@pytest.mark.parametrize("case", PARAMS)
def test_kernel_equals_pinocchio_at_random_configurations(case, tmp_path, capsys):
    """Tool position and orientation (1e-10) and the 6 x n Jacobian (1e-10) at 1000 configurations."""
    ref = Reference(case)
    chain = load_chain(_import(tmp_path, case, capsys))
    kernel = kernels.load(chain)
    Q, every = ref.sample(_seed(case), TRIALS)
    expected = [ref.evaluate(row) for row in every]
    p = np.array([e[0] for e in expected])
    r = np.array([e[1] for e in expected])
    j = np.array([e[2] for e in expected])
    np.testing.assert_allclose(kernel.position(Q), p, rtol=0, atol=ATOL, err_msg="tool position")
    np.testing.assert_allclose(kernel.rotation(Q), r, rtol=0, atol=ATOL, err_msg="tool orientation")
    np.testing.assert_allclose(kernel.jacobian(Q), j, rtol=0, atol=ATOL, err_msg="Jacobian [v; w]")
    np.testing.assert_allclose(kernels.jacobian(chain, Q[:10]), j[:10], rtol=0, atol=ATOL, err_msg="kinsens.jacobian")


@pytest.mark.parametrize("case", PARAMS)
def test_imported_arm_derives_and_its_kernel_loads(case, tmp_path, capsys):
    chain = load_chain(_import(tmp_path, case, capsys))
    # unsimplified, as the kernels derive it (trigsimp of a 7-joint arm takes tens of seconds; exact either way)
    model = derive(chain, simplify=False)
    assert model.chain == chain and len(model.stage_frames) == chain.n
    kernel = kernels.load(chain)
    assert kernel.VARIABLES == tuple(chain.variables) and kernel.n == chain.n
    q = np.array([(lo + hi) / 2 for lo, hi in chain.ranges])
    assert kernel.position(q).shape == (3,) and kernel.jacobian(q).shape == (6, chain.n)
