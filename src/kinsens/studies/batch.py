"""Batch sensitivity runs: sweeps over chains, scenarios, geometry and stages.

A batch file (TOML) lists *runs*; each run names a chain, the scenarios to
evaluate and optional overrides of parameter values and stage
repeatabilities.  A list of values sweeps; a run expands to the cartesian
product of its scenarios and swept values, and every resulting *case* is one
certified worst-case search (:func:`kinsens.analysis.worstcase.worst_case`)::

    [[runs]]
    chain = "PPPP-Rt-Rz"                 # built-in name, or a path relative to this file
    scenarios = ["all-coarse", "all-fine"]
    [runs.parameters]                    # optional overrides; a list sweeps
    l2 = ["4 cm", "6 cm", "8 cm"]
    [runs.repeatability]                 # optional, by stage name; a list sweeps
    tilt = ["50 urad", "113 urad"]

The whole file is validated before any case runs (:func:`load_batch`), and a
problem is reported as one line naming the file and the place, e.g.
``batch.toml: runs[1].repeatability.tilt: ...`` (runs index from 0).

Cases are evaluated in this process, in ``N`` local worker processes
(``spawn``-safe) or on a running dask.distributed scheduler
(:func:`run_batch`).  Workers receive a chain by built-in name or by the text
of its file (no sympy objects are pickled), plus the overrides as SI floats,
and keep the loaded chain (and so the kinematic kernel, which
:func:`kinsens.codegen.kernels.load` shares between chains that differ only in
values) for every later case of that chain; cases are sent in chunks of one
chain, the scenarios of one set of overrides together.  For local workers
each chain's kernel is generated once in the parent process first, and the
workers import it from the kernel cache.  Each case is computed independently from
its inputs alone, so the numbers do not depend on which process ran it or in
what order.

Output (default: the batch file's stem + ``.csv``, beside it; JSON when the
path ends in ``.json``): one row per case, in the order of the file (runs in
order; within a run the scenarios outermost, then the swept keys in the order
written, the last varying fastest).  Columns: ``chain`` (as written),
``scenario`` (empty / null when the run lists none: every stage moves), one
column per override key of any run, ``parameters.<name>`` or
``repeatability.<stage>``, holding the value as written (empty / null for a
case without it), then ``sigma_r_mdeg``, ``sigma_p_um``, ``bound_r_mdeg``,
``bound_p_um`` (floats printed to round-trip) and ``certified``
(``true``/``false``).

Finished cases are appended to a progress file ``OUT.partial.jsonl`` as they
arrive; ``--resume`` skips the cases recorded there.  The output file appears
only when every case is done (written to a temporary file, then renamed), and
the progress file is removed then.
"""

from __future__ import annotations

import csv
import hashlib
import importlib
import io
import itertools
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinsens.core.convert import to_mdeg, to_um
from kinsens.core.errors import ChainError, KinsensError, UsageError
from kinsens.core.fileio import write_atomic
from kinsens.model.chain import (
    BUILTIN_FILES,
    Chain,
    load_chain,
    loads_toml,
    parse_chain,
    read_text_file,
    type_name,
)
from kinsens.model.units import parse_quantity

__all__ = [
    "Case",
    "Batch",
    "BatchSummary",
    "RESULT_COLUMNS",
    "load_batch",
    "parse_batch",
    "default_output",
    "partial_path",
    "run_batch",
]

#: Result columns of the output, after ``chain``, ``scenario`` and the sweep columns.
RESULT_COLUMNS: tuple[str, ...] = ("sigma_r_mdeg", "sigma_p_um", "bound_r_mdeg", "bound_p_um", "certified", "stopped_by")

#: Upper limit on the number of cases one batch file may expand to.
MAX_CASES = 1_000_000
_TOP_KEYS = ("runs",)
_RUN_KEYS = ("chain", "scenarios", "parameters", "repeatability")
_DEFAULT_EVALUATOR = "kinsens.analysis.worstcase.search:worst_case"
_PARTIAL_SUFFIX = ".partial.jsonl"


