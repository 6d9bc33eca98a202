"""Structure the worst-case engine exploits: convexity in linear stages, and the second-order bound.

* A variable every active column is affine in (a linear stage's travel) makes
  the index convex in it, so its maximum lies at an end of the travel: the
  flags are proven on the columns, and a stage whose travel enters
  non-linearly (``d = d_x (L - d_x) / L``, maximum inside) is not flagged and
  its interior maximum is found.
* The first-order path's second-order bound (linearized columns at the box
  corners plus an interval-Hessian remainder) holds over sampled boxes and
  its excess shrinks quadratically with the box.

References are independent: dense sampling of the kernels, the closed-form
maximum of the interior case, and sigma computed by the zonotope method.
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import chains_suite as cs  # noqa: E402

import kinsens  # noqa: E402
from kinsens.analysis.budget import _merge_constant_parallel, symbolic_columns  # noqa: E402
from kinsens.analysis.sensitivity import max_norm_signs  # noqa: E402
from kinsens.analysis.worstcase.bounders import FirstOrderBounder  # noqa: E402
from kinsens.analysis.worstcase.branch import end_dims, travel_ends  # noqa: E402
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG  # noqa: E402
from kinsens.analysis.worstcase.gram import prepare_columns, prepare_index  # noqa: E402
from kinsens.analysis.worstcase.search import maximize_index  # noqa: E402
from kinsens.codegen.kernels import error_jacobian  # noqa: E402
from kinsens.core.interval import Interval  # noqa: E402
from kinsens.model.chain import chain_from_rows, error_slots  # noqa: E402


def _flags(prep):
    return dict(zip(prep.searched, prep.convex))


def test_linear_stages_are_flagged_convex_and_rotary_ones_not():
    chain = cs.seven_stage()
    prep = prepare_index(chain, "p", tuple(True for _ in chain.stages))
    flags = _flags(prep)
    assert flags, prep.searched
    for var, convex in flags.items():
        joint = chain.stages[chain.variables.index(var)].joint
        assert convex == (joint == "prismatic"), (var, joint)
    assert any(flags.values())


def _interior_chain():
    # a rotary stage carrying a linear stage whose extension d = d_x (L - d_x) / L peaks mid-travel
    rows = [
        {"name": "rot", "joint": "revolute", "variable": "theta", "a": "20 mm", "alpha": "pi/2", "d": "0",
         "theta": "theta", "range": ["-90 deg", "90 deg"], "repeatability": "10 urad"},
        {"name": "lin", "joint": "prismatic", "variable": "d_x", "a": "0", "alpha": "0",
         "d": "d_x*(L - d_x)/L + 5 mm", "theta": "0", "range": ["0 mm", "100 mm"], "repeatability": "1 um"},
    ]
    return chain_from_rows("R-Pquad", rows, parameters={"L": "100 mm"})


def test_a_travel_entering_non_linearly_is_not_flagged_and_its_interior_maximum_is_found():
    chain = _interior_chain()
    prep = prepare_index(chain, "p", (True, False))
    assert _flags(prep) == {"d_x": False}
    r = maximize_index(chain, "p", ["rot"], budget=400_000)
    # sigma_p = rho |p - o_rot| = 10 urad * sqrt(a^2 + d^2), d largest (30 mm) at d_x = 50 mm
    exact = 10e-6 * math.hypot(0.020, 0.025 + 0.005)
    assert r.value == pytest.approx(exact, rel=1e-9)
    assert r.q["d_x"] == pytest.approx(0.05, abs=1e-4)
    assert r.bound >= exact and r.certified


def test_travel_end_root_boxes_cover_every_corner_of_the_convex_variables():
    lo, hi = np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 5.0])
    blo, bhi = travel_ends(lo, hi, end_dims(lo, hi, np.array([True, False, True]), DEFAULT_CONFIG))
    assert blo.shape == (4, 3)
    corners = {(a, c) for a, c in zip(blo[:, 0], blo[:, 2])}
    assert corners == {(0.0, 2.0), (0.0, 5.0), (1.0, 2.0), (1.0, 5.0)}
    assert np.array_equal(blo[:, [0, 2]], bhi[:, [0, 2]])
    assert np.all(blo[:, 1] == -1.0) and np.all(bhi[:, 1] == 1.0)
    blo, bhi = travel_ends(lo, hi, end_dims(lo, hi, None, DEFAULT_CONFIG))
    assert np.array_equal(blo, lo[None]) and np.array_equal(bhi, hi[None])


def test_sigma_p_of_linear_and_rotary_chains_never_below_dense_sampling():
    # the travel ends take the place of the linear variables: compare against samples over the whole box
    for chain in (cs.seven_stage(), cs.xyz_rot_tilt(1.0), cs.stanford()):
        r = maximize_index(chain, "p", None, budget=600_000)
        lo = np.array([x[0] for x in chain.ranges])
        hi = np.array([x[1] for x in chain.ranges])
        rng = np.random.default_rng(5)
        Q = lo + rng.random((4000, chain.n)) * (hi - lo)
        sp = np.asarray(kinsens.sigma(chain, Q)[1])
        assert r.bound >= sp.max(), chain.name
        assert r.value >= sp.max() * (1 - 1e-9), chain.name


# ---------------------------------------------------------------------------
# the second-order bound of the first-order path (many columns: the error budget's)


def _all_components(chain):
    values = {}
    for s in chain.stages:
        for comp in error_slots(s.joint)[1:]:
            values[f"{s.name}.{comp}"] = 1e-6 if comp.startswith("d") else 20e-6
    return chain.with_errors(values)


@pytest.fixture(scope="module")
def budget_prep():
    import sympy

    chain = _all_components(kinsens.load_chain("PPPP-Rt-Rz"))
    h = np.asarray(chain.error_half_widths(chain.resolve_active(None)), dtype=float)
    full = symbolic_columns(chain)
    cols = [sympy.Matrix([full[r, k] for r in range(3)]) for k in range(full.shape[1])]
    hm = _merge_constant_parallel(chain, cols, h)
    moving = tuple(bool(x > 0) for x in hm)
    stage_of = tuple(chain.stage_index(stage) for stage, _ in chain.error_components)
    prep = prepare_columns(("test-convexity", moving), chain, "p", cols, moving, stage_of)
    assert prep.method == "first-order" and prep.column_hessian is not None
    return chain, h, prep, hm


def _sigma_p(chain, h, Q):
    C = error_jacobian(chain, Q)[:, 0:3, :] * h[None, None, :]
    moving = np.flatnonzero(h > 0)
    return max_norm_signs(C[:, :, moving])[0]


def test_second_order_bound_holds_over_sampled_boxes_and_converges_quadratically(budget_prep):
    chain, h, prep, hm = budget_prep
    bounder = FirstOrderBounder(prep, hm[list(prep.cols)])
    idx = list(prep.searched_idx)
    ranges = np.asarray(chain.ranges, dtype=float)
    rng = np.random.default_rng(2)
    excess = {}
    for width in (0.2, 0.1, 0.05):
        for trial in range(4):
            # convex variables at a travel end (as the search puts them), the others a box of this width
            lo = np.empty(len(idx))
            hi = np.empty(len(idx))
            for k, (i, convex) in enumerate(zip(idx, prep.convex)):
                a, b = ranges[i]
                if convex:
                    lo[k] = hi[k] = a if trial % 2 else b
                else:
                    c = a + (b - a) * (0.2 + 0.6 * (trial / 3))
                    lo[k], hi[k] = c - width / 2, c + width / 2
            boxes = [Interval(lo[None, k], hi[None, k]) for k in range(len(idx))]
            second = bounder._second_order(0.5 * (lo + hi)[None], (0.5 * (hi - lo))[None], (hi > lo)[None], boxes)
            assert second is not None
            # samples inside the box, every other variable in the middle of its travel
            q = 0.5 * (ranges[:, 0] + ranges[:, 1])
            corners = np.array(list(itertools.product(*zip(lo, hi))))
            T = np.vstack([lo + rng.random((300, len(idx))) * (hi - lo), corners])
            Q = np.repeat(q[None], T.shape[0], axis=0)
            Q[:, idx] = T
            sampled = float(_sigma_p(chain, h, Q).max())
            assert second[0] >= sampled, (width, trial)
            excess.setdefault(width, []).append(float(second[0]) - sampled)
    # halving the box divides the excess over the sampled maximum by about four (not two)
    ratios = [np.median(excess[w]) / np.median(excess[w / 2]) for w in (0.2, 0.1)]
    assert all(r > 3.0 for r in ratios), ratios


def test_budget_of_all_36_components_certifies_and_is_not_below_sampling():
    chain = _all_components(kinsens.load_chain("PPPP-Rt-Rz"))
    b = kinsens.budget(chain, samples=2000)
    assert b.position.certified and b.rotation.certified, (b.position.gap, b.rotation.gap)
    h = np.asarray(chain.error_half_widths(chain.resolve_active(None)), dtype=float)
    lo = np.array([x[0] for x in chain.ranges])
    hi = np.array([x[1] for x in chain.ranges])
    rng = np.random.default_rng(9)
    Q = lo + rng.random((3000, chain.n)) * (hi - lo)
    sampled = float(_sigma_p(chain, h, Q).max())
    assert b.position.bound >= b.position.worst_case >= sampled * (1 - 1e-12)


def test_results_name_the_variables_searched_at_travel_ends():
    from kinsens.cli.sigma import _searched

    r = maximize_index(cs.stanford(), "p", None, budget=50_000)
    assert r.at_travel_ends == ("d_j3",) and "d_j3" in r.searched
    assert "d_j3 (ends)" in _searched(r) and "q_j2 (ends)" not in _searched(r)
    assert maximize_index(cs.puma560(), "p", None, budget=50_000).at_travel_ends == ()
