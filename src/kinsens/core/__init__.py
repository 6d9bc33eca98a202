"""Foundation layer: what every other layer may use.

Errors (:mod:`~kinsens.core.errors`), package data (:mod:`~kinsens.core.resources`),
the one atomic-write helper (:mod:`~kinsens.core.fileio`), the one conversion of
reported figures to display units (:mod:`~kinsens.core.convert`) and outward-rounded
interval arithmetic (:mod:`~kinsens.core.interval`).  Imports nothing from kinsens
outside this folder.
"""
