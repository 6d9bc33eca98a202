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


# ---------------------------------------------------------------------------
# the time limit on the longest chains (issue: 64 joints from a URDF, --time-limit 20 took 52 s)


def _urdf(n: int) -> bytes:
    """A serial URDF of *n* joints (every fourth prismatic) with general (non right-angle) rpy offsets:
    the closed form is refused after a few stages and the composed form is used."""
    rng = np.random.default_rng(3)
    links = "".join(f'<link name="l{i}"/>' for i in range(n + 1))
    joints = []
    for i in range(n):
        kind = "prismatic" if i % 4 == 3 else "revolute"
        xyz = " ".join(f"{v:.3f}" for v in rng.uniform(-0.05, 0.1, 3))
        rpy = " ".join(f"{v:.3f}" for v in rng.uniform(-1.2, 1.2, 3))
        limit = '<limit lower="0" upper="0.1"/>' if kind == "prismatic" else '<limit lower="-1" upper="1"/>'
        joints.append(f'<joint name="j{i}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
                      f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>{limit}</joint>')
    return f'<?xml version="1.0"?><robot name="long{n}">{links}{"".join(joints)}</robot>'.encode()


def test_time_limit_holds_cold_on_a_64_joint_urdf_chain(tmp_path):
    """``kinsens sigma CHAIN --time-limit T`` returns within 1.2 T + 0.5 s on the longest chain, cold.

    Cold: a fresh kernel cache and a fresh interpreter (derivation, kernel generation, seeds, local
    search all have to stop at the deadline).  The allowance on top of 1.2 T + 0.5 s is the start-up of
    the interpreter and the imports of the command, measured here the same way (a command that does
    nothing else), plus 0.3 s for the scheduling of two processes on a loaded 2-core runner.
    """
    import json
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    from kinsens.cli.import_urdf import urdf_to_toml

    path = tmp_path / "long64.toml"
    path.write_text(urdf_to_toml(_urdf(64), "l64", None, 1e-6, 1e-5, "long64.urdf"))
    src = str(Path(kinsens.__file__).resolve().parent.parent)  # the kinsens under test, installed or not
    env = dict(os.environ, KINSENS_CACHE=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import kinsens.cli, kinsens.cli.sigma"], env=env, check=True, timeout=60)
    startup = time.perf_counter() - t0
    T = 3.0
    limit = 1.2 * T + 0.5 + startup + 0.3
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "kinsens.cli", "sigma", str(path), "--time-limit", str(T), "--json"],
                              env=env, capture_output=True, text=True, timeout=limit + 5)
    except subprocess.TimeoutExpired:
        pytest.fail(f"no answer after {limit + 5:.1f} s (the promise: {limit:.1f} s)")
    elapsed = time.perf_counter() - t0
    assert done.returncode == 1, done.stderr  # not certified
    doc = json.loads(done.stdout)
    assert elapsed <= limit, (elapsed, limit, startup)
    assert doc["stopped_by"] == "time" and doc["certified"] is False
    # a valid bound above an honest value at an in-range configuration
    assert doc["bound_r_mdeg"] >= doc["sigma_r_mdeg"] > 0 and doc["bound_p_um"] >= doc["sigma_p_um"] > 0
    chain = kinsens.load_chain(path)
    for key in ("q_r", "q_p"):
        for stage in chain.stages:
            lo, hi = stage.range
            assert lo <= doc[key][stage.variable] <= hi
