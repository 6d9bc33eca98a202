"""Stack chains: the stack format, [tool] and [base], and the D-H tables written of any chain.

References are written here: a product of numpy 4x4 transforms straight from
the stack's origins, rpy and axes (URDF semantics), and Jacobians by complex
step of that product.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from kinsens.core.errors import ChainError
from kinsens.model.chain import chain_from_rows, load_chain, parse_chain
from kinsens.model.chain.writer import dh_chain_toml
from kinsens.model.dh import StackError, dh_table
from kinsens.model.symbolic import derive

DATA = Path(__file__).parent / "data"
EXAMPLES = Path(__file__).parent.parent / "examples"
STACK_FILES = {
    "PPPP-Rt-Rz": DATA / "pppp_rt_rz_stack.toml",
    "PPPP-Rz-Rt": DATA / "pppp_rz_rt_stack.toml",
    "PPP-Rz-P-Rt": DATA / "ppp_rz_p_rt_stack.toml",
}


# ---------------------------------------------------------------------------
# the independent reference: numpy 4x4 products (complex-safe)


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=complex)


def _ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=complex)


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=complex)


def _tr(v):
    m = np.eye(4, dtype=complex)
    m[:3, 3] = v
    return m


def _about(axis, q):
    """Rotation by q about the unit axis, as exp of the skew matrix (independent of Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=complex)
    m = np.eye(4, dtype=complex)
    # power series of exp(q k): converges fast for |q| <= 4
    term, total = np.eye(3, dtype=complex), np.eye(3, dtype=complex)
    for j in range(1, 40):
        term = term @ (q * k) / j
        total = total + term
    m[:3, :3] = total
    return m


def stack_forward(stages, tool, q):
    """Tool pose of a stack: prod Trans(origin) RPY(rpy) Motion(axis, q), then the tool."""
    t = np.eye(4, dtype=complex)
    for (kind, origin, rpy, axis), qi in zip(stages, q):
        axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        t = t @ _tr(origin) @ _rz(rpy[2]) @ _ry(rpy[1]) @ _rx(rpy[0])
        t = t @ (_tr(axis * qi) if kind == "prismatic" else _about(axis, qi))
    origin, rpy = tool
    return t @ _tr(origin) @ _rz(rpy[2]) @ _ry(rpy[1]) @ _rx(rpy[0])


def stack_jacobian(stages, tool, q, h=1e-20):
    q = np.asarray(q, dtype=float)
    r0 = stack_forward(stages, tool, q).real[:3, :3]
    cols = []
    for i in range(len(q)):
        qc = q.astype(complex)
        qc[i] += 1j * h
        t = stack_forward(stages, tool, qc)
        w = (t[:3, :3].imag / h) @ r0.T
        cols.append(np.concatenate([t[:3, 3].imag / h, [w[2, 1], w[0, 2], w[1, 0]]]))
    return np.array(cols).T


def model_functions(chain, simplify=True):
    """Numeric d, R, J of derive(chain) with the chain's parameter values."""
    model = derive(chain, simplify=simplify)
    env = {sympy.Symbol(k, real=True): v for k, v in chain.parameters.items()}
    args = list(chain.symbols)
    f = sympy.lambdify(args, [model.position.subs(env), model.rotation.subs(env), model.jacobian.subs(env)], "numpy")

    def call(q):
        p, r, j = f(*q)
        return np.asarray(p, dtype=float).ravel(), np.asarray(r, dtype=float), np.asarray(j, dtype=float)

    return call


# ---------------------------------------------------------------------------
# the format


