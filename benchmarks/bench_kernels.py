"""Benchmark: the generated kernels of PPPP-Rt-Rz against peers, measured in the same run.

Run:  python benchmarks/bench_kernels.py [--n 1000000] [--pin-subset 10000] [--big 10000000] [--seed 0] [--goals]

The two goals of the speed issue come first (``--goals``: only them), each
against its peer measured in the same run, with the machine's load average
(other processes on the machine inflate every number, the ratios less):

* ``kinsens.sigma`` of PPPP-Rt-Rz, every stage moving (and scenario
  all-coarse), N configurations, against a hand-written numpy closed form of
  sigma_p.  From ``kinsens derive PPPP-Rt-Rz``,
  ``J_v e = (e_z - l2 sin(t) e_t, e_y, e_x1 + e_x2 - l2 cos(t) e_t)``: for a
  sign of ``e_t`` every coordinate is maximized by its own errors, so
  ``sigma_p = sqrt(a^2 + r_y^2 + c^2)`` with ``a = r_z + l2 r_t |sin t|`` and
  ``c = r_x1 + r_x2 + l2 r_t |cos t|``.  CPU time of this process, the two
  alternated; the ratio is the median of the pairs' ratios.  Goal: <= 1.3x
  (kinsens computes sigma_r too).
* ``kinsens.jacobian(chain, q)`` for one configuration: median over runs of the
  time per call.  Goal: <= 10 us.

Peers of the rest (all on the same configurations, same machine, same process):

* pinocchio (``pip install pin``, extra ``bench``): a ``pinocchio.Model`` built
  from the chain's one kinematic form (a joint per stage at its placement, the
  tool frame at the tool transform), checked to give the same Jacobian as
  kinsens, then ``computeFrameJacobian(..., LOCAL_WORLD_ALIGNED)`` in a Python
  loop over a subset of the configurations, scaled per configuration;
* sympy ``lambdify(..., cse=True)`` of the flattened 6 x n Jacobian, entries
  written into a preallocated (N, 6, n) array;
* the floor of any (N, 6, n) result: writing it once (``fill``).

Printed: seconds per configuration and the ratios, the agreement of sigma_p
with the closed form, and the peak memory of 10^7 configurations in chunks
(tracemalloc, beyond the input and output arrays).  Targets (issue 3):
jacobian >= 40x faster than the pinocchio loop; sigma equal to the closed form
within 1e-15 m; 10^7 configurations under 1 GiB.
"""

from __future__ import annotations

import argparse
import os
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


def load_note() -> str:
    """The 1-minute load average, with a warning when the machine is busy."""
    load = os.getloadavg()[0]
    busy = f" (busy: above the {os.cpu_count()} CPUs' 1, the times are inflated)" if load > 1 else ""
    return f"load average {load:.2f}{busy}"


def hand_sigma_p(chain, Q: np.ndarray, active=None):
    """The hand-written numpy closed form of sigma_p of PPPP-Rt-Rz (see the module docstring)."""
    r = dict(zip(chain.stage_names, np.asarray(chain.rho(active), dtype=float)))
    l2 = float(chain.parameters["l2"])
    t = Q[:, chain.stage_index("tilt")]
    a, rz, ry, rx = l2 * r["tilt"], r["z"], r["y"], r["x_coarse"] + r["x_fine"]

    def closed_form() -> np.ndarray:
        return np.sqrt((a * np.abs(np.sin(t)) + rz) ** 2 + ry**2 + (a * np.abs(np.cos(t)) + rx) ** 2)

    return closed_form


def sigma_against_hand(chain, Q: np.ndarray, active=None, repeat: int = 7) -> dict:
    """``kinsens.sigma`` against :func:`hand_sigma_p`, CPU time, alternated; ratios per pair."""
    hand = hand_sigma_p(chain, Q, active)
    sp = kinsens.sigma(chain, Q, active)[1]
    diff = float(np.max(np.abs(sp - hand())))
    th, tk = [], []
    for _ in range(repeat):
        t0 = time.process_time()
        hand()
        t1 = time.process_time()
        kinsens.sigma(chain, Q, active)
        t2 = time.process_time()
        th.append(t1 - t0)
        tk.append(t2 - t1)
    ratios = [k / h for k, h in zip(tk, th)]
    return {"hand": min(th), "kinsens": min(tk), "ratio": float(np.median(ratios)), "diff": diff}


def single_jacobian(chain, q: np.ndarray | None = None, runs: int = 31, calls: int = 2000) -> tuple[float, float]:
    """Seconds per ``kinsens.jacobian(chain, q)`` call at one configuration: medians over *runs*
    of *calls* calls, wall and CPU time."""
    if q is None:
        q = 0.5 * (np.array([r[0] for r in chain.ranges]) + np.array([r[1] for r in chain.ranges]))
    kinsens.jacobian(chain, q)
    wall, cpu = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(calls):
            kinsens.jacobian(chain, q)
        wall.append((time.perf_counter() - t0) / calls)
        cpu.append((time.process_time() - c0) / calls)
    return float(np.median(wall)), float(np.median(cpu))


