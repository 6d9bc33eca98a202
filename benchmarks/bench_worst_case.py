"""Worst-case engine on the suite of issue 11: value, bound, gap, work, seconds, certified per index.

Run: ``PYTHONPATH=src python benchmarks/bench_worst_case.py [--budget WORK] [--time-limit S] [--only LABEL] [--worst-case]``
     ``PYTHONPATH=src python benchmarks/bench_worst_case.py --suite rtb [--only LABEL] [--samples N] [--results]``

``--suite rtb``: the chains that are not ours (issue 31's table): every Robotics
Toolbox for Python D-H model of at most 8 joints (the files of ``benchmarks/rtb``,
written by ``benchmarks/rtb_chains.py``; their travels: RTB's ``qlim``, +-180 deg,
+-360 deg), and every URDF arm of ``tests/data/urdf`` imported as ``kinsens
import-urdf`` does.  Per index, each cold (caches cleared, symbolic preparation
counted): columns, value, bound, gap, work, seconds, certified and what stopped it,
then the totals.  Each value is checked against a dense sampled search with local
refinement (``--samples`` configurations, default 20,000, then scipy's bounded
L-BFGS-B from the best 8): the certified bound must be at or above it (soundness)
and the reported value must reach it (within 1e-9 relative; "low" otherwise).
``--results`` writes the table into ``benchmarks/RESULTS.md``.

Chains: the 3 built-ins with their scenarios and the suite of ``tests/chains_suite.py``
(published D-H models, constructed stacks, long general chains).  Each index is
maximized cold (symbolic preparation included in the time), sigma_r in urad and
sigma_p in um; ``cols`` is the number of active non-zero columns, ``work`` the
work units spent (the budget's unit), ``stop`` what ended an uncertified search.
A chain the closed-form size limit refuses is reported as refused.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import chains_suite

from kinsens.analysis import worstcase
from kinsens.analysis.worstcase import DEFAULT_WORK, maximize_index, worst_case
from kinsens.core.errors import KinsensError
from kinsens.model.chain import builtin_chains, load_chain


def cold_start() -> None:
    """Forget the engine's preparations (``clear_caches``; older trees, which compare_revisions
    also runs this file against, have only the cache dictionaries)."""
    clear = getattr(worstcase, "clear_caches", None)
    if clear is not None:
        clear()
        return
    from kinsens.analysis.worstcase import gram

    gram._PREP_CACHE.clear()
    gram._GRAM_CACHE.clear()


def cases() -> list[tuple[str, object, object]]:
    out: list[tuple[str, object, object]] = []
    for name in builtin_chains():
        chain = load_chain(name)
        for sc in [None, *chain.scenarios]:
            out.append((name, (lambda c=chain: c), sc))
    for label, builder, scenarios in chains_suite.SUITE:
        for sc in scenarios:
            out.append((label, builder, sc))
    return out


def rtb_cases() -> list[tuple[str, object]]:
    """(label, chain builder) of the suite that is not ours: RTB's D-H models and the URDF arms."""
    here = Path(__file__).resolve().parent
    out: list[tuple[str, object]] = []
    for path in sorted((here / "rtb").glob("*.toml")):
        out.append((path.stem, (lambda p=path: load_chain(str(p)))))
    urdf_dir = here.parent / "tests" / "data" / "urdf"
    for file, tip in URDF_ARMS:
        out.append((f"urdf:{Path(file).stem}", (lambda f=file, t=tip: _urdf_chain(urdf_dir / f, t))))
    return out


#: The URDF arms of tests/data/urdf and their tool links (as in tests/test_urdf_oracle.py).
URDF_ARMS = (
    ("ur5_robot.urdf", "tool0"),
    ("panda.urdf", "panda_hand_tcp"),
    ("kinova.urdf", "j2s6s200_end_effector"),
    ("so101_new_calib.urdf", "gripper_frame_link"),
    ("iiwa14_no_collision.urdf", "iiwa_link_ee"),
    ("irb2400.urdf", "tool0"),
)


