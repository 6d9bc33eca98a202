"""Independent oracle of the error Jacobian, the error budget and Monte Carlo of stack and D-H chains.

Nothing here builds an expected value with kinsens: the oracle is a plain numpy
product of 4 x 4 transforms written from the documented conventions, with the
error transform inserted where the documentation puts it, and differentiated
by complex steps (exact to rounding: no finite-difference tolerances).

The conventions (docs/model.md):

* stack stage i: ``F_i = F_{i-1} Trans(origin_i) RPY(rpy_i) Motion(axis_i, q_i)``,
  ``RPY(r, p, y) = Rz(y) Ry(p) Rx(r)``, the axis normalized, ``Motion`` the
  translation ``axis q`` (prismatic) or the rotation by ``q`` about ``axis``
  through the frame's origin (revolute); ``F_0`` the base frame; the tool
  ``T = F_n Trans(tool.origin) RPY(tool.rpy)``;
* D-H stage (standard): its frame is ``F_{i-1} Rz(theta) Tz(d)``, the next stage
  starts from that times ``Tx(a) Rx(alpha)``; modified (Craig): the stage frame is
  ``F_{i-1} Rx(alpha) Tx(a) Rz(theta) Tz(d)``;
* the errors of stage i act in its frame after its motion, about an optional
  pivot ``p`` (``error_pivot``, a point of that frame, default its origin):
  ``... F_i Trans(p) Trans(dx, dy, dz) Rot(rx, ry, rz) Trans(-p) (rest of the chain)``
  with ``Rot(r) = exp([r]x)``;
* an error column is the derivative at e = 0 of ``[tool position; vee(dR R^T)]``
  (base frame) with respect to the component; the repeatability column is the
  stage's Jacobian column (per unit of its variable).

Chains are written as TOML text and read with :func:`kinsens.load_chain`, the
user's path.  Both kernel forms (closed and composed) are checked.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

import kinsens
from kinsens.analysis.montecarlo import monte_carlo
from kinsens.cli import main
from kinsens.codegen import kernels
from kinsens.codegen import render as codegen
from kinsens.model.symbolic import derive

COMPONENTS = ("dx", "dy", "dz", "rx", "ry", "rz")
H = 1e-30  # the complex step
QUARTER = math.pi / 2


# ---------------------------------------------------------------------------
# the oracle: plain 4 x 4 transforms in complex arithmetic


def _eye() -> np.ndarray:
    return np.eye(4, dtype=complex)


def trans(v) -> np.ndarray:
    t = _eye()
    t[:3, 3] = v
    return t


def _rot4(r) -> np.ndarray:
    t = _eye()
    t[:3, :3] = r
    return t


def rx(a) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return _rot4([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return _rot4([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return _rot4([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rpy(r, p, y) -> np.ndarray:
    return rz(y) @ ry(p) @ rx(r)


def _skew(k) -> np.ndarray:
    return np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=complex)


def unit(axis) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    return a / np.linalg.norm(a)


def rodrigues(axis, angle) -> np.ndarray:
    """Rotation by *angle* (complex allowed) about the unit vector *axis* through the origin."""
    k = _skew(unit(axis))
    return _rot4(np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k))


def rot_vector(r) -> np.ndarray:
    """``exp([r]x)`` by its power series (complex r; |r| small here)."""
    k = _skew(r)
    out = np.eye(3, dtype=complex)
    term = np.eye(3, dtype=complex)
    for n in range(1, 30):
        term = term @ k / n
        out = out + term
    return _rot4(out)


def error_transform(component: str, pivot) -> np.ndarray:
    """``Trans(p) Trans(d) Rot(r) Trans(-p)`` with component *component* = i h, the others 0."""
    e = np.zeros(6, dtype=complex)
    e[COMPONENTS.index(component)] = 1j * H
    p = np.zeros(3) if pivot is None else np.asarray(pivot, dtype=float)
    return trans(p) @ trans(e[:3]) @ rot_vector(e[3:]) @ trans(-p)


def _vee(w) -> np.ndarray:
    return np.array([w[2, 1], w[0, 2], w[1, 0]])


def columns_by_complex_step(pose, q, components) -> np.ndarray:
    """6 x m: per ``(stage index, component)`` the derivative of [position; vee(dR R0^T)] at e = 0.

    ``pose(q, bump)`` is the tool transform with ``bump = (i, component)`` perturbed
    by i h (``"repeatability"``: the variable q_i) or None.
    """
    t0 = pose(q, None)
    assert np.all(t0.imag == 0)
    r0 = t0[:3, :3].real
    out = np.zeros((6, len(components)))
    for k, bump in enumerate(components):
        t = pose(q, bump)
        out[:3, k] = t[:3, 3].imag / H
        out[3:, k] = _vee((t[:3, :3].imag / H) @ r0.T)
    return out


# ---------------------------------------------------------------------------
# stack chains: the specification, its TOML text and its oracle


@dataclass(frozen=True)
class Stage:
    joint: str  # "prismatic" or "revolute"
    axis: tuple[float, float, float]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad
    errors: tuple[str, ...] = ()  # components of [stages.errors]
    pivot: tuple[float, float, float] | None = None  # m, error_pivot
    half_widths: tuple[tuple[str, float], ...] = ()  # overrides of the default 1 um / 1 urad
    repeatability: float | None = None  # SI; default 1 um or 1 urad


@dataclass(frozen=True)
class Stack:
    stages: tuple[Stage, ...]
    tool_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q: tuple[float, ...] = ()  # the configuration checked (SI)
    kind: str = "explicit"  # which geometry (for messages)


RANGE = {"prismatic": (-0.05, 0.1), "revolute": (-3.0, 3.0)}


def own_component(stage: Stage) -> str | None:
    """The component along / about an axis-aligned stage's axis (its repeatability); None if oblique."""
    nonzero = [k for k, c in enumerate(stage.axis) if c != 0]
    if len(nonzero) != 1:
        return None
    return ("d" if stage.joint == "prismatic" else "r") + "xyz"[nonzero[0]]


def allowed_components(stage: Stage) -> tuple[str, ...]:
    """Every component a stage's [stages.errors] may hold: all but its own (all six when oblique)."""
    own = own_component(stage)
    return tuple(c for c in COMPONENTS if c != own)


def _length(v: float) -> str:
    return f'"{float(v)!r} m"'


def _angle(v: float) -> str:
    k = v / QUARTER
    if abs(k - round(k)) < 1e-15 and v != 0:
        return f'"{round(k) * 90} deg"'
    return f'"{float(v)!r} rad"'


def _triple(values, fmt) -> str:
    return "[" + ", ".join(fmt(v) for v in values) + "]"


def _half_width(stage: Stage, comp: str) -> float:
    """Half-width of a component: as given, else 1 um or 1 urad (the Jacobian does not depend on it)."""
    return dict(stage.half_widths).get(comp, 1e-6)


