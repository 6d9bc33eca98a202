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
    [runs.errors]                        # optional error components, "stage.component"; a list sweeps
    "tilt.rx" = ["10 urad", "20 urad"]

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
path ends in ``.json``; any other ending is refused): one row per case, in the
order of the file (runs in order; within a run the scenarios outermost, then
the swept keys in the order written, the last varying fastest).  Columns:
``chain`` (as written), ``scenario`` (``all`` when the run lists none: every
stage moves), one column per override key of any run, ``parameters.<name>``,
``repeatability.<stage>`` or ``errors.<stage>.<component>``, holding the value
as written (empty / null for a case without it), then ``sigma_r_mdeg``,
``sigma_p_um``, ``bound_r_mdeg``, ``bound_p_um`` (floats printed to
round-trip; other display units change the names, e.g. ``sigma_p_nm``) and
``certified`` (``true``/``false``).  When any case has an active stage with
error components (``errors`` tables of the chain file or ``[runs.errors]``),
the output adds :data:`BUDGET_COLUMNS`: the certified error budget of
:func:`kinsens.analysis.budget.budget` (empty / null for the cases without).

Cases are made lazily (:class:`CaseList`): a million-case file costs nothing
before the first case runs, work is submitted a few chunks per worker at a
time, and the output is streamed row by row.  CSV cells that a spreadsheet
would run as a formula are prefixed with ``'`` (:func:`csv_cell`).

Finished cases are appended to a progress file ``OUT.partial.jsonl`` as they
arrive; ``--resume`` skips the cases recorded there.  Every record of it is
validated before anything runs (see :func:`_read_partial`).  The output file appears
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
import re
import stat
import textwrap
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from kinsens.core.convert import ANGLE_UNITS, LENGTH_UNITS, to_mdeg, to_um
from kinsens.core.errors import ChainError, KinsensError, UsageError
from kinsens.core.fileio import check_output, check_output_path, file_kind, read_regular, write_atomic
from kinsens.model.chain import (
    Chain,
    builtin_name,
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
    "CaseList",
    "BatchSummary",
    "RESULT_COLUMNS",
    "BUDGET_COLUMNS",
    "result_columns",
    "budget_columns",
    "load_batch",
    "parse_batch",
    "default_output",
    "partial_path",
    "run_batch",
    "execute_cases",
    "Executed",
    "max_workers",
    "csv_cell",
]

#: Result columns of the output, after ``chain``, ``scenario`` and the sweep columns
#: (in the default units; see :func:`result_columns`).
RESULT_COLUMNS: tuple[str, ...] = ("sigma_r_mdeg", "sigma_p_um", "bound_r_mdeg", "bound_p_um", "certified", "stopped_by")
#: Columns added when any case has error components (the error budget), in the default units.
BUDGET_COLUMNS: tuple[str, ...] = (
    "budget_p_um",
    "budget_r_mdeg",
    "budget_bound_p_um",
    "budget_bound_r_mdeg",
    "budget_certified",
    "rss_p_um",
    "rss_r_mdeg",
)
_BUDGET_KEYS = ("budget_p", "budget_r", "budget_bound_p", "budget_bound_r", "budget_certified", "rss_p", "rss_r")

#: Output formats by file name ending.
OUTPUT_SUFFIXES: tuple[str, ...] = (".csv", ".json")

#: The scenario column of a run that lists no scenarios (every stage moves).
ALL_STAGES = "all"


def result_columns(length_unit: str = "um", angle_unit: str = "mdeg") -> tuple[str, ...]:
    """The result columns with the display units in their names (``sigma_p_nm``, ...)."""
    return (
        f"sigma_r_{angle_unit}", f"sigma_p_{length_unit}", f"bound_r_{angle_unit}", f"bound_p_{length_unit}", "certified", "stopped_by",
    )


def budget_columns(length_unit: str = "um", angle_unit: str = "mdeg") -> tuple[str, ...]:
    """The error-budget columns with the display units in their names (:data:`BUDGET_COLUMNS` by default)."""
    L, A = length_unit, angle_unit
    return (f"budget_p_{L}", f"budget_r_{A}", f"budget_bound_p_{L}", f"budget_bound_r_{A}", "budget_certified", f"rss_p_{L}", f"rss_r_{A}")


