"""Certified worst case of the sensitivity indices over the workspace.

* :mod:`~kinsens.analysis.worstcase.gram`      symbolic preparation (Gram matrix, symmetries)
* :mod:`~kinsens.analysis.worstcase.bounders`  interval bounds over batches of boxes
* :mod:`~kinsens.analysis.worstcase.search`    the branch and bound and :func:`worst_case`
"""

from kinsens.analysis.worstcase.gram import MAX_ENUMERATED, trig_canonical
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

__all__ = ["WorstCase", "IndexMax", "worst_case", "prepare", "maximize_index", "trig_canonical", "MAX_ENUMERATED", "RTOL", "DEFAULT_WORK", "DEFAULT_TIME_LIMIT"]
