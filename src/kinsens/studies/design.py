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

import csv
import io
import json
import math
import re
import textwrap
from array import array
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from kinsens.core.errors import ChainError, UsageError
from kinsens.studies.orderings import Orderings
from kinsens.model.chain import (
    Chain,
    loads_toml,
    parse_chain,
    read_text_file,
    type_name,
)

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
_TOP_KEYS = ("name", "description", "parameters", "stages", "tool", "scenarios", "search")
_STAGE_KEYS = ("name", "joint", "variable", "axis", "height", "axis_height", "range", "repeatability", "errors")
_STAGE_REQUIRED = ("name", "joint", "variable", "axis", "height", "range", "repeatability")
_SEARCH_KEYS = ("fixed", "above")
_TOOL_KEYS = ("origin", "rpy")
#: At most this many orderings allowed by ``[search]`` (9!: every ordering of 9 stages).
MAX_ORDERINGS = 362_880
#: At most this many stages (the orderings are counted over sets of stages: 2**16 of them at most).
MAX_STAGES = 16
_SIMPLE = re.compile(r"\s*(?:[0-9.]+(?:[eE][+-]?[0-9]+)?\s*[A-Za-zµμ]*|[A-Za-z_][A-Za-z0-9_]*)\s*\Z")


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
    stages : tuple of DesignStage
        In file order.
    scenarios : tuple of str
        Scenario names in file order.
    fixed : tuple of (str, int)
        ``[search].fixed``: stage name -> position from the bottom (1-based).
    above : tuple of (str, str)
        ``[search].above``: (upper, lower) pairs.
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
        with the quantities as the user wrote them.
        """
        stages = [self.stage(n) for n in order]
        raw = self.raw
        out = [f"name = {_toml(self.name)}"]
        desc = f"Ordering {'>'.join(order)} of the design {self.name} ({self.file}), assembled by kinsens design."
        out.append(f"description = {_toml(desc)}")
        out.append('convention = "stack"')
        if raw.get("parameters"):
            out.append("")
            out.append("[parameters]")
            for k, v in raw["parameters"].items():
                out.append(f"{_toml_key(k)} = {_toml(v)}")
        for k, st in enumerate(stages):
            if k == 0:
                z = _sum([(+1, st.axis_height)])
            else:
                below = stages[k - 1]
                z = _sum([(+1, below.height), (-1, below.axis_height), (+1, st.axis_height)])
            out.append("")
            out.append("[[stages]]")
            out.append(f"name = {_toml(st.name)}")
            out.append(f"joint = {_toml(st.joint)}")
            out.append(f"variable = {_toml(st.variable)}")
            out.append(f"origin = [\"0\", \"0\", {_toml(z)}]")
            out.append('rpy = ["0", "0", "0"]')
            for key in ("axis", "range", "repeatability"):
                out.append(f"{key} = {_toml(st.raw[key])}")
            if st.raw.get("errors") is not None:
                out.append(f"errors = {_toml(st.raw['errors'])}")
        top = stages[-1]
        tool = raw.get("tool") or {}
        origin = list(tool.get("origin", ["0", "0", "0"]))
        tz = _sum([(+1, top.height), (-1, top.axis_height), (+1, _text(origin[2]))])
        out.append("")
        out.append("[tool]")
        out.append(f"origin = [{_toml(origin[0])}, {_toml(origin[1])}, {_toml(tz)}]")
        if "rpy" in tool:
            out.append(f"rpy = {_toml(tool['rpy'])}")
        if raw.get("scenarios"):
            out.append("")
            out.append("[scenarios]")
            for k, v in raw["scenarios"].items():
                out.append(f"{_toml_key(k)} = {_toml(v)}")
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

    def normal_form(self, order: Sequence[str]) -> tuple[str, ...]:
        """The lexicographically smallest ordering reachable from *order* by swaps of commuting neighbours."""
        rank = {n: k for k, n in enumerate(self.names)}
        table = self.__dict__.get("_commute_table")
        if table is None:
            table = {(a, b): self.commute(a, b) for a in self.names for b in self.names}
            object.__setattr__(self, "_commute_table", table)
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
        ranges = {s.name: _range_si(s) for s in self.stages}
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
        """``[tool].origin`` at the parameter values, metres."""
        return self._tool


def _range_si(st: DesignStage) -> tuple[float, float]:
    return st._range  # type: ignore[attr-defined]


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


def _toml_key(k: str) -> str:
    return _toml(k)


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")  # pragma: no cover - TOML input holds nothing else


# ---------------------------------------------------------------------------
# parsing and validation


def load_design(path: str | Path) -> DesignSpec:
    """Read and validate a design file (one-line :class:`ChainError` naming file and key)."""
    label = str(path)
    text = read_text_file(Path(path), label, "design file")
    return parse_design(text, file=label)


def parse_design(text: str, file: str = "<string>") -> DesignSpec:
    """Validate design TOML text (see :func:`load_design`)."""
    return _Validator(file).spec(loads_toml(text, file))


class _Validator:
    def __init__(self, file: str):
        self.file = file

    def fail(self, where: str | None, msg: str) -> ChainError:
        return ChainError(msg, self.file, where)

    def spec(self, data: dict[str, Any]) -> DesignSpec:
        from kinsens.model.chain.validate import read_parameters
        from kinsens.model.expr import parse_expression
        from kinsens.model.tables import Checker

        for key in data:
            if key not in _TOP_KEYS:
                raise self.fail(key, f"unknown key (allowed: {', '.join(_TOP_KEYS)})")
        name = data.get("name", "design")
        if not isinstance(name, str) or not name.strip():
            raise self.fail("name", f"expected a non-empty string, got {type_name(name)}")
        desc = data.get("description", "")
        if not isinstance(desc, str):
            raise self.fail("description", f"expected a string, got {type_name(desc)}")
        stages_raw = data.get("stages")
        if stages_raw is None:
            raise self.fail("stages", "missing: a design file lists its stages as [[stages]] tables")
        if not isinstance(stages_raw, list) or not all(isinstance(s, dict) for s in stages_raw):
            raise self.fail("stages", f"expected an array of tables ([[stages]]), got {type_name(stages_raw)}")
        if not stages_raw:
            raise self.fail("stages", "empty: at least one stage is needed")
        if len(stages_raw) > MAX_STAGES:
            raise self.fail("stages", f"{len(stages_raw)} stages: at most {MAX_STAGES}")
        names: list[str] = []
        for i, st in enumerate(stages_raw):
            at = f"stages[{i}]"
            for key in st:
                if key not in _STAGE_KEYS:
                    raise self.fail(f"{at}.{key}", f"unknown key (allowed in a design stage: {', '.join(_STAGE_KEYS)})")
            for key in _STAGE_REQUIRED:
                if key not in st:
                    raise self.fail(f"{at}.{key}", "missing required key")
            n = st["name"]
            if not isinstance(n, str):
                raise self.fail(f"{at}.name", f"expected a string, got {type_name(n)}")
            if n in names:
                raise self.fail(f"{at}.name", f"duplicate stage name {n!r} (also stages[{names.index(n)}])")
            names.append(n)
            joint = st["joint"]
            if joint == "revolute" and "axis_height" not in st:
                raise self.fail(f"{at}.axis_height", f"missing required key (stage {n}: a revolute stage gives the height of its axis)")
            if joint == "prismatic" and "axis_height" in st:
                raise self.fail(f"{at}.axis_height", f"only revolute stages have an axis height (stage {n} is prismatic)")
            for key in ("height", "axis_height"):
                if key in st and not isinstance(st[key], (str, int, float)) or isinstance(st.get(key), bool):
                    raise self.fail(f"{at}.{key}", f'expected a length like "40 mm" (stage {n}), got {type_name(st[key])}')
        tool = data.get("tool", {})
        if not isinstance(tool, dict):
            raise self.fail("tool", f"expected a table, got {type_name(tool)}")
        for key in tool:
            if key not in _TOOL_KEYS:
                raise self.fail(f"tool.{key}", f"unknown key (allowed: {', '.join(_TOOL_KEYS)})")
        if "origin" in tool:
            o = tool["origin"]
            if not isinstance(o, list) or len(o) != 3 or not all(isinstance(x, (str, int, float)) and not isinstance(x, bool) for x in o):
                raise self.fail("tool.origin", "expected an array of 3 lengths")
        scen = data.get("scenarios", {})
        if not isinstance(scen, dict):
            raise self.fail("scenarios", f"expected a table, got {type_name(scen)}")

        # parameters as chain files read them; then heights, which the chain only sees inside its origins
        read = read_parameters(Checker(self.file), data.get("parameters", {}))
        params = read.values
        dims = read.expression_dimensions()
        subs = read.substitutions()

        def length(text: Any, where: str, what: str) -> float:
            e = parse_expression(text, set(params), file=self.file, where=where, dimension="length", dimensions=dims)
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
        raw = {"parameters": data.get("parameters", {}), "tool": tool, "scenarios": scen}
        pre = DesignSpec(self.file, name, desc, tuple(
            DesignStage(n, st["joint"] if isinstance(st["joint"], str) else "?", str(st["variable"]), st,
                        _text(st["height"]), _text(st["axis_height"]) if "axis_height" in st else None, 0.0, 0.0, (0.0, 0.0, 1.0))
            for n, st in zip(names, stages_raw)
        ), tuple(scen), (), (), raw)
        chain = parse_chain(pre.chain_text(names), file=self.file)
        stages: list[DesignStage] = []
        for st, cst, (h, a) in zip(pre.stages, chain.stages, heights):
            ds = DesignStage(st.name, cst.joint, cst.variable, st.raw, st.height, st.axis_height, h, a, _stage_axis(st.raw["axis"]))
            object.__setattr__(ds, "_range", (float(cst.range[0]), float(cst.range[1])))
            stages.append(ds)

        fixed, above = self.search(data.get("search", {}), names)
        spec = DesignSpec(self.file, name, desc, tuple(stages), tuple(scen), fixed, above, raw, parameters=dict(chain.parameters))
        object.__setattr__(spec, "_tool", tool_xyz)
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

    def search(self, value: Any, names: list[str]) -> tuple[tuple[tuple[str, int], ...], tuple[tuple[str, str], ...]]:
        if not isinstance(value, dict):
            raise self.fail("search", f"expected a table, got {type_name(value)}")
        for key in value:
            if key not in _SEARCH_KEYS:
                raise self.fail(f"search.{key}", f"unknown key (allowed: {', '.join(_SEARCH_KEYS)})")
        known = ", ".join(names)
        fixed: list[tuple[str, int]] = []
        raw_fixed = value.get("fixed", {})
        if not isinstance(raw_fixed, dict):
            raise self.fail("search.fixed", f"expected a table stage = position, got {type_name(raw_fixed)}")
        taken: dict[int, str] = {}
        for n, p in raw_fixed.items():
            w = f"search.fixed.{n}"
            if n not in names:
                raise self.fail(w, f"unknown stage {n!r} (stages: {known})")
            if isinstance(p, bool) or not isinstance(p, int):
                raise self.fail(w, f"expected a position (an integer from 1 to {len(names)}), got {type_name(p)}")
            if not 1 <= p <= len(names):
                raise self.fail(w, f"position {p} out of range 1-{len(names)} (counted from the bottom, from 1)")
            if p in taken:
                raise self.fail(w, f"position {p} is already given to {taken[p]}")
            taken[p] = n
            fixed.append((n, p))
        above: list[tuple[str, str]] = []
        raw_above = value.get("above", [])
        if not isinstance(raw_above, list):
            raise self.fail("search.above", f"expected an array of [upper, lower] pairs, got {type_name(raw_above)}")
        for k, pair in enumerate(raw_above):
            w = f"search.above[{k}]"
            if not isinstance(pair, list) or len(pair) != 2 or not all(isinstance(x, str) for x in pair):
                raise self.fail(w, "expected a pair [upper, lower] of stage names")
            for x in pair:
                if x not in names:
                    raise self.fail(w, f"unknown stage {x!r} (stages: {known})")
            if pair[0] == pair[1]:
                raise self.fail(w, f"a stage cannot sit above itself ({pair[0]})")
            above.append((pair[0], pair[1]))
        return tuple(fixed), tuple(above)


def _stage_axis(raw: Sequence[Any]) -> tuple[float, float, float]:
    """Unit axis (floats) of a stage's ``axis`` as written (already validated by the chain parser)."""
    from kinsens.model.expr import parse_expression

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
    _ranked: tuple[Any, ...] = field(repr=False, default=())
    _group_of: Any = field(repr=False, default=None)
    _values: Any = field(repr=False, default=None)
    _orders: tuple[str, ...] = field(repr=False, default=())

    @property
    def certified(self) -> bool:
        """Whether every row is certified."""
        return all(r.certified for r in self.rows())

    def rows(self, scenario: str | None = None, top: int | None = None) -> Iterator[DesignRow]:
        """The rows, scenario by scenario in the order given, each in rank order (made one at a time)."""
        for s, name in enumerate(self.scenarios):
            if scenario is not None and name != scenario:
                continue
            for rank, idx in enumerate(self._ranked[s], 1):
                if top is not None and rank > top:
                    break
                g = self._group_of[idx]
                res = self._values(s, g)
                order = self._orders[idx]
                budget = {k: res[k] for k in _BUDGET if k in res} or None
                yield DesignRow(
                    name, rank, order, g + 1, res["sigma_r"], res["sigma_p"], res["bound_r"], res["bound_p"],
                    bool(res["certified"]), budget, res.get("stopped_by"),
                )