#: Upper limit on the number of cases one batch file may expand to.
MAX_CASES = 1_000_000
_TOP_KEYS = ("runs",)
_RUN_KEYS = ("chain", "scenarios", "parameters", "repeatability", "errors")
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
    errors : tuple of (str, float)
        Error-component overrides, ``"stage.component"`` -> SI half-width.
    has_errors : bool
        Whether an active stage has error components (the case gets a budget).
    """

    index: int
    run: int
    chain: str
    scenario: str | None
    parameters: tuple[tuple[str, float], ...]
    repeatability: tuple[tuple[str, float], ...]
    written: Mapping[str, str]
    key: str
    errors: tuple[tuple[str, float], ...] = ()
    has_errors: bool = False


@dataclass(frozen=True)
class _ChainSource:
    """How a worker gets a chain: a built-in name, or the text of its file."""

    builtin: str | None
    text: str | None
    label: str
    content_hash: str


@dataclass(frozen=True)
class _Run:
    """One run of a batch file, expanded lazily (see :class:`CaseList`)."""

    index: int
    chain: str
    content_hash: str
    scenarios: tuple[str | None, ...]
    sweeps: tuple[tuple[str, tuple[tuple[str, float], ...]], ...]
    start: int
    count: int
    #: The run's chain (for the error components of a case), and per scenario: the
    #: active stages and whether any of them has error components in the chain file.
    base: Chain | None = field(default=None, compare=False, repr=False)
    actives: tuple[frozenset[str], ...] = ()
    base_errors: tuple[bool, ...] = ()

    @property
    def budgets(self) -> bool:
        """Whether some case of the run may have error components (so the budget columns are added)."""
        if any(self.base_errors):
            return True
        for col, values in self.sweeps:
            if col.startswith("errors.") and not col.endswith(".repeatability"):
                stage = col.split(".")[1]
                if any(stage in active for active in self.actives) and any(si > 0 for _, si in values):
                    return True
        return False

    @property
    def inner(self) -> int:
        """Number of override combinations (cases per scenario)."""
        return self.count // len(self.scenarios)

    def case(self, scenario_pos: int, combo: Sequence[tuple[str, float]], combo_pos: int) -> Case:
        params = tuple(
            (col.split(".", 1)[1], si) for (col, _), (_, si) in zip(self.sweeps, combo) if col.startswith("parameters.")
        )
        reps = tuple(
            (col.split(".", 1)[1], si) for (col, _), (_, si) in zip(self.sweeps, combo) if col.startswith("repeatability.")
        )
        errs = tuple((col.split(".", 1)[1], si) for (col, _), (_, si) in zip(self.sweeps, combo) if col.startswith("errors."))
        written = {col: w for (col, _), (w, _) in zip(self.sweeps, combo)}
        scenario = self.scenarios[scenario_pos]
        key = _case_key(self.content_hash, scenario, params, reps, errs)
        index = self.start + scenario_pos * self.inner + combo_pos
        has = bool(self.base_errors[scenario_pos]) if self.base_errors else False
        if errs and self.base is not None:
            active = self.actives[scenario_pos]
            has = any(st.errors for st in self.base.with_errors(dict(errs)).stages if st.name in active)
        return Case(index, self.index, self.chain, scenario, params, reps, written, key, errs, has)


class CaseList(Sequence[Case]):
    """The cases of a batch, made one by one when asked for (a million cases cost nothing up front).

    Supports ``len``, indexing (``cases[i]``, slices give a list) and
    iteration in output order: runs in order, within a run the scenarios
    outermost, then the swept keys in the order written, the last varying
    fastest.
    """

    def __init__(self, runs: Sequence[_Run]):
        self.runs: tuple[_Run, ...] = tuple(runs)
        self._len = sum(r.count for r in self.runs)

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._len))]
        if isinstance(i, bool) or not isinstance(i, int):
            raise TypeError(f"case indices must be integers, got {type(i).__name__}")
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError("case index out of range")
        for run in self.runs:
            if i < run.start + run.count:
                local = i - run.start
                scenario_pos, combo_pos = divmod(local, run.inner)
                combo = []
                rest = combo_pos
                for _, values in reversed(run.sweeps):
                    rest, k = divmod(rest, len(values))
                    combo.append(values[k])
                return run.case(scenario_pos, combo[::-1], combo_pos)
        raise IndexError("case index out of range")  # pragma: no cover

    def __iter__(self) -> Iterator[Case]:
        for run in self.runs:
            value_lists = [values for _, values in run.sweeps]
            for s in range(len(run.scenarios)):
                for combo_pos, combo in enumerate(itertools.product(*value_lists)):
                    yield run.case(s, combo, combo_pos)

    def grouped(self) -> Iterator[Case]:
        """Every case, the scenarios of one set of overrides together (the order work is sent in)."""
        for run in self.runs:
            value_lists = [values for _, values in run.sweeps]
            for combo_pos, combo in enumerate(itertools.product(*value_lists)):
                for s in range(len(run.scenarios)):
                    yield run.case(s, combo, combo_pos)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, CaseList):
            return self.runs == other.runs
        if isinstance(other, Sequence):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other))
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self.runs)

    def __repr__(self) -> str:
        return f"<{self._len} cases in {len(self.runs)} runs>"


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
    cases : sequence of Case
        Every case, in output order (a :class:`CaseList`, expanded lazily).
    """

    file: str
    columns: tuple[str, ...]
    cases: Sequence[Case]
    sources: Mapping[str, _ChainSource] = field(repr=False, default_factory=dict)

    @property
    def budgets(self) -> bool:
        """Whether any case has an active stage with error components (the budget columns are added)."""
        if isinstance(self.cases, CaseList):
            return any(run.budgets for run in self.cases.runs)
        return any(c.has_errors for c in self.cases)

    def output_header(self, units: tuple[str, str] = ("um", "mdeg")) -> tuple[str, ...]:
        """Every output column in the display *units* (length, angle)."""
        budget = budget_columns(*units) if self.budgets else ()
        return ("chain", "scenario", *self.columns, *result_columns(*units), *budget)

    @property
    def header(self) -> tuple[str, ...]:
        """Every output column: ``chain``, ``scenario``, sweep columns, results (and the budget's), default units."""
        return self.output_header()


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
        runs_out: list[_Run] = []
        sources: dict[str, _ChainSource] = {}
        start = 0
        for i, (chain_ref, scenarios, sweeps, count) in enumerate(expanded):
            _chain, source = self.chains[chain_ref]
            sources[chain_ref] = source
            frozen = tuple((col, tuple(values)) for col, values in sweeps)
            actives = tuple(frozenset(_chain.resolve_active(sc)) for sc in scenarios)
            base_errors = tuple(any(st.errors for st in _chain.stages if st.name in a) for a in actives)
            runs_out.append(
                _Run(i, chain_ref, source.content_hash, tuple(scenarios), frozen, start, count, _chain, actives, base_errors)
            )
            start += count
        return Batch(self.file, tuple(columns), CaseList(runs_out), sources)

    def chain(self, value: Any, where: str) -> tuple[str, Chain]:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a built-in chain name or a path, got {type_name(value)}")
        if not value.strip():
            raise self.fail(where, "empty chain name")
        if value not in self.chains:
            # a built-in name in any letter case, unless a file of that name is there
            builtin = builtin_name(value) if not (self.base_dir / value).is_file() else None
            if builtin is not None:
                target: str | Path = builtin
                label = builtin
            else:
                target = self.base_dir / value
                label = str(target)
            try:
                if builtin is not None:
                    chain = load_chain(target)
                    text = None
                else:  # read once: the text validated is the text the workers get
                    text = read_text_file(Path(target), label, "chain file")
                    chain = parse_chain(text, file=label)
            except ChainError as exc:
                raise self.fail(where, str(exc)) from None
            source = _ChainSource(builtin if text is None else None, text, label, chain.content_hash())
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
        for section in ("parameters", "repeatability", "errors"):
            if section not in run:
                continue
            table = run[section]
            where = f"{at}.{section}"
            if not isinstance(table, dict):
                raise self.fail(where, f"expected a table, got {type_name(table)}")
            if section == "errors":  # tilt.rx = ... (a nested table) or "tilt.rx" = ... (one key)
                flat: dict[str, Any] = {}
                for name, raw in table.items():
                    if isinstance(raw, dict):
                        for comp, value in raw.items():
                            flat[f"{name}.{comp}"] = value
                    else:
                        flat[name] = raw
                table = flat
            for name, raw in table.items():
                w = f"{where}.{name}"
                if section == "errors":
                    dimension = self.error_dimension(chain, name, w)
                elif section == "parameters":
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

    def error_dimension(self, chain: Chain, name: str, where: str) -> str:
        """The dimension of error component ``"stage.component"`` of *chain* (a one-line error if unknown)."""
        stage_name, dot, comp = name.partition(".")
        if not dot:
            raise self.fail(where, 'error keys are "stage.component", e.g. "tilt.rx"')
        if stage_name not in chain.stage_names:
            raise self.fail(where, f"unknown stage of chain {chain.name} (known: {', '.join(chain.stage_names)})")
        st = chain.stages[chain.stage_index(stage_name)]
        slots = st.error_slots
        if comp not in slots:
            raise self.fail(where, f"unknown component {comp!r} of the {st.joint} stage {stage_name} (allowed: {', '.join(slots)})")
        if comp == "repeatability":
            return st.dimension
        return "length" if comp.startswith("d") else "angle"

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
                elif section == "errors":
                    chain.with_errors({name: si})
                else:
                    chain.with_repeatabilities({name: si})
            except KinsensError as exc:
                raise self.fail(where, f"{prefix}{written!r}: {exc}") from None
            out.append((written, si))
        return out


