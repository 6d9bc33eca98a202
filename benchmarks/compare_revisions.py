"""Old and new side by side: the same benchmark functions run in two trees, alternated, medians.

Run:  python benchmarks/compare_revisions.py [REVISION] [--rounds 3] [--only GROUP,...] [--keep-going]

REVISION (default ``69a4b24``, the last release before the model rewrite) is
checked out into a temporary ``git worktree`` (a temporary folder, removed at
the end with git's record of it); the new tree is the checkout this script is
in, as it is (uncommitted changes included).  Both run the benchmark functions
of *this* script and of this folder's benchmark scripts (``bench_kernels``,
``bench_composed``, ``bench_reproduce``, ``bench_worst_case``, ``bench_budget``,
``bench_design``), so the same code measures both.

Every group of benchmarks runs in its own subprocess per tree, with
``PYTHONPATH=<tree>/src``, a temporary ``KINSENS_CACHE`` per tree and a
temporary bytecode folder (``PYTHONPYCACHEPREFIX``).  One untimed warm-up round
fills the kernel caches and the bytecode folder; then the rounds alternate old and new (old first in
odd rounds, new first in even ones).  Times are CPU seconds of the child
process (less disturbed by other load than wall time; ``design`` also counts
its worker processes), the table gives each benchmark's median over the rounds
and new/old.  ``control`` is the hand-written numpy closed form of sigma_p,
the same code in both trees: its new/old shows the noise of the run.  Goal:
no benchmark more than 10 % slower (new/old <= 1.10).

Groups: ``jacobian`` (kinsens.jacobian, batch and one configuration, closed and
composed kernels), ``sigma``, ``reproduce`` (bench_reproduce: the 16 rows, cold
and warm), ``worst_case`` (a short subset of bench_worst_case's cases, each
index maximized cold), ``budget`` (bench_budget: the 36-component budget, cold
and warm, and the error Jacobian kernel), ``design`` (bench_design's stages, a
short subset: 4 stages, 24 orderings, 2 scenarios, one worker, a cold kernel
cache).

Nothing is written outside temporary folders.  A note is printed when the load
average is above 1.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_REVISION = "69a4b24"
GROUPS = ("jacobian", "sigma", "reproduce", "worst_case", "budget", "design")
GOAL = 1.10


# ---------------------------------------------------------------------------
# the benchmark functions (run in a child, against the kinsens on its PYTHONPATH)


def _cpu() -> float:
    return time.process_time()


def _start() -> float:
    """The CPU clock at the start of a timed section, after a full garbage collection.

    Without it, a generation-2 collection (tens of ms on the heap of a sympy
    session) falls into whichever section happens to cross the collector's
    threshold, and that depends on what ran before: in one tree it fell into
    RRPR's worst case and made it look 14 % slower than the other tree, where
    it fell elsewhere (measured with ``gc.callbacks``).  ``timeit`` disables the
    collector for the same reason; here it stays on inside the section, so the
    section's own garbage is still paid for.
    """
    gc.collect()
    return _cpu()


def _best(func, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = _start()
        func()
        best = min(best, _cpu() - t0)
    return best


def _mid(chain):
    import numpy as np

    return 0.5 * (np.array([r[0] for r in chain.ranges]) + np.array([r[1] for r in chain.ranges]))


def group_jacobian() -> dict[str, float]:
    import numpy as np

    import kinsens
    from bench_composed import general_rows
    from bench_kernels import configurations, single_jacobian
    from kinsens.model.chain import chain_from_rows

    out: dict[str, float] = {}
    chain = kinsens.load_chain("PPPP-Rt-Rz")
    Q = configurations(chain, 1_000_000, np.random.default_rng(0))
    kinsens.jacobian(chain, Q[:10])
    out["J batch, PPPP-Rt-Rz, 10^6 configurations"] = _best(lambda: kinsens.jacobian(chain, Q))
    out["J one configuration, PPPP-Rt-Rz (per call)"] = single_jacobian(chain, runs=15, calls=2000)[1]
    other = kinsens.load_chain("PPP-Rz-P-Rt")
    Qo = configurations(other, 1_000_000, np.random.default_rng(1))
    kinsens.jacobian(other, Qo[:10])
    out["J batch, PPP-Rz-P-Rt, 10^6 configurations"] = _best(lambda: kinsens.jacobian(other, Qo))
    out["J one configuration, PPP-Rz-P-Rt (per call)"] = single_jacobian(other, runs=15, calls=2000)[1]
    general = chain_from_rows("general20", general_rows(20))
    rng = np.random.default_rng(2)
    Qg = rng.uniform(-1.0, 1.0, (100_000, 20))
    Qg[:, ::3] = rng.uniform(0.0, 0.2, (100_000, 7))
    kinsens.jacobian(general, Qg[:10])
    out["J batch, 20-stage general chain (composed), 10^5"] = _best(lambda: kinsens.jacobian(general, Qg))
    out["J one configuration, 20-stage general chain (per call)"] = single_jacobian(general, _mid(general), runs=15, calls=500)[1]
    return out


def group_sigma() -> dict[str, float]:
    import numpy as np

    import kinsens
    from bench_kernels import configurations, hand_sigma_p

    chain = kinsens.load_chain("PPPP-Rt-Rz")
    Q = configurations(chain, 1_000_000, np.random.default_rng(0))
    hand = hand_sigma_p(chain, Q, None)
    kinsens.sigma(chain, Q[:10])
    out = {
        "control: hand-written sigma_p (numpy), 10^6": _best(hand, 5),
        "sigma, PPPP-Rt-Rz, 10^6 configurations": _best(lambda: kinsens.sigma(chain, Q), 5),
        "sigma, PPPP-Rt-Rz, all-coarse, 10^6": _best(lambda: kinsens.sigma(chain, Q, "all-coarse"), 5),
    }
    q = _mid(chain)
    kinsens.sigma(chain, q)
    out["sigma one configuration, PPPP-Rt-Rz (per call)"] = _best(lambda: [kinsens.sigma(chain, q) for _ in range(2000)], 5) / 2000
    return out


def group_reproduce() -> dict[str, float]:
    # bench_reproduce's cold and warm runs, on CPU time in this fresh interpreter
    t0 = _start()
    from kinsens.studies.reproduce import reproduce_rows

    rows = reproduce_rows(notes=False)
    cold = _cpu() - t0
    assert all(r["certified"] for r in rows)
    warm = _best(lambda: reproduce_rows(notes=False), 2)
    return {"reproduce, 16 rows, cold (import + derivation)": cold, "reproduce, 16 rows, warm": warm}


#: bench_worst_case's cases kept for the short subset (label, scenario)
WORST_CASES = (("PPPP-Rt-Rz", None), ("PPP-Rz-P-Rt", "all-fine"), ("XYZ-Rz-Rt (1 mm off)", None), ("RRPR", "two"), ("Stanford", None))


def group_worst_case() -> dict[str, float]:
    from bench_worst_case import cases, cold_start

    from kinsens.analysis.worstcase import maximize_index, worst_case

    out: dict[str, float] = {}
    wanted = {(label, sc) for label, sc in WORST_CASES}
    for label, builder, sc in cases():
        if (label, sc) not in wanted:
            continue
        chain = builder()
        t0 = _start()
        for which in ("r", "p"):
            r = maximize_index(chain, which, sc)
            assert r.certified, (label, sc, which)
        out[f"worst case, {label} {sc or 'all'}, both indices, cold"] = _cpu() - t0
    chain = next(b for label, b, sc in cases() if label == "PPPP-Rz-Rt")()
    cold_start()
    t0 = _start()
    w = worst_case(chain, "all-coarse")
    assert w.certified
    out["worst_case(PPPP-Rz-Rt, all-coarse), cold"] = _cpu() - t0
    return out


def group_budget() -> dict[str, float]:
    import numpy as np

    import kinsens
    from bench_budget import all_components
    from kinsens.codegen import kernels

    chain = all_components(kinsens.load_chain("PPPP-Rt-Rz"))
    t0 = _start()
    b = kinsens.budget(chain, samples=20_000)
    cold = _cpu() - t0
    assert b.certified
    t0 = _start()
    kinsens.budget(chain, samples=20_000)
    warm = _cpu() - t0
    k = kernels.load(chain)
    lo = np.array([r[0] for r in chain.ranges])
    hi = np.array([r[1] for r in chain.ranges])
    Q = np.random.default_rng(0).uniform(lo, hi, size=(100_000, chain.n))
    out_e = np.empty((100_000, 6, 6 * chain.n))
    te = _best(lambda: k.error_jacobian(Q, out=out_e), 5)
    return {"budget, 36 components, cold": cold, "budget, 36 components, warm": warm, "error_jacobian kernel, 10^5 (out given)": te}


def group_design() -> dict[str, float]:
    from bench_design import STAGES, spec_text

    from kinsens.studies.design import design, load_design

    stages = [s for s in STAGES if s[0] in ("x_coarse", "y", "tilt", "rot")]
    text = spec_text(stages)
    text = text[: text.index("[scenarios]")] + '[scenarios]\nall = ["x_coarse", "y", "tilt", "rot"]\nrotary = ["tilt", "rot"]\n'
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["KINSENS_CACHE"] = str(Path(tmp) / "cache")  # cold kernel cache, as bench_design's part 1
        path = Path(tmp) / "four.toml"
        path.write_text(text)
        spec = load_design(path)
        gc.collect()
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        res = design(spec, workers=1)
        me2, kids2 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        assert res.certified
    cpu = sum(getattr(b, f) - getattr(a, f) for a, b in ((me, me2), (kids, kids2)) for f in ("ru_utime", "ru_stime"))
    return {f"design, 4 stages ({res.orderings} orderings) x 2 scenarios, cold cache": cpu}


def child(group: str) -> None:
    import kinsens

    results = globals()[f"group_{group}"]()
    print("RESULT " + json.dumps({"kinsens": kinsens.__file__, "results": results}))


# ---------------------------------------------------------------------------
# the parent: worktree, alternation, table


def load_note() -> str:
    load = os.getloadavg()
    note = f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1, 5, 15 min) on {os.cpu_count()} CPUs"
    if load[0] > 1:
        note += "\nNOTE: the load average is above 1: other processes share the machine, the times are noisy"
    return note


def run_child(tree: Path, label: str, group: str, tmp: Path) -> dict[str, float]:
    env = dict(os.environ)
    # bytecode is written only under the temporary prefix (the warm-up round fills it), so that
    # imports cost the same in both trees and nothing is written next to the sources
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.update(
        PYTHONPATH=str(tree / "src"),
        KINSENS_CACHE=str(tmp / f"cache-{label}"),
        PYTHONPYCACHEPREFIX=str(tmp / "pycache"),
        MPLCONFIGDIR=str(tmp / f"mpl-{label}"),
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
    )
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", group],
        env=env, cwd=str(tmp), capture_output=True, text=True,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{label} tree, group {group}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
    payload = json.loads(lines[-1][len("RESULT "):])
    if not Path(payload["kinsens"]).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"{label} tree, group {group}: imported kinsens from {payload['kinsens']}, not from {tree}")
    return payload["results"]


def _fmt(seconds: float) -> str:
    if seconds >= 1.0:
        return f"{seconds:.2f} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.1f} ms"
    return f"{seconds * 1e6:.2f} us"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("revision", nargs="?", default=DEFAULT_REVISION, help=f"old revision (default {DEFAULT_REVISION})")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds per tree (after one warm-up round)")
    ap.add_argument("--only", default=None, help="comma-separated groups: " + ", ".join(GROUPS))
    ap.add_argument("--keep-going", action="store_true", help="report a group that fails in one tree instead of stopping")
    ap.add_argument("--results", action="store_true", help="also write the table into benchmarks/RESULTS.md")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return 0
    groups = GROUPS if args.only is None else tuple(g.strip() for g in args.only.split(",") if g.strip())
    unknown = [g for g in groups if g not in GROUPS]
    if unknown or args.rounds < 1:
        ap.error(f"unknown group {unknown[0]!r}" if unknown else "--rounds must be at least 1")

    def git(*argv: str) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *argv], capture_output=True, text=True, check=True).stdout.strip()

    old_commit = git("rev-parse", "--verify", f"{args.revision}^{{commit}}")
    new_commit = git("rev-parse", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    print(f"old: {args.revision} = {old_commit[:12]} ({git('log', '-1', '--format=%s', old_commit)[:70]})")
    print(f"new: {ROOT} at {new_commit[:12]}{' with uncommitted changes' if dirty else ''}")
    print(load_note())

    load_start = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="kinsens-compare-"))
    old_tree = tmp / "old"
    trees = {"old": old_tree, "new": ROOT}
    times: dict[str, dict[str, list[float]]] = {"old": {}, "new": {}}
    failed: list[str] = []
    t_start = time.perf_counter()
    try:
        git("worktree", "add", "--detach", str(old_tree), old_commit)
        for rnd in range(args.rounds + 1):  # round 0: warm-up, not timed
            order = ("old", "new") if rnd % 2 else ("new", "old")
            for group in groups:
                for label in order:
                    if f"{label}:{group}" in failed:
                        continue
                    try:
                        res = run_child(trees[label], label, group, tmp)
                    except RuntimeError as exc:
                        if not args.keep_going:
                            raise
                        failed.append(f"{label}:{group}")
                        print(f"  {exc}".splitlines()[0], file=sys.stderr)
                        continue
                    if rnd:
                        for name, value in res.items():
                            times[label].setdefault(name, []).append(value)
            print(f"  round {rnd}/{args.rounds}{' (warm-up)' if not rnd else ''} done, "
                  f"{time.perf_counter() - t_start:.0f} s, load average {os.getloadavg()[0]:.2f}", flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old_tree)], capture_output=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)

    import statistics

    names = list(dict.fromkeys([*times["new"], *times["old"]]))
    width = max(len(n) for n in names) if names else 20
    print()
    print(f"{'benchmark (CPU time, median of ' + str(args.rounds) + ' rounds)':{width}s} {'old':>10s} {'new':>10s} {'new/old':>8s}")
    slower = []
    table = [f"| benchmark (CPU time, median of {args.rounds} rounds) | old {old_commit[:7]} | new {new_commit[:7]} | new/old |",
             "|---|---|---|---|"]
    for name in names:
        o, n = times["old"].get(name), times["new"].get(name)
        mo = statistics.median(o) if o else None
        mn = statistics.median(n) if n else None
        ratio = mn / mo if mo and mn else None
        flag = ""
        if ratio is not None and ratio > GOAL and not name.startswith("control"):
            flag = f"  > {GOAL:.2f}"
            slower.append(name)
        print(f"{name:{width}s} {_fmt(mo) if mo else '-':>10s} {_fmt(mn) if mn else '-':>10s} "
              f"{f'{ratio:.2f}' if ratio else '-':>8s}{flag}")
        table.append(f"| {name} | {_fmt(mo) if mo else '-'} | {_fmt(mn) if mn else '-'} | "
                     f"{f'{ratio:.2f}' if ratio else '-'}{' (over the goal)' if flag else ''} |")
    print()
    print(f"goal: none more than {100 * (GOAL - 1):.0f} % slower: "
          + ("met" if not slower else f"NOT met by {len(slower)}: {'; '.join(slower)}"))
    if failed:
        print(f"failed (not measured): {', '.join(failed)}")
    print(load_note())
    if args.results:
        from results import write_section

        verdict = f"goal, none more than {100 * (GOAL - 1):.0f} % slower: " + (
            "met" if not slower else f"not met by {len(slower)}: {'; '.join(slower)}")
        path = write_section("compare_revisions", "Old against new, one run", table, load_start,
                             notes=[verdict] + ([f"failed (not measured): {', '.join(failed)}"] if failed else []))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
