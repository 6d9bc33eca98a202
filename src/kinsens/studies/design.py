"""Design search: every ordering of a set of stages, ranked by certified worst case.

A design file lists stages *as bought* (stack-format keys plus ``height`` and,
for revolute stages, ``axis_height``), optional ``[parameters]``, a
``[tool]`` relative to the top face of the top stage, ``[scenarios]`` by stage
name and optional ``[search]`` constraints::

    [search]
    fixed = { x_coarse = 1 }      # position from the bottom, counting from 1
    above = [["rot", "tilt"]]     # rot sits somewhere above tilt

An ordering s_1 (bottom) ... s_n (top) is assembled into a stack chain
(:meth:`DesignSpec.chain_text`): every stage has ``rpy = 0`` and its declared
axis; the origin of s_1 is ``[0, 0, a_1]``, of s_k ``[0, 0, h_{k-1} - a_{k-1} + a_k]``
(h = ``height``, a = ``axis_height``, 0 for prismatic stages) and the tool's
``[0, 0, h_n - a_n] + [tool].origin``.  The quantities are written as the user
wrote them (``"25 mm - 35 mm + 40 mm"``).

Orderings with identical kinematics (equal ``d``, ``J_v``, ``J_w`` as
functions of the joint variables, columns matched by stage name) share a
*group* and are evaluated once.  Groups are found exactly: two adjacent
stages commute when both are prismatic (translations commute) or when each is
a prismatic or revolute stage along the vertical (translations along z and
rotations about z through a point of the z axis commute, and every origin
offset is vertical); orderings related by such swaps have the same tool
transform for every joint value, so the lexicographic normal form of the
ordering (as a trace) is a proven key.  Representatives of different keys
whose numbers agree at a few random configurations are then compared
symbolically (:func:`kinsens.studies.reproduce.kinematically_identical`) and
merged when identical.

Each group's representative is evaluated per scenario by the certified worst
case (and the error budget when its active stages have errors) through
:func:`kinsens.studies.batch.execute_cases`, the batch machinery: local worker
processes, a dask scheduler, a progress file and ``--resume``.
"""


from __future__ import annotations

import math
import os
import re
from array import array
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import IO, Any

from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path, write_atomic
from kinsens.core.tomltext import toml_string, toml_value
from kinsens.model.chain import Chain, parse_chain
from kinsens.model.chain.validate import read_parameters
from kinsens.model.expr import parse_expression
from kinsens.model.tables import Array, Checker, Key, Kind, Schema, Text, loads_toml, read_text_file
from kinsens.studies.batch import (
    OUTPUT_SUFFIXES,
    Batch,
    Case,
    CaseResult,
    ChainSource,
    budget_columns,
    case_key,
    default_output,
    execute_cases,
    max_workers,
    partial_path,
    result_columns,
)
from kinsens.studies.batch.tables import ResultsByIndex, result_cells, table_writer
from kinsens.studies.orderings import Orderings

__all__ = [
    "OBJECTIVES",
    "DesignResult",
    "DesignRow",
    "DesignSpec",
    "DesignStage",
    "default_output",
    "design",
    "design_columns",
    "load_design",
    "parse_design",
]

#: Objectives ``--objective`` may rank by: (result key, the tie-breaking key).
OBJECTIVES: Mapping[str, tuple[str, str]] = {
    "sigma_p": ("sigma_p", "sigma_r"),
    "sigma_r": ("sigma_r", "sigma_p"),
    "budget_p": ("budget_p", "budget_r"),
    "budget_r": ("budget_r", "budget_p"),
}
#: At most this many orderings allowed by ``[search]`` (9!: every ordering of 9 stages).
MAX_ORDERINGS = 362_880
#: At most this many stages (the orderings are counted over sets of stages: 2**16 of them at most).
MAX_STAGES = 16
_SIMPLE = re.compile(r"\s*(?:[0-9.]+(?:[eE][+-]?[0-9]+)?\s*[A-Za-zµμ]*|[A-Za-z_][A-Za-z0-9_]*)\s*\Z")

