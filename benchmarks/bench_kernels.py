"""Benchmark: the generated kernels of PPPP-Rt-Rz against peers, measured in the same run.

Run:  python benchmarks/bench_kernels.py [--n 1000000] [--pin-subset 10000] [--big 10000000] [--seed 0]

Peers (all on the same configurations, same machine, same process):

* pinocchio (``pip install pin``, extra ``bench``): a ``pinocchio.Model`` built
  from the chain's D-H rows (a joint per stage at the row's placement, the tool
  frame after the last row), checked to give the same Jacobian as kinsens,
  then ``computeFrameJacobian(..., LOCAL_WORLD_ALIGNED)`` in a Python loop over
  a subset of the configurations, scaled per configuration;
* sympy ``lambdify(..., cse=True)`` of the flattened 6 x n Jacobian, entries
  written into a preallocated (N, 6, n) array;
* a hand-written closed-form numpy sigma_p for PPPP-Rt-Rz, scenario all-coarse:
  ``sqrt((l2 r_t |sin t| + r_z)^2 + r_y^2 + (l2 r_t |cos t| + r_x1)^2)``.

Printed: seconds per configuration and the ratios, the agreement of sigma_p
with the closed form, and the peak memory of 10^7 configurations in chunks
(tracemalloc, beyond the input and output arrays).  Targets (issue 3):
jacobian >= 40x faster than the pinocchio loop; sigma within 2x of the closed
form and equal to it within 1e-15 m; 10^7 configurations under 1 GiB.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np
import sympy

import kinsens
from kinsens.codegen import kernels
from kinsens.model.symbolic import derive

CHAIN = "PPPP-Rt-Rz"


def best_time(func, repeat: int = 3) -> float:
    """Best wall time of *repeat* calls (seconds)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - t0)
    return best


def configurations(chain, count: int, rng: np.random.Generator) -> np.ndarray:
    lo = np.array([r[0] for r in chain.ranges])
    hi = np.array([r[1] for r in chain.ranges])
    return lo + (hi - lo) * rng.random((count, chain.n))


# ---------------------------------------------------------------------------
# pinocchio model of the chain


def _affine(expr: sympy.Expr, q: sympy.Symbol, env: dict) -> tuple[float, float]:
    """(rate, offset) of a D-H entry linear in its joint variable."""
    e = sympy.sympify(expr).subs(env)
    rate = sympy.diff(e, q)
    if rate.free_symbols:
        raise ValueError(f"{expr} is not linear in {q}")
    return float(rate), float(e.subs(q, 0))


def pinocchio_model(chain):
    """A pinocchio Model of a standard-D-H chain whose entries are affine in the joint variables.

    Row i is ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` = ``Rz(theta0) [joint motion] Tz(d0) Tx(a) Rx(alpha)``:
    the joint (revolute about, or prismatic along, ``rate * z``) is placed at
    the previous row's constant tail times ``Rz(theta0)``; the tool frame sits
    at the last tail.
    """
    import pinocchio as pin

    if chain.convention != "standard":
        raise ValueError("only the standard D-H convention is built here")
    env = {sympy.Symbol(k, real=True): v for k, v in chain.parameters.items()}

    def rz(t):
        return pin.SE3(pin.utils.rotate("z", t), np.zeros(3))

    def rx(t):
        return pin.SE3(pin.utils.rotate("x", t), np.zeros(3))

    def tr(x=0.0, z=0.0):
        return pin.SE3(np.eye(3), np.array([x, 0.0, z]))

    model = pin.Model()
    parent = 0
    tail = pin.SE3.Identity()
    for stage in chain.stages:
        q = stage.symbol
        a = float(sympy.sympify(stage.a).subs(env))
        alpha = float(sympy.sympify(stage.alpha).subs(env))
        if stage.joint == "revolute":
            rate, theta0 = _affine(stage.theta, q, env)
            d0 = float(sympy.sympify(stage.d).subs(env))
            joint = pin.JointModelRevoluteUnaligned(np.array([0.0, 0.0, rate]))
        else:
            rate, d0 = _affine(stage.d, q, env)
            theta0 = float(sympy.sympify(stage.theta).subs(env))
            joint = pin.JointModelPrismaticUnaligned(np.array([0.0, 0.0, rate]))
        parent = model.addJoint(parent, joint, tail * rz(theta0), stage.name)
        tail = tr(z=d0) * tr(x=a) * rx(alpha)
    frame = model.addFrame(pin.Frame("tool", parent, 0, tail, pin.FrameType.OP_FRAME))
    return model, model.createData(), frame


