"""Gaussian mass of weight boxes, rigorous lower bounds in arb (python-flint), and short
rationals below a bound for readable claims."""

from __future__ import annotations

import math
from fractions import Fraction

import flint

from certsym.poly import polynomial as P


def box_mass_lower(lo_vec, hi_vec, mu, sd) -> Fraction:
    """Rigorous lower bound of the Gaussian mass of one box (python-flint arb)."""
    total = flint.arb(1)
    sqrt2 = flint.arb(2).sqrt()
    for a, b, m, s in zip(lo_vec, hi_vec, mu, sd):
        za = (flint.arb(P.fmpq_of(a)) - flint.arb(P.fmpq_of(m))) / (flint.arb(P.fmpq_of(s)) * sqrt2)
        zb = (flint.arb(P.fmpq_of(b)) - flint.arb(P.fmpq_of(m))) / (flint.arb(P.fmpq_of(s)) * sqrt2)
        total *= (zb.erf() - za.erf()) / 2
    return _arb_to_fraction_down(total)


def _arb_to_fraction_down(x) -> Fraction:
    """The exact binary value of an arb lower endpoint (radius 0), as a Fraction."""
    m, e = x.lower().man_exp()
    return Fraction(int(m)) * (Fraction(2) ** int(e))


def radius_mass_lower(r: Fraction, k: int) -> Fraction:
    z = flint.arb(P.fmpq_of(r)) / flint.arb(2).sqrt()
    return _arb_to_fraction_down(z.erf() ** k)


def short_lower(q: Fraction, bits: int = 40) -> Fraction:
    """A rational <= q with about `bits` significant bits (a readable claim)."""
    if q <= 0:
        return Fraction(0)
    k = bits - (q.numerator.bit_length() - q.denominator.bit_length())
    return Fraction(math.floor(q * 2 ** k), 2 ** k) if k > 0 else Fraction(math.floor(q))