# ---------------------------------------------------------------------------
# the parsed batch


@dataclass(frozen=True)
class Case:
    """One worst-case search of a batch.

    Attributes
    ----------
    index : int
        Position in the output (0-based), the batch file's order.
    run : int
        Index of the run it comes from (0-based, ``runs[run]``).
    chain : str
        The chain as written in the batch file (built-in name or path).
    scenario : str or None
        Scenario name; ``None`` when the run lists no scenarios (every stage moves).
    parameters : tuple of (str, float)
        Parameter overrides, metres.
    repeatability : tuple of (str, float)
        Repeatability overrides by stage name, SI (metres or radians).
    written : Mapping[str, str]
        Sweep column (``parameters.l2``, ``repeatability.tilt``) -> the value as written.
    key : str
        Identity of the computation (base chain content, scenario, SI
        overrides) used to recognise finished cases on ``--resume``.
    """

    index: int
    run: int
    chain: str
    scenario: str | None
    parameters: tuple[tuple[str, float], ...]
    repeatability: tuple[tuple[str, float], ...]
    written: Mapping[str, str]
    key: str


@dataclass(frozen=True)
class _ChainSource:
    """How a worker gets a chain: a built-in name, or the text of its file."""

    builtin: str | None
    text: str | None
    label: str
    content_hash: str


@dataclass(frozen=True)
class Batch:
    """A validated batch file, expanded into cases.

    Attributes
    ----------
    file : str
        The batch file, as given.
    columns : tuple of str
        Sweep columns (``parameters.<name>``, ``repeatability.<stage>``), the
        union over the runs in first-seen order.
    cases : tuple of Case
        Every case, in output order.
    """

    file: str
    columns: tuple[str, ...]
    cases: tuple[Case, ...]
    sources: Mapping[str, _ChainSource] = field(repr=False, default_factory=dict)

    @property
    def header(self) -> tuple[str, ...]:
        """Every output column: ``chain``, ``scenario``, sweep columns, results."""
        return ("chain", "scenario", *self.columns, *RESULT_COLUMNS)


@dataclass(frozen=True)
class BatchSummary:
    """What :func:`run_batch` did.

    Attributes
    ----------
    out : Path
        The output file written.
    cases : int
        Number of cases in the batch.
    computed : int
        Cases computed in this invocation.
    resumed : int
        Cases taken from the progress file of an earlier, interrupted run.
    seconds : float
        Wall-clock time of this invocation.
    where : str
        What ran the cases (``"this process"``, ``"2 worker processes"``, ...).
    """

    out: Path
    cases: int
    computed: int
    resumed: int
    seconds: float
    where: str


# ---------------------------------------------------------------------------
# parsing and validation


def load_batch(path: str | Path) -> Batch:
    """Read, validate and expand a batch file.

    Parameters
    ----------
    path : str or Path
        The batch file.  Chain paths in it are relative to its folder.

    Returns
    -------
    Batch

    Raises
    ------
    ChainError
        If the file cannot be read or anything in it is invalid: the one-line
        message names the file, the place (``runs[1].repeatability.tilt``,
        runs counted from 0) and the problem.
    """
    label = str(path)
    p = Path(path)
    text = read_text_file(p, label, "batch file")
    return parse_batch(text, file=label, base_dir=p.parent)


def parse_batch(text: str, file: str = "<string>", base_dir: str | Path = ".") -> Batch:
    """Validate and expand batch TOML text (see :func:`load_batch`).

    Parameters
    ----------
    text : str
        TOML text of the batch file.
    file : str
        Name used in error messages.
    base_dir : str or Path
        Folder that chain paths are relative to.
    """
    return _BatchValidator(file, Path(base_dir)).batch(loads_toml(text, file))


