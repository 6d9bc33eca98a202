"""The knobs of the worst-case engine: size caps, tolerances and work accounting, in one frozen record.

Every step of the engine reads its caps and tolerances from a :class:`SearchConfig`
passed down from the public entry points (:func:`~kinsens.analysis.worstcase.worst_case`,
:func:`~kinsens.analysis.worstcase.maximize_index`, :func:`~kinsens.analysis.worstcase.prepare`,
:func:`~kinsens.analysis.worstcase.search.maximize_prepared`); None there means
:data:`DEFAULT_CONFIG`, whose values are those the engine was tuned with.

Each field belongs to one stage, recorded in its metadata:

* ``"structure"``: read while the canonical Gram entries of a kinematic form are formed
  (:mod:`~kinsens.analysis.worstcase.structure`, :mod:`~kinsens.analysis.worstcase.near`);
* ``"preparation"``: read while one index is prepared for given parameter values
  (:mod:`~kinsens.analysis.worstcase.gram`);
* ``"search"``: read by the bounders and the branch and bound only.

The caches key on :meth:`SearchConfig.structure_key` and :meth:`SearchConfig.preparation_key`,
so a preparation made under other caps or tolerances is never reused.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Any

__all__ = ["SearchConfig", "DEFAULT_CONFIG"]


def _knob(default: Any, stage: str) -> Any:
    return field(default=default, metadata={"stage": stage})


@dataclass(frozen=True)
class SearchConfig:
    """Size caps, tolerances and work accounting of the worst-case engine.

    The defaults are the engine's; a field changes the results only through
    the step it names.  Counts are plain numbers, tolerances relative
    (dimensionless), widths in radians.

    Attributes
    ----------
    max_enumerated : int
        Largest number of active non-zero columns whose sign vectors the bound
        enumerates (``2**(m-1)`` per box); more go to the first-order path.
    simplify_max_ops : int
        Largest operation count of an entry put in canonical form (larger
        entries are kept as they are: valid, looser bounds).
    symbolic_gram_max_ops : int
        Above this many operations in the active columns the Gram matrix is not
        formed symbolically (columns whose constants are rationals and square
        roots of integers).
    symbolic_gram_max_ops_generic : int
        The same cap for columns holding other radicals (``sin(pi/5)``'s nested
        ones), which leave sympy in its generic domain, some 40x slower.
    max_trig_multiple : int
        Largest integer multiple of a variable inside a sine or cosine expanded
        by the angle formulas (``sin(300 t)`` would be a degree-300 polynomial).
    max_trig_sum : int
        Most terms of a sum inside a sine or cosine for it to be expanded
        (``sin(a + b + ...)`` has ``2**(n-1)`` terms).
    max_canonical_terms : int
        Most terms an entry may have once expanded to be reduced modulo
        ``sin^2 + cos^2 = 1``.
    max_angles : int
        Most distinct angles of one entry for that reduction.
    near_column_rtol : Fraction
        Near identities: trig-only monomials of a column entry whose absolute
        coefficients sum to at most this fraction of the column's largest
        coefficient are split off, with their sum as a bound.
    near_gram_rtol : Fraction
        The same for a Gram entry, relative to ``sqrt(B_ii B_jj)`` (``B_ii`` the
        absolute coefficient sum of the diagonal entry).
    near_merge_rtol : Fraction
        Largest residual (absolute coefficient sum) of a merged sum or
        difference of angles, relative to that scale.
    max_ring_products : int
        Most multiplications of column terms the polynomial ring forms per
        Gram entry on the near identities' path.
    max_ring_terms : int
        Most terms the active columns may expand to (an upper bound estimated
        on their graph) for the ring to read them.
    long_rational : int
        A coefficient with a numerator or denominator this large comes from a
        constant held as a 40-digit decimal: the columns take the near
        identities' path.
    round_bits : int
        Significant bits to which the kept long-rational coefficients are
        rounded (the rounding errors join the split-off part).
    max_hessian_ops : int
        Largest operation count of the second derivatives compiled for the
        second-order Taylor bounds.
    max_vertex_dims : int
        Largest number of open variables of a box for which the first-order
        path's second-order bound (linearized columns at the ``2**k`` corners)
        is formed.
    max_polygon_vars : int
        Most searched variables for the polygon bound (``(2 + arcs)**k``
        vertices per box and sign vector).
    max_polygon_terms : int
        Most harmonic terms formed while writing an index's entries in
        multi-affine form.
    max_affine_ops : int
        Largest operation count of the column entries the convexity
        (affinity) test differentiates.
    rtol : float
        Relative gap ``(bound - value) / value`` at which a maximum counts as
        certified, and the default stop tolerance of the search.
    zero_bound : float
        A zero maximum counts as certified when its bound is at most this (SI:
        metres or radians).
    split_ways : int
        Parts a box is split into along its chosen variable.
    round_work : int
        Box-times-sign-vector evaluations per branch-and-bound round.
    max_convex_ends : int
        Most convex variables put at the ends of their travels up front
        (``2**k`` root boxes); further ones are split like the others.
    group_columns_r, group_columns_p : tuple of int
        Active columns per group of the grouped triangle inequality of
        sigma_r and sigma_p: the sizes tried (the smallest bound is kept).
    polygon_max_width : float
        Widest arc (rad) over which the polygon bound is formed.
    polygon_ops_per_unit : int
        Multiplications of the polygon bound's contractions per work unit.
    polygon_pair_units : int
        Fixed work units of the polygon bound per (box, sign vector) pair.
    polygon_arcs : int
        Sub-arcs per angle of the polygon bound.
    polygon_fewer_arcs_from : int
        From this many searched variables on, at most 2 sub-arcs per angle.
    kernel_point_cost : int
        Work units per column of one evaluation of a generated kernel (chains
        without a closed form).
    kernel_chunk_work : int
        Work units of the block of kernel evaluations between two looks at the
        clock.
    """

    # the canonical Gram entries of a kinematic form
    max_enumerated: int = _knob(10, "structure")
    simplify_max_ops: int = _knob(600, "structure")
    symbolic_gram_max_ops: int = _knob(2000, "structure")
    symbolic_gram_max_ops_generic: int = _knob(600, "structure")
    max_trig_multiple: int = _knob(4, "structure")
    max_trig_sum: int = _knob(3, "structure")
    max_canonical_terms: int = _knob(3000, "structure")
    max_angles: int = _knob(12, "structure")
    near_column_rtol: Fraction = _knob(Fraction(1, 10**12), "structure")
    near_gram_rtol: Fraction = _knob(Fraction(1, 10**12), "structure")
    near_merge_rtol: Fraction = _knob(Fraction(1, 10**10), "structure")
    max_ring_products: int = _knob(60_000, "structure")
    #: (SO-101's position columns: 6,231)
    max_ring_terms: int = _knob(100_000, "structure")
    long_rational: int = _knob(10**30, "structure")
    round_bits: int = _knob(64, "structure")
    # one index's preparation
    max_hessian_ops: int = _knob(40_000, "preparation")
    max_vertex_dims: int = _knob(4, "preparation")
    #: at 6, the 7-stage chain's sigma_p certifies after 1,192 boxes (15,640 without the polygon bound)
    max_polygon_vars: int = _knob(6, "preparation")
    max_polygon_terms: int = _knob(200_000, "preparation")
    max_affine_ops: int = _knob(20_000, "preparation")
    # the bounders and the branch and bound
    rtol: float = _knob(1e-6, "search")
    #: far below any physical error; outward rounding of F = sigma^2 leaves bounds of ~1e-150
    zero_bound: float = _knob(1e-30, "search")
    split_ways: int = _knob(4, "search")
    round_work: int = _knob(1 << 17, "search")
    max_convex_ends: int = _knob(8, "search")
    #: small enough for the enumerated, symbolic search to certify each group within its share.
    #: sigma_p's groups are smaller: each but the last carries the reach relaxation ``B + R A``;
    #: groups of 3 (2 searched variables) certify in well under a second where groups of 4-6 need
    #: seconds and bound the 12- and 20-stage chains more loosely, and groups of 2 bound Panda more
    #: tightly than groups of 3 (21.3 um against 22.8) but the long chains less so
    group_columns_r: tuple[int, ...] = _knob((6,), "search")
    group_columns_p: tuple[int, ...] = _knob((3, 2), "search")
    #: the tangent vertices lie at ``1 / cos(w / (2 arcs))`` from the origin: 1.14 at this width;
    #: each sub-arc must stay below pi
    polygon_max_width: float = _knob(2.0, "search")
    #: measured against the time of a unit of the interval bounds (4,096 pairs per arm at 0.1 rad,
    #: 3 sub-arcs), a pair cost 30 units on Panda's sigma_r (counted 48), 98 on its sigma_p (132),
    #: 8-23 on the 4-variable sigma_p of UR5, Stanford and Jaco (29), 5-6 on the small ones (6-8):
    #: counted at or above its cost
    polygon_ops_per_unit: int = _knob(512, "search")
    polygon_pair_units: int = _knob(6, "search")
    #: each adds a tangent vertex, (2 + arcs)**k vertices: Panda's sigma_p certifies after 30,965
    #: boxes with 3, 92,797 with 2 (a third of the work, as a pair costs 2.3x); with 1, Panda's
    #: sigma_r stays at a gap of 4e-4 after 16e6 work units
    polygon_arcs: int = _knob(3, "search")
    #: the 7-stage chain's sigma_p (6 variables) took 6.4e6 work units with 2, 8.5e6 with 3
    polygon_fewer_arcs_from: int = _knob(6, "search")
    #: a kernel evaluation of sigma costs about this many interval evaluations of a column
    #: (measured on the reference machine)
    kernel_point_cost: int = _knob(8, "search")
    kernel_chunk_work: int = _knob(16384, "search")

    def group_columns(self, which: str) -> tuple[int, ...]:
        """The group sizes of the grouped triangle inequality of index *which* (``"r"`` or ``"p"``)."""
        return self.group_columns_r if which == "r" else self.group_columns_p

    def structure_key(self) -> tuple[Any, ...]:
        """The values of the ``"structure"`` fields: what the canonical Gram entries depend on."""
        return tuple(getattr(self, f.name) for f in fields(self) if f.metadata["stage"] == "structure")

    def preparation_key(self) -> tuple[Any, ...]:
        """The values of the ``"structure"`` and ``"preparation"`` fields: what a preparation depends on."""
        return tuple(getattr(self, f.name) for f in fields(self) if f.metadata["stage"] != "search")


#: The engine's configuration (every default).
DEFAULT_CONFIG = SearchConfig()