def test_the_newcomer_example_loads_and_matches_the_product():
    chain = load_chain(EXAMPLES / "xyz_tilt_rot.toml")
    assert chain.layout == "stack" and chain.convention == "stack"
    h_c, h_r = 0.035, 0.025
    stages = [
        ("prismatic", (0, 0, 0.02), (0, 0, 0), (1, 0, 0)),
        ("prismatic", (0, 0, 0.03), (0, 0, 0), (0, 1, 0)),
        ("prismatic", (0, 0, 0.04), (0, 0, 0), (0, 0, 1)),
        ("revolute", (0, 0, h_c), (0, 0, 0), (0, 1, 0)),
        ("revolute", (0, 0, h_r), (0, 0, 0), (0, 0, 1)),
    ]
    tool = ((0, 0, 0.05), (0, 0, 0))
    f = model_functions(chain)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])
        p, r, j = f(q)
        ref = stack_forward(stages, tool, q).real
        np.testing.assert_allclose(p, ref[:3, 3], atol=1e-14)
        np.testing.assert_allclose(r, ref[:3, :3], atol=1e-14)
        np.testing.assert_allclose(j, stack_jacobian(stages, tool, q), atol=1e-13)


@pytest.mark.parametrize("builtin", list(STACK_FILES))
def test_builtins_written_as_stacks_equal_them_symbolically(builtin):
    """d, R, J of the stack files equal the built-in D-H chains' (in the base frame) identically."""
    stack = derive(load_chain(STACK_FILES[builtin]))
    dh = derive(load_chain(builtin)).in_base()
    for ours, theirs in ((stack.position, dh.position), (stack.rotation, dh.rotation), (stack.jacobian, dh.jacobian)):
        diff = (sympy.Matrix(ours) - sympy.Matrix(theirs)).applyfunc(lambda e: sympy.simplify(sympy.expand_trig(e)))
        assert diff == sympy.zeros(*diff.shape), diff


@pytest.mark.parametrize("builtin", list(STACK_FILES))
def test_builtins_written_as_stacks_give_the_same_indices(builtin):
    from kinsens.analysis.sensitivity import sigma

    stack, dh = load_chain(STACK_FILES[builtin]), load_chain(builtin)
    rng = np.random.default_rng(7)
    Q = np.array([[rng.uniform(lo, hi) for lo, hi in dh.ranges] for _ in range(50)])
    for scenario in dh.scenarios:
        assert stack.scenarios[scenario] == dh.scenarios[scenario]
        sr_s, sp_s = sigma(stack, Q, scenario)
        sr_d, sp_d = sigma(dh, Q, scenario)
        np.testing.assert_allclose(sr_s, sr_d, rtol=1e-12, atol=0)
        np.testing.assert_allclose(sp_s, sp_d, rtol=1e-12, atol=0)


def test_builtins_as_stacks_worst_case_equals_the_builtins():
    from kinsens.analysis.worstcase.search import worst_case

    stack, dh = load_chain(STACK_FILES["PPPP-Rt-Rz"]), load_chain("PPPP-Rt-Rz")
    for scenario in ("rotary", "all-fine"):
        a, b = worst_case(stack, scenario), worst_case(dh, scenario)
        assert a.certified and b.certified
        assert a.sigma_r == pytest.approx(b.sigma_r, rel=1e-9)
        assert a.sigma_p == pytest.approx(b.sigma_p, rel=1e-9)


# ---------------------------------------------------------------------------
# random stacks (hypothesis): the conversion against the product of transforms

_ORIGINS = [("0", 0.0), ("20 mm", 0.02), ("-35 mm", -0.035), ("0.05", 0.05), ("l1", 0.12), ("1.5 in", 0.0381),
            ("l1/2 - 1 cm", 0.05), ("0", 0.0), ("0", 0.0)]
_RPY = [("0", 0.0), ("90 deg", np.pi / 2), ("-90 deg", -np.pi / 2), ("30 deg", np.pi / 6), ("pi", np.pi),
        ("-0.4", -0.4), ("45 deg", np.pi / 4)]
_AXES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (1, 1, 0), (1, 2, 2), (0, -1, 3), (2, -1, 1)]


