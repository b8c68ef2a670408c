"""Tests of certsym.poly.taylor: exactness for polynomials, tightness and (sampled) soundness of the
Taylor-model remainders, refusals at poles, and the control-affine split."""

import itertools
import random
from fractions import Fraction as F

import mpmath
import pytest
import sympy as sp

from certsym.errors import CertsymError
from certsym.poly.taylor import affine_in_control, polynomial_terms, taylor_model

x, y, z = sp.symbols("x y z")
theta, omega, d = sp.symbols("theta omega d")
x1, x2, x3, u = sp.symbols("x1 x2 x3 u")

B22 = (F(-11, 5), F(11, 5))  # [-2.2, 2.2]
PI_HALF_OUT = F(157080, 100000)  # > pi/2 = 1.5707963...


def check_sound(expr, states, box, P, rem, n=20_000, seed=0):
    """expr(x) - P(x) in [lo, hi] at n random points, all corners and the centre, at 50 digits."""
    lo, hi = rem
    rng = random.Random(seed)
    with mpmath.workdps(50):
        f = sp.lambdify(states, expr, modules="mpmath")
        p_expr = sum(sp.Rational(c.numerator, c.denominator) * sp.Mul(*[s**k for s, k in zip(states, e)])
                     for e, c in P.items())
        p = sp.lambdify(states, p_expr, modules="mpmath")
        mlo, mhi = mpmath.mpf(lo.numerator) / lo.denominator, mpmath.mpf(hi.numerator) / hi.denominator
        tol = mpmath.mpf(10) ** -40
        points = [list(c) for c in itertools.product(*box)]
        points.append([(a + b) / 2 for a, b in box])
        points += [[a + (b - a) * F(rng.randrange(10**9), 10**9) for a, b in box] for _ in range(n)]
        worst_lo, worst_hi = mpmath.inf, -mpmath.inf
        for pt in points:
            args = [mpmath.mpf(q.numerator) / q.denominator for q in pt]
            r = f(*args) - p(*args)
            assert mlo - tol <= r <= mhi + tol, (pt, r, lo, hi)
            worst_lo, worst_hi = min(worst_lo, r), max(worst_hi, r)
    return float(worst_lo), float(worst_hi)


def width(rem):
    return float(rem[1] - rem[0])


def degree_of(P):
    return max((sum(e) for e in P), default=0)


# --- polynomials ------------------------------------------------------------------------------


def test_polynomial_passthrough_is_exact():
    expr = 3 * x**2 * y - sp.Rational(1, 3) * y + 7 + x**6
    P, rem = taylor_model(expr, [x, y], [(F(-1), F(1)), (F(0), F(2))], degree=2)
    assert P == {(2, 1): F(3), (0, 1): F(-1, 3), (0, 0): F(7), (6, 0): F(1)}
    assert rem == (F(0), F(0))
    assert all(isinstance(c, F) for c in P.values())


def test_polynomial_terms():
    assert polynomial_terms(x * y - 2, [x, y]) == {(1, 1): F(1), (0, 0): F(-2)}
    assert polynomial_terms(sp.Integer(0), [x]) == {}
    assert polynomial_terms(sp.sin(x), [x]) is None
    assert polynomial_terms(sp.pi * x, [x]) is None
    assert polynomial_terms(1 / x, [x]) is None
    assert polynomial_terms(x * u, [x]) is None


# --- sin and cos on [-2.2, 2.2] ---------------------------------------------------------------

# Lagrange bounds 2.2^(d+1)/(d+1)! are 0.98, 0.16, 0.014; the models are at most that wide
# (half-width), in practice close to the true sup of |g - T|.
@pytest.mark.parametrize("func", [sp.sin, sp.cos])
@pytest.mark.parametrize("deg,limit", [(3, 0.98), (5, 0.16), (7, 0.014)])
def test_sin_cos_tight_and_sound(func, deg, limit):
    P, rem = taylor_model(func(x), [x], [B22], deg)
    assert degree_of(P) <= deg
    assert max(-rem[0], rem[1]) <= limit
    n = 20_000 if deg == 7 else 3_000
    wlo, whi = check_sound(func(x), [x], [B22], P, rem, n=n)
    # tight: the sampled extremes reach most of the interval
    assert whi - wlo >= 0.9 * width(rem)


def test_sin_coefficients_are_the_exact_taylor_coefficients():
    P, _ = taylor_model(sp.sin(x), [x], [B22], 5)
    assert P == {(1,): F(1), (3,): F(-1, 6), (5,): F(1, 120)}


