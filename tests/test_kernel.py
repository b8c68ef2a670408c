"""The checker's leaf kernel (checker/kernel.py, arithmetic.imul): imul gives mpmath's mpi_mul
bit for bit; idot and FixedDot contain the exact range of a sum of interval products, lie inside
the term-by-term imul/iadd result, and agree with each other (random intervals with zeros,
points, huge and tiny exponents and infinities)."""

import random
from fractions import Fraction

import mpmath.libmp as libmp
from mpmath.libmp import libmpi

from certsym.checker.arithmetic import frac, iadd, imul
from certsym.checker.kernel import FixedDot, idot

SPECIAL = (libmp.finf, libmp.fninf)


def _end(rng, prec):
    r = rng.random()
    if r < 0.1:
        return libmp.fzero
    if r < 0.13:
        return libmp.from_int(rng.randint(-9, 9))
    if r < 0.15:
        return libmp.from_man_exp(rng.randint(1, 99), rng.choice([-3000, 3000, -60]))
    if r < 0.17:
        return rng.choice(SPECIAL)
    return libmp.from_rational(rng.randint(-10**20, 10**20), rng.randint(1, 10**19), prec, libmp.round_nearest)


def _interval(rng, prec=53):
    a, b = _end(rng, prec), _end(rng, prec)
    return (a, b) if libmp.mpf_le(a, b) else (b, a)


def test_imul_is_mpi_mul():
    rng = random.Random(1)
    for _ in range(20000):
        x, y = _interval(rng, rng.choice([53, 54, 80])), _interval(rng)
        assert imul(x, y) == libmpi.mpi_mul(x, y, 53), (x, y)


def test_idot_and_fixeddot_enclose_and_are_tighter():
    rng = random.Random(2)
    checked = 0
    for _ in range(6000):
        init, pairs = _interval(rng), [(_interval(rng), _interval(rng)) for _ in range(rng.randint(1, 6))]
        got, fixed = idot(init, pairs), FixedDot([[y] for _, y in pairs], [init])([x for x, _ in pairs])[0]
        term = init
        for x, y in pairs:
            term = iadd(term, imul(x, y), 53)
        if any(e in SPECIAL for e in (*init, *(e for x, y in pairs for e in (*x, *y)))):
            assert got == term      # the term-by-term path
            continue
        lo = frac(init[0]) + sum(min(frac(a) * frac(b) for a in x for b in y) for x, y in pairs)
        hi = frac(init[1]) + sum(max(frac(a) * frac(b) for a in x for b in y) for x, y in pairs)
        assert frac(got[0]) <= lo and hi <= frac(got[1])
        assert frac(term[0]) <= frac(got[0]) and frac(got[1]) <= frac(term[1])
        assert fixed == got
        checked += 1
    assert checked > 3000
    assert idot((libmp.fzero,) * 2, []) == (libmp.fzero,) * 2
    assert frac(idot((libmp.fzero,) * 2, [((libmp.fone,) * 2, (libmp.from_int(-3),) * 2)])[0]) == Fraction(-3)