class _BatchValidator:
    def __init__(self, file: str, base_dir: Path):
        self.file = file
        self.base_dir = base_dir
        self.chains: dict[str, tuple[Chain, _ChainSource]] = {}

    def fail(self, where: str | None, msg: str) -> ChainError:
        return ChainError(msg, self.file, where)

    def batch(self, data: dict[str, Any]) -> Batch:
        for key in data:
            if key not in _TOP_KEYS:
                raise self.fail(key, "unknown key (allowed: runs)")
        if "runs" not in data:
            raise self.fail("runs", "missing: a batch file lists its runs as [[runs]] tables")
        runs = data["runs"]
        if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
            raise self.fail("runs", f"expected an array of tables ([[runs]]), got {type_name(runs)}")
        if not runs:
            raise self.fail("runs", "empty: at least one run is needed")
        expanded = []
        total = 0
        for i, run in enumerate(runs):
            plan = self.run(run, i)
            total += plan[-1]
            if total > MAX_CASES:
                raise self.fail(f"runs[{i}]", f"the batch expands to more than {MAX_CASES} cases")
            expanded.append(plan)
        columns: list[str] = []
        for plan in expanded:
            for col, _ in plan[2]:
                if col not in columns:
                    columns.append(col)
        cases: list[Case] = []
        sources: dict[str, _ChainSource] = {}
        for i, (chain_ref, scenarios, sweeps, _count) in enumerate(expanded):
            chain, source = self.chains[chain_ref]
            sources[chain_ref] = source
            value_lists = [values for _, values in sweeps]
            for scenario in scenarios:
                for combo in itertools.product(*value_lists):
                    params = tuple((col.split(".", 1)[1], si) for (col, _), (_, si) in zip(sweeps, combo) if col.startswith("parameters."))
                    reps = tuple((col.split(".", 1)[1], si) for (col, _), (_, si) in zip(sweeps, combo) if col.startswith("repeatability."))
                    written = {col: w for (col, _), (w, _) in zip(sweeps, combo)}
                    key = _case_key(source.content_hash, scenario, params, reps)
                    cases.append(Case(len(cases), i, chain_ref, scenario, params, reps, written, key))
        return Batch(self.file, tuple(columns), tuple(cases), sources)

    def chain(self, value: Any, where: str) -> tuple[str, Chain]:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a built-in chain name or a path, got {type_name(value)}")
        if not value.strip():
            raise self.fail(where, "empty chain name")
        if value not in self.chains:
            if value in BUILTIN_FILES:
                target: str | Path = value
                label = value
            else:
                target = self.base_dir / value
                label = str(target)
            try:
                chain = load_chain(target)
            except ChainError as exc:
                raise self.fail(where, str(exc)) from None
            if value in BUILTIN_FILES:
                source = _ChainSource(value, None, label, chain.content_hash())
            else:
                text = Path(target).read_text(encoding="utf-8")
                source = _ChainSource(None, text, label, chain.content_hash())
            self.chains[value] = (chain, source)
        return value, self.chains[value][0]

    def run(self, run: dict[str, Any], i: int) -> tuple[str, list[str | None], list[tuple[str, list[tuple[str, float]]]], int]:
        at = f"runs[{i}]"
        for key in run:
            if key not in _RUN_KEYS:
                raise self.fail(f"{at}.{key}", f"unknown key (allowed: {', '.join(_RUN_KEYS)})")
        if "chain" not in run:
            raise self.fail(f"{at}.chain", "missing required key")
        chain_ref, chain = self.chain(run["chain"], f"{at}.chain")

        scenarios: list[str | None]
        if "scenarios" in run:
            where = f"{at}.scenarios"
            raw = run["scenarios"]
            if not isinstance(raw, list):
                raise self.fail(where, f"expected an array of scenario names, got {type_name(raw)}")
            if not raw:
                raise self.fail(where, "empty list (leave the key out to move every stage)")
            scenarios = []
            for item in raw:
                if not isinstance(item, str):
                    raise self.fail(where, f"expected scenario names (strings), got {type_name(item)}")
                if item not in chain.scenarios:
                    known = ", ".join(chain.scenarios) or "none"
                    raise self.fail(where, f"unknown scenario {item!r} for chain {chain.name} (known: {known})")
                if item in scenarios:
                    raise self.fail(where, f"scenario {item!r} listed twice")
                scenarios.append(item)
        else:
            scenarios = [None]

        sweeps: list[tuple[str, list[tuple[str, float]]]] = []
        for section in ("parameters", "repeatability"):
            if section not in run:
                continue
            table = run[section]
            where = f"{at}.{section}"
            if not isinstance(table, dict):
                raise self.fail(where, f"expected a table, got {type_name(table)}")
            for name, raw in table.items():
                w = f"{where}.{name}"
                if section == "parameters":
                    if name not in chain.parameters:
                        known = ", ".join(chain.parameters) or "none"
                        raise self.fail(w, f"unknown parameter of chain {chain.name} (known: {known})")
                    dimension = "length"
                else:
                    if name not in chain.stage_names:
                        raise self.fail(w, f"unknown stage of chain {chain.name} (known: {', '.join(chain.stage_names)})")
                    dimension = chain.stages[chain.stage_index(name)].dimension
                sweeps.append((f"{section}.{name}", self.values(raw, w, section, name, dimension, chain)))

        count = len(scenarios)
        for _, values in sweeps:
            count *= len(values)
            if count > MAX_CASES:
                raise self.fail(at, f"the run expands to more than {MAX_CASES} cases")
        return chain_ref, scenarios, sweeps, count

    def values(self, raw: Any, where: str, section: str, name: str, dimension: Any, chain: Chain) -> list[tuple[str, float]]:
        if isinstance(raw, list):
            if not raw:
                raise self.fail(where, "empty sweep list (give at least one value)")
            items = raw
            many = True
        elif isinstance(raw, dict):
            raise self.fail(where, 'expected a quantity like "6 cm" or a list of them, got a table')
        else:
            items = [raw]
            many = False
        out: list[tuple[str, float]] = []
        seen: set[str] = set()
        for k, item in enumerate(items):
            prefix = f"item {k}: " if many else ""
            if isinstance(item, (list, dict)):
                raise self.fail(where, f'{prefix}expected a quantity like "6 cm", got {type_name(item)}')
            try:
                si = parse_quantity(item, dimension)
            except ChainError as exc:
                raise self.fail(where, prefix + exc.reason) from None
            written = item if isinstance(item, str) else str(item)
            if written in seen:
                raise self.fail(where, f"{prefix}value {written!r} listed twice")
            seen.add(written)
            try:  # the same checks the chain applies (finite; repeatability > 0)
                if section == "parameters":
                    chain.with_parameters({name: si})
                else:
                    chain.with_repeatabilities({name: si})
            except KinsensError as exc:
                raise self.fail(where, f"{prefix}{written!r}: {exc}") from None
            out.append((written, si))
        return out


