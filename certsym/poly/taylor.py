"""Rigorous Taylor models: non-polynomial dynamics as a polynomial plus a remainder interval.

The sum-of-squares programs only understand polynomials. A term such as ``sin(theta)`` or
``300*cos(x1)*tan(x3)`` therefore enters them as a Taylor model on the box B of interest::

    expr(x) = P(x) + r(x),   r(x) in [lo, hi]   for EVERY x in B,

with P a polynomial with rational coefficients of total degree <= ``degree``. Everything below
exists to make the claim "for every x" true, not just plausible. The sources of error, and why
each one is bounded rigorously:

1. Coordinates. Internally all polynomials are written in centred coordinates
   ``y_i = x_i - m_i`` (m = box midpoint), so the box is ``prod [-r_i, r_i]``. The range of one
   monomial ``y^e`` over that box is EXACTLY ``[0, r^e]`` (all exponents even) or
   ``[-r^e, r^e]`` (otherwise); a polynomial's range is enclosed by summing the exact monomial
   ranges times their coefficients (interval arithmetic in exact rationals: every operation is
   exact, so the enclosure contains the true range). The final P is converted back to the
   original coordinates by exact binomial expansion, which changes nothing.

2. Arithmetic on models (A = pA + [rA], B = pB + [rB]).
   Sum: polynomials add exactly, remainders add as intervals.
   Product: ``(pA + rA)(pB + rB) = pA*pB + pA*rB + pB*rA + rA*rB``. The exact product pA*pB is
   split into terms of degree <= ``degree`` (kept) and higher terms (dropped, their range over
   the box enclosed as in 1.); ``pA*rB`` is enclosed by range(pA) * [rB], etc. Integer powers
   are repeated products. Constants such as pi are models ``mid + [lo - mid, hi - mid]`` with
   ``[lo, hi]`` an arb enclosure.

3. Univariate functions g (sin, cos, tan, exp, the functions a system file may use, integer
   powers of them such as ``cos(x)**-2``, and rational powers ``u**q``, e.g. sqrt) applied to a
   model U.
   Let ``[a, b]`` enclose the range of U over the box (from 1. and U's remainder) and let c be a
   rational expansion point in ``[a, b]``. First the absence of singularities of g on
   ``[a, b]`` is DECIDED (the poles of tan and of negative powers of cos are the points
   ``(k + 1/2)*pi``, those of negative powers of sin and tan ``k*pi``; we compare the rational endpoints with arb enclosures of those points, raising
   precision until the comparison is certain; fractional powers need ``a > 0``,
   negative powers need ``0 not in [a, b]``). If a singularity is present we refuse with a
   CertsymError. Otherwise g is analytic on ``[a, b]`` and Taylor's theorem with the Lagrange
   remainder gives, for every t in ``[a, b]`` and any order D >= degree,

       g(t) = sum_{k<=D} g_k(c) (t-c)^k + g_{D+1}(xi) (t-c)^(D+1),   xi in [a, b],

   where ``g_k = g^(k)/k!``. python-flint's ``arb_series`` computes ball enclosures G_k of
   ``g_k(c)`` (at the exact point c) and, evaluated at a ball covering a piece of ``[a, b]``,
   ball enclosures of ``g_k(xi)`` valid for every xi in that piece (arb's inclusion principle);
   the hull over pieces encloses ``g_{D+1}([a, b])`` (we subdivide to limit overestimation).
   The polynomial part uses rational T_k close to the centres of G_k, so with
   ``J = [a - c, b - c]``

       g(t) - sum_{k<=degree} T_k (t-c)^k  in  sum_{k<=degree} (G_k - T_k) J^k
                                               + sum_{degree<k<=D} G_k J^k + H_{D+1} J^(D+1),

   a rigorous interval for every t. We evaluate it for several D and intersect (each one is
   rigorous, so their intersection is). One Lagrange term for all of ``[a, b]`` is pessimistic
   when ``[a, b]`` is wide or near a pole (sup |g_{D+1}| is then large), so we also bound the
   error function ``e(t) = g(t) - sum T_k (t-c)^k`` directly by subdivision: ``[a, b]`` is cut
   into pieces, and on a piece with centre m and half-width h Taylor's theorem for e at m gives
   ``e(t) in sum_{k<q} e_k(m) [-h, h]^k + e_q(piece) [-h, h]^q``, with arb enclosures of the
   coefficients of ``e(m + s)`` (at the point m and over the whole piece). The hull over the
   pieces covers ``[a, b]``; it is intersected with the bounds above. Substituting t = U(x):
   the polynomial ``sum T_k (U - c)^k`` is formed with the model arithmetic of 2., and the
   interval is added to its remainder.

4. Output. Coefficients of P are replaced by nearby short rationals; the exact change
   ``delta * x^e`` is enclosed over the box and added to the remainder. Finally the remainder
   endpoints are rounded outward (lo down, hi up) to short rationals.

Arb balls are converted to rationals exactly (their endpoints are dyadic numbers), so no
floating-point value ever enters a bound unaccounted for. One python-flint pitfall is guarded
against: series are silently truncated at ``ctx.cap`` terms (default 10), so the cap is raised
for the duration of a call and every series is checked to be known to the needed order.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from fractions import Fraction
from math import comb
from typing import Callable

import sympy
from flint import arb, arb_series, ctx, fmpq

from certsym.errors import CertsymError

TermDict = dict[tuple[int, ...], Fraction]

_PREC = 256  # arb working precision in bits; the balls are then ~1e-77 wide
_EXTRA_ORDERS = 4  # remainder also evaluated with orders degree+1 .. degree+1+_EXTRA_ORDERS
_SUBDIVISIONS = 16  # pieces of [a, b] on which the derivative enclosures are computed
_LOCAL_PIECES = 64  # pieces of [a, b] for the subdivision bound on g - (its Taylor polynomial)
_LOCAL_ORDER = 3  # order of the local Taylor forms on those pieces
_MAX_SPLIT_DEPTH = 12  # further bisection where arb cannot enclose a piece
_COEFF_REL_TOL = fmpq(1, 2**64)  # Taylor / output coefficients: short rationals this close
_REM_REL_TOL = fmpq(1, 2**40)  # outward rounding of the remainder endpoints ...
_REM_ABS_TOL = fmpq(1, 2**60)  # ... relative to its size, plus this absolute slack

_ZERO = fmpq(0)
_ONE = fmpq(1)

Interval = tuple[fmpq, fmpq]


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def polynomial_terms(expr: sympy.Expr, states: list[sympy.Symbol]) -> TermDict | None:
    """The term dict of ``expr`` if it is a polynomial in ``states`` with rational
    coefficients, else None (non-polynomial, other symbols, pi or floats in coefficients)."""
    expr = sympy.sympify(expr)
    if not states:
        return {(): Fraction(int(expr.p), int(expr.q))} if expr.is_Rational else None
    if expr.free_symbols - set(states) or expr.has(sympy.Float):
        return None
    try:
        poly = sympy.Poly(expr, *states)
    except sympy.PolynomialError:
        return None
    if not (poly.domain.is_ZZ or poly.domain.is_QQ):
        return None
    terms: TermDict = {}
    for exps, coeff in poly.terms():
        q = Fraction(int(coeff.numerator), int(coeff.denominator))
        if q:
            terms[tuple(int(e) for e in exps)] = q
    return terms


def affine_in_control(expr: sympy.Expr, control: sympy.Symbol) -> tuple[sympy.Expr, sympy.Expr]:
    """Split ``expr = f0 + f1*control`` (f0, f1 free of the control); refuse if not affine."""
    expr = sympy.sympify(expr)
    f1 = sympy.diff(expr, control)
    second = sympy.diff(f1, control)
    if second != 0 and sympy.simplify(second) != 0:
        raise CertsymError(f"dynamics {expr} are not affine in the control {control}")
    f0 = expr.subs(control, 0)
    f1 = sympy.simplify(f1) if f1.has(control) else f1
    if f0.has(control) or f1.has(control):
        raise CertsymError(f"dynamics {expr} are not affine in the control {control}")
    return f0, f1


def taylor_model(
    expr: sympy.Expr,
    states: list[sympy.Symbol],
    box: list[tuple[Fraction, Fraction]],
    degree: int,
) -> tuple[TermDict, tuple[Fraction, Fraction]]:
    """Return (P, (lo, hi)) with rational P of total degree <= degree such that
    expr(x) - P(x) lies in [lo, hi] for EVERY x in the box (rigorous).

    A polynomial with rational coefficients is returned exactly, whatever its degree, with
    remainder (0, 0).
    """
    expr = sympy.sympify(expr)
    states = list(states)
    if not isinstance(degree, int) or degree < 0:
        raise CertsymError(f"Taylor model degree must be a non-negative integer, got {degree!r}")
    if len(box) != len(states):
        raise CertsymError(f"box has {len(box)} intervals but there are {len(states)} states")
    qbox = []
    for s, (lo, hi) in zip(states, box):
        lo, hi = _to_fmpq(lo), _to_fmpq(hi)
        if lo > hi:
            raise CertsymError(f"empty box interval for {s}: [{lo}, {hi}]")
        qbox.append((lo, hi))
    extra = expr.free_symbols - set(states)
    if extra:
        names = ", ".join(sorted(str(s) for s in extra))
        raise CertsymError(f"expression {expr} contains symbols that are not states: {names}")

    terms = polynomial_terms(expr, states)
    if terms is not None:
        return terms, (Fraction(0), Fraction(0))

    with _arb_settings(degree + _EXTRA_ORDERS + _LOCAL_ORDER + 8):
        models = _Models(qbox, degree)
        tm = models.truncate(_Builder(models, states).build(expr))
    poly, rem = _uncentre(tm.poly, models.mids), tm.rem
    poly, rem = _shorten_coefficients(poly, rem, qbox)
    lo, hi = _round_outward(rem)
    return (
        {e: _to_fraction(c) for e, c in sorted(poly.items()) if c != 0},
        (_to_fraction(lo), _to_fraction(hi)),
    )


# ----------------------------------------------------------------------------------------------
# Exact rationals, intervals and arb conversions
# ----------------------------------------------------------------------------------------------


def _to_fmpq(x) -> fmpq:
    if isinstance(x, fmpq):
        return x
    if isinstance(x, (int, Fraction)):
        x = Fraction(x)
        return fmpq(x.numerator, x.denominator)
    if isinstance(x, sympy.Rational):
        return fmpq(int(x.p), int(x.q))
    raise CertsymError(f"box bounds must be exact rationals, got {x!r}")


def _to_fraction(q: fmpq) -> Fraction:
    return Fraction(int(q.p), int(q.q))


def _iadd(a: Interval, b: Interval) -> Interval:
    return (a[0] + b[0], a[1] + b[1])


def _imul(a: Interval, b: Interval) -> Interval:
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return (min(p), max(p))


def _iscale(c: fmpq, a: Interval) -> Interval:
    return (c * a[0], c * a[1]) if c >= 0 else (c * a[1], c * a[0])


def _ipow(a: Interval, n: int) -> Interval:
    """Exact range of t**n for t in a (n >= 0)."""
    if n == 0:
        return (_ONE, _ONE)
    lo, hi = a[0] ** n, a[1] ** n
    if n % 2 == 1 or a[0] >= 0:
        return (lo, hi)
    if a[1] <= 0:
        return (hi, lo)
    return (_ZERO, max(lo, hi))


def _iintersect(a: Interval, b: Interval) -> Interval:
    lo, hi = max(a[0], b[0]), min(a[1], b[1])
    assert lo <= hi, "two rigorous enclosures of the same quantity must overlap"
    return (lo, hi)


def _arf_value(x: arb) -> fmpq:
    """The exact value of an arb with zero radius (a dyadic number)."""
    man, exp = x.man_exp()
    man, exp = int(man), int(exp)
    return fmpq(man * 2**exp) if exp >= 0 else fmpq(man, 2 ** (-exp))


def _arb_interval(x: arb) -> Interval | None:
    """Exact rational endpoints of an arb ball, or None if the ball is not finite."""
    if not x.is_finite():
        return None
    lo, hi = x.lower(), x.upper()
    assert lo.rad() == 0 and hi.rad() == 0
    return (_arf_value(lo), _arf_value(hi))


def _coefficients(series: arb_series, n: int) -> list[arb]:
    """The first n coefficients of an arb series. Coefficients beyond its stored length are
    exact zeros only if the series is known to precision >= n (python-flint silently caps the
    series precision at ctx.cap, so this is checked, never assumed)."""
    if series.prec < n:
        raise AssertionError(f"arb series known to O(x^{series.prec}) only, need {n} terms")
    coeffs = list(series.coeffs()[:n])
    return coeffs + [arb(0)] * (n - len(coeffs))


@contextmanager
def _arb_settings(series_length: int):
    """Working precision _PREC and a series cap of at least series_length, restored after."""
    old_cap = ctx.cap
    ctx.cap = max(old_cap, series_length)
    try:
        with ctx.workprec(_PREC):
            yield
    finally:
        ctx.cap = old_cap


def _arb_covering(lo: fmpq, hi: fmpq) -> arb:
    """An arb ball containing every point of [lo, hi]: mid + half*[-1, 1] (arb's inclusion
    principle makes the sum contain every mid + half*s with |s| <= 1)."""
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    ball = arb(mid)
    return ball + arb(half) * arb(0, 1) if half else ball


def _simplest_between(lo: fmpq, hi: fmpq) -> fmpq:
    """The rational with the smallest denominator in [lo, hi] (continued fractions)."""
    if lo > hi:
        lo, hi = hi, lo
    if lo <= 0 <= hi:
        return _ZERO
    if hi < 0:
        return -_simplest_between(-hi, -lo)
    fl = fmpq(lo.floor())
    if fl == lo:
        return fl
    if fl + 1 <= hi:
        return fl + 1
    return fl + 1 / _simplest_between(1 / (hi - fl), 1 / (lo - fl))


def _short_rational_near(x: fmpq) -> fmpq:
    w = _COEFF_REL_TOL * max(_ONE, abs(x))
    return _simplest_between(x - w, x + w)


def _round_outward(rem: Interval) -> Interval:
    lo, hi = rem
    w = _REM_ABS_TOL + _REM_REL_TOL * max(abs(lo), abs(hi))
    return (_simplest_between(lo - w, lo), _simplest_between(hi, hi + w))


# ----------------------------------------------------------------------------------------------
# Polynomials in centred coordinates and Taylor-model arithmetic
# ----------------------------------------------------------------------------------------------

Poly = dict[tuple[int, ...], fmpq]


@dataclass
class _TM:
    poly: Poly  # centred coordinates y = x - mid
    rem: Interval  # expr - poly lies in rem for every y in the centred box


class _Models:
    """Taylor-model arithmetic of a fixed degree on a fixed box."""

    def __init__(self, box: list[Interval], degree: int):
        self.n = len(box)
        self.degree = degree
        self.mids = [(lo + hi) / 2 for lo, hi in box]
        self.rads = [(hi - lo) / 2 for lo, hi in box]
        self.zero_exp = (0,) * self.n

    # --- ranges ------------------------------------------------------------------------------

    def monomial_range(self, e: tuple[int, ...]) -> Interval:
        """Exact range of y^e over prod [-r_i, r_i]."""
        bound = _ONE
        for r, k in zip(self.rads, e):
            if k:
                bound *= r**k
        if all(k % 2 == 0 for k in e):
            return (_ZERO, bound) if any(e) else (_ONE, _ONE)
        return (-bound, bound)

    def poly_range(self, p: Poly) -> Interval:
        lo = hi = _ZERO
        for e, c in p.items():
            mlo, mhi = _iscale(c, self.monomial_range(e))
            lo, hi = lo + mlo, hi + mhi
        return (lo, hi)

    def range(self, a: _TM) -> Interval:
        return _iadd(self.poly_range(a.poly), a.rem)

    # --- constructors ------------------------------------------------------------------------

    def const(self, q: fmpq) -> _TM:
        return _TM({self.zero_exp: q} if q else {}, (_ZERO, _ZERO))

    def const_enclosure(self, ball: arb) -> _TM:
        lo, hi = _arb_interval(ball)
        mid = _short_rational_near((lo + hi) / 2)
        return _TM({self.zero_exp: mid} if mid else {}, (lo - mid, hi - mid))

    def var(self, i: int) -> _TM:
        e = tuple(1 if j == i else 0 for j in range(self.n))
        poly = {e: _ONE}
        if self.mids[i]:
            poly[self.zero_exp] = self.mids[i]
        return _TM(poly, (_ZERO, _ZERO))

    # --- arithmetic --------------------------------------------------------------------------

    def add(self, a: _TM, b: _TM) -> _TM:
        poly = dict(a.poly)
        for e, c in b.poly.items():
            s = poly.get(e, _ZERO) + c
            if s:
                poly[e] = s
            else:
                poly.pop(e, None)
        return _TM(poly, _iadd(a.rem, b.rem))

    def scale(self, c: fmpq, a: _TM) -> _TM:
        if not c:
            return self.const(_ZERO)
        return _TM({e: c * v for e, v in a.poly.items()}, _iscale(c, a.rem))

    def add_const(self, a: _TM, c: fmpq) -> _TM:
        return self.add(a, self.const(c))

    def mul(self, a: _TM, b: _TM) -> _TM:
        full: Poly = {}
        for e1, c1 in a.poly.items():
            for e2, c2 in b.poly.items():
                e = tuple(i + j for i, j in zip(e1, e2))
                full[e] = full.get(e, _ZERO) + c1 * c2
        kept: Poly = {}
        dropped: Poly = {}
        for e, c in full.items():
            if c:
                (kept if sum(e) <= self.degree else dropped)[e] = c
        rem = self.poly_range(dropped)
        if a.rem != (_ZERO, _ZERO):
            rem = _iadd(rem, _imul(self.poly_range(b.poly), a.rem))
        if b.rem != (_ZERO, _ZERO):
            rem = _iadd(rem, _imul(self.poly_range(a.poly), b.rem))
            rem = _iadd(rem, _imul(a.rem, b.rem))
        return _TM(kept, rem)

    def truncate(self, a: _TM) -> _TM:
        """Move terms of degree > self.degree (e.g. a bare state when degree is 0) into the
        remainder."""
        kept = {e: c for e, c in a.poly.items() if sum(e) <= self.degree}
        dropped = {e: c for e, c in a.poly.items() if sum(e) > self.degree}
        return _TM(kept, _iadd(a.rem, self.poly_range(dropped))) if dropped else a

    def pow(self, a: _TM, n: int) -> _TM:
        result, base = self.const(_ONE), a
        while n:
            if n & 1:
                result = self.mul(result, base)
            n >>= 1
            if n:
                base = self.mul(base, base)
        return result

    # --- composition with a univariate function ----------------------------------------------

    def compose(self, g: "_Univariate", u: _TM, what: str) -> _TM:
        """Model of g(u) (see section 3 of the module docstring)."""
        a, b = self.range(u)
        g.check(a, b, what)
        c0 = u.poly.get(self.zero_exp, _ZERO)
        if a == b:
            c = a
        elif a <= c0 <= b:  # short rational expansion point near u's centre value
            w = (b - a) / 2**20
            c = _simplest_between(max(a, c0 - w), min(b, c0 + w))
        else:
            c = _simplest_between((3 * a + b) / 4, (a + 3 * b) / 4)
        d = self.degree
        top = d + _EXTRA_ORDERS  # highest order of the point expansion
        at_c = g.series(arb(c), top + 1)
        if not all(x.is_finite() for x in at_c):
            raise CertsymError(f"could not enclose the Taylor coefficients of {what} at {float(c):.6g}")
        taylor = [_short_rational_near(_arf_value(x.mid())) for x in at_c[: d + 1]]
        over_i = _enclose_coefficients(g, a, b, top + 2, what)
        jpow = [_ipow((a - c, b - c), k) for k in range(top + 2)]

        # sum_{k<=d} (g_k(c) - T_k) (t-c)^k, then tails of increasing order; intersect.
        base = (_ZERO, _ZERO)
        for k in range(d + 1):
            base = _iadd(base, _imul(_arb_interval(at_c[k] - arb(taylor[k])), jpow[k]))
        best = None
        tail = base
        for order in range(d, top + 1):  # Taylor sum up to `order`, Lagrange term order+1
            if order > d:
                tail = _iadd(tail, _imul(_arb_interval(at_c[order]), jpow[order]))
            cand = _iadd(tail, _imul(over_i[order + 1], jpow[order + 1]))
            best = cand if best is None else _iintersect(best, cand)
        best = _iintersect(best, _local_error_bound(g, taylor, c, a, b, what))

        # sum_k T_k (u - c)^k with model arithmetic.
        v = self.add_const(u, -c)
        power = self.const(_ONE)
        result = self.const(taylor[0])
        for k in range(1, d + 1):
            power = self.mul(power, v)
            if taylor[k]:
                result = self.add(result, self.scale(taylor[k], power))
        return _TM(result.poly, _iadd(result.rem, best))


def _enclose_coefficients(g: "_Univariate", a: fmpq, b: fmpq, n: int, what: str) -> list[Interval]:
    """Rational intervals containing g_k(xi) for all xi in [a, b], k < n (hull over pieces)."""
    hull: list[Interval | None] = [None] * n

    def visit(lo: fmpq, hi: fmpq, depth: int) -> None:
        coeffs = g.series(_arb_covering(lo, hi), n)
        ivs = [_arb_interval(x) for x in coeffs]
        if any(iv is None for iv in ivs):
            if depth >= _MAX_SPLIT_DEPTH or lo == hi:
                raise CertsymError(
                    f"could not enclose the derivatives of {what} on [{float(lo):.6g}, {float(hi):.6g}]"
                )
            mid = (lo + hi) / 2
            visit(lo, mid, depth + 1)
            visit(mid, hi, depth + 1)
            return
        for k, iv in enumerate(ivs):
            hull[k] = iv if hull[k] is None else (min(hull[k][0], iv[0]), max(hull[k][1], iv[1]))

    pieces = 1 if a == b else _SUBDIVISIONS
    for j in range(pieces):
        visit(a + (b - a) * j / pieces, a + (b - a) * (j + 1) / pieces, 0)
    return hull  # type: ignore[return-value]


def _local_error_bound(g: "_Univariate", taylor: list[fmpq], c: fmpq, a: fmpq, b: fmpq, what: str) -> Interval:
    """Interval containing e(t) = g(t) - sum_k T_k (t-c)^k for every t in [a, b], by
    subdivision: on each piece [s0, s1] with centre m and half-width h, Taylor's theorem for e
    at m gives e(t) in sum_{k<q} e_k(m) [-h, h]^k + e_q([s0, s1]) [-h, h]^q, where e_k(x) are
    the series coefficients of e(x + s) in s, enclosed by arb at the point m and over the
    ball [s0, s1]. The hull over pieces covers [a, b]. The overestimation shrinks like h^q,
    so this bound is close to the true sup of |e|, unlike one Lagrange term for all of [a, b]."""
    q = _LOCAL_ORDER
    arb_c = arb(c)

    def error_series(x: arb, n: int) -> list[Interval | None]:
        g_ser = g.series_fn(arb_series([x, 1], prec=n))
        shift = arb_series([x - arb_c, 1], prec=n)
        t_ser = arb_series([arb(taylor[-1])], prec=n)
        for tk in reversed(taylor[:-1]):
            t_ser = t_ser * shift + arb(tk)
        return [_arb_interval(x) for x in _coefficients(g_ser - t_ser, n)]

    hull: Interval | None = None

    def visit(s0: fmpq, s1: fmpq, depth: int) -> None:
        nonlocal hull
        m, h = (s0 + s1) / 2, (s1 - s0) / 2
        at_m, over = error_series(arb(m), q), error_series(_arb_covering(s0, s1), q + 1)
        if any(iv is None for iv in at_m + over[q:]):
            if depth >= _MAX_SPLIT_DEPTH or s0 == s1:
                raise CertsymError(
                    f"could not enclose {what} on [{float(s0):.6g}, {float(s1):.6g}]"
                )
            visit(s0, m, depth + 1)
            visit(m, s1, depth + 1)
            return
        box = (-h, h)
        bound = _imul(over[q], _ipow(box, q))
        for k in range(q):
            bound = _iadd(bound, _imul(at_m[k], _ipow(box, k)))
        hull = bound if hull is None else (min(hull[0], bound[0]), max(hull[1], bound[1]))

    pieces = 1 if a == b else _LOCAL_PIECES
    for j in range(pieces):
        visit(a + (b - a) * j / pieces, a + (b - a) * (j + 1) / pieces, 0)
    return hull  # type: ignore[return-value]


# ----------------------------------------------------------------------------------------------
# Univariate functions and their singularities
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Univariate:
    """A univariate function: ``series(x, n)`` gives arb enclosures of g^(k)(x)/k!, k < n,
    valid for every point of the ball x. ``poles`` are offsets o such that g is singular at
    (k + o)*pi for every integer k; ``need_positive``: g needs argument > 0 (u**q);
    ``pole_at_zero``: g is singular at 0 (negative powers)."""

    series_fn: Callable[[arb_series], arb_series]
    poles: tuple[fmpq, ...] = ()
    need_positive: bool = False
    pole_at_zero: bool = False

    def series(self, x: arb, n: int) -> list[arb]:
        return _coefficients(self.series_fn(arb_series([x, 1], prec=n)), n)

    def check(self, a: fmpq, b: fmpq, what: str) -> None:
        where = f"[{float(a):.6g}, {float(b):.6g}]"
        if self.need_positive and a <= 0:
            raise CertsymError(f"{what} is undefined or not analytic on {where} (needs argument > 0)")
        if self.pole_at_zero and a <= 0 <= b:
            raise CertsymError(f"{what} is singular/unbounded on {where} (contains a pole at 0)")
        for offset in self.poles:
            k = _lattice_point_in(a, b, offset)
            if k is not None:
                raise CertsymError(
                    f"{what} is singular/unbounded on {where} (contains a pole at {_pi_multiple(k + offset)})"
                )


def _pi_multiple(q: fmpq) -> str:
    if q == 0:
        return "0"
    num, den = int(q.p), int(q.q)
    s = "pi" if abs(num) == 1 else f"{abs(num)}*pi"
    s = s if den == 1 else f"{s}/{den}"
    return s if num > 0 else "-" + s


def _lattice_point_in(a: fmpq, b: fmpq, offset: fmpq) -> int | None:
    """An integer k with a <= (k + offset)*pi <= b, or None; decided with certainty by raising
    the precision until ceil(a/pi - offset) and floor(b/pi - offset) are determined (the
    endpoints are rational, so (k + offset)*pi equals neither unless both are 0)."""
    prec = 64
    while prec <= 1 << 16:
        with ctx.workprec(prec):
            pi = arb.pi()
            lo_iv = _arb_interval(arb(a) / pi - arb(offset))
            hi_iv = _arb_interval(arb(b) / pi - arb(offset))
        kmin = (lo_iv[0].ceil(), lo_iv[1].ceil())
        kmax = (hi_iv[0].floor(), hi_iv[1].floor())
        if kmin[0] == kmin[1] and kmax[0] == kmax[1]:
            if kmin[0] <= kmax[0]:
                k = 0 if kmin[0] <= 0 <= kmax[0] else (kmin[0] if kmin[0] > 0 else kmax[0])
                return int(k)
            return None
        prec *= 2
    raise CertsymError(f"could not decide whether [{a}, {b}] contains a multiple of pi")


_HALF = fmpq(1, 2)
_FUNCTIONS: dict[type, _Univariate] = {
    sympy.sin: _Univariate(lambda s: s.sin()),
    sympy.cos: _Univariate(lambda s: s.cos()),
    sympy.tan: _Univariate(lambda s: s.tan(), poles=(_HALF,)),
    sympy.exp: _Univariate(lambda s: s.exp()),
}
# Poles of f and zeros of f, for the direct models of f(u)**n.
_POWERABLE: dict[type, tuple[tuple[fmpq, ...], tuple[fmpq, ...]]] = {
    sympy.sin: ((), (_ZERO,)),
    sympy.cos: ((), (_HALF,)),
    sympy.tan: ((_HALF,), (_ZERO,)),
    sympy.exp: ((), ()),
}


def _function_power(func: type, n: int) -> _Univariate:
    """t -> f(t)**n as ONE univariate function (tighter than products; e.g. cos(x)**-2)."""
    poles, zeros = _POWERABLE[func]
    method = func.__name__

    def series_fn(s: arb_series) -> arb_series:
        return getattr(s, method)() ** n

    return _Univariate(series_fn, poles=tuple(sorted(set(poles + (zeros if n < 0 else ())))))


def _power(q: fmpq) -> _Univariate:
    """t -> t**q (q a negative integer or a non-integer rational)."""
    if q.q == 1:
        n = int(q.p)
        return _Univariate(lambda s: s**n, pole_at_zero=True)
    return _Univariate(lambda s: s ** arb(q), need_positive=True)


# ----------------------------------------------------------------------------------------------
# From SymPy to Taylor models
# ----------------------------------------------------------------------------------------------


class _Builder:
    def __init__(self, models: _Models, states: list[sympy.Symbol]):
        self.m = models
        self.index = {s: i for i, s in enumerate(states)}
        self.memo: dict[sympy.Expr, _TM] = {}

    def build(self, expr: sympy.Expr) -> _TM:
        if expr not in self.memo:
            self.memo[expr] = self._build(expr)
        return self.memo[expr]

    def _build(self, expr: sympy.Expr) -> _TM:
        m = self.m
        if expr.is_Symbol:
            if expr not in self.index:
                raise CertsymError(f"symbol {expr} is not a state")
            return m.var(self.index[expr])
        if expr.is_Rational:
            return m.const(fmpq(int(expr.p), int(expr.q)))
        if expr.is_Float:
            raise CertsymError(f"floating-point constant {expr} in the dynamics; write exact rationals")
        if expr is sympy.pi:
            return m.const_enclosure(arb.pi())
        if expr is sympy.E:
            return m.const_enclosure(arb.const_e())
        if expr.is_Add:
            result = m.const(_ZERO)
            for arg in expr.args:
                result = m.add(result, self.build(arg))
            return result
        if expr.is_Mul:
            result = m.const(_ONE)
            for arg in expr.args:
                result = m.mul(result, self.build(arg))
            return result
        if expr.is_Pow:
            return self._pow(expr)
        if expr.func in _FUNCTIONS and len(expr.args) == 1:
            return m.compose(_FUNCTIONS[expr.func], self.build(expr.args[0]), str(expr))
        raise CertsymError(f"unsupported operation {expr.func.__name__} in {expr} (no Taylor model)")

    def _pow(self, expr: sympy.Expr) -> _TM:
        base, exp = expr.args
        if not exp.is_Rational:
            raise CertsymError(f"unsupported power {expr} (exponent must be a rational number)")
        if exp.is_Integer:
            n = int(exp)
            if base.func in _POWERABLE and len(base.args) == 1 and n != 1:
                return self.m.compose(_function_power(base.func, n), self.build(base.args[0]), str(expr))
            if n >= 0:
                return self.m.pow(self.build(base), n)
        return self.m.compose(_power(fmpq(int(exp.p), int(exp.q))), self.build(base), str(expr))


# ----------------------------------------------------------------------------------------------
# Output: original coordinates, short coefficients
# ----------------------------------------------------------------------------------------------


def _uncentre(poly: Poly, mids: list[fmpq]) -> Poly:
    """Q(y) -> P(x) = Q(x - mid), exactly (binomial expansion)."""
    if all(mu == 0 for mu in mids):
        return dict(poly)
    out: Poly = {}
    for e, c in poly.items():
        partial: Poly = {(): c}
        for k, mu in zip(e, mids):
            # (x - mu)^k = sum_j binom(k, j) x^j (-mu)^(k-j)
            factor = [(j, fmpq(comb(k, j)) * (-mu) ** (k - j)) for j in range(k + 1)]
            partial = {
                pe + (j,): pc * fc for pe, pc in partial.items() for j, fc in factor if fc != 0
            }
        for pe, pc in partial.items():
            out[pe] = out.get(pe, _ZERO) + pc
    return {e: c for e, c in out.items() if c}


def _shorten_coefficients(poly: Poly, rem: Interval, box: list[Interval]) -> tuple[Poly, Interval]:
    """Replace coefficients by short rationals; the exact change, enclosed over the box, goes
    into the remainder (expr - P' = (expr - P) + (P - P'))."""
    out: Poly = {}
    for e, c in poly.items():
        short = _short_rational_near(c)
        if short != c:
            rng = (_ONE, _ONE)
            for iv, k in zip(box, e):
                rng = _imul(rng, _ipow(iv, k))
            rem = _iadd(rem, _iscale(c - short, rng))
        if short:
            out[e] = short
    return out, rem