def stack_toml(spec: Stack, name: str = "oracle") -> str:
    lines = [f'name = "{name}"', 'convention = "stack"']
    for i, s in enumerate(spec.stages):
        unit_ = "m" if s.joint == "prismatic" else "rad"
        lo, hi = RANGE[s.joint]
        rep = s.repeatability if s.repeatability is not None else 1e-6
        lines += [
            "",
            "[[stages]]",
            f'name = "s{i}"',
            f'joint = "{s.joint}"',
            f'variable = "q{i}"',
            f"origin = {_triple(s.origin, _length)}",
            f"rpy = {_triple(s.rpy, _angle)}",
            "axis = [" + ", ".join(repr(float(a)) for a in s.axis) + "]",
            f'range = ["{lo!r} {unit_}", "{hi!r} {unit_}"]',
            f'repeatability = "{rep!r} {unit_}"',
        ]
        if s.pivot is not None:
            lines.append(f"error_pivot = {_triple(s.pivot, _length)}")
        if s.errors:
            lines.append("[stages.errors]")
            for comp in s.errors:
                lines.append(f'{comp} = "{_half_width(s, comp)!r} {"m" if comp[0] == "d" else "rad"}"')
    lines += ["", "[tool]", f"origin = {_triple(spec.tool_origin, _length)}", f"rpy = {_triple(spec.tool_rpy, _angle)}"]
    return "\n".join(lines) + "\n"


def stack_pose(spec: Stack, q, bump=None) -> np.ndarray:
    """Tool transform of *spec* at *q*, with one component perturbed by i h (*bump*)."""
    t = _eye()
    for i, s in enumerate(spec.stages):
        qi = q[i] + (1j * H if bump == (i, "repeatability") else 0.0)
        t = t @ trans(s.origin) @ rpy(*s.rpy)
        t = t @ (trans(unit(s.axis) * qi) if s.joint == "prismatic" else rodrigues(s.axis, qi))
        if bump is not None and bump[0] == i and bump[1] != "repeatability":
            t = t @ error_transform(bump[1], s.pivot)
    return t @ trans(spec.tool_origin) @ rpy(*spec.tool_rpy)


def stack_components(spec: Stack) -> list[tuple[int, str]]:
    """``(stage index, component)`` in the documented column order: repeatability, then dx ... rz given."""
    return [(i, c) for i, s in enumerate(spec.stages) for c in ("repeatability", *[k for k in COMPONENTS if k in s.errors])]


def oracle_stack(spec: Stack, q=None) -> np.ndarray:
    q = np.asarray(spec.q if q is None else q, dtype=float)
    return columns_by_complex_step(lambda qq, b: stack_pose(spec, qq, b), q, stack_components(spec))


def scale(spec: Stack) -> float:
    lengths = sum(np.linalg.norm(s.origin) for s in spec.stages) + np.linalg.norm(spec.tool_origin)
    lengths += sum(abs(q) for s, q in zip(spec.stages, spec.q) if s.joint == "prismatic")
    return max(1.0, float(lengths))


# ---------------------------------------------------------------------------
# kinsens, both kernel forms


def _module(text: str) -> dict:
    namespace: dict = {}
    exec(compile(text, "<kernel>", "exec"), namespace)  # noqa: S102 - text generated by kinsens in this test
    return namespace


_FORMS: dict[int, tuple] = {}


def kernel_functions(chain) -> dict[str, object]:
    """Per kernel form, a function Q -> the error-Jacobian columns of ``chain.error_components``.

    ``kinsens.error_jacobian`` (the user's path, whichever form its kernel has) and
    the other form rendered by :func:`kinsens.codegen.render.render` and executed
    here; each is rendered once per chain.
    """
    hit = _FORMS.get(id(chain))
    if hit is not None and hit[0] is chain:
        return hit[1]
    auto = kernels.load(chain).module
    auto_form = getattr(auto, "KERNEL_FORM", "closed")
    funcs: dict[str, object] = {f"kinsens.error_jacobian ({auto_form})": lambda Q: np.asarray(kinsens.error_jacobian(chain, Q))}
    other = "composed" if auto_form == "closed" else "closed"
    if other == "composed" or derive(chain, simplify=False).form == "closed":  # else no closed form exists
        namespace = _module(codegen.render(chain, form=other))
        assert namespace.get("KERNEL_FORM", "closed") == other
        cols = list(chain.error_columns())
        funcs[other] = lambda Q: np.asarray(namespace["error_jacobian"](np.asarray(Q, dtype=float)))[..., cols]
    _FORMS[id(chain)] = (chain, funcs)
    return funcs


def kinsens_forms(chain, q) -> dict[str, np.ndarray]:
    """The error-Jacobian columns of ``chain.error_components`` at *q*, per kernel form."""
    return {form: f(q) for form, f in kernel_functions(chain).items()}


def write_chain(folder: Path, text: str, name: str = "chain.toml"):
    path = folder / name
    path.write_text(text)
    return kinsens.load_chain(str(path))


def _labels(chain) -> list[str]:
    return [f"{s}.{c}" for s, c in chain.error_components]


def assert_columns(chain, q, expected: np.ndarray, atol: float, where: str = "") -> None:
    """Every kinsens column (every form) equals *expected*; the message names each wrong column."""
    problems = []
    for form, got in kinsens_forms(chain, q).items():
        assert got.shape == expected.shape, (form, got.shape, expected.shape)
        for k, label in enumerate(_labels(chain)):
            if not np.allclose(got[:, k], expected[:, k], rtol=0, atol=atol):
                problems.append(
                    f"{form}: column {label}: kinsens {np.array2string(got[:, k], precision=6, suppress_small=True)}"
                    f" != oracle {np.array2string(expected[:, k], precision=6, suppress_small=True)}"
                )
    assert not problems, (where + "\n" if where else "") + "\n".join(problems)


def check_stack(folder: Path, spec: Stack, name: str = "chain.toml") -> None:
    chain = write_chain(folder, stack_toml(spec), name)
    # the columns are those documented, in the documented order
    expected_components = [(f"s{i}", c) for i, c in stack_components(spec)]
    assert list(chain.error_components) == expected_components
    assert_columns(chain, spec.q, oracle_stack(spec), 1e-12 * scale(spec), where=f"{spec.kind}: {spec}")


# ---------------------------------------------------------------------------
# explicit stacks

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
NX, NY, NZ = (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)


def _all(stage: Stage) -> Stage:
    """The stage with every component it may have in [stages.errors]."""
    return replace(stage, errors=allowed_components(stage))


MINIMAL = Stack(
    stages=(
        Stage("prismatic", X, (0, 0, 0.020)),
        Stage("prismatic", Y, (0, 0, 0.025), errors=("dz",)),
        Stage("prismatic", Z, (0, 0, 0.030)),
    ),
    q=(0.010, 0.020, 0.030),
    kind="minimal",
)