def _case_key(content_hash: str, scenario: str | None, params: Sequence[tuple[str, float]], reps: Sequence[tuple[str, float]]) -> str:
    data = [content_hash, scenario, sorted((k, repr(v)) for k, v in params), sorted((k, repr(v)) for k, v in reps)]
    return hashlib.sha256(json.dumps(data, separators=(",", ":")).encode()).hexdigest()[:32]


# ---------------------------------------------------------------------------
# evaluation (runs in workers)

#: One case as sent to a worker: (index, chain as written, chain source,
#: scenario, parameter overrides, repeatability overrides), plain picklable data.
_TASK = tuple[int, str, _ChainSource, "str | None", tuple[tuple[str, float], ...], tuple[tuple[str, float], ...]]
_LOADED: dict[tuple[str, str], Chain] = {}


def _worker_chain(ref: str, source: _ChainSource) -> Chain:
    """The base chain of *ref*, loaded once per process and checked against the batch's copy."""
    key = (ref, source.content_hash)
    chain = _LOADED.get(key)
    if chain is None:
        if source.builtin is not None:
            chain = load_chain(source.builtin)
        else:
            assert source.text is not None
            chain = parse_chain(source.text, file=source.label)
        if chain.content_hash() != source.content_hash:
            raise KinsensError(
                f"chain {ref!r} on this worker differs from the one validated (different kinsens version?)"
            )
        _LOADED[key] = chain
    return chain


