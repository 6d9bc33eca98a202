"""Generation of the numpy kernel module of a chain (jinja2 templates + sympy).

One module per chain, ``<module_name>.py`` (``PPPP-Rt-Rz`` -> ``pppp_rt_rz.py``).
The pipeline:

1. :func:`kinsens.model.symbolic.derive` gives the closed-form ``d(q)``, ``R(q)``,
   ``J = [J_v; J_w]`` in D-H frame 0, in the chain's variable and parameter
   symbols (parameters stay symbolic: they are call-time inputs).
2. For each generated function, one :func:`sympy.cse` pass over all of its
   outputs; the temporaries and outputs are printed by
   :class:`kinsens.codegen.printer.KernelPrinter` (never edited afterwards).
3. The fused ``sigma`` reads the structure of the symbolic ``J_w`` and ``J_v``
   (see :func:`sigma_structure`): zero columns are dropped, axis-aligned
   columns form a box (closed-form farthest point), parallel constant columns
   are merged, the rest are enumerated over sign vectors at run time.
4. The templates in ``templates/`` (jinja2, ``StrictUndefined``) lay the
   printed pieces out; they compute nothing.

The header of every module records the chain, the versions and three sha256
digests:

``source-hash``
    over everything that determines the text: canonical chain content
    (:meth:`Chain.canonical`), the displayed chain file, the templates, the
    printer settings, the simplification flag and the kinsens, codegen and
    sympy versions.  ``kinsens generate --check`` compares it.
``kernel-hash``
    the same with the chain's *structure* (:meth:`Chain.structure`) instead of
    its whole content: it determines the code of the functions, which does not
    depend on parameter values, travels or repeatabilities.
    :mod:`kinsens.codegen.kernels` keys its cache on it.
``body-hash``
    over the text below the header, so hand edits are detected without
    regenerating.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import jinja2
import sympy

from kinsens.core.version import __version__
from kinsens.codegen.printer import (
    PRINTER_SETTINGS,
    PRINTER_VERSION,
    CopySign1,
    KernelPrinter,
)
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output, read_regular, write_atomic
from kinsens.core.resources import chains_dir, generated_dir, templates_dir
from kinsens.model.chain import BUILTIN_FILES, Chain, load_chain
from kinsens.model.expr import is_identifier
from kinsens.model.symbolic import MAX_TRANSFORM_OPS, Model, derive, error_jacobian
from kinsens.model.transforms import are_parallel, dh_joint, is_structurally_zero, joint_transform, translation

__all__ = [
    "CODEGEN_VERSION",
    "TEMPLATES",
    "SigmaBlock",
    "sigma_structure",
    "default_simplify",
    "source_hash",
    "kernel_hash",
    "render",
    "generate",
    "module_path",
    "read_header",
    "parse_header",
    "check_module",
    "write_atomic",
]

#: Bump when this module's generation logic changes (part of every hash).
CODEGEN_VERSION = 5
#: Template files (in :func:`kinsens.core.resources.templates_dir`), all part of every hash.
TEMPLATES = ("header.py.j2", "kernel.py.j2", "kernel_composed.py.j2", "_helpers.py.j2", "_macros.py.j2")
#: Names a chain may not use because the generated code needs them.
RESERVED_NAMES = frozenset({"numpy"})
_HEADER_KEYS = ("source-hash", "kernel-hash", "body-hash")


# ---------------------------------------------------------------------------
# hashing


def _digest(payload: Any) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _template_texts() -> dict[str, str]:
    folder = templates_dir()
    return {name: (folder / name).read_text(encoding="utf-8") for name in TEMPLATES}


def _tooling() -> dict[str, Any]:
    return {
        "templates": _template_texts(),
        "printer": {"class": "KernelPrinter", "version": PRINTER_VERSION, "settings": PRINTER_SETTINGS},
        "kinsens": __version__,
        "codegen": CODEGEN_VERSION,
        "sympy": sympy.__version__,
    }


@lru_cache(maxsize=8)
def _builtin_structure_hash(name: str) -> str:
    return load_chain(name).structure_hash()


def default_simplify(chain: Chain) -> bool:
    """Whether kernels of *chain* are generated from trigsimp-simplified expressions.

    True for the built-in chains' structures (simplification takes about a
    second and gives short, readable code); False otherwise, because
    ``trigsimp`` of a general chain can take minutes.  Both are exact.
    """
    return chain.name in BUILTIN_FILES and chain.structure_hash() == _builtin_structure_hash(chain.name)


def _display_file(chain: Chain) -> str:
    """The chain's file as written into a header comment: one line of printable ASCII.

    A file path is user text that reaches generated source: a newline in it
    would end the comment and start code.  Paths of anything but plain
    characters are written as a JSON string (escapes for newlines, quotes and
    every non-ASCII character).
    """
    if chain.source is None:
        return "<memory>"
    shown = chain.source
    try:
        path = Path(chain.source).resolve()
        base = chains_dir().resolve()
        if path.parent == base:
            shown = f"kinsens/chains/{path.name}"
    except (OSError, ValueError):  # pragma: no cover - unreadable path
        pass
    if _PLAIN_PATH.fullmatch(shown):
        return shown
    return json.dumps(shown, ensure_ascii=True)


_PLAIN_PATH = re.compile(r"[A-Za-z0-9_./+~-]{0,1000}")


def source_hash(chain: Chain, simplify: bool | None = None) -> str:
    """sha256 over everything that determines the text of *chain*'s module."""
    simplify = default_simplify(chain) if simplify is None else simplify
    return _digest(
        {"chain": chain.canonical(), "file": _display_file(chain), "simplify": simplify, **_tooling()}
    )


