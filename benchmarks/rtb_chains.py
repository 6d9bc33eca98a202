"""Chain files of the Robotics Toolbox for Python's D-H models: a public suite that is not ours.

Run:  python benchmarks/rtb_chains.py [--out benchmarks/rtb]     (needs ``pip install roboticstoolbox-python``,
      part of the ``bench`` extra; kinsens never imports it)

Every model of ``roboticstoolbox.models.DH`` with at most 8 joints is written as
a D-H chain file, in up to three variants of its travels:

* ``<model>.toml``: RTB's ``qlim`` where it gives one; a revolute joint without one gets
  +-180 deg (the file's description says which); written only for models with a ``qlim``;
* ``<model>-180.toml``: every revolute joint at +-180 deg (prismatic joints keep ``qlim``);
* ``<model>-360.toml``: every revolute joint at +-360 deg.

The rows are RTB's ``a``, ``alpha``, ``d``, ``offset`` and joint flips, standard or
modified convention as RTB has them, and its ``base`` and ``tool`` transforms as
``[base]`` and ``[tool]``.  Numbers are written exactly as decimal text (lengths
in m) or, where an angle is within 1e-12 of a multiple of pi/360, as that
multiple (``pi/2``, ``5*pi/9``).  Repeatabilities are not RTB's (it has none):
10 urad per revolute joint and 1 um per prismatic one, the defaults of
``kinsens import-urdf``.

Each written file is checked against RTB itself: for 200 random configurations
within its travels, the tool pose from ``kinsens`` equals RTB's ``fkine`` to
1e-12 m and 1e-12 (rotation entries).  A few of those poses are stored in
``<out>/fkine.json`` (RTB's numbers, per file), so the test suite checks the
files against RTB's own values without RTB installed
(``tests/test_rtb_suite.py``).
"""

from __future__ import annotations

import argparse
import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MAX_JOINTS = 8
REPEATABILITY = {"revolute": "10 urad", "prismatic": "1 um"}


def angle_text(x: float) -> str:
    """An angle (rad) as exact text: a multiple of pi/360 when within 1e-12 of one, else its decimal."""
    k = round(x / math.pi * 360)
    if abs(x - k * math.pi / 360) <= 1e-12:
        f = Fraction(k, 360)
        if f == 0:
            return "0"
        num = "" if abs(f.numerator) == 1 else f"{abs(f.numerator)}*"
        sign = "-" if f < 0 else ""
        return f"{sign}{num}pi" + ("" if f.denominator == 1 else f"/{f.denominator}")
    return repr(float(x))


def angle_quantity(x: float) -> str:
    """An angle (rad) as a quantity: whole or half degrees when within 1e-12 of them, else radians."""
    k = round(x / math.pi * 360)
    if abs(x - k * math.pi / 360) <= 1e-12:
        return f"{k / 2:g} deg"
    return f"{float(x)!r} rad"


def length_text(x: float) -> str:
    """A length (m) as its shortest decimal text (exact as a rational in kinsens)."""
    return "0" if x == 0 else repr(float(x))


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:  # gimbal lock: put it all in yaw
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _frame_table(name: str, T: np.ndarray) -> list[str]:
    origin = ", ".join(f'"{length_text(float(v))} m"' if v else '"0"' for v in T[:3, 3])
    rpy = ", ".join(f'"{angle_text(a)}"' for a in _rpy(T[:3, :3]))
    return [f"[{name}]", f"origin = [{origin}]", f"rpy = [{rpy}]", ""]


def _plus(term: str) -> str:
    """`` + term`` or `` - term`` (nothing for zero)."""
    if term == "0":
        return ""
    return f" - {term[1:]}" if term.startswith("-") else f" + {term}"


def _quote(text: str) -> str:
    return json.dumps(text, ensure_ascii=True)


