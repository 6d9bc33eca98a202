"""Chain specifications: a stack of stages declared as a D-H table or as a stack in TOML.

:func:`load_chain` reads and validates a whole chain file into a frozen
:class:`Chain` of :class:`Stage` records.  Nothing downstream re-validates:
every name that reaches generated source has been checked here to be a plain
identifier, every expression parsed by :mod:`kinsens.model.expr`, every quantity
converted to SI by :mod:`kinsens.model.units`.

The file format is documented in docs/chain-files.md; the one form it is read into in docs/model.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import sympy

from kinsens.core.errors import ChainError, UsageError
from kinsens.core.fileio import read_input
from kinsens.model.expr import ANGLE, LENGTH, is_identifier, parse_expression, symbol
from kinsens.model.transforms import IDENTITY4, rpy_matrix, simp, translation
from kinsens.model.units import parse_any_quantity, parse_quantity

__all__ = [
    "Stage",
    "Chain",
    "load_chain",
    "parse_chain",
    "builtin_chains",
    "builtin_path",
    "builtin_name",
    "stage_path",
    "BUILTIN_FILES",
    "module_name",
    "chain_from_rows",
    "read_text_file",
    "loads_toml",
    "type_name",
    "ERROR_KEYS",
    "error_slots",
    "load_dh_rows",
]

Joint = Literal["prismatic", "revolute"]
Convention = Literal["standard", "modified", "stack"]

#: Built-in chain name -> file name in ``kinsens/chains``.
BUILTIN_FILES: Mapping[str, str] = MappingProxyType(
    {
        "PPPP-Rt-Rz": "pppp_rt_rz.toml",
        "PPPP-Rz-Rt": "pppp_rz_rt.toml",
        "PPP-Rz-P-Rt": "ppp_rz_p_rt.toml",
    }
)

MAX_STAGES = 64  # long chains with general twists are refused by derive() by expression size
MAX_FILE_BYTES = 1 << 20
#: Largest magnitude (SI: metres, radians) of a parameter, a travel end, a
#: repeatability or a D-H entry evaluated over the travel: beyond it the
#: numerics (squares of Jacobian entries) overflow.
MAX_MAGNITUDE = 1e6
#: Smallest norm of a joint axis as written (before it is normalized).
MIN_AXIS_NORM = 1e-12
_CHAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}\Z")
_SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")
_TOP_KEYS = {"name", "description", "convention", "base_rotation", "parameters", "stages", "scenarios", "tool", "base"}
_STAGE_KEYS = ("name", "joint", "variable", "a", "alpha", "d", "theta", "range", "repeatability")
_OPTIONAL_STAGE_KEYS = ("errors", "error_pivot")
#: Error components of a stage's ``errors`` table, in their canonical order: translations
#: along and rotations about the x, y, z axes of the stage's joint frame.
ERROR_KEYS = ("dx", "dy", "dz", "rx", "ry", "rz")


def error_slots(joint: str, axis: str | None = "z") -> tuple[str, ...]:
    """The error components of a stage of kind *joint*, in the kernel's column order.

    ``"repeatability"`` (the error along or about the joint's own axis: the
    stage's column of ``J``) first, then the components of :data:`ERROR_KEYS`
    in their order, without the one along (prismatic) or about (revolute) the
    coordinate axis *axis* of the stage's frame that the joint axis points
    along (``dz`` of a prismatic D-H stage, ``rx`` of a stack stage turning
    about its frame's x).  For an oblique joint axis (*axis* None) all six
    follow the repeatability: none of them is the repeatability.
    """
    if axis is None:
        return ("repeatability", *ERROR_KEYS)
    own = ("d" if joint == "prismatic" else "r") + axis
    return ("repeatability", *(k for k in ERROR_KEYS if k != own))


_STACK_KEYS = ("name", "joint", "variable", "origin", "rpy", "axis", "range", "repeatability", "errors", "error_pivot")
_STACK_OPTIONAL = ("origin", "rpy", "errors", "error_pivot")
_PLACEMENT_KEYS = ("origin", "rpy")
_DH_KEYS = ("a", "alpha", "d", "theta")


_ZERO3 = (sympy.Integer(0), sympy.Integer(0), sympy.Integer(0))


@dataclass(frozen=True)
class Stage:
    """One stage of the one kinematic form, base to tool.

    The stage's frame is ``F_i = F_{i-1} placement Motion(axis, motion)``
    (``F_{-1}`` the chain's base frame), with ``Motion`` a translation
    ``axis * motion`` (prismatic) or the rotation by ``motion`` about ``axis``
    (revolute).  Its error motions act in ``F_i``.  Every reader (D-H rows,
    stacks, URDF) fills these fields; nothing downstream knows how the file
    described the stage.

    Attributes
    ----------
    name : str
        Stage name (an identifier), e.g. ``"tilt"``.
    joint : {"prismatic", "revolute"}
        Joint kind.
    variable : str
        Joint variable name (an identifier), e.g. ``"theta_t"``.
    placement : sympy.ImmutableMatrix
        Exact 4 x 4 transform from the frame below (the previous stage's frame,
        or the base frame) to this stage's frame before its motion, SI, in
        real symbols of the chain's parameters.
    axis : tuple of sympy.Expr
        Exact unit joint axis in the placed frame (3 components).
    motion : sympy.Expr
        The joint's displacement (m) or angle (rad) along or about *axis*, in
        the stage's variable and the parameters (``q``, ``q + pi/2``, ``q/40``).
    range : tuple of float
        ``(low, high)`` travel of the variable, SI (metres or radians).
    repeatability : float
        Half-width of the stage's error along or about its axis, per unit of
        its variable's rate (SI).
    errors : tuple of (str, float)
        The other error components given in the stage's ``errors`` table, as
        ``(key, half-width)`` pairs in the order of :data:`ERROR_KEYS` (SI:
        metres for ``dx dy dz``, radians for ``rx ry rz``), in the stage's frame.
    error_pivot : tuple of sympy.Expr
        The point of the stage's frame (m) about which its angular error
        motions ``rx ry rz`` turn everything above it: the error transform is
        ``Trans(p) E Trans(-p)``.  The frame's origin by default.
    """

    name: str
    joint: Joint
    variable: str
    placement: sympy.ImmutableMatrix
    axis: tuple[sympy.Expr, sympy.Expr, sympy.Expr]
    motion: sympy.Expr
    range: tuple[float, float]
    repeatability: float
    errors: tuple[tuple[str, float], ...] = ()
    error_pivot: tuple[sympy.Expr, sympy.Expr, sympy.Expr] = _ZERO3

    @property
    def error_axis(self) -> str | None:
        """The coordinate axis (``"x"``, ``"y"``, ``"z"``) of the stage's frame along its joint axis, or None if oblique."""
        nonzero = [k for k, c in enumerate(self.axis) if c != 0]
        if len(nonzero) == 1 and abs(self.axis[nonzero[0]]) == 1:
            return "xyz"[nonzero[0]]
        return None

    @property
    def error_slots(self) -> tuple[str, ...]:
        """The stage's error components in the kernel's column order (:func:`error_slots`)."""
        return error_slots(self.joint, self.error_axis)

    @property
    def rate(self) -> sympy.Expr:
        """``d motion / d variable``: the joint's rate (1 for most stages)."""
        return sympy.diff(self.motion, self.symbol)

    @property
    def error_components(self) -> tuple[tuple[str, float], ...]:
        """``(component, half-width)`` of this stage: ``("repeatability", r)`` first, then :attr:`errors`."""
        return (("repeatability", self.repeatability), *self.errors)

    @property
    def symbol(self) -> sympy.Symbol:
        """The sympy symbol of the joint variable."""
        return symbol(self.variable)

    @property
    def dimension(self) -> Literal["length", "angle"]:
        """Dimension of the variable: ``"length"`` (prismatic) or ``"angle"``."""
        return "length" if self.joint == "prismatic" else "angle"


@dataclass(frozen=True)
class Chain:
    """A validated serial chain of stages.

    Attributes
    ----------
    name : str
        Chain name, e.g. ``"PPPP-Rt-Rz"``.
    stages : tuple of Stage
        Base to tool.
    parameters : Mapping[str, float]
        Geometry parameters in metres.
    scenarios : Mapping[str, tuple of str]
        Scenario name -> names of the stages that move.
    convention : {"standard", "modified", "stack"}
        How the file described the stages (D-H rows of a convention, or a
        stack); provenance only: every computation reads the one form.
    base_rotation : tuple of tuple of float
        3x3 rotation from the model frame to the user's base frame (a D-H
        chain's ``base_rotation``; applied by ``derive --base``).
    description : str
        Free text.
    source : str or None
        The file the chain was read from (``None`` when built in memory).
    base_transform : sympy.ImmutableMatrix
        4 x 4 exact pose of the frame the first stage is placed in, in the
        model frame (``[base]``); identity by default.
    tool_transform : sympy.ImmutableMatrix
        4 x 4 exact pose of the tool frame in the last stage's frame (``[tool]``;
        for standard D-H rows the last row's ``Tx(a) Rx(alpha)`` too).
    parameter_exact : Mapping[str, sympy.Expr]
        Exact SI values of the parameters (``"25 mm"`` -> 1/40).
    parameter_dimensions : Mapping[str, str]
        ``"length"``, ``"angle"`` or ``"number"`` per parameter.
    layout : {"dh", "stack"}
        How the file described the chain.
    """

    name: str
    stages: tuple[Stage, ...]
    parameters: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    scenarios: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: MappingProxyType({}))
    convention: Convention = "standard"
    base_rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    description: str = ""
    source: str | None = None
    base_transform: sympy.ImmutableMatrix = IDENTITY4
    tool_transform: sympy.ImmutableMatrix = IDENTITY4
    parameter_exact: Mapping[str, sympy.Expr] = field(default_factory=lambda: MappingProxyType({}))
    parameter_dimensions: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    layout: Literal["dh", "stack"] = "dh"

    def __hash__(self) -> int:
        return hash(
            (
                self.name,
                self.stages,
                tuple(self.parameters.items()),
                tuple(self.scenarios.items()),
                self.convention,
                self.base_rotation,
                self.description,
                self.source,
                self.base_transform,
                self.tool_transform,
                self.layout,
            )
        )

    def exact_parameter(self, name: str) -> sympy.Expr:
        """Exact SI value of parameter *name* (the decimal of its double when none was recorded)."""
        if name in self.parameter_exact:
            return self.parameter_exact[name]
        return sympy.Rational(repr(float(self.parameters[name])))

    def exact_values(self) -> dict[sympy.Symbol, sympy.Expr]:
        """Every parameter's symbol -> its exact SI value (:meth:`exact_parameter`), for substitutions."""
        return {symbol(k): self.exact_parameter(k) for k in self.parameters}

    # ---- lookups -------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of stages."""
        return len(self.stages)

    @property
    def variables(self) -> tuple[str, ...]:
        """Joint variable names, in stage order."""
        return tuple(s.variable for s in self.stages)

    @property
    def stage_names(self) -> tuple[str, ...]:
        """Stage names, in stage order."""
        return tuple(s.name for s in self.stages)

    @property
    def symbols(self) -> tuple[sympy.Symbol, ...]:
        """Joint variable symbols, in stage order."""
        return tuple(s.symbol for s in self.stages)

    @property
    def parameter_symbols(self) -> tuple[sympy.Symbol, ...]:
        """Parameter symbols, in the order of :attr:`parameters`."""
        return tuple(symbol(p) for p in self.parameters)

    @property
    def repeatabilities(self) -> tuple[float, ...]:
        """Repeatability of every stage, SI."""
        return tuple(s.repeatability for s in self.stages)

    @property
    def ranges(self) -> tuple[tuple[float, float], ...]:
        """Travel ``(low, high)`` of every stage, SI."""
        return tuple(s.range for s in self.stages)

    @property
    def module_name(self) -> str:
        """Python module name of this chain's generated kernel."""
        return module_name(self.name)

    def stage_index(self, name: str) -> int:
        """Index of the stage called *name*; :class:`UsageError` if unknown."""
        for i, s in enumerate(self.stages):
            if s.name == name:
                return i
        raise UsageError(f"unknown stage {name!r} in chain {self.name} (known: {', '.join(self.stage_names)})")

    def resolve_active(self, active: str | Iterable[str] | None = None) -> tuple[str, ...]:
        """The names of the stages that move.

        Parameters
        ----------
        active : None, str or iterable of str
            None for every stage, a scenario name, or stage names.

        Returns
        -------
        tuple of str
            Active stage names in stage order.

        Raises
        ------
        UsageError
            For an unknown scenario or stage name (the message lists the known ones).
        """
        if active is None:
            return self.stage_names
        if isinstance(active, str):
            if active not in self.scenarios:
                known = ", ".join(self.scenarios) or "none"
                raise UsageError(f"unknown scenario {active!r} for chain {self.name} (known: {known})")
            names = set(self.scenarios[active])
        else:
            names = set()
            for item in active:
                if not isinstance(item, str):
                    raise UsageError(f"stage names must be strings, got {item!r}")
                self.stage_index(item)
                names.add(item)
        return tuple(s.name for s in self.stages if s.name in names)

    @property
    def error_components(self) -> tuple[tuple[str, str], ...]:
        """``(stage, component)`` of every error component, the columns of the error Jacobian.

        Stages in chain order; within a stage ``"repeatability"`` first, then
        those of ``"dx", "dy", "dz", "rx", "ry", "rz"`` given in its ``errors``
        table, in that order.  Every stage's components are listed whatever
        the scenario.
        """
        return tuple((s.name, comp) for s in self.stages for comp, _ in s.error_components)

    @property
    def has_errors(self) -> bool:
        """Whether any stage has an ``errors`` table (components beyond its repeatability)."""
        return any(s.errors for s in self.stages)

    def error_half_widths(self, active: str | Iterable[str] | None = None) -> tuple[float, ...]:
        """Half-width of every error component (order of :attr:`error_components`), SI; 0 for locked stages."""
        names = set(self.resolve_active(active))
        return tuple(h if s.name in names else 0.0 for s in self.stages for _, h in s.error_components)

    @property
    def error_width(self) -> int:
        """Number of columns of the generated error-Jacobian kernel: the error slots of every stage."""
        return sum(len(st.error_slots) for st in self.stages)

    def error_columns(self) -> tuple[int, ...]:
        """Index of every error component among the columns of the generated error-Jacobian kernel.

        The kernel has, per stage in order, the columns of :attr:`Stage.error_slots`
        (six, or seven for an oblique axis).
        """
        out = []
        start = 0
        for st in self.stages:
            slots = st.error_slots
            out.extend(start + slots.index(comp) for comp, _ in st.error_components)
            start += len(slots)
        return tuple(out)

    def rho(self, active: str | Iterable[str] | None = None) -> tuple[float, ...]:
        """Error half-widths per stage, SI, with 0 for locked stages."""
        names = set(self.resolve_active(active))
        return tuple(s.repeatability if s.name in names else 0.0 for s in self.stages)

    # ---- derived chains -------------------------------------------------
    def with_parameters(self, values: Mapping[str, float]) -> Chain:
        """A copy with some parameter values (SI) replaced."""
        params = dict(self.parameters)
        for key, value in values.items():
            if key not in params:
                raise UsageError(f"unknown parameter {key!r} of chain {self.name} (known: {', '.join(params)})")
            if not (math.isfinite(value) and abs(value) <= MAX_MAGNITUDE):
                raise UsageError(f"parameter {key!r} must be finite and at most {MAX_MAGNITUDE:g} m in magnitude")
            params[key] = float(value)
        problem = numeric_problem(self.stages, params)
        if problem:
            raise UsageError(f"chain {self.name} with {key_values(values)}: {problem[0]}: {problem[1]}")
        exact = dict(self.parameter_exact)
        exact.update({k: sympy.Rational(repr(float(v))) for k, v in values.items()})
        return dataclasses.replace(self, parameters=MappingProxyType(params), parameter_exact=MappingProxyType(exact))

    def with_repeatabilities(self, values: Mapping[str, float]) -> Chain:
        """A copy with the repeatabilities (SI) of some stages replaced."""
        stages = list(self.stages)
        for key, value in values.items():
            i = self.stage_index(key)
            if not (math.isfinite(value) and 0 < value <= MAX_MAGNITUDE):
                raise UsageError(f"repeatability of stage {key!r} must be finite, positive and at most {MAX_MAGNITUDE:g}")
            stages[i] = dataclasses.replace(stages[i], repeatability=float(value))
        return dataclasses.replace(self, stages=tuple(stages))

    def with_errors(self, values: Mapping[str, float]) -> Chain:
        """A copy with error half-widths (SI) set, keys ``"stage.component"`` (``"tilt.rx"``).

        A component may be ``repeatability`` or one of the stage's five other
        components of ``dx dy dz rx ry rz`` (a value of 0 removes it from the
        stage's ``errors``).
        """
        stages = list(self.stages)
        for key, value in values.items():
            stage_name, dot, comp = str(key).partition(".")
            if not dot:
                raise UsageError(f"error key {key!r} must be \"stage.component\" (e.g. \"tilt.rx\")")
            i = self.stage_index(stage_name)
            st = stages[i]
            slots = st.error_slots
            if comp not in slots:
                raise UsageError(
                    f"error key {key!r}: unknown component {comp!r} of the {st.joint} stage {stage_name!r} "
                    f"(allowed: {', '.join(slots)})"
                )
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                    and 0 <= value <= MAX_MAGNITUDE):
                raise UsageError(f"error {key!r} must be a finite half-width >= 0 and at most {MAX_MAGNITUDE:g}, got {value!r}")
            if comp == "repeatability":
                if not value > 0:
                    raise UsageError(f"error {key!r}: a repeatability must be positive")
                stages[i] = dataclasses.replace(st, repeatability=float(value))
                continue
            given = dict(st.errors)
            if value > 0:
                given[comp] = float(value)
            else:
                given.pop(comp, None)
            stages[i] = dataclasses.replace(st, errors=tuple((k, given[k]) for k in ERROR_KEYS if k in given))
        return dataclasses.replace(self, stages=tuple(stages))

    # ---- identity -----------------------------------------------------------
    def structure_key(self) -> tuple[Any, ...]:
        """The hashable key of everything that determines the kinematics' form: the one key of every cache.

        The name, the parameter names, ``base_rotation``, the base and tool
        transforms and every stage's joint, variable, placement, axis, motion
        and error pivot; no values (parameter values, travels, half-widths).
        """
        return (
            self.name,
            self.base_rotation,
            tuple(self.parameters),
            tuple((st.name, st.joint, st.variable, st.placement, st.axis, st.motion, st.error_pivot) for st in self.stages),
            self.base_transform,
            self.tool_transform,
        )

    def structure(self) -> dict[str, Any]:
        """Canonical content that determines the kinematics' form (no values), as JSON data.

        Parameter values, travels, repeatabilities, scenarios and the
        description are excluded: they are inputs of a generated kernel.
        """
        return json.loads(_structure_text(self.structure_key()))

    def canonical(self) -> dict[str, Any]:
        """Canonical content of the whole chain (structure plus values)."""
        data = self.structure()
        data["parameter_values"] = {k: repr(float(v)) for k, v in self.parameters.items()}
        data["ranges"] = [[repr(lo), repr(hi)] for lo, hi in self.ranges]
        data["repeatabilities"] = [repr(r) for r in self.repeatabilities]
        if self.has_errors:  # absent otherwise, so chains without errors keep their hashes
            data["errors"] = [{k: repr(v) for k, v in s.errors} for s in self.stages]
        data["scenarios"] = {k: list(v) for k, v in self.scenarios.items()}
        return data

    def structure_hash(self) -> str:
        """sha256 hex digest of :meth:`structure`."""
        return _digest(self.structure())

    def content_hash(self) -> str:
        """sha256 hex digest of :meth:`canonical`."""
        return _digest(self.canonical())


@lru_cache(maxsize=512)
def _structure_text(key: tuple[Any, ...]) -> str:
    """JSON text of :meth:`Chain.structure` (cached: chains swept over values share it)."""
    name, base_rotation, parameters, stages, base, tool = key
    data = {
        "name": name,
        "form": "stages",
        "base_rotation": [[repr(float(x)) for x in row] for row in base_rotation],
        "parameters": list(parameters),
        "base": sympy.srepr(base),
        "tool": sympy.srepr(tool),
        "stages": [
            {
                "name": sname,
                "joint": joint,
                "variable": variable,
                "placement": sympy.srepr(placement),
                "axis": [sympy.srepr(c) for c in axis],
                "motion": sympy.srepr(motion),
                "error_pivot": [sympy.srepr(c) for c in pivot],
            }
            for sname, joint, variable, placement, axis, motion, pivot in stages
        ],
    }
    return json.dumps(data, sort_keys=True)


def _digest(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def module_name(chain_name: str) -> str:
    """Python module name for a chain name: ``"PPPP-Rt-Rz"`` -> ``"pppp_rt_rz"``."""
    base = re.sub(r"[^0-9a-z]+", "_", chain_name.lower()).strip("_") or "chain"
    if base[0].isdigit():
        base = "chain_" + base
    return base


# ---------------------------------------------------------------------------
# loading


def builtin_path(name: str) -> Path:
    """Path of a built-in chain file, by chain name."""
    ref = resources.files("kinsens") / "chains" / BUILTIN_FILES[name]
    return Path(str(ref))


def builtin_name(name: str) -> str | None:
    """The built-in chain called *name* in any letter case (``"pppp-rt-rz"`` -> ``"PPPP-Rt-Rz"``), else None."""
    for known in BUILTIN_FILES:
        if known.lower() == name.lower():
            return known
    return None


def builtin_chains() -> tuple[str, ...]:
    """Names of the built-in chains."""
    return tuple(BUILTIN_FILES)


def load_chain(name_or_path: str | Path) -> Chain:
    """Load and validate a chain.

    Parameters
    ----------
    name_or_path : str or Path
        A built-in chain name (``"PPPP-Rt-Rz"``, ``"PPPP-Rz-Rt"``,
        ``"PPP-Rz-P-Rt"``, in any letter case) or the path of a TOML chain
        file (a file of that name in the current folder wins over a built-in
        name spelled in another letter case).

    Returns
    -------
    Chain
        The validated chain.

    Raises
    ------
    ChainError
        If the file cannot be read or anything in it is invalid; the message
        names the file, the place (e.g. ``stages[3] (tilt).repeatability``,
        indices counted from 0) and what is wrong.
    """
    builtin = builtin_name(name_or_path) if isinstance(name_or_path, str) else None
    if builtin is not None and (builtin == name_or_path or not Path(name_or_path).is_file()):
        path = builtin_path(builtin)
        label = str(path)
    else:
        path = Path(name_or_path)
        label = str(name_or_path)
    text = read_text_file(path, label, "chain file", f"built-in chains: {', '.join(BUILTIN_FILES)}")
    return parse_chain(text, file=label)


def load_dh_rows(chain: Chain) -> tuple[str, tuple[tuple[sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr], ...]]:
    """The convention and the ``(a, alpha, d, theta)`` rows of a D-H chain's file, as its reader read them.

    For the paper study only, which compares a built-in chain with the paper's
    printed table; every computation reads the one form instead.  *chain* must
    have been loaded from a D-H file (a built-in, or a path in ``chain.source``).
    """
    if chain.layout != "dh" or not chain.source:
        raise UsageError(f"chain {chain.name} was not read from a D-H chain file")
    text = read_text_file(Path(chain.source), chain.source, "chain file")
    validator = _Validator(chain.source)
    validator.chain(loads_toml(text, chain.source))
    return validator.convention, tuple(tuple(row[2:]) for row in validator.rows)


def read_text_file(path: Path, label: str, kind: str, hint: str = "") -> str:
    """Read a small UTF-8 input file, every failure a one-line :class:`ChainError`.

    Parameters
    ----------
    path : Path
        The file.
    label : str
        How the file is named in messages.
    kind : str
        What the file is ("chain file", "batch file").
    hint : str, optional
        Added to the message of a missing file.
    """
    raw = read_input(path, label, kind, MAX_FILE_BYTES, hint)  # a FIFO or a device is refused, never opened blocking
    if raw.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark, as some editors write
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ChainError(f"file is not UTF-8 text (byte {exc.start})", label) from None


def loads_toml(text: str, file: str) -> dict[str, Any]:
    """Parse TOML text; every failure (syntax, nesting, huge integers) a one-line :class:`ChainError`."""
    if text.startswith("\ufeff"):  # a byte-order mark is not TOML, but editors write it
        text = text[1:]
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ChainError(f"invalid TOML ({exc})", file) from None
    except RecursionError:
        raise ChainError("invalid TOML (nested too deeply)", file) from None
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise ChainError(f"invalid TOML ({' '.join(str(exc).split())[:120]})", file) from None


def parse_chain(text: str, file: str = "<string>") -> Chain:
    """Parse and validate chain TOML text (see :func:`load_chain`)."""
    return _Validator(file).chain(loads_toml(text, file))


class _Validator:
    """Validates the parsed TOML of one chain file."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, where: str | None, msg: str) -> ChainError:
        return ChainError(msg, self.file, where)

    def expect(self, value: Any, kind: type | tuple[type, ...], where: str, what: str) -> Any:
        if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
            raise self.fail(where, f"expected {what}, got a boolean")
        if not isinstance(value, kind):
            raise self.fail(where, f"expected {what}, got {type_name(value)}")
        return value

    def chain(self, data: dict[str, Any]) -> Chain:
        if not data:
            raise self.fail(None, "empty chain file (expected name, parameters and stages)")
        for key in data:
            if key not in _TOP_KEYS:
                raise self.fail(key, f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
        if "name" not in data:
            raise self.fail("name", "missing required key")
        name = self.expect(data["name"], str, "name", "a string")
        if not _CHAIN_NAME.match(name):
            raise self.fail("name", "must be 1-64 characters of letters, digits and _ . + - starting with a letter or digit")
        description = self.expect(data.get("description", ""), str, "description", "a string")
        convention = self.expect(data.get("convention", "standard"), str, "convention", "a string")
        if convention not in ("standard", "modified", "stack"):
            raise self.fail("convention", f'must be "standard", "modified" or "stack", got {convention!r}')
        if convention == "stack" and "base_rotation" in data:
            raise self.fail("base_rotation", "a stack chain's frame 0 is its base frame: place the first stage with its origin and rpy, or give [base]")
        if "base_rotation" in data and "base" in data:
            raise self.fail("base", "give either [base] or base_rotation, not both")
        base_rotation = self.rotation(data.get("base_rotation"))
        parameters, exact, pdims = self.parameters(data.get("parameters", {}))
        if "stages" not in data:
            raise self.fail("stages", "missing required key")
        raw_stages = self.expect(data["stages"], list, "stages", "an array of tables ([[stages]])")
        if not raw_stages:
            raise self.fail("stages", "a chain needs at least one stage")
        if len(raw_stages) > MAX_STAGES:
            raise self.fail("stages", f"more than {MAX_STAGES} stages")
        names: set[str] = set()
        variables: set[str] = set()
        rows: list[tuple[Any, ...]] = []
        stages: list[Stage] = []
        for i, raw in enumerate(raw_stages):
            if convention == "stack":
                stage = self.stack_stage(raw, i, parameters, pdims, exact)
            else:
                stage, row = self.stage(raw, i, parameters, pdims, exact)
                rows.append(row)
            if stage.name in names:
                raise self.fail(f"{stage_path(i, stage.name)}.name", f"duplicate stage name {stage.name!r}")
            if stage.variable in variables:
                raise self.fail(f"{stage_path(i, stage.name)}.variable", f"duplicate variable name {stage.variable!r}")
            names.add(stage.name)
            variables.add(stage.variable)
            stages.append(stage)
        tool = self.placement(data.get("tool"), "tool", parameters, pdims, exact) if "tool" in data else IDENTITY4
        base = self.placement(data.get("base"), "base", parameters, pdims, exact) if "base" in data else IDENTITY4
        self.rows, self.convention = rows, convention
        if rows:
            problem = dh_numeric_problem(stages, rows, parameters)
            if problem:
                raise self.fail(*problem)
            stages, tool = self.read_rows(stages, rows, convention, tool)
        scenarios = self.scenarios(data.get("scenarios", {}), [s.name for s in stages])
        # D-H rows were checked entry by entry above (their messages name the D-H keys)
        problem = None if rows else numeric_problem(stages, parameters)
        if problem:
            raise self.fail(*problem)
        for where, matrix in (("base", base), ("tool", tool)):
            problem = _transform_problem(matrix, exact)
            if problem:
                raise self.fail(where, problem)
        return Chain(
            name=name,
            stages=tuple(stages),
            parameters=MappingProxyType(parameters),
            scenarios=MappingProxyType(scenarios),
            convention=convention,  # type: ignore[arg-type]
            base_rotation=base_rotation,
            description=description,
            source=self.file,
            base_transform=base,
            tool_transform=tool,
            parameter_exact=MappingProxyType(exact),
            parameter_dimensions=MappingProxyType(pdims),
            layout="dh" if rows else "stack",
        )

    # ---- stacks, tool and base ---------------------------------------------
    def vector(
        self, value: Any, where: str, dimension: str, allowed: set[str], pdims: Mapping[str, str]
    ) -> tuple[sympy.Expr, ...]:
        """Three expressions of one dimension (origin: lengths, rpy: angles)."""
        items = self.expect(value, list, where, f"an array of 3 {dimension}s")
        if len(items) != 3:
            raise self.fail(where, f"must hold 3 {dimension}s, got {len(items)}")
        dims = _name_dims(pdims)
        return tuple(
            parse_expression(x, allowed, file=self.file, where=f"{where}[{k}]", dimension=dimension, dimensions=dims)
            for k, x in enumerate(items)
        )

    def check_values(self, where: str, origin: Sequence[sympy.Expr], rpy: Sequence[sympy.Expr], exact: Mapping[str, sympy.Expr]) -> None:
        """Every entry of an ``origin`` and an ``rpy`` finite and in range at the parameter values."""
        for key, values in (("origin", origin), ("rpy", rpy)):
            for k, e in enumerate(values):
                problem = _value_problem(e, exact)
                if problem:
                    raise self.fail(f"{where}.{key}[{k}]", problem)

    def placement(
        self,
        value: Any,
        where: str,
        parameters: Mapping[str, float],
        pdims: Mapping[str, str],
        exact: Mapping[str, sympy.Expr],
    ) -> sympy.ImmutableMatrix:
        """``[tool]`` or ``[base]``: ``Trans(origin) * RPY(rpy)`` as an exact 4 x 4 matrix."""
        table = self.expect(value, dict, where, "a table with origin and rpy")
        for key in table:
            if key not in _PLACEMENT_KEYS:
                raise self.fail(f"{where}.{key}", f"unknown key (allowed: {', '.join(_PLACEMENT_KEYS)})")
        allowed = set(parameters)
        origin = self.vector(table.get("origin", [0, 0, 0]), f"{where}.origin", "length", allowed, pdims)
        rpy = self.vector(table.get("rpy", [0, 0, 0]), f"{where}.rpy", "angle", allowed, pdims)
        self.check_values(where, origin, rpy, exact)
        return sympy.ImmutableMatrix((translation(origin) * rpy_matrix(rpy)).applyfunc(simp))

    def stack_stage(
        self,
        raw: Any,
        i: int,
        parameters: Mapping[str, float],
        pdims: Mapping[str, str],
        exact: Mapping[str, sympy.Expr],
    ) -> Stage:
        """One stage of a stack chain, read into the one form: placement ``Trans(origin) RPY(rpy)``, axis, motion ``q``."""
        at = f"stages[{i}]"
        raw = self.expect(raw, dict, at, "a table")
        for key in raw:
            if key not in _STACK_KEYS:
                raise self.fail(f"{at}.{key}", f"unknown key (allowed in a stack stage: {', '.join(_STACK_KEYS)})")
        for key in _STACK_KEYS:
            if key not in raw and key not in _STACK_OPTIONAL:
                raise self.fail(f"{at}.{key}", "missing required key")
        name, joint, variable = self.identity(raw, at, parameters)
        origin = self.vector(raw.get("origin", [0, 0, 0]), f"{at}.origin", "length", set(parameters), pdims)
        rpy = self.vector(raw.get("rpy", [0, 0, 0]), f"{at}.rpy", "angle", set(parameters), pdims)
        self.check_values(at, origin, rpy, exact)
        axis = self.axis(raw["axis"], f"{at}.axis", parameters, pdims, exact)
        lo, hi, rep = self.travel(raw, at, joint)
        placement = sympy.ImmutableMatrix((translation(origin) * rpy_matrix(rpy)).applyfunc(simp))
        var = symbol(variable)
        stage = Stage(
            name=name, joint=joint, variable=variable, placement=placement, axis=axis, motion=var,  # type: ignore[arg-type]
            range=(lo, hi), repeatability=rep,
        )
        errors = self.errors(raw.get("errors"), at, name, joint, stage.error_axis)
        pivot = self.pivot(raw.get("error_pivot"), at, parameters, pdims, exact)
        return dataclasses.replace(stage, errors=errors, error_pivot=pivot)

    def pivot(
        self, value: Any, at: str, parameters: Mapping[str, float], pdims: Mapping[str, str], exact: Mapping[str, sympy.Expr]
    ) -> tuple[sympy.Expr, sympy.Expr, sympy.Expr]:
        """A stage's ``error_pivot``: three lengths (quantities or parameters), the origin when absent."""
        if value is None:
            return _ZERO3
        where = f"{at}.error_pivot"
        point = self.vector(value, where, "length", set(parameters), pdims)
        for k, e in enumerate(point):
            problem = _value_problem(e, exact)
            if problem:
                raise self.fail(f"{where}[{k}]", problem)
        return tuple(simp(e) for e in point)  # type: ignore[return-value]

    def axis(
        self,
        value: Any,
        where: str,
        parameters: Mapping[str, float] | None = None,
        pdims: Mapping[str, str] | None = None,
        exact: Mapping[str, sympy.Expr] | None = None,
    ) -> tuple[sympy.Expr, sympy.Expr, sympy.Expr]:
        """A joint axis: 3 pure numbers (numbers, expressions, dimensionless parameters), normalized exactly."""
        items = self.expect(value, list, where, "an array of 3 numbers")
        if len(items) != 3:
            raise self.fail(where, f"must hold 3 numbers, got {len(items)}")
        allowed = {k for k, d in (pdims or {}).items() if d == "number"}
        dims = _name_dims(pdims or {})
        env = {symbol(k): v for k, v in (exact or {}).items()}
        comps = []
        for k, x in enumerate(items):
            if not isinstance(x, str):
                self.expect(x, (int, float), f"{where}[{k}]", "a number")
            e = parse_expression(x, allowed, file=self.file, where=f"{where}[{k}]", dimension="number", dimensions=dims)
            value_k = _finite_real(e.xreplace(env))
            if value_k is None:
                raise self.fail(f"{where}[{k}]", "not a finite real number with the parameter values")
            if abs(value_k) > MAX_MAGNITUDE:
                raise self.fail(f"{where}[{k}]", f"magnitude larger than {MAX_MAGNITUDE:g}")
            comps.append(e)
        norm2 = sympy.expand(sum(c * c for c in comps))
        size = _finite_real(norm2.xreplace(env))
        if norm2 == 0 or size == 0:
            raise self.fail(where, "the axis is the zero vector")
        if size is None or size < MIN_AXIS_NORM**2:
            raise self.fail(
                where, f"the axis's norm {math.sqrt(size or 0.0):.3g} is below the smallest accepted norm {MIN_AXIS_NORM:g}"
            )
        norm = sympy.sqrt(norm2)
        return tuple(sympy.radsimp(c / norm) for c in comps)  # type: ignore[return-value]

    def identity(self, raw: Mapping[str, Any], at: str, parameters: Mapping[str, float]) -> tuple[str, str, str]:
        """Name, joint kind and variable of a stage, checked."""
        name = self.expect(raw["name"], str, f"{at}.name", "a string")
        if not is_identifier(name):
            raise self.fail(f"{at}.name", f"stage name {name!r} is not an identifier (letters, digits, _)")
        joint = self.expect(raw["joint"], str, f"{at}.joint", "a string")
        if joint not in ("prismatic", "revolute"):
            raise self.fail(f"{at}.joint", f'must be "prismatic" or "revolute", got {joint!r}')
        variable = self.expect(raw["variable"], str, f"{at}.variable", "a string")
        if not is_identifier(variable):
            raise self.fail(f"{at}.variable", f"variable name {variable!r} is not an identifier (letters, digits, _; not pi)")
        if variable in parameters:
            raise self.fail(f"{at}.variable", f"variable {variable!r} has the name of a parameter")
        return name, joint, variable

    def travel(self, raw: Mapping[str, Any], at: str, joint: str) -> tuple[float, float, float]:
        """Range ends and repeatability of a stage, SI."""
        dimension: Literal["length", "angle"] = "length" if joint == "prismatic" else "angle"
        rng = self.expect(raw["range"], list, f"{at}.range", "an array [low, high] of two quantities")
        if len(rng) != 2:
            raise self.fail(f"{at}.range", "must be [low, high]")
        lo = parse_quantity(rng[0], dimension, file=self.file, where=f"{at}.range[0]")
        hi = parse_quantity(rng[1], dimension, file=self.file, where=f"{at}.range[1]")
        if not lo < hi:
            raise self.fail(f"{at}.range", "low must be less than high")
        unit = "m" if dimension == "length" else "rad"
        for k, end in enumerate((lo, hi)):
            if abs(end) > MAX_MAGNITUDE:
                raise self.fail(f"{at}.range[{k}]", f"magnitude larger than {MAX_MAGNITUDE:g} {unit}")
        rep = parse_quantity(raw["repeatability"], dimension, file=self.file, where=f"{at}.repeatability")
        if not rep > 0:
            raise self.fail(f"{at}.repeatability", "must be positive")
        if rep > MAX_MAGNITUDE:
            raise self.fail(f"{at}.repeatability", f"larger than {MAX_MAGNITUDE:g} {unit}")
        return lo, hi, rep

    def rotation(self, value: Any) -> tuple[tuple[float, ...], ...]:
        where = "base_rotation"
        if value is None:
            return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        rows = self.expect(value, list, where, "a 3x3 array of numbers")
        if len(rows) != 3:
            raise self.fail(where, "must be a 3x3 array of numbers")
        matrix: list[tuple[float, ...]] = []
        for r, row in enumerate(rows):
            row = self.expect(row, list, f"{where}[{r}]", "an array of 3 numbers")
            if len(row) != 3:
                raise self.fail(f"{where}[{r}]", "must hold 3 numbers")
            for c, x in enumerate(row):
                self.expect(x, (int, float), f"{where}[{r}][{c}]", "a number")
                if abs(x) > 2 or not math.isfinite(x):  # an entry of a rotation is in [-1, 1] (a 4001-digit integer too)
                    raise self.fail(f"{where}[{r}][{c}]", "must be a finite number in [-1, 1]")
            matrix.append(tuple(float(x) for x in row))
        # orthonormal with determinant +1
        for i in range(3):
            for j in range(3):
                dot = sum(matrix[k][i] * matrix[k][j] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-9:
                    raise self.fail(where, "is not a rotation matrix (columns not orthonormal)")
        m = matrix
        det = (
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        )
        if det < 0:
            raise self.fail(where, "is a reflection (determinant -1), not a rotation")
        return tuple(matrix)

    def parameters(self, value: Any) -> tuple[dict[str, float], dict[str, sympy.Expr], dict[str, str]]:
        table = self.expect(value, dict, "parameters", "a table of lengths, angles or numbers")
        params: dict[str, float] = {}
        exact: dict[str, sympy.Expr] = {}
        dims: dict[str, str] = {}
        for key, text in table.items():
            where = f"parameters.{key}"
            if not is_identifier(key):
                raise self.fail(where, "parameter name must be an identifier (letters, digits, _; not a keyword or pi)")
            exact[key], dims[key] = parse_any_quantity(text, file=self.file, where=where)
            params[key] = float(exact[key])
            if not math.isfinite(params[key]) or abs(params[key]) > MAX_MAGNITUDE:
                raise self.fail(where, f"magnitude larger than {MAX_MAGNITUDE:g} (SI)")
        return params, exact, dims

    def stage(
        self,
        raw: Any,
        i: int,
        parameters: Mapping[str, float],
        pdims: Mapping[str, str] | None = None,
        exact: Mapping[str, sympy.Expr] | None = None,
    ) -> tuple[Stage, tuple[Any, ...]]:
        """One D-H row: the stage (placement and motion filled in by :meth:`read_rows`) and its row
        ``(joint, variable symbol, a, alpha, d, theta)``."""
        at = f"stages[{i}]"
        raw = self.expect(raw, dict, at, "a table")
        if isinstance(raw.get("name"), str) and is_identifier(raw["name"]):
            at = stage_path(i, raw["name"])  # "stages[3] (tilt)": counted from 0, and named
        for key in raw:
            if key not in _STAGE_KEYS and key not in _OPTIONAL_STAGE_KEYS:
                allowed = ", ".join((*_STAGE_KEYS, *_OPTIONAL_STAGE_KEYS))
                raise self.fail(f"{at}.{key}", f"unknown key (allowed: {allowed})")
        for key in _STAGE_KEYS:
            if key not in raw:
                raise self.fail(f"{at}.{key}", "missing required key")
        name, joint, variable = self.identity(raw, at, parameters)
        allowed = set(parameters) | {variable}
        dims = _name_dims(pdims or {})
        dims[variable] = LENGTH if joint == "prismatic" else ANGLE
        exprs = {
            key: parse_expression(
                raw[key], allowed, file=self.file, where=f"{at}.{key}",
                dimension="length" if key in ("a", "d") else "angle", dimensions=dims,
            )
            for key in _DH_KEYS
        }
        own = "d" if joint == "prismatic" else "theta"
        var = symbol(variable)
        if var not in exprs[own].free_symbols:
            raise self.fail(f"{at}.{own}", f"a {joint} stage's variable {variable!r} must appear in {own}")
        for key in _DH_KEYS:
            if key != own and var in exprs[key].free_symbols:
                raise self.fail(f"{at}.{key}", f"variable {variable!r} may appear only in {own} (a {joint} joint)")
        if sympy.diff(exprs[own], var) == 0:
            raise self.fail(f"{at}.{own}", f"{own} does not depend on {variable!r}")
        lo, hi, rep = self.travel(raw, at, joint)
        errors = self.errors(raw.get("errors"), at, name, joint)
        pivot = self.pivot(raw.get("error_pivot"), at, parameters, pdims or {}, exact or {})
        stage = Stage(
            name=name,
            joint=joint,  # type: ignore[arg-type]
            variable=variable,
            placement=IDENTITY4,
            axis=(sympy.Integer(0), sympy.Integer(0), sympy.Integer(1)),
            motion=exprs[own],
            range=(lo, hi),
            repeatability=rep,
            errors=errors,
            error_pivot=pivot,
        )
        return stage, (joint, var, exprs["a"], exprs["alpha"], exprs["d"], exprs["theta"])

    def read_rows(
        self, stages: list[Stage], rows: list[tuple[Any, ...]], convention: str, tool: sympy.ImmutableMatrix
    ) -> tuple[list[Stage], sympy.ImmutableMatrix]:
        """The D-H rows read into the one form (:func:`kinsens.model.dh.rows_to_stages`), and the tool transform."""
        from kinsens.model.dh import rows_to_stages

        placed, tool_t = rows_to_stages(rows, convention, sympy.Matrix(tool))
        out = [
            dataclasses.replace(st, placement=sympy.ImmutableMatrix(placement), motion=motion)
            for st, (placement, motion) in zip(stages, placed)
        ]
        return out, sympy.ImmutableMatrix(tool_t)

    def errors(self, value: Any, at: str, name: str, joint: str, axis: str | None = "z") -> tuple[tuple[str, float], ...]:
        """The stage's ``errors`` table: half-widths (SI) of the components other than the repeatability.

        *axis* is the coordinate axis of the stage's frame along its joint axis
        (its component there is the repeatability, refused here), or None for
        an oblique axis (all six components allowed).
        """
        if value is None:
            return ()
        where = f"{at}.errors"
        table = self.expect(value, dict, f"{where} (stage {name})", "a table of half-widths ([stages.errors])")
        own = ("d" if joint == "prismatic" else "r") + axis if axis is not None else None
        given: dict[str, float] = {}
        for key, text in table.items():
            w = f"{where}.{key} (stage {name})"
            if key not in ERROR_KEYS:
                raise self.fail(w, f"unknown error component (allowed: {', '.join(ERROR_KEYS)})")
            if key == own:
                raise self.fail(
                    w,
                    f"the {key} of a {joint} stage is its motion's own axis: that error is the stage's "
                    f"repeatability; give it once, as repeatability, not also as errors.{key}",
                )
            dimension: Literal["length", "angle"] = "length" if key.startswith("d") else "angle"
            h = parse_quantity(text, dimension, file=self.file, where=w)
            unit = "m" if dimension == "length" else "rad"
            if not h >= 0:
                raise self.fail(w, "must be >= 0 (a half-width)")
            if h > MAX_MAGNITUDE:
                raise self.fail(w, f"larger than {MAX_MAGNITUDE:g} {unit}")
            given[key] = float(h)
        return tuple((k, given[k]) for k in ERROR_KEYS if k in given)

    def scenarios(self, value: Any, stage_names: Sequence[str]) -> dict[str, tuple[str, ...]]:
        table = self.expect(value, dict, "scenarios", "a table of stage-name arrays")
        result: dict[str, tuple[str, ...]] = {}
        for key, members in table.items():
            where = f"scenarios.{key}"
            if not _SCENARIO_NAME.match(key):
                raise self.fail(where, "scenario name must be letters, digits and _ . - (at most 64)")
            members = self.expect(members, list, where, "an array of stage names")
            if not members:
                raise self.fail(where, "a scenario needs at least one stage")
            seen: list[str] = []
            for j, member in enumerate(members):
                self.expect(member, str, f"{where}[{j}]", "a stage name")
                if member not in stage_names:
                    raise self.fail(f"{where}[{j}]", f"unknown stage {member!r} (stages: {', '.join(stage_names)})")
                if member in seen:
                    raise self.fail(f"{where}[{j}]", f"stage {member!r} listed twice")
                seen.append(member)
            result[key] = tuple(seen)
        return result


def stage_path(index: int, name: str) -> str:
    """Where a stage is in a chain file, for messages: ``"stages[3] (tilt)"`` (indices count from 0)."""
    return f"stages[{index}] ({name})"


def _name_dims(pdims: Mapping[str, str]) -> dict[str, Any]:
    """Expression dimensions of the parameters (a number is a pure number)."""
    return {k: LENGTH if v == "length" else ANGLE if v == "angle" else None for k, v in pdims.items()}


def _value_problem(expr: sympy.Expr, exact: Mapping[str, sympy.Expr]) -> str | None:
    """What is wrong with a placement entry at the parameter values (None if fine)."""
    value = _finite_real(expr.xreplace({symbol(k): v for k, v in exact.items()}))
    if value is None:
        return "not a finite real number with the parameter values"
    if abs(value) > MAX_MAGNITUDE:
        return f"magnitude larger than {MAX_MAGNITUDE:g} (SI)"
    return None


def _transform_problem(matrix: sympy.Matrix, exact: Mapping[str, sympy.Expr]) -> str | None:
    for e in matrix:
        problem = _value_problem(e, exact)
        if problem:
            return problem
    return None


def key_values(values: Mapping[str, float]) -> str:
    """``"l1 = 0.45, l2 = 0.06"`` for messages."""
    return ", ".join(f"{k} = {v!r}" for k, v in values.items())


def numeric_problem(stages: Sequence[Stage], parameters: Mapping[str, float]) -> tuple[str, str] | None:
    """``(where, what)`` if a stage's placement, axis, pivot or motion is not a finite real number at the parameter values.

    The motion is evaluated at the low end, the middle and the high end of the
    travel, proven finite over it by an interval enclosure, and so is its
    derivative (the joint's rate).  Catches what the grammar cannot: ``1/l1``
    with ``l1 = 0``, ``l1**(1/2)`` with ``l1 < 0``, ``theta_t**16`` over a huge travel.
    """
    env = {symbol(k): sympy.Rational(repr(float(v))) for k, v in parameters.items()}  # exact decimals
    for i, stage in enumerate(stages):
        at = stage_path(i, stage.name)
        for key, entries in (("placement", tuple(stage.placement)), ("axis", stage.axis), ("error_pivot", stage.error_pivot)):
            for e in entries:
                number = _finite_real(sympy.sympify(e).xreplace(env))
                if number is None:
                    return f"{at}.{key}", "not a finite real number with the parameter values"
                if abs(number) > MAX_MAGNITUDE:
                    return f"{at}.{key}", f"magnitude larger than {MAX_MAGNITUDE:g}"
        problem = _own_entry_problem(stage, stage.motion, env)
        if problem:
            return f"{at}.motion", problem
    return None


def dh_numeric_problem(
    stages: Sequence[Stage], rows: Sequence[tuple[Any, ...]], parameters: Mapping[str, float]
) -> tuple[str, str] | None:
    """``(where, what)`` if a D-H entry is not a finite real number at the parameter values (see :func:`numeric_problem`)."""
    env = {symbol(k): sympy.Rational(repr(float(v))) for k, v in parameters.items()}
    for i, (stage, row) in enumerate(zip(stages, rows)):
        for key, entry in zip(_DH_KEYS, row[2:]):
            where = f"{stage_path(i, stage.name)}.{key}"
            if stage.symbol in entry.free_symbols:
                problem = _own_entry_problem(stage, entry, env)
            else:
                number = _finite_real(entry.xreplace(env))
                problem = None
                if number is None:
                    problem = "not a finite real number with the parameter values"
                elif abs(number) > MAX_MAGNITUDE:
                    problem = f"magnitude larger than {MAX_MAGNITUDE:g}"
            if problem:
                return where, problem
    return None


def _own_entry_problem(stage: Stage, entry: sympy.Expr, env: Mapping[sympy.Symbol, sympy.Expr]) -> str | None:
    """What is wrong with a joint's own entry (its motion) over the travel, or None."""
    lo, hi = stage.range
    points = (lo, 0.5 * (lo + hi), hi)
    expr = sympy.sympify(entry).xreplace(env)
    for q in points:
        number = _finite_real(expr.xreplace({stage.symbol: sympy.Float(q)}))
        if number is None:
            return f"not a finite real number with the parameter values at {stage.variable} = {q!r}"
        if abs(number) > MAX_MAGNITUDE:
            return f"magnitude larger than {MAX_MAGNITUDE:g} at {stage.variable} = {q!r}"
    if not _finite_over(expr, stage.variable, lo, hi):
        return f"not provably finite over the travel {stage.variable} in [{lo!r}, {hi!r}] (a pole inside it?)"
    # the Jacobian column of the stage is this derivative times bounded
    # geometry: prove it finite (and not huge) over the travel as well
    slope = _slope(sympy.sympify(entry), stage.symbol).xreplace(env)
    for q in points:
        number = _finite_real(slope.xreplace({stage.symbol: sympy.Float(q)}))
        if number is None or abs(number) > MAX_DERIVATIVE:
            return (
                f"its derivative in {stage.variable} is not finite (or larger than {MAX_DERIVATIVE:g})"
                f" at {stage.variable} = {q!r}: the Jacobian would not be"
            )
    bound = _enclosure_magnitude(slope, stage.variable, lo, hi)
    if bound is not None and not bound <= MAX_DERIVATIVE:
        return (
            f"its derivative in {stage.variable} is not provably finite (at most {MAX_DERIVATIVE:g}) over the travel"
            f" {stage.variable} in [{lo!r}, {hi!r}]: the Jacobian would not be"
        )
    return None


@lru_cache(maxsize=1024)
def _slope(expr: sympy.Expr, variable: sympy.Symbol) -> sympy.Expr:
    """``d expr / d variable`` (cached: a sweep over parameter values differentiates once)."""
    return sympy.diff(expr, variable)


#: Largest magnitude of the derivative of a joint's own D-H entry in its
#: variable (an enclosure over the travel): a gear ratio of 1e6 passes, the
#: slope of ``d_x**(1/2)`` near 0 does not.
MAX_DERIVATIVE = 1e9


def _enclosure_magnitude(expr: sympy.Expr, variable: str, lo: float, hi: float) -> float | None:
    """Largest magnitude of an interval enclosure of *expr* over ``variable in [lo, hi]``.

    ``inf`` when the enclosure is not finite; None when the interval compiler
    does not know a construct of *expr* (the point checks stand alone then).
    """
    import numpy as np

    from kinsens.core.interval import Interval, compile_intervals

    if not expr.free_symbols:
        number = _finite_real(expr)
        return math.inf if number is None else abs(number)
    try:
        program = compile_intervals([expr], [variable])
    except ValueError:
        return None
    # the whole travel first; when that enclosure is too wide (the dependency problem
    # of interval arithmetic), pieces of it: 8, 64, then 512 (bounded work)
    top = math.inf
    for pieces in (1, 8, 64, 512):
        cuts = np.linspace(lo, hi, pieces + 1)
        cuts[0], cuts[-1] = lo, hi
        (enclosure,) = program(Interval(cuts[:-1].astype(np.float64), cuts[1:].astype(np.float64)))
        with np.errstate(all="ignore"):
            top = float(np.max(np.maximum(np.abs(enclosure.lo), np.abs(enclosure.hi))))
        if math.isfinite(top) and top <= MAX_DERIVATIVE:
            return top
    return top if math.isfinite(top) else math.inf


def _finite_over(expr: sympy.Expr, variable: str, lo: float, hi: float) -> bool:
    """Whether an interval enclosure of *expr* over ``variable in [lo, hi]`` is finite.

    Sampling three points misses a pole between them (``1/(d - 0.03)`` over
    0-0.1 m); the outward-rounded enclosure of :mod:`kinsens.core.interval` does not.
    An enclosure can only be wider than the true range, so a finite one proves
    the entry finite over the whole travel.
    """
    import numpy as np

    from kinsens.core.interval import Interval, compile_intervals

    try:
        program = compile_intervals([expr], [variable])
    except ValueError:  # a construct the interval compiler does not know: keep the point checks
        return True
    (enclosure,) = program(Interval(np.float64(lo), np.float64(hi)))
    return bool(np.all(np.isfinite(enclosure.lo)) and np.all(np.isfinite(enclosure.hi)))


def _finite_real(value: sympy.Expr) -> float | None:
    if isinstance(value, sympy.Rational):  # exact: finite and real (most entries; no evalf needed)
        number = float(value)
        return number if math.isfinite(number) else None
    try:
        z = complex(value.evalf(20))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return None
    if not (math.isfinite(z.real) and math.isfinite(z.imag)) or abs(z.imag) > 1e-12 * max(1.0, abs(z.real)):
        return None
    return z.real


def type_name(value: Any) -> str:
    """How a TOML value's type is named in error messages (\"a string\", \"an array\", ...)."""
    return {
        str: "a string",
        int: "an integer",
        float: "a number",
        bool: "a boolean",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def chain_from_rows(
    name: str,
    rows: Sequence[Mapping[str, Any]],
    *,
    parameters: Mapping[str, str] | None = None,
    convention: Convention | Literal["stack"] = "standard",
    base_rotation: Sequence[Sequence[float]] | None = None,
    scenarios: Mapping[str, Sequence[str]] | None = None,
    tool: Mapping[str, Any] | None = None,
    base: Mapping[str, Any] | None = None,
) -> Chain:
    """Build a chain from Python data in the chain-file layout (validated the same way).

    Useful in tests and notebooks: ``rows`` are the ``[[stages]]`` tables
    (``convention="stack"`` for stack stages); ``tool`` and ``base`` the
    ``[tool]`` and ``[base]`` tables.
    """
    data: dict[str, Any] = {"name": name, "convention": convention, "stages": [dict(r) for r in rows]}
    if parameters:
        data["parameters"] = dict(parameters)
    if base_rotation is not None:
        data["base_rotation"] = [list(r) for r in base_rotation]
    if scenarios:
        data["scenarios"] = {k: list(v) for k, v in scenarios.items()}
    if tool is not None:
        data["tool"] = dict(tool)
    if base is not None:
        data["base"] = dict(base)
    return _Validator(f"<{name}>").chain(data)