def kernel_hash(chain: Chain, simplify: bool | None = None) -> str:
    """sha256 over everything that determines the code of *chain*'s kernel functions."""
    simplify = default_simplify(chain) if simplify is None else simplify
    return _digest({"structure": chain.structure(), "simplify": simplify, **_tooling()})


# ---------------------------------------------------------------------------
# structure of the Jacobian for the fused sigma


@dataclass
class SigmaBlock:
    """How the fused sigma evaluates one index (read off the symbolic J at generation time).

    Attributes
    ----------
    label : str
        ``"sigma_r"`` (from J_w) or ``"sigma_p"`` (from J_v).
    column : int
        Output column (0 sigma_r [rad], 1 sigma_p [m]).
    zero : list of str
        Stages whose column is identically zero (dropped).
    box_columns : list of str
        Stages whose column has one nonzero component (an axis-aligned box).
    merged : list of str
        Groups of parallel q-independent columns merged into one generator.
    enumerated : list of str
        The generators enumerated over sign vectors (stage names or merged groups).
    box : list of sympy.Expr
        Half-widths of the box along x, y, z (in the rho symbols ``_r<i>``).
    generators : list of (list of str, list of sympy.Expr)
        Per generator: the rho symbols that switch it on, and its 3 components.
    """

    label: str
    column: int
    zero: list[str] = field(default_factory=list)
    box_columns: list[str] = field(default_factory=list)
    merged: list[str] = field(default_factory=list)
    enumerated: list[str] = field(default_factory=list)
    box: list[sympy.Expr] = field(default_factory=lambda: [sympy.Integer(0)] * 3)
    generators: list[tuple[list[str], list[sympy.Expr]]] = field(default_factory=list)


def rho_symbols(chain: Chain) -> tuple[sympy.Symbol, ...]:
    """The symbols ``_r0 .. _r{n-1}`` of the half-widths in the generated sigma."""
    return tuple(sympy.Symbol(f"_r{i}", nonnegative=True) for i in range(chain.n))


