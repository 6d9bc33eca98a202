"""The composed kernel module's context: a forward recursion over the stages' factors.

For chains whose closed form is too large (or costs more operations): the
running frame is updated factor by factor (:func:`composed_context`), the
Jacobian is read off the frames before the joints' own motions, and the
error Jacobian off the stages' frames.  Everything is read from the
:class:`~kinsens.model.derivation.Derivation` of the spec.
"""

from __future__ import annotations

from typing import Any

import sympy

from kinsens.codegen.functions import frame_functions, used_parameters, used_variables
from kinsens.codegen.printer import KernelPrinter
from kinsens.codegen.spec import KernelSpec
from kinsens.model.derivation import Derivation, StageSource

__all__ = ["COLUMN_NAMES", "composed_context"]


#: Names of the running frame's columns in composed kernels: x, y, z axes and origin, each (3, B).
COLUMN_NAMES = ("_X", "_Y", "_Z", "_P")


def _factor_step(m: sympy.Matrix, printer: KernelPrinter, names: Any) -> tuple[dict[str, Any], set[sympy.Basic], int]:
    """The running frame's columns times the 4 x 4 factor *m*, printed (one cse pass)."""
    cols = [sympy.Symbol(n) for n in COLUMN_NAMES]
    new = [sum((cols[j] * m[j, k] for j in range(3)), sympy.Integer(0)) for k in range(4)]
    new[3] = new[3] + cols[3]
    temps, reduced = sympy.cse(new, symbols=names, order="canonical")
    free: set[sympy.Basic] = set()
    ops = 0
    printed_temps = []
    for sym, value in temps:
        free |= value.free_symbols
        ops += sympy.count_ops(value) * (3 if value.free_symbols & set(cols) else 1)
        printed_temps.append((printer.doprint(sym), printer.doprint(value)))
    for e in reduced:
        free |= e.free_symbols
        ops += 3 * sympy.count_ops(e)
    return {"temps": printed_temps, "frame": [printer.doprint(e) for e in reduced], "joint": False}, free, ops


def _stage_code(
    i: int, stage: StageSource, printer: KernelPrinter, names: Any
) -> tuple[dict[str, Any], set[sympy.Basic], int]:
    """Printed update of the running frame by stage *i*, in factor steps.

    The frame is held as four column vectors ``_X, _Y, _Z, _P`` (each a (3, B)
    array, or (3, 1) while constant: x, y, z axes and origin in frame 0; the
    recursion starts from the identity).  A stage multiplies it by
    ``A = pre Rz(theta) Tz(d) post``; each factor is its own step whose new
    columns are linear combinations of the old ones with coefficients read off
    the factor (zero coefficients dropped symbolically), so the printed code is
    small and works on the three rows at once, and sympy cannot distribute a
    coefficient over a sum the next factor reuses.  The frame after the motion
    step has the joint axis as z and a point of it as origin (the Jacobian's);
    the frame after the last step is the stage's frame, where its errors act
    (about its error pivot: ``eframe``, a translation step, when the pivot is
    not the origin).
    """
    terms = stage.terms
    factors = [(sympy.Matrix(terms.pre), False), (sympy.Matrix(stage.motion), True), (sympy.Matrix(terms.post), False)]
    free: set[sympy.Basic] = set()
    ops = 0
    steps = []
    for m, is_motion in factors:
        if m == sympy.eye(4):
            continue
        step, f, o = _factor_step(m, printer, names)
        step["joint"] = is_motion
        steps.append(step)
        free |= f
        ops += o
    # the frame the stage's errors act in is its frame after post; its angular errors turn about the pivot
    eframe = None
    if stage.pivot_shift is not None:
        eframe, f, o = _factor_step(sympy.Matrix(stage.pivot_shift), printer, names)
        free |= f
        ops += o
    return {"index": i, "name": stage.name, "joint": stage.joint, "steps": steps, "eframe": eframe}, free, ops


def _motion_code(
    d: Derivation, printer: KernelPrinter
) -> tuple[list[list[list[str]]], list[dict[str, Any]], set[sympy.Basic]]:
    """The chain as fixed 4 x 4 matrices between the joints' own motions, for the Jacobian.

    ``base A_0 ... A_{n-1} tool = K_0 M_0 K_1 M_1 ... M_{n-1} K_n`` with ``M_i``
    the part of stage ``i``'s ``Rz(theta) Tz(d)`` that moves with its variable
    (``Rz(theta_var)`` or ``Tz(d_var)``; the fixed rest of theta or d commutes
    with it and joins the next ``K``: :attr:`Derivation.fixed_factors`).  The
    frame before ``M_i`` has the joint's axis as z and a point on it as origin,
    so the Jacobian needs only these.

    Returns the printed entries of ``K_0 .. K_n`` (numbers where they hold no
    parameter), one entry per stage (revolute: the printed half angle
    ``theta_var / 2`` and its row among the revolute stages; prismatic: the
    printed ``d_var``), and the free symbols used.
    """
    free: set[sympy.Basic] = set()
    motions = []
    row = 0
    for i, stage in enumerate(d.stages):
        free |= stage.moving.free_symbols
        if stage.joint == "revolute":
            motions.append({"index": i, "revolute": True, "row": row, "half": printer.doprint(stage.moving / 2)})
            row += 1
        else:
            motions.append({"index": i, "revolute": False, "shift": printer.doprint(stage.moving)})

    def entry(e: sympy.Expr) -> str:
        nonlocal free
        e = sympy.sympify(e)
        if not e.free_symbols:
            return repr(float(e))
        free |= e.free_symbols
        return printer.doprint(e)

    matrices = [[[entry(m[r, c]) for c in range(4)] for r in range(4)] for m in d.fixed_factors]
    return matrices, motions, free


def composed_context(spec: KernelSpec) -> dict[str, Any]:
    """Context of the composed module: the recursion over column vectors, J and the error Jacobian
    from the stage frames, and the stage transforms."""
    d = spec.derivation
    printer = KernelPrinter(scalars=frozenset(d.identity.parameter_names))
    names = sympy.numbered_symbols("_x")
    stages = []
    free: set[sympy.Basic] = set()
    ops = 0
    for i, stage in enumerate(d.stages):
        code, f, o = _stage_code(i, stage, printer, names)
        stages.append(code)
        free |= f
        ops += o
    # the base and tool transforms ([base], [tool]; identity unless given) are factors too
    ends = {}
    for key, m in (("base", d.base_transform), ("tool", d.tool_transform)):
        ends[key] = []
        if sympy.Matrix(m) != sympy.eye(4):
            step, f, o = _factor_step(sympy.Matrix(m), printer, names)
            ends[key].append(step)
            free |= f
            ops += o
    matrices, motions, f = _motion_code(d, printer)
    free |= f
    rates = []
    for stage in d.stages:
        free |= stage.terms.rate.free_symbols
        rates.append(printer.doprint(stage.terms.rate))
    ops += 12 * d.n
    jac = {
        "stages": stages,
        "base_steps": ends["base"],
        "tool_steps": ends["tool"],
        "variables": used_variables(d, free),
        "parameters": used_parameters(d, free),
        "rates": rates,
        "matrices": matrices,
        "motions": motions,
        "n_revolute": sum(1 for m in motions if m["revolute"]),
        "unit_rates": all(s.terms.rate == sympy.Integer(1) for s in d.stages),
        "revolute": [i for i, s in enumerate(d.stages) if s.joint == "revolute"],
        "prismatic": [i for i, s in enumerate(d.stages) if s.joint == "prismatic"],
    }
    return {
        "jacobian": jac,
        **frame_functions(d, printer),
        "cost": int(ops),
    }
