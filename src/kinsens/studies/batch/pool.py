"""Running cases in this process or in local worker processes (``--workers N``).

With more than one worker, each chain's kernel and symbolic search data are
made once here before the workers start (:func:`prepare`): forked workers
inherit them, spawned ones import the kernel from the kernel cache.  Chunks
are submitted a few per worker at a time (:func:`run_pool`); a worker ignores
Ctrl-C (the batch process ends it) and exits when the batch process is gone
(:func:`worker_init`).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING, Any

from kinsens.studies.batch import worker
from kinsens.studies.batch.cases import Task
from kinsens.studies.batch.schema import Batch, CaseList

if TYPE_CHECKING:
    from kinsens.studies.batch.execution import Recorder

__all__ = ["max_workers", "worker_init", "prepare", "end_workers", "run_local", "run_pool"]


def max_workers() -> int:
    """Most local worker processes a batch may use: 4 per CPU, at most 64."""
    return max(1, min(64, 4 * (os.cpu_count() or 1)))


def run_local(chunks: Iterable[list[Task]], rec: Recorder, evaluator: Any) -> None:
    """Evaluate every task in this process, one at a time: each is recorded as soon as it is done."""
    for chunk in chunks:
        for task in chunk:
            rec.add(worker.evaluate_chunk([task], evaluator))


def worker_init(parent: int) -> None:  # pragma: no cover - runs in worker processes
    """Worker initializer: ignore Ctrl-C (the batch process ends its workers) and exit when the batch process is gone.

    A pool worker blocked on its task queue never sees the parent die (it
    holds both ends of the queue's pipe), so a killed batch would leave its
    workers running forever; a daemon thread checks the parent every second.
    A Ctrl-C at the terminal reaches every process of the group: the workers
    leave it to the batch process, which terminates them, so no worker
    prints a traceback.
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="kinsens-batch-watch-parent", daemon=True).start()


def prepare(batch: Batch, done: Callable[[int], bool]) -> None:
    """Generate each chain's kernel and its symbolic search data once, here, before the workers start.

    Forked workers inherit both; spawned workers import the kernel from the
    kernel cache instead of each rendering the same module (and racing to
    write it).
    """
    from kinsens.analysis.worstcase.search import prepare as prepare_search
    from kinsens.codegen import kernels

    seen: set[tuple[str, str | None]] = set()
    if isinstance(batch.cases, CaseList):
        pairs = [(run.chain, scenario) for run in batch.cases.runs for scenario in run.scenarios]
    else:
        pairs = [(c.chain, c.scenario) for c in batch.cases if not done(c.index)]
    for ref, scenario in pairs:
        if (ref, scenario) in seen:
            continue
        seen.add((ref, scenario))
        chain = worker.worker_chain(ref, batch.sources[ref])
        kernels.load(chain)
        prepare_search(chain, scenario)


def end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's processes now (after an interruption), then kill what is left."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for proc in processes:
        try:
            proc.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    deadline = time.monotonic() + 5.0
    for proc in processes:
        try:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        except (OSError, ValueError, AssertionError, AttributeError):
            pass


def run_pool(
    batch: Batch, chunks: Iterator[list[Task]], rec: Recorder, workers: int, evaluator: Any, done: Callable[[int], bool],
    prepare_first: bool = True,
) -> None:
    """Evaluate the *chunks* in *workers* local processes, each finished chunk recorded by *rec*.

    With *prepare_first*, every chain is prepared here first (:func:`prepare`).
    An interruption or a failure terminates the workers at once.
    """
    if prepare_first:
        prepare(batch, done)
    # fork where the platform has it: the workers start with the kernels and the symbolic
    # preparation in memory (no imports, no derivation); spawn elsewhere
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=worker_init,
        initargs=(os.getpid(),),
    )
    ok = False
    window = 4 * workers  # chunks in flight: the rest are made when these finish
    try:
        pending: set[Future[Any]] = set()
        for chunk in itertools.islice(chunks, window):
            pending.add(pool.submit(worker.evaluate_chunk, chunk, evaluator))
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                rec.add(fut.result())
            for chunk in itertools.islice(chunks, window - len(pending)):
                pending.add(pool.submit(worker.evaluate_chunk, chunk, evaluator))
        ok = True
    except BaseException:
        end_workers(pool)
        raise
    finally:
        pool.shutdown(wait=ok, cancel_futures=not ok)