_BUDGET = ("budget_p", "budget_r", "budget_bound_p", "budget_bound_r", "budget_certified", "rss_p", "rss_r")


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


def default_output(file: str | Path) -> Path:
    """The default output: the design file's stem + ``.csv``, beside it."""
    return Path(file).with_suffix(".csv")


def design_columns(budgets: bool, units: tuple[str, str] = ("um", "mdeg")) -> tuple[str, ...]:
    """Output columns (the budget columns of the batch output when *budgets*)."""
    from kinsens.studies.batch import budget_columns, result_columns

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
    from kinsens.studies.batch import (
        Batch,
        Case,
        _case_key,
        _ChainSource,
        execute_cases,
        max_workers,
        partial_path,
    )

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

    sources: dict[str, _ChainSource] = {}
    texts = []
    for g, order in enumerate(reps):
        text = spec.chain_text(order)
        label = f"{spec.file} ({'>'.join(order)})"
        chain = parse_chain(text, file=label)
        sources[f"g{g}"] = _ChainSource(None, text, label, chain.content_hash())
        texts.append(text)
    cases = []
    for s, scen in enumerate(chosen):
        for g in range(len(reps)):
            index = s * len(reps) + g
            key = _case_key(sources[f"g{g}"].content_hash, scen, (), ())
            cases.append(Case(index, 0, f"g{g}", scen, (), (), {}, key, (), has_errors[scen]))
    batch = Batch(spec.file, (), cases, sources)
    partial = partial_path(out_path) if out_path is not None else None
    executed = execute_cases(
        batch, partial, workers=workers, scheduler=scheduler, resume=resume, progress=progress, whole_chains=True
    )
    results = executed.results
    ng = len(reps)

    def values(s: int, g: int) -> dict[str, Any]:
        return results[s * ng + g]

    main, other = OBJECTIVES[objective]
    ranked = []
    names = [">".join(o) for o in spec.orderings()]
    for s in range(len(chosen)):
        keys = [(values(s, g)[main], values(s, g)[other]) for g in range(ng)]
        ranked.append(tuple(sorted(range(len(names)), key=lambda i, keys=keys: (*keys[group_of[i]], names[i]))))
    result = DesignResult(
        spec, objective, chosen, len(group_of), ng, budgets, executed.computed, executed.resumed, executed.where,
        tuple(ranked), group_of, values, tuple(names),
    )
    if out_path is not None:
        from kinsens.core.fileio import write_atomic

        write_atomic(out_path, _writer(result, out_path.suffix.lower() == ".json"))
        assert partial is not None
        partial.unlink(missing_ok=True)
    return result