def _case_key(
    content_hash: str,
    scenario: str | None,
    params: Sequence[tuple[str, float]],
    reps: Sequence[tuple[str, float]],
    errs: Sequence[tuple[str, float]] = (),
) -> str:
    data: list[Any] = [content_hash, scenario, sorted((k, repr(v)) for k, v in params), sorted((k, repr(v)) for k, v in reps)]
    if errs:  # absent otherwise: the keys of batches without errors stay as they were
        data.append(sorted((k, repr(v)) for k, v in errs))
    return hashlib.sha256(json.dumps(data, separators=(",", ":")).encode()).hexdigest()[:32]


# ---------------------------------------------------------------------------
# evaluation (runs in workers)

#: One case as sent to a worker: (index, chain as written, chain source,
#: scenario, parameter overrides, repeatability overrides, error overrides), plain picklable data.
_TASK = tuple[
    int, str, _ChainSource, "str | None", tuple[tuple[str, float], ...], tuple[tuple[str, float], ...], tuple[tuple[str, float], ...]
]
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
    for index, ref, source, scenario, params, reps, errs in tasks:
        chain = _worker_chain(ref, source)
        try:
            if params:
                chain = chain.with_parameters(dict(params))
            if reps:
                chain = chain.with_repeatabilities(dict(reps))
            if errs:
                chain = chain.with_errors(dict(errs))
            w = func(chain, active=scenario, **options)
            result = _result(w)
            active = set(chain.resolve_active(scenario))
            if any(st.errors for st in chain.stages if st.name in active):
                result.update(_budget_result(chain, scenario))
        except KinsensError as exc:
            out.append((index, "error", str(exc)))
            continue
        out.append((index, "ok", result))
    return out


def _budget_result(chain: Chain, scenario: str | None) -> dict[str, Any]:
    from kinsens.analysis.budget import budget

    b = budget(chain, scenario, samples=1000)
    return {
        "budget_p": float(b.position.worst_case),
        "budget_r": float(b.rotation.worst_case),
        "budget_bound_p": float(b.position.bound),
        "budget_bound_r": float(b.rotation.bound),
        "budget_certified": bool(b.certified),
        "rss_p": float(b.position.rss),
        "rss_r": float(b.rotation.rss),
    }


