"""Exceptions raised by kinsens.

Every problem with user input (a chain file, a batch file, a command-line
argument) is reported as a :class:`ChainError` or :class:`UsageError`, both
``ValueError`` subclasses whose message is a single line naming the file,
the place in it and what is wrong.  The command-line interface turns them into
``error: <message>`` on stderr and exit status 2.
"""

from __future__ import annotations

__all__ = ["ChainError", "UsageError", "KinsensError"]


class KinsensError(ValueError):
    """Base class of the input errors kinsens reports to its users."""


class ChainError(KinsensError):
    """A chain file (or an expression or quantity in it) is invalid.

    Parameters
    ----------
    message : str
        What is wrong.
    file : str, optional
        The file the problem is in.
    where : str, optional
        The place in the file, e.g. ``stages[3].repeatability``.
    """

    def __init__(self, message: str, file: str | None = None, where: str | None = None):
        self.file = file
        self.where = where
        self.reason = message
        parts = [p for p in (file, where) if p]
        text = ": ".join([*parts, message])
        # one line, always: a newline in a hostile name must not split the report,
        # and other control characters (terminal escapes) are shown escaped
        text = " ".join(text.split("\n")).replace("\r", " ")
        super().__init__("".join(c if c.isprintable() else repr(c)[1:-1] for c in text))


class UsageError(KinsensError):
    """A command-line argument or a batch file is invalid (one-line message)."""