XYZ_TILT_ROT = Stack(
    stages=(
        _all(Stage("prismatic", X, (0, 0, 0.020))),
        _all(Stage("prismatic", Y, (0, 0, 0.030))),
        _all(Stage("prismatic", Z, (0, 0, 0.040))),
        _all(Stage("revolute", Y, (0, 0, 0.035))),  # goniometer: tilt about y
        _all(Stage("revolute", Z, (0, 0, 0.025))),  # rotary table
    ),
    tool_origin=(0, 0, 0.050),
    q=(0.120, 0.080, 0.010, 0.2, -1.1),
    kind="xyz-tilt-rot",
)


def test_minimal_y_stage_dz_is_along_z(tmp_path):
    """X, Y, Z stages with origins along z only: the Y stage's dz moves the tool along z."""
    chain = write_chain(tmp_path, stack_toml(MINIMAL))
    assert chain.error_components == (("s0", "repeatability"), ("s1", "repeatability"), ("s1", "dz"), ("s2", "repeatability"))
    # written by hand: a translation along z of the Y stage's frame (which is not rotated) is along z
    expected = np.zeros((6, 4))
    expected[:, 0] = (1, 0, 0, 0, 0, 0)
    expected[:, 1] = (0, 1, 0, 0, 0, 0)
    expected[:, 2] = (0, 0, 1, 0, 0, 0)
    expected[:, 3] = (0, 0, 1, 0, 0, 0)
    np.testing.assert_allclose(oracle_stack(MINIMAL), expected, atol=1e-15)  # the oracle agrees with the hand
    assert_columns(chain, MINIMAL.q, expected, 1e-12)


def test_y_stage_alone(tmp_path):
    """One Y stage 20 mm above the base, tool 50 mm above it: every component, checked by hand."""
    spec = Stack(stages=(_all(Stage("prismatic", Y, (0, 0, 0.020))),), tool_origin=(0, 0, 0.050), q=(0.030,), kind="y alone")
    chain = write_chain(tmp_path, stack_toml(spec))
    assert [c for _, c in chain.error_components] == ["repeatability", "dx", "dz", "rx", "ry", "rz"]
    arm = np.array([0.0, 0.0, 0.050])  # from the stage frame's origin to the tool, base axes
    expected = np.zeros((6, 6))
    expected[:, 0] = (0, 1, 0, 0, 0, 0)
    expected[:, 1] = (1, 0, 0, 0, 0, 0)
    expected[:, 2] = (0, 0, 1, 0, 0, 0)
    for k, e in enumerate(np.eye(3)):
        expected[:, 3 + k] = (*np.cross(e, arm), *e)
    np.testing.assert_allclose(oracle_stack(spec), expected, atol=1e-15)
    assert_columns(chain, spec.q, expected, 1e-12)


def test_x_stage_alone(tmp_path):
    spec = Stack(stages=(_all(Stage("prismatic", X, (0, 0, 0.020))),), tool_origin=(0.01, -0.02, 0.050), q=(0.030,), kind="x alone")
    chain = write_chain(tmp_path, stack_toml(spec))
    arm = np.array([0.01, -0.02, 0.050])
    expected = np.zeros((6, 6))
    expected[:, 0] = (1, 0, 0, 0, 0, 0)
    expected[:, 1] = (0, 1, 0, 0, 0, 0)
    expected[:, 2] = (0, 0, 1, 0, 0, 0)
    for k, e in enumerate(np.eye(3)):
        expected[:, 3 + k] = (*np.cross(e, arm), *e)
    np.testing.assert_allclose(oracle_stack(spec), expected, atol=1e-15)
    assert_columns(chain, spec.q, expected, 1e-12)


def test_z_stage_alone(tmp_path):
    spec = Stack(stages=(_all(Stage("prismatic", Z, (0.01, 0, 0.020))),), tool_origin=(0.02, 0.0, 0.050), q=(0.004,), kind="z alone")
    chain = write_chain(tmp_path, stack_toml(spec))
    arm = np.array([0.02, 0.0, 0.050])
    expected = np.zeros((6, 6))
    expected[:, 0] = (0, 0, 1, 0, 0, 0)
    expected[:, 1] = (1, 0, 0, 0, 0, 0)
    expected[:, 2] = (0, 1, 0, 0, 0, 0)
    for k, e in enumerate(np.eye(3)):
        expected[:, 3 + k] = (*np.cross(e, arm), *e)
    np.testing.assert_allclose(oracle_stack(spec), expected, atol=1e-15)
    assert_columns(chain, spec.q, expected, 1e-12)


def test_xyz_tilt_rot_example(tmp_path):
    """The README's X-Y-Z + goniometer (tilt about y) + rotary stack, every component of every stage."""
    check_stack(tmp_path, XYZ_TILT_ROT)


def test_xyz_tilt_rot_example_file_columns(tmp_path):
    """examples/xyz_tilt_rot.toml as shipped (repeatabilities only) plus a goniometer error table."""
    text = (Path(__file__).parent.parent / "examples" / "xyz_tilt_rot.toml").read_text()
    text = text.replace('repeatability = "20 urad"\n', 'repeatability = "20 urad"\n[stages.errors]\nrx = "5 urad"\nrz = "5 urad"\ndz = "1 um"\n')
    chain = write_chain(tmp_path, text)
    spec = Stack(
        stages=(
            Stage("prismatic", X, (0, 0, 0.020)),
            Stage("prismatic", Y, (0, 0, 0.030)),
            Stage("prismatic", Z, (0, 0, 0.040)),
            Stage("revolute", Y, (0, 0, 0.035), errors=("dz", "rx", "rz")),
            Stage("revolute", Z, (0, 0, 0.025)),
        ),
        tool_origin=(0, 0, 0.050),
        q=(0.1, 0.05, 0.02, -0.3, 2.0),
    )
    assert [c for _, c in chain.error_components] == [c for _, c in stack_components(spec)]
    assert_columns(chain, spec.q, oracle_stack(spec), 1e-12)


_XYZTR_CASES = [(i, c) for i, s in enumerate(XYZ_TILT_ROT.stages) for c in ("repeatability", *s.errors)]


@pytest.fixture(scope="module")
def xyz_tilt_rot_chain(tmp_path_factory):
    return write_chain(tmp_path_factory.mktemp("xyztr"), stack_toml(XYZ_TILT_ROT))


@pytest.mark.parametrize(
    "index,component", _XYZTR_CASES, ids=[f"{['x', 'y', 'z', 'tilt', 'rot'][i]}-{c}" for i, c in _XYZTR_CASES]
)
def test_every_component_of_every_stage_of_xyz_tilt_rot(xyz_tilt_rot_chain, index, component):
    """One column at a time (so each wrong one is named), at three configurations, both kernel forms."""
    chain = xyz_tilt_rot_chain
    k = list(chain.error_components).index((f"s{index}", component))
    for q in (XYZ_TILT_ROT.q, (0.0, 0.0, 0.0, 0.0, 0.0), (-0.03, 0.07, 0.09, -1.2, 2.9)):
        expected = oracle_stack(XYZ_TILT_ROT, q)[:, k]
        for form, got in kinsens_forms(chain, q).items():
            np.testing.assert_allclose(got[:, k], expected, rtol=0, atol=1e-12, err_msg=f"{form} at q = {q}")