# ---------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="configurations per timed call")
    parser.add_argument("--pin-subset", type=int, default=10_000, help="configurations in the pinocchio loop")
    parser.add_argument("--big", type=int, default=10_000_000, help="configurations of the chunked run")
    parser.add_argument("--chunk", type=int, default=1 << 16)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    chain = kinsens.load_chain(CHAIN)
    kernel = kernels.load(chain)
    rng = np.random.default_rng(args.seed)
    Q = configurations(chain, args.n, rng)
    N = args.n
    print(f"{CHAIN}, N = {N:,} configurations, kernel {kernel.module.__file__}")

    # --- Jacobian: kinsens ---------------------------------------------------
    out = np.empty((N, 6, chain.n))
    kernel.jacobian(Q[:10])  # warm
    t_kin = best_time(lambda: kernel.jacobian(Q, out=out)) / N
    t_kin_alloc = best_time(lambda: kinsens.jacobian(chain, Q)) / N
    J = kinsens.jacobian(chain, Q)
    # the floor: writing the (N, 6, n) output once, no arithmetic (memory bandwidth)
    t_floor = best_time(lambda: out.fill(0.0)) / N
    # compute rate with the output in cache: blocks of 2048 configurations into one reused buffer
    buf = np.empty((2048, 6, chain.n))

    def in_cache():
        for start in range(0, N, 2048):
            kernel.jacobian(Q[start : start + 2048], out=buf[: min(2048, N - start)])

    t_cache = best_time(in_cache) / N

    # --- Jacobian: pinocchio loop ------------------------------------------
    import pinocchio as pin

    model, data, frame = pinocchio_model(chain)
    sub = Q[: args.pin_subset]
    check = [pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED) for q in sub[:1000]]
    err_pin = float(np.max(np.abs(np.array(check) - J[:1000])))
    if err_pin > 1e-12:
        raise SystemExit(f"pinocchio model disagrees with kinsens: max |dJ| = {err_pin:.3g}")

    def pin_loop():
        for q in sub:
            pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)

    t_pin = best_time(pin_loop) / len(sub)

    # --- Jacobian: sympy lambdify(cse=True) ----------------------------------
    m = derive(chain)
    syms = [*chain.symbols, *chain.parameter_symbols]
    flat = list(m.jacobian)
    f = sympy.lambdify(syms, flat, modules="numpy", cse=True)
    pvals = [float(v) for v in chain.parameters.values()]

    def lamb():
        res = np.empty((N, 6 * chain.n))
        for i, e in enumerate(f(*Q.T, *pvals)):
            res[:, i] = e
        return res.reshape(N, 6, chain.n)

    err_lamb = float(np.max(np.abs(lamb() - J)))
    t_lamb = best_time(lamb) / N

    print("\nJacobian (N, 6, 6), seconds per configuration")
    print(f"  kinsens kernel (out given)   {t_kin:.3e}")
    print(f"  kinsens.jacobian (allocates) {t_kin_alloc:.3e}")
    print(f"  output written once (fill)   {t_floor:.3e}   (memory-bandwidth floor of any (N, 6, n) result)")
    print(f"  kinsens, output in cache     {t_cache:.3e}   (blocks of 2048 into one reused buffer)")
    print(f"  pinocchio loop ({len(sub):,})    {t_pin:.3e}   max |J_pin - J| = {err_pin:.1e}")
    print(f"  sympy lambdify(cse=True)     {t_lamb:.3e}   max |J_lambdify - J| = {err_lamb:.1e}")
    print(f"  ratio pinocchio / kinsens.jacobian = {t_pin / t_kin_alloc:.1f}x (target >= 40x)")
    print(f"  ratio pinocchio / kinsens, output in cache = {t_pin / t_cache:.1f}x")
    print(f"  ratio lambdify / kinsens.jacobian  = {t_lamb / t_kin_alloc:.2f}x")

    # --- sigma, all-coarse ----------------------------------------------------
    rho = np.array(chain.rho("all-coarse"))
    r = dict(zip(chain.stage_names, rho))
    l2 = chain.parameters["l2"]
    theta_t = Q[:, chain.stage_index("tilt")]

    def closed_form():
        a = l2 * r["tilt"]
        return np.sqrt((a * np.abs(np.sin(theta_t)) + r["z"]) ** 2 + r["y"] ** 2 + (a * np.abs(np.cos(theta_t)) + r["x_coarse"]) ** 2)

    sp_closed = closed_form()
    t_closed = best_time(closed_form) / N
    from kinsens.analysis.sensitivity import sigma as ks_sigma

    sr, sp = ks_sigma(chain, Q, "all-coarse")
    t_ks = best_time(lambda: ks_sigma(chain, Q, "all-coarse")) / N
    sig_out = np.empty((N, 2))
    t_fused = best_time(lambda: kernel.sigma(Q, rho, out=sig_out)) / N
    fused = kernel.sigma(Q, rho)
    err_sigma = float(np.max(np.abs(sp - sp_closed)))
    err_fused = float(np.max(np.abs(fused[:, 1] - sp_closed)))
    print("\nsigma, all-coarse, seconds per configuration")
    print(f"  closed-form numpy sigma_p only          {t_closed:.3e}")
    print(f"  kinsens.sigma (sigma_r and sigma_p)     {t_ks:.3e}   ratio {t_ks / t_closed:.2f}x (target <= 2x)")
    print(f"  fused kernel sigma (out given)          {t_fused:.3e}   ratio {t_fused / t_closed:.2f}x")
    print(f"  max |sigma_p - closed form| = {err_sigma:.1e} m (kinsens.sigma), {err_fused:.1e} m (fused); target <= 1e-15 m")
    print(f"  max sigma_p = {sp.max() * 1e6:.4f} um, max sigma_r = {np.degrees(sr.max()) * 1e3:.3f} mdeg")

    # --- 10^7 configurations in chunks --------------------------------------
    del out, J, sig_out, fused
    big = args.big
    Qbig = configurations(chain, big, rng)
    res = np.empty((big, 2))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    t0 = time.perf_counter()
    kernels.evaluate_chunked(kernel.sigma, Qbig, rho, chunk=args.chunk, out=res)
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    check_idx = rng.integers(0, big, 1000)
    agree = float(np.max(np.abs(res[check_idx] - kernel.sigma(Qbig[check_idx], rho))))
    print(f"\n{big:,} configurations, sigma in chunks of {args.chunk:,}: {elapsed:.2f} s")
    print(f"  inputs {Qbig.nbytes / 2**20:.0f} MiB, outputs {res.nbytes / 2**20:.0f} MiB")
    print(f"  peak traced memory beyond them: {peak / 2**20:.1f} MiB (target < 1024 MiB)")
    print(f"  max RSS grew by {(rss1 - rss0) / 1024:.1f} MiB during the run; spot check vs unchunked: {agree:.1e}")


if __name__ == "__main__":
    main()
