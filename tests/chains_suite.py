"""Chains of the worst-case benchmark suite (issue 11), reusable by the tests.

Published D-H models (standard convention unless noted) and constructed
stacks.  Every builder returns a validated :class:`~kinsens.model.chain.Chain`;
:data:`SUITE` lists ``(label, builder, scenarios)`` for the benchmark, where a
scenario is ``None`` (every stage) or a list of stage names.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from kinsens.model.chain import Chain
from kinsens.model.chain import chain_from_rows as _from_rows

#: The D-H rows of every chain built here, as written (text), per chain structure: the tests' oracles
#: read these, not the model kinsens builds from them.
ROWS_TEXT: dict[Any, tuple[list[dict[str, Any]], str]] = {}


def chain_from_rows(name: str, rows: Sequence[dict[str, Any]], **kw: Any) -> Chain:
    """:func:`kinsens.model.chain.chain_from_rows`, recording the rows' text in :data:`ROWS_TEXT`."""
    chain = _from_rows(name, rows, **kw)
    if hasattr(chain, "structure_key"):  # benchmarks also load this file against earlier revisions
        ROWS_TEXT[chain.structure_key()] = ([dict(r) for r in rows], kw.get("convention", "standard"))
    return chain

REV_RHO = "10 urad"


def _rev(name: str, a: str, alpha: str, d: str, theta_offset: str = "", lo: str = "-180 deg", hi: str = "180 deg",
         rho: str = REV_RHO) -> dict[str, Any]:
    var = f"q_{name}"
    theta = f"{var} + {theta_offset}" if theta_offset else var
    return {"name": name, "joint": "revolute", "variable": var, "a": a, "alpha": alpha, "d": d, "theta": theta,
            "range": [lo, hi], "repeatability": rho}


def _pri(name: str, a: str, alpha: str, theta: str, d_offset: str = "", lo: str = "0 mm", hi: str = "100 mm",
         rho: str = "1 um") -> dict[str, Any]:
    var = f"d_{name}"
    d = f"{var} + {d_offset}" if d_offset else var
    return {"name": name, "joint": "prismatic", "variable": var, "a": a, "alpha": alpha, "d": d, "theta": theta,
            "range": [lo, hi], "repeatability": rho}


def puma560() -> Chain:
    """Puma 560, standard D-H (Corke, Robotics Toolbox ``mdl_puma560``), joint limits in degrees."""
    rows = [
        _rev("j1", "0", "pi/2", "0", lo="-160 deg", hi="160 deg"),
        _rev("j2", "0.4318", "0", "0", lo="-225 deg", hi="45 deg"),
        _rev("j3", "0.0203", "-pi/2", "0.15005", lo="-45 deg", hi="225 deg"),
        _rev("j4", "0", "pi/2", "0.4318", lo="-110 deg", hi="170 deg"),
        _rev("j5", "0", "-pi/2", "0", lo="-100 deg", hi="100 deg"),
        _rev("j6", "0", "0", "0", lo="-180 deg", hi="180 deg"),
    ]
    return chain_from_rows("Puma560", rows)


def stanford() -> Chain:
    """Stanford arm, standard D-H (Corke ``mdl_stanford``): R R P R R R."""
    rows = [
        _rev("j1", "0", "-pi/2", "0.412", lo="-170 deg", hi="170 deg"),
        _rev("j2", "0", "pi/2", "0.154", lo="-170 deg", hi="170 deg"),
        {"name": "j3", "joint": "prismatic", "variable": "d_j3", "a": "0", "alpha": "0", "d": "d_j3",
         "theta": "-pi/2", "range": ["0.3048 m", "1.2192 m"], "repeatability": "1 um"},
        _rev("j4", "0", "-pi/2", "0", lo="-170 deg", hi="170 deg"),
        _rev("j5", "0", "pi/2", "0", lo="-90 deg", hi="90 deg"),
        _rev("j6", "0", "0", "0.263", lo="-170 deg", hi="170 deg"),
    ]
    return chain_from_rows("Stanford", rows)


