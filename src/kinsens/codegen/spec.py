"""What a kernel module is generated from: one frozen :class:`KernelSpec`, and the hashes that name it.

:func:`kernel_spec` asks the model once, for the chain derived once
(:func:`kinsens.model.derivation.derivation`), and adds what only code
generation knows: the chain file as a header shows it and the two hashes of
the module.  :func:`kinsens.codegen.render.render_spec` prints a spec and asks
nothing of the chain or the model.

The hashes (sha256, recorded in every module's header; see
:mod:`kinsens.codegen.render`):

``source-hash`` (:func:`source_hash`)
    over everything that determines the text: the canonical chain content
    (:meth:`Chain.canonical`), the displayed chain file, the templates, the
    printer settings, the simplification flag and the kinsens, codegen and
    sympy versions.
``kernel-hash`` (:func:`kernel_hash`)
    the same with the chain's *structure* (:meth:`Chain.structure`, the text of
    :meth:`Chain.structure_key`) instead of its whole content: it determines
    the code of the functions, which does not depend on parameter values,
    travels or repeatabilities.  :mod:`kinsens.codegen.kernels` keys its
    cache on it.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sympy

from kinsens.codegen.printer import PRINTER_SETTINGS, PRINTER_VERSION, is_printable_name
from kinsens.core.errors import UsageError
from kinsens.core.resources import chains_dir, templates_dir
from kinsens.core.version import __version__
from kinsens.model.chain import Chain
from kinsens.model.derivation import Derivation, Identity, derivation, identity

__all__ = [
    "CODEGEN_VERSION",
    "TEMPLATES",
    "RESERVED_NAMES",
    "KernelSpec",
    "kernel_spec",
    "default_simplify",
    "kernel_hash",
    "source_hash",
]

#: Bump when the generation logic changes (part of every hash).
CODEGEN_VERSION = 5
#: Template files (in :func:`kinsens.core.resources.templates_dir`), all part of every hash.
TEMPLATES = ("header.py.j2", "kernel.py.j2", "kernel_composed.py.j2", "_helpers.py.j2", "_macros.py.j2")
#: Names a chain may not use because the generated code needs them.
RESERVED_NAMES = frozenset({"numpy"})


@dataclass(frozen=True)
class KernelSpec:
    """Everything a chain's kernel module is printed from.

    Attributes
    ----------
    derivation : Derivation
        The chain derived once: identity, layout, model, Jacobians, column
        structure, factors (:class:`kinsens.model.derivation.Derivation`).
    file : str
        The chain's file as the header shows it: one line of printable ASCII.
    kernel_hash, source_hash : str
        See the module docstring.
    """

    derivation: Derivation
    file: str
    kernel_hash: str
    source_hash: str


def kernel_spec(chain: Chain, simplify: bool | None = None) -> KernelSpec:
    """The :class:`KernelSpec` of *chain* (derives it: seconds for a long or general chain).

    Parameters
    ----------
    chain : Chain
        A validated chain.
    simplify : bool, optional
        Generate from simplified expressions (default: :func:`default_simplify`).

    Raises
    ------
    UsageError
        When the chain uses a name the generated code needs (:data:`RESERVED_NAMES`).
    """
    _check_names(identity(chain))  # before the derivation, which can take seconds
    d = derivation(chain, simplify)
    return KernelSpec(
        derivation=d,
        file=_display_file(d.identity.file),
        kernel_hash=_kernel_hash(d.identity, d.simplify),
        source_hash=_source_hash(d.identity, d.simplify),
    )


def default_simplify(chain: Chain) -> bool:
    """Whether kernels of *chain* are generated from trigsimp-simplified expressions.

    True for the built-in chains' structures (simplification takes about a
    second and gives short, readable code); False otherwise, because
    ``trigsimp`` of a general chain can take minutes.  Both are exact.  (The
    default of :func:`kinsens.model.derivation.derivation`.)
    """
    return identity(chain).builtin


def source_hash(chain: Chain, simplify: bool | None = None) -> str:
    """sha256 over everything that determines the text of *chain*'s module."""
    ident = identity(chain)
    return _source_hash(ident, ident.builtin if simplify is None else simplify)


def kernel_hash(chain: Chain, simplify: bool | None = None) -> str:
    """sha256 over everything that determines the code of *chain*'s kernel functions."""
    ident = identity(chain)
    return _kernel_hash(ident, ident.builtin if simplify is None else simplify)


def _source_hash(ident: Identity, simplify: bool) -> str:
    chain = json.loads(ident.canonical)
    return _digest({"chain": chain, "file": _display_file(ident.file), "simplify": simplify, **_tooling()})


def _kernel_hash(ident: Identity, simplify: bool) -> str:
    return _digest({"structure": json.loads(ident.structure), "simplify": simplify, **_tooling()})


def _digest(payload: Any) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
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


def _display_file(file: str | None) -> str:
    """The chain's file as written into a header comment: one line of printable ASCII.

    A file path is user text that reaches generated source: a newline in it
    would end the comment and start code.  Paths of anything but plain
    characters are written as a JSON string (escapes for newlines, quotes and
    every non-ASCII character).
    """
    if file is None:
        return "<memory>"
    shown = file
    try:
        path = Path(file).resolve()
        base = chains_dir().resolve()
        if path.parent == base:
            shown = f"kinsens/chains/{path.name}"
    except (OSError, ValueError):  # pragma: no cover - unreadable path
        pass
    if _PLAIN_PATH.fullmatch(shown):
        return shown
    return json.dumps(shown, ensure_ascii=True)


_PLAIN_PATH = re.compile(r"[A-Za-z0-9_./+~-]{0,1000}")


def _check_names(ident: Identity) -> None:
    for name in (*ident.variables, *ident.parameter_names, *ident.stage_names):
        # chain.py validates these; generated code relies on it, so check again as the printer needs them
        assert is_printable_name(name), f"name {name!r} is not a validated identifier"
        if name in RESERVED_NAMES:
            raise UsageError(f"chain {ident.name}: the name {name!r} is reserved in generated kernels")
    name = ident.name
    assert isinstance(name, str) and '"' not in name and "\\" not in name and "\n" not in name
