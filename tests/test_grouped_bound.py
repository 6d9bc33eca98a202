"""The grouped triangle inequality of chains with many columns: a group's columns seen from its
base frame (against 4x4 products and complex steps of the D-H rows), the reach relaxation of
sigma_p's inner groups, and the bounds it gives long chains (never below sampled values)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))

import chains_suite as cs
from conftest import (
    _rz,
    _tr,
    build,
    chain_rows,
    complex_step_jacobian,
    forward,
    row_functions,
    too_large,
)

import kinsens
from kinsens.analysis.worstcase import floors
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG, SearchConfig
from kinsens.analysis.worstcase.reach import reach_from
from kinsens.analysis.worstcase.search import RTOL, maximize_index
from kinsens.core.errors import ChainError


def _stage_frame(q, k, funcs, convention):
    """The frame of stage k after its motion, from the D-H rows (identity for k = -1): standard rows
    after ``Rz(theta) Tz(d)`` (before the row's ``Tx(a) Rx(alpha)``), modified rows frame k."""
    t = np.eye(4, dtype=complex)
    for j in range(k + 1):
        a, alpha, d, theta = (complex(x) for x in funcs[j](q[j]))
        if convention == "standard" and j == k:
            return (t @ _rz(theta) @ _tr(z=d)).real
        t = t @ forward_row(a, alpha, d, theta, convention)
    return t.real


def forward_row(a, alpha, d, theta, convention):
    from conftest import _rx

    if convention == "standard":
        return _rz(theta) @ _tr(z=d) @ _tr(x=a) @ _rx(alpha)
    return _rx(alpha) @ _tr(x=a) @ _rz(theta) @ _tr(z=d)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chain_rows(min_stages=3, max_stages=6), st.data())
def test_a_groups_columns_are_the_chains_seen_from_its_base(rows_conv, data):
    rows, convention = rows_conv
    try:
        chain = build(rows, convention)
    except ChainError as exc:  # pragma: no cover - a documented refusal of huge closed forms
        assert too_large(exc)
        return
    n = chain.n
    a = data.draw(st.integers(0, n - 2))
    b = data.draw(st.integers(a, n - 1))
    rho = np.asarray(chain.rho(None), dtype=float)
    tool = b == n - 1
    sub = floors.sub_chain(chain, a, b, tool, rho)
    assert [s.name for s in sub.stages] == [s.name for s in chain.stages[a : b + 1]]
    assert sub.rho(None) == tuple(rho[a : b + 1])
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    funcs = row_functions(chain)
    reach = reach_from(chain, b + 1)
    for _ in range(3):
        q = np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])
        J = complex_step_jacobian(chain, q)  # (6, n) at the last D-H frame's origin (no tool here)
        base = _stage_frame(q, a - 1, funcs, convention)  # stage a - 1's frame in frame 0: the group's base
        R = base[:3, :3]
        Js = np.asarray(kinsens.jacobian(sub, q[a : b + 1]))  # (6, b - a + 1), in the group's base
        for j, i in enumerate(range(a, b + 1)):
            w = R @ Js[3:, j]
            assert np.allclose(J[3:, i], w, atol=1e-9)
            if tool:
                assert np.allclose(J[:3, i], R @ Js[:3, j], atol=1e-9)
            else:
                # z_i x (p - o_i) = z_i x (o_b - o_i) + z_i x (p - o_b)
                p = forward(chain, q, funcs=funcs).real[:3, 3]
                o_b = _stage_frame(q, b, funcs, convention)[:3, 3]  # the group's end: stage b's frame
                assert np.allclose(J[:3, i], R @ Js[:3, j] + np.cross(w, p - o_b), atol=1e-9)
                assert np.linalg.norm(p - o_b) <= reach * (1 + 1e-12)


def test_twelve_stages_sigma_r_certifies_by_groups_and_sigma_p_is_bounded_tightly():
    chain = cs.general_revolute(12, 12)
    r = maximize_index(chain, "r", None, budget=2_000_000)
    assert r.method == "first-order" and len(r.columns) == 12
    # two groups of six: their maxima add up to the chain's (the groups turn freely against each other)
    assert r.certified and r.gap <= RTOL
    p = maximize_index(chain, "p", None, budget=2_000_000)
    lo = np.array([x[0] for x in chain.ranges])
    hi = np.array([x[1] for x in chain.ranges])
    Q = lo + np.random.default_rng(5).random((3000, 12)) * (hi - lo)
    sr, sp = kinsens.sigma(chain, Q)
    assert r.bound >= sr.max() and p.bound >= sp.max() and p.value >= sp.max() * (1 - 1e-12)
    # the columns' triangle inequality gives a gap of 0.43; four groups of three give < 0.06
    assert p.gap < 0.06


