"""The checker's one trusted arithmetic (docs/CERTIFICATE.md, "Arithmetic"): exact rational
polynomials (python-flint), the exact PSD test, and ONE outward-rounded interval type: a pair of
raw mpmath mpf values combined by mpmath.libmp.libmpi and imul (lo rounded down, hi up), and by
the exact dot products of kernel.py; rationals enter with their ends rounded outward. Power series and the Gaussian mass use python-flint's
arb balls instead (last section). The working precisions are set here and nowhere else."""

import contextlib
import functools
import math
from fractions import Fraction

import flint
import mpmath.libmp as libmp
import numpy as np
import sympy
from mpmath.libmp import libmpi

from .limits import EXP_GUARD
from .values import Malformed

IV_PREC = 53  # bits of every interval evaluation (covers, remainder claims)
SIGN_PRECS = (53, 113, 333, 1000)  # precisions tried, in turn, to decide the sign of a constant
MASS_PREC = 128  # arb working precision of the mass bound
CONST_PREC = 256  # bits of the enclosures of irrational constants in the raw sets of a refutation
ARB_PRECS = (53, 4096)  # the arb working precisions a refutation may ask for (bits)
MAX_ORDER = 60  # largest Taylor order of a refutation step (its power series have MAX_ORDER + 1 terms)
MAX_EXP = 100_000  # binary exponents of arb end points beyond this count as overflow

iadd, isub, ipow = libmpi.mpi_add, libmpi.mpi_sub, libmpi.mpi_pow_int
ZERO = (libmp.fzero, libmp.fzero)
ONE = (libmp.fone, libmp.fone)
ZERO_ONE = (libmp.fzero, libmp.fone)
_mul, _lt, FLOOR, CEIL = libmp.mpf_mul, libmp.mpf_lt, libmp.round_floor, libmp.round_ceiling


def imul(x: tuple, y: tuple, prec: int = IV_PREC) -> tuple:
    """[a, b] * [c, d] with the lower end rounded down and the upper up: mpmath's mpi_mul, its
    case analysis read from the sign bits of finite raw mpf (sign, man, exp, bc), bc >= 0 (the
    same values: each end is the rounded product of the end points mpi_mul picks; a rounded
    min is the min of the rounded products). An infinite or nan end (bc < 0): mpi_mul itself."""
    a, b = x
    c, d = y
    if a[3] < 0 or b[3] < 0 or c[3] < 0 or d[3] < 0:
        return libmpi.mpi_mul(x, y, prec)
    if not a[0]:                         # 0 <= a <= b
        if not c[0]:
            return _mul(a, c, prec, FLOOR), _mul(b, d, prec, CEIL)
        return _mul(b, c, prec, FLOOR), _mul(b if not d[0] else a, d, prec, CEIL)
    if b[0] or not b[1]:                 # a <= b <= 0
        if not c[0]:
            return _mul(a, d, prec, FLOOR), _mul(b, c, prec, CEIL)
        return _mul(a if not d[0] else b, d, prec, FLOOR), _mul(a, c, prec, CEIL)
    if not c[0]:                         # a < 0 < b, 0 <= c <= d
        return _mul(a, d, prec, FLOOR), _mul(b, d, prec, CEIL)
    if d[0] or not d[1]:                 # a < 0 < b, c <= d <= 0
        return _mul(b, c, prec, FLOOR), _mul(a, c, prec, CEIL)
    lo, lo2, hi, hi2 = _mul(a, d, prec, FLOOR), _mul(b, c, prec, FLOOR), _mul(a, c, prec, CEIL), _mul(b, d, prec, CEIL)
    return (lo if _lt(lo, lo2) else lo2), (hi2 if _lt(hi, hi2) else hi)


def isquare(x: tuple, prec: int = IV_PREC) -> tuple:
    """[a, b]^2 with the lower end rounded down and the upper up: mpmath's mpi_square, its case
    analysis read from the sign bits of finite raw mpf (the same end points, each the rounded
    square of the end mpi_square picks; |a| and -a square alike). Infinite or nan ends:
    mpi_square itself."""
    a, b = x
    if a[3] < 0 or b[3] < 0:
        return libmpi.mpi_square(x, prec)
    if not a[0]:                         # 0 <= a <= b
        return _mul(a, a, prec, FLOOR), _mul(b, b, prec, CEIL)
    if b[0] or not b[1]:                 # a <= b <= 0
        return _mul(b, b, prec, FLOOR), _mul(a, a, prec, CEIL)
    m = a if _lt(b, libmp.mpf_neg(a)) else b   # a < 0 < b: the end of larger magnitude
    return libmp.fzero, _mul(m, m, prec, CEIL)


GUARD = libmp.from_int(EXP_GUARD)