@st.composite
def random_stacks(draw, max_stages=4):
    n = draw(st.integers(1, max_stages))
    rows, ref = [], []
    for i in range(n):
        kind = draw(st.sampled_from(["prismatic", "revolute"]))
        origin = [draw(st.sampled_from(_ORIGINS)) for _ in range(3)]
        rpy = [draw(st.sampled_from(_RPY)) for _ in range(3)] if draw(st.booleans()) else [("0", 0.0)] * 3
        axis = draw(st.sampled_from(_AXES))
        rows.append(dict(
            name=f"s{i}", joint=kind, variable=f"q{i}", origin=[o[0] for o in origin], rpy=[r[0] for r in rpy],
            axis=list(axis), range=["-40 mm", "40 mm"] if kind == "prismatic" else ["-60 deg", "60 deg"],
            repeatability="1 um" if kind == "prismatic" else "10 urad",
        ))
        ref.append((kind, [o[1] for o in origin], [r[1] for r in rpy], axis))
    tool_origin = [draw(st.sampled_from(_ORIGINS)) for _ in range(3)]
    tool_rpy = [draw(st.sampled_from(_RPY)) for _ in range(3)]
    tool = {"origin": [o[0] for o in tool_origin], "rpy": [r[0] for r in tool_rpy]}
    return rows, tool, ref, ([o[1] for o in tool_origin], [r[1] for r in tool_rpy])


def _random_chain(rows, tool):
    return chain_from_rows("random-stack", rows, parameters={"l1": "12 cm"}, convention="stack", tool=tool)


def _written_table(chain, convention):
    """The D-H chain file ``kinsens dh`` writes of *chain*, loaded back (rejecting the documented refusals)."""
    try:
        table = dh_table(chain, convention)
    except StackError as exc:
        # the documented refusals: parallel axes offset by parameters in two directions
        assert "parallel axes" in str(exc) and "depend on parameters" in str(exc), str(exc)
        reject()
    return table, parse_chain(dh_chain_toml(chain, table), file="written.toml")


def _check_against_product(chain, ref, tool_ref, seed=0):
    f = model_functions(chain, simplify=False)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        q = np.array([rng.uniform(lo, hi) for lo, hi in chain.ranges])
        p, r, j = f(q)
        t = stack_forward(ref, tool_ref, q).real
        np.testing.assert_allclose(p, t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(r, t[:3, :3], atol=1e-12)
        np.testing.assert_allclose(j, stack_jacobian(ref, tool_ref, q), atol=1e-12)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_stacks())
def test_random_stacks_equal_the_product_of_transforms(case):
    rows, tool, ref, tool_ref = case
    chain = _random_chain(rows, tool)
    _check_against_product(chain, ref, tool_ref)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_stacks(max_stages=3), st.sampled_from(["standard", "modified"]))
def test_converted_tables_of_either_convention_equal_the_product(case, convention):
    rows, tool, ref, tool_ref = case
    chain = _random_chain(rows, tool)
    table, written = _written_table(chain, convention)
    assert table.convention == convention and written.convention == convention
    for st_, row in zip(chain.stages, table.rows):
        own = row[2] if st_.joint == "prismatic" else row[3]
        assert st_.symbol in own.free_symbols
    _check_against_product(written, ref, tool_ref, seed=3)


