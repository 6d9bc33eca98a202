"""Error components of stack stages: given in the stage's own frame after its motion.

Checked against an independent forward kinematics written here: the product
of the stack's transforms (URDF semantics) with an error transform
``Trans(dx, dy, dz) Rot(rx, ry, rz)`` inserted right after each stage's
motion, differentiated by central differences in every component.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kinsens
from kinsens.codegen import render as codegen
from kinsens.core.errors import ChainError
from kinsens.model.chain import parse_chain

COMPONENTS = ("dx", "dy", "dz", "rx", "ry", "rz")


def _rot(axis, angle):
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _rpy(r, p, y):
    return _rot([0, 0, 1], y) @ _rot([0, 1, 0], p) @ _rot([1, 0, 0], r)


def _h(rot=np.eye(3), trans=(0, 0, 0)):
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = trans
    return t


def reference_pose(stages, tool, q, errors):
    """Tool pose of a stack (numbers) with error twists (stage -> 6 components) inserted."""
    t = np.eye(4)
    for (joint, origin, rpy, axis), qi, e in zip(stages, q, errors):
        t = t @ _h(_rpy(*rpy), origin)
        if joint == "prismatic":
            t = t @ _h(trans=np.asarray(axis, float) / np.linalg.norm(axis) * qi)
        else:
            t = t @ _h(_rot(axis, qi))
        dx, dy, dz, rx, ry, rz = e
        t = t @ _h(trans=(dx, dy, dz)) @ _h(_rpy(rx, ry, rz))
    return t @ _h(_rpy(*tool[1]), tool[0])


def _toml(stages, tool, errors):
    lines = ['name = "errstack"', 'convention = "stack"']
    for k, ((joint, origin, rpy, axis), errs) in enumerate(zip(stages, errors)):
        lines += [
            "[[stages]]",
            f'name = "s{k}"',
            f'joint = "{joint}"',
            f'variable = "q{k}"',
            "origin = [" + ", ".join(f'"{v!r} m"' for v in origin) + "]",
            "rpy = [" + ", ".join(f'"{v!r} rad"' for v in rpy) + "]",
            "axis = [" + ", ".join(repr(float(v)) for v in axis) + "]",
            'range = ["-0.5 rad", "0.5 rad"]' if joint == "revolute" else 'range = ["0 m", "0.1 m"]',
            'repeatability = "1 urad"' if joint == "revolute" else 'repeatability = "1 um"',
        ]
        if errs:
            lines.append("[stages.errors]")
            lines += [f'{c} = "{v!r} {"m" if c[0] == "d" else "rad"}"' for c, v in errs]
    lines += ["[tool]", "origin = [" + ", ".join(f'"{v!r} m"' for v in tool[0]) + "]",
              "rpy = [" + ", ".join(f'"{v!r} rad"' for v in tool[1]) + "]"]
    return "\n".join(lines) + "\n"


_AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, -1, 0), (-1, 0, 0)]
_STAGE = st.tuples(
    st.sampled_from(["prismatic", "revolute"]),
    st.tuples(*[st.integers(-5, 5).map(lambda k: k / 100)] * 3),
    st.tuples(*[st.sampled_from([0.0, 0.3, -0.7, 1.5707963267948966])] * 3),
    st.sampled_from(_AXES),
)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stages=st.lists(_STAGE, min_size=1, max_size=4), seed=st.integers(0, 2**31 - 1))
def test_stack_error_columns_against_the_product_with_error_transforms(stages, seed):
    rng = np.random.default_rng(seed)
    tool = ((0.0, 0.01, 0.05), (0.0, 0.2, 0.0))
    errors = []
    for joint, _, _, axis in stages:
        own = ("d" if joint == "prismatic" else "r") + "xyz"[[abs(a) for a in axis].index(1)]
        errors.append([(c, 1e-6 * (k + 1)) for k, c in enumerate(COMPONENTS) if c != own])
    chain = parse_chain(_toml(stages, tool, errors), file="errstack.toml")
    q = np.array([rng.uniform(0, 0.1) if j == "prismatic" else rng.uniform(-0.5, 0.5) for j, *_ in stages])
    got = kinsens.error_jacobian(chain, q)
    assert got.shape == (6, len(chain.error_components))
    h = 1e-7
    base = reference_pose(stages, tool, q, [np.zeros(6)] * len(stages))
    for col, (stage, comp) in enumerate(chain.error_components):
        i = chain.stage_index(stage)
        if comp == "repeatability":
            continue  # the column of J, checked elsewhere
        k = COMPONENTS.index(comp)
        plus = [np.zeros(6) for _ in stages]
        minus = [np.zeros(6) for _ in stages]
        plus[i][k], minus[i][k] = h, -h
        tp, tm = reference_pose(stages, tool, q, plus), reference_pose(stages, tool, q, minus)
        dp = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
        w = ((tp[:3, :3] - tm[:3, :3]) / (2 * h)) @ base[:3, :3].T
        dphi = np.array([w[2, 1], w[0, 2], w[1, 0]])
        np.testing.assert_allclose(got[:3, col], dp, atol=2e-7)
        np.testing.assert_allclose(got[3:, col], dphi, atol=2e-7)
    # the composed kernel gives the same error Jacobian as the closed one
    mod = {}
    exec(compile(codegen.render(chain, form="composed"), "<kernel>", "exec"), mod)  # noqa: S102 - generated here
    closed = {}
    exec(compile(codegen.render(chain, form="closed"), "<kernel>", "exec"), closed)  # noqa: S102
    np.testing.assert_allclose(mod["error_jacobian"](q), closed["error_jacobian"](q), atol=1e-13)


def _one_stage(axis, errors, joint="prismatic"):
    return _toml([(joint, (0, 0, 0.02), (0, 0, 0), axis)], ((0, 0, 0.05), (0, 0, 0)), [errors])


def test_the_component_along_the_axis_is_the_repeatability():
    with pytest.raises(ChainError, match=r"stages\[0\].*errors\.dx.*repeatability"):
        parse_chain(_one_stage((1, 0, 0), [("dx", 1e-6)]), file="x.toml")
    with pytest.raises(ChainError, match=r"errors\.ry.*repeatability"):
        parse_chain(_one_stage((0, 1, 0), [("ry", 1e-6)], joint="revolute"), file="x.toml")
    chain = parse_chain(_one_stage((1, 0, 0), [("dz", 1e-6), ("ry", 2e-5)]), file="x.toml")
    assert chain.error_components == (("s0", "repeatability"), ("s0", "dz"), ("s0", "ry"))


def test_errors_on_an_oblique_axis_take_all_six_components():
    # none of the six is along the oblique axis: all are allowed, beside the repeatability along it
    chain = parse_chain(_one_stage((1, 1, 0), [("dx", 1e-6), ("dz", 2e-6), ("rz", 3e-6)]), file="x.toml")
    assert chain.stages[0].error_slots == ("repeatability", "dx", "dy", "dz", "rx", "ry", "rz")
    assert chain.error_components == (("s0", "repeatability"), ("s0", "dx"), ("s0", "dz"), ("s0", "rz"))
    assert chain.error_width == 7 and chain.error_columns() == (0, 1, 3, 6)
    # the repeatability is along the axis: (1, 1, 0)/sqrt(2); dx along the frame's x
    C = kinsens.error_jacobian(chain, np.array([0.01]))
    np.testing.assert_allclose(C[:, 0], [2**-0.5, 2**-0.5, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(C[:, 1], [1, 0, 0, 0, 0, 0], atol=1e-15)


def test_abbe_on_a_stack_linear_stage_with_pitch():
    # a linear stage along x, pitch about its y, tool 50 mm above its frame: |dp| = L * pitch
    chain = parse_chain(_one_stage((1, 0, 0), [("ry", 2e-5)]), file="x.toml")
    b = kinsens.budget(chain, at={"q0": 0.05}, samples=100)
    pitch_col = [c for c in b.position.contributions if c.component == "ry"][0]
    assert pitch_col.contribution == pytest.approx(0.05 * 2e-5, rel=1e-12)
