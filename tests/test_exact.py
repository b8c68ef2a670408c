"""Exact rounding, projection and PSD: hand-made cases with known answers."""

from fractions import Fraction

import flint
import numpy as np
import pytest

from certsym.phase1 import exact as X
from certsym.poly import polynomial as P


def q(v):
    return flint.fmpq(Fraction(v).numerator, Fraction(v).denominator)


@pytest.mark.parametrize("M,psd", [
    ([[1, 1], [1, 1]], True),            # PSD, singular
    ([[0, 0], [0, 1]], True),            # zero pivot with zero row
    ([[1, 2], [2, 1]], False),
    ([[0, 1], [1, 1]], False),           # zero pivot with nonzero row
    ([[2, -1, 0], [-1, 2, -1], [0, -1, 2]], True),
    ([[1, 0], [0, -Fraction(1, 10**30)]], False),
    ([[4, 2, 2], [2, 1, 1], [2, 1, 1]], True),  # rank one
])
def test_is_psd(M, psd):
    assert X.is_psd([[q(v) for v in row] for row in M]) is psd


def test_psd_random_gram_and_perturbation():
    rng = np.random.default_rng(1)
    L = rng.integers(-5, 5, size=(8, 5))
    G = L @ L.T                                   # PSD of rank 5
    Q = [[q(int(v)) for v in row] for row in G]
    assert X.is_psd(Q)
    Q[7][7] -= 1                                  # now some direction is negative? check by float
    expect = np.linalg.eigvalsh(G - np.diag([0] * 7 + [1]))[0] >= -1e-12
    assert X.is_psd(Q) is bool(expect)


def test_projection_hits_the_identity_exactly():
    n = 2
    basis = P.monomials(n, 2)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(len(basis), len(basis)))
    Qf = A @ A.T + np.eye(len(basis))
    Q = X.round_matrix(Qf, 20)
    target = X.gram_poly(basis, Q, n) + P.context(n).from_dict({(1, 1): q("1/3"), (0, 0): q(1)})
    Qp = X.project_gram(basis, Q, target)
    assert X.gram_poly(basis, Qp, n) == target
    assert X.is_psd(Qp)
    # a residual outside the span of z z^T cannot be projected
    assert X.project_gram(basis, Q, P.context(n).from_dict({(5, 0): q(1)})) is None


def test_congruence_maps_identity_between_coordinates():
    n = 2
    basis = P.monomials(n, 2)
    rng = np.random.default_rng(2)
    A = rng.normal(size=(len(basis), len(basis)))
    Q = X.round_matrix(A @ A.T, 16)
    center, scale = [Fraction(1, 2), Fraction(-3)], [Fraction(5, 4), Fraction(2)]
    s_y = X.gram_poly(basis, Q, n)
    Qx = X.congruence(X.basis_change(basis, center, scale, n), Q)
    assert X.gram_poly(basis, Qx, n) == P.inverse_affine_substitution(s_y, center, scale)
    assert X.is_psd(Qx)


def test_round_dyadic_is_exact_dyadic():
    v = X.round_dyadic(0.1, 10)
    assert v == flint.fmpq(102, 1024)
