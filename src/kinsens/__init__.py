"""kinsens: how the small errors of each stage in a stack of stages add up at the tool.

Pipeline (one module per concept):

* :mod:`kinsens.chain`     chain files (TOML D-H tables) -> validated :class:`Chain`
* :mod:`kinsens.expr`      safe expression parsing (ast whitelist -> sympy)
* :mod:`kinsens.units`     quantities with units (pint) -> SI
* :mod:`kinsens.symbolic`  closed-form d, R, J_v, J_w (sympy) -> :class:`Model`
* :mod:`kinsens.paper`     the source paper's equations and the comparison with them
* :mod:`kinsens.printer`, :mod:`kinsens.codegen`  numpy kernels in ``generated/``
* :mod:`kinsens.kernels`   loading kernels (built-in, or generated into a user cache)
* :mod:`kinsens.sensitivity`  sigma_r, sigma_p for batches of configurations
* :mod:`kinsens.workspace` certified worst case over the workspace
* :mod:`kinsens.reproduce`, :mod:`kinsens.montecarlo`, :mod:`kinsens.reports`, :mod:`kinsens.cli`
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

from .chain import Chain, Stage, load_chain
from .errors import ChainError, KinsensError, UsageError
from .symbolic import Model, derive

if TYPE_CHECKING:  # pragma: no cover
    from .kernels import jacobian
    from .sensitivity import sigma
    from .workspace import WorstCase, worst_case

__all__ = [
    "__version__",
    "Chain",
    "Stage",
    "Model",
    "ChainError",
    "UsageError",
    "KinsensError",
    "load_chain",
    "derive",
    "jacobian",
    "sigma",
    "worst_case",
    "WorstCase",
]

# numeric entry points are imported on first use, so `import kinsens` stays light
_LAZY = {
    "jacobian": ("kinsens.kernels", "jacobian"),
    "sigma": ("kinsens.sensitivity", "sigma"),
    "worst_case": ("kinsens.workspace", "worst_case"),
    "WorstCase": ("kinsens.workspace", "WorstCase"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'kinsens' has no attribute {name!r}")