def _guarded(f, name: str):
    """f (mpi_exp, mpi_sin, mpi_cos, mpi_tan) on intervals within [-G, G], G = EXP_GUARD; beyond
    it the trivially sound ranges instead of an argument reduction at millions of bits: exp is
    increasing and positive ([0 or exp(lo), +inf]), sin and cos lie in [-1, 1], tan anywhere."""
    def g(x, prec):
        lo, hi = x
        if libmp.mpf_le(libmp.mpf_neg(GUARD), lo) and libmp.mpf_le(hi, GUARD):
            return f(x, prec)
        if name != "exp":
            if name == "cos_sin":
                return ((libmp.from_int(-1), libmp.fone),) * 2
            return (libmp.from_int(-1), libmp.fone) if name in ("sin", "cos") else (libmp.fninf, libmp.finf)
        clamp = lambda v: GUARD if libmp.mpf_gt(v, GUARD) else libmp.mpf_neg(GUARD) if libmp.mpf_lt(v, libmp.mpf_neg(GUARD)) else v  # noqa: E731
        a, b = f((clamp(lo), clamp(hi)), prec)
        return (libmp.fzero if libmp.mpf_lt(lo, libmp.mpf_neg(GUARD)) else a), (libmp.finf if libmp.mpf_gt(hi, GUARD) else b)
    return g


FUNCTIONS = {cls: _guarded(f, cls.__name__) for cls, f in ((sympy.sin, libmpi.mpi_sin), (sympy.cos, libmpi.mpi_cos),
                                                          (sympy.tan, libmpi.mpi_tan), (sympy.exp, libmpi.mpi_exp))}
# (cos, sin) of one interval by one mpi_cos_sin, which mpi_cos and mpi_sin each call and take one
# of: the same two intervals as FUNCTIONS gives cos and sin, guard included
COS_SIN = _guarded(lambda x, prec: libmpi.mpi_cos_sin(x, prec), "cos_sin")


def rat_interval(q: Fraction, prec: int = IV_PREC) -> tuple:
    """[round_down(q), round_up(q)] at prec bits: it contains q."""
    p, d = q.numerator, q.denominator
    return libmp.from_rational(p, d, prec, libmp.round_floor), libmp.from_rational(p, d, prec, libmp.round_ceiling)


def span_interval(a: Fraction, b: Fraction) -> tuple:
    """[round_down(a), round_up(b)]: it contains [a, b]."""
    return rat_interval(a)[0], rat_interval(b)[1]


def frac(x) -> Fraction:
    """The exact value of a finite raw mpf."""
    return Fraction(*libmp.to_rational(x))


def ends(x: tuple) -> list:
    """The exact end points of an interval as Fractions, None for +-inf and nan."""
    return [None if t in (libmp.finf, libmp.fninf, libmp.fnan) else frac(t) for t in x]


def inside(x: tuple, lo: Fraction, hi: Fraction) -> bool:
    a, b = ends(x)
    return a is not None and b is not None and lo <= a and b <= hi


def midpoint(x: tuple):
    """A point of the interval x = (a, b): (a + b) / 2 rounded to nearest lies in [a, b]."""
    return libmp.mpf_shift(libmp.mpf_add(x[0], x[1], IV_PREC + 1, libmp.round_nearest), -1)


def relu(z: tuple) -> tuple:
    """[max(a, 0), max(b, 0)]: a raw mpf is < 0 exactly when its sign bit is set (mpmath has no
    negative zero; nan keeps sign bit 0 and stays nan, as with mpf_sign)."""
    a, b = z
    return (libmp.fzero if a[0] else a, libmp.fzero if b[0] else b)


def drelu(z: tuple) -> tuple:
    """The range of relu' over z, Clarke's generalized gradient where z contains 0:
    [1, 1], [0, 0] or [0, 1] (docs/CERTIFICATE.md, proof A)."""
    if libmp.mpf_sign(z[0]) > 0:
        return ONE
    return ZERO if libmp.mpf_sign(z[1]) < 0 else ZERO_ONE


def compile_expr(e, index: dict, prec: int = IV_PREC):
    """A function X -> interval enclosing the sympy expression e (checked by
    expressions.check_tree), X a list of intervals indexed by index[symbol]."""
    if e.is_Symbol:
        i = index[e]
        return lambda X: X[i]
    if e.is_Rational:
        c = rat_interval(Fraction(int(e.p), int(e.q)), prec)
        return lambda X: c
    if e in (sympy.pi, sympy.E):
        c = libmpi.mpi_pi(prec) if e == sympy.pi else libmpi.mpi_exp(ONE, prec)
        return lambda X: c
    if type(e) in FUNCTIONS:
        g, a = FUNCTIONS[type(e)], compile_expr(e.args[0], index, prec)
        return lambda X: g(a(X), prec)
    if isinstance(e, (sympy.Add, sympy.Mul)):
        op = iadd if isinstance(e, sympy.Add) else imul
        fs = [compile_expr(a, index, prec) for a in e.args]
        return lambda X: functools.reduce(lambda s, f: op(s, f(X), prec), fs[1:], fs[0](X))
    if isinstance(e, sympy.Pow) and e.exp.is_Rational and e.exp.q in (1, 2):
        b, k = compile_expr(e.base, index, prec), int(e.exp.p)
        if e.exp.q == 1:
            return lambda X: ipow(b(X), k, prec)
        return lambda X: ipow(libmpi.mpi_sqrt(b(X), prec), k, prec)  # raises below 0
    raise Malformed(f"cannot evaluate {e} in interval arithmetic")


