"""Running cases on a dask.distributed scheduler (``--scheduler tcp://HOST:PORT``).

The address is checked (:func:`check_address`), the whole connection,
handshake included, is bounded by :data:`SCHEDULER_TIMEOUT` (:func:`probe`),
chunks are submitted a few per worker thread at a time (:func:`run_dask`),
and dask's own log lines are silenced while kinsens runs on it
(:class:`QuietDistributed`): every failure is reported as one error line.
"""

from __future__ import annotations

import itertools
import re
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from kinsens.core.errors import KinsensError, UsageError
from kinsens.studies.batch import worker
from kinsens.studies.batch.cases import Task

if TYPE_CHECKING:
    from kinsens.studies.batch.execution import Recorder

__all__ = ["SCHEDULER_TIMEOUT", "check_address", "probe", "connect", "cluster_threads", "run_dask", "QuietDistributed"]

#: Seconds the whole connection to a dask scheduler may take (connect and handshake).
SCHEDULER_TIMEOUT = 10.0
_ADDRESS = re.compile(r"(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})\Z")


def check_address(address: str) -> str:
    """A ``tcp://host:port`` address from *address* (or an in-process ``inproc://`` one); :class:`UsageError` for anything else."""
    if not isinstance(address, str) or len(address) > 300:
        raise UsageError("--scheduler needs an address tcp://HOST:PORT")
    if address.startswith("inproc://"):  # a cluster in this very process (LocalCluster(processes=False))
        return address
    m = _ADDRESS.match(address.strip())
    if m is None:
        raise UsageError(f"--scheduler {address!r} is not an address of the form tcp://HOST:PORT")
    scheme = (m["scheme"] or "tcp").lower()
    if scheme != "tcp":
        raise UsageError(f"--scheduler {address!r}: only tcp:// scheduler addresses are supported, not {scheme}://")
    port = int(m["port"])
    if not 0 < port < 65536:
        raise UsageError(f"--scheduler {address!r}: port {port} is not in 1-65535")
    return f"tcp://{m['host']}:{port}"


def probe(address: str, timeout: float) -> None:
    """Connect to *address* and ask its identity, all within *timeout* seconds.

    ``distributed.Client`` bounds only the TCP connect: a peer that accepts
    and never answers the handshake would hang it.  This probe bounds the
    whole exchange and checks that the peer is a dask scheduler.
    """
    import asyncio

    from distributed.comm import connect as comm_connect

    async def ask() -> Any:
        comm = await comm_connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded() -> Any:
        return await asyncio.wait_for(ask(), timeout)

    # in a thread of its own: asyncio.run cannot run inside a caller's event loop (Jupyter)
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["info"] = asyncio.run(bounded())
        except BaseException as exc:  # handed to the calling thread below
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="kinsens-dask-probe", daemon=True)
    thread.start()
    thread.join(timeout + 5.0)
    try:
        if thread.is_alive():
            raise TimeoutError
        if "error" in outcome:
            raise outcome["error"]
        info = outcome.get("info")
    except TimeoutError:
        raise UsageError(f"cannot connect to the dask scheduler at {address} (no answer within {timeout:g} s)") from None
    except Exception as exc:  # refused, reset, a bogus frame (struct.error), garbage
        what = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise UsageError(f"cannot connect to the dask scheduler at {address} ({type(exc).__name__}: {what})") from None
    if not isinstance(info, dict) or info.get("type") != "Scheduler":
        raise UsageError(f"cannot connect to the dask scheduler at {address} (the peer is not a dask scheduler)")


def connect(address: str) -> Any:
    """A dask.distributed client of the scheduler at *address* (:class:`UsageError` if impossible)."""
    address = check_address(address)
    try:
        import distributed
    except ImportError:
        raise UsageError(
            "--scheduler needs dask.distributed, which is not installed (pip install 'kinsens[dask]')"
        ) from None
    if not address.startswith("inproc://"):
        probe(address, SCHEDULER_TIMEOUT)
    try:
        return distributed.Client(address, timeout=f"{SCHEDULER_TIMEOUT:g}s", set_as_default=False)
    except Exception as exc:
        what = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise UsageError(f"cannot connect to the dask scheduler at {address} ({type(exc).__name__}: {what})") from None


def cluster_threads(client: Any) -> int:
    """The number of worker threads of the cluster (1 when the scheduler does not say): a chunk-size hint."""
    try:
        workers = client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
    except Exception:  # only a chunk-size hint
        return 1


def run_dask(chunks: Iterator[list[Task]], rec: Recorder, client: Any, evaluator: Any, window: int) -> None:
    """Evaluate the *chunks* on the cluster of *client*, *window* chunks in flight, each finished one recorded by *rec*.

    A failure of the scheduler or of a worker stops the run with one
    :class:`UsageError` (the cases finished so far stay in the progress file);
    unfinished work is cancelled.
    """
    import distributed

    futures: list[Any] = []
    try:
        futures = [client.submit(worker.evaluate_chunk, chunk, evaluator, pure=False) for chunk in itertools.islice(chunks, window)]
        pending = distributed.as_completed(futures, loop=client.loop)
        for fut in pending:
            try:
                items = fut.result()
            except (KinsensError, KeyboardInterrupt):
                raise
            except Exception as exc:  # the scheduler closed, a worker died, the connection broke
                what = " ".join(str(exc).split())[:160] or type(exc).__name__
                raise UsageError(
                    f"the dask scheduler at {client.scheduler.address if client.scheduler else '?'} failed during the run "
                    f"({type(exc).__name__}: {what}); the finished cases are kept: rerun with --resume"
                ) from None
            rec.add(items)
            for chunk in itertools.islice(chunks, 1):
                nxt = client.submit(worker.evaluate_chunk, chunk, evaluator, pure=False)
                futures.append(nxt)
                pending.add(nxt)
    finally:
        unfinished = [f for f in futures if not f.done()]
        if unfinished:
            try:
                client.cancel(unfinished)
            except Exception:
                pass


class QuietDistributed:
    """Silence dask.distributed's own log lines (reconnect attempts, tracebacks of a lost
    scheduler) while kinsens runs on it: every failure is reported as one error line instead."""

    _NAMES = ("distributed", "distributed.client", "distributed.comm", "distributed.core", "tornado", "asyncio")

    def __enter__(self) -> None:
        import logging

        try:  # importing distributed configures its loggers: first, so as not to be undone
            import distributed  # noqa: F401
        except ImportError:
            pass
        self.levels = {name: logging.getLogger(name).level for name in self._NAMES}
        for name in self._NAMES:
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)

    def __exit__(self, *exc: Any) -> None:
        import logging

        for name, level in self.levels.items():
            logging.getLogger(name).setLevel(level)