def _urdf_chain(path: Path, tip: str):
    from kinsens.cli.import_urdf import DEFAULT_REPEATABILITY, urdf_to_toml
    from kinsens.model.chain import parse_chain
    from kinsens.model.units import parse_quantity

    rep_p = parse_quantity(DEFAULT_REPEATABILITY[0], "length")
    rep_r = parse_quantity(DEFAULT_REPEATABILITY[1], "angle")
    return parse_chain(urdf_to_toml(path.read_bytes(), tip, None, rep_p, rep_r, path.name), file=path.name)


def sampled_max(chain, which: str, samples: int, seed: int = 0) -> float:
    """A dense sampled search of one index with local refinement (a lower estimate of the maximum).

    *samples* uniform configurations within the travels, then bounded L-BFGS-B
    from the best 8 (numerical gradients).  sigma_r in rad, sigma_p in m.
    """
    import numpy as np
    from scipy.optimize import minimize

    import kinsens

    lo = np.array([r[0] for r in chain.ranges])
    hi = np.array([r[1] for r in chain.ranges])
    rng = np.random.default_rng(seed)
    Q = lo + (hi - lo) * rng.random((samples, chain.n))
    col = 0 if which == "r" else 1
    values = np.asarray(kinsens.sigma(chain, Q))[col]
    best = float(values.max())

    def f(q: np.ndarray) -> float:
        return -float(np.asarray(kinsens.sigma(chain, np.clip(q, lo, hi)))[col])

    for i in np.argsort(values)[::-1][:8]:
        res = minimize(f, Q[i], method="L-BFGS-B", bounds=list(zip(lo, hi)), options={"maxiter": 200})
        best = max(best, -float(res.fun))
    return best


