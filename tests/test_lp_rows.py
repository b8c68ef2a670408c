"""Row generation for the routes' LPs (routes/lp_rows.py) against HiGHS on the whole LP."""

import time

import numpy as np
import pytest
from scipy.optimize import linprog

from certsym.routes import lp_rows
from certsym.routes.lp_rows import linprog_rows


def margin_lp(n_rows: int, n_cols: int, seed: int):
    """max t s.t. A c >= t (rows of random features), c[0] = 1, |c| <= 10, t <= cap: the shape of
    the band LPs (variables [c, t], rows A_ub x <= 0)."""
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(n_rows, n_cols))
    F[:, 0] = np.abs(F[:, 0]) + 0.5          # feasible: c = e_0 has margin >= 0.5 ... before the cap
    A_ub = np.hstack([-F, np.ones((n_rows, 1))])
    c = np.r_[np.zeros(n_cols), -1.0]
    A_eq, b_eq = np.r_[1.0, np.zeros(n_cols)][None, :], [1.0]
    return c, A_ub, np.zeros(n_rows), A_eq, b_eq


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_row_generation_reaches_the_optimum_of_the_whole_lp(seed):
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(30_000, 12, seed)
    bounds = [(-10, 10)] * 12 + [(None, 100.0)]
    whole = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    rows = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds)
    assert whole.status == 0 and rows.status == 0
    assert rows.fun == pytest.approx(whole.fun, abs=1e-9)
    assert (A_ub @ rows.x - b_ub).max() <= lp_rows.VIOLATION      # every row, not only the subset's
    assert np.allclose(rows.x, whole.x, atol=1e-6)                 # a unique optimum: the same point


def test_row_generation_keeps_the_given_rows_and_reports_infeasibility():
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(20_000, 6, 3)
    bounds = [(-10, 10)] * 6 + [(None, 100.0)]
    # one row outside the random first subset that no c with c[0] = 1 can meet: -c_0 >= 0
    bad = np.zeros((1, 7))
    bad[0, 0] = 1.0
    A = np.vstack([A_ub, bad])
    b = np.r_[b_ub, -0.5]
    res = linprog_rows(c, A, b, A_eq=A_eq, b_eq=b_eq, bounds=bounds, keep=[len(A) - 1])
    assert res.status == 2                                         # infeasible, as the whole LP is
    assert linprog(c, A_ub=A, b_ub=b, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs").status == 2


def test_a_degenerate_optimum_falls_back_to_the_whole_lp(monkeypatch):
    """The margin at its cap: a face of optima; the stalled rounds end in one solve of every row."""
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(20_000, 6, 4)
    bounds = [(-10, 10)] * 6 + [(None, 0.01)]                      # the cap is far below the best margin
    calls = []
    real = lp_rows.linprog
    monkeypatch.setattr(lp_rows, "linprog", lambda *a, **k: calls.append(len(k["A_ub"])) or real(*a, **k))
    res = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds)
    assert res.status == 0 and res.fun == pytest.approx(-0.01)
    assert (A_ub @ res.x - b_ub).max() <= 1e-7
    assert len(calls) <= lp_rows.STALL_ROUNDS + 2                  # not MAX_ROUNDS subsets


def test_small_lps_are_solved_whole(monkeypatch):
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(500, 4, 5)
    calls = []
    real = lp_rows.linprog
    monkeypatch.setattr(lp_rows, "linprog", lambda *a, **k: calls.append(len(k["A_ub"])) or real(*a, **k))
    res = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=[(-10, 10)] * 4 + [(None, 100.0)])
    assert res.status == 0 and calls == [500]


def test_a_subset_stopped_at_its_time_limit_ends_the_solve(monkeypatch):
    """A subset's solve stopped by HiGHS's time limit (here 0 s, so the stop does not depend on
    the clock) is the answer, status 1, which the routes read as no B: not a solve of every row."""
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(20_000, 6, 6)
    calls = []
    real = lp_rows.linprog
    monkeypatch.setattr(lp_rows, "linprog", lambda *a, **k: calls.append(len(k["A_ub"])) or real(*a, **k))
    monkeypatch.setattr(lp_rows, "highs_options", lambda cap=None: {"time_limit": 0.0})
    res = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=[(-10, 10)] * 6 + [(None, 100.0)])
    assert res.status == 1 and calls == [lp_rows.FIRST_ROWS]


@pytest.mark.parametrize("how", ["cap", "deadline"])
def test_row_generation_stops_at_its_cap_and_at_the_runs_deadline(monkeypatch, how):
    """HiGHS gives each solve at least 1 s, so quick subsets could go on past the cap or the
    run's deadline; the loop checks them itself (here already passed: no solve, status 1)."""
    from certsym import deadline
    c, A_ub, b_ub, A_eq, b_eq = margin_lp(20_000, 6, 7)
    calls = []
    real = lp_rows.linprog
    monkeypatch.setattr(lp_rows, "linprog", lambda *a, **k: calls.append(len(k["A_ub"])) or real(*a, **k))
    bounds = [(-10, 10)] * 6 + [(None, 100.0)]
    if how == "cap":
        res = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, cap=0.0)
    else:
        with deadline.hard(time.time() - 1.0):
            res = linprog_rows(c, A_ub, b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds)
    assert res.status == 1 and res.x is None and calls == []