# ---------------------------------------------------------------------------
# progress file, output

#: Longest line of a progress file (characters); a record is about 200.
MAX_PARTIAL_LINE = 2000
#: Largest progress file read: this many bytes per case of the batch (plus 64 KiB).
PARTIAL_BYTES_PER_CASE = 1024
_RESULT_KEYS = ("sigma_r", "sigma_p", "bound_r", "bound_p", "certified")
#: Characters that make a spreadsheet read a cell as a formula (the CSV-injection guard).
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def max_workers() -> int:
    """Most local worker processes a batch may use: 4 per CPU, at most 64."""
    return max(1, min(64, 4 * (os.cpu_count() or 1)))


def default_output(batch_file: str | Path) -> Path:
    """Default output path: the batch file's stem + ``.csv``, in its folder."""
    p = Path(batch_file)
    return p.with_name(p.stem + ".csv")


def partial_path(out: str | Path) -> Path:
    """The progress file of output *out*: ``OUT.partial.jsonl``."""
    p = Path(out)
    return p.with_name(p.name + _PARTIAL_SUFFIX)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def _record(line: str) -> tuple[str, dict[str, Any]]:
    """``(key, result)`` of one progress-file line; ValueError saying what is wrong."""
    try:
        entry = json.loads(line, parse_constant=_no_constant)
    except RecursionError:
        raise ValueError("nested too deeply") from None
    except ValueError as exc:
        raise ValueError(f"not JSON ({' '.join(str(exc).split())[:80]})") from None
    if not isinstance(entry, dict) or set(entry) != {"key", "result"}:
        raise ValueError('expected {"key": ..., "result": {...}}')
    key, res = entry["key"], entry["result"]
    if not isinstance(key, str) or not key:
        raise ValueError("the key is not a string")
    keys = set(res) - {"stopped_by"} if isinstance(res, dict) else set()
    if not isinstance(res, dict) or keys not in (set(_RESULT_KEYS), set(_RESULT_KEYS) | set(_BUDGET_KEYS)):
        raise ValueError(
            f"the result must hold exactly {', '.join(_RESULT_KEYS)} (and stopped_by; with a budget, {', '.join(_BUDGET_KEYS)})"
        )
    if res.get("stopped_by") not in (None, "work", "time"):
        raise ValueError('stopped_by is not null, "work" or "time"')
    row: dict[str, Any] = {}
    numbers = [*_RESULT_KEYS[:4], *(k for k in _BUDGET_KEYS if k in res and k != "budget_certified")]
    for name in numbers:
        value = res[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name} is not a number")
        try:
            number = float(value)
        except OverflowError:
            raise ValueError(f"{name} is not a finite number") from None
        if not math.isfinite(number) or number < 0:
            raise ValueError(f"{name} is not a finite number >= 0")
        row[name] = number
    if not isinstance(res["certified"], bool):
        raise ValueError("certified is not true or false")
    row["certified"] = res["certified"]
    row["stopped_by"] = res.get("stopped_by")
    if row["bound_r"] < row["sigma_r"] or row["bound_p"] < row["sigma_p"]:
        raise ValueError("a bound is below its value")
    if "budget_p" in res:
        if not isinstance(res["budget_certified"], bool):
            raise ValueError("budget_certified is not true or false")
        row["budget_certified"] = res["budget_certified"]
        if row["budget_bound_r"] < row["budget_r"] or row["budget_bound_p"] < row["budget_p"]:
            raise ValueError("a budget bound is below its value")
    return key, row


