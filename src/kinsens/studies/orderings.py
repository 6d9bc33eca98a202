"""The orderings a design's ``[search]`` constraints allow: counted exactly, made one at a time.

Positions are filled from the bottom; a position that ``fixed`` gives to a
stage takes that stage, any other takes a stage that ``fixed`` does not
place, and a stage goes in only when every stage it must sit ``above`` is
already below.  The number of ways to complete each set of placed stages is
counted once (a dynamic program over those sets), so the count is exact
without listing the orderings, and the listing never enters a dead end: a
design of 10 stages with 8 fixed costs its 2 orderings, not 10!.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from functools import lru_cache

__all__ = ["Orderings"]


class Orderings:
    """The orderings of *n* stages (indices) allowed by fixed positions and ``above`` pairs.

    Parameters
    ----------
    n : int
        Number of stages (at most a few dozen; the sets of placed stages are bit masks).
    fixed : sequence of (int, int)
        ``(stage, position)``, positions from 0 at the bottom.
    above : sequence of (int, int)
        ``(upper, lower)``: *upper* sits somewhere above *lower*.
    """

    def __init__(self, n: int, fixed: Sequence[tuple[int, int]], above: Sequence[tuple[int, int]]):
        self.n = n
        self.full = (1 << n) - 1
        self.fixed_at = {p: i for i, p in fixed}
        placed_by_fixed = {i for i, _ in fixed}
        self.free = [i for i in range(n) if i not in placed_by_fixed]
        self.below = [0] * n
        for upper, lower in above:
            self.below[upper] |= 1 << lower
        self.has_above = bool(above)
        self._completions = lru_cache(maxsize=None)(self._count_from)

    def _candidates(self, mask: int) -> list[int]:
        """The stages that may take the next position above the stages of *mask*, lowest index first."""
        k = mask.bit_count()
        pool = [self.fixed_at[k]] if k in self.fixed_at else self.free
        return [i for i in pool if not mask >> i & 1 and not self.below[i] & ~mask]

    def _count_from(self, mask: int) -> int:
        if mask == self.full:
            return 1
        return sum(self._completions(mask | 1 << i) for i in self._candidates(mask))

    def count(self) -> int:
        """The exact number of allowed orderings."""
        if not self.has_above and all(0 <= p < self.n for p in self.fixed_at):
            return math.factorial(len(self.free))  # the free stages in the free positions, any order
        return self._completions(0)

    def __iter__(self) -> Iterator[tuple[int, ...]]:
        """Every allowed ordering (stage indices, bottom first), in lexicographic order."""
        order: list[int] = []

        def walk(mask: int) -> Iterator[tuple[int, ...]]:
            if mask == self.full:
                yield tuple(order)
                return
            for i in self._candidates(mask):
                nxt = mask | 1 << i
                if self._completions(nxt):  # never into a dead end
                    order.append(i)
                    yield from walk(nxt)
                    order.pop()

        yield from walk(0)
