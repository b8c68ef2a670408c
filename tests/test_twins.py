"""Differential tests of the intended twins: the generator's and the checker's independent
implementations of the same step, on random inputs.

- The exact PSD test: phase1/exact.is_psd (fmpq LDL^T) against checker/arithmetic.is_psd
  (fraction-free Bareiss), on random rational symmetric matrices, PSD (singular or not) and not.
- The leaf tests: whenever the generator's float kernel (phase2/leaf_tests.py, with its safety
  margin) says a reason holds on a box, the checker's mpmath test must agree.
"""

import json
import random
from fractions import Fraction
from pathlib import Path

import flint
import numpy as np
import pytest

from certsym.checker import arithmetic, cover as checker_cover, network, problem
from certsym.io.controller import BNN
from certsym.io.system import load_system
from certsym.phase1 import exact
from certsym.phase2.leaf_tests import LeafTests
from certsym.phase2.network_bounds import weight_box
from certsym.poly import polynomial as P

ROOT = Path(__file__).resolve().parents[1]


def random_matrix(rng: random.Random, m: int) -> tuple[list, bool | None]:
    """A random symmetric rational matrix and whether it is PSD by construction (None: unknown)."""
    kind = rng.choice(["gram", "singular", "shifted", "symmetric", "zero_row"])
    den = rng.choice([1, 2, 3, 7, 10, 2**20 + 1])
    if kind in ("gram", "singular", "zero_row"):
        k = m if kind == "gram" else rng.randint(0, m - 1)
        A = [[Fraction(rng.randint(-9, 9), den) for _ in range(m)] for _ in range(k)]
        Q = [[sum((A[r][i] * A[r][j] for r in range(k)), Fraction(0)) for j in range(m)] for i in range(m)]
        if kind == "zero_row" and m > 1:                    # a zero diagonal with a nonzero row
            i, j = rng.sample(range(m), 2)
            Q[i] = [Fraction(0)] * m
            for r in range(m):
                Q[r][i] = Fraction(0)
            Q[i][j] = Q[j][i] = Fraction(1, den)
            return Q, False
        return Q, True
    if kind == "shifted":                                   # A^T A - t I: PSD iff t <= lambda_min
        A = [[Fraction(rng.randint(-5, 5)) for _ in range(m)] for _ in range(m)]
        Q = [[sum((A[r][i] * A[r][j] for r in range(m)), Fraction(0)) - (Fraction(1, den) if i == j else 0)
              for j in range(m)] for i in range(m)]
        return Q, None
    Q = [[Fraction(0)] * m for _ in range(m)]
    for i in range(m):
        for j in range(i, m):
            Q[i][j] = Q[j][i] = Fraction(rng.randint(-9, 9), den)
    return Q, None


def test_exact_psd_twins_agree_on_random_matrices():
    rng = random.Random(11)
    seen = {True: 0, False: 0}
    for trial in range(600):
        m = rng.randint(1, 7)
        Q, expected = random_matrix(rng, m)
        generator = exact.is_psd([[flint.fmpq(q.numerator, q.denominator) for q in row] for row in Q])
        checker = arithmetic.is_psd(Q)
        assert generator == checker, (trial, Q)
        if expected is not None:
            assert checker == expected, (trial, Q)
        else:                                               # a float sanity check, far from 0
            lam = np.linalg.eigvalsh(np.array(Q, float))[0]
            if abs(lam) > 1e-6:
                assert checker == (lam > 0), (trial, lam)
        seen[checker] += 1
    assert seen[True] > 100 and seen[False] > 100, seen


@pytest.mark.parametrize("name", ["unstable_lds", "pendulum"])
def test_leaf_tests_whenever_the_generator_discharges_the_checker_agrees(name):
    """Random boxes inside a committed certificate's cover root, the certificate's first weight
    box: every reason the generator's float kernel grants, the checker grants too."""
    cert = json.loads((ROOT / "certificates" / f"{name}.json").read_text())
    system = load_system(ROOT / "examples" / "benchmarks" / f"{name}.toml")
    bnn = BNN.load(system.weights_path, system.n)
    n, w = system.n, cert["weights"]
    box0 = w["boxes"][0]
    lo_w, hi_w = [Fraction(v) for v in box0["lo"]], [Fraction(v) for v in box0["hi"]]
    lie = [P.from_sympy(g, system.xs) for g in system.lie_region()[0]]
    gen = LeafTests(cert["barrier"], n, lie, w["target"])
    W = weight_box(bnn, lo_vec=lo_w, hi_vec=hi_w)
    prob = problem.build(cert)
    net = network.parse_network(w["network"], n)
    chk = checker_cover.LeafTests(prob, net, w["target"])
    Wiv = network.iv_network(net, lo_w, hi_w)
    root = np.array([[float(Fraction(a)), float(Fraction(b))] for a, b in box0["cover"]["root"]])
    rng = np.random.default_rng(5)
    width = root[:, 1] - root[:, 0]
    # random boxes anywhere, and random sub-boxes (and slightly grown boxes) of the
    # certificate's own 'cond' leaves, where B = 0 and the network matters
    leaves = checker_cover.parse_cover(box0["cover"], prob.bbox, n, len(prob.lie[0]), w["target"], "cover")
    cond = [np.array([[float(c[0]), float(c[1])] for c in X]) for X, reason in leaves if reason == "cond"]
    picks = [cond[i] for i in rng.choice(len(cond), size=min(len(cond), 150), replace=False)]
    t = rng.uniform(0, 1, size=(len(picks), 2, n))
    sub_lo = np.array([b[:, 0] + (b[:, 1] - b[:, 0]) * np.minimum(u[0], u[1]) for b, u in zip(picks, t)])
    sub_hi = np.array([b[:, 0] + (b[:, 1] - b[:, 0]) * np.maximum(u[0], u[1]) for b, u in zip(picks, t)])
    grow = np.array([(b[:, 1] - b[:, 0]) * 0.05 for b in picks])
    batches = [(sub_lo, sub_hi), (np.array([b[:, 0] for b in picks]) - grow, np.array([b[:, 1] for b in picks]) + grow)]
    for scale in (0.002, 0.01, 0.05):
        lo = rng.uniform(root[:, 0], root[:, 1] - scale * width, size=(300, n))
        batches.append((lo, lo + scale * width * rng.uniform(0.2, 1.0, size=(300, n))))
    granted = {}
    for lo, hi in batches:
        codes = gen.classify(bnn, W, lo, hi)
        for k in np.flatnonzero(codes):
            c = int(codes[k])
            reason = {1: "B>0", 2: "B<0", 3: "cond" if w["target"] == "state-wise" else "tube"}.get(c, f"out:{c - 10}")
            X = [arithmetic.span_interval(Fraction(a), Fraction(b)) for a, b in zip(lo[k], hi[k])]
            why = chk.check(reason, X, Wiv)
            assert why is None, (name, reason, lo[k], hi[k], why)
            granted[reason] = granted.get(reason, 0) + 1
    assert granted.get("cond", 0) > 100 and granted.get("B>0", 0) > 100 and granted.get("B<0", 0) > 100, granted