def ur5() -> Chain:
    """Universal Robots UR5, standard D-H (Universal Robots' published parameters)."""
    rows = [
        _rev("j1", "0", "pi/2", "0.089159"),
        _rev("j2", "-0.425", "0", "0"),
        _rev("j3", "-0.39225", "0", "0"),
        _rev("j4", "0", "pi/2", "0.10915"),
        _rev("j5", "0", "-pi/2", "0.09465"),
        _rev("j6", "0", "0", "0.0823"),
    ]
    return chain_from_rows("UR5", rows)


def jaco() -> Chain:
    """Kinova JACO v2 6-DOF (curved wrist, 60-degree twists), classic D-H of Kinova's documentation.

    D1 = 0.2755, D2 = 0.41, D3 = 0.2073, D4 = D5 = 0.0743, D6 = 0.1687, e2 = 0.0098 m,
    wrist angle aa = 30 deg: d4b = D3 + sa/s2a D4, d5b = sa/s2a (D4 + D5), d6b = sa/s2a D5 + D6
    with sa = sin(aa), s2a = sin(2 aa), so sa/s2a = 3**(-1/2).
    """
    rows = [
        _rev("j1", "0", "pi/2", "0.2755"),
        _rev("j2", "0.41", "pi", "0", "-pi/2", lo="47 deg", hi="313 deg"),
        _rev("j3", "0", "pi/2", "-0.0098", "pi/2", lo="19 deg", hi="341 deg"),
        _rev("j4", "0", "pi/3", "-(0.2073 + 3**(-1/2)*0.0743)"),
        _rev("j5", "0", "pi/3", "-(3**(-1/2)*(0.0743 + 0.0743))", "pi"),
        _rev("j6", "0", "pi", "-(3**(-1/2)*0.0743 + 0.1687)", "-pi/2"),
    ]
    return chain_from_rows("Jaco", rows)


def panda() -> Chain:
    """Franka Emika Panda, modified (Craig) D-H of Franka's documentation, joint limits in rad (flange omitted)."""
    rows = [
        _rev("j1", "0", "0", "0.333", lo="-2.8973 rad", hi="2.8973 rad"),
        _rev("j2", "0", "-pi/2", "0", lo="-1.7628 rad", hi="1.7628 rad"),
        _rev("j3", "0", "pi/2", "0.316", lo="-2.8973 rad", hi="2.8973 rad"),
        _rev("j4", "0.0825", "pi/2", "0", lo="-3.0718 rad", hi="-0.0698 rad"),
        _rev("j5", "-0.0825", "-pi/2", "0.384", lo="-2.8973 rad", hi="2.8973 rad"),
        _rev("j6", "0", "pi/2", "0", lo="-0.0175 rad", hi="3.7525 rad"),
        _rev("j7", "0.088", "pi/2", "0", lo="-2.8973 rad", hi="2.8973 rad"),
    ]
    return chain_from_rows("Panda", rows, convention="modified")


