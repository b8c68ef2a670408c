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
    the same boxes). The powers come as one table over every variable and every k up to the
    largest asked for (table()): ipow's chains of products, each step rounded outward, are the
    same for every k, so the table's entries are ipow's floats. subset() carries the table and
    the values over to some of the boxes (each box's entries are its own)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo, self.hi, self.values = lo, hi, {}
        self.lo_k = self.hi_k = None       # (K + 1, N, n): the ranges of X_i^k, k = 0..K

    def power(self, i: int, k: int):
        if self.lo_k is None or k >= self.lo_k.shape[0]:
            self.table(k)
        return self.lo_k[k][:, i], self.hi_k[k][:, i]

    def table(self, K: int) -> None:
        """The power ranges for k = 0..K (at least), as ipow computes them, in one pass of
        array operations over all the variables."""
        K = max(K, 2 if self.lo_k is None else self.lo_k.shape[0])
        lo, hi = self.lo, self.hi
        alo, ahi = np.abs(lo), np.abs(hi)
        mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(alo, ahi))
        mx = np.maximum(alo, ahi)
        lo_k, hi_k = np.empty((K + 1,) + lo.shape), np.empty((K + 1,) + lo.shape)
        neg_lo, neg_hi, zero = lo < 0, hi < 0, mn == 0
        lo_k[0], hi_k[0] = 1.0, 1.0
        lo_k[1], hi_k[1] = np.where(neg_lo, -alo, alo), np.where(neg_hi, -ahi, ahi)   # ipow's, -0.0 as +0.0
        # ipow's chains: even k from mn (down) and mx (up); odd k from |lo| and |hi| both ways
        emn, emx, alo_u, alo_d, ahi_u, ahi_d = mn, mx, alo, alo, ahi, ahi
        for k in range(2, K + 1):
            emn, emx = down(emn * mn), up(emx * mx)
            alo_u, alo_d, ahi_u, ahi_d = up(alo_u * alo), down(alo_d * alo), up(ahi_u * ahi), down(ahi_d * ahi)
            if k % 2 == 0:
                lo_k[k], hi_k[k] = np.where(zero, 0.0, emn), emx
            else:
                lo_k[k] = np.where(neg_lo, -alo_u, alo_d)
                hi_k[k] = np.where(neg_hi, -ahi_d, ahi_u)
        self.lo_k, self.hi_k = lo_k, hi_k

    def subset(self, rows: np.ndarray) -> "Powers":
        """The boxes `rows` with their powers and values (the same floats)."""
        out = Powers(self.lo[rows], self.hi[rows])
        if self.lo_k is not None:
            out.lo_k, out.hi_k = self.lo_k[:, rows], self.hi_k[:, rows]
        out.values = {key: (q, (v[0][rows], v[1][rows])) for key, (q, v) in self.values.items()}
        return out


class IntervalPoly:
    """Natural interval extension of sum_alpha c_alpha prod_i X_i^alpha_i, terms in the
    certificate's order (sorted exponent vectors), coefficients enclosed outward: each term is
    (c_lo, c_hi) * ((X_1^a_1 * X_2^a_2) ...), over the variables with a_i > 0 in order, every
    operation rounded outward, and the terms summed with an error bound (PolyBatch). Values are
    kept on the Powers table of their boxes; PolyBatch computes several polynomials at once,
    with the same values."""

    def __init__(self, poly):
        terms = sorted((tuple(int(v) for v in e), c) for e, c in poly.to_dict().items())
        self.exps = [e for e, _ in terms]
        self.clo = [float_down(Fraction(int(c.p), int(c.q))) for _, c in terms]
        self.chi = [float_up(Fraction(int(c.p), int(c.q))) for _, c in terms]
        self.trivial = not any(any(e) for e in self.exps)   # 0 or a constant: no products
        self.alone = None

    def __call__(self, lo: np.ndarray, hi: np.ndarray, powers: Powers | None = None):
        pw = Powers(lo, hi) if powers is None else powers
        got = pw.values.get(id(self))
        if got is not None and got[0] is self:   # the entry holds self: its id is not reused
            return got[1]
        if self.alone is None:
            self.alone = PolyBatch([self])
        self.alone.fill(pw)
        return pw.values[id(self)][1]


class TermProducts:
    """imul((clo, chi), (m_lo, m_hi)) per term, with the term's monomial range (row term_mono
    of m_lo, m_hi; -1 is the constant monomial, the last row), the same floats with fewer
    operations: for clo >= 0 the product's ends are min(clo m_lo, chi m_lo) and
    max(clo m_hi, chi m_hi), for chi <= 0 the same with m_lo and m_hi swapped. Rounding to
    nearest is monotone (overflow to +-inf included), so the float products keep the order of
    the exact ones (for c >= 0, fl(c m_lo) <= fl(c m_hi)): these are the least and the greatest
    of imul's four products. (Where imul has a nan, from 0 * inf, these may be finite and are
    still sound.)
    A coefficient with clo < 0 < chi (float_down and float_up never give one) goes through imul."""

    def __init__(self, clo: np.ndarray, chi: np.ndarray, term_mono: np.ndarray, n_mono: int):
        self.clo, self.chi, self.term_mono = clo[:, None], chi[:, None], term_mono
        row = np.where(term_mono >= 0, term_mono, n_mono)
        pos = clo >= 0
        self.mixed = np.flatnonzero(~pos & (chi > 0))
        self.low_row = np.where(pos, row, row + n_mono + 1)     # rows of [m_lo; m_hi]
        self.high_row = np.where(pos, row + n_mono + 1, row)

    def __call__(self, mlo: np.ndarray, mhi: np.ndarray) -> tuple:
        M = np.concatenate([mlo, mhi])
        L, H = M[self.low_row], M[self.high_row]
        tlo = down(np.minimum(self.clo * L, self.chi * L))
        thi = up(np.maximum(self.clo * H, self.chi * H))
        if self.mixed.size:
            k = self.mixed
            tlo[k], thi[k] = imul((self.clo[k], self.chi[k]), (mlo[self.term_mono[k]], mhi[self.term_mono[k]]))
        return tlo, thi


