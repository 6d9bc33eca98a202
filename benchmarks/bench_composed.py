"""Benchmark: composed kernels of long general chains and small calls, against peers in the same run.

Run:  python benchmarks/bench_composed.py [--n 100000] [--pin-subset 5000] [--stages 20]

Printed, each beside its peer or floor measured in this run (CPU time of this
process, best of several repeats, so other load on the machine disturbs it less):

* J of a 20-stage chain with general twists (composed kernel), N configurations,
  per configuration, against pinocchio's ``computeFrameJacobian`` in a Python loop
  (``pip install pin``, extra ``bench``; the model is built from the same D-H rows
  and checked to give the same J). Goal: at least as fast (>= 1x; the earlier 3x
  target is withdrawn: numpy's per-operation floor is above it).
* the line count of that kernel module (goal: under 2,000);
* exact sigma of the same chain for 1000 configurations (goal: <= 2 s);
* cold ``load_chain`` + first ``jacobian`` of the chain in a fresh interpreter with
  an empty kernel cache (goal: <= 5 s);
* J of each closed-form built-in, with and without ``out=``, against the floor:
  writing a fresh float64 (N, 6, 6) array once (goal: within 2x with ``out=``);
* ``kinsens.jacobian(chain, q)`` for one configuration of each built-in, through
  the public API (goal: <= 10 us).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

import kinsens
from kinsens.codegen import kernels
from kinsens.model.chain import chain_from_rows

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_kernels import pinocchio_model  # noqa: E402


def cpu_best(func, repeat: int = 5) -> float:
    """Best CPU time of *repeat* calls (seconds, this process only)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        func()
        best = min(best, time.process_time() - t0)
    return best


def general_rows(n: int, seed: int = 11) -> list[dict]:
    """D-H rows of an n-stage chain with general twists: revolute, every third stage prismatic."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        revolute = i % 3 != 0
        a, alpha = int(rng.integers(1, 9)), int(rng.integers(1, 30))
        d, theta = int(rng.integers(0, 9)), int(rng.integers(-30, 30))
        var = f"q{i}"
        rows.append(
            {
                "name": f"s{i}",
                "joint": "revolute" if revolute else "prismatic",
                "variable": var,
                "a": f"{a}/100",
                "alpha": f"{alpha}/10",
                "d": f"{d}/100" if revolute else f"{var} + {d}/100",
                "theta": f"{var} + {theta}/10" if revolute else f"{theta}/10",
                "range": ["-1 rad", "1 rad"] if revolute else ["0 m", "0.2 m"],
                "repeatability": "1 urad" if revolute else "1 um",
            }
        )
    return rows


COLD = textwrap.dedent(
    """
    import time, sys
    t0 = time.perf_counter()
    import numpy as np, kinsens
    sys.path.insert(0, {bench!r})
    from bench_composed import general_rows
    from kinsens.model.chain import chain_from_rows
    chain = chain_from_rows("general{n}", general_rows({n}))
    J = kinsens.jacobian(chain, np.zeros({n}))
    t1 = time.perf_counter()
    J = kinsens.jacobian(chain, np.zeros({n}))
    print(t1 - t0, time.perf_counter() - t1)
    """
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--pin-subset", type=int, default=5_000)
    parser.add_argument("--stages", type=int, default=20)
    args = parser.parse_args()
    n = args.stages
    rng = np.random.default_rng(0)

    # --- cold start in a fresh interpreter, empty cache -----------------------------------
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, KINSENS_CACHE=cache)
        code = COLD.format(bench=str(Path(__file__).resolve().parent), n=n)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        cold, warm = (float(x) for x in out.stdout.split())
        module = next(Path(cache).glob("*.py"))
        lines = module.read_text().count("\n")
        form = next(line for line in module.read_text().splitlines() if line.startswith("# kernel-form:"))
    print(f"{n}-stage general chain: cold load_chain + first jacobian {cold:.2f} s (goal <= 5 s), then {warm * 1e3:.2f} ms cached")
    print(f"  kernel module: {lines} lines (goal < 2000); {form[2:]}")

    chain = chain_from_rows(f"general{n}", general_rows(n))
    kernel = kernels.load(chain)
    Q = rng.uniform(-1.0, 1.0, (args.n, n))
    Q[:, ::3] = rng.uniform(0.0, 0.2, (args.n, len(range(0, n, 3))))
    out = np.empty((args.n, 6, n))
    kernel.jacobian(Q[:10])
    t_kin = cpu_best(lambda: kernel.jacobian(Q, out=out)) / args.n
    try:
        import pinocchio as pin
    except ImportError:
        print("  pinocchio not installed (pip install pin): peer skipped")
    else:
        model, data, frame = pinocchio_model(chain)
        sub = Q[: args.pin_subset]
        ref = np.stack([pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED) for q in sub[:50]])
        agree = float(np.abs(ref - out[:50]).max())

        def loop() -> None:
            for q in sub:
                pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)

        t_pin = cpu_best(loop) / len(sub)
        print(
            f"  J, N = {args.n:,}: kinsens {t_kin * 1e6:.3f} us/config, pinocchio loop {t_pin * 1e6:.3f} us/config: "
            f"{t_pin / t_kin:.2f}x (goal >= 1x); largest difference {agree:.1e}"
        )
    Q1000 = Q[:1000]
    t_sigma = cpu_best(lambda: kinsens.sigma(chain, Q1000), repeat=3)
    print(f"  exact sigma of 1000 configurations: {t_sigma:.3f} s (goal <= 2 s)")

    # --- the closed-form kernels against the output-write floor -------------------------------
    N = 1_000_000
    t_floor = cpu_best(lambda: np.empty((N, 6, 6)).fill(0.0)) / N
    print(f"closed-form J, N = {N:,}, against the floor (a fresh (N, 6, 6) written once): {t_floor * 1e9:.1f} ns/config")
    for name in ("PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt"):
        paper = kinsens.load_chain(name)
        pk = kernels.load(paper)
        lo = np.array([r[0] for r in paper.ranges])
        hi = np.array([r[1] for r in paper.ranges])
        QP = lo + (hi - lo) * rng.random((N, paper.n))
        outp = np.empty((N, 6, paper.n))
        pk.jacobian(QP[:10])
        t_out = cpu_best(lambda: pk.jacobian(QP, out=outp)) / N
        t_new = cpu_best(lambda: pk.jacobian(QP)) / N
        print(
            f"  {name}: with out= {t_out * 1e9:.1f} ns/config ({t_out / t_floor:.2f}x the floor, goal <= 2x); "
            f"allocating {t_new * 1e9:.1f} ns ({t_new / t_floor:.2f}x)"
        )
        del QP, outp

    # --- one configuration through the public API ---------------------------------------
    for name in ("PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt"):
        c = kinsens.load_chain(name)
        q = 0.5 * (np.array([r[0] for r in c.ranges]) + np.array([r[1] for r in c.ranges]))
        kinsens.jacobian(c, q)
        reps = 20_000
        t = cpu_best(lambda: [kinsens.jacobian(c, q) for _ in range(reps)]) / reps
        print(f"kinsens.jacobian({name}, q) for one configuration: {t * 1e6:.2f} us (goal <= 10 us)")


if __name__ == "__main__":
    main()