def xyz_rot_tilt(offset_mm: float = 0.0) -> Chain:
    """XYZ stages, a rotary stage (vertical axis) and a goniometer on top.

    The point of interest lies on the tilt axis: the arm is written, as a user
    would, ``h_g - h_c + L`` = 25 mm - 35 mm + 10 mm (exactly 0), plus
    *offset_mm* (1 mm: the point is off the axis).
    """
    rows = [
        _pri("x", "0", "pi/2", "pi", lo="0 mm", hi="200 mm", rho="2 um"),
        _pri("y", "0", "3*pi/2", "0", lo="0 mm", hi="100 mm", rho="1 um"),
        {"name": "z", "joint": "prismatic", "variable": "d_z", "a": "0", "alpha": "0", "d": "-(l1 + d_z)",
         "theta": "0", "range": ["0 mm", "25 mm"], "repeatability": "0.5 um"},
        {"name": "rot", "joint": "revolute", "variable": "theta_z", "a": "0", "alpha": "pi/2", "d": "0",
         "theta": "3*pi/2 + theta_z", "range": ["-180 deg", "180 deg"], "repeatability": "35 urad"},
        {"name": "tilt", "joint": "revolute", "variable": "theta_t", "a": "h_g - h_c + L", "alpha": "0", "d": "0",
         "theta": "pi/2 + theta_t", "range": ["-45 deg", "45 deg"], "repeatability": "100 urad"},
    ]
    params = {"l1": "45 cm", "h_g": "25 mm", "h_c": "35 mm", "L": f"{10 + offset_mm} mm"}
    scen = {"rotary": ["rot", "tilt"], "tilt": ["tilt"], "linear": ["x", "y", "z"]}
    return chain_from_rows(f"XYZ-Rz-Rt{'-off' if offset_mm else ''}", rows, parameters=params, scenarios=scen)


def seven_stage() -> Chain:
    """A 7-stage chain: 3 linear stages and 4 rotary stages with mixed twists."""
    rows = [
        _pri("x", "0", "pi/2", "pi/2", lo="0 mm", hi="300 mm", rho="2 um"),
        _rev("r1", "0.05", "pi/2", "0.1", lo="-90 deg", hi="90 deg"),
        _pri("y", "0", "-pi/2", "pi/2", lo="0 mm", hi="100 mm", rho="1 um"),
        _rev("r2", "0.1", "0.7", "0", lo="-120 deg", hi="120 deg"),
        _pri("z", "0.02", "pi/2", "0", lo="0 mm", hi="50 mm", rho="0.5 um"),
        _rev("r3", "0", "-1.1", "0.08", lo="-180 deg", hi="180 deg"),
        _rev("r4", "0.03", "0", "0.05", lo="-45 deg", hi="45 deg"),
    ]
    return chain_from_rows("7-stage-3P4R", rows)


def rrpr(twists: Sequence[str] = ("0.7", "-1.1", "0.4", "pi/2")) -> Chain:
    """The RRPR chain of issue 11 (general twists)."""
    rows = [
        _rev("r1", "0.1", twists[0], "0.05", lo="-180 deg", hi="180 deg"),
        _rev("r2", "0.2", twists[1], "0", lo="-120 deg", hi="120 deg"),
        _pri("p3", "0.05", twists[2], "0", lo="0 mm", hi="200 mm"),
        _rev("r4", "0.1", twists[3] if len(twists) > 3 else "0", "0.03", lo="-90 deg", hi="90 deg"),
    ]
    return chain_from_rows("RRPR", rows, scenarios={"two": ["r2", "p3"]})


