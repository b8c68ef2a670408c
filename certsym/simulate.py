"""Closed-loop simulation: falsification and testing, never verification.

A simulated trajectory that enters X_u is strong evidence that no certificate exists (it is
reported as such); trajectories that stay safe prove nothing.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from .system import Region, System


def dynamics_function(system: System):
    f = sp.lambdify([system.xs, system.u], system.dynamics, "numpy")
    return lambda x, u: np.array(f(list(x), u), dtype=float).reshape(-1)


def _piece_functions(region: Region, xs):
    out = []
    for ineqs, eqs in region.pieces(xs):
        out.append(([sp.lambdify([xs], g, "numpy") for g in ineqs],
                    [sp.lambdify([xs], h, "numpy") for h in eqs]))
    return out


def region_membership(region: Region, xs, tol: float = 1e-9):
    """A float test x in region (within tol), vectorized over points (N, n)."""
    pieces = _piece_functions(region, xs)

    def member(X):
        X = np.atleast_2d(X)
        hit = np.zeros(len(X), bool)
        for ineqs, eqs in pieces:
            ok = np.ones(len(X), bool)
            for g in ineqs:
                ok &= np.broadcast_to(np.asarray(g(list(X.T)), float), ok.shape) >= -tol
            for h in eqs:
                ok &= np.abs(np.broadcast_to(np.asarray(h(list(X.T)), float), ok.shape)) <= tol
            hit |= ok
        return hit
    return member


def sample_region(region: Region, rng, k: int) -> np.ndarray:
    box = np.array([[float(a), float(b)] for a, b in region.bounding_box()])
    X = rng.uniform(box[:, 0], box[:, 1], size=(k, len(box)))
    if region.kind == "ball":
        c = np.array([float(v) for v in region.center])
        d = rng.normal(size=(k, len(c)))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X = c + d * float(region.radius) * rng.uniform(size=(k, 1)) ** (1 / len(c))
    return X


def simulate(system: System, control, x0: np.ndarray, t_final: float, n_points: int = 400):
    """One trajectory with u = control(t, x); stops when it leaves the domain box."""
    f = dynamics_function(system)
    box = np.array([[float(a), float(b)] for a, b in system.domain.bounding_box()])

    def rhs(t, x):
        return f(x, float(control(t, x)))

    def leave(t, x):
        return float(np.min(np.minimum(x - box[:, 0], box[:, 1] - x))) + 1e-9
    leave.terminal = True
    sol = solve_ivp(rhs, (0.0, t_final), np.asarray(x0, float), events=leave, rtol=1e-7,
                    atol=1e-9, max_step=t_final / n_points, dense_output=False)
    return sol.t, sol.y.T


def _refined(X: np.ndarray, system: System) -> np.ndarray:
    """The samples plus, where an equality of an unsafe piece changes sign between two
    samples, the linearly interpolated crossing point (equalities are thin sets)."""
    extra = []
    for region in system.unsafe:
        for _, eqs in region.pieces(system.xs):
            for h in eqs:
                hv = np.broadcast_to(np.asarray(sp.lambdify([system.xs], h, "numpy")(list(X.T)),
                                                float), (len(X),))
                idx = np.nonzero(np.sign(hv[:-1]) * np.sign(hv[1:]) < 0)[0]
                for i in idx:
                    w = hv[i] / (hv[i] - hv[i + 1])
                    extra.append(X[i] + w * (X[i + 1] - X[i]))
    return np.vstack([X] + [np.array(extra)]) if extra else X


def find_unsafe_trajectory(system: System, control, rng, k: int = 200, t_final: float = 10.0):
    """First sampled start in Theta whose trajectory meets X_u (float evidence) or None."""
    unsafe = [region_membership(r, system.xs, tol=1e-6) for r in system.unsafe]
    for x0 in sample_region(system.initial, rng, k):
        _, X = simulate(system, control, x0, t_final)
        X = _refined(X, system)
        for member in unsafe:
            hit = member(X)
            if hit.any():
                return x0, X[int(np.argmax(hit))]
    return None
