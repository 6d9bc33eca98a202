"""The suite that is not ours: Robotics Toolbox for Python's D-H models as chain files.

``benchmarks/rtb/*.toml`` were written by ``benchmarks/rtb_chains.py`` from RTB's
models, and ``benchmarks/rtb/fkine.json`` holds RTB's own ``fkine`` poses at random
configurations of each file: the oracle here is RTB's numbers, not kinsens's
conventions (RTB itself is not needed to run this).  A sample of the models is
then maximized and checked against a dense sampled search, as the benchmark does
for all of them (``bench_worst_case.py --suite rtb``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import kinsens
from kinsens.analysis.worstcase import maximize_index
from kinsens.codegen import kernels

RTB = Path(__file__).resolve().parent.parent / "benchmarks" / "rtb"
FKINE = json.loads((RTB / "fkine.json").read_text(encoding="utf-8"))


def test_every_file_has_rtb_poses_and_every_pose_has_a_file():
    assert set(FKINE) == {p.stem for p in RTB.glob("*.toml")}
    assert len(FKINE) >= 40  # 20 models of at most 8 joints, two or three travels each


def _motion(joint: str, u: np.ndarray, m: float) -> np.ndarray:
    """docs/model.md: a translation by m along the unit axis u, or the rotation by m about it (Rodrigues)."""
    out = np.eye(4)
    if joint == "prismatic":
        out[:3, 3] = u * m
        return out
    k = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    out[:3, :3] = np.eye(3) + np.sin(m) * k + (1 - np.cos(m)) * (k @ k)
    return out


def _pose(chain, q: np.ndarray) -> np.ndarray:
    """base * prod(placement_i * Motion(axis_i, motion_i(q_i))) * tool, from the model's fields (docs/model.md)."""
    import sympy

    env = chain.exact_values()

    def num(m) -> np.ndarray:
        return np.array(sympy.Matrix(m).xreplace(env).evalf(30), dtype=float)

    t = num(chain.base_transform)
    for st, qi in zip(chain.stages, q):
        motion = float(sympy.sympify(st.motion).xreplace({**env, st.symbol: sympy.Float(qi, 30)}).evalf(30))
        t = t @ num(st.placement) @ _motion(st.joint, num(sympy.Matrix(st.axis)).reshape(3), motion)
    return t @ num(chain.tool_transform)


@pytest.mark.parametrize("stem", sorted(FKINE))
def test_chain_file_equals_rtb_fkine(stem):
    """The file as kinsens reads it (its one model: placements, axes, motions, base, tool) is RTB's arm."""
    chain = kinsens.load_chain(str(RTB / f"{stem}.toml"))
    for rec in FKINE[stem]:
        q, T = np.array(rec["q"]), np.array(rec["T"])
        assert np.abs(_pose(chain, q) - T).max() <= 1e-12


@pytest.mark.parametrize("stem", ["Panda", "Jaco-360", "Stanford"])
def test_kernels_of_rtb_chains_equal_rtb_fkine(stem):
    chain = kinsens.load_chain(str(RTB / f"{stem}.toml"))
    k = kernels.load(chain)
    for rec in FKINE[stem]:
        q, T = np.array(rec["q"]), np.array(rec["T"])
        assert np.abs(k.position(q) - T[:3, 3]).max() <= 1e-12
        assert np.abs(k.rotation(q) - T[:3, :3]).max() <= 1e-12


def _sampled(chain, col: int, n: int = 4000) -> float:
    lo = np.array([r[0] for r in chain.ranges])
    hi = np.array([r[1] for r in chain.ranges])
    Q = lo + (hi - lo) * np.random.default_rng(1).random((n, chain.n))
    return float(np.asarray(kinsens.sigma(chain, Q))[col].max())


@pytest.mark.parametrize("stem", ["Planar3-360", "Cobra600", "TwoLink-180", "Orion5", "Stanford"])
def test_certified_maximum_is_at_or_above_a_dense_sampled_search(stem):
    chain = kinsens.load_chain(str(RTB / f"{stem}.toml"))
    for col, which in enumerate("rp"):
        r = maximize_index(chain, which)
        assert r.certified, (stem, which, r.gap, r.stopped_by)
        sampled = _sampled(chain, col)
        assert r.bound >= sampled * (1 - 1e-12)
        assert r.value >= sampled * (1 - 1e-12)  # the search's point is at least as good as sampling
        assert maximize_index(chain, which).value == r.value  # a rerun gives the same number
