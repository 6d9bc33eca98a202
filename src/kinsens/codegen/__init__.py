"""Code-generation layer: symbolic model -> numpy source, and loading it.

The printer (:mod:`~kinsens.codegen.printer`, a sympy ``NumPyPrinter``), the
one object a module is printed from and its hashes (:mod:`~kinsens.codegen.spec`),
the rendering of kernel modules through jinja2 templates with hash-stamped
headers (:mod:`~kinsens.codegen.render`; the closed and composed forms in
:mod:`~kinsens.codegen.closed` and :mod:`~kinsens.codegen.composed`, their
shared functions in :mod:`~kinsens.codegen.functions`), and the loading of
kernels, built-in or from the user cache (:mod:`~kinsens.codegen.kernels`).
Imports from :mod:`kinsens.model` and :mod:`kinsens.core`.
"""
