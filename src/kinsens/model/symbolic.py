"""Symbolic forward kinematics and Jacobian of a chain (sympy).

:func:`derive` multiplies the stage transforms of a :class:`~kinsens.model.chain.Chain`
(the one form: base, per stage ``placement Motion(axis, motion)``, tool) into
the closed-form end-effector position ``d(q)`` and orientation ``R(q)`` in the
model frame and forms the Jacobian ``J = [J_v; J_w]``:

* ``J_v = d(position)/dq`` (3 x n),
* ``J_w = vee(dR/dq_i R^T)`` column by column (3 x n).

``J_w`` is computed from the joint axes (``z`` of the frame the joint rotates
about, times ``d theta/d q``), which equals ``vee(dR/dq R^T)`` identically and
gives compact expressions; the test-suite checks the identity symbolically on
the built-in chains and numerically on random ones.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from functools import lru_cache

import sympy

from kinsens.core.errors import ChainError
from kinsens.model.chain import Chain
from kinsens.model.transforms import rot_z, translation, vee, z_to_axis

__all__ = [
    "Model",
    "StageTerms",
    "OutOfTime",
    "derive",
    "stage_terms",
    "operation_count",
    "vee",
    "jacobian_dependencies",
    "error_jacobian",
]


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
        The frame the matrices are expressed in: ``"dh0"`` the model frame
        (the chain's ``[base]`` applied), ``"base"`` with ``base_rotation`` too.
    stage_frames : tuple of sympy.ImmutableMatrix
        Per stage, the exact 4 x 4 pose of the stage's frame after its motion,
        ``F_i = base A_0 ... A_i``: its error motions act there (:func:`error_jacobian`).
    form : {"closed", "composed"}
        ``"closed"``: the four matrices hold closed forms.  ``"composed"``: the
        closed form would exceed :data:`MAX_TRANSFORM_OPS` operations (long
        chains with general twists), so only the structured form
        :attr:`stages` is kept and the four matrices are None; the generated
        kernels evaluate it as a forward recursion.
    stages : tuple of StageTerms
        The structured form, always present: per stage, the small exact
        expressions of its transform (``A_i = pre_i Rz(theta_i) Tz(d_i) post_i``).
    """

    chain: Chain
    position: sympy.ImmutableMatrix | None
    rotation: sympy.ImmutableMatrix | None
    jacobian_v: sympy.ImmutableMatrix | None
    jacobian_w: sympy.ImmutableMatrix | None
    frame: str = "dh0"
    stage_frames: tuple[sympy.ImmutableMatrix, ...] = ()
    form: str = "closed"
    stages: tuple[StageTerms, ...] = ()

    @property
    def jacobian(self) -> sympy.ImmutableMatrix:
        """6 x n Jacobian ``[J_v; J_w]`` (closed form only)."""
        self.require_closed("the Jacobian")
        return sympy.ImmutableMatrix.vstack(self.jacobian_v, self.jacobian_w)

    @property
    def is_closed(self) -> bool:
        """Whether the closed forms are available (``form == "closed"``)."""
        return self.form == "closed"

    def require_closed(self, what: str) -> None:
        """Raise :class:`ChainError` naming *what* when the model has no closed form."""
        if self.form != "closed":
            raise ChainError(
                f"{what} has no closed form here: it would exceed {MAX_TRANSFORM_OPS} operations, so the chain "
                f"is kept as a product of its {self.chain.n} stage transforms (the generated kernels evaluate it)",
                self.chain.source,
            )

    @property
    def symbols(self) -> tuple[sympy.Symbol, ...]:
        """Joint variable symbols in stage order."""
        return self.chain.symbols

    def in_base(self) -> Model:
        """The same model rotated by the chain's ``base_rotation`` into the user's base frame."""
        if self.frame == "base":
            return self
        self.require_closed("the model in the base frame")
        b = sympy.ImmutableMatrix([[_exact(x) for x in row] for row in self.chain.base_rotation])
        return Model(
            chain=self.chain,
            position=sympy.ImmutableMatrix(b * self.position),
            rotation=sympy.ImmutableMatrix(b * self.rotation),
            jacobian_v=sympy.ImmutableMatrix(b * self.jacobian_v),
            jacobian_w=sympy.ImmutableMatrix(b * self.jacobian_w),
            frame="base",
            stage_frames=tuple(
                sympy.ImmutableMatrix(sympy.diag(b, 1) * sympy.Matrix(f)) for f in self.stage_frames
            ),
            stages=self.stages,
        )

    def dependencies(self) -> tuple[str, ...]:
        """Joint variables the Jacobian depends on, in stage order.

        For a composed model (no closed form to read) every variable:
        conservative, never too few.
        """
        return jacobian_dependencies(self)