def constant_sign(e) -> int | None:
    """Sign of a real constant expression, decided rigorously; None if undecided."""
    if e.is_Rational:
        return (e.p > 0) - (e.p < 0)
    for prec in SIGN_PRECS:
        try:
            a, b = ends(compile_expr(e, {}, prec)([]))
        except (ArithmeticError, ValueError):
            continue
        if a is not None and a > 0:
            return 1
        if b is not None and b < 0:
            return -1
    return None


def is_psd(Q) -> bool:
    """Exact test that a square symmetric rational matrix is positive semidefinite: LDL^T with
    diagonal pivoting, fraction-free on Q scaled to integers. After k pivots the working matrix
    is M_k > 0 (the pivot block's determinant, Bareiss/Sylvester) times the Schur complement, so
    it stays integral (the division by the previous pivot is exact) with the signs of LDL^T. A
    negative pivot: not PSD; a zero pivot needs a zero row (the index is dropped)."""
    m = len(Q)
    if any(len(row) != m for row in Q) or any(Q[i][j] != Q[j][i] for i in range(m) for j in range(i)):
        return False
    if m == 0:
        return True
    den = math.lcm(*(x.denominator for row in Q for x in row))
    A = np.array([[flint.fmpz(x.numerator * (den // x.denominator)) for x in row] for row in Q], dtype=object)
    prev = flint.fmpz(1)
    while A.shape[0]:
        d = A.diagonal()
        if any(x < 0 for x in d):
            return False
        keep = [i for i, x in enumerate(d) if x != 0]
        if len(keep) < len(d):
            if any(A[i, j] != 0 for i, x in enumerate(d) if x == 0 for j in range(len(d))):
                return False
            A = A[np.ix_(keep, keep)]
            if not keep:
                return True
        p, col = A[0, 0], A[1:, 0]
        A = (p * A[1:, 1:] - np.outer(col, col)) // prev
        prev = p
    return True


class Space:
    """The n states: sympy symbols, and exact polynomials in them as python-flint fmpq_mpoly."""

    def __init__(self, names: list):
        self.names, self.n = names, len(names)
        self.syms = [sympy.Symbol(s) for s in names]
        self.by_name = dict(zip(names, self.syms))
        self.ctx = flint.fmpq_mpoly_ctx.get(("x", self.n), "degrevlex")
        self.x = self.ctx.gens()

    def poly(self, terms: dict):
        return self.ctx.from_dict({m: flint.fmpq(c.numerator, c.denominator) for m, c in terms.items() if c})

    def const(self, c: Fraction):
        return self.poly({(0,) * self.n: c})

    def monomial(self, m: tuple) -> str:
        return "*".join(n if k == 1 else f"{n}^{k}" for n, k in zip(self.names, m) if k) or "1"


# ------------------------------------------------------------------ arb balls
# python-flint's arb: every ball contains the exact value of the operation for all points of its
# arguments; end points are read back as exact dyadic rationals. Used for the Gaussian mass
# (network.py) and for the Taylor steps of refutations (enclosure.py).

@contextlib.contextmanager
def arb_precision(bits: int):
    """arb works at `bits` inside the block, and power series may have MAX_ORDER + 1 terms:
    python-flint's default cap of 10 terms would truncate longer series (enclosure.taylor
    refuses a truncated one)."""
    old = flint.ctx.prec, flint.ctx.cap
    flint.ctx.prec, flint.ctx.cap = bits, MAX_ORDER + 1
    try:
        yield
    finally:
        flint.ctx.prec, flint.ctx.cap = old


def arb_q(q: Fraction):
    """The rational q as an arb (rounded to the working precision, radius included)."""
    return flint.arb(flint.fmpq(q.numerator, q.denominator))


def arb_ball(lo: Fraction, hi: Fraction):
    """An arb ball containing [lo, hi]."""
    return arb_q(lo) if lo == hi else arb_q(lo).union(arb_q(hi))


def arb_exact(x) -> Fraction:
    """The exact value of a finite point arb (a dyadic rational)."""
    man, exp = x.man_exp()
    return Fraction(int(man)) * Fraction(2) ** int(exp)


def arb_ends(a) -> tuple[Fraction, Fraction]:
    """The exact end points of an arb ball; ArithmeticError if it is not finite or an end point's
    binary exponent exceeds MAX_EXP."""
    if not a.is_finite():
        raise ArithmeticError("not finite")
    lo, hi = a.lower(), a.upper()
    if max(abs(int(x.man_exp()[1])) for x in (lo, hi)) > MAX_EXP:
        raise ArithmeticError("exponent out of range")
    return arb_exact(lo), arb_exact(hi)
