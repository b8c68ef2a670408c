"""The network route's radius homotopy (routes/band_lp.py): band LPs judged by the rigorous
cover. End to end on unstable_lds with the homotopy capped at r = 2 (a count, not a time):
the certificate is accepted, its radius comes from the homotopy, tampering is rejected, and
closed loops whose weights switch among the corners of W's boxes never reach X_u."""

from __future__ import annotations

import copy
import itertools
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from certsym import checker
from certsym.io.controller import BNN
from certsym.io.system import load_system, sample_region
from certsym.routes import band_lp
from certsym.routes import network_route as NR
from certsym.phase2.network_bounds import network_range, weight_box
from certsym.tools.simulate import region_membership, simulate

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"
quiet = lambda *a, **k: None  # noqa: E731


@pytest.fixture(scope="module")
def lds_band():
    s = load_system(BENCH / "unstable_lds.toml")
    bnn = BNN.load(s.weights_path, s.n)
    cert = NR.certify(s, bnn, deg_B=4, degrees=[4], log=quiet, r_max=2.0, shape=False)  # S itself: mass 0.453
    return s, bnn, cert


def test_homotopy_certificate_accepted_beyond_the_mean(lds_band):
    s, bnn, cert = lds_band
    v = checker.check_certificate(cert, str(BENCH / "unstable_lds.toml"))
    assert v["verdict"] == "ACCEPT", v["reasons"]
    assert cert["barrier"]["level_set"] == "cover" and cert["meta"]["deg_B"] == 4 and v["gamma"] is None
    assert Fraction(cert["weights"]["mass_lower_bound"]) > Fraction(45, 100)   # paper P_S
    # the homotopy verified radius 2 (r_max) from r = 0, and phase 2 started there
    assert cert["meta"]["homotopy_radius"] == 2.0
    assert cert["meta"]["phase2"]["uniform_r_float"] >= 2.0


@pytest.mark.parametrize("tamper", ["B", "radius", "leaf", "lie-claim", "tube-target", "no-weights", "gamma"])
def test_homotopy_certificate_tampering_rejected(lds_band, tamper):
    s, bnn, cert = lds_band
    bad = copy.deepcopy(cert)
    if tamper == "lie-claim":       # a Lie claim where the route has none
        claim = copy.deepcopy(bad["barrier"]["claims"][0])
        claim.update({"kind": "lie", "e": "0", "delta0": ["0"] * s.n, "delta1": ["0"] * s.n, "lambda": []})
        bad["barrier"]["claims"].append(claim)
    elif tamper == "tube-target":
        bad["weights"]["target"] = "tube"
    elif tamper == "no-weights":
        del bad["weights"]
    elif tamper == "gamma":
        bad["barrier"]["gamma"] = "1"
    elif tamper == "B":
        bad["barrier"]["B"][0][1] = str(Fraction(bad["barrier"]["B"][0][1]) + Fraction(1, 10**3))
    elif tamper == "radius":      # widen the first box by 20 %
        box = bad["weights"]["boxes"][0]
        for i, (lo, hi) in enumerate(zip(box["lo"], box["hi"])):
            lo, hi = Fraction(lo), Fraction(hi)
            box["lo"][i], box["hi"][i] = str(lo - (hi - lo) / 10), str(hi + (hi - lo) / 10)
    else:                          # a 'cond' leaf relabelled 'B>0'
        nodes = bad["weights"]["boxes"][0]["cover"]["nodes"]
        k = next(i for i, nd in enumerate(nodes) if nd == ["l", "cond"])
        nodes[k] = ["l", "B>0"]
    assert checker.check_certificate(bad, str(BENCH / "unstable_lds.toml"))["verdict"] == "REJECT"


def _corner_switching_hits(s, bnn, lo, hi, rng, starts, switch=0.25, t_final=10.0):
    """Weights switched every `switch` time units among random corners of [lo, hi]."""
    unsafe = [region_membership(r, s.xs, tol=0) for r in s.unsafe]
    n_sw = int(t_final / switch) + 1
    for x0 in starts:
        corners = np.where(rng.random((n_sw, len(lo))) < 0.5, lo, hi)
        params = [bnn.params_from_vector(w) for w in corners]
        control = lambda t, x: bnn.forward(x[None], params[min(int(t / switch), n_sw - 1)])[0]  # noqa: E731
        _, X = simulate(s, control, x0, t_final)
        if any(m(X).any() for m in unsafe):
            return True
    return False


