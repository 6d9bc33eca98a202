"""Safe parsing of D-H expressions into sympy objects.

A chain file holds short arithmetic expressions such as ``"-(l1 + d_z)"`` or
``"pi/2 + theta_t"``.  They are parsed with :func:`ast.parse` and walked with a
whitelist straight into sympy objects.  Text from a file never reaches
``eval``, ``exec``, ``sympify`` or ``parse_expr``.

Grammar accepted: numbers (int or decimal literals, kept exact as rationals),
``pi``, the names the caller allows, ``+ - * / **``, parentheses and unary
signs.  Everything else (calls, attributes, subscripts, strings, lambdas,
comparisons, ...) is rejected with a :class:`~kinsens.core.errors.ChainError`.
"""

from __future__ import annotations

import ast
import keyword
import math
import re
import warnings
from collections.abc import Iterable
from fractions import Fraction

import sympy

from kinsens.core.errors import ChainError

__all__ = ["parse_expression", "symbol", "is_identifier", "MAX_LENGTH", "MAX_DEPTH"]

#: Longest expression text accepted (characters).
MAX_LENGTH = 200
#: Deepest operator nesting accepted.
MAX_DEPTH = 24
#: Largest magnitude of an exponent in ``a ** b``.
MAX_EXPONENT = 16
#: Largest magnitude of a numeric literal.
MAX_LITERAL = 1e12

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}\Z")
_RESERVED = {"pi", "e", "E", "I", "oo", "nan", "zoo", "inf"}


def is_identifier(name: object) -> bool:
    """Whether *name* is a plain ASCII identifier usable in generated code.

    Parameters
    ----------
    name : object
        Candidate name.

    Returns
    -------
    bool
        True for an ASCII identifier of at most 64 characters that is not a
        Python keyword, does not start with an underscore and is not one of
        the reserved constants (``pi``, ``e``, ...).
    """
    return (
        isinstance(name, str)
        and _IDENT.match(name) is not None
        and not keyword.iskeyword(name)
        and not name.startswith("_")
        and name not in _RESERVED
    )


def symbol(name: str) -> sympy.Symbol:
    """The real sympy symbol kinsens uses for a variable or parameter *name*."""
    return sympy.Symbol(name, real=True)


_BINOPS: dict[type, str] = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


