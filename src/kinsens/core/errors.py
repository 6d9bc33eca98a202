"""Exceptions raised by kinsens.

Every problem with user input (a chain file, a batch file, a command-line
argument) is reported as a :class:`ChainError` or :class:`UsageError`, both
``ValueError`` subclasses whose message is a single line naming the file,
the place in it and what is wrong.  The command-line interface turns them into
``error: <message>`` on stderr and exit status 2.
"""

from __future__ import annotations

import re

__all__ = ["ChainError", "UsageError", "KinsensError", "MAX_MESSAGE", "one_line"]

#: Longest message (characters) an input error carries: echoed input (an
#: unknown key of 500,000 characters) is cut, keeping the start and the end.
MAX_MESSAGE = 1000
#: Longest run of characters between separators kept whole (a long name or
#: value echoed from the input is cut to this, with an ellipsis).
MAX_ECHO = 100
_LONG_RUN = re.compile(rf"[^\s,;:()\[\]/\\]{{{MAX_ECHO + 1},}}")


def one_line(text: str) -> str:
    """*text* as one printable line of bounded length.

    Newlines and carriage returns become spaces, other control characters
    (terminal escapes) are shown escaped, any run of more than
    :data:`MAX_ECHO` characters without a separator is cut with an ellipsis,
    and the whole is cut to :data:`MAX_MESSAGE` characters.
    """
    text = " ".join(str(text).split("\n")).replace("\r", " ")
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    text = _LONG_RUN.sub(lambda m: m.group()[: MAX_ECHO - 20] + "..." + m.group()[-17:], text)
    if len(text) > MAX_MESSAGE:
        text = text[: MAX_MESSAGE - 105] + " ... " + text[-100:]
    return text


class KinsensError(ValueError):
    """Base class of the input errors kinsens reports to its users.

    The message is made one line of bounded length (:func:`one_line`).
    """

    def __init__(self, *args: object):
        if len(args) == 1 and isinstance(args[0], str):
            args = (one_line(args[0]),)
        super().__init__(*args)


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
        # one line, always (see one_line): a newline in a hostile name must not
        # split the report, terminal escapes are shown escaped, echoed input is cut
        super().__init__(text)


class UsageError(KinsensError):
    """A command-line argument or a batch file is invalid (one-line message)."""
