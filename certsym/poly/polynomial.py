"""Polynomial representations: SymPy expressions at the edges, exact flint polynomials inside.

Expressions (SymPy) are for parsing and printing; exact arithmetic runs on python-flint
fmpq_mpoly (SymPy expand is orders of magnitude slower); numeric program building uses
float term dicts {exponent tuple: float}. Term dicts with Fraction values are the exchange
format between modules and the JSON encoding.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import combinations_with_replacement

import flint
import sympy as sp

from certsym.errors import CertsymError


def context(n: int):
    return flint.fmpq_mpoly_ctx.get(("x", n), "degrevlex")


def fmpq_of(q) -> flint.fmpq:
    q = Fraction(q)
    return flint.fmpq(q.numerator, q.denominator)


def fraction_of(c) -> Fraction:
    c = flint.fmpq(c)
    return Fraction(int(c.p), int(c.q))


def from_terms(terms: dict, n: int) -> flint.fmpq_mpoly:
    return context(n).from_dict({tuple(e): fmpq_of(c) for e, c in terms.items() if c != 0})


def to_terms(poly: flint.fmpq_mpoly) -> dict[tuple[int, ...], Fraction]:
    return {tuple(int(v) for v in e): fraction_of(c) for e, c in poly.to_dict().items()}


def from_sympy(expr: sp.Expr, xs: list[sp.Symbol], where: str = "expression") -> flint.fmpq_mpoly:
    """Exact polynomial of a SymPy expression with rational coefficients."""
    try:
        poly = sp.Poly(sp.expand(expr), *xs)
    except sp.PolynomialError:
        raise CertsymError(f"{where} is not a polynomial in {', '.join(map(str, xs))}") from None
    terms = {}
    for e, c in poly.terms():
        if not c.is_Rational:
            raise CertsymError(f"{where} has a non-rational coefficient {c}")
        terms[e] = Fraction(int(c.p), int(c.q))
    return from_terms(terms, len(xs))


def to_sympy(poly, xs: list[sp.Symbol]) -> sp.Expr:
    return sp.Add(*[sp.Rational(int(c.p), int(c.q)) * sp.Mul(*[x ** k for x, k in zip(xs, e)])
                    for e, c in poly.to_dict().items()])


def to_floats(poly) -> dict[tuple[int, ...], float]:
    return {tuple(int(v) for v in e): float(fraction_of(c)) for e, c in poly.to_dict().items()}


def monomials(n: int, degree: int) -> list[tuple[int, ...]]:
    """All exponent vectors of total degree <= degree, graded, deterministic."""
    out = [tuple([0] * n)]
    for d in range(1, degree + 1):
        for combo in combinations_with_replacement(range(n), d):
            e = [0] * n
            for i in combo:
                e[i] += 1
            out.append(tuple(e))
    return out


def even_ceil(d: int) -> int:
    return d + (d % 2)


def even_floor(d: int) -> int:
    return max(0, d - (d % 2))


def monomial(exponent, n: int):
    return context(n).from_dict({tuple(exponent): 1})


def total_degree(poly) -> int:
    return -1 if poly.is_zero() else int(poly.total_degree())


def affine_substitution(poly, center, scale):
    """poly(center + scale * y) exactly, as a polynomial in y."""
    n = len(center)
    ys = context(n).gens()
    if poly.is_zero():
        return poly
    return poly.compose(*[fmpq_of(c) + fmpq_of(s) * y for c, s, y in zip(center, scale, ys)])


def inverse_affine_substitution(poly, center, scale):
    """poly((x - center) / scale) exactly, as a polynomial in x."""
    n = len(center)
    xs = context(n).gens()
    if poly.is_zero():
        return poly
    return poly.compose(*[(x - fmpq_of(c)) / fmpq_of(s) for c, s, x in zip(center, scale, xs)])


def rational_str(c) -> str:
    """The exact string "p/q" (or "p") of a Fraction, fmpq, int or float (a float is the
    binary rational it stores)."""
    if isinstance(c, flint.fmpq):
        c = Fraction(int(c.p), int(c.q))
    c = Fraction(c)
    return str(c.numerator) if c.denominator == 1 else f"{c.numerator}/{c.denominator}"


def encode(poly) -> list:
    """JSON terms [[exponents], "p/q"], sorted for stable files."""
    return [[list(map(int, e)), rational_str(c)] for e, c in sorted(poly.to_dict().items())]


def decode(terms, n: int):
    return from_terms({tuple(e): Fraction(c) for e, c in terms}, n)