#: The top level of a design file.
TOP = Schema(
    (
        Key("name", Text("a non-empty string", nonempty=True), default="design"),
        Key("description", Kind(str, "a string"), default=""),
        Key("parameters", default={}),
        Key(
            "stages",
            Array(
                "an array of tables ([[stages]])", items=(dict,), empty="empty: at least one stage is needed",
                most=MAX_STAGES, too_many="{n} stages: at most {most}",
            ),
            required=True,
            missing="missing: a design file lists its stages as [[stages]] tables",
        ),
        Key("tool", Kind(dict, "a table"), default={}),
        Key("scenarios", Kind(dict, "a table"), default={}),
        Key("search", Kind(dict, "a table"), default={}),
    )
)
#: A stage as bought: the keys of a stack stage, without its placement, plus its heights.
STAGE = Schema(
    (
        Key("name", Kind(str, "a string"), required=True),
        Key("joint", required=True),
        Key("variable", required=True),
        Key("axis", required=True),
        Key("height", required=True),
        Key("axis_height"),
        Key("range", required=True),
        Key("repeatability", required=True),
        Key("errors"),
    ),
    context="a design stage",
)
#: ``[tool]``: relative to the top face of the top stage.
TOOL = Schema(
    (
        Key(
            "origin",
            Array("an array of 3 lengths", items=(str, int, float), length=3, message="expected an array of 3 lengths"),
        ),
        Key("rpy"),
    )
)
#: ``[search]``: constraints on the orderings.
SEARCH = Schema(
    (
        Key("fixed", Kind(dict, "a table stage = position"), default={}),
        Key("above", Array("an array of [upper, lower] pairs"), default=[]),
    )
)


@dataclass(frozen=True)
class DesignStage:
    """One stage of a design file, as bought.

    Attributes
    ----------
    name, joint, variable : str
        As in chain files.
    raw : Mapping[str, Any]
        The stage's other keys as written (axis, range, repeatability, errors).
    height : str
        Mounting face to top face, as written.
    axis_height : str or None
        Revolute stages: height of the axis above the mounting face, as written.
    h, a : float
        ``height`` and ``axis_height`` (0 for prismatic stages), metres.
    axis : tuple of float
        Unit axis in the stage's frame.
    travel : (float, float)
        ``range`` of the variable, SI (metres or radians).
    """

    name: str
    joint: str
    variable: str
    raw: Mapping[str, Any] = field(repr=False)
    height: str
    axis_height: str | None
    h: float
    a: float
    axis: tuple[float, float, float]
    travel: tuple[float, float] = (0.0, 0.0)

    @property
    def vertical(self) -> bool:
        """Whether the stage moves along or about the vertical (its axis is +-z)."""
        return abs(self.axis[0]) < 1e-15 and abs(self.axis[1]) < 1e-15


