"""Figures made and written: a figure on the Agg canvas, the output-path check, the one atomic write.

Every figure of :mod:`kinsens.plots` is a :class:`matplotlib.figure.Figure` made directly
(never through :mod:`matplotlib.pyplot`) with its own Agg canvas, so neither importing nor
drawing selects or changes matplotlib's global backend.  Figures are written as PNG, SVG or
PDF, the format following the file name, with fixed metadata.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path, write_atomic

__all__ = ["FIGURE_SUFFIXES", "FIGURE_FORMATS", "FIGSIZE", "DPI", "new_figure", "check_figure_path", "save_figure"]

#: File name endings of the figures kinsens writes (the format follows the name).
FIGURE_SUFFIXES: tuple[str, ...] = (".png", ".svg", ".pdf")

#: Size of the figures of :func:`plot_index` (inches) and their resolution (dots per inch).
FIGSIZE = (9.0, 6.0)
DPI = 100

#: Output formats of :func:`save_figure` (the :data:`FIGURE_SUFFIXES` without their dots).
FIGURE_FORMATS = tuple(s.lstrip(".") for s in FIGURE_SUFFIXES)


def new_figure(figsize: tuple[float, float] = FIGSIZE) -> Figure:
    """A :class:`~matplotlib.figure.Figure` of *figsize* (inches) at :data:`DPI`, constrained layout, on its own Agg canvas."""
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def check_figure_path(path: str | os.PathLike[str], what: str = "output") -> Path:
    """Validate an output path for a figure: a suffix of :data:`FIGURE_SUFFIXES`, an existing writable folder.

    The rule of every output (:func:`kinsens.core.fileio.check_output_path`),
    with the figure formats; *what* names the path in messages (``"--plot"``).

    Raises
    ------
    UsageError
        When the name does not end in ``.png``, ``.svg`` or ``.pdf`` (any letter
        case), names a folder, or its folder does not exist or is not writable,
        or the path exists and is not a regular file, or lies inside the
        installed package (:func:`kinsens.core.fileio.check_output`).
    """
    return check_output_path(path, FIGURE_SUFFIXES, what=what)


def save_figure(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write *fig* atomically in the format its name says (``.png``, ``.svg`` or ``.pdf``).

    Written through :func:`kinsens.core.fileio.write_atomic` (temporary file
    in the same folder, then ``os.replace``; normal permissions for the umask).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    UsageError
        For a bad path (see :func:`check_figure_path`) or when writing fails.
    """
    p = check_figure_path(path)
    fmt = p.suffix.lower().lstrip(".")
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    # fixed metadata: the same figure gives the same bytes (no creation date in SVG/PDF; SVG's
    # element ids from a fixed salt instead of a random one)
    meta: dict[str, Any] = {"png": {}, "svg": {"Date": None}, "pdf": {"CreationDate": None, "ModDate": None}}[fmt]
    try:
        with matplotlib.rc_context({"svg.hashsalt": "kinsens"}):
            write_atomic(p, lambda fh: fig.savefig(fh, format=fmt, dpi=fig.dpi, metadata=meta))
    except OSError as exc:
        raise UsageError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    return p