def _resolve(evaluator: str) -> Callable[..., Any]:
    module, _, attr = evaluator.partition(":")
    return getattr(importlib.import_module(module), attr)


def _result(w: Any) -> dict[str, Any]:
    return {
        "sigma_r": float(w.sigma_r),
        "sigma_p": float(w.sigma_p),
        "bound_r": float(w.bound_r),
        "bound_p": float(w.bound_p),
        "certified": bool(w.certified),
        # what ended an uncertified search: "work" (the budget), "time" (the wall-clock cap), or None
        "stopped_by": getattr(w, "stopped_by", None),
    }


def _evaluate_chunk(tasks: Sequence[_TASK], evaluator: str | tuple[str, Mapping[str, Any]] = _DEFAULT_EVALUATOR) -> list[tuple[int, str, Any]]:
    """Evaluate cases of one chain.

    *evaluator* is ``"module:function"`` or ``("module:function", keyword options)``
    (the work budget and time limit of the search).
    Returns a list of ``(index, "ok", result dict)`` or ``(index, "error",
    message)`` for a case whose input the search rejects.
    """
    evaluator, options = (evaluator, {}) if isinstance(evaluator, str) else evaluator
    func = _resolve(evaluator)
    out: list[tuple[int, str, Any]] = []
    for index, ref, source, scenario, params, reps in tasks:
        chain = _worker_chain(ref, source)
        try:
            if params:
                chain = chain.with_parameters(dict(params))
            if reps:
                chain = chain.with_repeatabilities(dict(reps))
            w = func(chain, active=scenario, **options)
        except KinsensError as exc:
            out.append((index, "error", str(exc)))
            continue
        out.append((index, "ok", _result(w)))
    return out


# ---------------------------------------------------------------------------
# progress file, output


def default_output(batch_file: str | Path) -> Path:
    """Default output path: the batch file's stem + ``.csv``, in its folder."""
    p = Path(batch_file)
    return p.with_name(p.stem + ".csv")


def partial_path(out: str | Path) -> Path:
    """The progress file of output *out*: ``OUT.partial.jsonl``."""
    p = Path(out)
    return p.with_name(p.name + _PARTIAL_SUFFIX)


def _read_partial(path: Path, keys: set[str]) -> dict[str, dict[str, Any]]:
    """Finished results in a progress file, by case key (unreadable lines are skipped)."""
    done: dict[str, dict[str, Any]] = {}
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                try:
                    entry = json.loads(line)
                    key = entry["key"]
                    res = entry["result"]
                    row = {
                        "sigma_r": float(res["sigma_r"]),
                        "sigma_p": float(res["sigma_p"]),
                        "bound_r": float(res["bound_r"]),
                        "bound_p": float(res["bound_p"]),
                        "certified": res["certified"],
                        "stopped_by": res.get("stopped_by"),
                    }
                    if row["stopped_by"] not in (None, "work", "time"):
                        continue
                except (ValueError, KeyError, TypeError, AttributeError):
                    continue  # a line cut short by the interruption
                if isinstance(key, str) and key in keys and isinstance(row["certified"], bool):
                    done[key] = row
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise UsageError(f"cannot read the progress file {path} ({exc.strerror or exc})") from None
    return done


def _partial_line(key: str, result: Mapping[str, Any]) -> str:
    return json.dumps({"key": key, "result": dict(result)}, separators=(",", ":")) + "\n"