def sigma_structure(chain: Chain, block: sympy.Matrix, label: str, column: int) -> SigmaBlock:
    """Classify the columns of a 3 x n Jacobian block for the fused sigma.

    Parameters
    ----------
    chain : Chain
        The chain (stage names, variable symbols).
    block : sympy.Matrix, shape (3, n)
        ``J_w`` (for sigma_r) or ``J_v`` (for sigma_p).
    label, column : str, int
        See :class:`SigmaBlock`.

    Returns
    -------
    SigmaBlock
        ``max_{|e_i| <= r_i} ||block e|| = max over sign vectors s of the
        generators of sqrt(sum_c (|sum_k s_k g_k|_c + box_c)^2)``, exactly.
    """
    out = SigmaBlock(label=label, column=column)
    r = rho_symbols(chain)
    qset = set(chain.symbols)
    groups: list[list[tuple[int, list[sympy.Expr]]]] = []
    box = [sympy.Integer(0)] * 3
    for i, stage in enumerate(chain.stages):
        col = [block[c, i] for c in range(3)]
        nonzero = [c for c in range(3) if not is_structurally_zero(col[c])]
        if not nonzero:
            out.zero.append(stage.name)
        elif len(nonzero) == 1:
            c = nonzero[0]
            box[c] = box[c] + sympy.Abs(col[c]) * r[i]
            out.box_columns.append(stage.name)
        elif not (set().union(*(e.free_symbols for e in col)) & qset):
            for group in groups:
                if are_parallel(group[0][1], col):
                    group.append((i, col))
                    break
            else:
                groups.append([(i, col)])
        else:
            out.generators.append(([r[i].name], [e * r[i] for e in col]))
            out.enumerated.append(stage.name)
    for group in groups:
        i0, c0 = group[0]
        acc = [e * r[i0] for e in c0]
        for j, cj in group[1:]:
            # parallel: align each column with the running sum (sign of the dot product)
            sign = CopySign1(sum((acc[k] * cj[k] for k in range(3)), sympy.Integer(0)))
            acc = [acc[k] + sign * r[j] * cj[k] for k in range(3)]
        names = [chain.stages[i].name for i, _ in group]
        if len(group) > 1:
            out.merged.append(" + ".join(names))
        out.generators.append(([r[i].name for i, _ in group], acc))
        out.enumerated.append(" + ".join(names))
    out.box = box
    return out


# ---------------------------------------------------------------------------
# rendering


def _check_names(chain: Chain) -> None:
    names = [*chain.variables, *chain.parameters, *chain.stage_names]
    for name in names:
        # chain.py validates these; generated code relies on it, so assert again
        assert is_identifier(name), f"name {name!r} is not a validated identifier"
        if name in RESERVED_NAMES:
            raise UsageError(f"chain {chain.name}: the name {name!r} is reserved in generated kernels")
    assert isinstance(chain.name, str) and '"' not in chain.name and "\\" not in chain.name and "\n" not in chain.name


def _half_angle(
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


#: Most output entries per configuration times a function's block factor (see _block_factor).
BLOCK_ENTRIES = 256


def _block_factor(entries: int) -> int:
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


def _function(chain: Chain, printer: KernelPrinter, outputs: list[tuple[str, sympy.Expr]]) -> dict[str, Any]:
    """One cse pass over the outputs of one function, printed.

    Temporaries and outputs are split into those that depend on the joint
    variables (evaluated per block of configurations) and those that do not
    (evaluated once per call, from the parameters and half-widths).
    """
    exprs, angles = _half_angle([sympy.sympify(e) for _, e in outputs], frozenset(chain.symbols))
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
    varying: set[sympy.Basic] = set(chain.symbols)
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
        "variables": [(s.variable, i) for i, s in enumerate(chain.stages) if s.symbol in free],
        "parameters": [name for name, sym in zip(chain.parameters, chain.parameter_symbols) if sym in free],
        "fixed_temps": fixed_temps,
        "block_temps": block_temps,
        "fixed_entries": fixed_entries,
        "block_entries": block_entries,
        "all_varying": len(block_entries) == len(outputs),
        "blocks": _block_factor(len(outputs)),
        "entries": {index: printer.doprint(e) for (index, _), e in zip(outputs, reduced)},
    }


