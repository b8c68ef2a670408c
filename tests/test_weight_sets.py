"""Weight sets of several boxes: the slab decomposition, branch and bound, Algorithm 1."""

import copy
import itertools
import random
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from certsym import checker
from certsym.phase2 import unions as WS
from certsym.phase2 import mass
from certsym.phase2.section import certify_weights, extend_weights, leaf_tests_for
from certsym.phase2.cover import cover_root
from certsym.io.system import sample_region
from certsym.tools.simulate import region_membership, simulate

TOML = Path(__file__).resolve().parents[1] / "examples" / "benchmarks" / "unstable_lds.toml"
quiet = lambda *a, **k: None  # noqa: E731


def _volume(lo, hi):
    v = Fraction(1)
    for a, b in zip(lo, hi):
        v *= b - a
    return v


def _interiors_meet(a, b):
    return all(a[1][k] > b[0][k] and b[1][k] > a[0][k] for k in range(len(a[0])))


@pytest.mark.parametrize("seed", range(5))
def test_slabs_partition_the_outer_box_exactly(seed):
    rng = random.Random(seed)
    K = rng.randint(1, 5)
    core_lo = [Fraction(rng.randint(-9, 0), 4) for _ in range(K)]
    core_hi = [a + Fraction(rng.randint(0, 9), 4) for a in core_lo]
    out_lo = [a - Fraction(rng.randint(0, 3), 3) for a in core_lo]
    out_hi = [b + Fraction(rng.randint(0, 3), 3) for b in core_hi]
    order = list(range(K))
    rng.shuffle(order)
    pieces = WS.slabs(core_lo, core_hi, out_lo, out_hi, order)
    everything = [(core_lo, core_hi)] + pieces
    for lo, hi in pieces:                      # inside O, nonempty
        assert all(out_lo[k] <= lo[k] < hi[k] <= out_hi[k] for k in range(K))
    for a, b in itertools.combinations(everything, 2):
        assert not _interiors_meet(a, b)
    # disjoint and inside O with the same volume: the union is O (up to a null set)
    assert sum(_volume(*b) for b in everything) == _volume(out_lo, out_hi)


@pytest.fixture(scope="module")
def union(lds_phase1):
    s, bnn, cert, _ = lds_phase1
    cert = copy.deepcopy(cert)
    section, stats = certify_weights(cert, s, bnn, log=quiet, shape=False)
    section, stats = extend_weights(cert, section, stats, s, bnn, "union", log=quiet,
                                    max_tests=30, leaf_budget=60_000)   # a count budget, no clock
    cert["weights"] = section
    return s, bnn, cert, stats


def test_union_adds_verified_disjoint_boxes_and_mass(union):
    s, bnn, cert, stats = union
    boxes = cert["weights"]["boxes"]
    assert len(boxes) >= 2 and "radius" in boxes[0]
    r = checker.check_certificate(cert, str(TOML))
    assert r["verdict"] == "ACCEPT", r["reasons"][:3]
    core = mass.radius_mass_lower(Fraction(boxes[0]["radius"]), bnn.n_bayes)
    assert Fraction(cert["weights"]["mass_lower_bound"]) > core
    assert Fraction(r["mass_recomputed"]) >= Fraction(cert["weights"]["mass_lower_bound"])
    assert r["box_radius"] == boxes[0]["radius"]


def test_union_is_skipped_when_the_core_cover_fills_the_leaf_budget(lds_phase1):
    # a kept box must fit in leaf_budget together with the core's leaves; when the core alone
    # fills it no box can be kept, so no weight box is tested (nothing is built at all)
    s, bnn, cert, _ = lds_phase1
    cert = copy.deepcopy(cert)
    section, stats = certify_weights(cert, s, bnn, log=quiet, shape=False)
    core = sum(1 for n in section["boxes"][0]["cover"]["nodes"] if n[0] == "l")
    lines = []
    out, out_stats = extend_weights(cert, section, stats, s, bnn, "union", log=lines.append,
                                    max_tests=30, leaf_budget=core)
    assert out == section and out_stats == stats
    assert any("no box can be added" in line for line in lines)


@pytest.mark.parametrize("tamper", ["overlap", "claim", "leaf", "widen"])
def test_union_tampering_rejected(union, tamper):
    s, bnn, cert, stats = union
    bad = copy.deepcopy(cert)
    w = bad["weights"]
    if tamper == "overlap":        # a second box moved onto the core
        w["boxes"][1]["lo"], w["boxes"][1]["hi"] = list(w["boxes"][0]["lo"]), list(w["boxes"][0]["hi"])
    elif tamper == "claim":        # the mass of the union, plus the core counted twice
        w["mass_lower_bound"] = str(Fraction(checker.check_certificate(cert)["mass_recomputed"])
                                    + Fraction(1, 10**6))
    elif tamper == "leaf":         # a leaf of the second box's cover removed
        nodes = w["boxes"][1]["cover"]["nodes"]
        del nodes[[k for k, n in enumerate(nodes) if n[0] == "l"][0]]
    else:                          # a second box widened far in one weight
        k = 0
        w["boxes"][1]["hi"][k] = str(Fraction(w["boxes"][1]["hi"][k]) + 40)
    assert checker.check_certificate(bad)["verdict"] == "REJECT"


def test_switching_among_union_boxes_never_reaches_unsafe(union):
    """Weights w(t) that jump between the boxes of W (u from the network itself)."""
    s, bnn, cert, stats = union
    boxes = [(np.array([float(Fraction(v)) for v in b["lo"]]),
              np.array([float(Fraction(v)) for v in b["hi"]])) for b in cert["weights"]["boxes"]]
    unsafe = [region_membership(r, s.xs, tol=0) for r in s.unsafe]
    rng = np.random.default_rng(3)
    starts = np.vstack([sample_region(s.initial, rng, 6),
                        [[a, b] for a in (-0.4, 0.4) for b in (-0.4, 0.4)]])
    for x0 in starts:
        picks = [boxes[rng.integers(len(boxes))] for _ in range(25)]
        params = [bnn.params_from_vector(rng.uniform(lo, hi)) for lo, hi in picks]
        control = lambda t, x: bnn.forward(x[None], params[min(int(t / 0.5), 24)])[0]  # noqa: E731
        _, X = simulate(s, control, x0, 12.0)
        assert not any(m(X).any() for m in unsafe)


def test_sampled_boxes_algorithm1_are_disjoint_and_verified(union):
    s, bnn, cert, stats = union
    tests = leaf_tests_for(cert, s, "state-wise")
    root = cover_root(s)
    core = cert["weights"]["boxes"][0]
    avoid = [([Fraction(v) for v in core["lo"]], [Fraction(v) for v in core["hi"]], None)]
    kept = WS.sampled_boxes(tests, bnn, root, Fraction(1, 2), 30, np.random.default_rng(0), quiet,
                            100_000, None, leaf_budget=100_000, avoid=avoid)   # 30 samples, no clock
    assert kept, "no sampled box verified"
    for a, b in itertools.combinations([(lo, hi) for lo, hi, _ in kept] + [a[:2] for a in avoid], 2):
        assert not _interiors_meet(a, b)
    for lo, hi, cover in kept:
        assert cover.complete