def _row_values(case: Case, res: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "sigma_r_mdeg": to_mdeg(res["sigma_r"]),
        "sigma_p_um": to_um(res["sigma_p"]),
        "bound_r_mdeg": to_mdeg(res["bound_r"]),
        "bound_p_um": to_um(res["bound_p"]),
        "certified": bool(res["certified"]),
        "stopped_by": res.get("stopped_by") or "",
    }


def _render(batch: Batch, results: Mapping[int, Mapping[str, Any]], json_out: bool) -> str:
    rows = []
    for case in batch.cases:
        values = _row_values(case, results[case.index])
        row: dict[str, Any] = {"chain": case.chain, "scenario": case.scenario}
        for col in batch.columns:
            row[col] = case.written.get(col)
        row.update(values)
        rows.append(row)
    if json_out:
        def clean(v: Any) -> Any:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        doc = {
            "file": batch.file,
            "columns": list(batch.header),
            "rows": [{k: clean(v) for k, v in r.items()} for r in rows],
        }
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(batch.header)
    for r in rows:
        out = []
        for k in batch.header:
            v = r[k]
            if v is None:
                out.append("")
            elif isinstance(v, bool):
                out.append("true" if v else "false")
            elif isinstance(v, float):
                out.append(repr(v))
            else:
                out.append(v)
        writer.writerow(out)
    return buf.getvalue()


# ---------------------------------------------------------------------------
# execution


def _chunks(batch: Batch, todo: Sequence[Case], parallel: int) -> list[list[_TASK]]:
    """Tasks grouped by chain, in chunks small enough to balance *parallel* workers."""
    by_chain: dict[str, list[Case]] = {}
    for case in todo:
        by_chain.setdefault(case.chain, []).append(case)
    chunks: list[list[_TASK]] = []
    for ref, cases in by_chain.items():
        source = batch.sources[ref]
        # the cases of one set of overrides run together (whatever their
        # scenario), so a worker's caches keyed on the chain serve them all
        cases = sorted(cases, key=lambda c: (c.parameters, c.repeatability, c.index))
        size = max(1, min(8, math.ceil(len(cases) / (4 * max(1, parallel)))))
        for start in range(0, len(cases), size):
            chunks.append(
                [(c.index, ref, source, c.scenario, c.parameters, c.repeatability) for c in cases[start : start + size]]
            )
    return chunks


class _Progress:
    """Counts finished cases and reports them to the caller's callback."""

    def __init__(self, callback: Callable[[int, int], None] | bool | None, total: int, done: int):
        self.callback = callback if callable(callback) else None
        self.total = total
        self.done = done
        self.update(0)

    def update(self, n: int) -> None:
        self.done += n
        if self.callback is not None:
            self.callback(self.done, self.total)

    def close(self) -> None:
        pass


class _Recorder:
    """Collects results, appending each to the progress file as it arrives."""

    def __init__(self, batch: Batch, partial: Path, resumed: Mapping[str, Mapping[str, Any]], bar: Any):
        self.batch = batch
        self.by_index = {case.index: case for case in batch.cases}
        self.bar = bar
        self.results: dict[int, Mapping[str, Any]] = {}
        for case in batch.cases:
            if case.key in resumed:
                self.results[case.index] = resumed[case.key]
        # rewrite the progress file with the valid entries only, so appending
        # after a line cut short by an interruption stays readable
        text = "".join(_partial_line(k, v) for k, v in resumed.items())
        write_atomic(partial, text)
        self.fh = open(partial, "a", encoding="utf-8")

    def add(self, items: Iterable[tuple[int, str, Any]]) -> None:
        for index, status, payload in items:
            case = self.by_index[index]
            if status != "ok":
                raise KinsensError(f"{self.batch.file}: case {index} ({_describe(case)}): {payload}")
            self.results[index] = payload
            self.fh.write(_partial_line(case.key, payload))
            self.fh.flush()
            self.bar.update(1)

    def close(self) -> None:
        self.fh.close()