def test_switching_among_corners_of_W_never_reaches_unsafe(lds_band):
    s, bnn, cert = lds_band
    rng = np.random.default_rng(3)
    box_corners = [list(c) for c in itertools.product(*[(float(a), float(b)) for a, b in s.initial.box])]
    starts = np.vstack([sample_region(s.initial, rng, 6), box_corners])
    for box in cert["weights"]["boxes"][:3]:
        lo = np.array([float(Fraction(v)) for v in box["lo"]])
        hi = np.array([float(Fraction(v)) for v in box["hi"]])
        assert not _corner_switching_hits(s, bnn, lo, hi, rng, starts)


def test_corner_switching_is_not_vacuous(lds_band):
    """Far outside W (r = 12 sigma) the same switching does reach X_u."""
    s, bnn, _ = lds_band
    mu, sd = bnn.mean_vector(), bnn.std_vector()
    rng = np.random.default_rng(4)
    starts = [list(c) for c in itertools.product(*[(float(a), float(b)) for a, b in s.initial.box])]
    assert _corner_switching_hits(s, bnn, mu - 12 * sd, mu + 12 * sd, rng, starts * 3, switch=2.0)


def test_band_lp_solution_satisfies_its_rows(lds_band):
    """The band LP's B meets the condition a + b u + mu sign(B_ref) B >= t at the band's
    samples, for u at both ends of the network's range (the LP is what it says)."""
    s, bnn, cert = lds_band
    samples = NR.Samples(s, np.random.default_rng(7), 3000)
    lp = NR.NetworkBarrierLP(s, bnn, 4, samples)
    cands, _ = NR.search(s, bnn, 4, quiet, steps=0)
    bref = np.array([cands[0][2].get(e, 0.0) for e in lp.basis])
    b, t = band_lp.band_lp(lp, bref, 1.0, rng=np.random.default_rng(0), k_zero=500)
    assert b is not None and 0 < t <= band_lp.T_CAP
    X = samples.lie
    M, G = lp.features(X)
    v = M @ bref
    band = np.abs(v) <= band_lp.RHO * np.abs(v).max()
    ulo, uhi = network_range(bnn, weight_box(bnn, Fraction(1)), X[band], X[band])
    F0, F1 = lp.drift(X[band])
    a = np.einsum("kci,ki->kc", G[band], F0) @ b
    bb = np.einsum("kci,ki->kc", G[band], F1) @ b
    relax = band_lp.MUS[0] * np.sign(v[band]) * (M[band] @ b)
    for u in (ulo, uhi):
        assert np.all(a + bb * u + relax >= t - 1e-6)
    assert abs((lp.features(np.array([[float(sum(ab)) / 2 for ab in s.initial.box]]))[0] @ b)[0] - 1) < 1e-7


def test_time_limit_reached_before_any_route_exits_3(tmp_path):
    """--time-limit bounds the whole run: with no time left after loading the system, no
    route starts, nothing is written, exit 3 with the reason."""
    import subprocess
    import sys
    from conftest import write_tiny
    toml = write_tiny(tmp_path / "sys")
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "certsym", "generate", str(toml), "-o", str(out),
                        "--time-limit", "0.000001"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr[-2000:]
    assert "time limit" in r.stderr and not out.exists()


@pytest.mark.parametrize("threshold", [0.3, 3.3, 7.9])
def test_grow_doubles_on_success_and_ends_within_min_step(monkeypatch, threshold):
    """The step schedule alone (the LP stubbed, the judge a threshold): every radius returned
    was verified, they increase, the last lies within min_step of the threshold (or at r_max),
    and for a threshold far from the start doubling needs fewer judgements (covers) than the
    fixed first step."""
    monkeypatch.setattr(band_lp, "best_band_lp", lambda lp, bref, r, extra, rng: (bref, 1.0))
    lp = type("LP", (), {"system": type("S", (), {"n": 2})()})()

    def run(max_step):
        judged = []

        def verify(b, r):
            judged.append(r)
            return True if r <= threshold else np.zeros((1, 2))

        steps = band_lp.homotopy(lp, np.ones(3), verify, quiet, step=0.5, max_step=max_step,
                                 r_max=8.0, min_step=1 / 32, r_start=0.0)
        return [r for r, _ in steps], judged

    radii, judged = run(2.0)
    assert radii == sorted(radii) and all(r <= threshold for r in radii[1:])
    assert threshold - radii[-1] < 1 / 32 or radii[-1] == 8.0
    fixed_radii, fixed_judged = run(0.5)
    assert threshold - fixed_radii[-1] < 1 / 32
    if threshold > 6:
        assert len(judged) < len(fixed_judged)