def test_parallel_intersecting_and_coincident_axes():
    """Axes parallel with offsets in one parameter direction, intersecting, coincident: all exact."""
    rows = [
        dict(name="a", joint="revolute", variable="q0", origin=["0", "0", "0"], axis=[0, 0, 1],
             range=["-1 rad", "1 rad"], repeatability="1 urad"),
        dict(name="b", joint="revolute", variable="q1", origin=["l1", "0", "5 mm"], axis=[0, 0, 1],  # parallel
             range=["-1 rad", "1 rad"], repeatability="1 urad"),
        dict(name="c", joint="revolute", variable="q2", origin=["0", "0", "l1"], axis=[0, 0, 1],  # coincident
             range=["-1 rad", "1 rad"], repeatability="1 urad"),
        dict(name="d", joint="revolute", variable="q3", origin=["0", "0", "3 cm"], axis=[1, 0, 0],  # intersecting
             range=["-1 rad", "1 rad"], repeatability="1 urad"),
        dict(name="e1", joint="prismatic", variable="q4", origin=["1 cm", "2 cm", "3 cm"], axis=[1, 0, 0],  # parallel, 2-D offset
             range=["-1 cm", "1 cm"], repeatability="1 um"),
    ]
    chain = chain_from_rows("special", rows, parameters={"l1": "12 cm"}, convention="stack")
    table = dh_table(chain, "standard")
    (a0, al0, d0, th0), (a1, al1, d1, th1), (a2, al2, _, _) = table.rows[:3]
    l1 = sympy.Symbol("l1", real=True)
    assert (a0, al0) == (l1, 0)  # parallel axes: a is the signed offset, no twist
    assert a1 == 0 and al1 == 0  # coincident
    assert a2 == 0 and al2 in (sympy.pi / 2, -sympy.pi / 2)  # intersecting
    ref = [(r["joint"], [float(sympy.sympify(x.replace(" mm", "/1000").replace(" cm", "/100")).subs("l1", 0.12))
                         for x in r["origin"]], [0, 0, 0], r["axis"]) for r in rows]
    _check_against_product(chain, ref, ([0, 0, 0], [0, 0, 0]))


def test_parallel_axes_offset_by_parameters_in_two_directions_load_but_have_no_dh_table():
    rows = [
        dict(name="a", joint="revolute", variable="q0", axis=[0, 0, 1], range=["-1 rad", "1 rad"], repeatability="1 urad"),
        dict(name="b", joint="revolute", variable="q1", origin=["l1", "l2", "0"], axis=[0, 0, 1],
             range=["-1 rad", "1 rad"], repeatability="1 urad"),
    ]
    chain = chain_from_rows("bad", rows, parameters={"l1": "1 cm", "l2": "2 cm"}, convention="stack")
    ref = [("revolute", [0, 0, 0], [0, 0, 0], (0, 0, 1)), ("revolute", [0.01, 0.02, 0], [0, 0, 0], (0, 0, 1))]
    _check_against_product(chain, ref, ([0, 0, 0], [0, 0, 0]))  # the one form holds it
    with pytest.raises(StackError, match="parallel axes of a and b"):
        dh_table(chain)  # a D-H row cannot


def test_tool_and_base_on_dh_chains():
    """[base] (origin, rpy) before D-H frame 0 and [tool] after the last frame enter d, R, J."""
    rows = [dict(name="r", joint="revolute", variable="q", a="10 cm", alpha="0", d="0", theta="q",
                 range=["-1 rad", "1 rad"], repeatability="1 urad")]
    base = {"origin": ["1 m", "0", "0"], "rpy": ["0", "0", "90 deg"]}
    tool = {"origin": ["0", "0", "5 cm"], "rpy": ["90 deg", "0", "0"]}
    chain = chain_from_rows("bt", rows, base=base, tool=tool)
    f = model_functions(chain)
    q = 0.3
    ref = _tr([1, 0, 0]) @ _rz(np.pi / 2) @ _rz(q) @ _tr([0.1, 0, 0]) @ _tr([0, 0, 0.05]) @ _rx(np.pi / 2)
    p, r, j = f([q])
    np.testing.assert_allclose(p, ref.real[:3, 3], atol=1e-15)
    np.testing.assert_allclose(r, ref.real[:3, :3], atol=1e-15)
    # J_v of a revolute about the base z (turned): z x (p - axis point)
    np.testing.assert_allclose(j[:3, 0], np.cross([0, 0, 1], p - [1, 0, 0]), atol=1e-15)
    assert chain.structure_hash() != chain_from_rows("bt", rows).structure_hash()