@dataclass(frozen=True)
class StageTerms:
    """One stage's transform with its joint turned onto z: ``A = pre Rz(theta) Tz(d) post``.

    ``pre = placement Z`` and ``post = Z^T``, with ``Z`` an exact rotation whose
    z column is the joint axis (:func:`kinsens.model.transforms.z_to_axis`; the
    identity for an axis along z), so ``Motion(axis, m) = Z Rz(m) Z^T`` (or
    ``Z Tz(m) Z^T``).  The frame after ``post`` is the stage's frame, where its
    errors act; the frame after the motion has the joint axis as z and a point
    of it as origin, which the generated Jacobians use.

    Attributes
    ----------
    pre : sympy.ImmutableMatrix
        4 x 4 fixed transform from the frame below to the joint frame before the motion.
    theta, d : sympy.Expr
        The motion about and along the joint frame's z (rad, m): the stage's
        ``motion`` in one of them, 0 in the other.
    post : sympy.ImmutableMatrix
        4 x 4 fixed rotation from the joint frame to the stage's frame.
    rate : sympy.Expr
        ``d motion / dq``.
    joint : {"revolute", "prismatic"}
    """

    pre: sympy.ImmutableMatrix
    theta: sympy.Expr
    d: sympy.Expr
    post: sympy.ImmutableMatrix
    rate: sympy.Expr
    joint: str


def stage_terms(chain: Chain) -> tuple[StageTerms, ...]:
    """The structured form of *chain*: one :class:`StageTerms` per stage (exact, small)."""
    out = []
    zero = sympy.Integer(0)
    for stage, reference in zip(chain.stages, chain.axis_references()):
        z = z_to_axis(stage.axis, reference)
        out.append(
            StageTerms(
                pre=sympy.ImmutableMatrix(sympy.Matrix(stage.placement) * z),
                theta=stage.motion if stage.joint == "revolute" else zero,
                d=stage.motion if stage.joint == "prismatic" else zero,
                post=sympy.ImmutableMatrix(z.T),
                rate=stage.rate,
                joint=stage.joint,
            )
        )
    return tuple(out)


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


class OutOfTime(Exception):
    """:func:`derive` did not finish the closed form before its deadline (nothing was cached)."""


_LOCAL = threading.local()


def _check_deadline() -> None:
    deadline = getattr(_LOCAL, "deadline", None)
    if deadline is not None and time.perf_counter() > deadline:
        raise OutOfTime


