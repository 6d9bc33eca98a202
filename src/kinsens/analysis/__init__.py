"""Analysis layer: numbers about a chain.

The indices sigma_r, sigma_p for batches of configurations
(:mod:`~kinsens.analysis.sensitivity`), their certified worst case over the workspace
(:mod:`~kinsens.analysis.worstcase`) and the Monte Carlo check through the nonlinear
kinematics (:mod:`~kinsens.analysis.montecarlo`).  Imports from the layers below
(codegen, model, core).
"""
