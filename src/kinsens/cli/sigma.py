"""``kinsens sigma``: the certified worst case of a chain, as text or JSON."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping
from typing import Any

from kinsens.analysis.worstcase import RTOL, worst_case
from kinsens.core.convert import RAD_TO_MDEG
from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain, load_chain


def _fmt_q(chain: Chain, q: Mapping[str, float]) -> str:
    parts = []
    for s in chain.stages:
        v = q[s.variable]
        parts.append(f"{s.variable}={math.degrees(v):.4f} deg" if s.joint == "revolute" else f"{s.variable}={v * 1e3:.4f} mm")
    return ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    """``kinsens sigma CHAIN [--scenario NAME | --active a,b,...] [--json]``."""
    chain = load_chain(args.chain)
    scenario = getattr(args, "scenario", None)
    active_arg = getattr(args, "active", None)
    if active_arg is not None:
        active: Any = [a.strip() for a in active_arg.split(",") if a.strip()]
        if not active:
            raise UsageError(f"--active needs stage names (known: {', '.join(chain.stage_names)})")
    else:
        active = scenario
    kw: dict[str, Any] = {}
    if getattr(args, "budget", None) is not None:
        kw["budget"] = args.budget
    if getattr(args, "time_limit", None) is not None:
        kw["time_budget"] = args.time_limit
    w = worst_case(chain, active, **kw)
    status = 0 if w.certified else 1
    if getattr(args, "json", False):
        data = {
            "chain": chain.name,
            "scenario": scenario,
            "active": list(w.active),
            "sigma_r_mdeg": w.sigma_r * RAD_TO_MDEG,
            "sigma_p_um": w.sigma_p * 1e6,
            "bound_r_mdeg": w.bound_r * RAD_TO_MDEG,
            "bound_p_um": w.bound_p * 1e6,
            "certified": w.certified,
            "gap_r": w.r.gap if math.isfinite(w.r.gap) else None,
            "gap_p": w.p.gap if math.isfinite(w.p.gap) else None,
            "stopped_by": w.stopped_by,
            "work": w.work,
            "q_r": dict(w.q_r),
            "q_p": dict(w.q_p),
        }
        print(json.dumps(data, indent=2))
        return status
    label = f"scenario {scenario}" if scenario else ("active " + ",".join(w.active))
    lines = [
        f"{chain.name}, {label}",
        f"  sigma_r = {w.sigma_r * RAD_TO_MDEG:.6g} mdeg  (bound {w.bound_r * RAD_TO_MDEG:.6g}, gap {w.r.gap:.1e}, searched: {', '.join(w.r.searched) or 'none'})",
        f"    at {_fmt_q(chain, w.q_r)}",
        f"  sigma_p = {w.sigma_p * 1e6:.6g} um    (bound {w.bound_p * 1e6:.6g}, gap {w.p.gap:.1e}, searched: {', '.join(w.p.searched) or 'none'})",
        f"    at {_fmt_q(chain, w.q_p)}",
        f"  {_verdict(w)} in {w.seconds:.2f} s",
    ]
    print("\n".join(lines))
    return status


def _verdict(w: Any) -> str:
    """``certified (gap <= 1e-06)`` or ``not certified: gap 1.0e-05 exceeds 1e-06 after 245,901 boxes (budget exhausted)``."""
    if w.certified:
        return f"certified (gap <= {RTOL:g})"
    why = {"time": "time limit reached", "work": "budget exhausted"}.get(w.stopped_by or "", "search ended")
    return f"not certified: gap {w.gap:.1e} exceeds {RTOL:g} after {w.boxes:,} boxes ({why})"
