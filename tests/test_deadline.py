"""The hard end of a run (certsym/deadline.py): under a deadline a step runs in a forked child
that is killed when the deadline passes; SOS solves there give the same values as in this
process; `generate --time-limit` stops a run stuck in an SOS solve with the reason."""

from __future__ import annotations

import os
import time
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

from certsym import deadline
from certsym import generator as G
from certsym.errors import NotCertified
from certsym.phase1 import sos_program

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"


def _fail():
    raise ValueError("from the child")


def _sleep_then(value, seconds=60.0):
    time.sleep(seconds)
    return value


def test_without_a_deadline_the_call_runs_here():
    assert deadline.current() is None
    assert deadline.bounded(os.getpid) == os.getpid()


def test_under_a_deadline_the_call_runs_in_a_child_and_errors_come_back():
    with deadline.hard(time.time() + 120):
        assert deadline.bounded(os.getpid) != os.getpid()
        assert deadline.bounded(np.arange, 4).tolist() == [0, 1, 2, 3]
        with pytest.raises(ValueError, match="from the child"):
            deadline.bounded(_fail)


def test_past_deadline_raises_without_calling():
    with deadline.hard(time.time() - 1):
        with pytest.raises(deadline.TimeLimitReached, match="before a step"):
            deadline.bounded(_fail)


def test_a_stuck_child_is_killed_at_the_deadline():
    t0 = time.time()
    with deadline.hard(t0 + 0.5):
        with pytest.raises(deadline.TimeLimitReached, match="during a step"):
            deadline.bounded(_sleep_then, 1)
    assert time.time() - t0 < 30          # the child sleeps for 60 s


def test_an_inner_deadline_never_extends_the_outer_one():
    with deadline.hard(100.0):
        with deadline.hard(200.0):
            assert deadline.current() == 100.0
        with deadline.hard(None):
            assert deadline.current() == 100.0
        with deadline.hard(50.0):
            assert deadline.current() == 50.0
    assert deadline.current() is None


def _sdp():
    X = cp.Variable((3, 3), symmetric=True)
    s = cp.Variable()
    C = np.array([[2.0, 1, 0], [1, 3, 1], [0, 1, 1]])
    return cp.Problem(cp.Maximize(cp.trace(C @ X) - s), [X >> 0, cp.trace(X) <= 1 + s, s >= 0, s <= 2]), X, s


def test_sos_solve_in_a_child_returns_the_same_values():
    pr, X, s = _sdp()
    assert sos_program.solve(pr, "test")
    here = (X.value.copy(), float(s.value), pr.status)
    pr2, X2, s2 = _sdp()
    with deadline.hard(time.time() + 120):
        assert sos_program.solve(pr2, "test")
    assert np.array_equal(here[0], X2.value) and here[1] == float(s2.value) and pr2.status == here[2]


def test_generate_stops_inside_a_stuck_sos_solve(monkeypatch):
    """The sos route's solves never return (stubbed to sleep): the run ends at its limit with
    the reason instead of hanging."""
    monkeypatch.setattr(sos_program, "_solve_here", lambda *a: _sleep_then(None, 600))
    system, bnn = G.load(BENCH / "unstable_lds.toml")
    t0 = time.time()
    with pytest.raises(NotCertified, match="time limit"):
        G.both(system, bnn, G.Options(route="sos", time_limit=8.0), log=lambda *a: None, started=t0)
    assert time.time() - t0 < 60


def test_highs_options_stop_an_lp_at_the_deadline_and_at_the_cap():
    assert deadline.highs_options() == {}
    assert deadline.highs_options(20.0) == {"time_limit": 20.0}
    with deadline.hard(time.time() + 1000):
        assert 990 < deadline.highs_options()["time_limit"] <= 1000
        assert deadline.highs_options(20.0) == {"time_limit": 20.0}
    with deadline.hard(time.time() - 5):          # past: the least limit, 1 s
        assert deadline.highs_options() == {"time_limit": 1.0}
        assert deadline.highs_options(20.0) == {"time_limit": 1.0}


def test_a_stopped_lp_is_no_barrier_for_the_network_route(monkeypatch):
    """NetworkBarrierLP.solve passes highs_options to HiGHS (through routes/lp_rows.py) and
    reads a solve stopped at its time limit as no B (here a limit of 0 s, so the stop does not
    depend on the clock)."""
    from certsym.routes import lp_rows
    from certsym.routes import network_route as NR
    system, bnn = G.load(BENCH / "unstable_lds.toml")
    lp = NR.NetworkBarrierLP(system, bnn, 2, NR.Samples(system, np.random.default_rng(0), 500))
    B, t = lp.solve(0.0, -1.0)
    assert B is not None and t > 0                    # the same LP, not stopped, has a B
    monkeypatch.setattr(lp_rows, "highs_options", lambda cap=None: {"time_limit": 0.0})
    assert lp.solve(0.0, -1.0) == (None, -np.inf)


def test_no_degree_of_the_homotopy_starts_after_its_budget(monkeypatch):
    """network_route.certify runs the band homotopy degree by degree; once the homotopy's budget
    has passed, the next degree does not start, whether or not the last one verified (a
    degree-10 stage of academic_3d once began after a failed degree 8, past --time-limit).
    The stub homotopy verifies nothing and sleeps past the 0.05-s budget: only degree 2 runs."""
    from certsym.routes import band_lp
    from certsym.routes import network_route as NR
    system, bnn = G.load(BENCH / "unstable_lds.toml")
    ran = []

    def homotopy(lp, *a, **k):
        ran.append(len(lp.basis))
        time.sleep(0.1)
        return []
    monkeypatch.setattr(band_lp, "homotopy", homotopy)
    x1, x2 = system.xs
    with pytest.raises(NotCertified, match="before the homotopy's time budget ran out"):
        NR.certify(system, bnn, deg_B=2, improve_budget=0.05, degrees=[2, 4],
                   seed_barrier=1 - x1 ** 2 - x2 ** 2, log=lambda *a: None)
    assert ran == [6]                                  # the degree-2 basis alone (6 monomials)
    ran.clear()
    with pytest.raises(NotCertified, match="found no B that the cover verifies for the mean network$"):
        NR.certify(system, bnn, deg_B=2, improve_budget=None, degrees=[2, 4],
                   seed_barrier=1 - x1 ** 2 - x2 ** 2, log=lambda *a: None)
    assert ran == [6, 15]                              # without a budget both degrees run
