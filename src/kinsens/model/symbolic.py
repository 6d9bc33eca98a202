"""Symbolic forward kinematics and Jacobian of a chain (sympy).

:func:`derive` multiplies the D-H transforms of a :class:`~kinsens.model.chain.Chain`
into the closed-form end-effector position ``d(q)`` and orientation ``R(q)``
in D-H frame 0 and forms the Jacobian ``J = [J_v; J_w]``:

* ``J_v = d(position)/dq`` (3 x n),
* ``J_w = vee(dR/dq_i R^T)`` column by column (3 x n).

``J_w`` is computed from the joint axes (``z`` of the frame the joint rotates
about, times ``d theta/d q``), which equals ``vee(dR/dq R^T)`` identically and
gives compact expressions; the test-suite checks the identity symbolically on
the built-in chains and numerically on random ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy

from kinsens.core.errors import ChainError
from kinsens.model.chain import Chain

__all__ = ["Model", "derive", "dh_transform", "vee", "jacobian_dependencies"]


def _rot_z(t: sympy.Expr) -> sympy.Matrix:
    c, s = sympy.cos(t), sympy.sin(t)
    return sympy.Matrix([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _rot_x(t: sympy.Expr) -> sympy.Matrix:
    c, s = sympy.cos(t), sympy.sin(t)
    return sympy.Matrix([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _trans(x: sympy.Expr = 0, y: sympy.Expr = 0, z: sympy.Expr = 0) -> sympy.Matrix:
    return sympy.Matrix([[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]])


def dh_transform(a: sympy.Expr, alpha: sympy.Expr, d: sympy.Expr, theta: sympy.Expr, convention: str = "standard") -> sympy.Matrix:
    """Homogeneous transform of one D-H row.

    Parameters
    ----------
    a, alpha, d, theta : sympy.Expr
        Link length (m), twist (rad), offset (m), joint angle (rad).
    convention : {"standard", "modified"}
        ``standard``: ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``;
        ``modified`` (Craig): ``Rx(alpha) Tx(a) Rz(theta) Tz(d)``.

    Returns
    -------
    sympy.Matrix
        4 x 4 transform from the frame before the row to the frame after it.
    """
    if convention == "standard":
        return _rot_z(theta) * _trans(z=d) * _trans(x=a) * _rot_x(alpha)
    if convention == "modified":
        return _rot_x(alpha) * _trans(x=a) * _rot_z(theta) * _trans(z=d)
    raise ValueError(f"unknown convention {convention!r}")


def vee(omega_hat: sympy.Matrix) -> sympy.Matrix:
    """Vector of a 3 x 3 skew-symmetric matrix: ``vee([w]x) = w`` (3 x 1)."""
    return sympy.Matrix([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])


@dataclass(frozen=True)
class Model:
    """Closed-form kinematics of a chain, in D-H frame 0 (or the base frame).

    Attributes
    ----------
    chain : Chain
        The chain it was derived from.
    position : sympy.ImmutableMatrix
        3 x 1 end-effector position, metres.
    rotation : sympy.ImmutableMatrix
        3 x 3 end-effector orientation.
    jacobian_v : sympy.ImmutableMatrix
        3 x n translational Jacobian (rows vx vy vz; m per joint unit).
    jacobian_w : sympy.ImmutableMatrix
        3 x n rotational Jacobian (rows wx wy wz; rad per joint unit).
    frame : {"dh0", "base"}
        The frame the matrices are expressed in.
    """

    chain: Chain
    position: sympy.ImmutableMatrix
    rotation: sympy.ImmutableMatrix
    jacobian_v: sympy.ImmutableMatrix
    jacobian_w: sympy.ImmutableMatrix
    frame: str = "dh0"

    @property
    def jacobian(self) -> sympy.ImmutableMatrix:
        """6 x n Jacobian ``[J_v; J_w]``."""
        return sympy.ImmutableMatrix.vstack(self.jacobian_v, self.jacobian_w)

    @property
    def symbols(self) -> tuple[sympy.Symbol, ...]:
        """Joint variable symbols in stage order."""
        return self.chain.symbols

    def in_base(self) -> Model:
        """The same model rotated by the chain's ``base_rotation`` into the user's base frame."""
        if self.frame == "base":
            return self
        b = sympy.ImmutableMatrix([[_exact(x) for x in row] for row in self.chain.base_rotation])
        return Model(
            chain=self.chain,
            position=sympy.ImmutableMatrix(b * self.position),
            rotation=sympy.ImmutableMatrix(b * self.rotation),
            jacobian_v=sympy.ImmutableMatrix(b * self.jacobian_v),
            jacobian_w=sympy.ImmutableMatrix(b * self.jacobian_w),
            frame="base",
        )

    def dependencies(self) -> tuple[str, ...]:
        """Joint variables the Jacobian depends on, in stage order."""
        return jacobian_dependencies(self)


def _exact(x: float) -> sympy.Expr:
    return sympy.Integer(int(x)) if float(x).is_integer() else sympy.Float(x)


#: Most terms an entry may have once expanded for :func:`_tidy` to simplify it.
MAX_SIMPLIFY_TERMS = 24
#: Largest operation count of an expanded entry that :func:`_tidy` simplifies.
MAX_SIMPLIFY_OPS = 100
#: Most terms of a sum inside a sin/cos that :func:`_tidy` still simplifies
#: (trigsimp splits sin(a + b + ...) into 2**(terms-1) products).
MAX_TRIG_TERMS = 2


def _tidy(e: sympy.Expr, simplify: bool) -> sympy.Expr:
    """Trigonometric simplification of one entry, when it is cheap enough.

    ``trigsimp`` takes minutes (or overflows the stack) on the entries of a
    long chain with general twists or on sums of many terms inside a sin or
    cos, and ``expand`` is exponential in the depth of a product of sums, so
    such entries are returned unchanged (mathematically the same).
    """
    if not simplify or not _simplifiable(e):
        return e
    expanded = sympy.expand(e)
    if sympy.count_ops(expanded) > MAX_SIMPLIFY_OPS:
        return e
    try:
        return sympy.trigsimp(expanded)
    except RecursionError:  # pragma: no cover - guarded by the size checks above
        return e


#: Largest integer (or rational numerator/denominator) multiple of a symbol inside a sin/cos that
#: :func:`_tidy` still simplifies: trigsimp expands ``sin(300 t)`` into a Chebyshev polynomial.
MAX_TRIG_MULTIPLE = 4


def _small_multiples(arg: sympy.Expr) -> bool:
    """Whether every symbolic term of a trig argument is a small multiple of its symbols (gear ratios are not)."""
    for t in sympy.Add.make_args(arg):
        if t.is_number:
            continue
        c, _ = t.as_coeff_Mul()
        if not c.is_Rational:
            return False
        if abs(c.p) > MAX_TRIG_MULTIPLE or c.q > MAX_TRIG_MULTIPLE:
            return False
    return True


def _simplifiable(e: sympy.Expr) -> bool:
    """Whether *e* is small enough to expand and trigsimp (cheap: a capped walk of its DAG)."""
    cap = MAX_SIMPLIFY_TERMS
    memo: dict[sympy.Basic, int] = {}

    def terms(x: sympy.Basic) -> int:
        # an upper bound of the number of terms of expand(x), capped at cap + 1
        if x in memo:
            return memo[x]
        if x.is_Atom:
            n = 1
        elif x.is_Add:
            n = 0
            for arg in x.args:
                n += terms(arg)
                if n > cap:
                    break
        elif x.is_Mul:
            n = 1
            for arg in x.args:
                n *= terms(arg)
                if n > cap:
                    break
        elif x.is_Pow:
            k = x.exp
            base = terms(x.base)
            n = base ** int(abs(k)) if (k.is_Integer and base > 1) else base
        elif isinstance(x, (sympy.sin, sympy.cos)):
            arg = x.args[0]
            n = 1 if len(sympy.Add.make_args(arg)) <= MAX_TRIG_TERMS and terms(arg) <= cap and _small_multiples(arg) else cap + 1
        else:
            n = max((terms(a) for a in x.args), default=1)
        n = min(n, cap + 1)
        memo[x] = n
        return n

    return terms(e) <= cap


def derive(chain: Chain, *, simplify: bool = True) -> Model:
    """Derive position, orientation and Jacobian of *chain* symbolically.

    Parameters
    ----------
    chain : Chain
        A validated chain.
    simplify : bool, default True
        Apply trigonometric simplification to every entry that is small
        enough for it (see :func:`_tidy`; entries of long chains with general
        twists stay unsimplified); the result is mathematically the same.

    Returns
    -------
    Model
        Matrices in D-H frame 0, in real symbols named after the chain's
        variables and parameters.  Use :meth:`Model.in_base` for the user's
        base frame.
    """
    return _derive_cached(chain, simplify)


@lru_cache(maxsize=64)
def _derive_cached(chain: Chain, simplify: bool) -> Model:
    t = sympy.eye(4)
    w_columns: list[sympy.Matrix] = []
    prefixes: list[sympy.Matrix] = []  # transform from frame 0 to the frame before stage i
    transforms: list[sympy.Matrix] = []
    for stage in chain.stages:
        frame_before = t
        a_i = dh_transform(stage.a, stage.alpha, stage.d, stage.theta, chain.convention)
        prefixes.append(frame_before)
        transforms.append(a_i)
        t = t * a_i
        _check_size(chain, len(prefixes) - 1, t)
        if stage.joint == "revolute":
            rate = sympy.diff(stage.theta, stage.symbol)
            if chain.convention == "standard":
                axis = frame_before[:3, 2]
            else:
                axis = (frame_before * _rot_x(stage.alpha))[:3, 2]
            w_columns.append(axis * rate)
        else:
            w_columns.append(sympy.zeros(3, 1))
    # J_v by the chain rule through the product: q_i appears in A_i only (the
    # chain validation guarantees it), so d(position)/dq_i is
    # T_{0,i-1} (dA_i/dq_i) (A_{i+1} ... A_n origin).  Exactly the derivative of
    # the position, without differentiating the (exponentially large when
    # expanded) product expression.
    v_columns: list[sympy.Matrix] = [sympy.zeros(3, 1)] * chain.n
    tail = sympy.Matrix([0, 0, 0, 1])  # tool origin in the frame after stage i
    for i in range(chain.n - 1, -1, -1):
        stage = chain.stages[i]
        d_a = transforms[i].diff(stage.symbol)
        v_columns[i] = (prefixes[i] * (d_a * tail))[:3, 0]
        tail = transforms[i] * tail
    position = t[:3, 3].applyfunc(lambda e: _tidy(e, simplify))
    rotation = t[:3, :3].applyfunc(lambda e: _tidy(e, simplify))
    jacobian_v = sympy.Matrix.hstack(*v_columns).applyfunc(lambda e: _tidy(e, simplify))
    jacobian_w = sympy.Matrix.hstack(*w_columns).applyfunc(lambda e: _tidy(e, simplify))
    return Model(
        chain=chain,
        position=sympy.ImmutableMatrix(position),
        rotation=sympy.ImmutableMatrix(rotation),
        jacobian_v=sympy.ImmutableMatrix(jacobian_v),
        jacobian_w=sympy.ImmutableMatrix(jacobian_w),
    )


#: Largest total operation count of the 12 entries of a frame transform that
#: :func:`derive` accepts.  With general (non right-angle) twists the closed
#: form grows about 2.4x per stage; 40,000 is reached after about 9 such
#: stages, while chains whose twists are multiples of pi/2 stay small for any
#: length allowed by the chain format.
MAX_TRANSFORM_OPS = 40_000


def _check_size(chain: Chain, index: int, transform: sympy.Matrix) -> None:
    """Refuse a chain whose closed form would grow too large to derive and compile in bounded time."""
    ops = 0
    for entry in transform[:3, :]:
        ops += sympy.count_ops(entry)
        if ops > MAX_TRANSFORM_OPS:
            raise ChainError(
                f"the closed-form kinematics exceed {MAX_TRANSFORM_OPS} operations after this stage "
                "(general twists multiply the expression size by about 2.4 per stage); "
                "use twists that are multiples of pi/2 where the hardware allows, or fewer stages",
                chain.source,
                f"stages[{index}]",
            )


def jacobian_dependencies(model: Model) -> tuple[str, ...]:
    """Joint variables that appear in the Jacobian, in stage order.

    The sensitivity indices depend on these only: the others need no search.
    """
    free = model.jacobian.free_symbols
    return tuple(s.variable for s in model.chain.stages if s.symbol in free)