class PolyBatch:
    """IntervalPolys computed together on one Powers table. Each distinct monomial's range once
    (the imul product of its power ranges, over the variables in order), each term the imul of
    its coefficient's interval with its monomial's range (so a polynomial's terms, and its value,
    do not depend on the others in the batch), and each polynomial's terms summed on its own
    rows: the float sum S (np.add.reduceat, row after row) is within g A of the exact sum,
    A >= sum |t| a float sum as well (so the exact sum of |t| is at most A / (1 - g)) and
    g = gamma_{T-1} = (T - 1) u / (1 - (T - 1) u), u = 2^-53 (Higham, Accuracy and Stability
    of Numerical Algorithms, 2nd ed., eq. (4.4)); the error is at most c A with
    c = 2 T u >= g / (1 - g) (T < 2^40), plus T eta for sums in the subnormal range, so
    S - up(c A + T eta) rounded down is a lower end (likewise above); a single term is its own
    sum; a box with an infinite or nan term gets the trivial end. A constant or zero
    polynomial is filled without products. One pass of array operations for all the
    polynomials instead of several per polynomial."""

    def __init__(self, polys: list):
        seen = {}
        for q in polys:
            seen.setdefault(id(q), q)
        self.polys = list(seen.values())
        self.full = [q for q in self.polys if not q.trivial]
        exps = [e for q in self.full for e in q.exps]
        self.count = np.array([len(q.exps) for q in self.full], np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.count)[:-1]]).astype(np.int64) if self.full else None
        monos = sorted({e for e in exps if any(e)})
        where = {m: k for k, m in enumerate(monos)}
        self.term_mono = np.array([where.get(e, -1) for e in exps], np.int64)   # -1: the constant term
        E = np.array(monos, np.int64).reshape(len(monos), -1) if monos else np.zeros((0, 0), np.int64)
        self.n_mono = len(monos)
        # per variable in order: the monomials with an exponent k > 0, and those it starts
        first = np.full(len(monos), -1)
        for i in range(E.shape[1]):
            first[(first < 0) & (E[:, i] > 0)] = i
        self.factors = [(i, [(k, np.flatnonzero(E[:, i] == k)) for k in np.unique(E[:, i]) if k],
                         np.flatnonzero((E[:, i] > 0) & (first == i)), np.flatnonzero((E[:, i] > 0) & (first != i)))
                        for i in range(E.shape[1]) if E[:, i].any()]
        self.c = (np.array([c for q in self.full for c in q.clo])[:, None],
                  np.array([c for q in self.full for c in q.chi])[:, None])
        self.terms = TermProducts(self.c[0][:, 0], self.c[1][:, 0], self.term_mono, self.n_mono)
        self.bound = (2.0 * self.count * 2.0 ** -53)[:, None]
        self.single = (self.count == 1)[:, None]
        self.kmax = int(E.max()) if E.size else 0
        self.missing = {}                   # the batches of some of the polynomials, by their positions

    def fill(self, pw: Powers) -> None:
        """Every polynomial's value on pw's boxes, into pw.values: those already there are kept,
        the others computed by the batch of them alone (their values do not depend on the
        batch)."""
        def have(q):
            got = pw.values.get(id(q))
            return got is not None and got[0] is q
        N = pw.lo.shape[0]
        for q in self.polys:
            if q.trivial and not have(q):
                pw.values[id(q)] = (q, (np.full(N, q.clo[0]), np.full(N, q.chi[0])) if q.exps
                                    else (np.zeros(N), np.zeros(N)))
        todo = tuple(j for j, q in enumerate(self.full) if not have(q))
        if not todo:
            return
        if len(todo) < len(self.full):
            part = self.missing.get(todo)
            if part is None:
                part = self.missing[todo] = PolyBatch([self.full[j] for j in todo])
            part.fill(pw)
            return
        if pw.lo_k is None or pw.lo_k.shape[0] <= self.kmax:
            pw.table(self.kmax)
        mlo, mhi = np.empty((self.n_mono + 1, N)), np.empty((self.n_mono + 1, N))
        mlo[-1], mhi[-1] = 1.0, 1.0          # the constant monomial (row -1): exactly 1
        for i, by_k, starts, more in self.factors:
            plo, phi = np.empty((self.n_mono, N)), np.empty((self.n_mono, N))
            for k, at in by_k:
                plo[at], phi[at] = pw.power(i, k)
            mlo[starts], mhi[starts] = plo[starts], phi[starts]
            if more.size:
                mlo[more], mhi[more] = imul((mlo[more], mhi[more]), (plo[more], phi[more]))
        tlo, thi = self.terms(mlo, mhi)
        ends = []
        with np.errstate(invalid="ignore", over="ignore"):
            for t, sign in ((tlo, -1.0), (thi, 1.0)):
                S = np.add.reduceat(t, self.starts, axis=0)
                A = np.add.reduceat(np.abs(t), self.starts, axis=0)
                E = up(up(A * self.bound) + self.count[:, None] * ETA)
                end = np.where(self.single, S, down(S - E) if sign < 0 else up(S + E))
                ends.append(np.where(np.isfinite(A) & np.isfinite(end), end, sign * INF))
        for j, q in enumerate(self.full):
            if not have(q):
                pw.values[id(q)] = (q, (ends[0][j], ends[1][j]))