def run_rtb(a: argparse.Namespace, kw: dict) -> int:
    import os

    load0 = os.getloadavg()[0]
    rows = []
    header = (f"{'chain':22s} {'ix':2s} {'cols':>4s} {'value':>12s} {'bound':>12s} {'gap':>8s} {'work':>12s} "
              f"{'s':>6s} {'stop':>6s} {'cert':4s} {'sampled':>12s} check")
    print("sigma_r in urad, sigma_p in um; each index cold; 'sampled': dense sampled search + L-BFGS-B")
    print(header)
    for label, builder in rtb_cases():
        if a.only and a.only not in label:
            continue
        try:
            chain = builder()
        except KinsensError as exc:
            print(f"{label:22s} refused at load: {str(exc)[:90]}")
            continue
        for which in ("r", "p"):
            cold_start()
            t = time.perf_counter()
            try:
                r = maximize_index(chain, which, None, **kw)
            except KinsensError as exc:
                print(f"{label:22s} {which:2s} refused: {str(exc)[:80]}")
                continue
            dt = time.perf_counter() - t
            sampled = sampled_max(chain, which, a.samples)
            if r.bound < sampled * (1 - 1e-12):
                check = "UNSOUND"
            elif r.value < sampled * (1 - 1e-9):
                check = "low"
            else:
                check = "ok"
            rows.append((label, which, len(r.columns), r.value * 1e6, r.bound * 1e6, r.gap, r.work, dt,
                         r.stopped_by or "-", r.certified, sampled * 1e6, check))
            print(f"{label:22s} {which:2s} {len(r.columns):>4} {r.value * 1e6:12.6g} {r.bound * 1e6:12.6g} {r.gap:8.1e} "
                  f"{r.work:12,d} {dt:6.2f} {r.stopped_by or '-':>6s} {'yes' if r.certified else 'NO':4s} "
                  f"{sampled * 1e6:12.6g} {check}", flush=True)
    n = len(rows)
    cert = sum(1 for r in rows if r[9])
    within = sum(1 for r in rows if r[9] and r[7] <= (20.0 if r[0].endswith("-360") else 10.0))
    print(f"\ntotals: {n} indices, {cert} certified, {within} certified within their target "
          f"(10 s; 20 s at +-360 deg), {sum(r[7] for r in rows):.1f} s, "
          f"{sum(1 for r in rows if r[11] == 'UNSOUND')} unsound, {sum(1 for r in rows if r[11] == 'low')} low")
    if a.results:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results import write_section

        lines = ["| chain | index | columns | value | bound | gap | work | s | stopped by | certified | sampled | check |",
                 "|---|---|---:|---:|---:|---:|---:|---:|---|---|---:|---|"]
        for r in rows:
            lines.append(f"| {r[0]} | sigma_{r[1]} | {r[2]} | {r[3]:.6g} | {r[4]:.6g} | {r[5]:.1e} | {r[6]:,} | {r[7]:.2f} | "
                         f"{r[8]} | {'yes' if r[9] else 'no'} | {r[10]:.6g} | {r[11]} |")
        lines.append("")
        lines.append(f"{n} indices, {cert} certified, {within} certified within their target (10 s; 20 s at +-360 deg).")
        write_section("rtb", "The worst-case engine on chains that are not ours (RTB D-H models, URDF arms)", lines, load0,
                      notes=["sigma_r in urad, sigma_p in um; each index cold; sampled: dense sampled search + L-BFGS-B"])
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=float, default=None, help="work budget per index (default: the engine's)")
    ap.add_argument("--time-limit", type=float, default=None, help="wall-clock cap per index, seconds")
    ap.add_argument("--only", default=None, help="run only chains whose label contains this")
    ap.add_argument("--suite", choices=("ours", "rtb"), default="ours",
                    help="ours: the built-ins and tests/chains_suite.py (default); rtb: the chains that are not ours")
    ap.add_argument("--samples", type=int, default=20_000, help="--suite rtb: configurations of the sampled check")
    ap.add_argument("--results", action="store_true", help="--suite rtb: write the table into benchmarks/RESULTS.md")
    ap.add_argument("--worst-case", action="store_true",
                    help="also run worst_case (both indices, its default budget: sigma_p gets what sigma_r leaves)")
    a = ap.parse_args()
    kw = {}
    if a.budget is not None:
        kw["budget"] = a.budget
    if a.time_limit is not None:
        kw["time_budget"] = a.time_limit
    if a.suite == "rtb":
        return run_rtb(a, kw)
    print(f"{'chain':24s} {'scenario':10s} {'ix':2s} {'cols':>4s} {'value':>12s} {'bound':>12s} {'gap':>8s} "
          f"{'work':>10s} {'s':>6s} {'stop':>5s} cert")
    for label, builder, sc in cases():
        if a.only and a.only not in label:
            continue
        t = time.perf_counter()
        try:
            chain = builder()
        except KinsensError as exc:
            print(f"{label:24s} {'-':10s} refused at load: {str(exc)[:90]}")
            continue
        for which in ("r", "p"):
            t = time.perf_counter()
            try:
                r = maximize_index(chain, which, sc, **kw)
            except KinsensError as exc:
                print(f"{label:24s} {sc or 'all'!s:10s} {which:2s} refused: {str(exc)[:80]}")
                continue
            dt = time.perf_counter() - t
            # sigma_r in urad, sigma_p in um
            print(f"{label:24s} {sc or 'all'!s:10s} {which:2s} {len(r.columns) or '':>4} "
                  f"{r.value * 1e6:12.6g} {r.bound * 1e6:12.6g} {r.gap:8.1e} {r.work:10,d} "
                  f"{dt:6.2f} {r.stopped_by or '-':>5s} {'yes' if r.certified else 'NO'}", flush=True)
    if a.worst_case:
        print(f"\nworst_case (default budget {DEFAULT_WORK:,} for both indices), cold")
        print(f"{'chain':24s} {'scenario':10s} {'gap_r':>8s} {'gap_p':>8s} {'work':>11s} {'s':>6s} cert")
        for label, builder, sc in cases():
            if a.only and a.only not in label:
                continue
            try:
                chain = builder()
                cold_start()  # cold: the symbolic preparation counts
                t = time.perf_counter()
                w = worst_case(chain, sc, **({"time_budget": a.time_limit} if a.time_limit is not None else {}))
            except KinsensError as exc:
                print(f"{label:24s} {sc or 'all'!s:10s} refused: {str(exc)[:80]}")
                continue
            print(f"{label:24s} {sc or 'all'!s:10s} {w.r.gap:8.1e} {w.p.gap:8.1e} {w.work:11,d} "
                  f"{time.perf_counter() - t:6.2f} {'yes' if w.certified else 'NO'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
