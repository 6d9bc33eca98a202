"""The Jacobian straight from the stages (no generated code) equals the kernels'."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import chains_suite as cs
from kinsens.codegen import kernels
from kinsens.model.chain import load_chain
from kinsens.model.numeric import jacobian_at


@pytest.mark.parametrize(
    "build",
    [
        cs.jaco,  # twists of 60 degrees, offsets in theta
        lambda: cs.xyz_rot_tilt(1.0),  # parameters in the rows
        lambda: cs.gear("300"),  # a rate of 300
        cs.panda,  # modified D-H
        lambda: load_chain(Path(__file__).parent / "data" / "ppp_rz_p_rt_stack.toml"),  # a stack: origins, rpy, axes
        lambda: load_chain("PPPP-Rt-Rz"),
    ],
)
def test_jacobian_at_equals_the_kernel(build):
    chain = build()
    lo, hi = np.array(chain.ranges).T
    Q = lo + np.random.default_rng(0).random((3, chain.n)) * (hi - lo)
    expected = kernels.load(chain).jacobian(Q)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(jacobian_at(chain, Q), expected, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(jacobian_at(chain, Q[0]), expected[0], rtol=0, atol=1e-14 * scale)