@dataclass(frozen=True)
class DesignSpec:
    """A validated design file.

    Attributes
    ----------
    file : str
        The design file, as given.
    name : str
        ``name`` of the file.
    description : str
        ``description`` of the file.
    stages : tuple of DesignStage
        In file order.
    scenarios : tuple of str
        Scenario names in file order.
    fixed : tuple of (str, int)
        ``[search].fixed``: stage name -> position from the bottom (1-based).
    above : tuple of (str, str)
        ``[search].above``: (upper, lower) pairs.
    raw : Mapping[str, Any]
        ``parameters``, ``tool`` and ``scenarios`` as written.
    tool_z : float
        Not used (kept for compatibility).
    parameters : Mapping[str, float]
        The parameters' values, SI.
    tool_origin : (float, float, float)
        ``[tool].origin`` at the parameter values, metres.
    """

    file: str
    name: str
    description: str
    stages: tuple[DesignStage, ...]
    scenarios: tuple[str, ...]
    fixed: tuple[tuple[str, int], ...]
    above: tuple[tuple[str, str], ...]
    raw: Mapping[str, Any] = field(repr=False)
    tool_z: float = 0.0
    parameters: Mapping[str, float] = field(default_factory=dict)
    tool_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def names(self) -> tuple[str, ...]:
        """Stage names in file order."""
        return tuple(s.name for s in self.stages)

    def stage(self, name: str) -> DesignStage:
        """The stage called *name*."""
        return self.stages[self.names.index(name)]

    def _allowed(self) -> Orderings:
        names = self.names
        fixed = [(names.index(n), p - 1) for n, p in self.fixed]
        return Orderings(len(names), fixed, [(names.index(u), names.index(lo)) for u, lo in self.above])

    def orderings(self) -> Iterator[tuple[str, ...]]:
        """Every ordering allowed by ``[search]`` (names bottom to top), made one at a time.

        Lexicographic in file order (``itertools.permutations`` filtered, without
        making the orderings the constraints exclude).
        """
        names = self.names
        for perm in self._allowed():
            yield tuple(names[i] for i in perm)

    def count(self) -> int:
        """Number of allowed orderings (exact, without listing them)."""
        return self._allowed().count()

    def check_order(self, order: Sequence[str], where: str = "--write") -> tuple[str, ...]:
        """*order* as a tuple after checking it names every stage once and honours ``[search]``."""
        order = tuple(order)
        if sorted(order) != sorted(self.names):
            missing = [n for n in self.names if n not in order]
            unknown = [n for n in order if n not in self.names]
            twice = sorted({n for n in order if order.count(n) > 1})
            parts = []
            if unknown:
                parts.append(f"unknown stages {', '.join(unknown)}")
            if missing:
                parts.append(f"missing {', '.join(missing)}")
            if twice:
                parts.append(f"listed twice {', '.join(twice)}")
            raise UsageError(f"{where} {'>'.join(order)!r}: {'; '.join(parts)} (stages: {', '.join(self.names)})")
        for n, p in self.fixed:
            if order[p - 1] != n:
                raise UsageError(f"{where} {'>'.join(order)!r}: [search].fixed puts {n} at position {p}")
        for u, lo in self.above:
            if order.index(u) <= order.index(lo):
                raise UsageError(f"{where} {'>'.join(order)!r}: [search].above needs {u} above {lo}")
        return order

    # ---- assembly ----------------------------------------------------------
    def chain_text(self, order: Sequence[str]) -> str:
        """The stack chain file (TOML text) of *order* (names bottom to top).

        Origins follow the assembly rule of the module docstring, written
        with the quantities as the user wrote them (by the one TOML writer,
        :mod:`kinsens.core.tomltext`).
        """
        stages = [self.stage(n) for n in order]
        raw = self.raw
        out = [f"name = {toml_value(self.name)}"]
        desc = f"Ordering {'>'.join(order)} of the design {self.name} ({self.file}), assembled by kinsens design."
        out.append(f"description = {toml_value(desc)}")
        out.append('convention = "stack"')
        if raw.get("parameters"):
            out.append("")
            out.append("[parameters]")
            for k, v in raw["parameters"].items():
                out.append(f"{toml_string(k)} = {toml_value(v)}")
        for k, st in enumerate(stages):
            if k == 0:
                z = _sum([(+1, st.axis_height)])
            else:
                below = stages[k - 1]
                z = _sum([(+1, below.height), (-1, below.axis_height), (+1, st.axis_height)])
            out.append("")
            out.append("[[stages]]")
            out.append(f"name = {toml_value(st.name)}")
            out.append(f"joint = {toml_value(st.joint)}")
            out.append(f"variable = {toml_value(st.variable)}")
            out.append(f"origin = [\"0\", \"0\", {toml_value(z)}]")
            out.append('rpy = ["0", "0", "0"]')
            for key in ("axis", "range", "repeatability"):
                out.append(f"{key} = {toml_value(st.raw[key])}")
            if st.raw.get("errors") is not None:
                out.append(f"errors = {toml_value(st.raw['errors'])}")
        top = stages[-1]
        tool = raw.get("tool") or {}
        origin = list(tool.get("origin", ["0", "0", "0"]))
        tz = _sum([(+1, top.height), (-1, top.axis_height), (+1, _text(origin[2]))])
        out.append("")
        out.append("[tool]")
        out.append(f"origin = [{toml_value(origin[0])}, {toml_value(origin[1])}, {toml_value(tz)}]")
        if "rpy" in tool:
            out.append(f"rpy = {toml_value(tool['rpy'])}")
        if raw.get("scenarios"):
            out.append("")
            out.append("[scenarios]")
            for k, v in raw["scenarios"].items():
                out.append(f"{toml_string(k)} = {toml_value(v)}")
        return "\n".join(out) + "\n"

    def chain(self, order: Sequence[str]) -> Chain:
        """The stack chain of *order*, loaded (:func:`kinsens.model.chain.parse_chain`)."""
        return parse_chain(self.chain_text(order), file=f"{self.file} ({'>'.join(order)})")

    # ---- kinematic identity -------------------------------------------------
    def commute(self, a: str, b: str) -> bool:
        """Whether adjacent stages *a* and *b* may swap without changing the kinematics (proven rule)."""
        sa, sb = self.stage(a), self.stage(b)
        if sa.raw.get("errors") or sb.raw.get("errors"):
            # the tool transform is the same after the swap, but not the frames the two
            # stages' error twists act in (their heights change): the budgets differ
            return False
        if sa.joint == "prismatic" and sb.joint == "prismatic":
            return True
        return sa.vertical and sb.vertical

    @cached_property
    def commute_table(self) -> Mapping[tuple[str, str], bool]:
        """:meth:`commute` of every pair of stages (computed once)."""
        return {(a, b): self.commute(a, b) for a in self.names for b in self.names}

    def normal_form(self, order: Sequence[str]) -> tuple[str, ...]:
        """The lexicographically smallest ordering reachable from *order* by swaps of commuting neighbours."""
        rank = {n: k for k, n in enumerate(self.names)}
        table = self.commute_table
        rest = list(order)
        out: list[str] = []
        while rest:
            best = None
            for j, n in enumerate(rest):
                if (best is None or rank[n] < rank[rest[best]]) and all(table[rest[k], n] for k in range(j)):
                    best = j
            assert best is not None
            out.append(rest.pop(best))
        return tuple(out)

    def fingerprint(self, order: Sequence[str], points: int = 3) -> tuple[float, ...]:
        """``d``, ``J_v``, ``J_w`` (columns by stage name) at *points* pseudo-random configurations.

        Computed in numpy from the assembly rule (a product of 4x4 transforms), rounded to 1e-7 of the scale.
        """
        import numpy as np

        rng = np.random.default_rng(20261216)
        ranges = {s.name: s.travel for s in self.stages}
        values: list[float] = []
        for _ in range(points):
            q = {n: rng.uniform(*ranges[n]) for n in self.names}
            d, jv, jw = _numeric_kinematics([self.stage(n) for n in order], q, self.tool_xyz())
            cols = sorted(range(len(order)), key=lambda k: order[k])
            values.extend(d)
            values.extend(jv[:, cols].ravel())
            values.extend(jw[:, cols].ravel())
        arr = np.array(values)
        scale = 1.0 + float(np.abs(arr).max())
        return tuple(float(x) for x in np.round(arr / scale, 7))

    def tool_xyz(self) -> tuple[float, float, float]:
        """``[tool].origin`` at the parameter values, metres (:attr:`tool_origin`)."""
        return self.tool_origin


