"""Cold load-and-derive of the three built-in chains (goal: under 5 s in all).

Each measurement runs in a fresh interpreter so imports and caches are cold.
Peer, measured in the same run: the same derivation with sympy's general
``simplify`` on every entry (what a naive implementation would do).

Run: python benchmarks/bench_derive.py
"""

from __future__ import annotations

import subprocess
import sys
import time

SNIPPET = """
import time
t0 = time.perf_counter()
import sympy
import kinsens
from kinsens.model.symbolic import derive
for name in ("PPPP-Rt-Rz", "PPPP-Rz-Rt", "PPP-Rz-P-Rt"):
    model = derive(kinsens.load_chain(name), simplify={simplify})
    {peer}
print(time.perf_counter() - t0)
"""

PEER = "[sympy.simplify(e) for m in (model.position, model.rotation, model.jacobian) for e in m]"


def run(simplify: bool, peer: bool) -> tuple[float, float]:
    code = SNIPPET.format(simplify=simplify, peer=PEER if peer else "pass")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return float(out.strip()), time.perf_counter() - t0


def main() -> None:
    inside, wall = run(simplify=True, peer=False)
    peer_inside, peer_wall = run(simplify=False, peer=True)
    print(f"kinsens load+derive, 3 built-ins, cold: {inside:.2f} s in-process ({wall:.2f} s with interpreter start)")
    print(f"peer (sympy.simplify per entry):         {peer_inside:.2f} s in-process ({peer_wall:.2f} s)")
    print(f"ratio peer / kinsens: {peer_inside / inside:.1f}x; goal < 5 s: {'met' if wall < 5 else 'NOT met'}")


if __name__ == "__main__":
    main()