ROOT = BENCH.parents[1]


@pytest.mark.parametrize("name, path", [("oscillator", "examples/benchmarks/oscillator.toml"),
                                        ("bicycle_steering_box", "examples/variants/bicycle_steering_box.toml")])
def test_committed_homotopy_certificates_corner_switching_never_reaches_unsafe(name, path):
    """The committed certificates of the continuation (oscillator, degree 6 at 3.5 sigma) and of
    the bicycle variant: weights switching among random corners of the first box, from Theta's
    corners and samples, never reach X_u (testing beside the proof, not a proof)."""
    import json
    cert = json.loads((ROOT / "certificates" / f"{name}.json").read_text())
    s = load_system(ROOT / path)
    bnn = BNN.load(s.weights_path, s.n)
    box = cert["weights"]["boxes"][0]
    lo = np.array([float(Fraction(v)) for v in box["lo"]])
    hi = np.array([float(Fraction(v)) for v in box["hi"]])
    rng = np.random.default_rng(5)
    corners = [list(c) for c in itertools.product(*[(float(a), float(b)) for a, b in s.initial.box])]
    starts = np.vstack([sample_region(s.initial, rng, 4), corners])
    assert not _corner_switching_hits(s, bnn, lo, hi, rng, starts, t_final=5.0)


def test_later_route_not_started_late_after_a_certificate(monkeypatch):
    """--route best: once the network route has a certificate and less than LATE_SHARE of the
    time limit is left, the sos route (whose SOS solves cannot be interrupted) is not started;
    with enough time left it is."""
    import time as _time
    from certsym import generator as G
    s = load_system(BENCH / "unstable_lds.toml")
    fake = {"barrier": {}, "weights": {"mass_lower_bound": "1/2", "boxes": [{"radius": "1", "lo": [], "hi": []}]},
            "meta": {"phase2": {}}}
    calls = []

    def network(system, bnn, opts, log, beat=None):
        calls.append("network")
        return fake

    def sos(system, bnn, opts, log, beat=None):
        calls.append("sos")
        raise G.NotCertified("stub")

    monkeypatch.setattr(G, "_network", network)
    monkeypatch.setattr(G, "_sos", sos)
    monkeypatch.setattr(G, "extend", lambda cert, *a, **k: cert)
    opts = G.Options(route="best", time_limit=100.0)
    G.both(s, None, opts, log=quiet, started=_time.time() - 60)    # 30 s of 90 left
    assert calls == ["network"]
    calls.clear()
    G.both(s, None, opts, log=quiet, started=_time.time())
    assert calls == ["network", "sos"]