def _read_partial(path: Path, n_cases: int) -> dict[str, dict[str, Any]]:
    """Finished results in a progress file, by case key; every record validated.

    The last line may be cut short (the run was killed while writing it) and
    is then ignored; any other problem stops with a one-line
    :class:`UsageError` that says how to recover.

    Raises
    ------
    UsageError
        For a progress file that is not a regular file, too large, not UTF-8,
        or holding a record that is not a finished case.
    """
    recover = f"delete it (rm {path}) to start over, or fix it"
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise UsageError(f"cannot read the progress file {path} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise UsageError(f"progress file {path} is {file_kind(st.st_mode)}, not a regular file: {recover}")
    limit = PARTIAL_BYTES_PER_CASE * n_cases + (1 << 16)
    if st.st_size > limit:
        raise UsageError(f"progress file {path} is larger than {limit} bytes, too large for this batch: {recover}")
    try:
        raw = read_regular(path, limit)
    except OSError as exc:
        raise UsageError(f"cannot read the progress file {path} ({exc.strerror or exc})") from None
    if len(raw) > limit:
        raise UsageError(f"progress file {path} is larger than {limit} bytes, too large for this batch: {recover}")
    done: dict[str, dict[str, Any]] = {}
    lines = raw.split(b"\n")
    for number, line in enumerate(lines[:-1], 1):  # lines[-1]: after the last newline, maybe cut short
        if not line.strip():
            continue
        try:
            if len(line) > MAX_PARTIAL_LINE:
                raise ValueError(f"line longer than {MAX_PARTIAL_LINE} characters")
            try:
                text = line.decode("utf-8")
            except UnicodeDecodeError:
                raise ValueError("not UTF-8 text") from None
            key, row = _record(text)
        except ValueError as exc:
            raise UsageError(f"progress file {path}: line {number}: {exc}: {recover}") from None
        done[key] = row
    return done


def _record_key(case_key: str, options: Mapping[str, Any]) -> str:
    """The key of a case's record in the progress file: the case's own key, qualified by the
    search options (``--budget``, ``--time-limit``) when any is given, so a run resumed with
    other options does not take results computed with different ones."""
    if not options:
        return case_key
    data = [case_key, sorted((k, repr(float(v))) for k, v in options.items())]
    return hashlib.sha256(json.dumps(data, separators=(",", ":")).encode()).hexdigest()[:32]


def _partial_line(key: str, result: Mapping[str, Any]) -> str:
    return json.dumps({"key": key, "result": dict(result)}, separators=(",", ":"), allow_nan=False) + "\n"


def _row_values(case: Case, res: Mapping[str, Any], units: tuple[str, str] = ("um", "mdeg")) -> dict[str, Any]:
    length, angle = units
    if units == ("um", "mdeg"):  # the paper's units, through the package's own conversions
        p, r = to_um, to_mdeg
    else:
        lf, af = LENGTH_UNITS[length], ANGLE_UNITS[angle]
        p, r = (lambda x: x * lf), (lambda x: x * af)
    cols = result_columns(length, angle)
    row: dict[str, Any] = {
        cols[0]: r(res["sigma_r"]),
        cols[1]: p(res["sigma_p"]),
        cols[2]: r(res["bound_r"]),
        cols[3]: p(res["bound_p"]),
        "certified": bool(res["certified"]),
        "stopped_by": res.get("stopped_by") or "",
    }
    has = "budget_p" in res
    b = budget_columns(length, angle)
    row.update(
        {
            b[0]: p(res["budget_p"]) if has else None,
            b[1]: r(res["budget_r"]) if has else None,
            b[2]: p(res["budget_bound_p"]) if has else None,
            b[3]: r(res["budget_bound_r"]) if has else None,
            b[4]: bool(res["budget_certified"]) if has else None,
            b[5]: p(res["rss_p"]) if has else None,
            b[6]: r(res["rss_r"]) if has else None,
        }
    )
    return row


def csv_cell(value: Any) -> str:
    """A value as a CSV cell, text that a spreadsheet would run as a formula neutralised.

    ``None`` is empty, booleans are ``true``/``false``, floats print to
    round-trip; a string starting with ``= + - @`` (or a tab or carriage
    return) is prefixed with a single quote unless it is a number (``-1.5``).
    """
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if text.startswith(_FORMULA_START):
        try:
            float(text)
        except ValueError:
            return "'" + text
    return text


class _Results:
    """Results of every case, by index, in flat arrays (bounded memory for a million cases)."""

    def __init__(self, n: int):
        import numpy as np

        self.values = np.zeros((n, 4))
        self.certified = np.zeros(n, dtype=bool)
        self.done = np.zeros(n, dtype=bool)
        #: what ended the uncertified searches, by index (most are certified: a dict stays small)
        self.stopped: dict[int, str] = {}
        #: the error budgets of the (few) cases that have one, by index
        self.budgets: dict[int, dict[str, Any]] = {}

    def __contains__(self, index: int) -> bool:
        return bool(self.done[index])

    def __len__(self) -> int:
        return int(self.done.sum())

    def __setitem__(self, index: int, res: Mapping[str, Any]) -> None:
        self.values[index] = [res["sigma_r"], res["sigma_p"], res["bound_r"], res["bound_p"]]
        self.certified[index] = bool(res["certified"])
        self.done[index] = True
        if res.get("stopped_by"):
            self.stopped[index] = res["stopped_by"]
        if "budget_p" in res:
            self.budgets[index] = {k: res[k] for k in _BUDGET_KEYS}

    def __getitem__(self, index: int) -> dict[str, Any]:
        r = self.values[index]
        return {
            "sigma_r": float(r[0]),
            "sigma_p": float(r[1]),
            "bound_r": float(r[2]),
            "bound_p": float(r[3]),
            "certified": bool(self.certified[index]),
            "stopped_by": self.stopped.get(index),
            **self.budgets.get(index, {}),
        }


def _rows(batch: Batch, results: Any, units: tuple[str, str] = ("um", "mdeg")) -> Iterator[dict[str, Any]]:
    header = batch.output_header(units)
    for case in batch.cases:
        values = _row_values(case, results[case.index], units)
        row: dict[str, Any] = {"chain": case.chain, "scenario": case.scenario if case.scenario is not None else ALL_STAGES}
        for col in batch.columns:
            row[col] = case.written.get(col)
        row.update(values)
        yield {k: row[k] for k in header}


def _writer(batch: Batch, results: Any, json_out: bool, units: tuple[str, str] = ("um", "mdeg")) -> Callable[[IO[bytes]], None]:
    """A function writing the output, row by row, into a binary file (see ``write_atomic``)."""
    header = batch.output_header(units)

    def write_json(fh: IO[bytes]) -> None:
        def clean(v: Any) -> Any:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        # the layout of json.dumps(doc, indent=2), one row at a time; the result columns
        # carry their unit in their names, the sweep columns hold the values as written
        head = json.dumps(
            {"file": batch.file, "columns": list(header), "units": {col: "as written" for col in batch.columns}, "rows": []},
            indent=2,
        )
        assert head.endswith("[]\n}")
        fh.write(head[: -len("[]\n}")].encode("utf-8") + b"[\n")
        for k, row in enumerate(_rows(batch, results, units)):
            text = json.dumps({key: clean(v) for key, v in row.items()}, indent=2, allow_nan=False)
            fh.write((",\n" if k else "").encode("utf-8") + textwrap.indent(text, "    ").encode("utf-8"))
        fh.write(b"\n  ]\n}\n")

    def write_csv(fh: IO[bytes]) -> None:
        text = io.TextIOWrapper(fh, encoding="utf-8", newline="", write_through=False)
        try:
            writer = csv.writer(text, lineterminator="\n")
            writer.writerow([csv_cell(h) for h in header])
            for row in _rows(batch, results, units):
                writer.writerow([csv_cell(row[k]) for k in header])
            text.flush()
        finally:
            text.detach()

    return write_json if json_out else write_csv


def _render(batch: Batch, results: Any, json_out: bool, units: tuple[str, str] = ("um", "mdeg")) -> str:
    """The whole output as text (see :func:`_writer`, which streams it)."""
    buf = io.BytesIO()
    _writer(batch, results, json_out, units)(buf)
    return buf.getvalue().decode("utf-8")


# ---------------------------------------------------------------------------
# execution


def _task(ref: str, source: _ChainSource, case: Case) -> _TASK:
    return (case.index, ref, source, case.scenario, case.parameters, case.repeatability, case.errors)


def _chunks(batch: Batch, done: Callable[[int], bool], parallel: int, whole: bool = False) -> Iterator[list[_TASK]]:
    """Tasks in chunks of one chain, made as they are needed (never all at once).

    The cases of one set of overrides run together (whatever their scenario),
    so a worker's caches keyed on the chain serve them all.  With *whole*
    (a hand-made Batch of many chains, each prepared by the worker that gets
    it), every chain's cases make one chunk.
    """
    cases = batch.cases
    if isinstance(cases, CaseList):
        for run in cases.runs:
            source = batch.sources[run.chain]
            size = max(1, min(8, math.ceil(run.count / (4 * max(1, parallel)))))
            chunk: list[_TASK] = []
            sub = CaseList([run])
            for case in sub.grouped():
                if done(case.index):
                    continue
                chunk.append(_task(run.chain, source, case))
                if len(chunk) >= size:
                    yield chunk
                    chunk = []
            if chunk:
                yield chunk
        return
    # a hand-made Batch (a plain sequence of cases): group by chain, then by overrides
    by_chain: dict[str, list[Case]] = {}
    for case in cases:
        if not done(case.index):
            by_chain.setdefault(case.chain, []).append(case)
    for ref, group in by_chain.items():
        source = batch.sources[ref]
        group = sorted(group, key=lambda c: (c.parameters, c.repeatability, c.errors, c.index))
        size = len(group) if whole else max(1, min(8, math.ceil(len(group) / (4 * max(1, parallel)))))
        for start in range(0, len(group), size):
            yield [_task(ref, source, c) for c in group[start : start + size]]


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

    def __init__(self, batch: Batch, partial: Path | None, resumed: Mapping[str, Mapping[str, Any]], bar: Any,
                 options: Mapping[str, Any] | None = None):
        self.batch = batch
        self.options = dict(options or {})
        self.bar = bar
        self.results = _Results(len(batch.cases))
        self.partial = partial
        kept: dict[str, Mapping[str, Any]] = {}
        if resumed:
            for case in batch.cases:
                key = _record_key(case.key, self.options)
                if key in resumed:
                    self.results[case.index] = resumed[key]
                    kept[key] = resumed[key]
        # rewrite the progress file with the valid entries only, so appending
        # after a line cut short by an interruption stays readable
        self.fh: Any = None
        if partial is None:  # no progress file kept
            return
        write_atomic(partial, "".join(_partial_line(k, v) for k, v in kept.items()))
        try:
            self.fh = open(partial, "a", encoding="utf-8")
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(partial)) from None

    def add(self, items: Iterable[tuple[int, str, Any]]) -> None:
        for index, status, payload in items:
            case = self.batch.cases[index]
            if status != "ok":
                raise KinsensError(f"{self.batch.file}: case {index} ({_describe(case)}): {payload}")
            self.results[index] = payload
            try:
                line = _partial_line(_record_key(case.key, self.options), payload)
                if self.fh is not None:
                    self.fh.write(line)
                    self.fh.flush()
            except ValueError:
                raise KinsensError(
                    f"{self.batch.file}: case {index} ({_describe(case)}): the result is not finite"
                ) from None
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, str(self.partial)) from None
            self.bar.update(1)

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()


