"""The checker's leaf kernel (checker/kernel.py, arithmetic.imul): imul gives mpmath's mpi_mul
bit for bit; idot and FixedDot contain the exact range of a sum of interval products, lie inside
the term-by-term imul/iadd result, and agree with each other (random intervals with zeros,
points, huge and tiny exponents and infinities)."""

import random
from fractions import Fraction

import mpmath.libmp as libmp
import pytest
from mpmath.libmp import libmpi

from certsym.checker.arithmetic import frac, iadd, imul
from certsym.checker import kernel
from certsym.checker.kernel import FixedDot, _ints, idot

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
    checked = rounded_once = 0
    for _ in range(6000):
        init, pairs = _interval(rng), [(_interval(rng), _interval(rng)) for _ in range(rng.randint(1, 6))]
        got, fixed = idot(init, pairs), FixedDot.dense([[y] for _, y in pairs], [init])([x for x, _ in pairs])[0]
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
        # the exact sums rounded outward once, or (alignments beyond MAX_SHIFT) the term-by-term result
        once = (libmp.from_rational(lo.numerator, lo.denominator, 53, libmp.round_floor),
                libmp.from_rational(hi.numerator, hi.denominator, 53, libmp.round_ceiling))
        assert got in (once, term)
        rounded_once += got == once
        checked += 1
    assert checked > 3000 and rounded_once > 0.8 * checked
    assert idot((libmp.fzero,) * 2, []) == (libmp.fzero,) * 2
    assert frac(idot((libmp.fzero,) * 2, [((libmp.fone,) * 2, (libmp.from_int(-3),) * 2)])[0]) == Fraction(-3)



@pytest.mark.parametrize("n, m, density, narrow", [(6, 5, 0.7, False), (6, 12, 0.9, False), (3, 16, 1.0, False),
                                                   (4, 16, 1.0, True)])
def test_fixeddot_matrices_give_idots_values(n, m, density, narrow, monkeypatch):
    """One FixedDot (a sparse matrix with entries of every sign, some containing 0, and points)
    called on many boxes of every sign pattern: each column equals idot(b_j, its pairs). With
    8 columns or more (a dense layer) the columns are packed into one integer per end: the
    packed path is taken for most boxes (at digit widths up to hundreds of bits), and gives
    the column loop's values; with no room for packed columns (PACK_BITS 0), the loop."""
    rng = random.Random(5 + m)
    def finite():
        r = rng.random()
        if r < 0.1:
            return (libmp.fzero, libmp.fzero)
        if narrow:   # 30-bit dyadic numbers near 1: narrow digits (64 bits) with small boxes
            a, c = (libmp.from_man_exp(rng.randint(-2**30, 2**30), -29) for _ in range(2))
        else:
            a, c = (libmp.from_rational(rng.randint(-10**20, 10**20), rng.randint(1, 10**19), 53, libmp.round_nearest)
                    for _ in range(2))
        return (a, a) if r < 0.2 else (a, c) if libmp.mpf_le(a, c) else (c, a)
    cols = [[(i, finite()) for i in range(n) if rng.random() < density] for _ in range(m)]
    b = [finite() for _ in range(m)]
    F = FixedDot(cols, b)
    assert F.fixed is not None and any(libmp.mpf_sign(w[0]) < 0 < libmp.mpf_sign(w[1]) for col in cols for _, w in col)
    assert (F.rows is not None) == (m >= 8)
    pick = [[rng.choice([(libmp.from_int(-2), libmp.from_int(-1)), (libmp.from_int(1), libmp.from_int(3)),
                         (libmp.from_int(-1), libmp.from_int(2))]) for _ in range(n)] for _ in range(40)]
    packed, widths = 0, set()
    for k in range(1500):
        X = [finite() for _ in range(n)] if k % 2 else [x for x in pick[k % 40]]
        want = [idot(bj, [(X[i], w) for i, w in col]) for bj, col in zip(b, cols)]
        assert F(X) == want
        if F.rows is not None:
            v, Ex = _ints([e for x in X for e in x], 0)
            packed += kernel.rounded(*F._packed(v, Ex)) == want
            widths |= set(F.packs)
    if m >= 8:
        assert packed > 1400 and (min(widths) == 64 if narrow else len(widths) >= 2 and max(widths) >= 192)
        monkeypatch.setattr(kernel, "PACK_BITS", 0)
        for k in range(100):
            X = [finite() for _ in range(n)]
            v, Ex = _ints([e for x in X for e in x], 0)
            assert F._packed(v, Ex) is None
            assert F(X) == [idot(bj, [(X[i], w) for i, w in col]) for bj, col in zip(b, cols)]

def test_relu_is_max_with_zero_at_both_ends():
    from certsym.checker.arithmetic import relu
    rng = random.Random(3)
    for _ in range(5000):
        x = _interval(rng)
        want = tuple(e if libmp.mpf_sign(e) >= 0 else libmp.fzero for e in x)
        assert relu(x) == want, x
    assert relu((libmp.fnan, libmp.fnan)) == (libmp.fnan, libmp.fnan)
    assert relu((libmp.fninf, libmp.finf)) == (libmp.fzero, libmp.finf)


def test_isquare_is_mpi_square():
    from certsym.checker.arithmetic import isquare
    rng = random.Random(4)
    for _ in range(20000):
        x = _interval(rng, rng.choice([53, 54, 80]))
        assert isquare(x) == libmpi.mpi_square(x, 53), x
    for x in ((libmp.from_int(-3), libmp.from_int(3)), (libmp.from_int(-3), libmp.from_int(2)),
              (libmp.from_int(-2), libmp.from_int(3)), (libmp.fnan, libmp.fnan)):
        assert isquare(x) == libmpi.mpi_square(x, 53), x