def test_verify_rejects_a_B_of_the_wrong_sign_and_learns_the_states():
    """BandStage.verify fails a B whose sign already rules out the exact set claims (here B
    positive on part of X_u, the outside of the safe box) before building a cover, and adds
    those states to the band LPs' X_u samples; the same check passes a B that is negative on
    all of X_u and positive on Theta."""
    s = load_system(BENCH / "unstable_lds.toml")
    bnn = BNN.load(s.weights_path, s.n)
    stage = NR.BandStage(s, bnn, 2, 5, 0, 1000, quiet)
    basis = stage.lp.basis
    c, sc = stage.lp.c, stage.lp.s
    # B_y = 1 - |y|^2 in the LP's scaled coordinates, and that B plus a bump 3 y_1
    good = np.array([1.0 if sum(e) == 0 else -1.0 if sorted(e) == [0, 2] else 0.0 for e in basis])
    t, u = stage.sign_failures(good)
    theta_y = (stage.dense_theta - c) / sc
    unsafe_y = (stage.dense_unsafe - c) / sc
    # X_u meets Psi = [-1.2, 1.2]^2 on its faces, where |y|^2 >= (1.2 / 1.1875)^2 > 1
    assert len(unsafe_y) and (np.sum(unsafe_y ** 2, axis=1) > 1.02).all()
    assert (np.sum(theta_y ** 2, axis=1) < 1).all()
    assert len(t) == 0 and len(u) == 0
    bump = good + np.array([3.0 if e == (1, 0) else 0.0 for e in basis])
    before = len(stage.lp.samples.unsafe)
    verdict = stage.verify(bump, 0.0)
    assert verdict is not True and len(verdict) == 0
    added = stage.lp.samples.unsafe[before:]
    assert 0 < len(added) <= NR.SIGN_ROWS_ADDED
    Ma = stage.lp.features(added)[0] @ bump
    assert (Ma > -float(NR.MARGIN)).all()


def test_band_lps_get_dense_sign_rows_of_their_own():
    """The band LPs' sign rows include dense states of Theta and X_u, drawn apart from the
    check's own states (so that the check can still find a bump between them), and their
    number times the basis stays within LP_SIGN_ENTRIES."""
    s = load_system(BENCH / "pendulum_all.toml")
    bnn = BNN.load(s.weights_path, s.n)
    stage = NR.BandStage(s, bnn, 8, 5, 0, 1000, quiet)
    sm = stage.lp.samples
    nb = len(stage.lp.basis)
    k = NR._dense_rows(s, sm, nb)
    assert k == NR.SIGN_CHECK_STATES          # 2-D, degree 8: 9 x 4000 rows x 45 < 3e6
    assert len(sm.unsafe) >= 8 * k and len(sm.theta) >= k
    assert 9 * k * nb <= NR.LP_SIGN_ENTRIES
    # none of the check's random states is a row of the LP (Theta's 4 corners are in both)
    rows = {tuple(x) for x in np.vstack([sm.theta, sm.unsafe])}
    corners = {tuple(x) for x in NR.Samples._corners(s.initial)}
    check = [tuple(x) for x in np.vstack([stage.dense_theta, stage.dense_unsafe])]
    assert len(corners) == 4 and not any(x in rows for x in check if x not in corners)
    # every LP X_u state lies outside the safe box and inside the domain
    th, om = sm.unsafe[:, 0], sm.unsafe[:, 1]
    assert ((np.abs(th) >= 0.9 - 1e-12) | (np.abs(om) >= 2 - 1e-12)).all()
    assert (np.abs(th) <= np.pi + 1e-12).all() and (np.abs(om) <= 8 + 1e-12).all()
    # a basis of 330 monomials (7 states, degree 4) gets fewer rows, within the cap
    big = NR._dense_rows(s, sm, 330)
    assert big * 9 * 330 <= NR.LP_SIGN_ENTRIES and big < NR.SIGN_CHECK_STATES


def test_the_homotopy_leaves_the_claims_and_phase_2_their_share(monkeypatch):
    """With an end time, the radius homotopy's deadline keeps HOMOTOPY_RESERVE of the route's
    time for the set claims and phase 2 (unstable_lds and pendulum: a homotopy that ran to the
    route's end left none, and `certsym bench` certified neither within 300 s)."""
    import time as _time
    s = load_system(BENCH / "unstable_lds.toml")
    bnn = BNN.load(s.weights_path, s.n)
    seen = []

    def homotopy_stub(lp, b0, verify, log, **kw):
        seen.append(kw["deadline"])
        return []

    monkeypatch.setattr(band_lp, "homotopy", homotopy_stub)
    t0 = _time.time()
    end = t0 + 100.0
    with pytest.raises(NR.NotCertified):
        NR.certify(s, bnn, deg_B=2, log=quiet, improve_budget=1000.0, end=end,
                   seed_barrier=1 - s.xs[0] ** 2 - s.xs[1] ** 2)
    t1 = _time.time()      # certify's own start lies between t0 and t1
    R = NR.HOMOTOPY_RESERVE
    assert seen and all(end - R * (end - t0) <= d <= end - R * (end - t1) for d in seen)