def _describe(case: Case) -> str:
    parts = [case.chain, case.scenario or "every stage", *(f"{k}={v}" for k, v in case.written.items())]
    return ", ".join(parts)


def _run_local(chunks: Iterable[list[_TASK]], rec: _Recorder, evaluator: str) -> None:
    for chunk in chunks:
        for task in chunk:  # one case at a time: each is recorded as soon as it is done
            rec.add(_evaluate_chunk([task], evaluator))


def _worker_init(parent: int) -> None:  # pragma: no cover - runs in worker processes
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


_watch_parent = _worker_init  # the former name


def _prepare(batch: Batch, done: Callable[[int], bool]) -> None:
    """Generate each chain's kernel and its symbolic search data once, here, before the workers start.

    Forked workers inherit both; spawned workers import the kernel from the
    kernel cache instead of each rendering the same module (and racing to
    write it).
    """
    from kinsens.analysis.worstcase.search import prepare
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
        chain = _worker_chain(ref, batch.sources[ref])
        kernels.load(chain)
        prepare(chain, scenario)


def _end_workers(pool: ProcessPoolExecutor) -> None:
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


def _run_pool(
    batch: Batch, chunks: Iterator[list[_TASK]], rec: _Recorder, workers: int, evaluator: str, done: Callable[[int], bool],
    prepare: bool = True,
) -> None:
    if prepare:
        _prepare(batch, done)
    # fork where the platform has it: the workers start with the kernels and the symbolic
    # preparation in memory (no imports, no derivation); spawn elsewhere
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )
    ok = False
    window = 4 * workers  # chunks in flight: the rest are made when these finish
    try:
        pending: set[Future[Any]] = set()
        for chunk in itertools.islice(chunks, window):
            pending.add(pool.submit(_evaluate_chunk, chunk, evaluator))
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                rec.add(fut.result())
            for chunk in itertools.islice(chunks, window - len(pending)):
                pending.add(pool.submit(_evaluate_chunk, chunk, evaluator))
        ok = True
    except BaseException:
        _end_workers(pool)
        raise
    finally:
        pool.shutdown(wait=ok, cancel_futures=not ok)


