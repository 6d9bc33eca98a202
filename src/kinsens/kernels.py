"""Numeric kernels of a chain (interim implementation: sympy lambdify per entry).

TO BE REPLACED by the generated-kernel loader (issue 3): ``load(chain)`` will
return the generated module for the chain.  The interface below is the one
the rest of kinsens uses and stays.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from .chain import Chain
from .symbolic import derive

__all__ = ["load", "jacobian"]


class _Kernel:
    def __init__(self, chain: Chain):
        model = derive(chain)
        self.chain = chain
        self.n = chain.n
        args = [*chain.symbols, *chain.parameter_symbols]
        self._pos = [sympy.lambdify(args, e, "numpy") for e in model.position]
        self._rot = [sympy.lambdify(args, e, "numpy") for e in model.rotation]
        self._jac = [sympy.lambdify(args, e, "numpy") for e in model.jacobian]
        self.defaults = dict(chain.parameters)

    def _eval(self, funcs: list[Any], shape: tuple[int, ...], Q: Any, params: Any) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        single = Q.ndim == 1
        Q2 = np.atleast_2d(Q)
        p = dict(self.defaults)
        if params:
            p.update(params)
        cols = [Q2[:, i] for i in range(self.n)] + [np.asarray(p[k], float) for k in self.defaults]
        out = np.empty((Q2.shape[0], int(np.prod(shape))))
        for k, f in enumerate(funcs):
            out[:, k] = np.broadcast_to(f(*cols), (Q2.shape[0],))
        out = out.reshape((Q2.shape[0], *shape))
        return out[0] if single else out

    def position(self, Q: Any, params: Any = None, out: Any = None) -> np.ndarray:
        return self._eval(self._pos, (3,), Q, params)

    def rotation(self, Q: Any, params: Any = None, out: Any = None) -> np.ndarray:
        return self._eval(self._rot, (3, 3), Q, params)

    def jacobian(self, Q: Any, params: Any = None, out: Any = None) -> np.ndarray:
        return self._eval(self._jac, (6, self.n), Q, params)


@lru_cache(maxsize=32)
def load(chain: Chain) -> _Kernel:
    """Numeric kernel of *chain* (position, rotation, jacobian over batches)."""
    return _Kernel(chain)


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
    return load(chain).jacobian(Q, dict(chain.parameters))