def test_stacks_take_a_base_and_parameters_in_rpy_origin_and_tool():
    """[base] before the first stage; angle parameters in rpy and length parameters in origin and [tool]."""
    rows = [
        dict(name="x", joint="prismatic", variable="d_x", origin=["0", "0", "h"], axis=[1, 0, 0],
             range=["0 mm", "50 mm"], repeatability="1 um"),
        dict(name="t", joint="revolute", variable="q", origin=["0", "0", "h/2"], rpy=["0", "tilt0", "0"], axis=[0, 1, 0],
             range=["-20 deg", "20 deg"], repeatability="20 urad"),
    ]
    base = {"origin": ["1 cm", "0", "0"], "rpy": ["0", "0", "tilt0"]}
    tool = {"origin": ["0", "0", "h"], "rpy": ["0", "0", "0"]}
    chain = chain_from_rows("b", rows, parameters={"h": "30 mm", "tilt0": "7 deg"}, convention="stack", base=base, tool=tool)
    t7 = 7 * np.pi / 180
    f = model_functions(chain)
    for q in ([0.01, 0.1], [0.04, -0.3]):
        ref = _tr([0.01, 0, 0]) @ _rz(t7) @ stack_forward(
            [("prismatic", (0, 0, 0.03), (0, 0, 0), (1, 0, 0)), ("revolute", (0, 0, 0.015), (0, t7, 0), (0, 1, 0))],
            ((0, 0, 0.03), (0, 0, 0)), q)
        p, r, j = f(q)
        np.testing.assert_allclose(p, ref.real[:3, 3], atol=1e-15)
        np.testing.assert_allclose(r, ref.real[:3, :3], atol=1e-15)


def test_base_and_base_rotation_together_are_refused():
    text = (EXAMPLES.parent / "src/kinsens/chains/pppp_rt_rz.toml").read_text()
    text += '\n[base]\norigin = ["0", "0", "1 m"]\n'
    with pytest.raises(ChainError, match="base: give either"):
        parse_chain(text, "f.toml")


# ---------------------------------------------------------------------------
# units inside expressions: any accepted unit gives the same kinematics

_LENGTH_UNITS = [("m", 1), ("mm", 1000), ("cm", 100), ("um", 10**6), ("dm", 10), ("km", sympy.Rational(1, 1000))]
_ANGLE_UNITS = [("rad", None), ("mrad", None), ("urad", None), ("deg", sympy.pi / 180), ("arcmin", sympy.pi / 10800)]


def _two_stage(length_text, angle_text):
    rows = [
        dict(name="z", joint="prismatic", variable="d_z", a="0", alpha="pi/2", d=f"d_z + {length_text}",
             theta="0", range=["0 mm", "10 mm"], repeatability="1 um"),
        dict(name="t", joint="revolute", variable="q", a=f"l1/2 + {length_text}", alpha="0", d="0",
             theta=f"q - {angle_text}", range=["-1 rad", "1 rad"], repeatability="1 urad"),
    ]
    return chain_from_rows("u", rows, parameters={"l1": "10 cm"})