def derive(chain: Chain, *, simplify: bool = True, deadline: float | None = None) -> Model:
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
        Matrices in the model frame (the chain's ``base_transform`` applied:
        ``[base]``), of the tool frame (``tool_transform`` after the last
        stage's frame), in real
        symbols named after the chain's variables and parameters.  Use
        :meth:`Model.in_base` to apply a ``base_rotation``.

    Other Parameters
    ----------------
    deadline : float, optional
        A :func:`time.perf_counter` value: the closed form is built stage by
        stage (a 24-stage chain with right-angle twists takes seconds), and a
        derivation not done by then raises :class:`OutOfTime` (a time-limited
        caller goes without it).  What is returned, and cached, is the same
        with or without a deadline.
    """
    if deadline is None:
        return _derive_cached(chain, simplify)
    outer = getattr(_LOCAL, "deadline", None)
    _LOCAL.deadline = deadline if outer is None else min(outer, deadline)
    try:
        return _derive_cached(chain, simplify)
    finally:
        _LOCAL.deadline = outer


@lru_cache(maxsize=64)
def _derive_cached(chain: Chain, simplify: bool) -> Model:
    stages = stage_terms(chain)
    try:
        return _closed_form(chain, simplify, stages)
    except _TooLarge:
        return Model(chain=chain, position=None, rotation=None, jacobian_v=None, jacobian_w=None, form="composed", stages=stages)


class _TooLarge(Exception):
    """The closed form grows past :data:`MAX_TRANSFORM_OPS`."""


def _closed_form(chain: Chain, simplify: bool, stages: tuple[StageTerms, ...]) -> Model:
    t = sympy.Matrix(chain.base_transform)  # [base] (identity unless given)
    w_columns: list[sympy.Matrix] = []
    prefixes: list[sympy.Matrix] = []  # transform from the model frame to the frame below stage i
    transforms: list[sympy.Matrix] = []
    frames: list[sympy.ImmutableMatrix] = []
    for stage, terms in zip(chain.stages, stages):
        pre, post = sympy.Matrix(terms.pre), sympy.Matrix(terms.post)
        before = t * pre  # the joint frame before the motion: z on the axis
        a_i = pre * rot_z(terms.theta) * translation((0, 0, terms.d))
        if post != sympy.eye(4):
            a_i = a_i * post
        prefixes.append(t)
        transforms.append(a_i)
        t = t * a_i
        frames.append(sympy.ImmutableMatrix(t))
        _check_size(chain, len(prefixes) - 1, t)
        _check_deadline()
        if stage.joint == "revolute":
            w_columns.append(before[:3, 2] * terms.rate)
        else:
            w_columns.append(sympy.zeros(3, 1))
    # J_v by the chain rule through the product: q_i appears in A_i only (the
    # chain validation guarantees it), so d(position)/dq_i is
    # T_{0,i-1} (dA_i/dq_i) (A_{i+1} ... A_n origin).  Exactly the derivative of
    # the position, without differentiating the (exponentially large when
    # expanded) product expression.
    v_columns: list[sympy.Matrix] = [sympy.zeros(3, 1)] * chain.n
    tail = sympy.Matrix(chain.tool_transform)[:, 3]  # tool origin in the last stage's frame ([tool])
    t = t * sympy.Matrix(chain.tool_transform)
    for i in range(chain.n - 1, -1, -1):
        stage = chain.stages[i]
        d_a = transforms[i].diff(stage.symbol)
        v_columns[i] = (prefixes[i] * (d_a * tail))[:3, 0]
        tail = transforms[i] * tail
        _check_deadline()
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
        stage_frames=tuple(frames),
        stages=stages,
    )


def _axis_columns(frame: sympy.Matrix, arm: sympy.Matrix) -> list[sympy.Matrix]:
    """Error-Jacobian columns of ``dx dy dz rx ry rz`` at a stage frame (6 x 1 each).

    ``frame`` is the 4 x 4 stage frame (rotation ``R``), ``arm`` the tool point
    minus the error pivot.  A translation ``e`` along the frame's axis ``k``
    moves the tool by ``R[:, k] e``; a small rotation about it (through the
    pivot) by ``(R[:, k] x arm) e`` and turns it by ``R[:, k] e``.
    """
    zero = sympy.zeros(3, 1)
    cols = [sympy.Matrix.vstack(frame[:3, k], zero) for k in range(3)]
    for k in range(3):
        axis = sympy.Matrix(frame[:3, k])
        cols.append(sympy.Matrix.vstack(axis.cross(arm), axis))
    return cols


def error_jacobian(model: Model, simplify: bool = True) -> sympy.ImmutableMatrix:
    """Error Jacobian of every stage's error components, 6 x :attr:`Chain.error_width`, exact.

    Columns: per stage in stage order, the components of
    :attr:`kinsens.model.chain.Stage.error_slots`: the repeatability (the
    stage's column of ``J``: the error along or about the joint's own axis, per
    unit of the joint variable), then the others of ``dx dy dz rx ry rz``.
    Rows ``[dp; dphi]`` in the model's frame.  To first order, an error
    transform ``Trans(p) Trans(dx, dy, dz) Rot(rx, ry, rz) Trans(-p)`` inserted
    at the stage frame ``F_j`` (rotation ``R_j``, origin ``o_j``; ``p`` the
    stage's ``error_pivot``) gives ``dp = R_j e_d + (R_j e_r) x (t - o_j - R_j p)``,
    ``dphi = R_j e_r``, ``t`` the tool point (:attr:`Model.position`).

    Parameters
    ----------
    model : Model
        From :func:`derive`, with :attr:`Model.stage_frames`.
    simplify : bool, default True
        Trigonometric simplification of the small entries (exact either way).

    Returns
    -------
    sympy.ImmutableMatrix, shape (6, error_width)
    """
    return _error_jacobian_cached(model, simplify)


@lru_cache(maxsize=64)
def _error_jacobian_cached(model: Model, simplify: bool) -> sympy.ImmutableMatrix:
    chain = model.chain
    model.require_closed("the symbolic error Jacobian")  # one line: composed chains have their kernels' instead
    if len(model.stage_frames) != chain.n:
        raise ValueError("the model has no stage frames (derive it with kinsens.model.symbolic.derive)")
    position = sympy.Matrix(model.position)
    jac = model.jacobian
    columns: list[sympy.Matrix] = []
    for j, stage in enumerate(chain.stages):
        frame = sympy.Matrix(model.stage_frames[j])
        pivot = (frame * sympy.Matrix([*stage.error_pivot, 1]))[:3, 0]
        axis_cols = _axis_columns(frame, position - pivot)
        by_key = dict(zip(("dx", "dy", "dz", "rx", "ry", "rz"), axis_cols))
        for slot in stage.error_slots:
            columns.append(sympy.Matrix(jac[:, j]) if slot == "repeatability" else by_key[slot])
    matrix = sympy.Matrix.hstack(*columns).applyfunc(lambda e: _tidy(e, simplify))
    return sympy.ImmutableMatrix(matrix)


#: Largest total operation count of the 12 entries of a frame transform that
#: :func:`derive` keeps in closed form.  With general (non right-angle) twists
#: the closed form grows about 2.4x per stage; this is reached after about 9
#: such stages, while chains whose twists are multiples of pi/2 stay small for
#: any length allowed by the chain format.  Larger chains are kept composed.
MAX_TRANSFORM_OPS = 40_000


def _check_size(chain: Chain, index: int, transform: sympy.Matrix) -> None:
    """Stop building a closed form that would grow too large to derive and compile in bounded time."""
    ops = 0
    for entry in transform[:3, :]:
        ops += operation_count(entry, MAX_TRANSFORM_OPS - ops)
        if ops > MAX_TRANSFORM_OPS:
            raise _TooLarge(index)


def operation_count(e: sympy.Basic, cap: int | None = None) -> int:
    """Arithmetic operations of *e* as a tree, like ``sympy.count_ops`` but fast.

    A sum or product of k terms counts k - 1, a power or function 1; subexpressions
    are counted every time they occur (the size of the printed expression).  Stops
    early, returning a value above *cap*, once the count exceeds it.
    """
    total = 0
    stack = [e]
    while stack:
        x = stack.pop()
        args = x.args
        if not args:
            continue
        if x.is_Add or x.is_Mul:
            total += len(args) - 1
        else:
            total += 1
        if cap is not None and total > cap:
            return total
        stack.extend(args)
    return total


def jacobian_dependencies(model: Model) -> tuple[str, ...]:
    """Joint variables that appear in the Jacobian, in stage order.

    The sensitivity indices depend on these only: the others need no search.
    """
    if model.form != "closed":  # no closed form to read: every variable (conservative, never too few)
        return tuple(model.chain.variables)
    free = model.jacobian.free_symbols
    return tuple(s.variable for s in model.chain.stages if s.symbol in free)