def chain_text(robot, variant: str) -> tuple[str, list[tuple[float, float]]]:
    """The chain file of an RTB robot, and its travels (SI), for *variant* ``qlim``, ``180`` or ``360``."""
    model = type(robot).__name__
    name = model if variant == "qlim" else f"{model}-{variant}"
    lines = [f"name = {_quote(name)}"]
    ranges: list[tuple[float, float]] = []
    filled = []
    rows = []
    for i, link in enumerate(robot.links):
        revolute = not link.isprismatic
        var = f"q{i + 1}"
        qlim = None if link.qlim is None else (float(link.qlim[0]), float(link.qlim[1]))
        if revolute and variant in ("180", "360"):
            half = math.pi if variant == "180" else 2 * math.pi
            qlim = (-half, half)
        if qlim is None:
            if not revolute:
                raise ValueError(f"{robot.name}: prismatic joint {i + 1} without qlim")
            qlim = (-math.pi, math.pi)
            filled.append(var)
        ranges.append(qlim)
        sign = "-" if link.isflip else ""
        offset = angle_text(float(link.offset)) if revolute else length_text(float(link.offset))
        if revolute:
            theta = f"{sign}{var}" + _plus(offset)
            d = length_text(float(link.d))
            lo, hi = (angle_quantity(v) for v in qlim)
            rng = f'["{lo}", "{hi}"]'
        else:
            theta = angle_text(float(link.theta))
            d = f"{sign}{var}" + _plus(offset) + _plus(length_text(float(link.d)))
            rng = f'["{length_text(qlim[0])} m", "{length_text(qlim[1])} m"]'
        rows += [
            "[[stages]]",
            f'name = "j{i + 1}"',
            f'joint = "{"revolute" if revolute else "prismatic"}"',
            f'variable = "{var}"',
            f'a = "{length_text(float(link.a))}"',
            f'alpha = "{angle_text(float(link.alpha))}"',
            f'd = "{d}"',
            f'theta = "{theta}"',
            f"range = {rng}",
            f'repeatability = "{REPEATABILITY["revolute" if revolute else "prismatic"]}"',
            "",
        ]
    travels = {
        "qlim": "RTB's qlim" + (f"; no qlim given for {', '.join(filled)}: +-180 deg" if filled else ""),
        "180": "every revolute joint +-180 deg",
        "360": "every revolute joint +-360 deg",
    }[variant]
    description = (
        f"{robot.manufacturer} {robot.name} as Robotics Toolbox for Python publishes it (models.DH.{type(robot).__name__}, "
        f"{'modified' if robot.mdh else 'standard'} D-H), converted by benchmarks/rtb_chains.py; travels: {travels}; "
        f"repeatabilities 10 urad per revolute and 1 um per prismatic joint (RTB gives none)."
    )
    lines += [f"description = {_quote(description)}", f'convention = "{"modified" if robot.mdh else "standard"}"', ""]
    if not np.allclose(robot.base.A, np.eye(4), atol=0, rtol=0):
        lines += _frame_table("base", robot.base.A)
    if not np.allclose(robot.tool.A, np.eye(4), atol=0, rtol=0):
        lines += _frame_table("tool", robot.tool.A)
    return "\n".join(lines + rows), ranges


def main() -> None:
    import roboticstoolbox as rtb

    import kinsens

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "rtb"), help="output folder (default benchmarks/rtb)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    stored: dict[str, list[dict]] = {}
    names = sorted(n for n in dir(rtb.models.DH) if not n.startswith("_"))
    for model in names:
        robot = getattr(rtb.models.DH, model)()
        if robot.n > MAX_JOINTS:
            print(f"{model}: {robot.n} joints, skipped")
            continue
        # the qlim variant only where RTB gives a qlim (otherwise it is the 180 one)
        variants = (["qlim"] if any(link.qlim is not None for link in robot.links) else []) + ["180", "360"]
        for variant in variants:
            text, ranges = chain_text(robot, variant)
            stem = model if variant == "qlim" else f"{model}-{variant}"
            path = out / f"{stem}.toml"
            path.write_text(text, encoding="utf-8")
            chain = kinsens.load_chain(str(path))
            lo = np.array([r[0] for r in ranges])
            hi = np.array([r[1] for r in ranges])
            Q = lo + (hi - lo) * rng.random((200, robot.n))
            worst_p = worst_r = 0.0
            for q in Q:
                T = robot.fkine(q).A
                p, R = _pose(chain, q)
                worst_p = max(worst_p, float(np.abs(p - T[:3, 3]).max()))
                worst_r = max(worst_r, float(np.abs(R - T[:3, :3]).max()))
            if worst_p > 1e-12 or worst_r > 1e-12:
                raise SystemExit(f"{stem}: kinsens and RTB disagree: |dp| {worst_p:.2e} m, |dR| {worst_r:.2e}")
            stored[stem] = [{"q": q.tolist(), "T": robot.fkine(q).A.tolist()} for q in Q[:5]]
            print(f"{stem}: {robot.n} joints, agrees with RTB's fkine (|dp| {worst_p:.1e} m, |dR| {worst_r:.1e}) -> {path}")
    (out / "fkine.json").write_text(json.dumps(stored, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {out / 'fkine.json'}")


def _pose(chain, q):
    """Tool position and rotation of *chain* at *q* in its base frame (the kinsens kernels)."""
    from kinsens.codegen import kernels

    k = kernels.load(chain)
    return k.position(q), k.rotation(q)


if __name__ == "__main__":
    main()