def _numeric_kinematics(stages: Sequence[DesignStage], q: Mapping[str, float], tool: Sequence[float]) -> tuple[Any, Any, Any]:
    """Tool position, J_v, J_w (3 x n, columns in *stages* order) by products of 4x4 transforms."""
    import numpy as np

    def trans(v: Sequence[float]) -> Any:
        t = np.eye(4)
        t[:3, 3] = v
        return t

    def rot(u: Sequence[float], t: float) -> Any:
        u = np.asarray(u, dtype=float)
        k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        m = np.eye(4)
        m[:3, :3] = np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)
        return m

    f = np.eye(4)
    joints = []
    prev: DesignStage | None = None
    for st in stages:
        z = st.a if prev is None else prev.h - prev.a + st.a
        f = f @ trans([0.0, 0.0, z])
        axis = f[:3, :3] @ np.asarray(st.axis)
        joints.append((st.joint, axis, f[:3, 3].copy()))
        if st.joint == "prismatic":
            f = f @ trans(np.asarray(st.axis) * q[st.name])
        else:
            f = f @ rot(st.axis, q[st.name])
        prev = st
    assert prev is not None
    f = f @ trans([tool[0], tool[1], prev.h - prev.a + tool[2]])
    d = f[:3, 3]
    jv = np.zeros((3, len(stages)))
    jw = np.zeros((3, len(stages)))
    for k, (joint, axis, p) in enumerate(joints):
        if joint == "prismatic":
            jv[:, k] = axis
        else:
            jv[:, k] = np.cross(axis, d - p)
            jw[:, k] = axis
    return d, jv, jw


# ---------------------------------------------------------------------------
# TOML writing (values as the user wrote them)



# ---------------------------------------------------------------------------
# the quantities of an assembled chain, as written


def _text(v: Any) -> str:
    return v if isinstance(v, str) else repr(v)


def _sum(terms: Sequence[tuple[int, str | None]]) -> str:
    """``"25 mm - 35 mm + 40 mm"`` from signed terms as written (absent terms left out)."""
    parts: list[str] = []
    for sign, t in terms:
        if t is None:
            continue
        t = t.strip()
        if t in ("0", "0.0"):
            continue
        item = t if _SIMPLE.match(t) else f"({t})"
        if not parts:
            parts.append(item if sign > 0 else f"-{item}" if _SIMPLE.match(t) and not t.startswith("-") else f"-({t})")
        else:
            parts.append(f"{'+' if sign > 0 else '-'} {item}")
    return " ".join(parts) if parts else "0"


