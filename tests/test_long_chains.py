"""Long chains: right-angle twists derive and evaluate at any allowed length; general twists are
kept in composed form (a product of stage transforms) before the closed form grows without bound."""

from __future__ import annotations

import numpy as np
import pytest

import kinsens
from kinsens.analysis.sensitivity import brute_force_sigma, sigma_from_jacobian
from kinsens.core.errors import ChainError
from kinsens.model.chain import chain_from_rows
from kinsens.model.symbolic import MAX_TRANSFORM_OPS, derive


def _rows(n: int, twist) -> list[dict]:
    rng = np.random.default_rng(7)
    rows = []
    for i in range(n):
        rev = i % 2 == 1
        rows.append(
            {
                "name": f"s{i}",
                "joint": "revolute" if rev else "prismatic",
                "variable": f"q{i}",
                "a": f"{int(rng.integers(0, 9))}/100",
                "alpha": twist(i, rng),
                "d": "1/10" if rev else f"q{i}",
                "theta": f"q{i}" if rev else "0",
                "range": ["-1 rad", "1 rad"] if rev else ["0 m", "0.1 m"],
                "repeatability": f"{int(rng.integers(1, 9))} urad" if rev else f"{int(rng.integers(1, 9))} um",
            }
        )
    return rows


def _right_angles(i, rng):
    return ["0", "pi/2", "-pi/2", "pi"][int(rng.integers(0, 4))]


@pytest.fixture(scope="module")
def long_chain():
    return chain_from_rows("long16", _rows(16, _right_angles))


def test_sixteen_stage_chain_sigma_is_exact(long_chain):
    Q = np.random.default_rng(0).uniform(0.0, 0.1, (3, long_chain.n))
    sr, sp = kinsens.sigma(long_chain, Q)
    J = kinsens.jacobian(long_chain, Q)
    reference = brute_force_sigma(J, np.array(long_chain.rho()))
    np.testing.assert_allclose(sr, reference[:, 0], rtol=1e-12)
    np.testing.assert_allclose(sp, reference[:, 1], rtol=1e-12)
    zono = sigma_from_jacobian(J, np.array(long_chain.rho()), method="zonotope")
    np.testing.assert_allclose(zono, reference, rtol=1e-12)


def test_sixteen_stage_jacobian_against_central_differences(long_chain):
    q = np.random.default_rng(1).uniform(0.0, 0.1, long_chain.n)
    from kinsens.codegen.kernels import load

    kernel = load(long_chain)
    J = kernel.jacobian(q)
    h = 1e-6
    for i in range(long_chain.n):
        dq = np.zeros(long_chain.n)
        dq[i] = h
        fd = (kernel.position(q + dq) - kernel.position(q - dq)) / (2 * h)
        np.testing.assert_allclose(J[:3, i], fd, atol=1e-8)


def test_general_twists_kept_composed_before_blowing_up():
    rows = _rows(14, lambda i, rng: f"{int(rng.integers(1, 9))}/10")
    chain = chain_from_rows("general14", rows)
    model = derive(chain, simplify=False)
    assert model.form == "composed" and model.position is None
    with pytest.raises(ChainError, match=f"would exceed {MAX_TRANSFORM_OPS} operations"):
        model.in_base()