def _context(chain: Chain, simplify: bool, form: str = "auto") -> dict[str, Any]:
    """Template context and template name of *chain*'s module (closed or composed form).

    With ``form="auto"`` the closed form is used when it exists and its Jacobian
    costs no more operations (after cse) than the composed recursion's; the
    choice is a deterministic operation count, so the text is the same on any
    machine.  ``"closed"`` or ``"composed"`` force a form (tests, benchmarks).
    """
    if form not in ("auto", "closed", "composed"):
        raise ValueError(f"form must be 'auto', 'closed' or 'composed', got {form!r}")
    _check_names(chain)
    model = derive(chain, simplify=simplify)
    composed = _composed_context(chain, model)
    if form == "closed":
        model.require_closed("a closed-form kernel")
        closed = _closed_context(chain, model, simplify)
        closed["form_reason"] = f"closed (forced; cost {closed['cost']} operations, composed {composed['cost']})"
        return {**closed, **_common(chain, simplify), "template": "kernel.py.j2"}
    if form == "composed":
        composed["form_reason"] = f"composed (forced; cost {composed['cost']} operations)"
        return {**composed, **_common(chain, simplify), "template": "kernel_composed.py.j2"}
    if model.is_closed:
        closed = _closed_context(chain, model, simplify)
        closed_ops, composed_ops = closed["cost"], composed["cost"]
        if closed_ops <= composed_ops:
            closed["form_reason"] = f"closed (cost {closed_ops} operations; composed {composed_ops})"
            return {**closed, **_common(chain, simplify), "template": "kernel.py.j2"}
        reason = f"composed (cost {composed_ops} operations; closed {closed_ops})"
    else:
        reason = f"composed (closed form over {MAX_TRANSFORM_OPS} operations per frame)"
    composed["form_reason"] = reason
    return {**composed, **_common(chain, simplify), "template": "kernel_composed.py.j2"}


def _common(chain: Chain, simplify: bool) -> dict[str, Any]:
    return {
        "chain_name": chain.name,
        "chain_file": _display_file(chain),
        "n": chain.n,
        "variables": list(chain.variables),
        "stages": list(chain.stage_names),
        "parameters": [(name, repr(float(value))) for name, value in chain.parameters.items()],
        "structure_hash": chain.structure_hash(),
        "kernel_hash": kernel_hash(chain, simplify),
        "source_hash": source_hash(chain, simplify),
        "kinsens_version": __version__,
        "sympy_version": sympy.__version__,
    }


