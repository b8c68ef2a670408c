"""Validated enclosure steps of refutations (docs/CERTIFICATE.md, "Refutations (format
certsym-refutation, version 1)", check 3 and Lemmas 1-3): the closed loop x' = f0(x) + f1(x) pi_w(x)
at constant rational weights w, evaluated in arb over a box (the network's forward pass also
gives the sign of every ReLU pre-activation); where every sign is fixed, pi_w is the exact affine
map c . x + d and the flow's Taylor coefficients come from Picard iteration on arb power series.
One step: the a-priori image X + [0, h] F(E) and an enclosure of x(t + h)."""

from dataclasses import dataclass
from fractions import Fraction

import sympy
from flint import arb, arb_series

from .arithmetic import arb_ball, arb_ends, arb_q
from .values import Malformed

ARB_FUNCTIONS = {sympy.sin: "sin", sympy.cos: "cos", sympy.tan: "tan", sympy.exp: "exp"}


def arb_compile(e, index: dict):
    """values -> e(values) for arb or arb_series values, values[index[symbol]]."""
    if e.is_Symbol:
        i = index[e]
        return lambda V: V[i]
    if e.is_Rational:
        c = arb_q(Fraction(int(e.p), int(e.q)))
        return lambda V: c
    if e in (sympy.pi, sympy.E):
        return (lambda V: arb.pi()) if e == sympy.pi else (lambda V: arb.const_e())
    if type(e) in ARB_FUNCTIONS:
        name, a = ARB_FUNCTIONS[type(e)], arb_compile(e.args[0], index)
        return lambda V: getattr(a(V), name)()
    if isinstance(e, (sympy.Add, sympy.Mul)):
        fs, add = [arb_compile(a, index) for a in e.args], isinstance(e, sympy.Add)

        def combine(V):
            acc = fs[0](V)
            for f in fs[1:]:
                acc = acc + f(V) if add else acc * f(V)
            return acc
        return combine
    if isinstance(e, sympy.Pow) and e.exp.is_Integer and e.exp >= 0:
        b, k = arb_compile(e.base, index), int(e.exp)
        return lambda V: b(V) ** k
    raise Malformed(f"{e}: refutations support + - * / by constants, non-negative integer powers, "
                    "sin, cos, tan, exp")


@dataclass(frozen=True)
class Loop:
    """The closed loop at the constant weights w. layers: (fixed layer (mW rows, mb) or None,
    W0 rows, b0, W1, b1) exactly as Fractions, arb_layers the same as arb; exact: the states
    whose dynamics is a rational constant c_i (carried exactly, without arb); size: operations of
    one evaluation of the closed loop (the steps budget, limits.py)."""
    n: int
    f: tuple
    layers: tuple
    arb_layers: tuple
    exact: dict
    size: int


def build_loop(S, f0s: list, f1s: list, layers: tuple) -> Loop:
    """The Loop of the dynamics (f0, f1) and exact network layers; call it inside
    arithmetic.arb_precision (the arb constants are rounded at the working precision)."""
    index = {s: i for i, s in enumerate(S.syms)}
    fixed, W0, b0, W1, b1 = layers
    conv = lambda v: [conv(x) for x in v] if isinstance(v, list) else arb_q(v)  # noqa: E731
    arb_layers = (None if fixed is None else tuple(conv(list(p)) for p in fixed), conv(W0), conv(b0),
                  conv(W1), arb_q(b1))
    exact = {i: Fraction(int(f0.p), int(f0.q)) for i, (f0, f1) in enumerate(zip(f0s, f1s))
             if f0.is_Rational and f1 == 0}
    size = sum(sympy.count_ops(f) + 1 for f in f0s + f1s) + len(b0) * (len(W0) + 2) + (
        0 if fixed is None else len(fixed[1]) * (S.n + 1))
    return Loop(S.n, tuple((arb_compile(f0, index), arb_compile(f1, index)) for f0, f1 in zip(f0s, f1s)),
                layers, arb_layers, exact, size)


def forward(L: Loop, X: list):
    """Interval forward pass over the arb box X: (u, signs), signs[k] = +1 / -1 when ReLU
    pre-activation k (fixed layer first, then the hidden layer) is >= 0 / <= 0 on all of X,
    0 when its sign is not fixed there."""
    fixed, W0, b0, W1, b1 = L.arb_layers
    signs = []

    def layer(h, W, b):
        z = [b[j] + sum((h[i] * W[i][j] for i in range(len(h))), arb(0)) for j in range(len(b))]
        for zj in z:
            lo, hi = arb_ends(zj)
            signs.append(1 if lo >= 0 else -1 if hi <= 0 else 0)
        return [zj.nonnegative_part() for zj in z]
    h = layer(layer(X, *fixed) if fixed else X, W0, b0)
    return b1 + sum((hj * w for hj, w in zip(h, W1)), arb(0)), signs


