"""The generator's interval kernel: float64 intervals as (lo, hi) numpy arrays, vectorized over
boxes, with outward rounding (down, up: at least np.nextafter's) after every operation; the
natural interval extension of an exact polynomial (IntervalPoly, terms in the certificate's
order). Used to search covers quickly; the checker re-derives every leaf in its own arithmetic
(certsym/checker/arithmetic.py).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

INF = np.inf


def _ftz_is_off() -> bool:
    return np.float64(2.0 ** -1060) * np.float64(2.0 ** -10) != 0


if not _ftz_is_off():                                          # pragma: no cover
    raise ImportError("floating point flushes subnormals to zero; outward rounding is unsound")


TWO_M52, ETA, MAXF = 2.0 ** -52, 5e-324, np.finfo(np.float64).max


def down(x):
    """A float <= nextafter(x, -inf), at most two floats below x (three near the subnormals):
    x - |x| 2^-52 - eta in round-to-nearest. |x| 2^-52 is at least one unit in the last place of
    x, and x less it is at most the float below x, so rounding to nearest cannot come back above
    it; eta, the least subnormal, covers x = 0 and subnormal x. 5-6 times faster than
    np.nextafter on arrays; +inf goes to the largest float, as with nextafter."""
    r = x - np.abs(x) * TWO_M52 - ETA
    if r.dtype != np.float64:            # the argument above is float64's
        return np.nextafter(x, -INF)
    if isinstance(r, np.ndarray):
        r[x == INF] = MAXF
    elif x == INF:
        r = np.float64(MAXF)
    return r


def up(x):
    """A float >= nextafter(x, +inf), at most two floats above x (down's mirror)."""
    r = x + np.abs(x) * TWO_M52 + ETA
    if r.dtype != np.float64:
        return np.nextafter(x, INF)
    if isinstance(r, np.ndarray):
        r[x == -INF] = -MAXF
    elif x == -INF:
        r = np.float64(-MAXF)
    return r


def float_down(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) <= q else float(np.nextafter(f, -INF))


def float_up(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) >= q else float(np.nextafter(f, INF))


def iadd(a, b):
    return down(a[0] + b[0]), up(a[1] + b[1])


def imul(a, b):
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
    hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
    return down(lo), up(hi)


def ipow(a, k: int):
    """Exact power range of an interval (even powers are >= 0), outward."""
    if k == 0:
        one = np.ones_like(a[0])
        return one, one
    lo, hi = a
    alo, ahi = np.abs(lo), np.abs(hi)
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(alo, ahi))
    mx = np.maximum(alo, ahi)
    plo, phi = mn, mx
    for _ in range(k - 1):
        plo, phi = down(plo * mn), up(phi * mx)
    if k % 2 == 0:
        return np.where(mn == 0, 0.0, plo), phi
    # odd: monotone
    neg_lo = lo < 0
    lo_k = np.where(neg_lo, -_abs_pow_up(alo, k), _abs_pow_down(alo, k))
    hi_k = np.where(hi < 0, -_abs_pow_down(ahi, k), _abs_pow_up(ahi, k))
    return lo_k, hi_k


def _abs_pow_up(a, k):
    r = a
    for _ in range(k - 1):
        r = up(r * a)
    return r


def _abs_pow_down(a, k):
    r = a
    for _ in range(k - 1):
        r = down(r * a)
    return r


def irelu(a):
    return np.maximum(a[0], 0.0), np.maximum(a[1], 0.0)


def midpoints(lo, hi):
    """The float midpoint of every box (inside it)."""
    return np.minimum(np.maximum(lo + (hi - lo) / 2, lo), hi)


class Powers:
    """The boxes [lo, hi] with the power ranges ipow(X_i, k) and the polynomial values computed
    on them, each once (the leaf tests evaluate some 65 polynomials of few distinct powers on
    the same boxes)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo, self.hi, self.table, self.values = lo, hi, {}, {}

    def power(self, i: int, k: int):
        got = self.table.get((i, k))
        if got is None:
            got = self.table[(i, k)] = ipow((self.lo[:, i], self.hi[:, i]), k)
        return got


class IntervalPoly:
    """Natural interval extension of sum_alpha c_alpha prod_i X_i^alpha_i, terms in the
    certificate's order (sorted exponent vectors), coefficients enclosed outward: each term is
    ((c_lo, c_hi) * X_1^a_1) * X_2^a_2 ..., over the variables with a_i > 0 in order, and the
    terms are added in order, every operation rounded outward; the products of all terms are
    computed together (the same operations on a terms x boxes array)."""

    def __init__(self, poly):
        terms = sorted((tuple(int(v) for v in e), c) for e, c in poly.to_dict().items())
        self.exps = [e for e, _ in terms]
        self.clo = [float_down(Fraction(int(c.p), int(c.q))) for _, c in terms]
        self.chi = [float_up(Fraction(int(c.p), int(c.q))) for _, c in terms]
        E = np.array(self.exps, np.int64).reshape(len(terms), -1) if terms else np.zeros((0, 0), np.int64)
        # per variable: the rows of the terms with each exponent k > 0
        self.factors = [(i, [(k, np.flatnonzero(E[:, i] == k)) for k in np.unique(E[:, i]) if k])
                        for i in range(E.shape[1]) if E[:, i].any()]
        self.rows = [np.flatnonzero(E[:, i] > 0) for i, _ in self.factors]
        self.c = (np.array(self.clo)[:, None], np.array(self.chi)[:, None])

    def __call__(self, lo: np.ndarray, hi: np.ndarray, powers: Powers | None = None):
        pw = Powers(lo, hi) if powers is None else powers
        got = pw.values.get(id(self))
        if got is not None and got[0] is self:   # the entry holds self: its id is not reused
            return got[1]
        N, T = lo.shape[0], len(self.exps)
        tlo, thi = np.repeat(self.c[0], N, 1), np.repeat(self.c[1], N, 1)
        for (i, by_k), rows in zip(self.factors, self.rows):
            plo, phi = np.empty((T, N)), np.empty((T, N))
            for k, at in by_k:
                plo[at], phi[at] = pw.power(i, k)
            tlo[rows], thi[rows] = imul((tlo[rows], thi[rows]), (plo[rows], phi[rows]))
        acc = (np.zeros(N), np.zeros(N))
        for t in range(T):
            acc = iadd(acc, (tlo[t], thi[t]))
        pw.values[id(self)] = (self, acc)
        return acc
