"""Loading the generated numpy kernels of a chain.

:func:`load` returns a :class:`Kernel`: the chain's generated module (see
:mod:`kinsens.codegen`) with the chain's parameter values bound as defaults.

Where the module comes from:

1. the committed kernels of the built-in chains in
   :func:`kinsens.core.resources.generated_dir` (``generated/`` in a checkout);
2. else the user cache: ``$KINSENS_CACHE`` if set, else the platform cache
   folder (``platformdirs.user_cache_dir("kinsens")``), file
   ``<module>_<kernel-hash[:16]>.py``;
3. else it is generated into the user cache (atomically: temporary file, then
   rename) and imported from there.

A module is used only when its header's ``kernel-hash`` equals
:func:`kinsens.codegen.render.kernel_hash` of the chain (the chain's structure, the
templates, the printer settings and the versions: everything that determines
the code) and its body matches its ``body-hash``: a stale or edited kernel is
never used.  Parameter values, travels and repeatabilities are not part of the
kernel: they are passed at call time, so chains that differ only in them share
one module (one import per process).
"""

from __future__ import annotations

import importlib.util
import os
import threading
import weakref
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType, ModuleType
from typing import Any

import numpy as np

from kinsens.codegen import render as codegen
from kinsens.core.fileio import write_atomic
from kinsens.core.resources import generated_dir
from kinsens.model.chain import Chain

__all__ = ["Kernel", "load", "load_module", "jacobian", "cache_dir", "candidates", "evaluate_chunked"]

_MODULES: dict[str, ModuleType] = {}
_KERNELS: dict[Chain, Kernel] = {}  # per chain (frozen, hashable): no hashing of templates per call
_LOCK = threading.RLock()
#: id(chain) -> (weak reference to the chain, its kernel): hashing a chain costs microseconds
_BY_ID: dict[int, tuple[weakref.ref[Chain], Kernel, dict[Chain, Kernel]]] = {}


def cache_dir() -> Path:
    """Folder of the kernels generated at run time: ``$KINSENS_CACHE`` or the platform cache."""
    env = os.environ.get("KINSENS_CACHE")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("kinsens"))


def _usable(path: Path, expected: str) -> bool:
    header = codegen.read_header(path)
    return header is not None and header["kernel-hash"] == expected and header["body-ok"] == "yes"