def test_axes_along_minus_x_minus_y_minus_z(tmp_path):
    spec = Stack(
        stages=(
            _all(Stage("prismatic", NX, (0, 0, 0.020))),
            _all(Stage("prismatic", NY, (0, 0, 0.025))),
            _all(Stage("prismatic", NZ, (0.01, 0, 0.030))),
            _all(Stage("revolute", NY, (0, 0, 0.035))),
            _all(Stage("revolute", NZ, (0, 0.005, 0.025))),
            _all(Stage("revolute", NX, (0, 0, 0.01))),
        ),
        tool_origin=(0.003, 0.0, 0.040),
        q=(0.04, 0.03, 0.02, 0.4, -0.9, 0.25),
        kind="minus axes",
    )
    check_stack(tmp_path, spec)


def test_minus_x_and_x_stages_only(tmp_path):
    """Stages along +-x and +-z only (no y axis anywhere): the part the defect should not reach."""
    spec = Stack(
        stages=(
            _all(Stage("prismatic", X, (0, 0, 0.020))),
            _all(Stage("prismatic", NX, (0, 0.01, 0.025))),
            _all(Stage("prismatic", Z, (0.01, 0, 0.030))),
            _all(Stage("revolute", NZ, (0, 0, 0.025))),
        ),
        tool_origin=(0.003, 0.0, 0.040),
        q=(0.04, 0.03, 0.02, 0.4),
        kind="x and z axes",
    )
    check_stack(tmp_path, spec)


def test_minus_z_stage_under_a_z_stage(tmp_path):
    """By hand: a -z stage with a +z stage on it (collinear, anti-parallel): its own x, y are the base's."""
    spec = Stack(
        stages=(_all(Stage("prismatic", NZ)), _all(Stage("prismatic", Z))),
        tool_origin=(0.01, 0.02, 0.03),
        q=(0.02, 0.03),
        kind="-z under +z",
    )
    chain = write_chain(tmp_path, stack_toml(spec))
    assert [c for s, c in chain.error_components if s == "s0"] == ["repeatability", "dx", "dy", "rx", "ry", "rz"]
    # stage 0's frame: the base frame moved down by q0; the tool is at (0.01, 0.02, 0.03 - q0 + q1) from its origin
    arm = np.array([0.01, 0.02, 0.03 + 0.03])
    expected = np.zeros((6, 6))
    expected[:, 0] = (0, 0, -1, 0, 0, 0)
    expected[:, 1] = (1, 0, 0, 0, 0, 0)
    expected[:, 2] = (0, 1, 0, 0, 0, 0)
    for k, e in enumerate(np.eye(3)):
        expected[:, 3 + k] = (*np.cross(e, arm), *e)
    np.testing.assert_allclose(oracle_stack(spec)[:, :6], expected, atol=1e-15)
    check_stack(tmp_path, spec, "again.toml")


@pytest.mark.parametrize(
    "frame",
    [(0, 0, QUARTER), (QUARTER, 0, 0), (0, QUARTER, 0), (QUARTER, QUARTER, 0), (-QUARTER, 0, 2 * QUARTER), (0.3, -0.7, 1.1), (1e-9, 0, 0)],
    ids=["yaw90", "roll90", "pitch90", "roll90-pitch90", "roll-90-yaw180", "generic", "roll1e-9"],
)
def test_rotated_stage_frames(tmp_path, frame):
    """Stage frames turned by rpy: the errors are in the turned frame after the motion."""
    spec = Stack(
        stages=(
            _all(Stage("prismatic", X, (0, 0, 0.020), rpy=frame)),
            _all(Stage("prismatic", Y, (0.01, 0, 0.025))),
            _all(Stage("revolute", Z, (0, 0, 0.030), rpy=frame)),
            _all(Stage("revolute", X, (0, 0.02, 0.010), rpy=(0, 0, QUARTER))),
        ),
        tool_origin=(0.0, 0.01, 0.050),
        tool_rpy=frame,
        q=(0.03, 0.02, 0.7, -0.4),
        kind=f"rpy {frame}",
    )
    check_stack(tmp_path, spec)


def test_yawed_x_stage_moves_along_base_y(tmp_path):
    """By hand: an X stage yawed by 90 deg moves along base y; its own dy is along base -x, its rz about base z."""
    spec = Stack(stages=(_all(Stage("prismatic", X, (0, 0, 0.020), rpy=(0, 0, QUARTER))),), tool_origin=(0, 0, 0.05), q=(0.02,))
    chain = write_chain(tmp_path, stack_toml(spec))
    got = kinsens.error_jacobian(chain, spec.q)
    labels = [c for _, c in chain.error_components]
    np.testing.assert_allclose(got[:, labels.index("repeatability")], (0, 1, 0, 0, 0, 0), atol=1e-12)
    np.testing.assert_allclose(got[:, labels.index("dy")], (-1, 0, 0, 0, 0, 0), atol=1e-12)
    np.testing.assert_allclose(got[:, labels.index("dz")], (0, 0, 1, 0, 0, 0), atol=1e-12)
    # rx of the stage is about base y: the tool 50 mm above moves along base +x by 0.05 per rad
    np.testing.assert_allclose(got[:, labels.index("rx")], (0.05, 0, 0, 0, 1, 0), atol=1e-12)


@pytest.mark.parametrize("joint", ["prismatic", "revolute"])
def test_oblique_axis_with_all_six_components(tmp_path, joint):
    """An oblique axis: all six components in [stages.errors] plus the repeatability along the axis."""
    spec = Stack(
        stages=(
            _all(Stage("prismatic", X, (0, 0, 0.020))),
            _all(Stage(joint, (1.0, 1.0, 0.0), (0, 0.01, 0.025))),
            _all(Stage("revolute", (1.0, -2.0, 2.0), (0.005, 0, 0.030), rpy=(0.2, 0, 0))),
        ),
        tool_origin=(0.0, 0.01, 0.040),
        q=(0.03, 0.02 if joint == "prismatic" else 0.3, -0.5),
        kind="oblique",
    )
    assert len(spec.stages[1].errors) == 6 and len(spec.stages[2].errors) == 6
    check_stack(tmp_path, spec)


# ---------------------------------------------------------------------------
# D-H chains


@dataclass(frozen=True)
class Row:
    joint: str
    a: float
    alpha: float
    d: float
    theta: float
    errors: tuple[str, ...] = ()