# ---------------------------------------------------------------------------
# reading and validation


def load_design(path: str | Path) -> DesignSpec:
    """Read and validate a design file (one-line :class:`ChainError` naming file and key)."""
    label = str(path)
    text = read_text_file(Path(path), label, "design file")
    return parse_design(text, file=label)


def parse_design(text: str, file: str = "<string>") -> DesignSpec:
    """Validate design TOML text (see :func:`load_design`)."""
    return DesignReader(file).spec(loads_toml(text, file))


class DesignReader(Checker):
    """Validates the parsed TOML of one design file (:meth:`spec`).

    The design's own keys (heights, ``[tool]``, ``[search]``) are checked here;
    every other key of a stage, the parameters and the scenarios are checked as
    the chain format checks them, by reading the stack chain of the file order
    (its ``stages[i]`` is the design's ``stages[i]``).
    """

    def spec(self, data: dict[str, Any]) -> DesignSpec:
        """The design of a parsed design file."""
        TOP.check(self, data, None)
        name = TOP["name"].read(self, data, None)
        desc = TOP["description"].read(self, data, None)
        stages_raw = TOP["stages"].read(self, data, None)
        names: list[str] = []
        for i, st in enumerate(stages_raw):
            at = f"stages[{i}]"
            STAGE.check(self, st, at)
            STAGE.require(self, st, at)
            n = STAGE["name"].read(self, st, at)
            if n in names:
                raise self.fail(f"{at}.name", f"duplicate stage name {n!r} (also stages[{names.index(n)}])")
            names.append(n)
            joint = st["joint"]
            if joint == "revolute" and "axis_height" not in st:
                raise self.fail(f"{at}.axis_height", f"missing required key (stage {n}: a revolute stage gives the height of its axis)")
            if joint == "prismatic" and "axis_height" in st:
                raise self.fail(f"{at}.axis_height", f"only revolute stages have an axis height (stage {n} is prismatic)")
            for key in ("height", "axis_height"):
                if key in st:
                    Kind((str, int, float), f'a length like "40 mm" (stage {n})')(self, st[key], f"{at}.{key}")
        tool = TOP["tool"].read(self, data, None)
        TOOL.check(self, tool, "tool")
        TOOL["origin"].read(self, tool, "tool")
        scen = TOP["scenarios"].read(self, data, None)

        # parameters as chain files read them; then heights, which the chain only sees inside its origins
        params = read_parameters(self, TOP["parameters"].read(self, data, None))
        dims = params.expression_dimensions()
        subs = params.substitutions()

        def length(text: Any, where: str, what: str) -> float:
            e = parse_expression(text, params.names, file=self.file, where=where, dimension="length", dimensions=dims)
            try:
                v = float(e.xreplace(subs))
            except TypeError:
                raise self.fail(where, f"not a finite length ({what})") from None
            if not math.isfinite(v) or abs(v) > 1e6:
                raise self.fail(where, f"not a finite length below 1e6 m ({what})")
            return v

        heights: list[tuple[float, float]] = []
        for i, (n, st) in enumerate(zip(names, stages_raw)):
            h = length(st["height"], f"stages[{i}].height", f"stage {n}")
            if h < 0:
                raise self.fail(f"stages[{i}].height", f"negative height (stage {n})")
            a = length(st["axis_height"], f"stages[{i}].axis_height", f"stage {n}") if "axis_height" in st else 0.0
            heights.append((h, a))
        tool_xyz = (0.0, 0.0, 0.0)
        if "origin" in tool:
            x, y, z = (length(v, f"tool.origin[{k}]", "the tool") for k, v in enumerate(tool["origin"]))
            tool_xyz = (x, y, z)

        # the stack chain of the file order validates every other key as the chain format does
        # (its stages[i] is the design's stages[i])
        raw = {"parameters": TOP["parameters"].read(self, data, None), "tool": tool, "scenarios": scen}
        pre = DesignSpec(self.file, name, desc, tuple(
            DesignStage(n, st["joint"] if isinstance(st["joint"], str) else "?", str(st["variable"]), st,
                        _text(st["height"]), _text(st["axis_height"]) if "axis_height" in st else None, 0.0, 0.0, (0.0, 0.0, 1.0))
            for n, st in zip(names, stages_raw)
        ), tuple(scen), (), (), raw)
        chain = parse_chain(pre.chain_text(names), file=self.file)
        stages = tuple(
            DesignStage(
                st.name, cst.joint, cst.variable, st.raw, st.height, st.axis_height, h, a, _stage_axis(st.raw["axis"]),
                (float(cst.range[0]), float(cst.range[1])),
            )
            for st, cst, (h, a) in zip(pre.stages, chain.stages, heights)
        )
        fixed, above = self.search(TOP["search"].read(self, data, None), names)
        spec = DesignSpec(
            self.file, name, desc, stages, tuple(scen), fixed, above, raw, parameters=dict(chain.parameters), tool_origin=tool_xyz,
        )
        count = spec.count()  # the limit is on what the constraints allow, not on the stage count
        if count == 0:
            raise self.fail("search", "the constraints are contradictory: no ordering satisfies them all")
        if count > MAX_ORDERINGS:
            raise self.fail(
                "search" if fixed or above else "stages",
                f"{count} orderings of {len(names)} stages allowed by [search]: at most {MAX_ORDERINGS} "
                "(fix positions or add above pairs in [search])",
            )
        return spec

    def search(self, value: dict[str, Any], names: list[str]) -> tuple[tuple[tuple[str, int], ...], tuple[tuple[str, str], ...]]:
        """``[search]``: ``fixed`` positions and ``above`` pairs, checked against the stage names."""
        SEARCH.check(self, value, "search")
        known = ", ".join(names)
        fixed: list[tuple[str, int]] = []
        taken: dict[int, str] = {}
        for n, p in SEARCH["fixed"].read(self, value, "search").items():
            w = f"search.fixed.{n}"
            if n not in names:
                raise self.fail(w, f"unknown stage {n!r} (stages: {known})")
            Kind(int, f"a position (an integer from 1 to {len(names)})")(self, p, w)
            if not 1 <= p <= len(names):
                raise self.fail(w, f"position {p} out of range 1-{len(names)} (counted from the bottom, from 1)")
            if p in taken:
                raise self.fail(w, f"position {p} is already given to {taken[p]}")
            taken[p] = n
            fixed.append((n, p))
        above: list[tuple[str, str]] = []
        for k, pair in enumerate(SEARCH["above"].read(self, value, "search")):
            w = f"search.above[{k}]"
            Array("a pair", items=(str,), length=2, message="expected a pair [upper, lower] of stage names")(self, pair, w)
            for x in pair:
                if x not in names:
                    raise self.fail(w, f"unknown stage {x!r} (stages: {known})")
            if pair[0] == pair[1]:
                raise self.fail(w, f"a stage cannot sit above itself ({pair[0]})")
            above.append((pair[0], pair[1]))
        return tuple(fixed), tuple(above)


