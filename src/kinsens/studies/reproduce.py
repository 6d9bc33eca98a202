"""The paper's results (Eqs. 11-16, Table 3) recomputed and compared.

Every computed figure comes from :func:`kinsens.analysis.worstcase.worst_case` on the
built-in chains (a maximum certified over the workspace); the only literal
numbers here are the printed values of the paper, transcribed in
:data:`PAPER`.  A row's status is ``"match"`` exactly when the computed values,
rounded to the printed precision (sigma_r to 0.1 mdeg, sigma_p to 0.01 um),
equal the printed ones.  The note of each row is built from computed facts:

* which index differs, computed beside printed;
* whether two arrangements are kinematically identical (symbolic ``d`` and
  ``J`` equal with the columns matched by stage name), in which case any
  consistent model gives them the same indices;
* the value at the middle of the travels (``theta_t = theta_z = 0``): a local
  search started there (the paper used MATLAB's ``fsolve``, a local method)
  can stop at it;
* where the maximum depends on a travel (the paper's Table 1 with the travels
  is lost, so they are assumptions), the travel for which the printed value
  would be obtained, found by bisection on certified maxima over narrowed or
  widened travels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import sympy

from kinsens.analysis.worstcase.gram import trig_canonical
from kinsens.analysis.worstcase.search import (
    WorstCase,
    maximize_index,
    sigma_values,
    worst_case,
)
from kinsens.core.convert import M_TO_UM, RAD_TO_MDEG
from kinsens.model.chain import Chain, load_chain
from kinsens.model.symbolic import derive

__all__ = ["PAPER", "PaperRow", "reproduce_rows", "kinematically_identical"]

#: Printed precision: sigma_r to 0.1 mdeg, sigma_p to 0.01 um.
DIGITS_R, DIGITS_P = 1, 2


@dataclass(frozen=True)
class PaperRow:
    """One printed result of the paper."""

    arrangement: str
    scenario: str
    sigma_r_mdeg: float
    sigma_p_um: float
    reference: str


# ---------------------------------------------------------------------------
# PRINTED VALUES OF THE PAPER (data, transcribed; the only literal figures in kinsens)
#
# "Kinematic analysis of a 5-DOF positioner for precision additive manufacturing":
# Eqs. 11-16 (PPPP-Rt-Rz) and Table 3 (all three arrangements; rows "All long x",
# "All fine x", "Translational long x", "Translational fine x", "Rotational";
# columns PPbarPPRtRz, PPbarPPRzRt, PPbarPRzPRt).  sigma_r in mdeg, sigma_p in um.
PAPER: tuple[PaperRow, ...] = (
    PaperRow("PPPP-Rt-Rz", "all-coarse", 6.8, 9.78, "Eq. 11; Table 3 (All, long x)"),
    PaperRow("PPPP-Rt-Rz", "all-fine", 6.8, 6.96, "Eq. 12; Table 3 (All, fine x)"),
    PaperRow("PPPP-Rt-Rz", "linear-coarse", 0.0, 3.01, "Eq. 13; Table 3 (Translational, long x)"),
    PaperRow("PPPP-Rt-Rz", "linear-fine", 0.0, 0.23, "Eq. 14; Table 3 (Translational, fine x)"),
    PaperRow("PPPP-Rt-Rz", "rotary", 6.8, 6.78, "Eq. 15; Table 3 (Rotational)"),
    PaperRow("PPPP-Rt-Rz", "tilt", 6.5, 6.78, "Eq. 16"),
    PaperRow("PPPP-Rz-Rt", "all-coarse", 6.8, 10.04, "Table 3 (All, long x)"),
    PaperRow("PPPP-Rz-Rt", "all-fine", 6.8, 7.29, "Table 3 (All, fine x)"),
    PaperRow("PPPP-Rz-Rt", "linear-coarse", 0.0, 3.01, "Table 3 (Translational, long x)"),
    PaperRow("PPPP-Rz-Rt", "linear-fine", 0.0, 0.23, "Table 3 (Translational, fine x)"),
    PaperRow("PPPP-Rz-Rt", "rotary", 6.8, 6.78, "Table 3 (Rotational)"),
    PaperRow("PPP-Rz-P-Rt", "all-coarse", 6.8, 9.78, "Table 3 (All, long x)"),
    PaperRow("PPP-Rz-P-Rt", "all-fine", 6.8, 7.29, "Table 3 (All, fine x)"),
    PaperRow("PPP-Rz-P-Rt", "linear-coarse", 0.0, 3.01, "Table 3 (Translational, long x)"),
    PaperRow("PPP-Rz-P-Rt", "linear-fine", 0.0, 0.23, "Table 3 (Translational, fine x)"),
    PaperRow("PPP-Rz-P-Rt", "rotary", 6.8, 6.78, "Table 3 (Rotational)"),
)
# ---------------------------------------------------------------------------

#: Largest widening of a travel tried when looking for the travel that gives a printed value.
MAX_TRAVEL_FACTOR = 2.0
_BISECTIONS = 8
_TRAVEL_RTOL = 1e-4


def _rounds_to(value: float, printed: float, digits: int) -> bool:
    return round(value, digits) == round(printed, digits)


# ---------------------------------------------------------------------------
# kinematic identity


def kinematically_identical(a: Chain, b: Chain) -> bool:
    """Whether two chains have the same symbolic ``d``, ``J_v`` and ``J_w``.

    The chains must have the same set of stage names; columns are matched by
    stage name and each chain's joint variables are renamed after the other
    one's (by stage), so differently ordered stacks can be compared.
    Both chains must have the same parameters (names and values).

    Returns
    -------
    bool
        True when every entry of the difference simplifies to 0.
    """
    if set(a.stage_names) != set(b.stage_names) or dict(a.parameters) != dict(b.parameters):
        return False
    return _identical_cached(a, b)


def _numerically_identical(a: Chain, b: Chain, points: int = 3) -> bool:
    """Quick rejection: d and J (columns by stage name) at a few pseudo-random in-range points."""
    import numpy as np

    from kinsens.codegen.kernels import load

    rng = np.random.default_rng(12345)
    Qa = np.array([[rng.uniform(*s.range) for s in a.stages] for _ in range(points)])
    order = [a.stage_index(s.name) for s in b.stages]  # b's stage k is a's stage order[k]
    Qb = Qa[:, order]
    ka, kb = load(a), load(b)
    pa, pb = ka.position(Qa, dict(a.parameters)), kb.position(Qb, dict(b.parameters))
    Ja, Jb = ka.jacobian(Qa, dict(a.parameters)), kb.jacobian(Qb, dict(b.parameters))
    scale = 1.0 + np.abs(pa).max() + np.abs(Ja).max()
    return bool(np.allclose(pa, pb, rtol=0, atol=1e-9 * scale) and np.allclose(Ja[:, :, order], Jb, rtol=0, atol=1e-9 * scale))


@lru_cache(maxsize=16)
def _identical_cached(a: Chain, b: Chain) -> bool:
    if not _numerically_identical(a, b):
        return False
    ma, mb = derive(a, simplify=False), derive(b, simplify=False)
    rename = {b.stages[b.stage_index(s.name)].symbol: s.symbol for s in a.stages}

    def same(x: sympy.Expr, y: sympy.Expr) -> bool:
        # canonical remainder modulo sin^2 + cos^2 = 1: zero exactly when the difference is identically zero
        d = trig_canonical(x - y.xreplace(rename))
        return d == 0 or sympy.simplify(d) == 0

    if not all(same(x, y) for x, y in zip(ma.position, mb.position)):
        return False
    for s in a.stages:
        ia, ib = a.stage_index(s.name), b.stage_index(s.name)
        for blk_a, blk_b in ((ma.jacobian_v, mb.jacobian_v), (ma.jacobian_w, mb.jacobian_w)):
            if not all(same(blk_a[r, ia], blk_b[r, ib]) for r in range(3)):
                return False
    return True


# ---------------------------------------------------------------------------
# travel what-ifs


def _limited(chain: Chain, variables: Sequence[str]) -> list[str]:
    """Searched variables whose travel is limited (not a full turn of a rotary stage)."""
    out = []
    for v in variables:
        st = chain.stages[chain.variables.index(v)]
        lo, hi = st.range
        if st.joint == "revolute" and hi - lo >= 2 * math.pi * (1 - 1e-9):
            continue
        out.append(v)
    return out


def _scaled(chain: Chain, variables: Sequence[str], factor: float) -> dict[str, tuple[float, float]]:
    out = {}
    for v in variables:
        lo, hi = chain.stages[chain.variables.index(v)].range
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        out[v] = (mid - factor * half, mid + factor * half)
    return out


def _travel_text(chain: Chain, ranges: Mapping[str, tuple[float, float]]) -> str:
    parts = []
    for v, (lo, hi) in ranges.items():
        st = chain.stages[chain.variables.index(v)]
        if st.joint == "revolute":
            a, b = math.degrees(lo), math.degrees(hi)
            txt = f"+-{b:.1f} deg" if abs(a + b) < 1e-9 else f"{a:.1f} to {b:.1f} deg"
        else:
            txt = f"{lo * 1e3:.2f} to {hi * 1e3:.2f} mm"
        parts.append(txt if len(ranges) == 1 else f"{st.name} {txt}")
    return ", ".join(parts)


def _threshold(chain: Chain, which: str, active: tuple[str, ...], variables: list[str], level: float, lo: float, hi: float) -> float | None:
    """Smallest travel factor in [lo, hi] whose certified maximum reaches *level* (SI), by bisection.

    The maximum over travels scaled about their middles is non-decreasing in
    the factor.  None if even *hi* does not reach it.
    """

    def reaches(f: float) -> bool:
        r = maximize_index(chain, which, active, evaluate=False, ranges=_scaled(chain, variables, f), rtol=_TRAVEL_RTOL)
        return r.value >= level

    if not reaches(hi):
        return None
    if reaches(lo):
        return lo
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if reaches(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _travel_note(chain: Chain, which: str, active: tuple[str, ...], computed: float, printed: float, digits: int, scale: float, unit: str) -> str | None:
    """What travel of the limited searched variables gives the printed value (None if travel does not matter)."""
    r = maximize_index(chain, which, active, evaluate=False, rtol=_TRAVEL_RTOL)
    variables = _limited(chain, r.searched)
    if not variables:
        return None
    home = maximize_index(chain, which, active, evaluate=False, ranges=_scaled(chain, variables, 0.0), rtol=_TRAVEL_RTOL).value
    if round(home * scale, digits) == round(computed * scale, digits):
        return None  # the travel does not change the printed figure
    half = 0.5 * 10.0 ** (-digits)
    lo_level, hi_level = (printed - half) / scale, (printed + half) / scale
    names = ", ".join(chain.stages[chain.variables.index(v)].name for v in variables)
    assumed = _travel_text(chain, _scaled(chain, variables, 1.0))
    f_in = _threshold(chain, which, active, variables, lo_level, 0.0, MAX_TRAVEL_FACTOR)
    f_out = _threshold(chain, which, active, variables, hi_level, 0.0, MAX_TRAVEL_FACTOR)
    widest = _travel_text(chain, _scaled(chain, variables, MAX_TRAVEL_FACTOR))
    if f_in is None:
        return (
            f"the maximum depends on the {names} travel (assumed {assumed}; the paper's Table 1 is lost); "
            f"no {names} travel up to {widest} gives the printed {printed:.{digits}f} {unit}"
        )
    if f_out is not None and f_out <= f_in:
        return (
            f"the maximum depends on the {names} travel (assumed {assumed}; the paper's Table 1 is lost); "
            f"it passes the printed {printed:.{digits}f} {unit} between roundings, no {names} travel gives it"
        )
    head = f"the maximum depends on the {names} travel (assumed {assumed}; the paper's Table 1 is lost); the printed {printed:.{digits}f} {unit}"
    below = None if f_out is None else _travel_text(chain, _scaled(chain, variables, f_out))
    above = _travel_text(chain, _scaled(chain, variables, f_in))
    if f_in > 0 and below is not None:
        return f"{head} is obtained with a {names} travel between about {above} and {below}"
    if f_in > 0:
        return f"{head} needs a {names} travel of at least about {above}"
    if below is not None:
        return f"{head} holds only for a {names} travel below about {below}"
    return f"{head} holds for any {names} travel up to {widest}"


# ---------------------------------------------------------------------------
# rows


def _fmt_config(chain: Chain, q: Mapping[str, float], variables: Sequence[str]) -> str:
    parts = []
    for v in variables:
        st = chain.stages[chain.variables.index(v)]
        parts.append(f"{v} = {math.degrees(q[v]):.2f} deg" if st.joint == "revolute" else f"{v} = {q[v] * 1e3:.3f} mm")
    return ", ".join(parts)


def _row(chain: Chain, paper: PaperRow, w: WorstCase, identical_peer: tuple[str, PaperRow] | None, notes: bool) -> dict[str, Any]:
    sr_mdeg = w.sigma_r * RAD_TO_MDEG
    sp_um = w.sigma_p * M_TO_UM
    ok_r = _rounds_to(sr_mdeg, paper.sigma_r_mdeg, DIGITS_R)
    ok_p = _rounds_to(sp_um, paper.sigma_p_um, DIGITS_P)
    status = "match" if ok_r and ok_p else "differs"
    parts: list[str] = []
    if not w.certified:
        parts.append(f"NOT certified within the time budget (relative gap {w.gap:.1e})")
    for ok, name, comp, printed, digits, unit, idx in (
        (ok_r, "sigma_r", sr_mdeg, paper.sigma_r_mdeg, DIGITS_R, "mdeg", w.r),
        (ok_p, "sigma_p", sp_um, paper.sigma_p_um, DIGITS_P, "um", w.p),
    ):
        where = ""
        if idx.searched:
            where = f" at {_fmt_config(chain, idx.q, idx.searched)}"
        if not ok:
            parts.append(f"{name}: computed {comp:.{digits + 2}f} {unit}{where} (certified maximum), printed {printed:.{digits}f}")
            home = _home_value(chain, name, w.active)
            if idx.searched and round(home, digits) == round(printed, digits):
                parts.append(
                    f"{name} at the middle of the travels ({_fmt_config(chain, _home_q(chain), idx.searched)}) is "
                    f"{home:.{digits + 2}f} {unit}, the printed value: a local search (the paper used MATLAB fsolve) can stop there"
                )
        elif idx.searched and notes:
            parts.append(f"{name} maximum{where}")
        if notes and idx.searched:
            which = "r" if name == "sigma_r" else "p"
            scale = RAD_TO_MDEG if which == "r" else M_TO_UM
            t = _travel_note(chain, which, w.active, idx.value, printed, digits, scale, unit)
            if t:
                parts.append(f"{name}: {t}")
    if identical_peer is not None:
        peer_name, peer = identical_peer
        if (peer.sigma_r_mdeg, peer.sigma_p_um) != (paper.sigma_r_mdeg, paper.sigma_p_um):
            parts.append(
                f"{chain.name} and {peer_name} are kinematically identical (symbolic d and J equal, columns matched by "
                f"stage name), so they must have identical indices; the paper prints "
                f"{paper.sigma_r_mdeg:g} mdeg, {paper.sigma_p_um:g} um here and {peer.sigma_r_mdeg:g} mdeg, "
                f"{peer.sigma_p_um:g} um for {peer_name}, so at least one printed entry cannot be reproduced "
                f"(the paper's search, MATLAB fsolve, is local)"
            )
    if status == "match" and not parts:
        parts.append("computed values round to the printed ones")
    return {
        "arrangement": chain.name,
        "scenario": paper.scenario,
        "paper": {"sigma_r_mdeg": paper.sigma_r_mdeg, "sigma_p_um": paper.sigma_p_um},
        "computed": {"sigma_r_mdeg": sr_mdeg, "sigma_p_um": sp_um},
        "status": status,
        "note": "; ".join(parts),
        "reference": paper.reference,
        "active": list(w.active),
        "certified": w.certified,
        "bound": {"sigma_r_mdeg": w.bound_r * RAD_TO_MDEG, "sigma_p_um": w.bound_p * M_TO_UM},
        "gap": {"sigma_r": w.r.gap, "sigma_p": w.p.gap},
        "searched": {"sigma_r": list(w.r.searched), "sigma_p": list(w.p.searched)},
        "argmax": {"q_r": dict(w.q_r), "q_p": dict(w.q_p)},
        "seconds": w.seconds,
    }


def _home_q(chain: Chain) -> dict[str, float]:
    return {s.variable: 0.5 * (s.range[0] + s.range[1]) for s in chain.stages}


def _home_value(chain: Chain, name: str, active: tuple[str, ...]) -> float:
    """sigma (mdeg or um) at the middle of every travel."""
    import numpy as np

    q = np.array([0.5 * (s.range[0] + s.range[1]) for s in chain.stages])
    sr, sp = sigma_values(chain, q, active)
    return sr * RAD_TO_MDEG if name == "sigma_r" else sp * M_TO_UM


def reproduce_rows(*, notes: bool = True, time_budget: float = 10.0) -> list[dict[str, Any]]:
    """The 16 printed results beside the certified computed ones.

    Parameters
    ----------
    notes : bool, default True
        Work out the explanatory facts of the notes (travel what-ifs, values
        at the middle of the travels); False gives bare notes, faster.
    time_budget : float
        Seconds per :func:`~kinsens.analysis.worstcase.worst_case` call.

    Returns
    -------
    list of dict
        One dict per row with the keys of ``kinsens reproduce --json``.
    """
    chains = {name: load_chain(name) for name in dict.fromkeys(p.arrangement for p in PAPER)}
    printed = {(p.arrangement, p.scenario): p for p in PAPER}
    rows = []
    for p in PAPER:
        chain = chains[p.arrangement]
        w = worst_case(chain, p.scenario, time_budget=time_budget)
        peer = None
        for other_name, other in chains.items():
            if other_name == p.arrangement or (other_name, p.scenario) not in printed:
                continue
            if kinematically_identical(chain, other):
                peer = (other_name, printed[(other_name, p.scenario)])
                break
        rows.append(_row(chain, p, w, peer, notes))
    return rows