def dh_toml(rows, convention, tool_origin=(0, 0, 0), tool_rpy=(0, 0, 0)) -> str:
    lines = ['name = "oracle-dh"', f'convention = "{convention}"']
    for i, r in enumerate(rows):
        var = f"q{i}"
        lo, hi = RANGE[r.joint]
        unit_ = "m" if r.joint == "prismatic" else "rad"
        lines += [
            "",
            "[[stages]]",
            f'name = "s{i}"',
            f'joint = "{r.joint}"',
            f'variable = "{var}"',
            f'a = "{r.a!r}"',
            f'alpha = "{r.alpha!r}"',
            f'd = "{var} + {r.d!r}"' if r.joint == "prismatic" else f'd = "{r.d!r}"',
            f'theta = "{var} + {r.theta!r}"' if r.joint == "revolute" else f'theta = "{r.theta!r}"',
            f'range = ["{lo!r} {unit_}", "{hi!r} {unit_}"]',
            f'repeatability = "1e-6 {unit_}"',
        ]
        if r.errors:
            lines.append("[stages.errors]")
            lines += [f'{c} = "1e-6 {"m" if c[0] == "d" else "rad"}"' for c in r.errors]
    lines += ["", "[tool]", f"origin = {_triple(tool_origin, _length)}", f"rpy = {_triple(tool_rpy, _angle)}"]
    return "\n".join(lines) + "\n"


def dh_pose(rows, convention, tool_origin, tool_rpy, q, bump=None) -> np.ndarray:
    t = _eye()
    for i, r in enumerate(rows):
        step = 1j * H if bump == (i, "repeatability") else 0.0
        d = r.d + q[i] + step if r.joint == "prismatic" else r.d
        theta = r.theta + q[i] + step if r.joint == "revolute" else r.theta
        err = error_transform(bump[1], None) if bump is not None and bump[0] == i and bump[1] != "repeatability" else _eye()
        if convention == "standard":
            t = t @ rz(theta) @ trans((0, 0, d)) @ err @ trans((r.a, 0, 0)) @ rx(r.alpha)
        else:
            t = t @ rx(r.alpha) @ trans((r.a, 0, 0)) @ rz(theta) @ trans((0, 0, d)) @ err
    return t @ trans(tool_origin) @ rpy(*tool_rpy)


def _dh_all(row: Row) -> Row:
    own = "dz" if row.joint == "prismatic" else "rz"
    return replace(row, errors=tuple(c for c in COMPONENTS if c != own))


DH_ROWS = (
    _dh_all(Row("prismatic", 0.02, QUARTER, 0.01, 0.0)),
    _dh_all(Row("revolute", 0.015, -0.6, 0.03, 0.4)),
    _dh_all(Row("prismatic", 0.0, 0.0, 0.0, QUARTER)),
    _dh_all(Row("revolute", 0.0, QUARTER, 0.025, 0.0)),
    _dh_all(Row("revolute", 0.01, 0.0, -0.02, -0.7)),
)


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_dh_chain_every_component(tmp_path, convention):
    tool_o, tool_r = (0.005, -0.01, 0.04), (0.1, -0.2, 0.3)
    chain = write_chain(tmp_path, dh_toml(DH_ROWS, convention, tool_o, tool_r))
    comps = [(i, c) for i, r in enumerate(DH_ROWS) for c in ("repeatability", *r.errors)]
    assert list(chain.error_components) == [(f"s{i}", c) for i, c in comps]
    for q in ((0.03, 0.5, 0.02, -0.8, 1.9), (0.0,) * 5, (-0.04, -2.5, 0.09, 2.9, -0.1)):
        expected = columns_by_complex_step(lambda qq, b: dh_pose(DH_ROWS, convention, tool_o, tool_r, qq, b), np.array(q), comps)
        assert_columns(chain, q, expected, 1e-12, where=f"{convention} at q = {q}")


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_dh_single_prismatic_stage_by_hand(tmp_path, convention):
    """One prismatic D-H row (a = alpha = theta = 0): the stage frame is the base; tool 50 mm along x."""
    rows = (_dh_all(Row("prismatic", 0.0, 0.0, 0.0, 0.0)),)
    chain = write_chain(tmp_path, dh_toml(rows, convention, (0.05, 0, 0)))
    got = kinsens.error_jacobian(chain, [0.02])
    labels = [c for _, c in chain.error_components]
    assert labels == ["repeatability", "dx", "dy", "rx", "ry", "rz"]
    # the stage frame sits at (0, 0, 0.02): the tool is 50 mm along its x
    arm = np.array([0.05, 0.0, 0.0])
    expected = np.zeros((6, 6))
    expected[:, 0] = (0, 0, 1, 0, 0, 0)
    expected[:, 1] = (1, 0, 0, 0, 0, 0)
    expected[:, 2] = (0, 1, 0, 0, 0, 0)
    for k, e in enumerate(np.eye(3)):
        expected[:, 3 + k] = (*np.cross(e, arm), *e)
    np.testing.assert_allclose(got, expected, atol=1e-12)


# ---------------------------------------------------------------------------
# random stacks, weighted towards degenerate geometry

ALIGNED = (X, Y, Z, NX, NY, NZ)
OBLIQUE = ((1.0, 1.0, 0.0), (0.0, 1.0, -1.0), (1.0, -2.0, 2.0), (3.0, 0.0, 4.0), (1.0, 1.0, 1.0))
LENGTHS = (0.0, 0.02, -0.035, 0.1, 0.005)
GENERIC_ANGLES = (0.0, 0.3, -1.1, 2.0)
TINY = 1e-9
KINDS = (
    "generic",
    "zero offsets",
    "origins along z",
    "intersecting",
    "parallel",
    "anti-parallel",
    "nearly parallel",
)

_axis_any = st.one_of(st.sampled_from(ALIGNED), st.sampled_from(ALIGNED), st.sampled_from(OBLIQUE))
_length_s = st.sampled_from(LENGTHS)
_origin_any = st.one_of(st.just((0.0, 0.0, 0.0)), st.tuples(st.just(0.0), st.just(0.0), _length_s), st.tuples(_length_s, _length_s, _length_s))
_quarters = st.tuples(*[st.sampled_from((0.0, QUARTER, -QUARTER, 2 * QUARTER))] * 3)
_tiny_rpy = st.sampled_from(((TINY, 0.0, 0.0), (0.0, TINY, 0.0), (0.0, 0.0, TINY), (TINY, -TINY, 0.0)))
_rpy_any = st.one_of(st.just((0.0, 0.0, 0.0)), _quarters, st.tuples(*[st.sampled_from(GENERIC_ANGLES)] * 3), _tiny_rpy)