def _describe(case: Case) -> str:
    parts = [case.chain, case.scenario or "every stage", *(f"{k}={v}" for k, v in case.written.items())]
    return ", ".join(parts)


def _run_local(chunks: list[list[_TASK]], rec: _Recorder, evaluator: str) -> None:
    for chunk in chunks:
        for task in chunk:  # one case at a time: each is recorded as soon as it is done
            rec.add(_evaluate_chunk([task], evaluator))


def _watch_parent(parent: int) -> None:  # pragma: no cover - runs in worker processes
    """Worker initializer: exit when the batch process is gone.

    A pool worker blocked on its task queue never sees the parent die (it
    holds both ends of the queue's pipe), so a killed batch would leave its
    workers running forever; a daemon thread checks the parent every second.
    """
    import threading

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="kinsens-batch-watch-parent", daemon=True).start()


def _prepare(chunks: list[list[_TASK]]) -> None:
    """Generate each chain's kernel and its symbolic search data once, here, before the workers start.

    Forked workers inherit both; spawned workers import the kernel from the
    kernel cache instead of each rendering the same module (and racing to
    write it).
    """
    from kinsens.analysis.worstcase.search import prepare
    from kinsens.codegen import kernels

    seen: set[tuple[str, str | None]] = set()
    for chunk in chunks:
        for _, ref, source, scenario, _, _ in chunk:
            if (ref, scenario) in seen:
                continue
            seen.add((ref, scenario))
            chain = _worker_chain(ref, source)
            kernels.load(chain)
            prepare(chain, scenario)


def _run_pool(chunks: list[list[_TASK]], rec: _Recorder, workers: int, evaluator: str) -> None:
    _prepare(chunks)
    # fork where the platform has it: the workers start with the kernels and the symbolic
    # preparation in memory (no imports, no derivation); spawn elsewhere
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(chunks)),
        mp_context=ctx,
        initializer=_watch_parent,
        initargs=(os.getpid(),),
    )
    ok = False
    try:
        pending: set[Future[Any]] = {pool.submit(_evaluate_chunk, chunk, evaluator) for chunk in chunks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                rec.add(fut.result())
        ok = True
    finally:
        pool.shutdown(wait=ok, cancel_futures=not ok)


def _connect(address: str) -> Any:
    """A dask.distributed client of the scheduler at *address* (:class:`UsageError` if impossible)."""
    try:
        import distributed
    except ImportError:
        raise UsageError(
            "--scheduler needs dask.distributed, which is not installed (pip install 'kinsens[dask]')"
        ) from None
    try:
        return distributed.Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"cannot connect to the dask scheduler at {address} ({exc})") from None


def _cluster_threads(client: Any) -> int:
    try:
        workers = client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
    except Exception:  # only a chunk-size hint
        return 1


def _run_dask(chunks: list[list[_TASK]], rec: _Recorder, client: Any, evaluator: str) -> None:
    import distributed

    futures: list[Any] = []
    try:
        futures = [client.submit(_evaluate_chunk, chunk, evaluator, pure=False) for chunk in chunks]
        for fut in distributed.as_completed(futures, loop=client.loop):
            rec.add(fut.result())
    finally:
        unfinished = [f for f in futures if not f.done()]
        if unfinished:
            client.cancel(unfinished)


