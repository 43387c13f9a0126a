"""Generated straight-line code for the n-link's state derivative (the plant's hot path).

:func:`make_state_derivative` writes, once per chain, the Python source of a function
``f(x, u) -> list`` returning ``(qd, qdd)`` for the state ``x = (q, qd)`` (a list of 2n floats)
and the generalized forces ``u`` (a list of n floats, ``u[0] = 0``), then compiles it.  The
parameters are baked in as literals and the common subexpressions are shared by construction:

* only n sines and cosines are evaluated; ``cos(theta_a - theta_b)`` and ``sin(theta_a - theta_b)``
  come from the angle-difference identities;
* the equations are solved in absolute angles, ``M(theta) thdd = T^{-T} u - c(theta, thd) - dV/dtheta``
  (``T^{-T} u`` is ``u_a - u_{a+1}``), with an unrolled Cholesky factorization of the symmetric
  positive definite ``M``, and ``qdd = T^{-1} thdd`` is a difference.

The result equals ``LinkChain._forward_dynamics`` to rounding (checked in tests/test_codegen.py).
Cost is O(n^3 / 6) flops for the factorization and O(n^2) for the rest, with no allocation
other than the returned list.

A push at the hip (the plant's inputs ``F_ext_x``, ``F_ext_y``): with ``push = l`` (the link lengths) the
generated functions read the world-frame force ``F = (u[n], u[n+1])`` after the n generalized forces and add
its generalized force in absolute angles, ``F . d p_hip / d theta_a = -l_a (cos(theta_a) F_x + sin(theta_a) F_y)``
for the links ``a < n // 2`` between the pivot and the hip (the distal end of link ``n // 2``, chain joint
``n // 2 + 1``), i.e. ``J_hip(q)^T F`` in the relative coordinates.  Without ``push`` the code is exactly the
push-free code (the plant uses it whenever ``F = 0``, so a run without a push is the same bit for bit).
"""
from __future__ import annotations

import math

__all__ = ["Symbol", "dp5_substep_source", "hip_links", "make_dp5_substep", "make_mass_bias", "make_outputs",
           "make_state_derivative", "mass_bias_source", "outputs_source", "state_derivative_source"]


class Symbol:
    """A parameter named in the generated code instead of baked in as a literal (the native FMU's C code,
    :mod:`plant_fmu.nativebuild`, reads the chain's parameters at run time).

    The source functions below take numbers or ``Symbol``s for ``P``, ``s``, ``J``, ``g``, ``l``; the
    arithmetic they do on parameters (``P[a][a] + J[a]``, ``g * s[a]``, ``0.5 * (...)``, ``-l[a]``) becomes
    a parenthesized expression evaluated in the same order, and a symbol is never taken as zero (so no
    term is skipped: adding ``0.0 * x`` to a finite value changes at most the sign of a zero).
    """

    __slots__ = ("expr",)

    def __init__(self, expr: str):
        self.expr = expr

    @staticmethod
    def _e(v) -> str:
        return v.expr if isinstance(v, Symbol) else repr(float(v))

    def __add__(self, o):
        return Symbol(f"({self.expr} + {Symbol._e(o)})")

    def __radd__(self, o):
        return Symbol(f"({Symbol._e(o)} + {self.expr})")

    def __mul__(self, o):
        return Symbol(f"({self.expr} * {Symbol._e(o)})")

    def __rmul__(self, o):
        return Symbol(f"({Symbol._e(o)} * {self.expr})")

    def __neg__(self):
        return Symbol(f"(-{self.expr})")

    def __ne__(self, o):
        return True

    def __eq__(self, o):
        return False

    __hash__ = object.__hash__


def _lit(v) -> str:
    return v.expr if isinstance(v, Symbol) else repr(float(v))


def _angles(w, n: int, q: str, qd: str, squares: bool = True) -> None:
    """Emit absolute angles ``t_a``, rates ``w_a``, ``s_a = sin t_a``, ``c_a = cos t_a`` (and
    ``ww_a = w_a^2``) from the relative ``q``, ``qd`` given as name templates (``{}`` = index)."""
    w(f"    t0 = {q.format(0)}")
    w(f"    w0 = {qd.format(0)}")
    for a in range(1, n):
        w(f"    t{a} = t{a - 1} + {q.format(a)}")
        w(f"    w{a} = w{a - 1} + {qd.format(a)}")
    for a in range(n):
        w(f"    s{a} = sin(t{a})")
        w(f"    c{a} = cos(t{a})")
        if squares:
            w(f"    ww{a} = w{a} * w{a}")


