"""Certified worst case of the sensitivity indices over the workspace.

Layers, bottom to top (each module imports only those above it in this list):

* :mod:`~kinsens.analysis.worstcase.config`       :class:`SearchConfig`: every cap, tolerance and work unit
* :mod:`~kinsens.analysis.worstcase.exact`        exact values: parameters as rationals, points inside travels
* :mod:`~kinsens.analysis.worstcase.trig`         canonical forms modulo sin^2 + cos^2 = 1, harmonic forms
* :mod:`~kinsens.analysis.worstcase.derivatives`  exact derivatives of the column and Gram entries
* :mod:`~kinsens.analysis.worstcase.near`         near identities: decimal constants' residues split off, bounded
* :mod:`~kinsens.analysis.worstcase.polygon`      the polygon bound: multi-affine forms, maxima at vertices
* :mod:`~kinsens.analysis.worstcase.structure`    structure proofs: rigid motions, symmetries, sums, convexity
* :mod:`~kinsens.analysis.worstcase.prep`         the preparation types, one per path
* :mod:`~kinsens.analysis.worstcase.reach`        link-length reach of the columns, a column's own preparation
* :mod:`~kinsens.analysis.worstcase.gram`         the symbolic preparation of one index (cached)
* :mod:`~kinsens.analysis.worstcase.bounders`     the :class:`Bounder` protocol, the bounders and their picker
* :mod:`~kinsens.analysis.worstcase.results`      :class:`IndexMax`, :class:`WorstCase`
* :mod:`~kinsens.analysis.worstcase.branch`       the branch and bound, seeds and local searches
* :mod:`~kinsens.analysis.worstcase.floors`       triangle-inequality ceilings (columns', groups')
* :mod:`~kinsens.analysis.worstcase.composed`     chains without a closed form
* :mod:`~kinsens.analysis.worstcase.search`       the entry points: :func:`worst_case`, :func:`maximize_index`
"""

from kinsens.analysis.worstcase.bounders import Bounder
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG, SearchConfig
from kinsens.analysis.worstcase.gram import MAX_ENUMERATED, clear_caches
from kinsens.analysis.worstcase.search import (
    DEFAULT_TIME_LIMIT,
    DEFAULT_WORK,
    RTOL,
    IndexMax,
    WorstCase,
    maximize_index,
    prepare,
    worst_case,
)
from kinsens.analysis.worstcase.trig import trig_canonical

__all__ = [
    "WorstCase",
    "IndexMax",
    "worst_case",
    "prepare",
    "maximize_index",
    "trig_canonical",
    "MAX_ENUMERATED",
    "RTOL",
    "DEFAULT_WORK",
    "DEFAULT_TIME_LIMIT",
    "SearchConfig",
    "DEFAULT_CONFIG",
    "Bounder",
    "clear_caches",
]
