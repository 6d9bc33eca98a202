"""The closed-form kernel module's context: one cse pass per function over its closed-form entries.

The fused ``sigma`` reads the structure of the symbolic ``J_w`` and ``J_v``
(:class:`kinsens.model.derivation.ColumnStructure`): zero columns are
dropped, axis-aligned columns form a box (closed-form farthest point),
parallel constant columns are merged, the rest are enumerated over sign
vectors at run time (:func:`sigma_blocks`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import sympy

from kinsens.codegen.functions import frame_functions, print_function
from kinsens.codegen.printer import CopySign1, KernelPrinter
from kinsens.codegen.spec import KernelSpec
from kinsens.model.derivation import ColumnStructure, Derivation

__all__ = ["SigmaBlock", "rho_symbols", "sigma_block", "sigma_blocks", "closed_context"]


@dataclass(frozen=True)
class SigmaBlock:
    """How the fused sigma evaluates one index (read off the symbolic J at generation time).

    Attributes
    ----------
    label : str
        ``"sigma_r"`` (from J_w) or ``"sigma_p"`` (from J_v).
    column : int
        Output column (0 sigma_r [rad], 1 sigma_p [m]).
    zero : tuple of str
        Stages whose column is identically zero (dropped).
    box_columns : tuple of str
        Stages whose column has one nonzero component (an axis-aligned box).
    merged : tuple of str
        Groups of parallel q-independent columns merged into one generator.
    enumerated : tuple of str
        The generators enumerated over sign vectors (stage names or merged groups).
    box : tuple of sympy.Expr
        Half-widths of the box along x, y, z (in the rho symbols ``_r<i>``).
    generators : tuple of (tuple of str, tuple of sympy.Expr)
        Per generator: the rho symbols that switch it on, and its 3 components.
    """

    label: str
    column: int
    zero: tuple[str, ...]
    box_columns: tuple[str, ...]
    merged: tuple[str, ...]
    enumerated: tuple[str, ...]
    box: tuple[sympy.Expr, ...]
    generators: tuple[tuple[tuple[str, ...], tuple[sympy.Expr, ...]], ...]


def rho_symbols(n: int) -> tuple[sympy.Symbol, ...]:
    """The symbols ``_r0 .. _r{n-1}`` of the half-widths in the generated sigma."""
    return tuple(sympy.Symbol(f"_r{i}", nonnegative=True) for i in range(n))


def sigma_block(
    d: Derivation, block: sympy.MatrixBase, columns: ColumnStructure, label: str, column: int
) -> SigmaBlock:
    """The fused sigma's evaluation of one 3 x n Jacobian block.

    Parameters
    ----------
    d : Derivation
        The chain derived (stage names).
    block : sympy.Matrix, shape (3, n)
        ``J_w`` (for sigma_r) or ``J_v`` (for sigma_p).
    columns : ColumnStructure
        The block's column structure.
    label, column : str, int
        See :class:`SigmaBlock`.

    Returns
    -------
    SigmaBlock
        ``max_{|e_i| <= r_i} ||block e|| = max over sign vectors s of the
        generators of sqrt(sum_c (|sum_k s_k g_k|_c + box_c)^2)``, exactly.
    """
    r = rho_symbols(d.n)
    names = d.identity.stage_names

    def col(i: int) -> list[sympy.Expr]:
        return [block[c, i] for c in range(3)]

    box = [sympy.Integer(0)] * 3
    for i, c in columns.axis:
        box[c] = box[c] + sympy.Abs(block[c, i]) * r[i]
    generators = [((r[i].name,), tuple(e * r[i] for e in col(i))) for i in columns.varying]
    enumerated = [names[i] for i in columns.varying]
    merged = []
    for group in columns.constant:
        acc = [e * r[group[0]] for e in col(group[0])]
        for j in group[1:]:
            # parallel: align each column with the running sum (sign of the dot product)
            cj = col(j)
            sign = CopySign1(sum((acc[k] * cj[k] for k in range(3)), sympy.Integer(0)))
            acc = [acc[k] + sign * r[j] * cj[k] for k in range(3)]
        label_group = " + ".join(names[i] for i in group)
        if len(group) > 1:
            merged.append(label_group)
        generators.append((tuple(r[i].name for i in group), tuple(acc)))
        enumerated.append(label_group)
    return SigmaBlock(
        label=label,
        column=column,
        zero=tuple(names[i] for i in columns.zero),
        box_columns=tuple(names[i] for i, _ in columns.axis),
        merged=tuple(merged),
        enumerated=tuple(enumerated),
        box=tuple(box),
        generators=tuple(generators),
    )


def sigma_blocks(d: Derivation) -> tuple[SigmaBlock, SigmaBlock]:
    """The fused sigma's blocks of a closed-form derivation: sigma_r (from J_w), sigma_p (from J_v)."""
    assert d.rotation_columns is not None and d.translation_columns is not None
    return (
        sigma_block(d, d.model.jacobian_w, d.rotation_columns, "sigma_r", 0),
        sigma_block(d, d.model.jacobian_v, d.translation_columns, "sigma_p", 1),
    )


def closed_context(spec: KernelSpec) -> dict[str, Any]:
    """Context of the closed-form module: one cse pass per function over its closed-form entries."""
    d = spec.derivation
    model = d.model
    assert model.position is not None and model.rotation is not None
    assert d.jacobian is not None and d.error_jacobian is not None
    # the half-widths of sigma are scalars computed once per call
    rho = rho_symbols(d.n)
    printer = KernelPrinter(scalars=frozenset(d.identity.parameter_names), once=frozenset(s.name for s in rho))
    position = [(f"{i}", model.position[i, 0]) for i in range(3)]
    rotation = [(f"{i}, {j}", model.rotation[i, j]) for i in range(3) for j in range(3)]
    jacobian = [(f"{i}, {j}", d.jacobian[i, j]) for i in range(6) for j in range(d.n)]
    error_jac = [(f"{i}, {j}", d.error_jacobian[i, j]) for i in range(6) for j in range(d.error_width)]
    blocks = sigma_blocks(d)
    # one cse pass over every output of sigma: generator components and box half-widths
    sigma_outputs: list[tuple[str, sympy.Expr]] = []
    for b, block in enumerate(blocks):
        for g, (_, comps) in enumerate(block.generators):
            sigma_outputs += [(f"g{b}.{g}.{c}", e) for c, e in enumerate(comps)]
        sigma_outputs += [(f"b{b}.{c}", e) for c, e in enumerate(block.box)]
    sigma_fn = print_function(d, printer, sigma_outputs)
    printed = sigma_fn["entries"]
    sigma_fn["blocks"] = [
        {
            "label": block.label,
            "column": block.column,
            "zero": block.zero,
            "box_columns": block.box_columns,
            "merged": block.merged,
            "enumerated": block.enumerated,
            "generators": [
                (list(cond), *(printed[f"g{b}.{g}.{c}"] for c in range(3))) for g, (cond, _) in enumerate(block.generators)
            ],
            "box": [printed[f"b{b}.{c}"] for c in range(3)],
        }
        for b, block in enumerate(blocks)
    ]
    jacobian_fn = print_function(d, printer, jacobian)
    return {
        "sigma_enumerated": max(len(block.generators) for block in blocks),
        "rho_names": [s.name for s in rho],
        "position": print_function(d, printer, position),
        "rotation": print_function(d, printer, rotation),
        "jacobian": jacobian_fn,
        "error_jacobian": print_function(d, printer, error_jac),
        **frame_functions(d, printer),
        "sigma": sigma_fn,
        "cost": int(jacobian_fn["ops"]),
    }
