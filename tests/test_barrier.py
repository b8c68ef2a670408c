"""Phase 1 end to end on a small benchmark: the certificate is accepted, tampering rejected,
and closed-loop simulations inside the certified control set never reach X_u."""

import copy
from fractions import Fraction

import numpy as np
import pytest

from certsym import checker
from certsym.poly import polynomial as P
from certsym.io.system import sample_region
from certsym.tools.simulate import region_membership, simulate
from certsym.io.system import load_system


@pytest.fixture(scope="module")
def lds(lds_phase1):
    return lds_phase1


def test_certificate_accepts(lds):
    s, _, cert, path = lds
    v = checker.check_certificate(cert, str(path))
    assert v["verdict"] == "ACCEPT", v["reasons"]
    assert Fraction(cert["barrier"]["gamma"]) > Fraction(1, 2)     # the paper's gamma


@pytest.mark.parametrize("where", ["B", "p", "gamma", "gram", "multiplier", "lambda"])
def test_tampering_rejected(lds, where):
    s, _, cert, _ = lds
    bad = copy.deepcopy(cert)
    b = bad["barrier"]
    bump = lambda t: str(Fraction(t) + Fraction(1, 10**9))
    if where == "B":
        b["B"][0][1] = bump(b["B"][0][1])
    elif where == "p":
        b["p"][-1][1] = bump(b["p"][-1][1])
    elif where == "gamma":
        b["gamma"] = bump(b["gamma"])
    elif where == "gram":
        m = b["claims"][-1]["sos"]["matrix"]
        m[0][0] = bump(m[0][0])
    elif where == "multiplier":
        g = b["claims"][-1]["multipliers"][0]["gram"]["matrix"]
        g[0][0] = bump(g[0][0])
    else:
        lam = b["claims"][-1]["lambda"]
        lam[0][1] = bump(lam[0][1])
    assert checker.check_certificate(bad)["verdict"] == "REJECT"


def test_closed_loop_inside_control_set_stays_safe(lds):
    """Falsification test (not a proof): u = p(x) + e(t) with |e| <= gamma never reaches X_u."""
    s, _, cert, _ = lds
    p = P.to_floats(P.decode(cert["barrier"]["p"], s.n))
    gamma = float(Fraction(cert["barrier"]["gamma"]))
    pf = lambda x: sum(c * np.prod(np.power(x, e)) for e, c in p.items())
    unsafe = [region_membership(r, s.xs, tol=0) for r in s.unsafe]
    inner = [(float(a), float(b)) for a, b in s.unsafe[0].box]
    rng = np.random.default_rng(0)
    starts = np.vstack([sample_region(s.initial, rng, 12),
                        [[a, b] for a in (-0.4, 0.4) for b in (-0.4, 0.4)]])
    for k, x0 in enumerate(starts):
        phase, freq, sign = rng.uniform(0, 6), rng.uniform(0.2, 3), (-1) ** k
        e = lambda t: sign * gamma * 0.999 * np.sign(np.sin(freq * t + phase))
        _, X = simulate(s, lambda t, x: pf(x) + e(t), x0, 15.0)
        assert not any(m(X).any() for m in unsafe)
        assert all(a < v < b for row in X for v, (a, b) in zip(row, inner))


@pytest.mark.parametrize("name", ["chesi_4d", "pendulum", "bicycle_steering_box"])
def test_piece_boxes_bound_each_unsafe_piece_in_order(name):
    """The frames used to retry set claims: piece k's box holds piece k (within the domain)."""
    import sympy as sp
    from certsym.phase1.proof import piece_boxes
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "examples"
    path = root / "benchmarks" / f"{name}.toml"
    s = load_system(path if path.exists() else root / "variants" / f"{name}.toml")
    boxes = piece_boxes(s)
    pieces = s.unsafe_pieces()
    assert len(boxes) == len(pieces)
    dom = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    rng = np.random.default_rng(0)
    X = rng.uniform(dom[:, 0], dom[:, 1], size=(20000, s.n))
    for box, (ineqs, eqs) in zip(boxes, pieces):
        b = np.array([[float(lo), float(hi)] for lo, hi in box])
        ok = np.ones(len(X), bool)
        for g in ineqs:
            ok &= np.asarray(sp.lambdify([s.xs], g, "numpy")(list(X.T)), float) >= 0
        inside = X[ok]
        assert len(inside) > 0
        assert ((inside >= b[:, 0] - 1e-12) & (inside <= b[:, 1] + 1e-12)).all()