@settings(max_examples=15, deadline=None)
@given(st.sampled_from(_LENGTH_UNITS), st.sampled_from(_ANGLE_UNITS), st.integers(-400, 400), st.integers(-300, 300))
def test_a_quantity_in_any_unit_gives_the_same_kinematics(lunit, aunit, mm, n):
    """d = "d_z + X unit", theta = "q - Y unit": the same exact entries and kinematics as the SI numbers."""
    lname, per_metre = lunit
    x_si = sympy.Rational(mm, 1000)
    aname, factor = aunit
    if factor is None:  # decimal units: n mrad written in rad, mrad or urad
        y_si = sympy.Rational(n, 1000)
        y_text = _decimal(y_si * {"rad": 1, "mrad": 1000, "urad": 10**6}[aname])
        y_ref = _decimal(y_si)
    else:
        y_text, y_ref = str(n), f"{n} * {sympy.sstr(factor)}"
    written = _two_stage(f"{_decimal(x_si * per_metre)} {lname}", f"{y_text} {aname}")
    ref = _two_stage(_decimal(x_si), y_ref)
    for s, r in zip(written.stages, ref.stages):
        for key in ("placement", "axis", "motion"):
            assert getattr(s, key) == getattr(r, key), (key, getattr(s, key), getattr(r, key))
    assert written.tool_transform == ref.tool_transform
    env = {sympy.Symbol("l1", real=True): sympy.Rational(1, 10)}
    ours, theirs = (sympy.Matrix(derive(c, simplify=False).position).xreplace(env) for c in (written, ref))
    assert (ours - theirs).applyfunc(sympy.expand) == sympy.zeros(3, 1)


def _decimal(r: sympy.Rational) -> str:
    """The exact decimal text of a rational whose denominator divides a power of 10."""
    r = sympy.Rational(r)
    for k in range(0, 20):
        if (r * 10**k).q == 1:
            digits = str(abs(r * 10**k))
            sign = "-" if r < 0 else ""
            if k == 0:
                return sign + digits
            digits = digits.rjust(k + 1, "0")
            return f"{sign}{digits[:-k]}.{digits[-k:]}"
    raise ValueError(r)


def test_degrees_are_exact_multiples_of_pi():
    rows = [dict(name="t", joint="revolute", variable="q", a="0", alpha="90 deg", d="25 mm", theta="q - 30 deg",
                 range=["-1 rad", "1 rad"], repeatability="10 urad")]
    chain = chain_from_rows("deg", rows)
    s = chain.stages[0]
    assert sympy.Matrix(s.placement) == sympy.Matrix([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, sympy.Rational(1, 40)], [0, 0, 0, 1]])
    assert s.motion == sympy.Symbol("q", real=True) - sympy.pi / 6
    assert chain.tool_transform[2, 1] == 1 and chain.tool_transform[1, 2] == -1  # alpha = pi/2 exactly
    assert s.repeatability == 1e-5  # exactly the double nearest to 1/100000


def test_exact_parameters_cancel():
    """h_g - h_c + L with 25 mm, 35 mm, 10 mm cancels exactly (issue 11, point 1)."""
    rows = [dict(name="t", joint="revolute", variable="q", a="0", alpha="0", d="25 mm - 35 mm + 10 mm", theta="q",
                 range=["-1 rad", "1 rad"], repeatability="10 urad")]
    chain = chain_from_rows("cancel", rows, parameters={"h_g": "25 mm", "h_c": "35 mm", "L": "10 mm"})
    assert chain.stages[0].placement == sympy.eye(4)  # d cancels: nothing before the joint
    env = {sympy.Symbol(k, real=True): chain.exact_parameter(k) for k in chain.parameters}
    assert (sympy.Symbol("h_g", real=True) - sympy.Symbol("h_c", real=True) + sympy.Symbol("L", real=True)).xreplace(env) == 0
    assert chain.parameter_dimensions == {"h_g": "length", "h_c": "length", "L": "length"}


