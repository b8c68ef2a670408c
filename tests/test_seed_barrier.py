"""`certsym generate --seed-barrier EXPR`: the network route's homotopy starts from a given B
(unstable_lds_all's gate, README), Theta's boundary is sampled densely, a bad seed stops the
run at load, and `certsym bench` passes a benchmark's own options from bench_options.json."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certsym import api, checker, generator
from certsym.errors import CertsymError
from certsym.io.system import load_system
from certsym.routes import network_route as NR
from certsym.tools import bench

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"
ULDS_SEED = "1 - ((x1 - 0.2)/0.64)**4 - (x2/0.75)**4"


def test_seed_in_y_is_the_seed_in_scaled_coordinates():
    """The LP's coefficients of the seed, mapped back to x by the route's own barrier_in_x,
    give the seed's values (up to the 30-bit dyadic rounding of the coefficients)."""
    s = load_system(BENCH / "unstable_lds_all.toml")
    expr = generator.seed_barrier(s, generator.Options(seed_barrier=ULDS_SEED))
    B_y = NR.seed_in_y(s, expr, 4)
    center, scale = NR.scaling(s)
    _, B_x = NR.barrier_in_x(B_y, center, scale, s.n)
    f = sp.lambdify(s.xs, expr, "numpy")
    g = sp.lambdify(s.xs, NR.P.to_sympy(B_x, s.xs), "numpy")
    X = np.random.default_rng(0).uniform(-1.2, 1.2, size=(200, 2))
    assert np.allclose(g(X[:, 0], X[:, 1]), f(X[:, 0], X[:, 1]), atol=1e-7)
    assert not np.allclose(g(X[:, 0], X[:, 1]), f(X[:, 0], X[:, 1]) + 1e-4, atol=1e-7)
    with pytest.raises(CertsymError, match="degree"):
        NR.seed_in_y(s, expr, 2)


@pytest.mark.parametrize("text, message", [
    ("x3 + 1", "unknown name"), ("sin(x1)", "polynomial"), ("1/x1", "polynomial"),
    ("x1**6", "degree 6"), ("2", "constant"), ("x1**2 - 1", "centre of Theta"), ("(((", "cannot parse"), ("__import__('os')", "__import__"),
])
def test_bad_seed_rejected_at_load(text, message):
    s = load_system(BENCH / "unstable_lds_all.toml")
    with pytest.raises(CertsymError, match=message):
        generator.seed_barrier(s, generator.Options(seed_barrier=text))