def goals(chain, Q: np.ndarray) -> None:
    """The speed issue's two goals, each against its peer of this run."""
    print(f"goals ({load_note()})")
    for active in (None, "all-coarse"):
        g = sigma_against_hand(chain, Q, active)
        print(
            f"  kinsens.sigma({CHAIN}, {len(Q):,} configurations, {active or 'every stage'}): {g['kinsens'] * 1e3:.1f} ms, "
            f"hand-written sigma_p {g['hand'] * 1e3:.1f} ms: ratio {g['ratio']:.2f}x (goal <= 1.3x); "
            f"max |sigma_p - hand| = {g['diff']:.1e} m"
        )
    wall, cpu = single_jacobian(chain)
    print(f"  kinsens.jacobian({CHAIN}, q), one configuration: {wall * 1e6:.2f} us per call "
          f"(median of 31 runs of 2000 calls; CPU {cpu * 1e6:.2f} us) (goal <= 10 us)")
    print(f"  ({load_note()} after)")


def configurations(chain, count: int, rng: np.random.Generator) -> np.ndarray:
    lo = np.array([r[0] for r in chain.ranges])
    hi = np.array([r[1] for r in chain.ranges])
    return lo + (hi - lo) * rng.random((count, chain.n))


# ---------------------------------------------------------------------------
# pinocchio model of the chain


def _affine(expr: sympy.Expr, q: sympy.Symbol, env: dict) -> tuple[float, float]:
    """(rate, offset) of a joint motion linear in its variable."""
    e = sympy.sympify(expr).subs(env)
    rate = sympy.diff(e, q)
    if rate.free_symbols:
        raise ValueError(f"{expr} is not linear in {q}")
    return float(rate), float(e.subs(q, 0))


def pinocchio_model(chain):
    """A pinocchio Model of a chain whose joint motions are ``+-q + offset``.

    The chain's one form: stage i's frame is ``F_{i-1} placement_i
    Motion(axis_i, motion_i)``, from ``base_transform`` up, the tool at
    ``tool_transform`` in the last stage's frame.  Each joint (revolute about,
    or prismatic along, ``rate * axis``) is placed at ``placement_i`` times the
    motion's offset; the tool frame sits at the tool transform.
    """
    import pinocchio as pin

    env = {sym: float(v) for sym, v in zip(chain.parameter_symbols, chain.parameters.values())}

    def se3(m) -> pin.SE3:
        a = np.array(sympy.Matrix(m).subs(env).evalf(), dtype=float)
        return pin.SE3(a[:3, :3], a[:3, 3])

    model = pin.Model()
    parent = 0
    tail = se3(chain.base_transform)
    for stage in chain.stages:
        rate, offset = _affine(stage.motion, stage.symbol, env)
        if abs(abs(rate) - 1.0) > 1e-15:
            raise ValueError(f"stage {stage.name}: only motions +-q + offset are built here, got {stage.motion}")
        axis = np.array([float(sympy.sympify(c).subs(env)) for c in stage.axis])
        if stage.joint == "revolute":
            shift = pin.SE3(pin.AngleAxis(offset, axis).matrix(), np.zeros(3))
            joint = pin.JointModelRevoluteUnaligned(rate * axis)
        else:
            shift = pin.SE3(np.eye(3), offset * axis)
            joint = pin.JointModelPrismaticUnaligned(rate * axis)
        parent = model.addJoint(parent, joint, tail * se3(stage.placement) * shift, stage.name)
        tail = pin.SE3.Identity()
    frame = model.addFrame(pin.Frame("tool", parent, 0, se3(chain.tool_transform), pin.FrameType.OP_FRAME))
    return model, model.createData(), frame


# ---------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="configurations per timed call")
    parser.add_argument("--pin-subset", type=int, default=10_000, help="configurations in the pinocchio loop")
    parser.add_argument("--big", type=int, default=10_000_000, help="configurations of the chunked run")
    parser.add_argument("--chunk", type=int, default=1 << 16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--goals", action="store_true", help="only the speed issue's two goals")
    args = parser.parse_args()

    chain = kinsens.load_chain(CHAIN)
    kernel = kernels.load(chain)
    rng = np.random.default_rng(args.seed)
    Q = configurations(chain, args.n, rng)
    N = args.n
    print(f"{CHAIN}, N = {N:,} configurations, kernel {kernel.module.__file__}")
    goals(chain, Q)
    if args.goals:
        return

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

    # --- sigma, all-coarse: the fused kernel alone ---------------------------------
    rho = np.array(chain.rho("all-coarse"))
    closed_form = hand_sigma_p(chain, Q, "all-coarse")
    sp_closed = closed_form()
    t_closed = best_time(closed_form) / N
    sr, sp = kinsens.sigma(chain, Q, "all-coarse")
    t_ks = best_time(lambda: kinsens.sigma(chain, Q, "all-coarse")) / N
    sig_out = np.empty((N, 2))
    t_fused = best_time(lambda: kernel.sigma(Q, rho, out=sig_out)) / N
    fused = kernel.sigma(Q, rho)
    err_sigma = float(np.max(np.abs(sp - sp_closed)))
    err_fused = float(np.max(np.abs(fused[:, 1] - sp_closed)))
    print("\nsigma, all-coarse, seconds per configuration (best of 3, wall)")
    print(f"  closed-form numpy sigma_p only          {t_closed:.3e}")
    print(f"  kinsens.sigma (sigma_r and sigma_p)     {t_ks:.3e}   ratio {t_ks / t_closed:.2f}x")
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
