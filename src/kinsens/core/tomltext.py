"""Writing TOML: the one place that turns values into TOML text.

Every TOML file kinsens writes (the chain files of ``kinsens dh``,
``kinsens import-urdf`` and ``kinsens design --write``) is made of the
pieces below, so one set of escaping rules holds everywhere:

* strings are basic strings (``"..."``): the quotation mark, the backslash
  and every control character are escaped (``\\b \\t \\n \\f \\r`` by name, the
  others, U+007F DELETE included, as ``\\uXXXX``); every other character,
  non-ASCII included, is written as it is, so the text reads as typed;
* keys are written bare when they are made of ``A-Za-z0-9_-`` only, and
  quoted otherwise (:func:`toml_key`); a caller may always quote a key with
  :func:`toml_string` (a quoted key is the same key);
* numbers: integers in decimal, floats by ``repr`` (which round-trips),
  ``nan``, ``inf`` and ``-inf``; booleans ``true`` / ``false``; arrays and
  inline tables, recursively; dates and times in ISO 8601.

``tomllib.loads`` of the text written gives back the values written.  The
escapes are those of ``json.dumps(..., ensure_ascii=False)`` (the writers
used it before), plus U+007F, which JSON leaves raw and TOML refuses.
"""

from __future__ import annotations

import datetime
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["toml_string", "toml_key", "toml_value", "toml_array", "BARE_KEY"]

#: A key TOML reads without quotes.
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")

_ESCAPES: dict[int, str] = {
    **{c: f"\\u{c:04x}" for c in (*range(0x20), 0x7F)},
    ord("\b"): "\\b",
    ord("\t"): "\\t",
    ord("\n"): "\\n",
    ord("\f"): "\\f",
    ord("\r"): "\\r",
    ord('"'): '\\"',
    ord("\\"): "\\\\",
}


def toml_string(text: str) -> str:
    """*text* as a TOML basic string: ``"..."`` with quotes, backslashes and control characters escaped.

    Parameters
    ----------
    text : str
        Any text.

    Returns
    -------
    str
        The quoted string; ``tomllib`` reads it back to *text*.
    """
    return '"' + str(text).translate(_ESCAPES) + '"'


def toml_key(name: str) -> str:
    """*name* as a TOML key: bare when it is made of ``A-Za-z0-9_-`` only, else quoted."""
    return name if BARE_KEY.match(name) else toml_string(name)


def toml_array(items: Sequence[Any]) -> str:
    """``[a, b, c]``: an inline array of the values (:func:`toml_value`)."""
    return "[" + ", ".join(toml_value(x) for x in items) + "]"


def toml_value(value: Any) -> str:
    """A value as TOML text.

    Parameters
    ----------
    value : bool, int, float, str, date/time, list or mapping
        The value; lists become inline arrays and mappings inline tables
        (``{"key" = value}``, keys quoted), recursively.

    Returns
    -------
    str

    Raises
    ------
    TypeError
        For a value TOML cannot hold (``None``, an object).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, (datetime.date, datetime.time)):  # datetime is a date
        return value.isoformat()
    if isinstance(value, (list, tuple)):
        return toml_array(value)
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{toml_string(k)} = {toml_value(x)}" for k, x in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
