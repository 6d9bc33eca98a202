"""Code-generation layer: symbolic model -> numpy source, and loading it.

The printer (:mod:`~kinsens.codegen.printer`, a sympy ``NumPyPrinter``), the
rendering of kernel modules through jinja2 templates with hash-stamped headers
(:mod:`~kinsens.codegen.render`), and the loading of kernels, built-in or from the
user cache (:mod:`~kinsens.codegen.kernels`).  Imports from :mod:`kinsens.model`
and :mod:`kinsens.core`.
"""
