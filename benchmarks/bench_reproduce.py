"""The 16 rows of ``kinsens reproduce``: certified branch and bound vs a dense grid.

Goal (issue 4): all 16 rows, certified, in under 3 s on this machine.

Measured in one run:

* cold: a fresh interpreter computing the 16 rows (import, symbolic
  derivation of the three chains, preparation of the bounds, searches), with
  and without the explanatory notes (travel what-ifs by bisection);
* warm: the 16 rows again in the same process (symbolic work cached; every
  search and bound recomputed);
* peer: a dense grid over the variables each index depends on (1-D: 20,001
  points, 2-D: 301 x 301), every vertex of the error box enumerated at every
  point, through the same Jacobian kernels.  The grid gives no bound, only a
  lower estimate; its maximum must not exceed the certified bound.

Run: python benchmarks/bench_reproduce.py
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

GOAL_S = 3.0

_COLD = """
import time
t = time.perf_counter()
from kinsens.studies.reproduce import reproduce_rows
rows = reproduce_rows(notes={notes})
assert all(r["certified"] for r in rows)
print(time.perf_counter() - t)
"""


def cold(notes: bool) -> float:
    out = subprocess.run([sys.executable, "-c", _COLD.format(notes=notes)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def grid_max(chain, active, variables, per_axis):
    """Dense-grid maximum of (sr, sp) over *variables* (others at mid-travel), brute-force vertices."""
    from kinsens.codegen.kernels import load

    kern = load(chain)
    mid = np.array([0.5 * (lo + hi) for lo, hi in chain.ranges])
    axes = [np.linspace(*chain.ranges[chain.variables.index(v)], per_axis) for v in variables]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(variables)) if variables else np.zeros((1, 0))
    rho = np.asarray(chain.rho(active))
    idx = [i for i in range(chain.n) if rho[i] > 0]
    m = len(idx)
    V = np.array([[1.0 if (b >> j) & 1 else -1.0 for j in range(m)] for b in range(1 << m)])
    best_r = best_p = 0.0
    for start in range(0, mesh.shape[0], 20000):
        part = mesh[start : start + 20000]
        Q = np.tile(mid, (part.shape[0], 1))
        for j, v in enumerate(variables):
            Q[:, chain.variables.index(v)] = part[:, j]
        J = kern.jacobian(Q, dict(chain.parameters))
        D = np.einsum("nij,vj->nvi", J[:, :, idx] * rho[idx], V)
        best_p = max(best_p, float(np.sqrt((D[:, :, :3] ** 2).sum(axis=2)).max()))
        best_r = max(best_r, float(np.sqrt((D[:, :, 3:] ** 2).sum(axis=2)).max()))
    return best_r, best_p, mesh.shape[0]


def main() -> None:
    from kinsens.analysis.worstcase.search import worst_case
    from kinsens.model.chain import load_chain
    from kinsens.model.symbolic import derive
    from kinsens.studies.reproduce import PAPER, reproduce_rows

    t_cold_bare = cold(False)
    t_cold_notes = cold(True)

    reproduce_rows(notes=False)  # warm the caches
    t0, c0 = time.perf_counter(), time.process_time()
    rows = reproduce_rows(notes=False)
    t_warm, c_warm = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    reproduce_rows(notes=True)
    t_warm_notes = time.perf_counter() - t0

    chains = {p.arrangement: load_chain(p.arrangement) for p in PAPER}
    for c in chains.values():
        derive(c)
    print(f"{'row':<28} {'certified':>10} {'time':>8} {'grid max':>10} {'points':>8} {'time':>8} {'grid/bound - 1':>15}")
    t_cert_total = t_grid_total = 0.0
    worst_under = 0.0
    for p in PAPER:
        chain = chains[p.arrangement]
        t0 = time.perf_counter()
        w = worst_case(chain, p.scenario)
        t_cert = time.perf_counter() - t0
        variables = sorted(set(w.searched_r) | set(w.searched_p), key=chain.variables.index)
        per_axis = {0: 1, 1: 20001, 2: 301}.get(len(variables), 41)
        t0 = time.perf_counter()
        gr, gp, npts = grid_max(chain, p.scenario, variables, per_axis)
        t_grid = time.perf_counter() - t0
        t_cert_total += t_cert
        t_grid_total += t_grid
        assert gp <= w.bound_p and gr <= w.bound_r, "a grid point exceeds the certified bound"
        rel = gp / w.bound_p - 1 if w.bound_p else 0.0
        worst_under = min(worst_under, rel)
        print(
            f"{p.arrangement + ' ' + p.scenario:<28} {w.sigma_p * 1e6:>9.5f}u {t_cert * 1e3:>6.1f}ms "
            f"{gp * 1e6:>9.5f}u {npts:>8} {t_grid * 1e3:>6.1f}ms {rel:>15.2e}"
        )
    print()
    print(f"16 rows, certified, cold (fresh interpreter, incl. import + derivation): {t_cold_bare:.2f} s"
          f" (goal < {GOAL_S:.0f} s: {'met' if t_cold_bare < GOAL_S else 'NOT met'})")
    print(f"16 rows with notes (travel bisections), cold: {t_cold_notes:.2f} s")
    print(f"16 rows, warm (symbolic work cached): {t_warm:.2f} s wall, {c_warm:.2f} s CPU; with notes: {t_warm_notes:.2f} s")
    print(f"all certified: {all(r['certified'] for r in rows)}")
    print(f"peer, dense grid (no bound): {t_grid_total:.2f} s for the 16 rows vs certified search {t_cert_total:.2f} s "
          f"(ratio grid/certified {t_grid_total / t_cert_total:.2f}); largest shortfall of the grid maximum "
          f"below the certified bound: {worst_under:.2e} (relative)")


if __name__ == "__main__":
    main()
