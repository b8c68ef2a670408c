"""The polynomial abstraction p(x) of the mean network, fitted on sampled states.

Polynomials are term dicts ``{exponent tuple: Fraction}`` (exponents in state order, zero
coefficients omitted). A fit returns exact rational coefficients (dyadic, by default
multiples of 2**-24) and the maximum error |pi_mean(x) - p(x)| at the fitting states; that
sampled error is a report, not a bound: soundness comes from the later remainder analysis.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import linprog
from scipy.sparse import csr_matrix

from certsym.errors import CertsymError
from certsym.poly.polynomial import monomials as graded_monomials

Terms = dict[tuple[int, ...], Fraction]

DEFAULT_BITS = 24


# ---------------------------------------------------------------------- monomials
def monomials(n: int, degree: int) -> list[tuple[int, ...]]:
    """All exponent tuples in n variables of total degree <= degree, in graded order:
    by total degree, and within one degree lexicographically descending (x1 > x2 > ...),
    e.g. n=2, degree=2: (0,0), (1,0), (0,1), (2,0), (1,1), (0,2)."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise CertsymError(f"number of variables must be a positive integer, got {n!r}")
    if not isinstance(degree, (int, np.integer)) or degree < 0:
        raise CertsymError(f"degree must be a non-negative integer, got {degree!r}")
    return graded_monomials(int(n), int(degree))


def design_matrix(points: np.ndarray, monos: Sequence[tuple[int, ...]]) -> np.ndarray:
    """Phi[k, j] = prod_i points[k, i] ** monos[j][i], float64 (N, len(monos))."""
    x = np.asarray(points, dtype=np.float64)
    N, n = x.shape
    dmax = max((max(e) for e in monos if e), default=0)
    powers = np.ones((dmax + 1, N, n))
    for d in range(1, dmax + 1):
        powers[d] = powers[d - 1] * x
    Phi = np.ones((N, len(monos)))
    for j, e in enumerate(monos):
        for i, ei in enumerate(e):
            if ei:
                Phi[:, j] *= powers[ei, :, i]
    return Phi