#: Seconds the whole connection to a dask scheduler may take (connect and handshake).
SCHEDULER_TIMEOUT = 10.0
_ADDRESS = re.compile(r"(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})\Z")


def _check_address(address: str) -> str:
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


def _probe(address: str, timeout: float) -> None:
    """Connect to *address* and ask its identity, all within *timeout* seconds.

    ``distributed.Client`` bounds only the TCP connect: a peer that accepts
    and never answers the handshake would hang it.  This probe bounds the
    whole exchange and checks that the peer is a dask scheduler.
    """
    import asyncio

    from distributed.comm import connect

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout)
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


def _connect(address: str) -> Any:
    """A dask.distributed client of the scheduler at *address* (:class:`UsageError` if impossible)."""
    address = _check_address(address)
    try:
        import distributed
    except ImportError:
        raise UsageError(
            "--scheduler needs dask.distributed, which is not installed (pip install 'kinsens[dask]')"
        ) from None
    if not address.startswith("inproc://"):
        _probe(address, SCHEDULER_TIMEOUT)
    try:
        return distributed.Client(address, timeout=f"{SCHEDULER_TIMEOUT:g}s", set_as_default=False)
    except Exception as exc:
        what = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise UsageError(f"cannot connect to the dask scheduler at {address} ({type(exc).__name__}: {what})") from None


def _cluster_threads(client: Any) -> int:
    try:
        workers = client.scheduler_info().get("workers", {})
        return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
    except Exception:  # only a chunk-size hint
        return 1


def _run_dask(chunks: Iterator[list[_TASK]], rec: _Recorder, client: Any, evaluator: str, window: int) -> None:
    import distributed

    futures: list[Any] = []
    try:
        futures = [client.submit(_evaluate_chunk, chunk, evaluator, pure=False) for chunk in itertools.islice(chunks, window)]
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
                nxt = client.submit(_evaluate_chunk, chunk, evaluator, pure=False)
                futures.append(nxt)
                pending.add(nxt)
    finally:
        unfinished = [f for f in futures if not f.done()]
        if unfinished:
            try:
                client.cancel(unfinished)
            except Exception:
                pass


