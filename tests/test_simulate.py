"""The adversarial falsifier: weights varying in time inside W(r) = mu +- r sigma, an attacker
steering u(t) within the range of the network over W(r) at the current state."""

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from certsym.cli import main
from certsym.io.controller import BNN
from certsym.tools.simulate import (STRATEGIES, extremal_weights, find_adversarial_trajectory,
                              region_membership, simulate)
from certsym.io.system import load_system
from certsym.phase2.network_bounds import network_range, weight_box

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"


def _load(name):
    s = load_system(BENCH / f"{name}.toml")
    return s, BNN.load(s.weights_path, s.n)


def _certified_radius(name) -> float:
    box = json.loads((ROOT / "certificates" / f"{name}.json").read_text())["weights"]["boxes"][0]
    return float(Fraction(box["radius"] if "radius" in box else box["inner_radius"]))


@pytest.fixture(scope="module")
def lds():
    return _load("unstable_lds")


def test_attack_finds_violation_outside_the_certified_radius(lds):
    """r = 4.5: past the measured threshold (~3.7) the attack reaches X_u; the reported start
    lies in Theta and the reported point in X_u (tol 0) inside the domain."""
    s, bnn = lds
    hit = find_adversarial_trajectory(s, bnn, 4.5, np.random.default_rng(0), k=10)
    assert hit is not None
    x0, x_hit, strategy = hit
    assert strategy in STRATEGIES
    assert region_membership(s.initial, s.xs, tol=0)(x0).all()
    assert region_membership(s.unsafe[0], s.xs, tol=0)(x_hit).all()
    assert region_membership(s.domain, s.xs, tol=0)(x_hit).all()


@pytest.mark.slow   # the falsifier's long attack (testing, not proof)
def test_attack_finds_nothing_at_the_certified_radius(lds):
    """certificates/unstable_lds.json proves W(r_cert) safe (the cover contains the uniform box
    mu +- r_cert sigma): no attack may succeed there."""
    s, bnn = lds
    r = _certified_radius("unstable_lds")
    assert r > 2.0
    assert find_adversarial_trajectory(s, bnn, r, np.random.default_rng(0), k=10) is None


def test_range_ends_are_attained_by_vertices_of_W():
    """At a point the range over W is attained by weights in W (so the attacker's u is
    realizable by some w(t) in W): the extreme vertices reproduce network_range's ends."""
    for name in ("unstable_lds", "pendulum_all"):
        s, bnn = _load(name)
        W = weight_box(bnn, Fraction(3))
        X = np.random.default_rng(1).uniform(-1, 1, (30, s.n))
        lo, hi = network_range(bnn, W, X, X)
        assert np.all(hi - lo > 0.1)
        for end, ref in (("lo", lo), ("hi", hi)):
            got = np.array([bnn.forward(x[None], extremal_weights(bnn, W, x, end))[0] for x in X])
            assert np.allclose(got, ref, rtol=0, atol=1e-9)
        # and random weights of W stay inside the range
        w = bnn.mean_vector() + 3 * bnn.std_vector() * np.random.default_rng(2).uniform(
            -1, 1, (50, bnn.n_bayes))
        y = bnn.forward_batch_weights(X, w, outer=True)
        assert np.all(y >= lo - 1e-9) and np.all(y <= hi + 1e-9)


def test_extreme_vertex_is_extreme_everywhere_behind_a_fixed_relu_layer():
    """With the fixed layer [x, -x] in front (h0 >= 0), the vertex that minimizes u at one state
    minimizes it at every state when ties (units off at that state) go to the corner that is
    extreme wherever they are on. At r = 0.65 this vertex's closed loop leaves the safe box
    (float, t ~ 135), the one the first-index tie-break gave (u = 0.067 instead of the
    minimum -0.032 at (-0.8, -0.05)) never did within 300 time units."""
    s, bnn = _load("unstable_lds_all")
    W = weight_box(bnn, Fraction(65, 100))
    X = np.vstack([np.random.default_rng(3).uniform(-1.2, 1.2, (200, 2)), [[-0.8, -0.05]]])
    lo, hi = network_range(bnn, W, X, X)
    for end, ref in (("lo", lo), ("hi", hi)):
        prm = extremal_weights(bnn, W, np.array([-0.4, -0.4]), end, ties="everywhere")
        assert np.allclose(bnn.forward(X, prm), ref, rtol=0, atol=1e-9)
    # the first-corner tie-break (kept first in vertex_candidates, so that the committed
    # refutations are found again) is extreme at the start only
    first = extremal_weights(bnn, W, np.array([-0.4, -0.4]), "lo")
    assert bnn.forward(X[-1:], first)[0] > lo[-1] + 0.05


def test_lo_attack_replays_with_an_adaptive_integrator():
    """pendulum_all at the paper's r_S = 2.4: always u_lo(x) reaches X_u, and so does the same
    feedback integrated independently by simulate (solve_ivp)."""
    s, bnn = _load("pendulum_all")
    r = float(s.paper["r_S"])
    hit = find_adversarial_trajectory(s, bnn, r, np.random.default_rng(0), k=5, strategies=("lo",))
    assert hit is not None and hit[2] == "lo"
    W = weight_box(bnn, Fraction(r))
    _, X = simulate(s, lambda t, x: network_range(bnn, W, x[None], x[None])[0][0], hit[0], 2.0)
    assert region_membership(s.unsafe[0], s.xs, tol=0)(X).any()


def test_cli_radius(capsys):
    path = str(BENCH / "unstable_lds.toml")
    assert main(["falsify", path, "--radius", "12", "--samples", "5"]) == 1
    out = capsys.readouterr().out
    assert "an attacker drives the closed loop" in out
    assert "no certificate can prove W(12) safe" in out
    assert main(["falsify", path, "--radius", "nope"]) == 2
    assert main(["falsify", path, "--search"]) == 2


def test_chesi_4d_free_control_enters_the_unsafe_set_inside_the_domain():
    """docs/results/chesi_4d_free_control.json (README, chesi_4d): an open-loop control,
    piecewise constant, drives the system file's dynamics from a point of Theta into X_u while
    the state stays in Psi (found with RK4, step 0.001; replayed here by `simulate`'s adaptive
    integrator, steps of at most 0.001; float evidence). So no barrier that ignores the
    controller (grad B . (1, 1, 0, 0) = 0) exists for chesi_4d: it would prove this control safe."""
    data = json.loads((ROOT / "docs" / "results" / "chesi_4d_free_control.json").read_text())
    s = load_system(ROOT / data["system"])
    u, piece = data["u"], data["piece"]
    t_final = len(u) * piece
    t, X = simulate(s, lambda t, x: u[min(int(t / piece), len(u) - 1)], data["x0"], t_final,
                    n_points=round(t_final / data["rk4_step"]))
    assert region_membership(s.initial, s.xs, tol=0)(np.array(data["x0"]))[0]
    inside = region_membership(s.unsafe[0], s.xs, tol=0)(X)
    assert inside.any()
    first = int(np.argmax(inside))
    assert region_membership(s.domain, s.xs, tol=0)(X[:first + 1]).all()
    assert abs(t[first] - data["result"]["t"]) < 0.05
