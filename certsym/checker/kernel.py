"""The checker's leaf kernel (docs/CERTIFICATE.md, "Arithmetic"), performance only in how it
computes, not in what: interval dot products accumulated exactly and rounded outward once (idot,
FixedDot for fixed columns: the network's weights, the polynomials' coefficients), the mean-value
form, and polynomials compiled once and evaluated together (PolySet: each power and monomial a
leaf needs computed once per leaf and shared by all terms; exactly, as integers, on a leaf whose
ends are integers times one power of 2: Powers.exact). Every value contains the exact range;
idot and FixedDot lie inside the term-by-term imul/iadd result, the exact powers' values inside
the rounded powers' ones."""

import struct
from fractions import Fraction

import mpmath.libmp as libmp

from .arithmetic import CEIL, FLOOR, IV_PREC, ONE, ZERO, iadd, imul, ipow, isquare, isub, rat_interval

# Other performance-only choices are marked `kernel:` where they stand (network.py: the layers
# as FixedDot; cover.py: Hessian, empty products, order, the cheapest discharge first).

MAX_SHIFT = 2048  # idot: alignments beyond this many bits take the rounded path instead
# FixedDot packs its columns (_packed) when it has PACK_MIN_COLUMNS columns or more and
# PACK_MIN_ENTRIES entries per row on average (a dense layer: fewer make the loop faster); it keeps
# the packed columns of PACK_WIDTHS digit widths k at once, each at most PACK_BITS bits in all
PACK_MIN_COLUMNS, PACK_MIN_ENTRIES, PACK_WIDTHS, PACK_BITS = 8, 3, 2, 1 << 18
EXACT_MAX_EXP = 256  # ends_ints: a leaf whose ends need more fractional bits takes the mpf powers


def _rounded_dot(init: tuple, pairs: list) -> tuple:
    acc = init
    for x, y in pairs:
        acc = iadd(acc, imul(x, y), IV_PREC)
    return acc


def idot(init: tuple, pairs) -> tuple:
    """init + sum of x * y over the interval pairs, each end accumulated exactly and rounded
    outward once at IV_PREC bits (libmp.from_man_exp, floor and ceiling). The end points of each
    product are the ones imul picks (same case analysis, on the sign bits of finite raw mpf
    (sign, man, exp, bc)), multiplied exactly (man * man, exp + exp). So the result contains the
    exact range, and lies inside the term-by-term imul/iadd result (docs/CERTIFICATE.md,
    Arithmetic). Infinite or nan ends (bc < 0), or an alignment beyond MAX_SHIFT bits: the
    term-by-term result instead."""
    pairs = pairs if isinstance(pairs, list) else list(pairs)
    a, b = init
    if a[3] < 0 or b[3] < 0:
        return _rounded_dot(init, pairs)
    lm, le = (-a[1] if a[0] else a[1]), a[2]
    hm, he = (-b[1] if b[0] else b[1]), b[2]
    for (a, b), (c, d) in pairs:
        if a[3] < 0 or b[3] < 0 or c[3] < 0 or d[3] < 0:
            return _rounded_dot(init, pairs)
        if not a[0]:                         # 0 <= a <= b
            if not c[0]:
                p, q, r, t = a, c, b, d
            else:
                p, q, r, t = b, c, (b if not d[0] else a), d
        elif b[0] or not b[1]:               # a <= b <= 0
            if not c[0]:
                p, q, r, t = a, d, b, c
            else:
                p, q, r, t = (a if not d[0] else b), d, a, c
        elif not c[0]:                       # a < 0 < b, 0 <= c
            p, q, r, t = a, d, b, d
        elif d[0] or not d[1]:               # a < 0 < b, d <= 0
            p, q, r, t = b, c, a, c
        else:                                # both contain 0 inside: compare exact products
            p, q = (a, d) if libmp.mpf_le(libmp.mpf_mul(a, d), libmp.mpf_mul(b, c)) else (b, c)
            r, t = (b, d) if libmp.mpf_le(libmp.mpf_mul(a, c), libmp.mpf_mul(b, d)) else (a, c)
        # lower end += p * q and upper end += r * t exactly (m 2^f added to lm 2^le, aligned to
        # the smaller exponent; beyond MAX_SHIFT bits of alignment, the term-by-term result)
        m = p[1] * q[1]
        if m:
            f = p[2] + q[2]
            if p[0] != q[0]:
                m = -m
            if not lm:
                lm, le = m, f
            elif f >= le:
                if f - le > MAX_SHIFT:
                    return _rounded_dot(init, pairs)
                lm += m << (f - le)
            else:
                if le - f > MAX_SHIFT:
                    return _rounded_dot(init, pairs)
                lm, le = (lm << (le - f)) + m, f
        m = r[1] * t[1]
        if m:
            f = r[2] + t[2]
            if r[0] != t[0]:
                m = -m
            if not hm:
                hm, he = m, f
            elif f >= he:
                if f - he > MAX_SHIFT:
                    return _rounded_dot(init, pairs)
                hm += m << (f - he)
            else:
                if he - f > MAX_SHIFT:
                    return _rounded_dot(init, pairs)
                hm, he = (hm << (he - f)) + m, f
    return libmp.from_man_exp(lm, le, IV_PREC, FLOOR), libmp.from_man_exp(hm, he, IV_PREC, CEIL)


