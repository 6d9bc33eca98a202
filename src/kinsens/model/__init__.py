"""Model layer: what a chain is.

Safe expressions (:mod:`~kinsens.model.expr`), quantities with units
(:mod:`~kinsens.model.units`), chain files and the validated
:class:`~kinsens.model.chain.Chain` (:mod:`~kinsens.model.chain`), and the symbolic
derivation of d, R, J (:mod:`~kinsens.model.symbolic`), gathered once for code
generation (:mod:`~kinsens.model.derivation`).  Imports only from
:mod:`kinsens.core`.
"""
