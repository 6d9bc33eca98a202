"""Batch throughput: a 1,000-case sweep of PPPP-Rz-Rt (all-fine), 1 and 2 workers.

The sweep: 40 values of l2 (3-9.8 cm) x 25 tilt repeatabilities (50-170 urad),
scenario all-fine.  Every case is a distinct chain (a certified worst-case
search on its own); the goal is at least 50 cases per second per worker.

Reported per worker count: wall time of ``run_batch`` (worker start-up
included), cases/s and cases/s per worker, and the 2-worker speed-up (the
peer measured in the same run is the 1-worker run).  On a shared 2-core
machine the wall-clock rate of 2 workers depends on what else runs, so the
CPU time of this process and its workers (getrusage) is reported too: cases
per CPU second is the per-worker rate with a core to itself.  The two outputs must be
identical byte for byte; the benchmark says so.

Run: python benchmarks/bench_batch.py [--cases N] [--workers 1,2]
(``--cases`` takes the first N cases of the sweep, for a quick look).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

GOAL = 50.0  # cases per second per worker


def batch_text() -> str:
    l2 = [f'"{30 + 1.7 * i:.1f} mm"' for i in range(40)]
    tilt = [f'"{50 + 5 * i} urad"' for i in range(25)]
    return (
        "[[runs]]\n"
        'chain = "PPPP-Rz-Rt"\n'
        'scenarios = ["all-fine"]\n'
        "[runs.parameters]\n"
        f"l2 = [{', '.join(l2)}]\n"
        "[runs.repeatability]\n"
        f"tilt = [{', '.join(tilt)}]\n"
    )


def cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--workers", default="1,2")
    args = parser.parse_args()

    from kinsens.studies.batch import Batch, load_batch, run_batch

    counts = [int(w) for w in args.workers.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sweep.toml"
        path.write_text(batch_text(), encoding="utf-8")
        full = load_batch(path)
        assert len(full.cases) == 1000
        batch = Batch(full.file, full.columns, full.cases[: args.cases], full.sources)
        n = len(batch.cases)
        outputs = {}
        rates = {}
        for w in counts:
            out = Path(tmp) / f"out{w}.csv"
            c0 = cpu_seconds()
            t0 = time.perf_counter()
            summary = run_batch(batch, out, workers=w, progress=False)
            wall = time.perf_counter() - t0
            cpu = cpu_seconds() - c0
            outputs[w] = out.read_text(encoding="utf-8")
            rates[w] = n / wall
            per = rates[w] / w
            verdict = "met" if per >= GOAL else "NOT met"
            print(
                f"{w} worker(s): {n} cases in {wall:.2f} s: {rates[w]:.1f} cases/s, "
                f"{per:.1f} cases/s per worker (goal >= {GOAL:.0f}: {verdict}); "
                f"CPU {cpu:.2f} s: {n / cpu:.1f} cases per CPU second; {summary.where}"
            )
        if len(counts) > 1:
            base = counts[0]
            for w in counts[1:]:
                print(f"speed-up {w} vs {base} worker(s): {rates[w] / rates[base]:.2f}x")
            same = all(outputs[w] == outputs[base] for w in counts)
            print(f"outputs identical across worker counts: {same}")
        lines = outputs[counts[0]].splitlines()
        col = lines[0].split(",").index("certified")
        certified = sum(1 for line in lines[1:] if line.split(",")[col] == "true")
        print(f"certified cases: {certified} of {n}")


if __name__ == "__main__":
    main()