def _check_out(out_path: Path, spec: DesignSpec) -> None:
    import os

    from kinsens.core.fileio import check_output_path
    from kinsens.studies.batch import OUTPUT_SUFFIXES

    src = Path(spec.file)
    if out_path.is_file() and src.exists() and os.path.samefile(out_path, src):
        raise UsageError(f"--out {out_path} is the design file")
    check_output_path(out_path, OUTPUT_SUFFIXES, what="--out")  # the rule of every output


def _row_dict(row: DesignRow, columns: Sequence[str], units: tuple[str, str] = ("um", "mdeg")) -> dict[str, Any]:
    from kinsens.core.convert import to_mdeg, to_um

    vals: list[Any] = [
        row.scenario, row.rank, row.order, row.group, to_mdeg(row.sigma_r), to_um(row.sigma_p), to_mdeg(row.bound_r),
        to_um(row.bound_p), row.certified, row.stopped_by or "",
    ]
    assert columns[len(vals) - 1] == "stopped_by", columns  # the batch's result columns, in their order
    if len(columns) > len(vals):
        b = row.budget
        if b is None:
            vals.extend([None] * 7)
        else:
            vals.extend([to_um(b["budget_p"]), to_mdeg(b["budget_r"]), to_um(b["budget_bound_p"]), to_mdeg(b["budget_bound_r"]), bool(b["budget_certified"]), to_um(b["rss_p"]), to_mdeg(b["rss_r"])])
    return dict(zip(columns, vals))