def evaluate_terms(terms: Terms, x: np.ndarray) -> np.ndarray:
    """Float evaluation of a term dict at points x (N, n) -> (N,) (x (n,) -> (1,))."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise CertsymError(f"points have shape {x.shape}, expected (N, n)")
    if not terms:
        return np.zeros(x.shape[0])
    monos = list(terms)
    if any(len(e) != x.shape[1] for e in monos):
        raise CertsymError(f"polynomial exponents do not match the {x.shape[1]} columns of the points")
    coef = np.array([float(terms[e]) for e in monos])
    return design_matrix(x, monos) @ coef


def evaluate_terms_exact(terms: Terms, point: Sequence) -> Fraction:
    """Exact evaluation at one rational point (entries converted with ``Fraction``)."""
    pt = [Fraction(v) for v in point]
    total = Fraction(0)
    for e, c in terms.items():
        if len(e) != len(pt):
            raise CertsymError(f"polynomial exponent {e} does not match a point with {len(pt)} coordinates")
        m = Fraction(c)
        for xi, ei in zip(pt, e):
            if ei:
                m *= xi**ei
        total += m
    return total


def round_coefficient(c: float, bits: int | None = DEFAULT_BITS) -> Fraction:
    """Round a float to the nearest multiple of 2**-bits (``bits=None``: the exact float)."""
    if not np.isfinite(c):
        raise CertsymError(f"polynomial fit produced a non-finite coefficient {c}")
    if bits is None:
        return Fraction(float(c))
    return Fraction(int(round(float(c) * 2**bits)), 2**bits)


def coefficients_to_terms(monos: Sequence[tuple[int, ...]], coef: np.ndarray,
                          bits: int | None = DEFAULT_BITS) -> Terms:
    terms: Terms = {}
    for e, c in zip(monos, coef):
        q = round_coefficient(float(c), bits)
        if q != 0:
            terms[tuple(int(v) for v in e)] = q
    return terms


# ---------------------------------------------------------------------- fitting
def _prepare(bnn, points, degree):
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < 1:
        raise CertsymError(f"fitting points have shape {x.shape}, expected (N, n)")
    if not np.all(np.isfinite(x)):
        raise CertsymError("fitting points contain NaN or infinite values")
    monos = monomials(x.shape[1], degree)
    if x.shape[0] < len(monos):
        raise CertsymError(
            f"a degree-{degree} fit in {x.shape[1]} variables has {len(monos)} coefficients; "
            f"need at least that many points, got {x.shape[0]}"
        )
    y = np.asarray(bnn.forward(x), dtype=np.float64).reshape(-1)
    if y.shape[0] != x.shape[0] or not np.all(np.isfinite(y)):
        raise CertsymError("controller outputs at the fitting points are not a finite vector of length N")
    Phi = design_matrix(x, monos)
    scale = np.abs(Phi).max(axis=0)
    scale[scale == 0] = 1.0
    return x, y, monos, Phi, scale


def _max_error(terms: Terms, x: np.ndarray, y: np.ndarray) -> float:
    return float(np.max(np.abs(evaluate_terms(terms, x) - y)))


def fit_least_squares(bnn, points: np.ndarray, degree: int,
                      bits: int | None = DEFAULT_BITS) -> tuple[Terms, float]:
    """Least-squares polynomial fit of ``bnn.forward`` at ``points`` (N, n).

    Columns of the monomial design matrix are scaled to max-abs 1 for conditioning; the
    coefficients are rounded to multiples of 2**-bits. Returns (p_terms, max error at the
    points of the rounded p)."""
    x, y, monos, Phi, scale = _prepare(bnn, points, degree)
    c_scaled, *_ = np.linalg.lstsq(Phi / scale, y, rcond=None)
    terms = coefficients_to_terms(monos, c_scaled / scale, bits)
    return terms, _max_error(terms, x, y)


def fit_minimax(bnn, points: np.ndarray, degree: int,
                bits: int | None = DEFAULT_BITS) -> tuple[Terms, float]:
    """L-infinity polynomial fit over ``points`` by linear programming (HiGHS):
    minimize t subject to -t <= Phi c - y <= t. Returns (p_terms, max error of the rounded p)."""
    x, y, monos, Phi, scale = _prepare(bnn, points, degree)
    A = Phi / scale
    # normalize the targets too so HiGHS's absolute tolerances are relative to the data
    ys = float(np.max(np.abs(y))) or 1.0
    yn = y / ys
    N, m = A.shape
    ones = np.ones((N, 1))
    A_ub = np.block([[A, -ones], [-A, -ones]])
    b_ub = np.concatenate([yn, -yn])
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    bounds = [(None, None)] * m + [(0, None)]
    res = linprog(cost, A_ub=csr_matrix(A_ub), b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        raise CertsymError(f"minimax fit failed: HiGHS status {res.status} ({res.message})")
    coef = res.x[:m] * ys / scale
    terms = coefficients_to_terms(monos, coef, bits)
    return terms, _max_error(terms, x, y)


# ---------------------------------------------------------------------- sampling
def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _box_array(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 1:
        raise CertsymError(f"box must be a list of (lo, hi) pairs, got shape {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
        raise CertsymError("box bounds must be finite with lo <= hi")
    return b


def sample_box(rng, box, k: int) -> np.ndarray:
    """k uniform points in the box [(lo, hi), ...] -> (k, n) float64 (lo == hi pins a coordinate)."""
    b = _box_array(box)
    u = _rng(rng).random((int(k), b.shape[0]))
    return b[:, 0] + u * (b[:, 1] - b[:, 0])


def sample_ball(rng, center, radius: float, k: int) -> np.ndarray:
    """k uniform points in the closed Euclidean ball -> (k, n) float64."""
    c = np.asarray(center, dtype=np.float64).reshape(-1)
    r = float(radius)
    if not np.isfinite(r) or r < 0 or not np.all(np.isfinite(c)):
        raise CertsymError(f"ball needs a finite centre and a radius >= 0, got radius {radius}")
    g = _rng(rng)
    d = g.standard_normal((int(k), c.size))
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    norms[norms == 0] = 1.0
    rad = r * g.random((int(k), 1)) ** (1.0 / c.size)
    return c + d / norms * rad


def in_box(x: np.ndarray, box) -> np.ndarray:
    """Boolean mask of the rows of x (N, n) inside the closed box."""
    b = _box_array(box)
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    return np.all((x >= b[:, 0]) & (x <= b[:, 1]), axis=1)


# ---------------------------------------------------------------------- trajectories
def trajectory_states(
    dynamics_fn: Callable[[np.ndarray, float], np.ndarray],
    bnn,
    initial_sampler: Callable[[np.random.Generator, int], np.ndarray],
    domain_box,
    t_final: float,
    n_traj: int,
    rng,
    n_points: int = 50,
    rtol: float = 1e-6,
    atol: float = 1e-8,
) -> np.ndarray:
    """States of closed-loop trajectories dx/dt = f(x, pi_mean(x)) -> (M, n) float64.

    ``initial_sampler(rng, k)`` returns k initial states (k, n). Each trajectory is integrated
    with ``solve_ivp`` (RK45) on [0, t_final] and recorded at ``n_points`` equally spaced
    times; it stops when it leaves ``domain_box`` (terminal event) or the integrator fails
    (e.g. non-finite dynamics). Only recorded states inside the closed domain box are kept;
    initial states outside it are skipped."""
    g = _rng(rng)
    b = _box_array(domain_box)
    n = b.shape[0]
    if not (np.isfinite(t_final) and t_final > 0):
        raise CertsymError(f"t_final must be a positive number, got {t_final}")
    x0s = np.asarray(initial_sampler(g, int(n_traj)), dtype=np.float64)
    if x0s.ndim != 2 or x0s.shape[1] != n:
        raise CertsymError(f"initial sampler returned shape {x0s.shape}, expected ({n_traj}, {n})")
    lo, hi = b[:, 0], b[:, 1]

    def rhs(_t, x):
        u = float(bnn.forward(x[None, :])[0])
        return np.asarray(dynamics_fn(x, u), dtype=np.float64).reshape(n)

    def leave(_t, x):
        return float(np.min(np.minimum(x - lo, hi - x)))

    leave.terminal = True
    leave.direction = -1

    t_eval = np.linspace(0.0, float(t_final), int(n_points))
    chunks = []
    for x0 in x0s:
        if not in_box(x0, b)[0]:
            continue
        with np.errstate(all="ignore"):
            sol = solve_ivp(rhs, (0.0, float(t_final)), x0, t_eval=t_eval, events=leave,
                            rtol=rtol, atol=atol)
        ys = sol.y.T if sol.y.size else x0[None, :]
        ys = ys[np.all(np.isfinite(ys), axis=1)]
        chunks.append(ys[in_box(ys, b)] if len(ys) else ys)
    if not chunks:
        return np.zeros((0, n))
    return np.concatenate(chunks, axis=0)
