"""Worst-case engine on the suite of issue 11: value, bound, gap, work, seconds, certified per index.

Run: ``PYTHONPATH=src python benchmarks/bench_worst_case.py [--budget WORK] [--time-limit S] [--only LABEL]``

Chains: the 3 built-ins with their scenarios and the suite of ``tests/chains_suite.py``
(published D-H models, constructed stacks, long general chains).  Each index is
maximized cold (symbolic preparation included in the time).  The triangle-inequality
column is ``sum_i rho_i max |J_i|`` (its certified bound), for comparison with the
bound when there are more than 10 active columns.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import chains_suite  # noqa: E402

from kinsens.analysis.worstcase import maximize_index  # noqa: E402
from kinsens.core.errors import KinsensError  # noqa: E402
from kinsens.model.chain import builtin_chains, load_chain  # noqa: E402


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


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=float, default=None, help="work budget per index (default: the engine's)")
    ap.add_argument("--time-limit", type=float, default=None, help="wall-clock cap per index, seconds")
    ap.add_argument("--only", default=None, help="run only chains whose label contains this")
    a = ap.parse_args()
    kw = {}
    if a.budget is not None:
        kw["budget"] = a.budget
    if a.time_limit is not None:
        kw["time_limit"] = a.time_limit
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
                print(f"{label:24s} {str(sc or 'all'):10s} {which:2s} refused: {str(exc)[:80]}")
                continue
            dt = time.perf_counter() - t
            unit = 1e6 if which == "p" else 1e6
            print(f"{label:24s} {str(sc or 'all'):10s} {which:2s} {len(getattr(r, 'columns', ()) or ()) or '':>4} "
                  f"{r.value * unit:12.6g} {r.bound * unit:12.6g} {r.gap:8.1e} {getattr(r, 'work', r.boxes):10,d} "
                  f"{dt:6.2f} {str(getattr(r, 'stopped_by', '')):>5s} {'yes' if r.certified else 'NO'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