def test_a_chain_with_no_closed_form_gets_the_grouped_bound():
    chain = cs.general_revolute(20, 12)
    lo = np.array([x[0] for x in chain.ranges])
    hi = np.array([x[1] for x in chain.ranges])
    Q = lo + np.random.default_rng(7).random((2000, 20)) * (hi - lo)
    sr, sp = kinsens.sigma(chain, Q)
    for which, samples, tri in (("r", sr, 200e-6), ("p", sp, None)):
        m = maximize_index(chain, which, None, budget=1_000_000)
        assert m.method == "triangle"
        assert m.bound >= samples.max() and m.value >= samples.max() * (1 - 1e-12)
        if tri is not None:
            # sum rho_i = 200 urad is the columns' triangle inequality; the groups of six give < 1.02 x the value
            assert m.bound < tri and m.gap < 0.02


@pytest.mark.parametrize("which", ["r", "p"])
def test_group_floor_of_a_short_chain_is_above_its_certified_maximum(which):
    # grouping is a relaxation: on a chain the enumerated search certifies, the groups' sum is not below it
    chain = cs.puma560()
    rho = np.asarray(chain.rho(None), dtype=float)
    cols = [i for i in range(chain.n) if which == "p" or chain.stages[i].joint == "revolute"]
    gf = floors.group_floor(chain, which, rho, cols, None, 2_000_000, float("inf"), maximize_index, DEFAULT_CONFIG)
    exact = maximize_index(chain, which, None, budget=4_000_000)
    assert exact.certified and gf.bound >= exact.value
    # the groups of one of the sizes tried (sizes below the column count; else one group), whose sum is smallest
    sizes = [g for g in DEFAULT_CONFIG.group_columns(which) if g < len(cols)] or [len(cols)]
    assert len(gf.groups) in {-(-len(cols) // size) for size in sizes}
    assert gf.bound == min(floors.group_partition(chain, which, rho, cols, size, None, 2_000_000 / len(sizes),
                                                  float("inf"), maximize_index, DEFAULT_CONFIG).bound for size in sizes)


def test_a_group_the_model_refuses_leaves_the_columns_triangle_inequality(monkeypatch):
    chain = cs.general_revolute(12, 12)

    def refuse(*a, **k):
        raise ChainError("<12R>: stages: closed-form kinematics exceed the limit")

    monkeypatch.setattr(floors, "one_group", refuse)
    rho = np.asarray(chain.rho(None), dtype=float)
    gf = floors.group_floor(chain, "r", rho, list(range(12)), None, 100_000, float("inf"), maximize_index, DEFAULT_CONFIG)
    assert gf.bound == float("inf") and gf.groups == ()
    r = maximize_index(chain, "r", None, budget=300_000)
    # the bound falls back to sum rho_i (unit axes), still above every sample
    assert r.bound == pytest.approx(sum(chain.rho(None)), rel=1e-9) and not r.certified


def test_an_enumerated_search_that_stops_at_its_budget_gets_the_grouped_bound():
    chain = cs.panda()
    lo = np.array([x[0] for x in chain.ranges])
    hi = np.array([x[1] for x in chain.ranges])
    Q = lo + np.random.default_rng(11).random((3000, chain.n)) * (hi - lo)
    sampled = float(np.max(kinsens.sigma(chain, Q)[0]))
    r = maximize_index(chain, "r", None, budget=2_000_000)
    assert r.method == "gram" and r.stopped_by == "work" and not r.certified
    assert r.bound >= r.value >= sampled * (1 - 1e-12)
    rho = np.asarray(chain.rho(None), dtype=float)
    gf = floors.group_floor(chain, "r", rho, list(range(7)), None, 0.05 * 2_000_000, float("inf"), maximize_index,
                            DEFAULT_CONFIG)
    assert r.bound <= gf.bound
    # without groups (sizes past the column count) the same search ends with a looser bound
    plain = maximize_index(chain, "r", None, budget=2_000_000, config=SearchConfig(group_columns_r=(50,)))
    assert plain.bound > 1.02 * r.bound and plain.value >= sampled * (1 - 1e-12)
