"""Studies layer: end-to-end jobs built from the analysis.

The source paper's equations and the check against them (:mod:`~kinsens.studies.paper`),
the reproduction of its printed results (:mod:`~kinsens.studies.reproduce`) and batch
runs on local processes or a dask cluster (:mod:`~kinsens.studies.batch`), and design
searches over every ordering of a set of stages (:mod:`~kinsens.studies.design`).
"""
