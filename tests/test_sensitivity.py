"""Tests of kinsens.analysis.sensitivity: sigma_r, sigma_p exact for any chain length, and the
Python API's refusal, in one clear error, of what is not a configuration or a parameter value
(an empty active set, NaN, complex numbers, dates, strings).

References are independent of the code under test: a plain numpy D-H
forward-kinematics / geometric Jacobian written here (no sympy), and
brute-force enumeration of all 2^n vertices of the error box.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

import kinsens
from kinsens.analysis.sensitivity import (
    brute_force_sigma,
    max_norm_brute,
    max_norm_vertex,
    max_norm_zonotope,
    sigma,
    sigma_from_jacobian,
)
from kinsens.core.errors import UsageError
from kinsens.model.chain import chain_from_rows, load_chain

REL = 1e-12

# ---------------------------------------------------------------------------
# independent reference: numpy D-H kinematics


def _rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _tr(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    t = np.eye(4)
    t[0, 3], t[2, 3] = x, z
    return t


def dh_jacobian(rows: list[dict], q: np.ndarray, convention: str) -> np.ndarray:
    """Geometric Jacobian (6, n) in frame 0 of a numeric D-H chain.

    rows: dicts with joint, a, alpha, d0, theta0, c (variable enters as
    d = d0 + c q or theta = theta0 + c q).
    """
    n = len(rows)
    frames_axis, origins = [], []
    t = np.eye(4)
    for r, qi in zip(rows, q):
        d = r["d0"] + (r["c"] * qi if r["joint"] == "prismatic" else 0.0)
        th = r["theta0"] + (r["c"] * qi if r["joint"] == "revolute" else 0.0)
        if convention == "standard":
            frames_axis.append(t[:3, 2].copy())
            origins.append(t[:3, 3].copy())
            t = t @ _rz(th) @ _tr(z=d) @ _tr(x=r["a"]) @ _rx(r["alpha"])
        else:
            pre = t @ _rx(r["alpha"]) @ _tr(x=r["a"])
            frames_axis.append(pre[:3, 2].copy())
            origins.append(pre[:3, 3].copy())
            t = pre @ _rz(th) @ _tr(z=d)
    p = t[:3, 3]
    J = np.zeros((6, n))
    for i, r in enumerate(rows):
        z, o = frames_axis[i], origins[i]
        if r["joint"] == "prismatic":
            J[:3, i] = r["c"] * z
        else:
            J[:3, i] = r["c"] * np.cross(z, p - o)
            J[3:, i] = r["c"] * z
    return J


NICE = {"0": 0.0, "pi/2": math.pi / 2, "pi": math.pi, "3*pi/2": 3 * math.pi / 2, "-pi/2": -math.pi / 2}


@st.composite
def numeric_rows(draw, min_n=1, max_n=8, nice=False):
    """Random D-H rows as numbers (and the chain-file strings for them)."""
    n = draw(st.integers(min_n, max_n))
    if nice is None:  # either
        nice = draw(st.booleans())
    rows = []
    for i in range(n):
        joint = draw(st.sampled_from(["prismatic", "revolute"]))
        a = draw(st.integers(-300, 300)) / 1000
        d0 = draw(st.integers(-300, 300)) / 1000
        c = draw(st.sampled_from([1, -1, 2]))
        if nice:
            alpha_s = draw(st.sampled_from(list(NICE)))
            theta_s = draw(st.sampled_from(list(NICE)))
            alpha, theta0 = NICE[alpha_s], NICE[theta_s]
        else:
            alpha = draw(st.integers(-3141, 3141)) / 1000
            theta0 = draw(st.integers(-3141, 3141)) / 1000
            alpha_s, theta_s = repr(alpha), repr(theta0)
        rep = draw(st.integers(1, 50)) / 10  # um or urad
        rows.append(dict(joint=joint, a=a, alpha=alpha, d0=d0, theta0=theta0, c=c, rep=rep,
                         alpha_s=alpha_s, theta_s=theta_s, name=f"s{i}", var=f"q{i}"))
    return rows


def to_chain(rows: list[dict], convention: str, scenarios=None):
    spec = []
    for r in rows:
        v = r["var"]
        move = f"{r['c']}*{v}"
        if r["joint"] == "prismatic":
            d, theta = f"{r['d0']!r} + {move}", r["theta_s"]
            rng, rep = ["-10 mm", "10 mm"], f"{r['rep']} um"
        else:
            d, theta = repr(r["d0"]), f"{r['theta_s']} + {move}"
            rng, rep = ["-90 deg", "90 deg"], f"{r['rep']} urad"
        spec.append(dict(name=r["name"], joint=r["joint"], variable=v, a=repr(r["a"]), alpha=r["alpha_s"],
                         d=d, theta=theta, range=rng, repeatability=rep))
    return chain_from_rows("random", spec, convention=convention, scenarios=scenarios)


def rho_of(rows, active_names=None):
    out = []
    for r in rows:
        scale = 1e-6
        on = active_names is None or r["name"] in active_names
        out.append(r["rep"] * scale if on else 0.0)
    return np.array(out)


def assert_rel(a, b, rel=REL, atol=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(b), np.abs(b).max(initial=0.0) * 1e-3) + 1e-300
    assert np.all(np.abs(a - b) <= rel * scale + atol), (a, b)


# ---------------------------------------------------------------------------
# Jacobian level, against brute force


@settings(max_examples=60, deadline=None)
@given(rows=numeric_rows(1, 8), convention=st.sampled_from(["standard", "modified"]),
       seed=st.integers(0, 2**32 - 1), data=st.data())
def test_sigma_from_jacobian_matches_brute_force_on_random_chains(rows, convention, seed, data):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1.5, 1.5, size=(5, len(rows)))
    J = np.stack([dh_jacobian(rows, q, convention) for q in Q])
    active = data.draw(st.sets(st.sampled_from([r["name"] for r in rows])))
    rho = rho_of(rows, active)
    ref = brute_force_sigma(J, rho)
    for method in ("auto", "zonotope", "brute"):
        assert_rel(sigma_from_jacobian(J, rho, method=method), ref)


# each new chain is derived symbolically (up to a second): few examples, short chains
# (right angles or arbitrary twists); the Jacobian-level test above covers 1-8 stages
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rows=numeric_rows(1, 4, nice=None), convention=st.sampled_from(["standard", "modified"]),
       seed=st.integers(0, 2**32 - 1), data=st.data())
def test_chain_sigma_matches_brute_force_on_independent_jacobian(rows, convention, seed, data):
    names = [r["name"] for r in rows]
    members = data.draw(st.lists(st.sampled_from(names), min_size=1, unique=True))
    chain = to_chain(rows, convention, scenarios={"pick": members})
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1.5, 1.5, size=(4, len(rows)))
    J = np.stack([dh_jacobian(rows, q, convention) for q in Q])
    # the kernel's Jacobian is the geometric one
    np.testing.assert_allclose(kinsens.jacobian(chain, Q), J, rtol=0, atol=1e-12)
    for active, names_on in ((None, None), ("pick", set(members)), (members[:1], set(members[:1]))):
        rho = rho_of(rows, names_on)
        ref = brute_force_sigma(J, rho)
        sr, sp = sigma(chain, Q, active)
        assert sr.shape == sp.shape == (4,)
        # rounding floor: cos(pi/2) ~ 6e-17 of a metre-sized lever, times rho
        atol = 1e-14 * rho.sum()
        assert_rel(sr, ref[:, 0], atol=atol)
        assert_rel(sp, ref[:, 1], atol=atol)


# ---------------------------------------------------------------------------
# degenerate generator sets, constructed on purpose


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def degenerate_sets(rng) -> dict[str, np.ndarray]:
    """Named generator sets (3, m) with exact degeneracies."""
    ints = lambda *shape: rng.integers(-4, 5, size=shape).astype(float)  # noqa: E731
    sets = {}
    g = ints(3) + np.array([1.0, 0, 0])
    sets["zeros only"] = np.zeros((3, 4))
    sets["single"] = ints(3, 1) + 1
    sets["zeros and random"] = np.hstack([np.zeros((3, 3)), rng.normal(size=(3, 4))])
    sets["all collinear, opposite"] = np.stack([g, -2 * g, 0.5 * g, 3 * g, -g], axis=1)
    sets["collinear with zeros"] = np.stack([g, np.zeros(3), -3 * g, np.zeros(3)], axis=1)
    sets["parallel pairs"] = np.hstack([(G := rng.normal(size=(3, 4))), -2 * G, 0.5 * G[:, :2]])
    # all in the plane z = 0 (exact in floating point), integer entries give exact ties
    plane = ints(3, 9)
    plane[2] = 0
    sets["all in one plane"] = plane
    sets["one plane plus normal"] = np.hstack([plane, np.array([[0.0], [0.0], [2.0]])])
    sets["coplanar triples"] = np.hstack(
        [np.stack([u, v, u + v, u - 2 * v], axis=1) for u, v in ints(3, 2, 3)]
    )
    sets["coordinate axes repeated"] = np.hstack([np.eye(3), -2 * np.eye(3), np.eye(3)[:, :1] * 5, ints(3, 3)])
    sets["integer clutter 14"] = ints(3, 14)
    sets["integer clutter with zeros 13"] = np.hstack([ints(3, 10), np.zeros((3, 3))])
    sets["three planes"] = np.hstack([np.stack([ints(3) * [1, 1, 0], ints(3) * [0, 1, 1], ints(3) * [1, 0, 1]], 1)
                                      for _ in range(4)])
    return sets


@pytest.mark.parametrize("seed", range(6))
def test_zonotope_exact_on_degenerate_generators(seed):
    rng = np.random.default_rng(seed)
    for name, G in degenerate_sets(rng).items():
        assert G.shape[1] <= 14, name
        variants = [G, _random_rotation(rng) @ G]  # the rotated copy is degenerate only up to rounding
        for H in variants:
            ref = max_norm_brute(H[None])
            got = max_norm_zonotope(H[None])
            assert_rel(got, ref), name
            assert_rel(max_norm_vertex(H[None]), ref), name


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(2, 12), eps=st.sampled_from([0.0, 1e-15, 1e-13, 1e-10, 1e-7]))
def test_zonotope_near_degenerate(seed, m, eps):
    """Generators in a plane / along a line, perturbed by eps: still the brute-force value."""
    rng = np.random.default_rng(seed)
    u, v = rng.normal(size=3), rng.normal(size=3)
    coef = rng.normal(size=(2, m))
    G = np.outer(u, coef[0]) + np.outer(v, coef[1])
    half = m // 2
    G[:, :half] = np.outer(u, coef[0, :half])  # half of them on one line
    G = G + eps * rng.normal(size=G.shape)
    assert_rel(max_norm_zonotope(G[None]), max_norm_brute(G[None]), rel=1e-11)


def test_zonotope_on_long_generator_sets():
    rng = np.random.default_rng(7)
    G = rng.normal(size=(3, 3, 16)) * rng.uniform(0.01, 3, size=16)
    G[1, :, 3] = 0.0
    G[1, :, 5] = -G[1, :, 9]
    G[2, 2, :] = 0.0  # all in one plane
    assert_rel(max_norm_zonotope(G), max_norm_brute(G))
    J = np.zeros((3, 6, 16))
    J[:, :3], J[:, 3:] = G, G[:, ::-1]
    rho = rng.uniform(0.5, 2, size=16)
    assert_rel(sigma_from_jacobian(J, rho), brute_force_sigma(J, rho))


@pytest.mark.parametrize("m", [3, 5, 8, 10])
def test_vertex_count_bound(m):
    """NOTES.md: a 3-D zonotope of m generators has at most m^2 - m + 2 vertices (equality in general position)."""
    rng = np.random.default_rng(m)
    G = rng.normal(size=(3, m))
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * m)).reshape(m, -1)
    hull = ConvexHull((G @ signs).T)
    assert len(hull.vertices) == m * m - m + 2
    if m < 4:
        return
    G[:, 1] = -3 * G[:, 0]  # a parallel pair behaves as one generator
    hull = ConvexHull((G @ signs).T)
    assert len(hull.vertices) == (m - 1) ** 2 - (m - 1) + 2
    assert len(hull.vertices) <= m * m - m + 2


# ---------------------------------------------------------------------------
# invariances


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 16), k=st.floats(0.01, 100))
def test_invariances(seed, n, k):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(4, 6, n))
    J[:, 3:, : n // 3] = 0.0  # some prismatic-like columns
    rho = rng.uniform(0.1, 2, size=n)
    rho[rng.random(n) < 0.2] = 0.0
    base = sigma_from_jacobian(J, rho)
    assert_rel(sigma_from_jacobian(J, k * rho), k * base, rel=1e-11)
    flip = J.copy()
    flip[:, :, rng.integers(n)] *= -1
    assert_rel(sigma_from_jacobian(flip, rho), base)
    R1, R2 = _random_rotation(rng), _random_rotation(rng)
    rot = np.concatenate([R1 @ J[:, :3], R2 @ J[:, 3:]], axis=1)
    assert_rel(sigma_from_jacobian(rot, rho), base, rel=1e-11)
    perm = rng.permutation(n)
    assert_rel(sigma_from_jacobian(J[:, :, perm], rho[perm]), base)
    # a vertex of the box never beats the maximum; the maximum is attained by one
    s = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    assert np.all(np.linalg.norm(J[:, :3] @ (rho * s), axis=1) <= base[:, 1] * (1 + 1e-12))


def test_arrangements_with_commuting_z_are_identical():
    a = kinsens.load_chain("PPPP-Rz-Rt")
    b = kinsens.load_chain("PPP-Rz-P-Rt")
    assert set(a.variables) == set(b.variables) and a.variables != b.variables
    rng = np.random.default_rng(3)
    Qa = np.column_stack([rng.uniform(lo, hi, 50) for lo, hi in a.ranges])
    perm = [a.variables.index(v) for v in b.variables]
    Qb = Qa[:, perm]
    for scenario in [None, *a.scenarios]:
        sra, spa = sigma(a, Qa, scenario)
        srb, spb = sigma(b, Qb, scenario)
        assert_rel(srb, sra)
        assert_rel(spb, spa)
        assert np.all(spa > 0)


# ---------------------------------------------------------------------------
# the chain-level API


def test_paper_chain_values_and_api():
    chain = kinsens.load_chain("PPPP-Rt-Rz")
    q = dict.fromkeys(chain.variables, 0.0)
    q["theta_t"] = 0.3
    sr, sp = sigma(chain, q, "tilt")
    assert isinstance(sr, float) and isinstance(sp, float)
    # tilt alone: the end-effector sits l2 from the tilt axis
    assert sr == pytest.approx(113e-6, rel=1e-12)
    assert sp == pytest.approx(113e-6 * 0.06, rel=1e-12)
    # parameters are passed through to the kernel
    _, sp2 = sigma(chain, q, "tilt", params={"l2": 0.12})
    assert sp2 == pytest.approx(2 * sp, rel=1e-12)
    # a batch and a single row agree, the lazy export works
    Q = np.array([[0.1, 0.02, 0.01, 0.005, t, -1.0] for t in np.linspace(-0.7, 0.7, 7)])
    sr_b, sp_b = kinsens.sigma(chain, Q, "all-coarse")
    for row, r, p in zip(Q, sr_b, sp_b):
        assert sigma(chain, row, "all-coarse") == (pytest.approx(r, rel=1e-15), pytest.approx(p, rel=1e-15))
    ref = brute_force_sigma(kinsens.jacobian(chain, Q), chain.rho("all-coarse"))
    assert_rel(sr_b, ref[:, 0])
    assert_rel(sp_b, ref[:, 1])
    # the stage list form equals the scenario it spells out
    names = list(chain.scenarios["all-fine"])
    assert_rel(sigma(chain, Q, names)[1], sigma(chain, Q, "all-fine")[1])
    sr0, sp0 = sigma(chain, np.zeros((0, chain.n)))
    assert sr0.shape == sp0.shape == (0,)


def test_usage_errors():
    chain = kinsens.load_chain("PPPP-Rt-Rz")
    Q = np.zeros(chain.n)
    with pytest.raises(UsageError, match="unknown scenario 'nope'.*all-coarse"):
        sigma(chain, Q, "nope")
    with pytest.raises(UsageError, match="unknown stage 'wheel'.*x_coarse"):
        sigma(chain, Q, ["tilt", "wheel"])
    with pytest.raises(UsageError, match="unknown parameter 'l9'"):
        sigma(chain, Q, params={"l9": 1.0})
    with pytest.raises(UsageError, match="shape"):
        sigma(chain, np.zeros(5))
    with pytest.raises(UsageError, match="missing variables theta_z"):
        sigma(chain, {v: 0.0 for v in chain.variables if v != "theta_z"})
    with pytest.raises(ValueError):
        sigma_from_jacobian(np.zeros((6, 3)), [1.0, 2.0])


def test_fused_kernel_is_used_when_it_enumerates_few_columns(monkeypatch):
    """sigma() calls a generated kernel's fused sigma (with the parameters passed explicitly)
    when its SIGMA_ENUMERATED is small, and the Jacobian path otherwise."""
    from kinsens.codegen import kernels

    chain = kinsens.load_chain("PPPP-Rt-Rz")
    real = kernels.load(chain)
    calls: list[tuple[str, dict]] = []

    class Kernel:
        SIGMA_ENUMERATED = 4

        def jacobian(self, Q, params=None, out=None):
            calls.append(("jacobian", dict(params)))
            return real.jacobian(Q, params)

        def sigma(self, Q, rho, params=None, out=None):
            calls.append(("sigma", dict(params)))
            return brute_force_sigma(real.jacobian(Q, params), rho)

    monkeypatch.setattr(kernels, "load", lambda c: Kernel())
    Q = np.array([[0.0, 0.0, 0.0, 0.0, 0.2, 0.1], [0.1, 0.0, 0.0, 0.0, -0.5, 2.0]])
    fused = sigma(chain, Q, "all-fine", params={"l2": 0.1})
    assert calls == [("sigma", {"l1": 0.45, "l2": 0.1})]
    Kernel.SIGMA_ENUMERATED = 40  # enumerating that many columns would be slow: use the Jacobian
    generic = sigma(chain, Q, "all-fine", params={"l2": 0.1})
    assert calls[-1] == ("jacobian", {"l1": 0.45, "l2": 0.1})
    assert_rel(generic[1], fused[1])
    assert_rel(generic[0], fused[0])


def test_chain_sigma_through_the_zonotope_path(monkeypatch):
    """The paper chains with the zonotope method forced (instead of brute force)."""
    import kinsens.analysis.sensitivity as sens

    chain = kinsens.load_chain("PPPP-Rt-Rz")
    rng = np.random.default_rng(0)
    Q = np.column_stack([rng.uniform(lo, hi, 40) for lo, hi in chain.ranges])
    ref = {sc: sigma(chain, Q, sc) for sc in chain.scenarios}
    monkeypatch.setattr(sens, "BRUTE_FORCE_MAX", 0)
    monkeypatch.setattr(sens, "FUSED_MAX", -1)
    for sc, (sr, sp) in ref.items():
        zr, zp = sigma(chain, Q, sc)
        assert_rel(zr, sr)
        assert_rel(zp, sp)


# ---------------------------------------------------------------------------
# an empty active set (issue 15)


def test_empty_active_refused_in_python_and_cli(capsys):
    chain = load_chain("PPPP-Rt-Rz")
    with pytest.raises(UsageError, match="names no stage"):
        kinsens.sigma(chain, np.zeros(chain.n), active=[])
    with pytest.raises(UsageError):
        kinsens.sigma(chain, np.zeros(chain.n), active=iter(()))
    status, _, err = run(capsys, "sigma", "PPPP-Rt-Rz", "--active", ",")
    assert status == 2 and "--active" in err


# ---------------------------------------------------------------------------
# the Python API takes real finite float arrays only (issue 17)


BAD_ARRAYS = [
    ("NaN", lambda q: np.where(np.arange(q.size).reshape(q.shape) == 1, np.nan, q), "finite"),
    ("inf", lambda q: q + np.inf, "finite"),
    ("complex", lambda q: q + 1e-3j, "complex"),
    ("datetime64", lambda q: np.zeros(q.shape, dtype="datetime64[s]"), "dates"),
    ("timedelta64", lambda q: np.zeros(q.shape, dtype="timedelta64[s]"), "time spans"),
    ("string", lambda q: q.astype(str), "strings"),
    ("bool", lambda q: q > 0, "booleans"),
    ("object", lambda q: q.astype(object), "objects"),
]


@pytest.mark.parametrize("name,make,what", BAD_ARRAYS, ids=[b[0] for b in BAD_ARRAYS])
def test_the_api_refuses_arrays_that_are_not_real_finite_numbers(name, make, what):
    chain = load_chain("PPPP-Rt-Rz")
    q = np.tile(np.array([0.01, 0.02, 0.0, 0.01, 0.1, 0.2]), (4, 1))
    bad = make(q)
    for call in (
        lambda: kinsens.sigma(chain, bad),
        lambda: kinsens.sigma(chain, bad[0]),
        lambda: kinsens.sigma(chain, dict(zip(chain.variables, bad.T))),
        lambda: kinsens.jacobian(chain, bad),
        lambda: __import__("kinsens.codegen.kernels", fromlist=["load"]).load(chain).position(bad),
        lambda: __import__("kinsens.analysis.sensitivity", fromlist=["x"]).sigma_from_jacobian(
            make(np.ones((2, 6, 6))), np.ones(6)
        ),
    ):
        with pytest.raises(ValueError, match=what):
            call()


def test_nan_is_refused_also_beyond_the_fused_kernel():
    from kinsens.codegen import kernels

    chain = load_chain("PPPP-Rt-Rz")
    assert kernels.load(chain).SIGMA_ENUMERATED < chain.n  # more moving columns than the fused sigma enumerates
    q = np.zeros((3, chain.n))
    q[1, 4] = np.nan  # it gave sigma 0 for that row
    with pytest.raises(UsageError, match="NaN"):
        kinsens.sigma(chain, q, "all-fine")


@pytest.mark.parametrize("value,what", [("abc", "real number"), (float("inf"), "finite"), (float("nan"), "finite"),
                                        (1 + 2j, "real number"), (True, "real number"), (None, "real number")])
def test_bad_parameter_values_are_clear_errors(value, what):
    chain = load_chain("PPPP-Rt-Rz")
    q = np.zeros(6)
    with pytest.raises(ValueError, match=f"parameter 'l1'.*{what}"):
        kinsens.sigma(chain, q, params={"l1": value})
    from kinsens.codegen import kernels

    with pytest.raises(ValueError, match=f"parameter 'l1'.*{what}"):
        kernels.load(chain).jacobian(q, {"l1": value})
    with pytest.raises(ValueError, match="unknown parameter 'l9'"):
        kernels.load(chain).jacobian(q, {"l9": 0.1})
    # good values still work, as numbers of any real kind
    assert kinsens.sigma(chain, q, params={"l1": np.float32(0.45)}) == kinsens.sigma(chain, q, params={"l1": 0.45})
