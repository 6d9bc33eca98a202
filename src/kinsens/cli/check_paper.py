"""``kinsens check-paper``: the derivation of PPPP-Rt-Rz against the paper's equations."""

from __future__ import annotations

import argparse
import sys

from kinsens.studies.paper import check_paper
from kinsens.cli import json_text


def run(args: argparse.Namespace) -> int:
    """``kinsens check-paper [--json]``."""
    result = check_paper()
    if args.json:
        sys.stdout.write(json_text({**result, "units": {}}))  # no numbers: an empty table, as every document has one
        sys.stdout.write("\n")
        return 0
    out = [f"Paper check for {result['chain']} (symbolic, differences simplified):", ""]
    labels = {
        "eq1": "Eq. 1 (position)",
        "eq2": "Eq. 2 (orientation)",
        "eq3": "Eq. 3 (base rotation)",
        "eq4_v": "Eq. 4, J_v",
        "eq4_w": "Eq. 4, J_w",
        "table2_printed": "Table 2 as printed",
    }
    for key, check in result["checks"].items():
        out.append(f"{labels[key]:<24} {check['status']}")
        out.append(f"    {check['detail']}")
    sys.stdout.write("\n".join(out) + "\n")
    return 0