def test_bad_seed_exits_2_before_any_work(tmp_path):
    out = tmp_path / "c.json"
    r = subprocess.run([sys.executable, "-m", "certsym", "generate", str(BENCH / "unstable_lds_all.toml"),
                        "--seed-barrier", "x1**6", "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "degree 6" in r.stderr.splitlines()[-1] and not out.exists()
    r = subprocess.run([sys.executable, "-m", "certsym", "generate", str(BENCH / "unstable_lds_all.toml"),
                        "--route", "sos", "--seed-barrier", "1 - x1**2", "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--route sos" in r.stderr and not out.exists()


def test_initial_rim_lies_on_the_boundary_of_theta():
    s = load_system(BENCH / "unstable_lds_all.toml")
    samples = NR.Samples(s, np.random.default_rng(0), 100)
    before = len(samples.theta)
    samples.add_initial_rim()
    rim = samples.theta[before:]
    assert len(rim) == 4 * 161
    assert np.all(np.abs(rim) <= 0.4 + 1e-15)
    assert np.all(np.isclose(np.abs(rim), 0.4).sum(axis=1) >= 1)     # on an edge
    # every edge point of a 1/160 grid is there
    for v in np.linspace(-0.4, 0.4, 161):
        for side in (-0.4, 0.4):
            assert np.any(np.all(np.isclose(rim, [v, side]), axis=1))
            assert np.any(np.all(np.isclose(rim, [side, v]), axis=1))


def test_seeded_generate_end_to_end(tmp_path):
    """A seeded run on the tiny system: accepted by the checker, the seed recorded."""
    from conftest import write_tiny
    toml = write_tiny(tmp_path / "sys")
    r = api.generate(toml, output=tmp_path / "t.json", log=lambda *a: None, route="network",
                     seed_barrier="1 - x**2", weight_set="box", time_limit=300)
    assert r.verdict.verdict == "ACCEPT"
    assert r.certificate["meta"]["seed_barrier"] == "1 - x**2"
    v = checker.check_certificate(json.loads((tmp_path / "t.json").read_text()), str(toml))
    assert v["verdict"] == "ACCEPT", v["reasons"]


def test_bench_passes_a_benchmarks_own_options(tmp_path):
    layout = bench.Layout.make(ROOT / "examples", tmp_path, tmp_path, no_readme=True)
    assert layout.options("unstable_lds_all") == ["--route", "network", "--seed-barrier", ULDS_SEED]
    assert layout.options("unstable_lds") == []
    assert "--taylor-degree" in layout.options("bicycle_steering_box")     # examples/variants/: the same file
    ex = tmp_path / "ex"
    (ex / "benchmarks").mkdir(parents=True)
    (ex / "benchmarks" / "a.toml").write_text("")
    (ex / "benchmarks" / bench.OPTIONS_FILE).write_text('{"options": {"a": "--route"}}')
    with pytest.raises(CertsymError, match="list of strings"):
        bench.Layout.make(ex, tmp_path, tmp_path, no_readme=True).options("a")
    (ex / "benchmarks" / bench.OPTIONS_FILE).write_text("{")
    with pytest.raises(CertsymError, match="not a JSON"):
        bench.Layout.make(ex, tmp_path, tmp_path, no_readme=True).options("a")


def test_nearest_stage_keeps_a_reference_that_meets_the_rows():
    """The seeded homotopy's second stage: if B_ref meets every row with margin t it is the
    answer (distance 0); otherwise the answer meets the rows with margin t, B = 1 at the
    normalising point, and is no farther from B_ref than another B that does."""
    from certsym.routes import band_lp
    rng = np.random.default_rng(3)
    nb, k = 6, 40
    F = rng.normal(size=(k, nb))                    # rows F c >= t, as A_ub x <= 0: -F c + t <= 0
    c0 = np.r_[1.0, rng.normal(size=nb - 1)]
    F *= np.sign(F @ c0)[:, None]                   # c0 meets every row: the LP has a margin > 0
    A = np.hstack([-F, np.ones((k, 1))])
    Mc = np.zeros((1, nb)); Mc[0, 0] = 1.0
    from scipy.optimize import linprog
    res = linprog(np.r_[np.zeros(nb), -1.0], A_ub=A, b_ub=np.zeros(k), A_eq=np.hstack([Mc, [[0.0]]]), b_eq=[1.0],
                  bounds=[(-100, 100)] * nb + [(None, 1.0)], method="highs")
    assert res.status == 0 and res.x[-1] > 0
    best, t = res.x[:nb], res.x[-1]
    same = band_lp._nearest(A, Mc, nb, t / 2, 100.0, best)
    assert np.allclose(same, best, atol=1e-8)
    far = best + rng.normal(size=nb) * 5
    far[0] = 1.0
    assert np.min(F @ far) < t / 2                  # the reference fails some row
    near = band_lp._nearest(A, Mc, nb, t / 2, 100.0, far)
    assert np.min(F @ near) >= t / 2 - 1e-7 and abs(near[0] - 1) < 1e-9
    assert np.abs(near - far).sum() <= np.abs(best - far).sum() + 1e-7


def test_seeded_homotopy_keeps_a_b_that_verifies_without_lps(monkeypatch):
    """lp.proximal (a seeded run): while the last B verifies at the next radius it is kept as
    it is and no band LP runs; past that radius the LP runs with that B's open leaves among
    its counterexamples."""
    from certsym.routes import band_lp
    calls = []

    def lp_stub(lp, bref, r, extra, rng):
        calls.append((r, len(extra)))
        return bref + 1.0, 1.0              # a different B, which the judge rejects

    monkeypatch.setattr(band_lp, "best_band_lp", lp_stub)
    lp = type("LP", (), {"system": type("S", (), {"n": 2})(), "proximal": True})()
    b0 = np.ones(3)

    def verify(b, r):
        return True if (np.array_equal(b, b0) and r <= 2.0) else np.zeros((4, 2))

    steps = band_lp.homotopy(lp, b0, verify, lambda *a: None, step=0.5, max_step=1.0, r_max=8.0,
                             min_step=1 / 8, r_start=0.0)
    assert [r for r, _ in steps] == [0.0, 0.5, 1.0, 2.0]
    assert all(np.array_equal(b, b0) for _, b in steps)
    assert calls and all(r > 2.0 for r, _ in calls)          # LPs only where b0 fails
    assert all(k >= 4 for _, k in calls)                      # with b0's open leaves