def _writer(result: DesignResult, json_out: bool) -> Callable[[IO[bytes]], None]:
    from kinsens.studies.batch import csv_cell

    columns = design_columns(result.budgets)

    def write_json(fh: IO[bytes]) -> None:
        head = json.dumps(
            {"file": result.spec.file, "objective": result.objective, "orderings": result.orderings, "groups": result.groups, "columns": list(columns), "rows": []},
            indent=2,
        )
        fh.write(head[: -len("[]\n}")].encode("utf-8") + b"[\n")
        for k, row in enumerate(result.rows()):
            d = {c: (None if isinstance(v, float) and not math.isfinite(v) else v) for c, v in _row_dict(row, columns).items()}
            text = json.dumps(d, indent=2, allow_nan=False)
            fh.write((",\n" if k else "").encode("utf-8") + textwrap.indent(text, "    ").encode("utf-8"))
        fh.write(b"\n  ]\n}\n")

    def write_csv(fh: IO[bytes]) -> None:
        text = io.TextIOWrapper(fh, encoding="utf-8", newline="", write_through=False)
        try:
            w = csv.writer(text, lineterminator="\n")
            w.writerow(columns)
            for row in result.rows():
                d = _row_dict(row, columns)
                w.writerow([csv_cell(d[c]) for c in columns])
            text.flush()
        finally:
            text.detach()

    return write_json if json_out else write_csv