def _closed_context(chain: Chain, model: Model, simplify: bool) -> dict[str, Any]:
    """Context of the closed-form module: one cse pass per function over its closed-form entries."""
    # the half-widths of sigma are scalars computed once per call
    printer = KernelPrinter(scalars=frozenset(chain.parameters), once=frozenset(s.name for s in rho_symbols(chain)))
    n = chain.n
    assert model.position is not None and model.rotation is not None
    position = [(f"{i}", model.position[i, 0]) for i in range(3)]
    rotation = [(f"{i}, {j}", model.rotation[i, j]) for i in range(3) for j in range(3)]
    jac = model.jacobian
    jacobian = [(f"{i}, {j}", jac[i, j]) for i in range(6) for j in range(n)]
    ejac = error_jacobian(model, simplify=simplify)
    error_jac = [(f"{i}, {j}", ejac[i, j]) for i in range(6) for j in range(chain.error_width)]
    blocks = [
        sigma_structure(chain, sympy.Matrix(model.jacobian_w), "sigma_r", 0),
        sigma_structure(chain, sympy.Matrix(model.jacobian_v), "sigma_p", 1),
    ]
    # one cse pass over every output of sigma: generator components and box half-widths
    sigma_outputs: list[tuple[str, sympy.Expr]] = []
    for b, block in enumerate(blocks):
        for g, (_, comps) in enumerate(block.generators):
            sigma_outputs += [(f"g{b}.{g}.{c}", e) for c, e in enumerate(comps)]
        sigma_outputs += [(f"b{b}.{c}", e) for c, e in enumerate(block.box)]
    sigma_fn = _function(chain, printer, sigma_outputs)
    printed = sigma_fn["entries"]
    sigma_blocks = []
    for b, block in enumerate(blocks):
        sigma_blocks.append(
            {
                "label": block.label,
                "column": block.column,
                "zero": block.zero,
                "box_columns": block.box_columns,
                "merged": block.merged,
                "enumerated": block.enumerated,
                "generators": [
                    (cond, *(printed[f"g{b}.{g}.{c}"] for c in range(3)))
                    for g, (cond, _) in enumerate(block.generators)
                ],
                "box": [printed[f"b{b}.{c}"] for c in range(3)],
            }
        )
    sigma_fn["blocks"] = sigma_blocks
    jacobian_fn = _function(chain, printer, jacobian)
    return {
        "sigma_enumerated": max(len(block.generators) for block in blocks),
        "rho_names": [s.name for s in rho_symbols(chain)],
        "position": _function(chain, printer, position),
        "rotation": _function(chain, printer, rotation),
        "jacobian": jacobian_fn,
        "error_jacobian": _function(chain, printer, error_jac),
        **_frame_functions(chain, printer),
        "sigma": sigma_fn,
        "cost": int(jacobian_fn["ops"]),
    }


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
    chain: Chain, i: int, terms: Any, printer: KernelPrinter, names: Any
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
    motion = dh_joint(terms.theta, terms.d)
    factors = [(sympy.Matrix(terms.pre), False), (motion, True), (sympy.Matrix(terms.post), False)]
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
    stage = chain.stages[i]
    eframe = None
    if any(c != 0 for c in stage.error_pivot):
        eframe, f, o = _factor_step(translation(stage.error_pivot), printer, names)
        free |= f
        ops += o
    return {"index": i, "name": stage.name, "joint": stage.joint, "steps": steps, "eframe": eframe}, free, ops


def _motion_code(
    chain: Chain, model: Model, printer: KernelPrinter
) -> tuple[list[list[list[str]]], list[dict[str, Any]], set[sympy.Basic]]:
    """The chain as fixed 4 x 4 matrices between the joints' own motions, for the Jacobian.

    ``base A_0 ... A_{n-1} tool = K_0 M_0 K_1 M_1 ... M_{n-1} K_n`` with ``M_i``
    the part of stage ``i``'s ``Rz(theta) Tz(d)`` that moves with its variable
    (``Rz(theta_var)`` or ``Tz(d_var)``; the fixed rest of theta or d commutes
    with it and joins the next ``K``).  The frame before ``M_i`` has the joint's
    axis as z and a point on it as origin, so the Jacobian needs only these.

    Returns the printed entries of ``K_0 .. K_n`` (numbers where they hold no
    parameter), one entry per stage (revolute: the printed half angle
    ``theta_var / 2`` and its row among the revolute stages; prismatic: the
    printed ``d_var``), and the free symbols used.
    """
    free: set[sympy.Basic] = set()
    fixed = [sympy.Matrix(chain.base_transform) * sympy.Matrix(model.stages[0].pre)]
    motions = []
    row = 0
    for i, terms in enumerate(model.stages):
        q = chain.stages[i].symbol
        after = sympy.Matrix(terms.post)
        after = after * (sympy.Matrix(model.stages[i + 1].pre) if i + 1 < chain.n else sympy.Matrix(chain.tool_transform))
        if terms.joint == "revolute":
            rest, moving = terms.theta.as_independent(q, as_Add=True)
            fixed.append(dh_joint(rest, terms.d) * after)
            free |= moving.free_symbols
            motions.append({"index": i, "revolute": True, "row": row, "half": printer.doprint(moving / 2)})
            row += 1
        else:
            rest, moving = terms.d.as_independent(q, as_Add=True)
            fixed.append(dh_joint(terms.theta, rest) * after)
            free |= moving.free_symbols
            motions.append({"index": i, "revolute": False, "shift": printer.doprint(moving)})

    def entry(e: sympy.Expr) -> str:
        nonlocal free
        e = sympy.sympify(e)
        if not e.free_symbols:
            return repr(float(e))
        free |= e.free_symbols
        return printer.doprint(e)

    matrices = [[[entry(m[r, c]) for c in range(4)] for r in range(4)] for m in fixed]
    return matrices, motions, free


