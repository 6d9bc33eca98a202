"""Serial chains from URDF robot descriptions, as stack stages.

The XML is parsed with :mod:`defusedxml` (no DTDs, no entity expansion, no
external entities) after a size check; nothing else of the file is trusted.
The chain from the base link (default: the root) to the tip link becomes one
stack stage per movable joint (revolute, continuous, prismatic), named after
the joint; fixed joints fold into the next stage's placement or into the
tool.  Numbers are read as exact decimals by the rule of every number a
user types (:func:`kinsens.core.numtext.exact_decimal`); an rpy angle within 1e-12 of a
multiple of pi/4 (URDF files write pi/2 as 1.5707963267948966) is taken as
that multiple, so axes meant to be parallel or perpendicular are exactly so.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
import sympy

from kinsens.core.errors import ChainError
from kinsens.core.numtext import NumberError, exact_decimal
from kinsens.model.expr import is_identifier
from kinsens.model.transforms import rpy_matrix, simp, translation

__all__ = ["UrdfStage", "UrdfChain", "parse_urdf", "MAX_URDF_BYTES"]

#: Largest URDF file accepted (bytes).
MAX_URDF_BYTES = 4 << 20
#: Largest magnitude of a URDF number (SI).
MAX_VALUE = 1e6
_MOVABLE = ("revolute", "continuous", "prismatic")
_KNOWN = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")


@dataclass(frozen=True)
class UrdfStage:
    """One movable joint of the chain.

    Attributes
    ----------
    name, variable : str
        Stage name (the joint's name, made an identifier) and joint variable.
    joint_name : str
        The joint's name in the URDF.
    joint : {"prismatic", "revolute"}
    placement : sympy.ImmutableMatrix
        4 x 4 exact placement relative to the previous stage's frame (fixed joints folded in).
    axis : tuple of sympy.Expr
        Joint axis (not normalized) in the joint frame.
    range : tuple of float
        Travel, SI.
    """

    name: str
    variable: str
    joint_name: str
    joint: str
    placement: sympy.ImmutableMatrix
    axis: tuple[sympy.Expr, sympy.Expr, sympy.Expr]
    range: tuple[float, float]


@dataclass(frozen=True)
class UrdfChain:
    """The serial chain base..tip of a URDF.

    Attributes
    ----------
    robot : str
        The robot's name.
    base, tip : str
        Link names.
    stages : tuple of UrdfStage
    tool : sympy.ImmutableMatrix
        4 x 4 pose of the tip link relative to the last stage's frame.
    """

    robot: str
    base: str
    tip: str
    stages: tuple[UrdfStage, ...]
    tool: sympy.ImmutableMatrix


def _numbers(text: str | None, count: int, default: str, fail, where: str) -> list[sympy.Rational]:
    raw = (text if text is not None else default).split()
    if len(raw) != count:
        raise fail(f"{where}: expected {count} numbers, got {text!r}")
    out = []
    for item in raw:
        # the rule of every typed number (chain files too): its size judged from the text
        # before the exact value is built, tiny ones refused rather than zeroed
        try:
            frac = exact_decimal(item, MAX_VALUE)
        except NumberError as exc:
            if exc.kind == "large":
                raise fail(f"{where}: {item!r} is not a finite number of magnitude at most {MAX_VALUE:g}") from None
            raise fail(f"{where}: {exc}") from None
        out.append(sympy.Rational(frac.numerator, frac.denominator))
    return out


#: A URDF angle within this of a multiple of pi/4 is that multiple (URDF writes pi/2 as 1.5707963267948966).
SNAP = 1e-12


def _snap_angle(value: sympy.Rational) -> sympy.Expr:
    """An rpy angle as written, or the multiple of pi/4 it stands for (within :data:`SNAP`)."""
    k = round(float(value) / (math.pi / 4))
    if k != 0 and abs(float(value) - k * math.pi / 4) < SNAP:
        return sympy.Rational(k, 4) * sympy.pi
    return value


def _identifier(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]", "_", name)[:56] or "joint"
    if not is_identifier(base):
        base = "j_" + base.lstrip("_")
        base = base[:60]
    candidate, k = base, 2
    while candidate in taken or not is_identifier(candidate):
        candidate = f"{base}_{k}"
        k += 1
    taken.add(candidate)
    return candidate


def parse_urdf(data: bytes, tip: str, base: str | None = None, *, file: str = "<urdf>") -> UrdfChain:
    """The serial chain from *base* to *tip* of a URDF document.

    Parameters
    ----------
    data : bytes
        The URDF file's content (at most :data:`MAX_URDF_BYTES`).
    tip : str
        Name of the last link (the tool frame is this link's frame).
    base : str, optional
        Name of the first link (the base frame); default: the root link.
    file : str
        Used in error messages.

    Returns
    -------
    UrdfChain

    Raises
    ------
    ChainError
        One line naming the file (and joint or link) for: a file too large, not
        XML, with a DTD or entities, without ``<robot>``; unknown links; a tip not
        below the base; loops (a link with two parents, a cycle); mimic, planar,
        floating or unknown joint types; bad numbers or limits.
    """
    import defusedxml.ElementTree as SafeET
    from defusedxml import DefusedXmlException

    def fail(msg: str) -> ChainError:
        return ChainError(msg, file)

    if len(data) > MAX_URDF_BYTES:
        raise fail(f"file larger than {MAX_URDF_BYTES} bytes")
    try:
        root = SafeET.fromstring(data, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as exc:
        raise fail(f"refused XML ({type(exc).__name__}: DTDs and entities are not allowed)") from None
    except Exception as exc:  # noqa: BLE001 - ParseError and friends: one line
        raise fail(f"not well-formed XML ({' '.join(str(exc).split())[:120]})") from None
    if root.tag != "robot":
        raise fail(f"the root element is <{root.tag}>, expected <robot>")
    links = [el.get("name") for el in root.findall("link")]
    if any(name is None for name in links):
        raise fail("a <link> without a name")
    link_set = set(links)
    parent_of: dict[str, tuple[str, object]] = {}
    for el in root.findall("joint"):
        jname = el.get("name")
        if jname is None:
            raise fail("a <joint> without a name")
        jtype = el.get("type")
        if jtype not in _KNOWN:
            raise fail(f"joint {jname!r}: unknown type {jtype!r}")
        parent_el, child_el = el.find("parent"), el.find("child")
        if parent_el is None or child_el is None or parent_el.get("link") is None or child_el.get("link") is None:
            raise fail(f"joint {jname!r}: needs <parent link=...> and <child link=...>")
        parent, child = parent_el.get("link"), child_el.get("link")
        for link in (parent, child):
            if link not in link_set:
                raise fail(f"joint {jname!r}: unknown link {link!r}")
        if child in parent_of:
            raise fail(f"link {child!r} is the child of two joints ({parent_of[child][1].get('name')!r} and {jname!r}): a loop")
        parent_of[child] = (parent, el)
    roots = [name for name in links if name not in parent_of]
    if not roots:
        raise fail("no root link (the joints form a loop)")
    if base is None:
        if len(roots) > 1:
            raise fail(f"several root links ({', '.join(roots[:5])}): give --base")
        base = roots[0]
    for name, what in ((base, "base"), (tip, "tip")):
        if name not in link_set:
            raise fail(f"unknown {what} link {name!r}")
    # walk up from the tip to the base
    path = []
    link, seen = tip, {tip}
    while link != base:
        if link not in parent_of:
            raise fail(f"tip link {tip!r} is not below base link {base!r}")
        parent, el = parent_of[link]
        if parent in seen:
            raise fail(f"the joints above link {tip!r} form a loop")
        seen.add(parent)
        path.append(el)
        link = parent
    path.reverse()
    if not path:
        raise fail(f"tip link {tip!r} is the base link: no joints between them")
    stages: list[UrdfStage] = []
    taken: set[str] = set()
    pending = sympy.eye(4)
    for el in path:
        jname, jtype = el.get("name"), el.get("type")
        where = f"joint {jname!r}"
        if el.find("mimic") is not None:
            raise fail(f"{where}: mimic joints are not supported (a stage must move on its own)")
        if jtype in ("planar", "floating"):
            raise fail(f"{where}: {jtype} joints are not supported (only revolute, continuous, prismatic, fixed)")
        origin_el = el.find("origin")
        xyz = _numbers(origin_el.get("xyz") if origin_el is not None else None, 3, "0 0 0", fail, f"{where} origin xyz")
        rpy = [_snap_angle(a) for a in _numbers(origin_el.get("rpy") if origin_el is not None else None, 3, "0 0 0", fail, f"{where} origin rpy")]
        placed = (pending * translation(xyz) * rpy_matrix(rpy)).applyfunc(simp)
        if jtype == "fixed":
            pending = placed
            continue
        axis_el = el.find("axis")
        axis = _numbers(axis_el.get("xyz") if axis_el is not None else None, 3, "1 0 0", fail, f"{where} axis xyz")
        if all(a == 0 for a in axis):
            raise fail(f"{where}: the axis is the zero vector")
        if jtype == "continuous":
            rng = (-math.pi, math.pi)
        else:
            limit = el.find("limit")
            if limit is None or limit.get("lower") is None or limit.get("upper") is None:
                raise fail(f"{where}: a {jtype} joint needs <limit lower=... upper=...>")
            lo, hi = (float(v) for v in _numbers(f"{limit.get('lower')} {limit.get('upper')}", 2, "", fail, f"{where} limit"))
            if not lo < hi:
                raise fail(f"{where}: limit lower must be less than upper")
            rng = (lo, hi)
        name = _identifier(jname, taken)
        variable = _identifier("q_" + name, taken)
        stages.append(
            UrdfStage(
                name=name, variable=variable, joint_name=jname, joint="prismatic" if jtype == "prismatic" else "revolute",
                placement=sympy.ImmutableMatrix(placed), axis=tuple(axis), range=rng,  # type: ignore[arg-type]
            )
        )
        pending = sympy.eye(4)
    if not stages:
        raise fail(f"no movable joint between {base!r} and {tip!r}")
    return UrdfChain(root.get("name") or "robot", base, tip, tuple(stages), sympy.ImmutableMatrix(pending))