def _stage_axis(raw: Sequence[Any]) -> tuple[float, float, float]:
    """Unit axis (floats) of a stage's ``axis`` as written (already validated by the chain parser)."""
    comps = [float(parse_expression(x, set())) for x in raw]
    norm = math.sqrt(sum(c * c for c in comps))
    return (comps[0] / norm, comps[1] / norm, comps[2] / norm)


# ---------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class DesignRow:
    """One row of the output: one ordering in one scenario (SI units)."""

    scenario: str
    rank: int
    order: str
    group: int
    sigma_r: float
    sigma_p: float
    bound_r: float
    bound_p: float
    certified: bool
    budget: Mapping[str, Any] | None = None
    #: what ended an uncertified search ("work", "time"), None when certified
    stopped_by: str | None = None


@dataclass(frozen=True)
class DesignResult:
    """Every ordering of a design in every chosen scenario, ranked.

    Attributes
    ----------
    spec : DesignSpec
    objective : str
        What the rows are ranked by (``sigma_p``, ``sigma_r``, ``budget_p``, ``budget_r``).
    scenarios : tuple of str
        In the order given.
    orderings : int
        Number of allowed orderings.
    groups : int
        Number of kinematically distinct groups (each evaluated once per scenario).
    budgets : bool
        Whether the rows carry error budgets.
    computed, resumed : int
        Cases (group x scenario) computed now / taken from a progress file.
    where : str
        What ran the cases.
    ranked : tuple of tuple of int
        Per scenario, the orderings' indices (:meth:`DesignSpec.orderings` order) in rank order.
    group_of : sequence of int
        The group of every ordering.
    results : ResultsByIndex
        The result of group *g* in the *s*-th scenario: ``results[s * groups + g]``.
    order_names : tuple of str
        Every ordering's name (``"x>tilt>rot"``).
    """

    spec: DesignSpec = field(repr=False)
    objective: str
    scenarios: tuple[str, ...]
    orderings: int
    groups: int
    budgets: bool
    computed: int
    resumed: int
    where: str
    ranked: tuple[tuple[int, ...], ...] = field(repr=False, default=())
    group_of: Sequence[int] = field(repr=False, default=())
    results: ResultsByIndex | None = field(repr=False, default=None)
    order_names: tuple[str, ...] = field(repr=False, default=())

    @property
    def certified(self) -> bool:
        """Whether every row is certified."""
        return all(r.certified for r in self.rows())

    def result(self, scenario: int, group: int) -> CaseResult:
        """The result of *group* in the *scenario*-th scenario (0-based both)."""
        assert self.results is not None
        return self.results[scenario * self.groups + group]

    def rows(self, scenario: str | None = None, top: int | None = None) -> Iterator[DesignRow]:
        """The rows, scenario by scenario in the order given, each in rank order (made one at a time)."""
        for s, name in enumerate(self.scenarios):
            if scenario is not None and name != scenario:
                continue
            for rank, idx in enumerate(self.ranked[s], 1):
                if top is not None and rank > top:
                    break
                g = self.group_of[idx]
                res = self.result(s, g)
                yield DesignRow(
                    name, rank, self.order_names[idx], g + 1, res.sigma_r, res.sigma_p, res.bound_r, res.bound_p,
                    bool(res.certified), res.budget.record() if res.budget is not None else None, res.stopped_by,
                )