def general_revolute(n: int, general_every: int = 3) -> Chain:
    """*n* revolute stages with offsets; every *general_every*-th twist general (0.7, -1.1, ...), the others
    right angles (fully general twists exceed the closed-form size limit after about 9 stages)."""
    general = ["0.7", "-1.1", "0.4", "1.3", "-0.5", "0.9", "-1.4"]
    right = ["pi/2", "0", "-pi/2"]
    twists = [general[(i // general_every) % len(general)] if i % general_every == general_every - 1
              else right[i % 3] for i in range(n)]
    rows = [
        _rev(f"j{i + 1}", f"{0.05 + 0.01 * (i % 5):.2f}", twists[i], f"{0.02 * (i % 3):.2f}",
             lo="-90 deg", hi="90 deg")
        for i in range(n)
    ]
    return chain_from_rows(f"{n}R", rows)


def gear(ratio: str, alpha: str = "pi/2", params: dict[str, str] | None = None) -> Chain:
    """A rotary stage driven through a gear: ``theta = ratio*theta_t`` (issue 17 point 1).

    *alpha* is the tilt stage's twist (``"1000000*l1"`` with ``params={"l1": ...}``: a huge
    multiple of a parameter inside a twist).
    """
    rows = [
        _pri("x", "0", "pi/2", "pi/2", lo="0 mm", hi="100 mm"),
        {"name": "tilt", "joint": "revolute", "variable": "theta_t", "a": "0.05", "alpha": alpha, "d": "0",
         "theta": f"{ratio}*theta_t", "range": ["-1 deg", "1 deg"], "repeatability": "10 urad"},
        {"name": "rot", "joint": "revolute", "variable": "theta_z", "a": "0.02", "alpha": "0", "d": "0.03",
         "theta": "theta_z", "range": ["-180 deg", "180 deg"], "repeatability": "10 urad"},
    ]
    return chain_from_rows("gear", rows, parameters=params)


_NEAR_PARALLEL_STAGE = """
[[stages]]
name = "{name}"
joint = "revolute"
variable = "q_{name}"
origin = [{origin}]
rpy = [{rpy}]
axis = ["0", "0", "1"]
range = [{range}]
repeatability = "{rho}"
"""


def near_parallel(tilt: str = "0", roll: bool = True) -> Chain:
    """A desktop arm written as a URDF import writes one (a stack, every angle a decimal such as
    ``1.5708``): a pan axis, three pitch axes parallel but for a roll of *tilt* rad on the elbow's,
    and with *roll* a wrist roll, modelled on SO-101 (``tests/data/urdf/so101_new_calib.urdf``)."""
    from kinsens.model.chain import parse_chain

    stages = [
        ("pan", '"0.03", "0", "0.06"', '"3.14159", "0", "-3.14159"', '"-1.9 rad", "1.9 rad"', "1e-05 rad"),
        ("lift", '"-0.03", "-0.018", "-0.054"', '"1.5708", "-1.5708", "0"', '"-1.7 rad", "1.7 rad"', "1e-05 rad"),
        ("elbow", '"-0.11", "-0.028", "0"', f'"{tilt}", "0", "1.5708"', '"-1.7 rad", "1.7 rad"', "2e-05 rad"),
        ("wrist", '"-0.135", "0.005", "0"', '"0", "0", "-1.5708"', '"-1.65 rad", "1.65 rad"', "1e-05 rad"),
    ]
    if roll:
        stages.append(("roll", '"0", "-0.061", "0.018"', '"1.5708", "0.05", "3.14159"', '"-2.7 rad", "2.8 rad"', "1e-05 rad"))
    text = 'name = "near-parallel"\nconvention = "stack"\n'
    for name, origin, rpy, rng, rho in stages:
        text += _NEAR_PARALLEL_STAGE.format(name=name, origin=origin, rpy=rpy, range=rng, rho=rho)
    text += '\n[tool]\norigin = ["-0.008", "0.002", "-0.098"]\n'
    return parse_chain(text, f"<near-parallel {tilt}>")


Builder = Callable[[], Chain]
#: (label, builder, scenarios); a scenario None means every stage
SUITE: list[tuple[str, Builder, list[Any]]] = [
    ("XYZ-Rz-Rt (on axis)", xyz_rot_tilt, [None, "rotary", "tilt"]),
    ("XYZ-Rz-Rt (1 mm off)", lambda: xyz_rot_tilt(1.0), [None, "rotary", "tilt"]),
    ("Puma560", puma560, [None]),
    ("Stanford", stanford, [None]),
    ("UR5", ur5, [None]),
    ("Jaco", jaco, [None]),
    ("Panda", panda, [None]),
    ("7-stage 3P4R", seven_stage, [None]),
    ("RRPR", rrpr, [None, "two"]),
    ("RRPR pi/5", lambda: rrpr(("pi/5", "-pi/3", "pi/8", "0")), [None, "two"]),
    ("12R (right angles, last general)", lambda: general_revolute(12, 12), [None]),
    ("12R (every 3rd twist general)", lambda: general_revolute(12), [None]),
    ("20R (right angles, last general)", lambda: general_revolute(20, 20), [None]),
]