# --- benchmark terms --------------------------------------------------------------------------


def test_pendulum_term():
    expr = 15 * sp.sin(theta)
    box = [(F(-9, 10), F(9, 10)), (F(-2), F(2))]
    P, rem = taylor_model(expr, [theta, omega], box, 3)
    assert P == {(1, 0): F(15), (3, 0): F(-5, 2)}
    assert rem[1] < 0.075 and rem[0] > -0.075  # true sup 15*(sin .9 - .9 + .9^3/6) = 0.0724
    check_sound(expr, [theta, omega], box, P, rem)


def test_dubins_term_with_pi_endpoints():
    box = [(F(-6), F(6)), (-PI_HALF_OUT, PI_HALF_OUT)]
    # true sup |sin t - T_deg(t)| on [-pi/2, pi/2]: 0.571, 0.0752, 0.00452
    for deg, half_width in ((2, 0.58), (3, 0.077), (5, 0.0046)):
        P, rem = taylor_model(sp.sin(theta), [d, theta], box, deg)
        assert degree_of(P) <= deg
        assert max(-rem[0], rem[1]) < half_width
        check_sound(sp.sin(theta), [d, theta], box, P, rem, n=5_000)


def test_product_cos_tan_small_box():
    expr = 300 * sp.cos(x1) * sp.tan(x3)
    box = [(F(-1, 5), F(1, 5))] * 3
    P, rem = taylor_model(expr, [x1, x2, x3], box, 4)
    assert degree_of(P) <= 4
    assert width(rem) < 0.1
    check_sound(expr, [x1, x2, x3], box, P, rem)


def test_bicycle_drift_on_reduced_box():
    expr = 30 * sp.sin(x1) + 300 * sp.cos(x1) * sp.tan(x3)
    box = [(F(-1), F(1)), (F(-1), F(1)), (F(-1, 2), F(1, 2))]
    P, rem = taylor_model(expr, [x1, x2, x3], box, 5)
    assert degree_of(P) <= 5
    check_sound(expr, [x1, x2, x3], box, P, rem, n=5_000)


def test_tan_with_pole_raises():
    with pytest.raises(CertsymError, match="pole"):
        taylor_model(sp.tan(x), [x], [B22], 3)
    with pytest.raises(CertsymError, match="pole"):
        taylor_model(sp.cos(x) / sp.cos(x) ** 2, [x], [(F(1), F(2))], 3)  # sec, pi/2 in [1, 2]
    with pytest.raises(CertsymError, match="pole"):
        taylor_model(15 * sp.cos(x1) / sp.cos(x3) ** 2, [x1, x2, x3], [B22] * 3, 2)


def test_tan_just_inside_pole_free_interval():
    box = [(F(-3, 2), F(3, 2))]  # 1.5 < pi/2
    P, rem = taylor_model(sp.tan(x), [x], box, 5)
    check_sound(sp.tan(x), [x], box, P, rem, n=3_000)


def test_sec_squared_on_unit_interval():
    expr = 1 / sp.cos(x) ** 2
    P, rem = taylor_model(expr, [x], [(F(-1), F(1))], 4)
    assert P == {(0,): F(1), (2,): F(1), (4,): F(2, 3)}
    assert rem[1] < 0.8  # true sup sec(1)^2 - 1 - 1 - 2/3 = 0.759
    check_sound(expr, [x], [(F(-1), F(1))], P, rem)


# --- other expressions: off-centre boxes, pi inside, powers ------------------------------------


def test_off_centre_box_and_pi_in_argument():
    expr = sp.exp(x) * sp.sin(y + sp.pi / 4) - sp.pi * x * y
    box = [(F(1, 2), F(3, 2)), (F(0), F(1))]
    P, rem = taylor_model(expr, [x, y], box, 4)
    assert degree_of(P) <= 4
    assert width(rem) < 0.05
    check_sound(expr, [x, y], box, P, rem, n=5_000)


def test_rational_and_negative_powers():
    expr = x / (1 + x**2) + sp.sqrt(2 + y) + sp.cos(x) ** 3
    box = [(F(-1), F(1)), (F(-1, 2), F(1))]
    P, rem = taylor_model(expr, [x, y], box, 5)
    check_sound(expr, [x, y], box, P, rem, n=5_000)
    with pytest.raises(CertsymError, match="pole"):
        taylor_model(1 / x, [x], [(F(-1), F(1))], 3)
    with pytest.raises(CertsymError, match="> 0"):
        taylor_model(sp.sqrt(x), [x], [(F(0), F(1))], 3)


