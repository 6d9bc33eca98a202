"""Design sweeps: the certified worst case as one parameter or one stage's repeatability changes.

One chain per value (:meth:`~kinsens.model.chain.Chain.with_parameters` or
:meth:`~kinsens.model.chain.Chain.with_repeatabilities`), each through
:func:`kinsens.analysis.worstcase.search.worst_case`; :func:`kinsens.plots.plot_sweep` draws
the result.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain

__all__ = ["SWEEP_KEYS", "design_sweep"]

#: The arrays of a sweep, in order: the swept values and the worst case's figures.
SWEEP_KEYS = ("values", "sigma_p", "sigma_r", "bound_p", "bound_r", "certified")


def design_sweep(
    chain: Chain,
    values: Sequence[float],
    *,
    parameter: str | None = None,
    stage: str | None = None,
    active: str | Iterable[str] | None = None,
) -> dict[str, np.ndarray]:
    """Certified worst case as one parameter or one stage's repeatability changes.

    Parameters
    ----------
    chain : Chain
    values : sequence of float
        SI values of the parameter (m) or repeatability (m or rad).
    parameter : str, optional
        Parameter name (e.g. ``"l2"``), varied with :meth:`Chain.with_parameters`.
    stage : str, optional
        Stage name (e.g. ``"tilt"``) whose repeatability varies
        (:meth:`Chain.with_repeatabilities`).  Exactly one of the two.
    active : None, str or iterable of str

    Returns
    -------
    dict of ndarray, each shape (len(values),)
        ``values`` (SI), ``sigma_p`` [m], ``sigma_r`` [rad], ``bound_p``,
        ``bound_r`` and ``certified`` (bool).
    """
    from kinsens.analysis.worstcase.search import worst_case

    if (parameter is None) == (stage is None):
        raise UsageError("give exactly one of parameter= and stage=")
    rows = []
    for v in values:
        c = chain.with_parameters({parameter: float(v)}) if parameter is not None else chain.with_repeatabilities({stage: float(v)})  # type: ignore[dict-item]
        w = worst_case(c, active)
        rows.append((float(v), w.sigma_p, w.sigma_r, w.bound_p, w.bound_r, bool(w.certified)))
    arr = list(zip(*rows)) if rows else [[]] * 6
    return {k: np.asarray(a, dtype=bool if k == "certified" else float) for k, a in zip(SWEEP_KEYS, arr)}
