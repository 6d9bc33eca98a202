"""Every cache keyed on a chain's structure sees everything its value depends on.

The caches of the kinematic form (the kernel cache and registry, the budget's
symbolic error columns, the worst case's Gram preparations) key on
:meth:`Chain.structure_key`, never on parameter values.  A chain that differs in
anything the kernels or the error columns depend on must miss them: the
``[tool]`` and ``[base]`` transforms, and the reference axis the joint frame of
an axis holding parameters is built from (chosen at the parameter values).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy

import kinsens
from kinsens.analysis import budget
from kinsens.analysis.sensitivity import sigma_from_jacobian
from kinsens.codegen import kernels
from kinsens.codegen import render as codegen
from kinsens.model.chain import parse_chain
from kinsens.model.numeric import jacobian_at
from kinsens.model.symbolic import derive, error_jacobian

STACK = """name = "keyed"
convention = "stack"
[parameters]
b = "{b}"
c = "{c}"
{base}
[[stages]]
name = "x"
joint = "prismatic"
variable = "d_x"
axis = ["1", "0", "0"]
range = ["-1 mm", "1 mm"]
repeatability = "1 um"
errors = {{ dy = "2 um", rz = "5 urad" }}
[[stages]]
name = "r"
joint = "revolute"
variable = "q"
origin = ["0.01", "0.02", "0.03"]
axis = ["1", "b", "c"]
range = ["-1 rad", "1 rad"]
repeatability = "10 urad"
errors = {{ rx = "3 urad" }}
[tool]
origin = [{tool}]
"""

Q = np.array([0.0004, 0.3])


def stack(b: str = "5", c: str = "5", tool: str = '"0", "0.05", "0.05"', base: str = "") -> kinsens.Chain:
    return parse_chain(STACK.format(b=b, c=c, tool=tool, base=base), f"<keyed b={b} c={c}>")


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A private kernel cache, an empty kernel registry and empty error-column cache."""
    monkeypatch.setenv("KINSENS_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(kernels, "_MODULES", {})
    monkeypatch.setattr(kernels, "_KERNELS", {})
    monkeypatch.setattr(budget, "_COLUMNS_CACHE", {})


def exact_error_columns(chain: kinsens.Chain, q: np.ndarray) -> np.ndarray:
    """The symbolic error Jacobian of *chain* itself at *q* (the oracle: no cache between chains)."""
    full = error_jacobian(derive(chain, simplify=False), simplify=False)
    env = {**chain.exact_values(), **{st.symbol: sympy.Float(v, 30) for st, v in zip(chain.stages, q)}}
    cols = list(chain.error_columns())
    return np.array(sympy.Matrix(full[:, cols]).xreplace(env).evalf(20), dtype=float)


def columns_at(chain: kinsens.Chain, q: np.ndarray) -> np.ndarray:
    """The budget's cached symbolic error columns of *chain*, evaluated at *q*."""
    env = {**chain.exact_values(), **{st.symbol: sympy.Float(v, 30) for st, v in zip(chain.stages, q)}}
    return np.array(sympy.Matrix(budget.symbolic_columns(chain)).xreplace(env).evalf(20), dtype=float)


@pytest.mark.parametrize(
    "other",
    [
        {"tool": '"0", "0.05", "0.08"'},
        {"base": '[base]\norigin = ["0", "0", "0"]\nrpy = ["0", "0", "30 deg"]'},
    ],
    ids=["tool", "base"],
)
def test_chains_differing_only_in_tool_or_base_get_their_own_error_columns_and_kernels(fresh, other):
    first, second = stack(), stack(**other)
    assert first.parameters == second.parameters and first.stages == second.stages
    assert first.structure_key() != second.structure_key()
    assert codegen.kernel_hash(first) != codegen.kernel_hash(second)
    # each cache filled by the first chain, then asked for the second
    for chain in (first, second):
        np.testing.assert_allclose(columns_at(chain, Q), exact_error_columns(chain, Q), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(kinsens.error_jacobian(chain, Q), exact_error_columns(chain, Q), rtol=1e-12, atol=1e-15)
    assert kernels.load(first).module is not kernels.load(second).module
    assert not np.allclose(kinsens.error_jacobian(first, Q), kinsens.error_jacobian(second, Q))


def test_an_axis_holding_parameters_keys_the_reference_axis_of_its_joint_frame(fresh):
    # b = c = 5: the joint frame is built from x (the axis's smallest component); b = c = 0: the
    # axis is x itself, so from y.  A kernel built from x divides by |x cross axis| = 0 there.
    oblique, along_x = stack("5", "5"), stack("0", "0")
    assert oblique.structure_key()[:4] == along_x.structure_key()[:4]
    assert oblique.structure_key() != along_x.structure_key()
    assert codegen.kernel_hash(oblique) != codegen.kernel_hash(along_x)
    # values that keep the reference share the kernel
    assert codegen.kernel_hash(stack("6", "4")) == codegen.kernel_hash(oblique)
    for chain in (oblique, along_x):  # the oblique chain fills every cache first
        rho = np.array(chain.rho())
        got = np.array(kinsens.sigma(chain, Q))
        assert np.all(np.isfinite(got))
        np.testing.assert_allclose(got, sigma_from_jacobian(jacobian_at(chain, Q), rho), rtol=1e-12)
        np.testing.assert_allclose(columns_at(chain, Q), exact_error_columns(chain, Q), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(kinsens.error_jacobian(chain, Q), exact_error_columns(chain, Q), rtol=1e-12, atol=1e-15)
    assert math.isfinite(float(np.asarray(kinsens.sigma(along_x, Q)).max()))


def test_the_worst_case_preparation_of_one_reference_axis_is_not_reused_for_another(fresh):
    # the Gram preparations are symbolic in the parameters and keyed on the structure key: before the
    # key held the reference axis, the second chain's preparation was the first's (NaN constants)
    from kinsens.analysis.worstcase import clear_caches

    oblique, along_x = stack("5", "5"), stack("0", "0")
    kinsens.worst_case(oblique)
    after = kinsens.worst_case(along_x)
    clear_caches()
    alone = kinsens.worst_case(along_x)
    assert after.certified and alone.certified
    np.testing.assert_allclose([after.sigma_r, after.sigma_p], [alone.sigma_r, alone.sigma_p], rtol=1e-12)