def _ints(ends: list, floor_exp: int | None = None):
    """The finite raw mpf ends as signed integers times 2^E, E = the least exponent (at most
    floor_exp); None if an end is infinite or nan or the exponents spread beyond MAX_SHIFT."""
    if min([x[3] for x in ends], default=0) < 0:
        return None
    exps = [x[2] for x in ends if x[1]]
    E = min(exps, default=0) if floor_exp is None else min(exps + [floor_exp])
    if exps and max(exps) - E > MAX_SHIFT:
        return None
    return [((-m if s else m) << (e - E) if m else 0) for s, m, e, _ in ends], E


def _digits(V: int, m: int, k: int) -> list:
    """The m signed digits d_j of V = sum_j (d_j + 2^(k-1)) 2^(k j), 0 <= d_j + 2^(k-1) < 2^k,
    k a multiple of 64: V's bytes read as unsigned little-endian integers of k/8 bytes each."""
    t, half = k // 64, 1 << (k - 1)
    raw = V.to_bytes(m * k // 8, "little")
    if t == 1:
        return [w - half for w in struct.unpack(f"<{m}Q", raw)]
    size = 8 * t      # bytes per digit: each read as one little-endian integer
    return [int.from_bytes(raw[j:j + size], "little") - half for j in range(0, m * size, size)]


def rounded(ends: list, e: int) -> list:
    """The intervals [lo_j, hi_j] 2^e of integer ends (lo_0, hi_0, lo_1, ...), each end rounded
    outward at IV_PREC bits."""
    return [(libmp.from_man_exp(a, e, IV_PREC, FLOOR), libmp.from_man_exp(b, e, IV_PREC, CEIL))
            for a, b in zip(ends[0::2], ends[1::2])]


class FixedDot:
    """z_j = b_j + sum of X_i w over the entries (i, w) of column j, for fixed interval columns
    (a sparse matrix: column j lists its rows i and entries w) and bias b: the entries and b as
    integers at one exponent (once), each X as integers at one exponent (once per call), every
    product exact with the end points imul picks (for x >= 0: lo = x'wl with x' = xl if wl >= 0
    else xh, hi = x''wh; for x <= 0 the mirror; for x containing 0, min(xl wh, xh wl) and
    max(xl wl, xh wh)), each end rounded outward once: the same value as idot(b_j, [(X_i, w)]),
    which it falls back to beyond MAX_SHIFT or for infinite ends."""

    def __init__(self, cols: list, b: list | None = None):
        self.cols, self.b = cols, b if b is not None else [ZERO] * len(cols)
        got = _ints([e for col in cols for _, w in col for e in w] + [e for x in self.b for e in x])
        self.fixed, self.rows = None, None
        if got is not None:
            v, self.E = got
            it = iter(v)
            entries = [[(i, next(it), next(it)) for i, _ in col] for col in cols]
            self.fixed = [(next(it), next(it), col) for col in entries]
            rows = {}
            for j, (_, _, col) in enumerate(self.fixed):
                for i, wl, wh in col:
                    rows.setdefault(i, []).append((j, wl, wh))
            if len(cols) >= PACK_MIN_COLUMNS and sum(map(len, cols)) >= PACK_MIN_ENTRIES * len(rows):
                # kernel: the entries by row, for the columns packed into one integer per end
                self.rows, self.packs = sorted(rows.items()), {}
                self.wbits = max([max(abs(wl), abs(wh)).bit_length() for col in entries for _, wl, wh in col], default=0)
                self.bbits = max([max(abs(bl), abs(bh)).bit_length() for bl, bh, _ in self.fixed])
                self.terms = max(len(col) for col in cols)

    @classmethod
    def dense(cls, M: list, b: list | None = None) -> "FixedDot":
        """The matrix M, rows i and columns j (every entry kept)."""
        return cls([[(i, row[j]) for i, row in enumerate(M)] for j in range(len(M[0]))], b)

    def __call__(self, X: list) -> list:
        got = self.exact(X)
        if got is None:
            return [idot(b, [(X[i], w) for i, w in col]) for b, col in zip(self.b, self.cols)]
        return rounded(*got)

    def exact(self, X: list) -> tuple | None:
        """(ends, e): the columns' exact ends lo_0, hi_0, lo_1, ... as integers times 2^e, not
        rounded; None for infinite ends or exponents spread beyond MAX_SHIFT."""
        got = None if self.fixed is None else _ints([e for x in X for e in x], 0)
        return None if got is None else self.exact_ints(*got)

    def exact_ints(self, v: list, Ex: int) -> tuple:
        """exact() of the inputs given as integer ends v (xl_0, xh_0, xl_1, ...) times 2^Ex."""
        if Ex > 0:
            v, Ex = [t << Ex for t in v], 0
        if self.rows is not None:
            out = self._packed(v, Ex)
            if out is not None:
                return out
        xs, shift, out = list(zip(v[0::2], v[1::2])), -Ex, []
        for blo, bhi, col in self.fixed:
            lo, hi = blo << shift, bhi << shift
            for i, wl, wh in col:
                xl, xh = xs[i]
                if xl >= 0:
                    lo += (xl if wl >= 0 else xh) * wl
                    hi += (xh if wh >= 0 else xl) * wh
                elif xh <= 0:
                    lo += (xl if wh >= 0 else xh) * wh
                    hi += (xh if wl >= 0 else xl) * wl
                else:
                    lo += min(xl * wh, xh * wl)
                    hi += max(xl * wl, xh * wh)
            out += (lo, hi)
        return out, self.E + Ex

    def _pack(self, k: int) -> tuple:
        """The columns packed at k bits per digit (docs/CERTIFICATE.md, Arithmetic, "packed
        columns"): per row i and case of X_i (>= 0; <= 0; containing 0 inside), the integers
        sum_j c_j 2^(k j) whose products with X_i's ends xl, xh sum to the lower and the upper
        end's terms of row i in every column j (the end points named in the class docstring),
        the entries where X_i contains 0 inside and w does too (then min/max, not linear) left
        apart; and the biases and the offset sum_j 2^(k j + k - 1) packed alike."""
        got = self.packs.get(k)
        if got is None:
            if len(self.packs) == PACK_WIDTHS:
                self.packs.clear()
            rows = []
            for i, entries in self.rows:
                pos, neg, mix, apart = [0] * 4, [0] * 4, [0] * 4, []   # (lo: of xl, of xh; hi: of xl, of xh)
                for j, wl, wh in entries:
                    s = k * j
                    pos[0 if wl >= 0 else 1] += wl << s   # x >= 0: lo = (xl if wl >= 0 else xh) wl
                    pos[3 if wh >= 0 else 2] += wh << s   #         hi = (xh if wh >= 0 else xl) wh
                    neg[0 if wh >= 0 else 1] += wh << s   # x <= 0: lo = (xl if wh >= 0 else xh) wh
                    neg[3 if wl >= 0 else 2] += wl << s   #         hi = (xh if wl >= 0 else xl) wl
                    if wl >= 0:                            # xl < 0 < xh: lo = xl wh, hi = xh wh
                        mix[0] += wh << s
                        mix[3] += wh << s
                    elif wh <= 0:                          #              lo = xh wl, hi = xl wl
                        mix[1] += wl << s
                        mix[2] += wl << s
                    else:                                  #              min(xl wh, xh wl), max(xl wl, xh wh)
                        apart.append((j, wl, wh))
                rows.append((i, pos, neg, mix, apart))
            m = len(self.fixed)
            got = self.packs[k] = (rows, sum(bl << (k * j) for j, (bl, _, _) in enumerate(self.fixed)),
                                   sum(bh << (k * j) for j, (_, bh, _) in enumerate(self.fixed)),
                                   sum(1 << (k * j + k - 1) for j in range(m)))
        return got

    def _packed(self, v: list, Ex: int) -> tuple | None:
        """exact_ints with the columns packed into one integer per end: every digit of the
        packed sums is a column's exact end (|digit| < 2^(k-1), k from the bit sizes), read
        back from its bytes; None (then the column loop) if k would pass PACK_BITS."""
        if not v:
            return None
        shift, m = -Ex, len(self.fixed)
        xbits = max(max(v), -min(v)).bit_length()
        k = max(self.bbits + shift, xbits + self.wbits) + (self.terms + 1).bit_length() + 1
        k = -(-k // 64) * 64
        if len(self.rows) * 12 * m * k > PACK_BITS:
            return None
        rows, blo, bhi, offset = self._pack(k)
        lo, hi, apart = blo << shift, bhi << shift, []
        for i, pos, neg, mix, odd in rows:
            xl, xh = v[2 * i], v[2 * i + 1]
            if xl >= 0:
                c = pos
            elif xh <= 0:
                c = neg
            else:
                c = mix
                if odd:
                    apart.append((xl, xh, odd))
            lo += xl * c[0] + xh * c[1]
            hi += xl * c[2] + xh * c[3]
        los, his = _digits(lo + offset, m, k), _digits(hi + offset, m, k)
        for xl, xh, odd in apart:
            for j, wl, wh in odd:
                los[j] += min(xl * wh, xh * wl)
                his[j] += max(xl * wl, xh * wh)
        out = [0] * (2 * m)
        out[0::2], out[1::2] = los, his
        return out, self.E + Ex


class Powers:
    """The power ranges X_i^k one leaf test needs (isquare, mpi_pow_int: outward rounded, even
    powers >= 0); kernel: or exactly, from the leaf's integer ends (exact(), table())."""

    def __init__(self):
        self.pairs, self.slot = [], {}

    def index(self, i: int, k: int) -> int:
        if (i, k) not in self.slot:
            self.slot[(i, k)] = len(self.pairs)
            self.pairs.append((i, k))
        return self.slot[(i, k)]

    def compute(self, X: list) -> list:
        return [X[i] if k == 1 else isquare(X[i]) if k == 2 else ipow(X[i], k, IV_PREC) for i, k in self.pairs]

    def exact(self, Xi: tuple) -> tuple:
        """(ranges, e): the exact range of every x_i^k as integer ends (lo, hi) times 2^(k e),
        from X's ends as integers v times 2^e (Xi = ends_ints(X)): x^k over [a, b] is [a^k, b^k]
        for odd k or a >= 0, [b^k, a^k] for even k and b <= 0, [0, max(-a, b)^k] for even k and
        a < 0 < b."""
        v, e = Xi
        out = []
        for i, k in self.pairs:
            a, b = v[2 * i], v[2 * i + 1]
            if k == 1:
                out.append((a, b))
            elif k & 1 or a >= 0:
                out.append((a ** k, b ** k))
            elif b <= 0:
                out.append((b ** k, a ** k))
            else:
                out.append((0, max(-a, b) ** k))
        return out, e

    def table(self, X: list, Xi: tuple | None) -> list | tuple:
        """The power ranges for PolySet: exact() when X's integer ends Xi are given, else compute()."""
        return self.compute(X) if Xi is None else self.exact(Xi)


def ends_ints(X: list) -> tuple | None:
    """kernel: X's ends xl_0, xh_0, xl_1, ... as integers v times 2^e, e <= 0 (one exponent for
    all), for Powers.exact and FixedDot.exact_ints; None (then the raw mpf ends are used) for
    infinite ends, exponents spread beyond MAX_SHIFT or e below -EXACT_MAX_EXP."""
    got = _ints([t for x in X for t in x], 0)
    return None if got is None or got[1] < -EXACT_MAX_EXP else got


def iv_poly(poly, powers: Powers) -> list:
    """Compile an exact fmpq_mpoly into [(coefficient interval, power slots)], terms sorted by
    exponent vector (the order of the certificate's POLY lists), zero coefficients dropped."""
    terms = sorted((tuple(int(e) for e in m), Fraction(int(c.p), int(c.q))) for m, c in poly.to_dict().items())
    return [(rat_interval(c), tuple(powers.index(i, k) for i, k in enumerate(m) if k)) for m, c in terms if c]


class PolySet:
    """Polynomials compiled by iv_poly over one Powers, evaluated together on a leaf: each
    distinct monomial's range once (the imul product of its power ranges; a single power as it
    is, the constant monomial [1, 1]), then every polynomial as the FixedDot of its coefficients
    with those ranges, idot(0, [(monomial, coefficient)]) over its terms. So each value contains
    the polynomial's exact range over the box. With inits (an interval per polynomial), the
    value of polynomial j is idot(inits[j], its terms): it contains inits[j] + the range. With
    powers (the Powers of the compiled polynomials), also from Powers.exact's table (exact())."""

    def __init__(self, polys: list, inits: list | None = None, powers: Powers | None = None):
        # kernel: a constant (or zero) polynomial's value is computed once, here: idot(init,
        # [([1, 1], c)]) over its terms is what the FixedDot gives it on every leaf
        self.count = len(polys)
        inits = inits or [ZERO] * len(polys)
        self.const = {j: idot(inits[j], [(ONE, c) for c, _ in terms]) for j, terms in enumerate(polys)
                      if all(not slots for _, slots in terms)}
        self.live = [j for j in range(len(polys)) if j not in self.const]
        self.monomials, where, cols = [], {}, []
        for j in self.live:
            col = []
            for c, slots in polys[j]:
                if slots not in where:
                    where[slots] = len(self.monomials)
                    self.monomials.append(slots)
                col.append((where[slots], c))
            cols.append(col)
        self.dot = FixedDot(cols, [inits[j] for j in self.live]) if cols else None
        if powers is not None:   # kernel: for exact(): each monomial's degree, lifted to the largest
            degree = [sum(powers.pairs[s][1] for s in slots) for slots in self.monomials]
            self.top = max(degree, default=0)
            self.lifts = [(slots, self.top - d) for slots, d in zip(self.monomials, degree)]

    def ranges(self, pw: list) -> list:
        out = []
        for slots in self.monomials:
            if not slots:
                out.append(ONE)
            else:
                t = pw[slots[0]]
                for s in slots[1:]:
                    t = imul(t, pw[s], IV_PREC)
                out.append(t)
        return out

    def exact(self, table: tuple) -> list:
        """The monomials' ranges exactly from the power table of Powers.exact (the interval
        product of their powers' integer ends, no rounding: [min, max] of the four end products),
        each at 2^(top e) (a monomial of degree d shifted left by (top - d)(-e) bits), then the
        FixedDot's exact sums rounded outward once."""
        pp, e = table
        vals = []
        for slots, lift in self.lifts:
            if not slots:
                lo = hi = 1
            else:
                lo, hi = pp[slots[0]]
                for s in slots[1:]:
                    c, d = pp[s]
                    if lo >= 0 and c >= 0:
                        lo, hi = lo * c, hi * d
                    else:
                        t = (lo * c, lo * d, hi * c, hi * d)
                        lo, hi = min(t), max(t)
            if lift and e:
                lo, hi = lo << (lift * -e), hi << (lift * -e)
            vals.append(lo)
            vals.append(hi)
        if self.dot.fixed is None:   # the coefficients have no common exponent: idot on the rounded ranges
            return self.dot(rounded(vals, self.top * e))
        return rounded(*self.dot.exact_ints(vals, self.top * e))

    def __call__(self, pw: list | tuple) -> list:
        """The values of the polynomials from the power ranges pw: Powers.compute's list, or
        (with powers given at construction) Powers.exact's table."""
        if not self.const:
            return self.exact(pw) if type(pw) is tuple else self.dot(self.ranges(pw))
        out = [None] * self.count
        if self.dot is not None:
            for j, v in zip(self.live, self.exact(pw) if type(pw) is tuple else self.dot(self.ranges(pw))):
                out[j] = v
        for j, v in self.const.items():
            out[j] = v
        return out


def mean_value_form(fc: tuple, G: list, X: list, C: list) -> tuple:
    """fc + sum_k G_k (X_k - C_k): with fc enclosing f(c) and G_k enclosing df/dx_k on X (or
    its Clarke generalized gradient), this encloses f on X (docs/CERTIFICATE.md, proof A)."""
    return idot(fc, [(g, isub(x, c, IV_PREC)) for g, x, c in zip(G, X, C)])