def parse_expression(
    text: object,
    allowed: Iterable[str],
    *,
    file: str | None = None,
    where: str | None = None,
) -> sympy.Expr:
    """Parse a D-H expression into a sympy expression.

    Parameters
    ----------
    text : str or int or float
        The expression, e.g. ``"pi/2 + theta_t"``.  A TOML number is accepted
        as its decimal text.
    allowed : iterable of str
        Names that may appear (parameters and the stage's own variable);
        ``pi`` is always allowed.
    file, where : str, optional
        Used in error messages.

    Returns
    -------
    sympy.Expr
        The expression in real symbols (see :func:`symbol`); decimal literals
        become exact rationals.

    Raises
    ------
    ChainError
        For anything outside the grammar, an unknown name, a too long or too
        deeply nested expression, or a non-finite or too large value.
    """

    def fail(msg: str) -> ChainError:
        return ChainError(msg, file, where)

    if isinstance(text, bool):
        raise fail("expected an expression (a string or a number), got a boolean")
    if isinstance(text, int):
        text = str(text)
    elif isinstance(text, float):
        if not math.isfinite(text):
            raise fail("number is not finite")
        text = repr(text)
    if not isinstance(text, str):
        raise fail(f"expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise fail(f"expression longer than {MAX_LENGTH} characters")
    if not text.strip():
        raise fail("empty expression")
    if "\x00" in text:
        raise fail("expression contains a NUL character")
    allowed = set(allowed)
    try:
        with warnings.catch_warnings():
            # e.g. "1if x else y" warns "invalid decimal literal" on stderr: the
            # command line must print one error line and nothing else
            warnings.simplefilter("ignore")
            source = text.strip()
            tree = ast.parse(source, mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError) as exc:
        msg = exc.msg if isinstance(exc, SyntaxError) and exc.msg else type(exc).__name__
        raise fail(f"not a valid expression ({msg})") from None

    def walk(node: ast.AST, depth: int) -> sympy.Expr:
        if depth > MAX_DEPTH:
            raise fail(f"expression nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise fail(f"literal {type(value).__name__} not allowed (only numbers)")
            if isinstance(value, float) and not math.isfinite(value):
                raise fail("number is not finite")
            if abs(value) > MAX_LITERAL:
                raise fail(f"number larger than {MAX_LITERAL:g}")
            frac = Fraction(value) if isinstance(value, int) else _decimal_fraction(node, text, value)
            return sympy.Rational(frac.numerator, frac.denominator)
        if isinstance(node, ast.Name):
            raw = ast.get_source_segment(source, node)
            if raw is None or raw != node.id or not raw.isascii():
                # Python's parser NFKC-normalises identifiers (fullwidth "ｌ1", "ℓ1" and
                # mathematical "𝐥1" all become "l1"): names are plain ASCII, as written
                shown = raw if raw is not None else node.id
                odd = next((c for c in shown if not c.isascii()), "?")
                raise fail(f"name {shown!r} is not plain ASCII (character {odd!r}, U+{ord(odd):04X}); write names in ASCII letters, digits and _")
            if node.id == "pi":
                return sympy.pi
            if node.id in allowed:
                return symbol(node.id)
            known = ", ".join(sorted(allowed | {"pi"}))
            raise fail(f"unknown name {node.id!r} (allowed here: {known})")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            operand = walk(node.operand, depth + 1)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            left = walk(node.left, depth + 1)
            right = walk(node.right, depth + 1)
            op = type(node.op)
            if op is ast.Add:
                return left + right
            if op is ast.Sub:
                return left - right
            if op is ast.Mult:
                return left * right
            if op is ast.Div:
                if right == 0:
                    raise fail("division by zero")
                return left / right
            # power: a small constant exponent only, so nothing can blow up
            if not right.is_Rational or abs(right) > MAX_EXPONENT:
                raise fail(f"exponent must be a number of magnitude at most {MAX_EXPONENT}")
            if left == 0 and right <= 0:
                raise fail("zero to a non-positive power")
            result = left**right
            _check_size(result, fail)
            return result
        raise fail(f"{_describe(node)} not allowed in an expression")

    result = walk(tree.body, 0)
    if result.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        raise fail("expression is not finite")
    if result.has(sympy.Abs, sympy.sign):
        # (x**2)**(1/2) is |x|: not differentiable where x = 0, and the certified
        # bounds need smooth entries
        raise fail("an absolute value (such as (x**2)**(1/2)) is not supported: D-H entries must be smooth")
    # sympy combines factors (l1**16 * l1**16 -> l1**32, 1e12*1e12*... -> one
    # rational) after the per-operator checks: check the whole result again
    _check_size(result, fail)
    if result.has(sympy.I) or any(
        p.base.is_negative and not p.exp.is_integer for p in result.atoms(sympy.Pow)
    ):
        raise fail("expression is not real (a root of a negative number)")
    return result


def _check_size(value: sympy.Expr, fail) -> None:
    """Reject powers whose result would grow without bound when nested."""
    for number in (value,) if value.is_Rational else value.atoms(sympy.Rational):
        if max(abs(number.p), number.q) > 10**40:
            raise fail(_size_problem(number))
    if value.is_Rational:
        return
    for power in value.atoms(sympy.Pow):
        exponent = power.exp
        if not exponent.is_Rational or abs(exponent) > MAX_EXPONENT:
            raise fail(f"exponent must be a number of magnitude at most {MAX_EXPONENT}")


def _size_problem(number: sympy.Rational) -> str:
    """Why an exact number needs more than 40 digits: too large, too small or too precise."""
    if abs(number.p) >= number.q:
        return "number in expression too large"
    if abs(number) < sympy.Rational(1, 10**12):
        return "number in expression too small (its exact value needs more than 40 digits)"
    return "number in expression has too many digits (more than 40)"


def _decimal_fraction(node: ast.Constant, text: str, value: float) -> Fraction:
    """The exact decimal value of a float literal as written (``0.1`` -> 1/10)."""
    segment = ast.get_source_segment(text.strip(), node)
    if segment is not None:
        try:
            return Fraction(segment.replace("_", ""))
        except (ValueError, ZeroDivisionError):
            pass
    return Fraction(repr(value))


def _describe(node: ast.AST) -> str:
    names = {
        ast.Call: "a function call",
        ast.Attribute: "attribute access",
        ast.Subscript: "subscripting",
        ast.Lambda: "a lambda",
        ast.Compare: "a comparison",
        ast.BoolOp: "a boolean operator",
        ast.IfExp: "a conditional",
        ast.List: "a list",
        ast.Tuple: "a tuple",
        ast.Dict: "a dict",
        ast.Set: "a set",
        ast.JoinedStr: "a string",
        ast.NamedExpr: "an assignment",
        ast.Starred: "unpacking",
    }
    for kind, label in names.items():
        if isinstance(node, kind):
            return label
    if isinstance(node, ast.BinOp):
        return f"operator {type(node.op).__name__}"
    if isinstance(node, ast.UnaryOp):
        return f"operator {type(node.op).__name__}"
    return type(node).__name__
