"""The printed functions of a kernel module: one cse pass over each function's outputs.

Shared by both forms of a module (:mod:`kinsens.codegen.closed`,
:mod:`kinsens.codegen.composed`): :func:`print_function` turns a function's
output expressions into the template context of its body (temporaries and
entries, split into those evaluated once per call and those evaluated per
block of configurations), and :func:`frame_functions` prints the functions
both forms share (``stage_transforms``, ``error_pivots``).  Everything is read
from the :class:`~kinsens.model.derivation.Derivation`; the printed code is
never edited afterwards.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import sympy

from kinsens.codegen.printer import KernelPrinter
from kinsens.model.derivation import Derivation

__all__ = [
    "BLOCK_ENTRIES",
    "block_factor",
    "half_angle",
    "print_function",
    "frame_functions",
    "used_variables",
    "used_parameters",
]


def half_angle(
    exprs: list[sympy.Expr], variables: frozenset[sympy.Symbol]
) -> tuple[list[sympy.Expr], list[tuple[sympy.Symbol, sympy.Expr]]]:
    """*exprs* with ``sin(u)``, ``cos(u)`` of joint-dependent angles replaced by symbols, and their definitions.

    Per angle ``u``, in order: ``_tK = tan(u / 2)``, ``_wK = 2 / (_tK**2 + 1)``,
    ``_sK = _tK * _wK`` (the sine) and ``_cK = _wK - 1`` (the cosine): exact
    identities (u = pi, where t is the largest finite tangent, gives sin u of
    order 1e-16 and cos u = -1, as the functions do).  numpy's float64 tangent
    is vectorized where its sine and cosine are scalar loops, so one tangent and
    four operations per angle cost less than a sine and a cosine.  The sine and
    cosine enter cse as symbols, so products of them are not re-expanded into
    the tangents.  Angles of constants and parameters keep their sine and
    cosine (evaluated once per call).
    """
    angles: list[sympy.Expr] = []
    for e in exprs:
        for atom in sorted(e.atoms(sympy.sin, sympy.cos), key=sympy.default_sort_key):
            u = atom.args[0]
            if u.free_symbols & variables and u not in angles:
                angles.append(u)
    mapping: dict[sympy.Expr, sympy.Expr] = {}
    definitions: list[tuple[sympy.Symbol, sympy.Expr]] = []
    for k, u in enumerate(angles):
        t, w, sin_u, cos_u = sympy.symbols(f"_t{k} _w{k} _s{k} _c{k}")
        definitions += [(t, sympy.tan(u / 2)), (w, 2 / (t**2 + 1)), (sin_u, t * w), (cos_u, w - 1)]
        mapping[sympy.sin(u)] = sin_u
        mapping[sympy.cos(u)] = cos_u
    return [e.xreplace(mapping) for e in exprs], definitions


#: Most output entries per configuration times a function's block factor (see :func:`block_factor`).
BLOCK_ENTRIES = 256


def block_factor(entries: int) -> int:
    """Blocks of ``_BLOCK`` configurations (1024) a function evaluates at once: a power of two up to 8.

    The largest with ``entries * factor <= BLOCK_ENTRIES``, i.e. a block of the
    output of at most 2 MiB: the 6 x 6 Jacobian is evaluated 4096
    configurations at a time (about 20 % less time than 1024 at a time, whose
    numpy calls on short arrays cost more than their arithmetic), a 6 x 36
    error Jacobian 1024 at a time (longer blocks no longer fit in cache).
    """
    factor = 1
    while factor < 8 and 2 * factor * entries <= BLOCK_ENTRIES:
        factor *= 2
    return factor


def print_function(d: Derivation, printer: KernelPrinter, outputs: list[tuple[str, sympy.Expr]]) -> dict[str, Any]:
    """One cse pass over the outputs of one function, printed: its template context.

    *outputs* are ``(index, expression)`` pairs, the index as the template
    writes it into the output array (``"0, 2"``).

    Temporaries and outputs are split into those that depend on the joint
    variables (evaluated per block of configurations) and those that do not
    (evaluated once per call, from the parameters and half-widths).
    """
    exprs, angles = half_angle([sympy.sympify(e) for _, e in outputs], frozenset(d.symbols))
    temps, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("_x"), order="canonical")
    temps = [*angles, *temps]
    # drop the angle definitions nothing reads (a sine whose cosine is unused, say)
    used: set[sympy.Basic] = set().union(*(e.free_symbols for e in reduced))
    kept = []
    for sym, value in reversed(temps):
        if sym in used:
            kept.append((sym, value))
            used |= value.free_symbols
    temps = kept[::-1]
    varying: set[sympy.Basic] = set(d.symbols)
    for sym, value in temps:
        if value.free_symbols & varying:
            varying.add(sym)
    # the temporaries evaluated once per call are scalars in the block code (see KernelPrinter.once)
    printer = printer.with_once(sym.name for sym, _ in temps if sym not in varying)
    fixed_temps, block_temps = [], []
    free: set[sympy.Basic] = set()
    for sym, value in temps:
        free |= value.free_symbols
        printed = (printer.doprint(sym), printer.doprint(value))
        if sym in varying:
            block_temps.append(printed)
        else:
            fixed_temps.append(printed)
    fixed_entries, block_entries = [], []
    for (index, _), e in zip(outputs, reduced):
        free |= e.free_symbols
        if e.free_symbols & varying:
            block_entries.append((index, printer.doprint(e)))
        elif e != 0:  # the fixed part starts at zero
            fixed_entries.append((index, printer.doprint(e)))
    return {
        "ops": sum(sympy.count_ops(v) for _, v in temps) + sum(sympy.count_ops(e) for e in reduced),
        "variables": used_variables(d, free),
        "parameters": used_parameters(d, free),
        "fixed_temps": fixed_temps,
        "block_temps": block_temps,
        "fixed_entries": fixed_entries,
        "block_entries": block_entries,
        "all_varying": len(block_entries) == len(outputs),
        "blocks": block_factor(len(outputs)),
        "entries": {index: printer.doprint(e) for (index, _), e in zip(outputs, reduced)},
    }


def used_variables(d: Derivation, free: Iterable[sympy.Basic]) -> list[tuple[str, int]]:
    """``(name, column of Q)`` of the joint variables among the symbols *free*, in stage order."""
    used = set(free)
    return [(name, i) for i, (name, sym) in enumerate(zip(d.identity.variables, d.symbols)) if sym in used]


def used_parameters(d: Derivation, free: Iterable[sympy.Basic]) -> list[str]:
    """The geometry parameters among the symbols *free*, in the chain's order."""
    used = set(free)
    return [name for name, sym in zip(d.identity.parameter_names, d.parameter_symbols) if sym in used]


def frame_functions(d: Derivation, printer: KernelPrinter) -> dict[str, Any]:
    """The printed ``stage_transforms`` and ``error_pivots`` functions and the error columns' layout.

    ``stage_transforms``: the base transform, every stage's ``placement
    Motion(axis, motion)`` and the tool transform, (n + 2, 4, 4); the chain is
    their product.  ``error_pivots``: every stage's error pivot in its frame (n, 3).
    """
    outputs: list[tuple[str, sympy.Expr]] = []
    mats = [d.base_transform, *(st.transform for st in d.stages), d.tool_transform]
    for k, m in enumerate(mats):
        outputs += [(f"{k}, {r}, {c}", m[r, c]) for r in range(4) for c in range(4)]
    pivots = [(f"{i}, {k}", st.error_pivot[k]) for i, st in enumerate(d.stages) for k in range(3)]
    slots = [list(st.error_slots) for st in d.stages]
    offsets = [sum(len(x) for x in slots[:i]) for i in range(d.n)]
    return {
        "stage_transforms": print_function(d, printer, outputs),
        "error_pivots": print_function(d, printer, pivots),
        "error_slots": slots,
        "error_offsets": offsets,
        "error_width": d.error_width,
    }
