"""Benchmark: exact sigma for long chains, zonotope method vs brute-force vertex enumeration.

Run:  python benchmarks/bench_sensitivity.py [--configs 1000] [--stages 20] [--seed 0]

Random 20-stage D-H chains (arbitrary twists and offsets, half revolute) give
Jacobians at uniformly drawn configurations (a batched numpy geometric
Jacobian, independent of kinsens' kernels: symbolic derivation of a random
20-stage chain is not what is measured here).  Printed:

* the time of ``sigma_from_jacobian`` (zonotope method) on all configurations;
* the time of ``brute_force_sigma`` (the plain reference, 2^19 sign vectors)
  and of ``sigma_from_jacobian(method="brute")`` (the same enumeration as
  blocked GEMMs) on a few of them, scaled to all, and the ratios;
* the largest relative difference between the two on the configurations both saw;
* the same comparison for shorter chains, where brute force is the method ``auto`` picks.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kinsens.analysis.sensitivity import (
    BRUTE_FORCE_MAX,
    brute_force_sigma,
    sigma_from_jacobian,
)


def random_chain(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "revolute": rng.random(n) < 0.5,
        "a": rng.uniform(-0.3, 0.3, n),
        "alpha": rng.uniform(-np.pi, np.pi, n),
        "d": rng.uniform(-0.3, 0.3, n),
        "theta": rng.uniform(-np.pi, np.pi, n),
        "rho": np.where(rng.random(n) < 0.5, 1e-5, 1e-6) * rng.uniform(0.2, 1, n),
    }


def jacobians(chain: dict[str, np.ndarray], Q: np.ndarray) -> np.ndarray:
    """Batched geometric Jacobian (N, 6, n), standard D-H, frame 0."""
    N, n = Q.shape
    T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    axes, origins = np.empty((N, n, 3)), np.empty((N, n, 3))
    for i in range(n):
        axes[:, i], origins[:, i] = T[:, :3, 2], T[:, :3, 3]
        rev = chain["revolute"][i]
        th = chain["theta"][i] + (Q[:, i] if rev else np.zeros(N))
        d = chain["d"][i] + (np.zeros(N) if rev else Q[:, i])
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(chain["alpha"][i]), np.sin(chain["alpha"][i])
        A = np.zeros((N, 4, 4))
        A[:, 0] = np.stack([ct, -st * ca, st * sa, chain["a"][i] * ct], axis=1)
        A[:, 1] = np.stack([st, ct * ca, -ct * sa, chain["a"][i] * st], axis=1)
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        T = T @ A
    p = T[:, :3, 3]
    J = np.zeros((N, 6, n))
    rev = chain["revolute"]
    J[:, :3, ~rev] = np.swapaxes(axes[:, ~rev], 1, 2)
    J[:, :3, rev] = np.swapaxes(np.cross(axes[:, rev], p[:, None, :] - origins[:, rev]), 1, 2)
    J[:, 3:, rev] = np.swapaxes(axes[:, rev], 1, 2)
    return J


def timed(f, *args, repeat: int = 3, **kw):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f(*args, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=1000)
    ap.add_argument("--stages", type=int, default=20)
    ap.add_argument("--brute-configs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n, N = args.stages, args.configs

    chain = random_chain(rng, n)
    Q = rng.uniform(-np.pi, np.pi, size=(N, n))
    t_jac, J = timed(jacobians, chain, Q, repeat=1)
    t_zono, s_zono = timed(sigma_from_jacobian, J, chain["rho"])
    k = min(args.brute_configs, N)
    t_brute_k, s_brute = timed(brute_force_sigma, J[:k], chain["rho"], repeat=1)
    t_brute = t_brute_k * N / k
    t_fast_k, s_fast = timed(sigma_from_jacobian, J[:k], chain["rho"], method="brute", repeat=1)
    t_fast = t_fast_k * N / k
    diff = max(np.max(np.abs(s_zono[:k] - s_brute) / s_brute), np.max(np.abs(s_fast - s_brute) / s_brute))
    print(f"{n}-stage random chain ({int(chain['revolute'].sum())} revolute), {N} configurations")
    print(f"  numpy Jacobians (reference, not kinsens):   {t_jac:8.3f} s")
    print(f"  sigma_from_jacobian (zonotope):              {t_zono:8.3f} s   ({t_zono / N * 1e6:.0f} us per configuration)")
    print(f"  brute_force_sigma ({k} configs, scaled):      {t_brute:8.3f} s")
    print(f"  ratio brute force / zonotope:                {t_brute / t_zono:8.1f} x")
    print(f"  method='brute' (GEMM blocks, {k} configs, scaled): {t_fast:8.3f} s   ratio {t_fast / t_zono:.1f} x")
    print(f"  largest relative difference on {k} configs:   {diff:.1e}")
    print(f"  target: {N} configurations of {n} stages in under 2 s -> {'met' if t_zono < 2 else 'NOT met'}")

    print("\nshorter chains (200 configurations; auto = brute force up to "
          f"{BRUTE_FORCE_MAX} columns, zonotope above):")
    print("  stages   auto [ms]   zonotope [ms]   plain brute force [ms]   zonotope/plain   max rel diff")
    for m in (6, 8, 10, 12, 14, 16):
        ch = random_chain(rng, m)
        Jm = jacobians(ch, rng.uniform(-np.pi, np.pi, size=(200, m)))
        ta, sa = timed(sigma_from_jacobian, Jm, ch["rho"])
        tz, sz = timed(sigma_from_jacobian, Jm, ch["rho"], method="zonotope")
        tb, sb = timed(brute_force_sigma, Jm, ch["rho"])
        d = max(np.max(np.abs(sa - sb) / sb), np.max(np.abs(sz - sb) / sb))
        print(f"  {m:6d}   {ta * 1e3:9.1f}   {tz * 1e3:13.1f}   {tb * 1e3:22.1f}   {tz / tb:14.2f}   {d:.1e}")


def real_chain(n: int = 20):
    """A kinsens chain of n stages (alternating slides and turns, right-angle twists)."""
    from kinsens.model.chain import chain_from_rows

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
                "alpha": ["0", "pi/2", "-pi/2", "pi"][int(rng.integers(0, 4))],
                "d": "1/10" if rev else f"q{i}",
                "theta": f"q{i}" if rev else "0",
                "range": ["-1 rad", "1 rad"] if rev else ["0 m", "0.1 m"],
                "repeatability": "5 urad" if rev else "2 um",
            }
        )
    return chain_from_rows(f"bench{n}", rows)


def main_real_chain() -> None:
    import kinsens

    t0 = time.perf_counter()
    chain = real_chain(20)
    Q = np.random.default_rng(0).uniform(0.0, 0.1, (1000, chain.n))
    kinsens.sigma(chain, Q[:1])  # derive, generate and load the kernel once
    t_setup = time.perf_counter() - t0
    t_sigma, _ = timed(kinsens.sigma, chain, Q)
    print(f"\nkinsens.sigma on a real 20-stage chain: 1000 configurations in {t_sigma:.3f} s "
          f"(derive + generate + load once: {t_setup:.1f} s) -> {'met' if t_sigma < 2 else 'NOT met'}")


if __name__ == "__main__":
    main()
    main_real_chain()
