"""Shared test helpers: an independent numeric forward kinematics, random D-H chains, the CLI.

Kept small on purpose; test modules import the plain functions with
``from conftest import ...`` (pytest puts this folder on ``sys.path``).
"""

from __future__ import annotations

import sympy
import numpy as np
import pytest
from hypothesis import strategies as st

from kinsens.chain import Chain, chain_from_rows

BUILTINS = ("PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt")


# ---------------------------------------------------------------------------
# an independent forward kinematics (numpy, complex-safe), straight from the D-H rows


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    z, o = 0 * t, 0 * t + 1
    return np.array([[c, -s, z, z], [s, c, z, z], [z, z, o, z], [z, z, z, o]])


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    z, o = 0 * t, 0 * t + 1
    return np.array([[o, z, z, z], [z, c, -s, z], [z, s, c, z], [z, z, z, o]])


def _tr(x=0.0, z=0.0):
    m = np.eye(4, dtype=complex)
    m[0, 3], m[2, 3] = x, z
    return m


def row_functions(chain: Chain, params=None):
    """Per stage, numeric functions ``q_i -> (a, alpha, d, theta)`` with the parameter values bound."""
    values = dict(chain.parameters)
    values.update(params or {})
    env = {sympy.Symbol(k, real=True): v for k, v in values.items()}
    return [
        sympy.lambdify([s.symbol], [getattr(s, k).subs(env) for k in ("a", "alpha", "d", "theta")], "numpy")
        for s in chain.stages
    ]


def forward(chain: Chain, q, params=None, funcs=None) -> np.ndarray:
    """4x4 tool transform in D-H frame 0 at *q* (may be complex), from the rows directly.

    Each row's entries are evaluated with their own lambdified sympy expression
    (a single stage entry, not the derived model), so this is an independent
    reference for :func:`kinsens.derive` and the kernels.
    """
    funcs = funcs or row_functions(chain, params)
    t = np.eye(4, dtype=complex)
    for f, qi in zip(funcs, q):
        a, alpha, d, theta = (complex(x) + 0j for x in f(qi))
        if chain.convention == "standard":
            m = _rz(theta) @ _tr(z=d) @ _tr(x=a) @ _rx(alpha)
        else:
            m = _rx(alpha) @ _tr(x=a) @ _rz(theta) @ _tr(z=d)
        t = t @ m
    return t


def complex_step_jacobian(chain: Chain, q, h: float = 1e-20) -> np.ndarray:
    """6 x n Jacobian by complex step of :func:`forward` (J_w = vee(dR/dq R^T))."""
    q = np.asarray(q, dtype=float)
    funcs = row_functions(chain)
    r0 = forward(chain, q, funcs=funcs).real[:3, :3]
    cols = []
    for i in range(len(q)):
        qc = q.astype(complex)
        qc[i] += 1j * h
        t = forward(chain, qc, funcs=funcs)
        dp = t[:3, 3].imag / h
        dr = t[:3, :3].imag / h
        w = dr @ r0.T
        cols.append(np.concatenate([dp, [w[2, 1], w[0, 2], w[1, 0]]]))
    return np.array(cols).T


def random_q(chain: Chain, rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])


# ---------------------------------------------------------------------------
# random D-H chains (hypothesis)

_ANGLES = ["0", "pi", "pi/2", "-pi/2", "pi/3", "3*pi/4", "-pi/6", "1/3", "-7/5"]
_LENGTHS = ["0", "1/10", "-3/20", "l1", "-l1", "l1/2 + 1/50", "7/100"]


@st.composite
def chain_rows(draw, min_stages: int = 1, max_stages: int = 8):
    """(rows, convention): random prismatic/revolute D-H rows, exact offsets, random signs."""
    n = draw(st.integers(min_stages, max_stages))
    convention = draw(st.sampled_from(["standard", "modified"]))
    rows = []
    for i in range(n):
        joint = draw(st.sampled_from(["prismatic", "revolute"]))
        v = f"q{i}"
        sign = draw(st.sampled_from(["", "-", "2*", "-1/2*"]))
        a = draw(st.sampled_from(_LENGTHS))
        alpha = draw(st.sampled_from(_ANGLES))
        if joint == "prismatic":
            d = f"{draw(st.sampled_from(_LENGTHS))} + {sign}{v}"
            theta = draw(st.sampled_from(_ANGLES))
            rng, rep = ["-50 mm", "50 mm"], f"{draw(st.integers(1, 30)) / 10} um"
        else:
            d = draw(st.sampled_from(_LENGTHS))
            theta = f"{draw(st.sampled_from(_ANGLES))} + {sign}{v}"
            rng, rep = ["-90 deg", "90 deg"], f"{draw(st.integers(1, 300))} urad"
        rows.append(dict(name=f"s{i}", joint=joint, variable=v, a=a, alpha=alpha, d=d, theta=theta,
                         range=rng, repeatability=rep))
    return rows, convention


def build(rows, convention="standard", name="random", **kw) -> Chain:
    kw.setdefault("parameters", {"l1": "12 cm"})
    return chain_from_rows(name, rows, convention=convention, **kw)


# ---------------------------------------------------------------------------
# the command line, in process


@pytest.fixture
def run_cli(capsys):
    """``run_cli(*argv) -> (status, stdout, stderr)`` through :func:`kinsens.cli.main`."""
    from kinsens.cli import main

    def run(*argv: str):
        try:
            status = main(list(argv))
        except SystemExit as exc:  # argparse errors
            status = exc.code
        out, err = capsys.readouterr()
        return status, out, err

    return run