def _inertia(w, P, J, n: int, mirror: bool = False) -> None:
    """Emit ``M_ab = P_ab cos(t_a - t_b)`` (+ ``J_a`` on the diagonal) and ``S_ab = P_ab sin(t_a - t_b)``
    for ``b <= a`` from the angle-difference identities (``mirror``: also ``M_ba``)."""
    for a in range(n):
        w(f"    M{a}_{a} = {_lit(P[a][a] + J[a])}")
        for b in range(a):
            w(f"    M{a}_{b} = {_lit(P[a][b])} * (c{a} * c{b} + s{a} * s{b})")
            if mirror:
                w(f"    M{b}_{a} = M{a}_{b}")
            w(f"    S{a}_{b} = {_lit(P[a][b])} * (s{a} * c{b} - c{a} * s{b})")


def _compile(src: str, label: str, name: str):
    namespace = {"sin": math.sin, "cos": math.cos, "sqrt": math.sqrt}
    exec(compile(src, f"<generated n-link {label}>", "exec"), namespace)
    return namespace[name]


def hip_links(n: int) -> int:
    """The number of links between the pivot and the hip: the hip is the distal end of link ``n // 2`` (chain
    joint ``n // 2 + 1``; for even n = 2k the walker's hip, joint k + 1)."""
    return n // 2


def state_derivative_source(P, s, J, g, name: str = "f", push=None) -> str:
    """Python source of the state-derivative function for the given constant parameters.

    ``push``: None, or the link lengths ``l`` (numbers or Symbols): then ``u`` has ``n + 2`` entries, the last
    two the world-frame force at the hip (see the module docstring)."""
    n = len(s)
    L = []
    w = L.append
    w(f"def {name}(x, u):")
    for a in range(n):
        w(f"    q{a} = x[{a}]")
    for a in range(n):
        w(f"    v{a} = x[{n + a}]")
    _angles(w, n, "q{}", "v{}")
    _inertia(w, P, J, n)  # M entries (lower triangle incl. diagonal) and sin differences
    # right-hand side r_a = (u_a - u_{a+1}) - sum_b P_ab sin(th_a - th_b) w_b^2 + g s_a sin(th_a)
    for a in range(n):
        terms = [f"u[{a}]"]
        if a + 1 < n:
            terms.append(f"- u[{a + 1}]")
        for b in range(n):
            if b == a:
                continue
            if b < a:
                terms.append(f"- S{a}_{b} * ww{b}")
            else:  # sin(th_a - th_b) = -sin(th_b - th_a)
                terms.append(f"+ S{b}_{a} * ww{b}")
        gs = g * s[a]
        if gs != 0.0:
            terms.append(f"+ {_lit(gs)} * s{a}")
        if push is not None and a < hip_links(n):
            terms.append(f"- {_lit(push[a])} * (c{a} * u[{n}] + s{a} * u[{n + 1}])")
        w(f"    r{a} = " + " ".join(terms))
    # unrolled Cholesky M = L L^T, keep reciprocal diagonal
    for i in range(n):
        for j in range(i + 1):
            acc = f"M{i}_{j}"
            for k in range(j):
                acc += f" - L{i}_{k} * L{j}_{k}"
            if i == j:
                w(f"    d{i} = {acc}")
                w(f"    if d{i} <= 0.0: raise ArithmeticError('mass matrix not positive definite')")
                w(f"    iL{i} = 1.0 / sqrt(d{i})")
            else:
                w(f"    L{i}_{j} = ({acc}) * iL{j}")
    # forward substitution L y = r
    for i in range(n):
        acc = f"r{i}"
        for k in range(i):
            acc += f" - L{i}_{k} * y{k}"
        w(f"    y{i} = ({acc}) * iL{i}")
    # back substitution L^T a = y
    for i in reversed(range(n)):
        acc = f"y{i}"
        for k in range(i + 1, n):
            acc += f" - L{k}_{i} * a{k}"
        w(f"    a{i} = ({acc}) * iL{i}")
    out = [f"v{a}" for a in range(n)] + ["a0"] + [f"a{a} - a{a - 1}" for a in range(1, n)]
    w("    return [" + ", ".join(out) + "]")
    return "\n".join(L) + "\n"