# ---------------------------------------------------------------------------
# the search


def group_orderings(spec: DesignSpec) -> tuple[array, list[tuple[str, ...]]]:
    """Group id of every allowed ordering (in :meth:`DesignSpec.orderings` order), and each group's representative.

    Groups are numbered from 0 in order of first appearance; the representative
    is the group's first ordering.
    """
    from kinsens.studies.reproduce import kinematically_identical

    by_form: dict[tuple[str, ...], int] = {}
    reps: list[tuple[str, ...]] = []
    group_of = array("i")
    for order in spec.orderings():
        form = spec.normal_form(order)
        g = by_form.get(form)
        if g is None:
            g = len(reps)
            by_form[form] = g
            reps.append(order)
        group_of.append(g)
    # different normal forms, same numbers: compare symbolically and merge the identical ones
    # (equal d and J say nothing about the error budgets: not when stages have errors)
    if any(st.raw.get("errors") for st in spec.stages):
        return group_of, reps
    by_print: dict[tuple[float, ...], list[int]] = {}
    for g, order in enumerate(reps):
        by_print.setdefault(spec.fingerprint(order), []).append(g)
    merged = list(range(len(reps)))
    for members in by_print.values():
        if len(members) < 2:
            continue
        chains = {g: spec.chain(reps[g]) for g in members}
        for k, g in enumerate(members):
            for h in members[:k]:
                if merged[h] == h and kinematically_identical(chains[h], chains[g]):
                    merged[g] = h
                    break
    if any(m != g for g, m in enumerate(merged)):
        renumber: dict[int, int] = {}
        new_reps: list[tuple[str, ...]] = []
        for g in range(len(reps)):
            root = merged[g]
            if root not in renumber:
                renumber[root] = len(new_reps)
                new_reps.append(reps[root])
        group_of = array("i", (renumber[merged[g]] for g in group_of))
        reps = new_reps
    return group_of, reps



def design_columns(budgets: bool, units: tuple[str, str] = ("um", "mdeg")) -> tuple[str, ...]:
    """Output columns (the budget columns of the batch output when *budgets*)."""
    return ("scenario", "rank", "order", "group", *result_columns(*units), *(budget_columns(*units) if budgets else ()))


