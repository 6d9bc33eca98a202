"""Worst-case engine on the suite of issue 11: value, bound, gap, work, seconds, certified per index.

Run: ``PYTHONPATH=src python benchmarks/bench_worst_case.py [--budget WORK] [--time-limit S] [--only LABEL] [--worst-case]``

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


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=float, default=None, help="work budget per index (default: the engine's)")
    ap.add_argument("--time-limit", type=float, default=None, help="wall-clock cap per index, seconds")
    ap.add_argument("--only", default=None, help="run only chains whose label contains this")
    ap.add_argument("--worst-case", action="store_true",
                    help="also run worst_case (both indices, its default budget: sigma_p gets what sigma_r leaves)")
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