def test_nested_composition():
    expr = sp.sin(sp.cos(x) * y)
    box = [(F(-1, 2), F(1, 2)), (F(-1, 2), F(1, 2))]
    P, rem = taylor_model(expr, [x, y], box, 5)
    check_sound(expr, [x, y], box, P, rem, n=5_000)


def test_low_degrees_respect_the_degree_bound():
    expr = sp.sin(x) + x**3 * y + y
    box = [(F(-1), F(1)), (F(1, 2), F(1))]
    for deg in (0, 1, 2):
        P, rem = taylor_model(expr, [x, y], box, deg)
        assert degree_of(P) <= deg
        check_sound(expr, [x, y], box, P, rem, n=1_000)


def test_refusals():
    with pytest.raises(CertsymError, match="not states"):
        taylor_model(sp.sin(x) * u, [x], [B22], 3)
    with pytest.raises(CertsymError, match="rational"):
        taylor_model(sp.Float("0.1") * sp.sin(x), [x], [B22], 3)
    with pytest.raises(CertsymError, match="unsupported"):
        taylor_model(sp.Abs(sp.sin(x)), [x], [B22], 3)
    for f in (sp.log(x + 3), sp.atan(x), sp.cot(x + 3)):   # not in a system file's vocabulary
        with pytest.raises(CertsymError, match="unsupported"):
            taylor_model(f, [x], [B22], 3)


# --- control-affine split ---------------------------------------------------------------------


def test_affine_in_control():
    expr = 15 * sp.cos(x1) / sp.cos(x3) ** 2 * u + 30 * sp.sin(x1)
    f0, f1 = affine_in_control(expr, u)
    assert sp.simplify(f0 - 30 * sp.sin(x1)) == 0
    assert sp.simplify(f1 - 15 * sp.cos(x1) / sp.cos(x3) ** 2) == 0
    assert not f0.has(u) and not f1.has(u)
    f0, f1 = affine_in_control(-u, u)
    assert f0 == 0 and f1 == -1
    with pytest.raises(CertsymError, match="affine"):
        affine_in_control(x1 + u**2, u)
    with pytest.raises(CertsymError, match="affine"):
        affine_in_control(sp.sin(u), u)


def _pendulum_drift_model(degree=5):
    from pathlib import Path
    from certsym.io.system import load_system
    s = load_system(Path(__file__).resolve().parents[1] / "examples" / "benchmarks" / "pendulum.toml")
    box = s.lie_bounding_box()
    expr = affine_in_control(s.dynamics[1], s.u)[0]
    terms, rem = taylor_model(expr, s.xs, box, degree)
    return s, box, expr, terms, rem


def test_generator_remainder_is_one_the_checker_proves():
    """build_models keeps a remainder that the checker's own test proves as it is."""
    from certsym.checker.models import verify_range
    from certsym.phase1.problem import provable_remainder
    from certsym.poly import polynomial as P
    s, box, expr, terms, rem = _pendulum_drift_model()
    assert rem[0] < 0 < rem[1]
    got = provable_remainder(expr, terms, rem, s, box, "test", 5)
    assert got == rem
    d = expr - P.to_sympy(P.from_terms(terms, s.n), s.xs)
    assert verify_range(d, s.xs, box, *got) is None


def test_remainder_the_checker_cannot_prove_is_widened_or_refused(monkeypatch):
    """With budgets too small for the checker to prove the true remainder, it is widened (a
    superset, which the checker then proves within those budgets) or, when widening is not
    allowed, refused with the reason."""
    from certsym.checker.models import verify_range
    from certsym.phase1 import problem
    from certsym.poly import polynomial as P
    s, box, expr, terms, rem = _pendulum_drift_model()
    d = expr - P.to_sympy(P.from_terms(terms, s.n), s.xs)
    assert verify_range(d, s.xs, box, *rem, budget=64) is not None       # too tight for 64 boxes
    monkeypatch.setattr(problem, "PRECHECK_BOXES", 64)
    got = problem.provable_remainder(expr, terms, rem, s, box, "test", 5)
    assert got[0] < rem[0] and rem[1] < got[1]
    assert verify_range(d, s.xs, box, *got, budget=64) is None
    monkeypatch.setattr(problem, "WIDENINGS", (1, 2))
    with pytest.raises(CertsymError, match="lower --taylor-degree"):
        problem.provable_remainder(expr, terms, rem, s, box, "test", 5)