def design(
    spec: DesignSpec | str | Path,
    scenarios: Sequence[str] | None = None,
    objective: str = "sigma_p",
    *,
    out: str | Path | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> DesignResult:
    """Evaluate every allowed ordering of a design in every chosen scenario, ranked.

    Parameters
    ----------
    spec : DesignSpec or path
        A design (:func:`load_design`) or its file.
    scenarios : sequence of str, optional
        Scenario names (default: all, in file order).
    objective : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
        Rank 1 = the smallest; ties broken by the other index, then by the order's name.
    out : str or Path, optional
        Write every row there (CSV, or JSON when it ends in ``.json``),
        atomically, with a progress file ``OUT.partial.jsonl`` while running.
        Without it nothing is written.
    workers, scheduler, resume, progress
        As in :func:`kinsens.studies.batch.run_batch`.

    Returns
    -------
    DesignResult
    """
    if not isinstance(spec, DesignSpec):
        spec = load_design(spec)
    if objective not in OBJECTIVES:
        raise UsageError(f"--objective {objective!r}: choose one of {', '.join(OBJECTIVES)}")
    chosen = tuple(spec.scenarios) if scenarios is None or not list(scenarios) else tuple(scenarios)
    if not chosen:
        raise UsageError(f"{spec.file}: no [scenarios]: name the stages that move in a [scenarios] table")
    for s in chosen:
        if s not in spec.scenarios:
            raise UsageError(f"--scenario {s!r}: unknown scenario of {spec.file} (known: {', '.join(spec.scenarios)})")
    if len(set(chosen)) != len(chosen):
        raise UsageError("--scenario: a scenario is named twice")
    if scheduler is None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise UsageError(f"--workers must be a positive integer, got {workers!r}")
        if workers > max_workers():
            raise UsageError(f"--workers {workers} is more than the limit of {max_workers()} (4 per CPU, at most 64)")
    out_path = Path(out) if out is not None else None
    if out_path is not None:
        _check_out(out_path, spec)

    group_of, reps = group_orderings(spec)
    scen_stages = {k: v for k, v in (spec.raw.get("scenarios") or {}).items()}
    has_errors = {s: any(spec.stage(n).raw.get("errors") for n in scen_stages[s]) for s in chosen}
    budgets = any(has_errors.values())
    if objective.startswith("budget"):
        lacking = [s for s in chosen if not has_errors[s]]
        if lacking:
            raise UsageError(f"--objective {objective}: scenario {lacking[0]} has no stage with [stages.errors] (no budget to rank by)")

    # one case per group and scenario, run by the batch machinery: a chain "g<k>" per group
    sources: dict[str, ChainSource] = {}
    for g, order in enumerate(reps):
        text = spec.chain_text(order)
        label = f"{spec.file} ({'>'.join(order)})"
        chain = parse_chain(text, file=label)
        sources[f"g{g}"] = ChainSource(None, text, label, chain.content_hash())
    cases = []
    for s, scen in enumerate(chosen):
        for g in range(len(reps)):
            index = s * len(reps) + g
            key = case_key(sources[f"g{g}"].content_hash, scen, (), ())
            cases.append(Case(index, 0, f"g{g}", scen, (), (), {}, key, (), has_errors[scen]))
    batch = Batch(spec.file, (), cases, sources)
    partial = partial_path(out_path) if out_path is not None else None
    executed = execute_cases(
        batch, partial, workers=workers, scheduler=scheduler, resume=resume, progress=progress, whole_chains=True
    )
    ng = len(reps)
    main, other = OBJECTIVES[objective]
    ranked = []
    names = [">".join(o) for o in spec.orderings()]
    for s in range(len(chosen)):
        records = [executed.results[s * ng + g].record() for g in range(ng)]
        keys = [(rec[main], rec[other]) for rec in records]
        ranked.append(tuple(sorted(range(len(names)), key=lambda i, keys=keys: (*keys[group_of[i]], names[i]))))
    result = DesignResult(
        spec, objective, chosen, len(group_of), ng, budgets, executed.computed, executed.resumed, executed.where,
        ranked=tuple(ranked), group_of=group_of, results=executed.results, order_names=tuple(names),
    )
    if out_path is not None:
        write_atomic(out_path, _writer(result, out_path.suffix.lower() == ".json"))
        assert partial is not None
        partial.unlink(missing_ok=True)
    return result


def _check_out(out_path: Path, spec: DesignSpec) -> None:
    src = Path(spec.file)
    if out_path.is_file() and src.exists() and os.path.samefile(out_path, src):
        raise UsageError(f"--out {out_path} is the design file")
    check_output_path(out_path, OUTPUT_SUFFIXES, what="--out")  # the rule of every output


def _writer(result: DesignResult, json_out: bool) -> Callable[[IO[bytes]], None]:
    """The writer of a design's output: the batch output's row writer, one row per ordering and scenario."""
    columns = design_columns(result.budgets)
    head = {
        "file": result.spec.file, "objective": result.objective, "orderings": result.orderings, "groups": result.groups,
        "columns": list(columns),
    }

    def rows() -> Iterator[list[Any]]:
        for row in result.rows():
            res = result.result(result.scenarios.index(row.scenario), row.group - 1)
            yield [row.scenario, row.rank, row.order, row.group, *result_cells(res, budgets=result.budgets)]

    return table_writer(head, columns, rows, json_out)