def make_state_derivative(P, s, J, g, push=None):
    """Compile the generated state derivative ``f(x, u) -> [qd..., qdd...]`` (``push``: see
    :func:`state_derivative_source`)."""
    fn = _compile(state_derivative_source(P, s, J, g, push=push),
                  f"state derivative{' with a push' if push is not None else ''}, n={len(s)}", "f")
    fn.__doc__ = "Generated state derivative (see plant_fmu._codegen)."
    return fn


def mass_bias_source(P, s, J, g, name: str = "mb") -> str:
    """Python source of ``mb(q, qd) -> (D, b)``: the mass matrix ``D(q)`` (list of n rows) and
    the bias ``b = C(q, qd) qd + G(q)`` (list of n) in the relative coordinates ``q``.

    Built in absolute angles like :func:`state_derivative_source` (n sines and cosines, the
    angle-difference identities) and mapped by ``D = T^T M T``, ``b = T^T c`` (suffix sums).
    Equals ``LinkChain._mass_matrix`` / ``_bias`` to rounding (tests/test_fast_paths.py).
    """
    n = len(s)
    L = []
    w = L.append
    w(f"def {name}(q, qd):")
    _angles(w, n, "q[{}]", "qd[{}]")
    _inertia(w, P, J, n, mirror=True)
    # c_a = sum_b P_ab sin(th_a - th_b) thd_b^2 - g s_a sin(th_a)
    for a in range(n):
        terms = []
        for b in range(n):
            if b < a:
                terms.append(f"+ S{a}_{b} * ww{b}")
            elif b > a:
                terms.append(f"- S{b}_{a} * ww{b}")
        gs = g * s[a]
        terms.append(f"- {_lit(gs)} * s{a}" if gs != 0.0 else "+ 0.0")
        first = terms[0]
        first = first[2:] if first.startswith("+ ") else "-" + first[2:]
        w(f"    cb{a} = " + " ".join([first] + terms[1:]))
    w(f"    b{n - 1} = cb{n - 1}")
    for i in reversed(range(n - 1)):
        w(f"    b{i} = b{i + 1} + cb{i}")
    # R_a_j = sum_{b >= j} M_ab ; D_i_j = sum_{a >= i} R_a_j (j >= i)
    for a in range(n):
        w(f"    R{a}_{n - 1} = M{a}_{n - 1}")
        for j in reversed(range(n - 1)):
            w(f"    R{a}_{j} = R{a}_{j + 1} + M{a}_{j}")
    for j in range(n):
        w(f"    D{n - 1}_{j} = R{n - 1}_{j}")
        for i in reversed(range(n - 1)):
            w(f"    D{i}_{j} = D{i + 1}_{j} + R{i}_{j}")
    rows = []
    for i in range(n):
        rows.append("[" + ", ".join(f"D{min(i, j)}_{max(i, j)}" for j in range(n)) + "]")
    w("    return [" + ", ".join(rows) + "], [" + ", ".join(f"b{i}" for i in range(n)) + "]")
    return "\n".join(L) + "\n"


def make_mass_bias(P, s, J, g):
    """Compile :func:`mass_bias_source`: ``mb(q, qd) -> (D rows, b)`` on plain sequences."""
    fn = _compile(mass_bias_source(P, s, J, g), f"mass matrix and bias, n={len(s)}", "mb")
    fn.__doc__ = "Generated D(q), C(q, qd) qd + G(q) (see plant_fmu._codegen.mass_bias_source)."
    return fn


def outputs_source(P, s, J, g, l, name: str = "kin") -> str:
    """Python source of ``kin(q, qd) -> (x, y, E)``: the distal end of every link (lists of n)
    and the mechanical energy ``E = 0.5 thd^T M thd + g sum_a s_a cos(theta_a)`` (absolute
    angles; equals ``0.5 qd^T D qd + V`` to rounding)."""
    n = len(s)
    L = []
    w = L.append
    w(f"def {name}(q, qd):")
    _angles(w, n, "q[{}]", "qd[{}]", squares=False)
    w(f"    x0 = {_lit(-l[0])} * s0")
    w(f"    y0 = {_lit(l[0])} * c0")
    for a in range(1, n):
        w(f"    x{a} = x{a - 1} + {_lit(-l[a])} * s{a}")
        w(f"    y{a} = y{a - 1} + {_lit(l[a])} * c{a}")
    terms = []
    for a in range(n):
        terms.append(f"{_lit(0.5 * (P[a][a] + J[a]))} * w{a} * w{a}")
        for b in range(a):
            terms.append(f"{_lit(P[a][b])} * (c{a} * c{b} + s{a} * s{b}) * w{a} * w{b}")
    w("    kin = " + " + ".join(terms))
    pot = " + ".join(f"{_lit(g * s[a])} * c{a}" for a in range(n))
    w(f"    pot = {pot}")
    w("    return [" + ", ".join(f"x{a}" for a in range(n)) + "], ["
      + ", ".join(f"y{a}" for a in range(n)) + "], kin + pot")
    return "\n".join(L) + "\n"