@pytest.mark.parametrize(
    "field, text, words",
    [
        ("theta", "q + 35 mm", "term '35 mm' is a length, but this field needs an angle"),
        ("d", "l1 + 3 deg", "term '3 deg' is an angle, but this field needs a length"),
        ("d", "t0", "term 't0' is an angle, but this field needs a length"),
        ("a", "l1*sin(l1)", "sin needs an angle, but 'l1' is a length"),
        ("a", "sqrt(-2 mm * 1 mm)", "sqrt of a negative number"),
        ("a", "exp(l1)", "a function call not allowed"),
        ("a", "3 furlongz", "unknown unit 'furlongz'"),
        ("a", "3 s", "neither a length nor an angle"),
        ("theta", "q + (1 mm + 1 deg)", "term '1 mm' is a length, but this field needs an angle"),
        ("theta", "q + 2*(1 mm + 1 deg)", "term '1 mm' is a length but term '1 deg' is an angle"),
    ],
)
def test_dimension_errors_name_the_field_and_the_term(field, text, words):
    row = dict(name="t", joint="revolute", variable="q", a="0", alpha="0", d="0", theta="q",
               range=["-1 rad", "1 rad"], repeatability="1 urad")
    row[field] = text
    with pytest.raises(ChainError) as info:
        chain_from_rows("dims", [row], parameters={"l1": "1 cm", "t0": "30 deg"})
    message = str(info.value)
    assert message.startswith(f"<dims>: stages[0] (t).{field}: "), message
    assert words in message, message


def test_angle_and_number_parameters_in_expressions():
    row = dict(name="t", joint="revolute", variable="q", a="l1*cos(t0) + 0.5 in", alpha="t0", d="k*l1",
               theta="q + t0/2", range=["-1 rad", "1 rad"], repeatability="1 urad")
    chain = chain_from_rows("p", [row], parameters={"l1": "1 cm", "t0": "30 deg", "k": "2"})
    s = chain.stages[0]
    l1, t0, k = (sympy.Symbol(n, real=True) for n in ("l1", "t0", "k"))
    # standard rows: the row's Tx(a) Rx(alpha) follows the stage (here, into the tool); d before the motion
    assert sympy.simplify(chain.tool_transform[0, 3] - (l1 * sympy.cos(t0) + sympy.Rational(127, 10000))) == 0
    assert chain.tool_transform[1, 1] == sympy.cos(t0) and sympy.Matrix(s.placement)[2, 3] == k * l1
    assert s.motion == sympy.Symbol("q", real=True) + t0 / 2
    assert chain.exact_parameter("t0") == sympy.pi / 6 and chain.parameter_dimensions["k"] == "number"
    assert chain.parameters["t0"] == pytest.approx(np.pi / 6, rel=1e-16)


# ---------------------------------------------------------------------------
# hostile input on the new keys: one line naming the file and key

def _stack_data():
    return {
        "name": "s",
        "convention": "stack",
        "parameters": {"h": "35 mm"},
        "stages": [
            {"name": "x", "joint": "prismatic", "variable": "d_x", "origin": ["0", "0", "20 mm"], "axis": [1, 0, 0],
             "range": ["0 mm", "100 mm"], "repeatability": "1 um"},
            {"name": "t", "joint": "revolute", "variable": "q", "origin": ["0", "0", "h"], "rpy": ["0", "0", "0"],
             "axis": [0, 1, 0], "range": ["-20 deg", "20 deg"], "repeatability": "20 urad"},
        ],
        "tool": {"origin": ["0", "0", "50 mm"]},
    }


def _mutate(path, value):
    def apply(data):
        target = data
        for key in path[:-1]:
            target = target[key]
        if value is ...:
            del target[path[-1]]
        else:
            target[path[-1]] = value
    return apply