def _frame_functions(chain: Chain, printer: KernelPrinter) -> dict[str, Any]:
    """The printed ``stage_transforms`` and ``error_pivots`` functions and the error columns' layout.

    ``stage_transforms``: the base transform, every stage's ``placement
    Motion(axis, motion)`` and the tool transform, (n + 2, 4, 4); the chain is
    their product.  ``error_pivots``: every stage's error pivot in its frame (n, 3).
    """
    outputs: list[tuple[str, sympy.Expr]] = []
    mats = [sympy.Matrix(chain.base_transform)]
    mats += [sympy.Matrix(st.placement) * joint_transform(st.joint, st.axis, st.motion) for st in chain.stages]
    mats.append(sympy.Matrix(chain.tool_transform))
    for k, m in enumerate(mats):
        outputs += [(f"{k}, {r}, {c}", m[r, c]) for r in range(4) for c in range(4)]
    pivots = [(f"{i}, {k}", st.error_pivot[k]) for i, st in enumerate(chain.stages) for k in range(3)]
    slots = [list(st.error_slots) for st in chain.stages]
    offsets = [sum(len(x) for x in slots[:i]) for i in range(chain.n)]
    return {
        "stage_transforms": _function(chain, printer, outputs),
        "error_pivots": _function(chain, printer, pivots),
        "error_slots": slots,
        "error_offsets": offsets,
        "error_width": chain.error_width,
    }


def _composed_context(chain: Chain, model: Model) -> dict[str, Any]:
    """Context of the composed module: the recursion over column vectors, J and the error Jacobian
    from the stage frames, and the stage transforms."""
    printer = KernelPrinter(scalars=frozenset(chain.parameters))
    names = sympy.numbered_symbols("_x")
    stages = []
    free: set[sympy.Basic] = set()
    ops = 0
    for i, terms in enumerate(model.stages):
        code, f, o = _stage_code(chain, i, terms, printer, names)
        stages.append(code)
        free |= f
        ops += o
    # the base and tool transforms ([base], [tool]; identity unless given) are factors too
    ends = {}
    for key, m in (("base", chain.base_transform), ("tool", chain.tool_transform)):
        ends[key] = []
        if sympy.Matrix(m) != sympy.eye(4):
            step, f, o = _factor_step(sympy.Matrix(m), printer, names)
            ends[key].append(step)
            free |= f
            ops += o
    matrices, motions, f = _motion_code(chain, model, printer)
    free |= f
    rates = []
    for i, terms in enumerate(model.stages):
        free |= terms.rate.free_symbols
        rates.append(printer.doprint(terms.rate))
    ops += 12 * chain.n
    jac = {
        "stages": stages,
        "base_steps": ends["base"],
        "tool_steps": ends["tool"],
        "variables": [(s.variable, i) for i, s in enumerate(chain.stages) if s.symbol in free],
        "parameters": [name for name, sym in zip(chain.parameters, chain.parameter_symbols) if sym in free],
        "rates": rates,
        "matrices": matrices,
        "motions": motions,
        "n_revolute": sum(1 for m in motions if m["revolute"]),
        "unit_rates": all(r == sympy.Integer(1) for r in (t.rate for t in model.stages)),
        "revolute": [i for i, s in enumerate(chain.stages) if s.joint == "revolute"],
        "prismatic": [i for i, s in enumerate(chain.stages) if s.joint == "prismatic"],
    }
    return {
        "jacobian": jac,
        **_frame_functions(chain, printer),
        "cost": int(ops),
    }


def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(templates_dir())),
        undefined=jinja2.StrictUndefined,
        autoescape=False,
        keep_trailing_newline=True,
        trim_blocks=False,
        lstrip_blocks=False,
    )