def run_batch(
    batch: Batch,
    out: str | Path | None = None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | bool | None = None,
    budget: float | None = None,
    time_limit: float | None = None,
    _evaluator: str = _DEFAULT_EVALUATOR,
) -> BatchSummary:
    """Run every case of a batch and write the output.

    Parameters
    ----------
    batch : Batch
        From :func:`load_batch`.
    out : str or Path, optional
        Output file: JSON when it ends in ``.json``, CSV otherwise.  Default
        :func:`default_output` of the batch file.
    workers : int, default 1
        Number of local processes; 1 runs the cases in this process.
    scheduler : str, optional
        Address of a running dask.distributed scheduler (then *workers* is
        not used: the cluster's workers run the cases).
    resume : bool, default False
        Skip the cases recorded in the progress file ``OUT.partial.jsonl`` of
        an interrupted run.  Without it, a progress file holding finished
        cases of this batch is an error (so that no work is discarded silently).
    progress : callable, optional
        Called as ``progress(done, total)`` once before the first case and after
        each finished case (the command line draws its progress bar with it).
    budget : float, optional
        Work budget of each worst-case search (default the engine's, see
        :func:`kinsens.analysis.worstcase.worst_case`); results do not depend
        on timing, workers or load.
    time_limit : float, optional
        Wall-clock cap of each search, seconds (the ``stopped_by`` column says
        ``time`` for a case it cut short).

    Returns
    -------
    BatchSummary

    Raises
    ------
    UsageError
        For bad arguments (workers < 1, no such output folder, a progress file
        present without *resume*), before any case runs.
    KinsensError
        If the search rejects a case; the cases finished so far stay in the
        progress file.
    """
    start = time.perf_counter()
    options = {k: v for k, v in (("budget", budget), ("time_budget", time_limit)) if v is not None}
    if options:
        _evaluator = (_evaluator, options)  # type: ignore[assignment]
    if scheduler is None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise UsageError(f"--workers must be a positive integer, got {workers!r}")
    out_path = Path(out) if out is not None else default_output(batch.file)
    if out_path.is_dir():
        raise UsageError(f"--out {out_path} is a directory")
    if not out_path.parent.is_dir():
        raise UsageError(f"--out {out_path}: no such folder {out_path.parent}")
    inputs = [Path(batch.file), *(Path(s.label) for s in batch.sources.values() if s.builtin is None)]
    if any(out_path.exists() and p.exists() and os.path.samefile(out_path, p) for p in inputs):
        raise UsageError(f"--out {out_path} is an input of the batch")
    partial = partial_path(out_path)
    finished = _read_partial(partial, {c.key for c in batch.cases}) if partial.exists() else {}
    if finished and not resume:
        raise UsageError(
            f"{partial} holds {len(finished)} finished cases of an interrupted run: "
            "pass --resume to continue it, or delete it"
        )
    resumed = finished if resume else {}
    client = _connect(scheduler) if scheduler is not None else None

    todo_count = sum(1 for c in batch.cases if c.key not in resumed)
    bar = _Progress(progress, len(batch.cases), len(batch.cases) - todo_count)
    if scheduler is not None:
        where = f"dask scheduler {scheduler}"
    elif workers == 1:
        where = "1 process"
    else:
        where = f"{workers} worker processes"
    try:
        rec = _Recorder(batch, partial, resumed, bar)
        resumed_count = len(rec.results)
        todo = [c for c in batch.cases if c.index not in rec.results]
        try:
            if todo:
                if client is not None:
                    _run_dask(_chunks(batch, todo, _cluster_threads(client)), rec, client, _evaluator)
                elif workers == 1:
                    _run_local(_chunks(batch, todo, 1), rec, _evaluator)
                else:
                    _run_pool(_chunks(batch, todo, workers), rec, workers, _evaluator)
        finally:
            rec.close()
    finally:
        bar.close()
        if client is not None:
            client.close()
    missing = [c.index for c in batch.cases if c.index not in rec.results]
    if missing:  # pragma: no cover - every path above either fills all or raises
        raise KinsensError(f"{len(missing)} cases did not finish")
    write_atomic(out_path, _render(batch, rec.results, out_path.suffix.lower() == ".json"))
    partial.unlink(missing_ok=True)
    return BatchSummary(
        out=out_path,
        cases=len(batch.cases),
        computed=len(batch.cases) - resumed_count,
        resumed=resumed_count,
        seconds=time.perf_counter() - start,
        where=where,
    )
