from fractions import Fraction
from math import comb
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certsym.phase1.fit import (
    design_matrix,
    evaluate_terms,
    evaluate_terms_exact,
    fit_least_squares,
    fit_minimax,
    in_box,
    monomials,
    sample_ball,
    sample_box,
    trajectory_states,
)
from certsym.io.controller import BNN
from certsym.errors import CertsymError

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"


def test_monomials_graded_order():
    assert monomials(2, 2) == [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
    assert monomials(1, 3) == [(0,), (1,), (2,), (3,)]
    for n, d in [(3, 2), (4, 3), (7, 2)]:
        ms = monomials(n, d)
        assert len(ms) == len(set(ms)) == comb(n + d, d)
        degs = [sum(e) for e in ms]
        assert degs == sorted(degs)
    assert monomials(3, 0) == [(0, 0, 0)]
    with pytest.raises(CertsymError):
        monomials(0, 2)
    with pytest.raises(CertsymError):
        monomials(2, -1)


def test_evaluate_terms():
    terms = {(0, 0): Fraction(1, 2), (2, 1): Fraction(-3), (0, 3): Fraction(1, 4)}
    x = np.array([[1.0, 2.0], [-0.5, 3.0], [0.0, 0.0]])
    ref = 0.5 - 3 * x[:, 0] ** 2 * x[:, 1] + 0.25 * x[:, 1] ** 3
    np.testing.assert_allclose(evaluate_terms(terms, x), ref, rtol=0, atol=1e-14)
    assert evaluate_terms({}, x).tolist() == [0, 0, 0]
    assert evaluate_terms_exact(terms, [Fraction(1, 3), 2]) == Fraction(1, 2) - Fraction(2, 3) + 2
    with pytest.raises(CertsymError):
        evaluate_terms({(1,): Fraction(1)}, x)
    Phi = design_matrix(x, monomials(2, 2))
    assert Phi.shape == (3, 6) and Phi[1, 4] == -1.5


class FakeCubic:
    """A stand-in for the network: forward is a known cubic with dyadic coefficients."""

    terms = {
        (0, 0): Fraction(3, 4), (1, 0): Fraction(-1, 2), (0, 1): Fraction(5, 8),
        (2, 0): Fraction(1, 16), (1, 1): Fraction(-3, 2), (3, 0): Fraction(1, 4),
        (1, 2): Fraction(-7, 32), (0, 3): Fraction(2),
    }

    def forward(self, x):
        return evaluate_terms(self.terms, x)


def test_least_squares_recovers_known_cubic():
    rng = np.random.default_rng(3)
    pts = sample_box(rng, [(-2.0, 2.0), (-1.0, 3.0)], 400)
    p, err = fit_least_squares(FakeCubic(), pts, 3)
    assert err < 1e-6
    for e in monomials(2, 3):
        assert abs(float(p.get(e, 0) - FakeCubic.terms.get(e, 0))) < 1e-6
    assert all(isinstance(c, Fraction) and c.denominator <= 2**24 for c in p.values())
    pm, errm = fit_minimax(FakeCubic(), pts, 3)
    assert errm < 1e-6
    for e in monomials(2, 3):
        assert abs(float(pm.get(e, 0) - FakeCubic.terms.get(e, 0))) < 1e-6


@pytest.mark.parametrize("name, n, box", [
    ("oscillator", 2, [(-2.0, 2.0), (-2.0, 2.0)]),
    ("collision_avoidance_all", 3, [(-2.0, 2.0), (-2.0, 2.0), (-1.0, 5.0)]),
])
def test_minimax_not_worse_than_least_squares(name, n, box):
    bnn = BNN.load(BENCH / f"{name}.npz", n)
    pts = sample_box(np.random.default_rng(0), box, 1500)
    for deg in (1, 2):
        p_ls, e_ls = fit_least_squares(bnn, pts, deg)
        p_mm, e_mm = fit_minimax(bnn, pts, deg)
        assert e_mm <= e_ls + 1e-9
        # the reported error is that of the exact rational p at the points
        y = bnn.forward(pts)
        assert e_mm == pytest.approx(np.max(np.abs(evaluate_terms(p_mm, pts) - y)), abs=1e-12)
        k = 7
        exact = evaluate_terms_exact(p_ls, [Fraction(v) for v in pts[k]])
        assert abs(float(exact) - y[k]) <= e_ls + 1e-12
        assert set(p_ls) <= set(monomials(n, deg))


def test_fit_rejects_bad_input():
    pts = np.zeros((3, 2))
    with pytest.raises(CertsymError, match="at least"):
        fit_least_squares(FakeCubic(), pts, 3)
    with pytest.raises(CertsymError):
        fit_minimax(FakeCubic(), np.full((20, 2), np.nan), 1)
    with pytest.raises(CertsymError):
        fit_least_squares(FakeCubic(), np.zeros(5), 1)


def test_sample_box_and_ball():
    rng = np.random.default_rng(1)
    box = [(-0.51, -0.49), (0.49, 0.51), (2.0, 2.0)]
    s = sample_box(rng, box, 500)
    assert s.shape == (500, 3) and s.dtype == np.float64
    assert in_box(s, box).all() and np.all(s[:, 2] == 2.0)
    b = sample_ball(rng, [0.0, 1.0, 0.0, 0.0], 4.0, 2000)
    assert b.shape == (2000, 4)
    r = np.linalg.norm(b - [0.0, 1.0, 0.0, 0.0], axis=1)
    assert r.max() <= 4.0 and r.max() > 3.5
    # uniform in volume: P(r <= R/2) = 2^-4
    assert abs(np.mean(r <= 2.0) - 1 / 16) < 0.03
    with pytest.raises(CertsymError):
        sample_box(rng, [(1.0, 0.0)], 3)
    with pytest.raises(CertsymError):
        sample_ball(rng, [0.0], -1.0, 3)


def test_trajectory_states_oscillator():
    bnn = BNN.load(BENCH / "oscillator.npz", 2)
    x1, x2, u = sp.symbols("x1 x2 u")
    f = sp.lambdify((x1, x2, u), [x2, (1 - x1**2) * x2 - x1 + u], "numpy")

    def dyn(x, uu):
        return np.array(f(x[0], x[1], uu), dtype=float)

    domain = [(-2.0, 2.0), (-2.0, 2.0)]
    init = [(-0.51, -0.49), (0.49, 0.51)]
    rng = np.random.default_rng(0)
    X = trajectory_states(dyn, bnn, lambda g, k: sample_box(g, init, k), domain, 3.0, 5, rng,
                          n_points=40)
    assert X.ndim == 2 and X.shape[1] == 2 and len(X) > 5
    assert in_box(X, domain).all()
    # the states move away from the initial set
    assert not in_box(X, init).all()
    # a trajectory that leaves the domain stops there: x1' = 1 drives every state out
    X = trajectory_states(lambda x, uu: np.array([1.0, 0.0]), bnn,
                          lambda g, k: sample_box(g, [(0.0, 0.0), (0.0, 0.0)], k), domain, 10.0, 2,
                          rng, n_points=101)
    assert in_box(X, domain).all() and X[:, 0].max() <= 2.0 and len(X) == 2 * 21