def render(chain: Chain, simplify: bool | None = None, *, form: str = "auto") -> str:
    """The full text of *chain*'s kernel module (header + body).

    Parameters
    ----------
    chain : Chain
        A validated chain.
    simplify : bool, optional
        Generate from simplified expressions (default: :func:`default_simplify`).
    form : {"auto", "closed", "composed"}, default "auto"
        Kernel form: closed-form entries, or a forward recursion over the
        stages; ``"auto"`` picks by operation count (see :func:`_context`) and
        records the choice in the header (``kernel-form``).

    Returns
    -------
    str
        Python source importing numpy only.
    """
    simplify = default_simplify(chain) if simplify is None else simplify
    ctx = _context(chain, simplify, form)
    env = _environment()
    body = env.get_template(ctx["template"]).render(**ctx)
    if not body.endswith("\n"):
        body += "\n"
    header = env.get_template("header.py.j2").render(**ctx, body_hash=_sha256(body))
    if not header.endswith("\n"):
        header += "\n"
    return header + body


def module_path(chain: Chain, out_dir: str | Path) -> Path:
    """Where *chain*'s module goes in *out_dir*."""
    return Path(out_dir) / f"{chain.module_name}.py"


def generate(chain: Chain, out_dir: str | Path | None = None, simplify: bool | None = None) -> Path:
    """Generate *chain*'s kernel module into *out_dir* (atomically).

    Parameters
    ----------
    chain : Chain
        A validated chain.
    out_dir : str or Path, optional
        Output folder (default: :func:`kinsens.core.resources.generated_dir`).
    simplify : bool, optional
        See :func:`render`.

    Returns
    -------
    Path
        The module written (left untouched when its text is already current).
    """
    path = module_path(chain, generated_dir() if out_dir is None else out_dir)
    # the committed kernels may live inside the installed package (a wheel): only there
    committed = out_dir is None or _same_folder(out_dir, generated_dir())
    check_output(path, inside_package=committed)
    text = render(chain, simplify)
    try:
        if read_regular(path, 1 << 24).decode("utf-8") == text:
            return path
    except (OSError, UnicodeDecodeError):
        pass
    write_atomic(path, text, mkdir=True, inside_package=committed)
    return path


def _same_folder(a: str | Path, b: str | Path) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError, ValueError):
        return False


def read_header(path: str | Path) -> dict[str, str] | None:
    """The ``# key: value`` header of a kernel module, with ``body-ok`` ("yes"/"no").

    Returns None when the file is missing or has no kinsens header.
    """
    try:
        text = read_regular(path, MAX_MODULE_BYTES).decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    return parse_header(text)


#: Largest kernel module read (bytes); a longer file is not a kinsens kernel.
MAX_MODULE_BYTES = 1 << 26


def parse_header(text: str) -> dict[str, str] | None:
    """The header of kernel-module *text*, with ``body-ok`` (see :func:`read_header`)."""
    if len(text) > MAX_MODULE_BYTES:
        return None
    lines = text.splitlines(keepends=True)
    header: dict[str, str] = {}
    count = 0
    for line in lines:
        if not line.startswith("# "):
            break
        count += 1
        key, sep, value = line[2:].partition(": ")
        if sep:
            header[key.strip()] = value.strip()
    if not all(k in header for k in _HEADER_KEYS):
        return None
    body = "".join(lines[count:])
    header["body-ok"] = "yes" if _sha256(body) == header["body-hash"] else "no"
    return header


def check_module(chain: Chain, path: str | Path, simplify: bool | None = None) -> str | None:
    """Why the module at *path* is not current for *chain*, or None when it is.

    Compares hashes only (no symbolic work): the header's ``source-hash``
    with :func:`source_hash`, and the body with its ``body-hash``.
    """
    header = read_header(path)
    if header is None:
        return "missing" if not Path(path).exists() else "not a kinsens kernel (no valid header)"
    if header["source-hash"] != source_hash(chain, simplify):
        return "stale (source-hash differs: the chain, templates, printer or versions changed)"
    if header["body-ok"] != "yes":
        return "edited by hand (body-hash differs)"
    return None
