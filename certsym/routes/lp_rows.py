"""The routes' linear programs, solved by row generation (untrusted search, performance only):
their tens of thousands of sampled rows (92,000 on pendulum_all) meet few columns (29 to 91
coefficients of B), so an optimum is fixed by at most that many rows. HiGHS solves the LP on a
subset of the rows, the rows the solution violates join the subset, and the loop ends when no
row is violated: an optimum of the subset that satisfies every row is an optimum of the whole
LP (the subset's LP is a relaxation of it). Infeasible on a subset is infeasible in all. On
pendulum_all's degree-6 band LPs: 0.8 s instead of 7.3 s, the same optimum (coefficients
within 2e-10)."""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import OptimizeResult, linprog

from certsym import deadline
from certsym.deadline import highs_options

FIRST_ROWS = 2000     # rows of the first subset (a fixed random choice: the same LP, the same rows)
ADDED_ROWS = 2000     # violated rows added per round at most, the most violated first
VIOLATION = 1e-9      # a row counts as violated beyond this (HiGHS's own feasibility tolerance is 1e-7)
MAX_ROUNDS = 60       # then the whole LP is solved at once
STALL_ROUNDS = 2      # rounds with the same optimum value: the whole LP at once
SMALL = 4 * FIRST_ROWS  # LPs with fewer rows are solved at once


def linprog_rows(c, A_ub, b_ub, A_eq=None, b_eq=None, bounds=None, keep=(), cap: float | None = None):
    """scipy's linprog(c, A_ub, b_ub, A_eq, b_eq, bounds, method="highs") by row generation.
    keep: indices of rows always in the subset. cap: seconds for the whole solve (HiGHS stops
    at the run's deadline too, deadline.highs_options). The result is linprog's, of the last
    subset (its x, with status 0, satisfies every row within VIOLATION) or of the whole LP
    (small, stalled, or past MAX_ROUNDS: HiGHS's own tolerance)."""
    A_ub, b_ub = np.asarray(A_ub, float), np.asarray(b_ub, float)
    n = len(A_ub)
    start = time.time()
    ends = [e for e in (deadline.current(), None if cap is None else start + cap) if e is not None]
    stop = min(ends) if ends else None

    def solve(rows):
        # each HiGHS solve gets at least 1 s (highs_options), so the loop itself stops at the cap
        # and the run's deadline: quick subsets would otherwise go on past them
        if stop is not None and time.time() >= stop:
            return OptimizeResult(status=1, x=None, fun=None, success=False,
                                  message="row generation stopped at its time limit")
        left = None if cap is None else max(cap - (time.time() - start), 1.0)
        return linprog(c, A_ub=A_ub if rows is None else A_ub[rows], b_ub=b_ub if rows is None else b_ub[rows],
                       A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs", options=highs_options(left))

    if n <= SMALL:
        return solve(None)
    rng = np.random.default_rng(0)
    active = np.zeros(n, bool)
    active[rng.choice(n, FIRST_ROWS, replace=False)] = True
    active[np.asarray(keep, np.int64)] = True
    last, stalled = None, 0
    for _ in range(MAX_ROUNDS):
        res = solve(np.flatnonzero(active))
        if res.status == 2:     # infeasible on a subset: infeasible
            return res
        if res.status != 0:     # a time limit (the whole LP would stop too), or unbounded on a subset
            return res if res.status == 1 else solve(None)
        viol = A_ub @ res.x - b_ub
        new = np.flatnonzero((viol > VIOLATION) & ~active)
        if not len(new):
            return res
        # a degenerate optimum (the margin at its cap: a face of optima) is slow to pin down by
        # rows, each subset's vertex violating others (pendulum_all: 60 rounds, 64 s, against
        # 15 s at once), and shows as an optimum value that no longer moves
        stalled = stalled + 1 if last is not None and abs(res.fun - last) <= 1e-12 * (1 + abs(last)) else 0
        if stalled >= STALL_ROUNDS:
            return solve(None)
        last = res.fun
        active[new[np.argsort(-viol[new], kind="stable")[:ADDED_ROWS]]] = True
    return solve(None)