@st.composite
def stacks(draw, oblique_errors: bool = False, axes=None, across: bool = True):
    """A random stack of 2-6 stages; every stage has every component it may have in [stages.errors].

    The geometry is drawn by kind, each degenerate kind as often as the generic one.
    With *across* False, nearly parallel axes are offset only along the previous
    axis (they intersect): an offset across them puts their common normal
    offset / 1e-9 away, see :func:`test_nearly_parallel_axes_offset_across`.
    """
    kind = draw(st.sampled_from(KINDS))
    n = draw(st.integers(2, 6))
    axis_s = _axis_any if axes is None else st.sampled_from(axes)
    first = draw(axis_s)
    stages = []
    prev_axis = None
    for i in range(n):
        joint = draw(st.sampled_from(("prismatic", "revolute")))
        axis, origin, frame = draw(axis_s), draw(_origin_any), draw(_rpy_any)
        if kind == "zero offsets":
            origin = (0.0, 0.0, 0.0)
            frame = draw(st.one_of(st.just((0.0, 0.0, 0.0)), _quarters))
        elif kind == "origins along z":
            origin = (0.0, 0.0, draw(_length_s))
            frame = (0.0, 0.0, 0.0)
        elif kind == "intersecting" and prev_axis is not None:
            origin = tuple(float(x) for x in draw(_length_s) * unit(prev_axis))  # on the previous axis
            frame = draw(st.one_of(st.just((0.0, 0.0, 0.0)), _quarters, st.tuples(*[st.sampled_from(GENERIC_ANGLES)] * 3)))
        elif kind in ("parallel", "anti-parallel", "nearly parallel"):
            axis = first if kind != "anti-parallel" or i % 2 == 0 else tuple(-a for a in first)
            frame = draw(_tiny_rpy) if kind == "nearly parallel" and i > 0 else (0.0, 0.0, 0.0)
            if kind == "nearly parallel" and not across and prev_axis is not None:
                origin = tuple(float(x) for x in draw(_length_s) * unit(prev_axis))
        stage = Stage(joint, axis, origin, frame)
        own = own_component(stage)
        if own is not None or oblique_errors:
            stage = _all(stage)
        stages.append(stage)
        prev_axis = axis
    tool_origin = draw(_origin_any)
    tool_rpy = draw(_rpy_any)
    q = tuple(
        draw(st.one_of(st.just(0.0), st.floats(*RANGE[s.joint], allow_nan=False, allow_infinity=False)))
        for s in stages
    )
    return Stack(tuple(stages), tool_origin, tool_rpy, q, kind)


# one example of each degenerate kind, so each is run every time
EX_ZERO = Stack(
    (_all(Stage("prismatic", X)), _all(Stage("prismatic", Y)), _all(Stage("revolute", Z)), _all(Stage("revolute", Y))),
    q=(0.02, 0.03, 0.5, -0.2), kind="zero offsets",
)
EX_Z_ONLY = Stack(
    (_all(Stage("prismatic", X, (0, 0, 0.02))), _all(Stage("prismatic", Y, (0, 0, 0.025))), _all(Stage("prismatic", Z, (0, 0, 0.03))),
     _all(Stage("revolute", Z, (0, 0, 0.01)))),
    tool_origin=(0, 0, 0.05), q=(0.01, 0.02, 0.03, 1.0), kind="origins along z",
)
EX_INTERSECTING = Stack(
    (_all(Stage("revolute", X, (0, 0, 0.02))), _all(Stage("revolute", Y, (0.01, 0, 0))), _all(Stage("revolute", Z, (0, 0.02, 0)))),
    tool_origin=(0.01, 0, 0.03), q=(0.3, -0.4, 1.2), kind="intersecting",
)
EX_PARALLEL = Stack(
    (_all(Stage("prismatic", Y, (0, 0, 0.01))), _all(Stage("revolute", Y, (0.02, 0.01, 0.0))), _all(Stage("prismatic", Y, (0.0, 0.0, 0.03)))),
    tool_origin=(0.0, 0.0, 0.05), q=(0.02, 0.4, 0.05), kind="parallel",
)
EX_ANTIPARALLEL = Stack(
    (_all(Stage("revolute", Z)), _all(Stage("revolute", NZ, (0.02, 0, 0.01))), _all(Stage("prismatic", Z, (0, 0.01, 0))),
     _all(Stage("prismatic", NZ))),
    tool_origin=(0.01, 0.0, 0.02), q=(0.3, -1.0, 0.02, 0.01), kind="anti-parallel",
)
EX_NEAR_PARALLEL = Stack(
    (_all(Stage("revolute", Z)), _all(Stage("revolute", Z, (0.02, 0.0, 0.03), rpy=(TINY, 0, 0))), _all(Stage("prismatic", X, (0, 0, 0.01)))),
    tool_origin=(0.0, 0.0, 0.04), q=(0.5, -0.7, 0.03), kind="nearly parallel",
)
EX_NEAR_PARALLEL_OFFSET = Stack(
    (_all(Stage("prismatic", X)), _all(Stage("prismatic", X, (0.01, 0.02, 0.03), rpy=(0, 0, TINY))), _all(Stage("revolute", Z, (0, 0, 0.01)))),
    tool_origin=(0.0, 0.01, 0.04), q=(0.05, 0.02, 0.3), kind="nearly parallel",
)