HOSTILE_STACK = [
    ("huge-origin", _mutate(("stages", 0, "origin"), ["2000 km", "0", "0"]), "stages[0].origin[0]", "magnitude larger"),
    ("huge-literal", _mutate(("stages", 0, "origin"), ["1e300", "0", "0"]), "stages[0].origin[0]", "larger than"),
    ("nan-rpy", _mutate(("stages", 1, "rpy"), [float("nan"), 0, 0]), "stages[1].rpy[0]", "not finite"),
    ("inf-origin", _mutate(("stages", 1, "origin"), [0, float("inf"), 0]), "stages[1].origin[1]", "not finite"),
    ("zero-axis", _mutate(("stages", 1, "axis"), [0, 0, 0]), "stages[1].axis", "zero vector"),
    ("axis-length", _mutate(("stages", 1, "axis"), [0, 1]), "stages[1].axis", "must hold 3 numbers"),
    ("axis-type", _mutate(("stages", 1, "axis"), "y"), "stages[1].axis", "expected an array"),
    ("axis-bool", _mutate(("stages", 1, "axis"), [0, True, 0]), "stages[1].axis[1]", "boolean"),
    ("axis-huge", _mutate(("stages", 1, "axis"), [0, 1e300, 0]), "stages[1].axis[1]", "larger than"),
    ("axis-name", _mutate(("stages", 1, "axis"), [0, "h", 0]), "stages[1].axis[1]", "unknown name 'h'"),
    ("rpy-length-parameter", _mutate(("stages", 1, "rpy"), ["0", "h", "0"]), "stages[1].rpy[1]", "term 'h' is a length, but this field needs an angle"),
    ("rpy-length", _mutate(("stages", 1, "rpy"), ["0", "0", "5 mm"]), "stages[1].rpy[2]", "is a length"),
    ("origin-angle", _mutate(("stages", 1, "origin"), ["0", "0", "5 deg"]), "stages[1].origin[2]", "is an angle"),
    ("origin-variable", _mutate(("stages", 1, "origin"), ["0", "0", "q"]), "stages[1].origin[2]", "unknown name 'q'"),
    ("origin-short", _mutate(("stages", 1, "origin"), ["0", "0"]), "stages[1].origin", "must hold 3 lengths"),
    ("dh-key-in-stack", _mutate(("stages", 1, "alpha"), "0"), "stages[1].alpha", "unknown key"),
    ("missing-axis", _mutate(("stages", 1, "axis"), ...), "stages[1].axis", "missing required key"),
    ("tool-unknown-key", _mutate(("tool", "colour"), "red"), "tool.colour", "unknown key"),
    ("tool-type", _mutate(("tool",), "up"), "tool", "expected a table"),
    ("tool-nan", _mutate(("tool", "rpy"), [0, float("nan"), 0]), "tool.rpy[1]", "not finite"),
    ("tool-huge", _mutate(("tool", "origin"), ["0", "0", "5000 km"]), "tool.origin[2]", "magnitude larger"),
    ("base-rotation-in-stack", _mutate(("base_rotation",), [[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "base_rotation",
     "frame 0 is its base frame"),
]


@pytest.mark.parametrize("case, mutate, where, words", HOSTILE_STACK, ids=[c[0] for c in HOSTILE_STACK])
def test_hostile_stack_input(tmp_path, case, mutate, where, words):
    from kinsens.cli import main

    data = _stack_data()
    mutate(data)
    import json

    def toml_value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if v != v else ("inf" if v > 0 else "-inf") if abs(v) == float("inf") else repr(v)
        if isinstance(v, (int,)):
            return str(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(toml_value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
        raise TypeError(v)

    lines = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if k != "stages"]
    for st_ in data["stages"]:
        lines.append("[[stages]]")
        lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in st_.items()]
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ChainError) as info:
        load_chain(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {where}: "), message
    assert words in message and "\n" not in message, message
    assert main(["dh", str(path)]) == 2


def test_worst_case_sees_the_tool():
    """Same name and rows, different [tool]: different sigma_p (no cache shared between them)."""
    from kinsens.analysis.worstcase.search import worst_case

    rows = [dict(name="t", joint="revolute", variable="q", a="0", alpha="0", d="0", theta="q",
                 range=["-1 rad", "1 rad"], repeatability="10 urad")]
    bare = chain_from_rows("same", rows)
    tooled = chain_from_rows("same", rows, tool={"origin": ["100 mm", "0", "0"]})
    assert worst_case(bare).sigma_p == 0.0
    assert worst_case(tooled).sigma_p == pytest.approx(0.1 * 1e-5, rel=1e-9)
