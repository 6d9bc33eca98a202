"""``kinsens mc``: Monte Carlo through the nonlinear kinematics, as text or JSON."""

from __future__ import annotations

import argparse

from kinsens.analysis.montecarlo import monte_carlo
from kinsens.model.chain import load_chain
from kinsens.cli import json_text


def run(args: argparse.Namespace) -> int:
    """``kinsens mc CHAIN [--scenario NAME] [--samples N] [--seed K] [--workspace] [--json]``.

    Exit status 0 when every sample stays within the linear worst case plus the
    second-order allowance (and the argmax vertex reproduces sigma within it), 1 otherwise.
    """
    chain = load_chain(args.chain)
    scenario = getattr(args, "scenario", None)
    result = monte_carlo(
        chain,
        scenario,
        samples=int(args.samples),
        seed=int(args.seed),
        workspace=bool(getattr(args, "workspace", False)),
        vertex_fraction=float(getattr(args, "vertex_fraction", 0.0) or 0.0),
    )
    ok = result.within_bound and result.vertex_within_allowance is not False
    if getattr(args, "json", False):
        print(json_text(result.to_json(scenario)))
        return 0 if ok else 1
    d = result.to_json(scenario)
    label = f"scenario {scenario}" if scenario else "all stages"
    lines = [
        f"{chain.name}, {label}: {result.samples} error samples per worst-case configuration (seed {result.seed})",
        f"  displacement: max {d['max_p_um']:.6g} um   linear worst case {d['sigma_p_um']:.6g} um"
        f"   (+ second-order allowance {d['allowance_p_um']:.3g} um; ratio {_fmt(d['ratio_p'])})",
        f"  rotation:     max {d['max_r_mdeg']:.6g} mdeg linear worst case {d['sigma_r_mdeg']:.6g} mdeg"
        f" (+ second-order allowance {d['allowance_r_mdeg']:.3g} mdeg; ratio {_fmt(d['ratio_r'])})",
    ]
    if d["vertex_p_um"] is not None:
        lines.append(
            f"  at the worst vertex of the box: {d['vertex_p_um']:.6g} um, {d['vertex_r_mdeg']:.6g} mdeg"
            f" ({'equal to sigma within the allowance' if result.vertex_within_allowance else 'NOT equal to sigma within the allowance'})"
        )
    if result.workspace is not None:
        w = d["workspace"]
        lines.append(
            f"  over the workspace ({w['samples']} configurations): max {w['max_p_um']:.6g} um, {w['max_r_mdeg']:.6g} mdeg;"
            f" largest sample / (sigma(q) + allowance): {w['max_ratio_p']:.4f} (p), {w['max_ratio_r']:.4f} (r)"
        )
    lines.append("  within the linear worst case up to second order" if ok else "  OUTSIDE the linear worst case plus the second-order allowance")
    print("\n".join(lines))
    return 0 if ok else 1


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4f}"