# no shrinking: every example derives a chain symbolically, and shrinking one failure takes minutes on
# two cores; the failing example is printed as drawn (its kind and every wrong column are in the message)
_PHASES = (Phase.explicit, Phase.reuse, Phase.generate)
_PROPERTY = settings(
    max_examples=10, deadline=None, phases=_PHASES,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@_PROPERTY
@given(spec=stacks())
@example(spec=EX_ZERO)
@example(spec=EX_Z_ONLY)
@example(spec=EX_INTERSECTING)
@example(spec=EX_PARALLEL)
@example(spec=EX_ANTIPARALLEL)
@example(spec=EX_NEAR_PARALLEL)
@example(spec=EX_NEAR_PARALLEL_OFFSET)
def test_random_stacks_against_the_oracle(tmp_path_factory, spec):
    """Every error column of random stacks (axis-aligned stages carry every component) equals the oracle."""
    check_stack(tmp_path_factory.mktemp("stack"), spec)


@_PROPERTY
@given(spec=stacks(axes=(X, Z, NX, NZ), across=False))
@example(spec=replace(EX_ANTIPARALLEL, kind="anti-parallel, x and z"))
@example(spec=Stack((_all(Stage("prismatic", NZ)), _all(Stage("revolute", Z))), q=(0.02, 0.5), kind="-z under +z, x and z"))
@example(spec=Stack(
    (_all(Stage("prismatic", X, (0, 0, 0.02))), _all(Stage("prismatic", Z, (0, 0, 0.03))), _all(Stage("revolute", Z, (0, 0, 0.01))),
     _all(Stage("revolute", X))),
    tool_origin=(0, 0, 0.05), q=(0.01, 0.03, 1.0, 0.2), kind="origins along z, x and z"))
@example(spec=Stack(
    (_all(Stage("revolute", X)), _all(Stage("revolute", Z)), _all(Stage("prismatic", NX))),
    q=(0.4, 1.0, 0.02), kind="zero offsets, x and z"))
def test_random_stacks_of_x_and_z_axes_against_the_oracle(tmp_path_factory, spec):
    """The same with stage axes along +-x and +-z of their (turned) frames only."""
    check_stack(tmp_path_factory.mktemp("stack"), spec)


@pytest.mark.parametrize(
    "spec", [EX_NEAR_PARALLEL_OFFSET, replace(EX_NEAR_PARALLEL, stages=(EX_NEAR_PARALLEL.stages[0], replace(EX_NEAR_PARALLEL.stages[1], origin=(0.0, 0.02, 0.03)), EX_NEAR_PARALLEL.stages[2]))],
    ids=["x-stages", "z-rotaries"],
)
def test_nearly_parallel_axes_offset_across(tmp_path, spec):
    """Two stages 1e-9 rad from parallel, offset across each other: a valid stack (the convention has no limit)."""
    check_stack(tmp_path, spec)


@settings(max_examples=6, deadline=None, phases=_PHASES, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(spec=stacks(oblique_errors=True, axes=OBLIQUE + ALIGNED))
@example(spec=Stack(
    (_all(Stage("prismatic", (1.0, 1.0, 0.0))), _all(Stage("revolute", (0.0, 1.0, -1.0), (0, 0, 0.02))), _all(Stage("revolute", Z, (0.01, 0, 0.01)))),
    tool_origin=(0, 0, 0.03), q=(0.02, 0.3, -0.6), kind="oblique, intersecting"))
def test_random_stacks_with_errors_on_oblique_axes(tmp_path_factory, spec):
    """Oblique stages with all six components in [stages.errors] plus the repeatability along their axis."""
    check_stack(tmp_path_factory.mktemp("stack"), spec)


def _stage_frames(spec: Stack, q) -> list[np.ndarray]:
    """F_i of every stage (after its motion), real."""
    t, out = _eye(), []
    for s, qi in zip(spec.stages, q):
        t = t @ trans(s.origin) @ rpy(*s.rpy)
        t = t @ (trans(unit(s.axis) * qi) if s.joint == "prismatic" else rodrigues(s.axis, qi))
        out.append(t.real)
    return out


@settings(max_examples=60, deadline=None)
@given(spec=stacks(oblique_errors=True), pivot=st.tuples(_length_s, _length_s, _length_s))
def test_the_oracle_equals_the_small_twist_formula(spec, pivot):
    """The oracle itself (no kinsens): its columns equal the first-order formula of a twist at F_i about a pivot.

    ``dp = R_i d + (R_i r) x (p_tool - o_i - R_i pivot)``, ``dphi = R_i r``; the
    repeatability: ``R_i a`` (prismatic) or ``(R_i a) x (p_tool - o_i)``, ``R_i a`` (revolute).
    """
    spec = replace(spec, stages=tuple(replace(s, pivot=pivot) for s in spec.stages))
    q = np.asarray(spec.q)
    got = oracle_stack(spec)
    frames = _stage_frames(spec, q)
    tool = stack_pose(spec, q).real[:3, 3]
    for k, (i, comp) in enumerate(stack_components(spec)):
        r, o = frames[i][:3, :3], frames[i][:3, 3]
        a = r @ unit(spec.stages[i].axis)
        if comp == "repeatability":
            want = np.r_[a, 0, 0, 0] if spec.stages[i].joint == "prismatic" else np.r_[np.cross(a, tool - o), a]
        elif comp.startswith("d"):
            want = np.r_[r[:, "xyz".index(comp[1])], 0, 0, 0]
        else:
            w = r[:, "xyz".index(comp[1])]
            want = np.r_[np.cross(w, tool - o - r @ np.asarray(pivot)), w]
        np.testing.assert_allclose(got[:, k], want, rtol=0, atol=1e-14 * scale(spec), err_msg=f"{i} {comp}")


# ---------------------------------------------------------------------------
# budget and Monte Carlo on stacks

ABBE_X = Stack(
    (Stage("prismatic", X, errors=("ry",), half_widths=(("ry", 25e-6),), repeatability=1e-6),),
    tool_origin=(0.0, 0.0, 0.100),
    q=(0.05,),
)


def test_abbe_budget_of_an_x_stage(tmp_path):
    """Repeatability 1 um, pitch 25 urad, tool 100 mm above: the linear worst case is 1 + 2.5 = 3.5 um."""
    chain = write_chain(tmp_path, stack_toml(ABBE_X))
    expected = oracle_stack(ABBE_X)
    np.testing.assert_allclose(expected[:, 1], (0.1, 0, 0, 0, 1, 0), atol=1e-15)
    b = kinsens.budget(chain, at={"q0": 0.05}, samples=1000)
    assert b.position.worst_case == pytest.approx(3.5e-6, rel=1e-12)
    assert b.rotation.worst_case == pytest.approx(25e-6, rel=1e-12)
    contributions = {c.component: c.contribution for c in b.position.contributions}
    assert contributions == pytest.approx({"repeatability": 1e-6, "ry": 2.5e-6}, rel=1e-12)
    # over the workspace: the same (the columns are constant)
    w = kinsens.budget(chain, samples=1000)
    assert w.position.worst_case == pytest.approx(3.5e-6, rel=1e-12)
    assert w.position.bound == pytest.approx(3.5e-6, rel=1e-9)


def test_abbe_monte_carlo_of_an_x_stage(tmp_path, capsys):
    """Monte Carlo through the nonlinear kinematics: never above the linear 3.5 um, and close to it."""
    chain = write_chain(tmp_path, stack_toml(ABBE_X))
    result = monte_carlo(chain, samples=100_000, seed=3)
    assert result.sigma_p == pytest.approx(3.5e-6, rel=1e-12)
    assert result.max_p <= 3.5e-6 * (1 + 1e-9)
    assert result.max_p >= 0.99 * 3.5e-6  # the Abbe term is sampled, not lost
    assert result.vertex_p == pytest.approx(3.5e-6, rel=1e-6)
    assert result.within_bound and result.vertex_within_allowance
    assert main(["mc", str(tmp_path / "chain.toml"), "--samples", "20000", "--seed", "1"]) == 0, capsys.readouterr().out


def test_dz_of_an_x_stage_is_not_added_along_the_motion(tmp_path, capsys):
    """dz = 2 um is across the motion: the worst case is hypot(3.5, 2) um, not 3.5 + 2."""
    spec = replace(
        ABBE_X,
        stages=(Stage("prismatic", X, errors=("dz", "ry"), half_widths=(("ry", 25e-6), ("dz", 2e-6)), repeatability=1e-6),),
    )
    chain = write_chain(tmp_path, stack_toml(spec))
    expected = oracle_stack(spec)
    np.testing.assert_allclose(expected[:, 1], (0, 0, 1, 0, 0, 0), atol=1e-15)
    assert_columns(chain, spec.q, expected, 1e-12)
    b = kinsens.budget(chain, at={"q0": 0.05}, samples=1000)
    assert b.position.worst_case == pytest.approx(math.hypot(3.5e-6, 2e-6), rel=1e-12)
    result = monte_carlo(chain, samples=100_000, seed=4)
    assert result.sigma_p == pytest.approx(math.hypot(3.5e-6, 2e-6), rel=1e-9)
    assert result.max_p <= math.hypot(3.5e-6, 2e-6) * (1 + 1e-9)
    assert result.max_p >= 0.98 * math.hypot(3.5e-6, 2e-6)
    assert result.within_bound and result.vertex_within_allowance
    assert main(["mc", str(tmp_path / "chain.toml"), "--samples", "20000"]) == 0, capsys.readouterr().out


def _brute_force_worst(C: np.ndarray, h: np.ndarray) -> float:
    """max ||C diag(h) s|| over every sign vector s (the linear worst case, exactly, for few columns)."""
    best = 0.0
    for s in itertools.product((-1.0, 1.0), repeat=C.shape[1]):
        best = max(best, float(np.linalg.norm(C @ (h * np.array(s)))))
    return best


def test_budget_of_xyz_tilt_rot_equals_the_oracle_worst_case(tmp_path):
    """The budget's worst case at a configuration equals the vertex maximum over the oracle's columns."""
    spec = Stack(
        stages=(
            Stage("prismatic", X, (0, 0, 0.020), errors=("dz", "ry"), half_widths=(("dz", 2e-6), ("ry", 20e-6))),
            Stage("prismatic", Y, (0, 0, 0.030), errors=("dz", "rx"), half_widths=(("dz", 1e-6), ("rx", 15e-6))),
            Stage("prismatic", Z, (0, 0, 0.040), errors=("rx", "ry"), half_widths=(("rx", 5e-6), ("ry", 5e-6))),
            Stage("revolute", Y, (0, 0, 0.035), errors=("rx", "rz"), half_widths=(("rx", 10e-6), ("rz", 10e-6))),
            Stage("revolute", Z, (0, 0, 0.025), errors=("dz",), half_widths=(("dz", 1e-6),)),
        ),
        tool_origin=(0, 0, 0.050),
        q=(0.1, 0.05, 0.02, 0.3, 1.0),
    )
    chain = write_chain(tmp_path, stack_toml(spec))
    C = oracle_stack(spec)
    h = np.array([
        (1e-6 if s.repeatability is None else s.repeatability) if c == "repeatability" else _half_width(s, c)
        for s in spec.stages for c in ("repeatability", *s.errors)
    ])
    np.testing.assert_allclose(np.asarray(chain.error_half_widths()), h, rtol=1e-15)
    b = kinsens.budget(chain, at=dict(zip(chain.variables, spec.q)), samples=1000)
    assert b.position.worst_case == pytest.approx(_brute_force_worst(C[:3], h), rel=1e-9)
    assert b.rotation.worst_case == pytest.approx(_brute_force_worst(C[3:], h), rel=1e-9)


# ---------------------------------------------------------------------------
# the error pivot


def test_error_pivot_moves_the_abbe_arm(tmp_path):
    """error_pivot: the rotation errors turn about the pivot, as the product of transforms says."""
    at_tool = replace(ABBE_X, stages=(replace(ABBE_X.stages[0], pivot=(0.0, 0.0, 0.100)),))
    below = replace(ABBE_X, stages=(replace(ABBE_X.stages[0], pivot=(0.0, 0.0, -0.050)),))
    # by hand, and the oracle agrees: a pivot at the tool removes the Abbe term; 50 mm below the stage lengthens the arm to 150 mm
    np.testing.assert_allclose(oracle_stack(at_tool)[:, 1], (0, 0, 0, 0, 1, 0), atol=1e-15)
    np.testing.assert_allclose(oracle_stack(below)[:, 1], (0.150, 0, 0, 0, 1, 0), atol=1e-15)
    for name, spec, worst in (("at-tool", at_tool, 1e-6), ("below", below, 1e-6 + 0.150 * 25e-6)):
        folder = tmp_path / name
        folder.mkdir()
        chain = write_chain(folder, stack_toml(spec))
        assert_columns(chain, spec.q, oracle_stack(spec), 1e-12, where=name)
        b = kinsens.budget(chain, at={"q0": 0.05}, samples=1000)
        assert b.position.worst_case == pytest.approx(worst, rel=1e-12)


def test_error_pivot_on_turned_stages(tmp_path):
    """Pivots off the origin on a Y stage, a goniometer and a turned rotary stage: every column."""
    spec = Stack(
        stages=(
            _all(Stage("prismatic", X, (0, 0, 0.020))),
            replace(_all(Stage("prismatic", Y, (0, 0, 0.030))), pivot=(0.01, -0.02, 0.03)),
            replace(_all(Stage("revolute", Y, (0, 0, 0.035))), pivot=(0.0, 0.0, 0.015)),
            replace(_all(Stage("revolute", Z, (0, 0.01, 0.025), rpy=(0.3, 0.0, QUARTER))), pivot=(0.005, 0.0, -0.01)),
        ),
        tool_origin=(0.0, 0.0, 0.050),
        q=(0.05, 0.02, -0.3, 0.8),
        kind="pivots",
    )
    check_stack(tmp_path, spec)


# ---------------------------------------------------------------------------
# kinsens dh --out and the errors tables


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_dh_out_keeps_the_budget_or_refuses(tmp_path, capsys, convention):
    """`kinsens dh CHAIN --out FILE.toml` must not drop [stages.errors] silently."""
    spec = Stack(
        stages=(
            Stage("prismatic", X, (0, 0, 0.020), errors=("dz", "ry"), half_widths=(("dz", 2e-6), ("ry", 20e-6))),
            Stage("prismatic", Y, (0, 0, 0.030), errors=("rx",), half_widths=(("rx", 15e-6),)),
            Stage("revolute", Y, (0, 0, 0.035), errors=("rx", "rz"), half_widths=(("rx", 10e-6), ("rz", 10e-6))),
            Stage("revolute", Z, (0, 0, 0.025), errors=("dz",), half_widths=(("dz", 1e-6),)),
        ),
        tool_origin=(0, 0, 0.050),
        q=(0.1, 0.05, 0.3, 1.0),
    )
    src = tmp_path / "stack.toml"
    src.write_text(stack_toml(spec))
    out = tmp_path / "dh.toml"
    status = main(["dh", str(src), "--convention", convention, "--out", str(out)])
    captured = capsys.readouterr()
    if status == 2:  # refused, in one line, and nothing written
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
        assert not out.exists()
        return
    assert status == 0, captured.err
    original, written = kinsens.load_chain(str(src)), kinsens.load_chain(str(out))
    assert written.has_errors, "kinsens dh --out dropped the [stages.errors] tables"
    assert written.error_components == original.error_components
    for q in (spec.q, (0.0, 0.0, 0.0, 0.0), (-0.02, 0.08, -1.0, 2.5)):
        at = dict(zip(original.variables, q))
        a, b = kinsens.budget(original, at=at, samples=1000), kinsens.budget(written, at=at, samples=1000)
        for index in ("position", "rotation"):
            ia, ib = getattr(a, index), getattr(b, index)
            assert ib.worst_case == pytest.approx(ia.worst_case, rel=1e-9), (index, q)
            assert [c.contribution for c in ib.contributions] == pytest.approx([c.contribution for c in ia.contributions], rel=1e-9, abs=1e-15)