def _import(path: Path, expected: str) -> ModuleType:
    name = f"kinsens_kernel_{path.stem}_{expected[:12]}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - importlib always finds a .py
        raise ImportError(f"cannot import kernel {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if getattr(module, "KERNEL_HASH", None) != expected:
        raise ImportError(f"kernel {path} changed while it was imported")
    return module


def candidates(chain: Chain) -> tuple[Path, Path]:
    """The committed-kernel path and the user-cache path for *chain*."""
    kh = codegen.kernel_hash(chain)
    return (
        codegen.module_path(chain, generated_dir()),
        cache_dir() / f"{chain.module_name}_{kh[:16]}.py",
    )


def load_module(chain: Chain) -> ModuleType:
    """The generated module for *chain*'s structure (imported once per process).

    Parameters
    ----------
    chain : Chain
        A validated chain.

    Returns
    -------
    module
        With ``position``, ``rotation``, ``jacobian``, ``sigma`` and the
        constants ``VARIABLES``, ``STAGES``, ``PARAMETERS`` (defaults of the
        chain it was generated from), ``SOURCE_HASH``, ``STRUCTURE_HASH``,
        ``KERNEL_HASH``, ``SIGMA_ENUMERATED``.
    """
    kh = codegen.kernel_hash(chain)
    with _LOCK:
        module = _MODULES.get(kh)
        if module is not None:
            return module
        committed, cached = candidates(chain)
        for path in (committed, cached):
            if _usable(path, kh):
                module = _import(path, kh)
                break
        else:
            write_atomic(cached, codegen.render(chain), mkdir=True)
            module = _import(cached, kh)
        _MODULES[kh] = module
        return module


class Kernel:
    """A chain's generated kernel with the chain's parameter values as defaults.

    Attributes
    ----------
    chain : Chain
        The chain.
    module : module
        The generated module (shared by every chain of the same structure).
    VARIABLES, STAGES : tuple of str
        Joint variables (columns of Q) and stage names (entries of rho).
    PARAMETERS : Mapping[str, float]
        The chain's parameter values, metres (the call-time defaults).
    SOURCE_HASH, STRUCTURE_HASH, KERNEL_HASH : str
        Of the module (``STRUCTURE_HASH`` equals ``chain.structure_hash()``).
    SIGMA_ENUMERATED : int
        Most columns the fused sigma enumerates by sign vectors.
    """

    def __init__(self, chain: Chain, module: ModuleType):
        self.chain = chain
        self.module = module
        self.n = chain.n
        self.VARIABLES: tuple[str, ...] = module.VARIABLES
        self.STAGES: tuple[str, ...] = module.STAGES
        self.PARAMETERS: Mapping[str, float] = MappingProxyType(dict(chain.parameters))
        self.SOURCE_HASH: str = module.SOURCE_HASH
        self.STRUCTURE_HASH: str = module.STRUCTURE_HASH
        self.KERNEL_HASH: str = module.KERNEL_HASH
        self.SIGMA_ENUMERATED: int = module.SIGMA_ENUMERATED
        defaults = dict(chain.parameters)
        self._defaults: dict[str, Any] | None = None if defaults == dict(module.PARAMETERS) else defaults

    def _params(self, params: Mapping[str, Any] | None) -> dict[str, Any] | None:
        if not params:
            # None lets the module use its own defaults when they are the chain's values
            return self._defaults
        values: dict[str, Any] = dict(self.chain.parameters)
        values.update(params)
        return values

    def position(self, Q: Any, params: Mapping[str, Any] | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """End-effector position, (N, 3) or (3,), metres, D-H frame 0."""
        return self.module.position(Q, self._params(params), out)

    def rotation(self, Q: Any, params: Mapping[str, Any] | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """End-effector orientation, (N, 3, 3) or (3, 3), D-H frame 0."""
        return self.module.rotation(Q, self._params(params), out)

    def jacobian(self, Q: Any, params: Mapping[str, Any] | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Jacobian [J_v; J_w], (N, 6, n) or (6, n), D-H frame 0."""
        return self.module.jacobian(Q, self._params(params), out)

    def sigma(
        self, Q: Any, rho: Any, params: Mapping[str, Any] | None = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Exact (sigma_r [rad], sigma_p [m]), (N, 2) or (2,), for half-widths *rho* (n,)."""
        return self.module.sigma(Q, rho, self._params(params), out)

    def __repr__(self) -> str:
        return f"<kinsens kernel of {self.chain.name} from {getattr(self.module, '__file__', '?')}>"


def load(chain: Chain) -> Kernel:
    """The numeric kernel of *chain* (generated numpy code).

    Parameters
    ----------
    chain : Chain
        A validated chain.

    Returns
    -------
    Kernel
        ``position(Q, params=None, out=None)``, ``rotation(...)``,
        ``jacobian(...)`` and ``sigma(Q, rho, params=None, out=None)``, with
        the chain's parameter values as defaults.  Chains differing only in
        parameter values, travels or repeatabilities share one module.
    """
    hit = _BY_ID.get(id(chain))
    if hit is not None and hit[0]() is chain and hit[2] is _KERNELS:  # the same object again: no hashing
        return hit[1]
    with _LOCK:
        kernel = _KERNELS.get(chain)
        if kernel is None:
            kernel = Kernel(chain, load_module(chain))
            _KERNELS[chain] = kernel
        key = id(chain)
        _BY_ID[key] = (weakref.ref(chain, lambda _, key=key, table=_BY_ID: table.pop(key, None)), kernel, _KERNELS)
        return kernel


def jacobian(chain: Chain, Q: Any) -> np.ndarray:
    """Jacobian ``[J_v; J_w]`` of *chain* at configurations *Q*.

    Parameters
    ----------
    chain : Chain
    Q : array_like, shape (N, n) or (n,)
        Joint values in SI (metres, radians), in stage order.

    Returns
    -------
    ndarray, shape (N, 6, n) or (6, n)
        Rows vx vy vz wx wy wz, in D-H frame 0, with the chain's parameter values.
    """
    return load(chain).jacobian(Q)


def evaluate_chunked(
    func: Callable[..., np.ndarray],
    Q: Any,
    *args: Any,
    chunk: int = 1 << 16,
    out: np.ndarray | None = None,
    **kwargs: Any,
) -> np.ndarray:
    """Evaluate a kernel function over a large batch in chunks (bounded memory).

    Parameters
    ----------
    func : callable
        A kernel function taking ``(Q, *args, out=..., **kwargs)``, e.g.
        ``load(chain).sigma`` or ``load(chain).jacobian``.
    Q : array_like, shape (N, n)
        Configurations.
    *args
        Further positional arguments (e.g. ``rho`` for sigma).
    chunk : int, default 65536
        Configurations per call; the temporaries of one call are about
        ``chunk * 8`` bytes each.
    out : ndarray, optional
        Output of shape (N, ...) to fill (allocated when None).
    **kwargs
        Passed to *func* (e.g. ``params``).

    Returns
    -------
    ndarray
        The same as ``func(Q, *args, **kwargs)``, written chunk by chunk.
    """
    q = np.asarray(Q, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"Q must have shape (N, n), got {q.shape}")
    if chunk < 1:
        raise ValueError("chunk must be positive")
    if out is None:
        tail = func(q[:0], *args, **kwargs).shape[1:]
        out = np.empty((q.shape[0], *tail))
    for start in range(0, q.shape[0], chunk):
        stop = min(start + chunk, q.shape[0])
        func(q[start:stop], *args, out=out[start:stop], **kwargs)
    return out