def make_outputs(P, s, J, g, l):
    """Compile :func:`outputs_source`: ``kin(q, qd) -> (x, y, E)`` on plain sequences."""
    return _compile(outputs_source(P, s, J, g, l), f"link ends and energy, n={len(s)}", "kin")


def dp5_substep_source(P, s, J, g, A, E, name: str = "dp5", push=None) -> str:
    """Python source of one Dormand--Prince 5(4) substep with the state derivative inlined.

    ``dp5(x, k1, u, dt, tol) -> (x_new, k7, acc)`` for ``x``, ``k1 = f(x, u)`` lists of 2n
    floats: the six stages of the tableau ``A`` (rows 1..6; row 6 is the 5th-order solution),
    the FSAL derivative ``k7 = f(x_new, u)`` and ``acc = sum_j (err_j / (tol + tol *
    max(|x_j|, |x_new_j|)))^2`` with ``err = dt * (E . k)``.  The expressions are those of the
    list-based loop in :func:`plant_fmu.integrate.step` (same operations in the same order,
    zero tableau entries skipped), so the results are identical; the gain is no function call,
    list or zip per stage.  ``push``: see :func:`state_derivative_source` (``u`` then has n + 2 entries).
    """
    import re

    n = len(s)
    m = 2 * n
    nu = n + (2 if push is not None else 0)
    body = state_derivative_source(P, s, J, g, push=push).splitlines()
    assert body[0].startswith("def ") and body[-1].lstrip().startswith("return [")
    ret = body[-1].strip()[len("return ["):-1]
    outs = [e.strip() for e in ret.split(",")]
    assert len(outs) == m
    core = [re.sub(r"\bu\[(\d+)\]", r"_u\1", re.sub(r"\bx\[(\d+)\]", r"_z\1", ln)) for ln in body[1:-1]]
    L = []
    w = L.append
    w(f"def {name}(_x, _k1, _u, dt, tol):")
    w("    " + ", ".join(f"_x{j}" for j in range(m)) + (", = _x" if m == 1 else " = _x"))
    w("    " + ", ".join(f"_k1_{j}" for j in range(m)) + " = _k1")
    w("    " + ", ".join(f"_u{a}" for a in range(nu)) + (", = _u" if nu == 1 else " = _u"))
    for i in range(1, 7):          # stages 2..7 use tableau rows 1..6
        row = A[i]
        for j in range(m):
            terms = [f"{_lit(c)} * _k{k + 1}_{j}" for k, c in enumerate(row) if c != 0.0]
            w(f"    _z{j} = _x{j} + dt * ({' + '.join(terms)})")
        if i == 6:
            for j in range(m):
                w(f"    _y{j} = _z{j}")
        L.extend(core)
        for j, e in enumerate(outs):
            w(f"    _k{i + 1}_{j} = {e}")
    w("    acc = 0.0")
    for j in range(m):
        terms = [f"{_lit(c)} * _k{k + 1}_{j}" for k, c in enumerate(E) if c != 0.0]
        w(f"    err = dt * ({' + '.join(terms)})")
        w(f"    ax = abs(_x{j})")
        w(f"    ay = abs(_y{j})")
        w("    r = err / (tol + tol * (ax if ax > ay else ay))")
        w("    acc += r * r")
    w("    return [" + ", ".join(f"_y{j}" for j in range(m)) + "], ["
      + ", ".join(f"_k7_{j}" for j in range(m)) + "], acc")
    return "\n".join(L) + "\n"


_DP5_CACHE: dict = {}


def make_dp5_substep(P, s, J, g, A, E, push=None):
    """Compile :func:`dp5_substep_source` (cached by the parameters)."""
    key = (tuple(map(tuple, P)), tuple(s), tuple(J), g, A, E, None if push is None else tuple(push))
    fn = _DP5_CACHE.get(key)
    if fn is None:
        fn = _compile(dp5_substep_source(P, s, J, g, A, E, push=push),
                      f"DP5(4) substep{' with a push' if push is not None else ''}, n={len(s)}", "dp5")
        if len(_DP5_CACHE) > 64:
            _DP5_CACHE.clear()
        _DP5_CACHE[key] = fn
    return fn