def affine(L: Loop, signs: list) -> tuple[list, Fraction]:
    """(c, d) with pi_w(x) = c . x + d exactly wherever the ReLU signs are `signs` (none 0)."""
    fixed, W0, b0, W1, b1 = L.layers
    n = L.n
    if fixed:               # h0 = x A + a: the active units of the fixed layer
        mW, mb = fixed
        on, signs = signs[:len(mb)], signs[len(mb):]
        A = [[w if s > 0 else Fraction(0) for w, s in zip(row, on)] for row in mW]
        a = [v if s > 0 else Fraction(0) for v, s in zip(mb, on)]
    else:
        A = [[Fraction(int(i == q)) for q in range(n)] for i in range(n)]
        a = [Fraction(0)] * n
    c, d = [Fraction(0)] * n, b1
    for j, s in enumerate(signs):
        if s > 0:
            d += W1[j] * (b0[j] + sum(aq * W0[q][j] for q, aq in enumerate(a)))
            for i in range(n):
                c[i] += W1[j] * sum(A[i][q] * W0[q][j] for q in range(len(a)))
    return c, d


def closed_loop(L: Loop, signs: list):
    """V -> f(V, c . V + d): the closed loop where the ReLU signs are `signs` (none 0)."""
    c, d = affine(L, signs)
    cq, dq = [arb_q(v) for v in c], arb_q(d)

    def g(V):
        u = dq + sum((ci * v for ci, v in zip(cq, V)), arb(0))
        return [f0(V) + f1(V) * u for f0, f1 in L.f]
    return g


def taylor(g, X: list, length: int) -> list:
    """Taylor coefficients 0..length-1 of the solution of x' = g(x) through every point of the
    arb box X (Picard iteration on arb power series: iterate m fixes coefficient m)."""
    s = [arb_series([x], prec=1) for x in X]
    for m in range(1, length):
        s = [arb_series([x], prec=m + 1) + (v if isinstance(v, arb_series) else arb_series([v], prec=m)).integral()
             for x, v in zip(X, g(s))]
    if any(t.prec != length for t in s):   # flint.ctx.cap truncates series: never pad those
        raise ArithmeticError(f"power series truncated below length {length}")
    return [t.coeffs() + [arb(0)] * (length - len(t.coeffs())) for t in s]  # trailing exact zeros


def horner_tail(c: list, last, h, p: int):
    """sum_{j=1}^{p-1} c[j] h^j + last h^p, by Horner."""
    acc = last
    for j in range(p - 1, 0, -1):
        acc = acc * h + c[j]
    return acc * h


def enclose_step(L: Loop, h: Fraction, p: int, E: list, X: list, image: bool = True):
    """(A, T, signs) for one step of length h and order p from the box X with a-priori box E
    (boxes as lists of Fraction pairs): A encloses X + [0, h] F(E), T encloses x(t + h) (None
    when p >= 2 and a sign is 0, or not `image`), signs are the ReLU signs over E.
    ArithmeticError when an enclosure is not finite."""
    Ea, Xa, ha = [arb_ball(*b) for b in E], [arb_ball(*b) for b in X], arb_q(h)
    U, signs = forward(L, Ea)
    F = [f0(Ea) + f1(Ea) * U for f0, f1 in L.f]
    A = [x + arb_ball(Fraction(0), h) * f for x, f in zip(Xa, F)]
    if p == 1 and image:
        T = [x + ha * f for x, f in zip(Xa, F)]
    elif 0 in signs or not image:
        T = None
    else:
        g = closed_loop(L, signs)
        cX, cE = taylor(g, Xa, p), taylor(g, Ea, p + 1)
        T = [cX[i][0] + horner_tail(cX[i], cE[i][p], ha, p) for i in range(L.n)]
    A = [arb_ends(a) for a in A]
    T = None if T is None else [arb_ends(t) for t in T]
    for i, ci in L.exact.items():      # a constant rate c_i: x_i moves exactly by h c_i
        lo, hi = X[i]
        A[i] = (lo + min(0, h * ci), hi + max(0, h * ci))
        if T is not None:
            T[i] = (lo + h * ci, hi + h * ci)
    return A, T, signs


def subset(a: list, b: list) -> bool:
    """The box a lies in the box b (exact)."""
    return all(lo2 <= lo1 and hi1 <= hi2 for (lo1, hi1), (lo2, hi2) in zip(a, b))