def run_batch(
    batch: Batch,
    out: str | Path | None = None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | bool | None = None,
    units: tuple[str, str] = ("um", "mdeg"),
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
        Number of local processes, at most :func:`max_workers`; 1 runs the
        cases in this process.
    scheduler : str, optional
        Address ``tcp://HOST:PORT`` of a running dask.distributed scheduler
        (then *workers* is not used: the cluster's workers run the cases).
        Connecting, handshake included, is bounded by :data:`SCHEDULER_TIMEOUT`.
    resume : bool, default False
        Skip the cases recorded in the progress file ``OUT.partial.jsonl`` of
        an interrupted run.  Without it, a progress file holding finished
        cases of this batch is an error (so that no work is discarded silently).
    progress : callable, optional
        Called as ``progress(done, total)`` once before the first case and after
        each finished case (the command line draws its progress bar with it).
    units : (str, str), default ("um", "mdeg")
        Display units (length, angle) of the result columns, which carry
        them in their names (:func:`result_columns`).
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
        For bad arguments (workers < 1 or above :func:`max_workers`, no such
        output folder, an output that is not a regular file, a progress file
        present without *resume* or invalid), before any case runs.
    KinsensError
        If the search rejects a case; the cases finished so far stay in the
        progress file.
    """
    start = time.perf_counter()
    options = {k: v for k, v in (("budget", budget), ("time_budget", time_limit)) if v is not None}
    if options:
        _evaluator = (_evaluator, options)  # type: ignore[assignment]
    if scheduler is None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise UsageError(f"--workers must be a positive integer, got {workers!r}")
        if workers > max_workers():
            raise UsageError(
                f"--workers {workers if workers < 10**6 else 'above 1000000'} is more than the limit of {max_workers()} "
                f"(4 per CPU, at most 64)"
            )
    out_path = Path(out) if out is not None else default_output(batch.file)
    if units[0] not in LENGTH_UNITS or units[1] not in ANGLE_UNITS:
        raise UsageError(f"units {units!r}: lengths {', '.join(LENGTH_UNITS)}; angles {', '.join(ANGLE_UNITS)}")
    inputs = [Path(batch.file), *(Path(s.label) for s in batch.sources.values() if s.builtin is None)]
    if any(out_path.is_file() and p.exists() and os.path.samefile(out_path, p) for p in inputs):
        raise UsageError(f"--out {out_path} is an input of the batch")
    check_output_path(out_path, OUTPUT_SUFFIXES, what="--out")  # the rule of every output
    partial = partial_path(out_path)
    executed = execute_cases(
        batch, partial, workers=workers, scheduler=scheduler, resume=resume, progress=progress, _evaluator=_evaluator
    )
    write_atomic(out_path, _writer(batch, executed.results, out_path.suffix.lower() == ".json", units))
    partial.unlink(missing_ok=True)
    return BatchSummary(
        out=out_path,
        cases=len(batch.cases),
        computed=executed.computed,
        resumed=executed.resumed,
        seconds=time.perf_counter() - start,
        where=executed.where,
    )


@dataclass(frozen=True)
class Executed:
    """What :func:`execute_cases` computed.

    Attributes
    ----------
    results : object
        Result of every case by index: ``results[i]`` is a dict with
        ``sigma_r``, ``sigma_p``, ``bound_r``, ``bound_p`` (SI), ``certified``
        and, for a case with error components, the budget keys.
    computed, resumed : int
        Cases computed now / taken from the progress file.
    where : str
        What ran the cases.
    """

    results: Any = field(repr=False)
    computed: int
    resumed: int
    where: str


def execute_cases(
    batch: Batch,
    partial: Path | None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | bool | None = None,
    whole_chains: bool = False,
    _evaluator: str = _DEFAULT_EVALUATOR,
) -> Executed:
    """Run every case of *batch* (the execution of :func:`run_batch`, without its output).

    The cases run in this process, in *workers* local processes or on the
    dask scheduler at *scheduler*, exactly as in :func:`run_batch`; finished
    cases are appended to the progress file *partial* (``None``: none is
    kept) and, with *resume*, the cases recorded there are skipped.  The
    caller writes the output and then removes *partial*.  *workers* is
    checked by the caller (:func:`run_batch` does).  With *whole_chains*
    (for many chains of few cases each, as in a design search) every chain's
    cases go to one worker as one chunk and that worker derives the chain's
    kernel, instead of the parent preparing every chain before the workers
    start; the numbers are the same.
    """
    n = len(batch.cases)
    finished = _read_partial(partial, n) if partial is not None else {}
    if partial is not None:
        check_output(partial)
    options = _evaluator[1] if isinstance(_evaluator, tuple) else {}
    if finished:
        matched = 0
        for case in batch.cases:
            if _record_key(case.key, options) in finished:
                matched += 1
        if matched != len(finished):
            raise UsageError(
                f"progress file {partial} holds {len(finished) - matched} records of cases that are not in this batch "
                f"(was the batch file, --budget or --time-limit changed?): delete it (rm {partial}) to start over"
            )
    if finished and not resume:
        raise UsageError(
            f"{partial} holds {len(finished)} finished cases of an interrupted run: "
            "pass --resume to continue it, or delete it"
        )
    resumed = finished if resume else {}
    quiet = _QuietDistributed() if scheduler is not None else None
    if quiet is not None:
        quiet.__enter__()
    ok = False
    try:
        executed = _run(batch, partial, resumed, workers, scheduler, progress, _evaluator, whole_chains, options)
        ok = True
        return executed
    finally:
        # after a failure the client of a lost scheduler may still be retrying in the
        # background: its log lines stay silenced (the failure was reported as one error)
        if quiet is not None and ok:
            quiet.__exit__(None, None, None)


class _QuietDistributed:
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


def _run(
    batch: Batch,
    partial: Path | None,
    resumed: Mapping[str, Mapping[str, Any]],
    workers: int,
    scheduler: str | None,
    progress: Any,
    _evaluator: str,
    whole: bool = False,
    options: Mapping[str, Any] | None = None,
) -> Executed:
    """The rest of :func:`execute_cases`, once the arguments and the progress file are checked
    (*options*: the search options that key the progress file's records)."""
    n = len(batch.cases)
    client = _connect(scheduler) if scheduler is not None else None

    bar = _Progress(progress, n, len(resumed))
    if scheduler is not None:
        where = f"dask scheduler {scheduler}"
    elif workers == 1:
        where = "1 process"
    else:
        where = f"{workers} worker processes"
    try:
        rec = _Recorder(batch, partial, resumed, bar, options)
        resumed_count = len(rec.results)
        todo = n - resumed_count
        done = rec.results.__contains__
        try:
            if todo:
                if client is not None:
                    threads = _cluster_threads(client)
                    _run_dask(_chunks(batch, done, threads, whole), rec, client, _evaluator, 4 * threads)
                elif workers == 1:
                    _run_local(_chunks(batch, done, 1), rec, _evaluator)
                else:
                    count = min(workers, todo)
                    _run_pool(batch, _chunks(batch, done, count, whole), rec, count, _evaluator, done, prepare=not whole)
        finally:
            rec.close()
    finally:
        bar.close()
        if client is not None:
            try:
                client.close(timeout=SCHEDULER_TIMEOUT)
            except Exception:  # a scheduler already gone: nothing to close
                pass
    missing = n - len(rec.results)
    if missing:  # pragma: no cover - every path above either fills all or raises
        raise KinsensError(f"{missing} cases did not finish")
    return Executed(rec.results, n - resumed_count, resumed_count, where)
