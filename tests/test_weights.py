"""Phase 2: the outward-rounded numpy kernel against 300-bit mpmath, the Gaussian mass bound,
and closed-loop simulations with time-varying weights inside (and far outside) W."""

from fractions import Fraction
from pathlib import Path

import mpmath
import numpy as np
import pytest
from mpmath import iv
from contextlib import contextmanager


@contextmanager
def iv_prec(bits):
    old = iv.prec
    iv.prec = bits
    try:
        yield
    finally:
        iv.prec = old

from certsym.poly import polynomial as P
from certsym.checker import arithmetic, check_certificate, network
from certsym.checker import cover as checker_cover
from certsym.phase2 import intervals, leaf_tests, mass, network_bounds
from certsym.phase2.section import network_json
from certsym.io.controller import BNN
from certsym.io.system import sample_region
from certsym.tools.simulate import region_membership, simulate
from certsym.io.system import load_system

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"


def _iv(q):
    q = Fraction(q)
    return iv.mpf(q.numerator) / q.denominator


def _iv_network(bnn, wlo, whi, xlo, xhi):
    """Reference natural extension with mpmath iv (the caller sets the precision)."""
    x = [iv.mpf([_iv(Fraction(a)).a, _iv(Fraction(b)).b]) for a, b in zip(xlo, xhi)]
    relu = lambda v: iv.mpf([max(v.a, 0), max(v.b, 0)])
    if bnn.mW is not None:
        h0 = []
        for k in range(bnn.mW.shape[1]):
            acc = _iv(Fraction(float(bnn.mb[k])))
            for i in range(len(x)):
                acc = acc + x[i] * _iv(Fraction(float(bnn.mW[i, k])))
            h0.append(relu(acc))
    else:
        h0 = x
    W = lambda p, idx: iv.mpf([_iv(Fraction(float(wlo[p].reshape(-1)[idx]))).a,
                              _iv(Fraction(float(whi[p].reshape(-1)[idx]))).b])
    H = bnn.hidden
    out = W("b_1", 0)
    for j in range(H):
        acc = W("b_0", j)
        for i in range(len(h0)):
            acc = acc + h0[i] * W("W_0", i * H + j)
        out = out + relu(acc) * W("W_1", j)
    return out


@pytest.mark.parametrize("name", ["unstable_lds", "pendulum_all", "chesi_4d"])
def test_numpy_kernel_encloses_300_bit_mpmath(name):
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    rng = np.random.default_rng(3)
    W = network_bounds.weight_box(bnn, Fraction(3, 2))
    centers = rng.uniform(-1, 1, size=(6, s.n))
    widths = rng.uniform(0, 0.3, size=(6, s.n))
    lo, hi = centers - widths, centers + widths
    ulo, uhi = network_bounds.network_range(bnn, W, lo, hi)
    with iv_prec(300):
        for k in range(len(lo)):
            ref = _iv_network(bnn, W.lo, W.hi, lo[k], hi[k])
            assert ulo[k] <= ref.a and uhi[k] >= ref.b
            assert uhi[k] - ulo[k] <= (ref.b - ref.a) * (1 + 1e-9) + 1e-9   # tight


def test_interval_poly_encloses_mpmath():
    n = 3
    poly = P.context(n).from_dict({(2, 0, 1): P.fmpq_of(Fraction(-1, 3)), (0, 3, 0): 7,
                                   (1, 1, 1): P.fmpq_of(Fraction(5, 7)), (0, 0, 0): 1})
    f = intervals.IntervalPoly(poly)
    rng = np.random.default_rng(4)
    lo = rng.uniform(-2, 1, size=(20, n))
    hi = lo + rng.uniform(0, 1, size=(20, n))
    plo, phi = f(lo, hi)
    with iv_prec(300):
        for k in range(20):
            X = [iv.mpf([float(a), float(b)]) for a, b in zip(lo[k], hi[k])]
            ref = _iv(Fraction(-1, 3)) * X[0] ** 2 * X[2] + 7 * X[1] ** 3 + \
                _iv(Fraction(5, 7)) * X[0] * X[1] * X[2] + 1
            assert plo[k] <= ref.a and phi[k] >= ref.b


def _exact_rule(f, lo, hi):
    """IntervalPoly's interval rule in exact rationals, per box: each term the coefficient times
    the product of the exact power ranges, the terms summed exactly."""
    def power(a, b, k):
        ends = [a ** k, b ** k]
        return (Fraction(0) if k % 2 == 0 and a <= 0 <= b else min(ends)), max(ends)
    def mul(x, y):
        p = [u * v for u in x for v in y]
        return min(p), max(p)
    out = []
    for box_lo, box_hi in zip(lo, hi):
        acc = (Fraction(0), Fraction(0))
        for e, cl, ch in zip(f.exps, f.clo, f.chi):
            m = (Fraction(1), Fraction(1))
            for a, b, k in zip(box_lo, box_hi, e):
                if k:
                    m = mul(m, power(Fraction(a), Fraction(b), k))
            t = mul((Fraction(cl), Fraction(ch)), m)
            acc = (acc[0] + t[0], acc[1] + t[1])
        out.append(acc)
    return out


def test_interval_polys_in_a_batch_are_computed_alone_and_enclose_the_exact_rule():
    """The generator's polynomials computed together on one Powers table (each monomial once,
    the terms' products as one array) give bit for bit what each gives alone, contain the exact
    rational value of their interval rule on every box and lie within rounding of it; a
    polynomial asked twice on the same table gives the same object."""
    n, rng = 3, np.random.default_rng(11)
    ctx = P.context(n)
    polys = [ctx.from_dict({(2, 0, 1): P.fmpq_of(Fraction(-1, 3)), (0, 3, 0): 7, (0, 0, 0): 1}),
             ctx.from_dict({(4, 1, 0): P.fmpq_of(Fraction(5, 7)), (0, 0, 2): -2, (1, 1, 1): 3}),
             ctx.from_dict({(0, 0, 0): P.fmpq_of(Fraction(1, 10))}), ctx.from_dict({}),
             ctx.from_dict({(2, 0, 1): 4, (1, 2, 0): P.fmpq_of(Fraction(-2, 9))}),
             ctx.from_dict({(0, 0, 7): P.fmpq_of(Fraction(1, 3))})]
    lo = rng.uniform(-2, 1, size=(50, n))
    hi = lo + rng.uniform(0, 1, size=(50, n))
    lo[1] = hi[1]                                     # a point
    fs = [intervals.IntervalPoly(q) for q in polys]
    X = intervals.Powers(lo, hi)
    intervals.PolyBatch(fs + fs[:2]).fill(X)
    for f in fs:
        got, alone = f(lo, hi, X), f(lo, hi)
        assert all(np.array_equal(a, b) for a, b in zip(got, alone))
        assert f(lo, hi, X) is got
        for k, (elo, ehi) in enumerate(_exact_rule(f, lo, hi)):
            assert Fraction(got[0][k]) <= elo and ehi <= Fraction(got[1][k])
            slack = 1e-12 * (1 + abs(float(elo)) + abs(float(ehi)))
            assert float(elo) - got[0][k] <= slack and got[1][k] - float(ehi) <= slack
    # unbounded boxes: the trivial end, never nan
    ulo, uhi = np.array([[-np.inf, 0, 1]]), np.array([[1, np.inf, 2]])
    for f in fs:
        a, b = f(ulo, uhi)
        assert not np.isnan(a).any() and not np.isnan(b).any() and a[0] <= b[0]
    a, b = fs[0](ulo, uhi)
    assert b[0] == np.inf                              # 7 x2^3 with x2 up to +inf


def test_term_products_are_imuls_floats():
    """TermProducts (two products per end, picked by the coefficient's sign) gives imul's floats
    bit for bit (products that overflow included): coefficients of both signs, exact zeros at either end
    (a coefficient below the least subnormal), intervals straddling 0 (through imul), monomial
    ranges of every sign, points, signed zeros, the constant monomial (row -1)."""
    rng = np.random.default_rng(5)
    n_mono, N = 6, 400
    mlo = rng.uniform(-3, 3, size=(n_mono + 1, N)) * 10.0 ** rng.integers(-200, 200, size=(n_mono + 1, N))
    mhi = mlo + np.abs(rng.uniform(-3, 3, size=(n_mono + 1, N))) * 10.0 ** rng.integers(-200, 200, size=(n_mono + 1, N))
    mlo[0, :50] = mhi[0, :50]                           # points
    mlo[1, :30], mhi[1, :30] = -0.0, 0.0
    mlo[2, :30], mhi[2, :30] = 0.0, 5.0
    mlo[-1], mhi[-1] = 1.0, 1.0                         # the constant monomial
    clo = np.array([1.5, -2.25, 0.0, -5e-324, -1.0, 3.0, -7.0, 0.0, 1e-300, -1e300])
    chi = np.array([1.5000000000000002, -2.25, 5e-324, 0.0, 2.0, 3.0, -6.5, 0.0, 2e-300, -1e299])
    term_mono = np.array([0, 1, 2, 3, 4, 5, -1, 0, 1, 2])
    got = intervals.TermProducts(clo, chi, term_mono, n_mono)(mlo, mhi)
    ref = intervals.imul((clo[:, None], chi[:, None]), (mlo[term_mono], mhi[term_mono]))
    assert intervals.TermProducts(clo, chi, term_mono, n_mono).mixed.tolist() == [4]
    for a, b in zip(got, ref):
        assert a.shape == b.shape and not np.isnan(b).any()
        assert np.array_equal(a, b)          # overflows to +-inf included: rounding is monotone there too


def test_power_table_is_ipows_floats_and_subsets_keep_them():
    """Powers builds one table of every variable's powers (ipow's chains of products, every k at
    once): its entries are ipow's floats bit for bit, for intervals of every sign, straddling 0,
    points, signed zeros, huge and tiny ends; a table grown later (a larger k asked for) gives the
    same floats; subset() of the boxes gives what a fresh table and batch give on those boxes."""
    rng = np.random.default_rng(8)
    N, n = 300, 3
    lo = rng.uniform(-3, 3, size=(N, n)) * 10.0 ** rng.integers(-40, 40, size=(N, n))
    hi = lo + np.abs(rng.uniform(-3, 3, size=(N, n))) * 10.0 ** rng.integers(-40, 40, size=(N, n))
    lo[:20] = hi[:20]                                   # points
    lo[20:30], hi[20:30] = -0.0, 0.0
    lo[30:40], hi[30:40] = -0.0, 2.0
    lo[40:50, 0], hi[40:50, 0] = -1e200, 1e200          # overflow to inf in the powers
    X = intervals.Powers(lo, hi)
    X.power(0, 3)                                      # a small table, grown by the next request
    for k in range(0, 10):
        for i in range(n):
            got, ref = X.power(i, k), intervals.ipow((lo[:, i], hi[:, i]), k)
            for a, b in zip(got, ref):
                assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))
    ctx = P.context(n)
    polys = [intervals.IntervalPoly(ctx.from_dict({(2, 0, 1): P.fmpq_of(Fraction(-1, 3)), (0, 3, 0): 7})),
             intervals.IntervalPoly(ctx.from_dict({(4, 1, 0): P.fmpq_of(Fraction(5, 7)), (0, 0, 2): -2}))]
    rows = np.flatnonzero(rng.random(N) < 0.4)
    intervals.PolyBatch(polys[:1]).fill(X)
    Xs = X.subset(rows)
    both = intervals.PolyBatch(polys)
    both.fill(Xs)                                      # the first carried over, the second computed alone
    fresh = intervals.Powers(lo[rows], hi[rows])
    intervals.PolyBatch(polys).fill(fresh)
    for q in polys:
        for a, b in zip(q(Xs.lo, Xs.hi, Xs), q(fresh.lo, fresh.hi, fresh)):
            assert np.array_equal(a, b, equal_nan=True)
    assert list(both.missing) == [(1,)]


def _per_unit_network(bnn, W, lo, hi):
    """The network's range and interval Jacobian unit by unit (network_bounds' rule of sums
    and products, written as plain loops): the reference of the vectorized forward pass."""
    iadd, imul, irelu, drelu = intervals.iadd, intervals.imul, intervals.irelu, network_bounds.drelu
    N, n = lo.shape
    full = lambda v: (np.full(N, v), np.full(N, v))            # noqa: E731
    if bnn.mW is not None:
        h, dh = [], []
        for q in range(bnn.mW.shape[1]):
            acc = full(float(bnn.mb[q]))
            for i in range(n):
                acc = iadd(acc, imul((lo[:, i], hi[:, i]), full(float(bnn.mW[i, q]))))
            h.append(irelu(acc))
            dh.append([imul(drelu(acc), full(float(bnn.mW[k, q]))) for k in range(n)])
    else:
        h, dh = [(lo[:, i], hi[:, i]) for i in range(n)], None
    out = (np.full(N, W.lo["b_1"][0]), np.full(N, W.hi["b_1"][0]))
    J = [(np.zeros(N), np.zeros(N)) for _ in range(n)]
    for j in range(W.lo["W_0"].shape[1]):
        w0 = lambda i: (np.full(N, W.lo["W_0"][i, j]), np.full(N, W.hi["W_0"][i, j]))   # noqa: E731
        z = (np.full(N, W.lo["b_0"][j]), np.full(N, W.hi["b_0"][j]))
        for i, h_i in enumerate(h):
            z = iadd(z, imul(h_i, w0(i)))
        w1 = (np.full(N, W.lo["W_1"][j, 0]), np.full(N, W.hi["W_1"][j, 0]))
        out = iadd(out, imul(irelu(z), w1))
        r = drelu(z)
        if not r[1].any():
            continue
        gain = imul(r, w1)
        for k in range(n):
            t = w0(k) if dh is None else (np.zeros(N), np.zeros(N))
            for i in range(len(h) if dh is not None else 0):
                t = iadd(t, imul(dh[i][k], w0(i)))
            J[k] = iadd(J[k], imul(gain, t))
    return out, J


@pytest.mark.parametrize("name", ["unstable_lds", "pendulum_all", "chesi_4d"])
def test_network_bounds_are_the_per_unit_loops_floats(name):
    """network_range and network_jacobian (every unit of a layer at once) give the floats of
    the unit-by-unit loops bit for bit, with and without a fixed first layer; boxes that switch
    hidden units off everywhere (skipped in the Jacobian's sums) included."""
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    W = network_bounds.weight_box(bnn, Fraction(2))
    rng = np.random.default_rng(3)
    box = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    lo = rng.uniform(box[:, 0], box[:, 1], size=(200, s.n))
    hi = np.minimum(lo + rng.uniform(0, 1, size=(200, s.n)) * (box[:, 1] - box[:, 0]) * 10.0 ** rng.integers(-6, 0, size=(200, 1)), box[:, 1])
    lo[:10] = hi[:10]
    for part in (slice(0, 200), slice(0, 1)):
        l, h = lo[part], hi[part]
        ref_out, ref_J = _per_unit_network(bnn, W, l, h)
        for a, b in zip(network_bounds.network_range(bnn, W, l, h), ref_out):
            assert np.array_equal(a, b)
        for got, ref in zip(network_bounds.network_jacobian(bnn, W, l, h), ref_J):
            assert all(np.array_equal(a, b) for a, b in zip(got, ref))


def test_outward_rounding_of_sums_is_needed_and_done():
    a = (np.array([0.1]), np.array([0.1]))
    b = (np.array([0.2]), np.array([0.2]))
    lo, hi = intervals.iadd(a, b)
    exact = Fraction(0.1) + Fraction(0.2)
    assert Fraction(lo[0]) <= exact <= Fraction(hi[0]) and lo[0] < hi[0]


def test_mass_lower_bound_is_below_and_close_to_the_truth():
    mpmath.mp.dps = 50
    for r, k in [(Fraction(2), 17), (Fraction(27, 10), 97), (Fraction(1, 2), 65)]:
        lb = mass.radius_mass_lower(r, k)
        true = mpmath.erf(mpmath.mpf(r.numerator) / r.denominator / mpmath.sqrt(2)) ** k
        assert mpmath.mpf(lb.numerator) / lb.denominator <= true
        assert true - mpmath.mpf(lb.numerator) / lb.denominator < mpmath.mpf(10) ** -12
    mu, sd = [Fraction(0)] * 3, [Fraction(1)] * 3
    box = mass.box_mass_lower([Fraction(-2)] * 3, [Fraction(2)] * 3, mu, sd)
    assert abs(float(box) - mass.radius_mass_lower(Fraction(2), 3)) < 1e-12


def _simulate_weights(s, bnn, lo_vec, hi_vec, rng, starts, switch=0.5, t_final=12.0):
    """Piecewise-constant weights w(t) drawn uniformly in [lo_vec, hi_vec], switched every
    `switch` time units; True if some trajectory meets X_u."""
    unsafe = [region_membership(r, s.xs, tol=0) for r in s.unsafe]
    n_sw = int(t_final / switch) + 1
    for x0 in starts:
        ws = rng.uniform(lo_vec, hi_vec, size=(n_sw, len(lo_vec)))
        params = [bnn.params_from_vector(w) for w in ws]
        control = lambda t, x: bnn.forward(x[None], params[min(int(t / switch), n_sw - 1)])[0]
        _, X = simulate(s, control, x0, t_final)
        if any(m(X).any() for m in unsafe):
            return True
    return False


def test_weights_inside_W_never_reach_unsafe(lds_full):
    s, bnn, cert, stats = lds_full
    assert stats["box_radius_float"] > 1.0
    box = cert["weights"]["boxes"][0]
    lo = np.array([float(Fraction(v)) for v in box["lo"]])
    hi = np.array([float(Fraction(v)) for v in box["hi"]])
    rng = np.random.default_rng(5)
    starts = np.vstack([sample_region(s.initial, rng, 10),
                        [[a, b] for a in (-0.4, 0.4) for b in (-0.4, 0.4)]])
    assert not _simulate_weights(s, bnn, lo, hi, rng, starts)


def test_weights_far_outside_W_find_violations(lds_full):
    """The falsifier is not vacuous: far outside W (r = 12) some trajectory leaves safely."""
    s, bnn, cert, stats = lds_full
    mu, sd = bnn.mean_vector(), bnn.std_vector()
    rng = np.random.default_rng(6)
    starts = [[a, b] for a in (-0.4, 0.4) for b in (-0.4, 0.4)]
    assert _simulate_weights(s, bnn, mu - 12 * sd, mu + 12 * sd, rng, starts * 5, switch=3.0)


# the network route end to end (acceptance, tampering): tests/test_band_homotopy.py


@pytest.mark.parametrize("name", ["unstable_lds", "pendulum_all", "chesi_4d"])
def test_network_jacobian_encloses_finite_differences(name):
    """Both interval derivatives of the network (numpy and the checker's mpmath) contain
    central differences at random points and weights of the box (away from relu kinks)."""
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    W = network_bounds.weight_box(bnn, Fraction(1))
    rng = np.random.default_rng(1)
    box = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    lo = rng.uniform(box[:, 0], box[:, 1] - 0.2, size=(5, s.n))
    hi = lo + 0.2
    J = network_bounds.network_jacobian(bnn, W, lo, hi)
    cert = {"weights": {"network": network_json(bnn)}}
    N = network.parse_network(cert["weights"]["network"], s.n)
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    Wiv = network.iv_network(N, [m - s_ for m, s_ in zip(mu, sd)], [m + s_ for m, s_ in zip(mu, sd)])
    for b in range(len(lo)):
        X = [arithmetic.span_interval(Fraction(a), Fraction(c)) for a, c in zip(lo[b], hi[b])]
        Jc = network.iv_jacobian(N, Wiv, X)
        for _ in range(20):
            w = rng.uniform(bnn.mean_vector() - bnn.std_vector(), bnn.mean_vector() + bnn.std_vector())
            params = bnn.params_from_vector(w)
            x = rng.uniform(lo[b] + 1e-3, hi[b] - 1e-3)
            for k in range(s.n):
                e = np.zeros(s.n)
                e[k] = 1e-6
                d = (bnn.forward((x + e)[None], params)[0] - bnn.forward((x - e)[None], params)[0]) / 2e-6
                assert J[k][0][b] - 1e-6 <= d <= J[k][1][b] + 1e-6
                a_, c_ = (float(mpmath.mpf(v)) for v in Jc[k])
                assert a_ - 1e-6 <= d <= c_ + 1e-6



@pytest.mark.parametrize("name,kept", [("pendulum_all", 10**6), ("chesi_4d", 10**6), ("chesi_4d", 0)])
def test_activation_patterns_give_the_full_networks_values(name, kept, monkeypatch):
    """The checker's per-pattern network (the Jacobian once per activation pattern, the units
    inactive on the leaf left out) gives iv_forward and iv_jacobian's values bit for bit, on
    the leaf and at its midpoint, with a fixed layer (pendulum_all) and without one, on leaves
    small enough for inactive units and large enough for straddling ones; with no room to
    keep patterns (kept = 0 entries), each leaf's is made for it alone, with the same values."""
    monkeypatch.setattr(network, "MAX_PATTERN_ENTRIES", kept)
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    N = network.parse_network(network_json(bnn), s.n)
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    Wiv = network.iv_network(N, [m - s_ for m, s_ in zip(mu, sd)], [m + s_ for m, s_ in zip(mu, sd)])
    patterns = network.Patterns(N, Wiv)
    rng = np.random.default_rng(3)
    box = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    kinds = set()
    for width in (0.01, 0.1, 1.0) * 40:
        lo = rng.uniform(box[:, 0], box[:, 1] - width)
        X = [arithmetic.span_interval(Fraction(a), Fraction(a + width)) for a in lo]
        hidden = network.iv_hidden(N, Wiv, X)
        pattern = patterns.of(len(X), *hidden[:2])
        assert pattern.forward(hidden[2]) == network.iv_forward(N, Wiv, X, hidden)
        assert pattern.J == network.iv_jacobian(N, Wiv, X, hidden)
        C = [(m, m) for m in map(arithmetic.midpoint, X)]
        assert pattern.at_point(C) == network.iv_forward(N, Wiv, C)
        kinds |= set(hidden[1])
    assert len(kinds) == 3                                   # on, off and straddling units
    assert 0 < len(patterns.seen) < 120 if kept else not patterns.seen   # shared, or none kept


@pytest.mark.parametrize("name", ["pendulum_all", "chesi_4d"])
def test_the_exact_hidden_layer_lies_inside_the_rounded_one_and_bounds_the_network(name):
    """The checker's hidden layer is summed exactly, not rounded: its relu' ranges are the
    rounded layer's, its output interval lies inside the one the rounded layer gives (z1
    rounded outward, relu, the output's exact sum rounded once) and contains the network's
    float values at sampled points of the leaf and weights of the box."""
    from certsym.checker.kernel import rounded
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    N = network.parse_network(network_json(bnn), s.n)
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    Wiv = network.iv_network(N, [m - s_ for m, s_ in zip(mu, sd)], [m + s_ for m, s_ in zip(mu, sd)])
    rng = np.random.default_rng(4)
    box = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    tighter = 0
    for width in (0.01, 0.1, 1.0) * 30:
        lo = rng.uniform(box[:, 0], box[:, 1] - width)
        X = [arithmetic.span_interval(Fraction(a), Fraction(a + width)) for a in lo]
        d0, d1, h = network.iv_hidden(N, Wiv, X)
        h0 = X if N.fixed is None else [arithmetic.relu(z) for z in Wiv["Lf"](X)]
        z1 = Wiv["L0"](h0)                                        # the rounded layer
        assert d1 == [arithmetic.drelu(z) for z in z1] and isinstance(h, tuple)
        assert [arithmetic.relu(z) for z in z1] == [arithmetic.relu(z) for z in rounded(*Wiv["L0"].exact(h0))]
        U, Ur = network.iv_forward(N, Wiv, X), Wiv["L1"]([arithmetic.relu(z) for z in z1])[0]
        a, b, ar, br = (arithmetic.frac(e) for e in (*U, *Ur))
        assert ar <= a <= b <= br
        tighter += (ar, br) != (a, b)
        for _ in range(10):
            w = rng.uniform(bnn.mean_vector() - bnn.std_vector(), bnn.mean_vector() + bnn.std_vector())
            x = rng.uniform(lo, lo + width)
            u = bnn.forward(x[None], bnn.params_from_vector(w))[0]
            assert a - 1e-9 <= u <= b + 1e-9
    assert tighter > 0


def test_a_leaf_independent_dBb_is_computed_once_with_every_leafs_value():
    """chesi_4d (quadratic B, constant F1): the checker computes dBb_k of the cond mean-value
    form once; on the certificate's cond leaves it equals the per-leaf sum, and the mean-value
    form is the same value without it."""
    import json
    from certsym.checker import problem
    from certsym.checker.kernel import idot
    cert = json.loads((BENCH.parents[1] / "certificates" / "chesi_4d.json").read_text())
    w = cert["weights"]
    prob, N = problem.build(cert), network.parse_network(w["network"], 4)
    tests = checker_cover.LeafTests(prob, N, w["target"])
    assert tests.dBb is not None
    box = w["boxes"][0]
    Wiv = network.iv_network(N, [Fraction(v) for v in box["lo"]], [Fraction(v) for v in box["hi"]])
    leaves = checker_cover.parse_cover(box["cover"], prob.bbox, 4, len(prob.lie[0]), w["target"], "cover")
    cond = [[(c[2], c[3]) for c in X] for X, reason in leaves if reason == "cond"][::500]
    patterns, once = network.Patterns(N, Wiv), tests.dBb
    for X in cond:
        pw = tests.pc.compute(X)
        hidden = network.iv_hidden(N, Wiv, X)
        pattern = patterns.of(4, *hidden[:2])
        U = pattern.forward(hidden[2])
        A, Bb, D, F0s, F1s = tests.affine(pw)
        assert [idot(arithmetic.ZERO, dBb) for _, dBb in tests.gradient_terms(pw, D, F0s, F1s)] == once
        mv = tests.cond_mean_value(X, pw, Bb, D, F0s, F1s, U, pattern)
        tests.dBb = None
        assert tests.cond_mean_value(X, pw, Bb, D, F0s, F1s, U, pattern) == mv
        tests.dBb = once
    assert len(cond) > 40


def test_b_leaves_give_the_same_answer_whichever_form_is_tried_first():
    """A B>0 / B<0 leaf discharges when the natural extension or the mean-value form decides
    its sign (their intersection's end): the checker tries first the form that decided the
    chunk's last B leaf. On chesi_4d's B leaves, and on the same leaves with the sign claimed
    wrongly (every one fails), both orders give the same answer and the same reason."""
    import json
    from certsym.checker import problem
    cert = json.loads((BENCH.parents[1] / "certificates" / "chesi_4d.json").read_text())
    w = cert["weights"]
    prob, N = problem.build(cert), network.parse_network(w["network"], 4)
    tests = checker_cover.LeafTests(prob, N, w["target"])
    box = w["boxes"][0]
    Wiv = network.iv_network(N, [Fraction(v) for v in box["lo"]], [Fraction(v) for v in box["hi"]])
    leaves = checker_cover.parse_cover(box["cover"], prob.bbox, 4, len(prob.lie[0]), w["target"], "cover")
    B = [([(c[2], c[3]) for c in X], reason) for X, reason in leaves if reason in ("B>0", "B<0")][::40]
    flipped = {"B>0": "B<0", "B<0": "B>0"}
    answers = {}
    for first in (False, True):
        state = checker_cover.ChunkState(N, Wiv)
        got = []
        for X, reason in B:
            for r in (reason, flipped[reason]):
                state.mean_value_first = first
                got.append(tests.check(r, X, Wiv, state))
        answers[first] = got
    assert answers[False] == answers[True]
    assert answers[False][0::2] == [None] * len(B) and all(answers[False][1::2]) and len(B) > 300


def _mean_value_loops(t, bnn, W, lo, hi, b, U):
    """cond_mean_value's formula as plain loops over k and i (each polynomial alone on the
    boxes): the reference of its vectorized sums."""
    iadd, imul, N = intervals.iadd, intervals.imul, lo.shape[0]
    c = intervals.midpoints(lo, hi)
    ac, bc = t.affine_parts(c, c)
    g = iadd(ac, imul(bc, network_bounds.network_range(bnn, W, c, c)))
    J = network_bounds.network_jacobian(bnn, W, lo, hi)
    R = lambda r: (np.full(N, r[0]), np.full(N, r[1]))        # noqa: E731
    F0 = [iadd(t.F0[i](lo, hi), R(t.R0[i])) for i in range(t.n)]
    F1 = [iadd(t.F1[i](lo, hi), R(t.R1[i])) for i in range(t.n)]
    for k in range(t.n):
        da = db = (np.zeros(N), np.zeros(N))
        for i in range(t.n):
            H = t.ddB[i][k](lo, hi)
            da = iadd(da, iadd(imul(H, F0[i]), imul(t.dB[i](lo, hi), t.dF0[i][k](lo, hi))))
            db = iadd(db, iadd(imul(H, F1[i]), imul(t.dB[i](lo, hi), t.dF1[i][k](lo, hi))))
        G = iadd(iadd(da, imul(db, U)), imul(b, J[k]))
        g = iadd(g, imul(G, (intervals.down(lo[:, k] - c[:, k]), intervals.up(hi[:, k] - c[:, k]))))
    return g[0]


def test_mean_value_forms_are_sound_and_used(lds_full):
    """B_range and the condition's mean-value form bound sampled values from below; on the
    real certificate, some leaves are discharged only by the mean-value form, and the
    checker's own mean-value test accepts them."""
    s, bnn, cert, stats = lds_full
    lie = [P.from_sympy(g, s.xs) for g in s.lie_region()[0]]
    tests = leaf_tests.LeafTests(cert["barrier"], s.n, lie, "state-wise")
    box0 = cert["weights"]["boxes"][0]
    W = network_bounds.weight_box(bnn, lo_vec=[Fraction(v) for v in box0["lo"]], hi_vec=[Fraction(v) for v in box0["hi"]])
    rng = np.random.default_rng(2)
    lo = rng.uniform(-0.5, 0.4, size=(400, s.n))
    hi = lo + rng.uniform(0.001, 0.1, size=(400, s.n))
    Blo, Bhi = tests.B_range(lo, hi)
    a, b = tests.affine_parts(lo, hi)
    U = network_bounds.network_range(bnn, W, lo, hi)
    mv = tests.cond_mean_value(bnn, W, lo, hi, b[0], b[1], U[0], U[1])
    natural = intervals.iadd(a, intervals.imul(b, U))[0]
    assert np.array_equal(mv, _mean_value_loops(tests, bnn, W, lo, hi, b, U))
    for k in range(len(lo)):
        X = rng.uniform(lo[k], hi[k], size=(50, s.n))
        Bv = tests.B(X, X)
        assert (Bv[0] >= Blo[k] - 1e-12).all() and (Bv[1] <= Bhi[k] + 1e-12).all()
        ax, bx = tests.affine_parts(X, X)
        g = intervals.iadd(ax, intervals.imul(bx, network_bounds.network_range(bnn, W, X, X)))[0]
        assert (g >= mv[k] - 1e-9).all()
    assert np.flatnonzero((natural <= 0) & (mv > 1e-9)).size > 0, "the mean-value form never helps"
    # the certificate has 'cond' leaves that only the mean-value form discharges, and the
    # checker (its own mpmath mean-value test) accepts them all
    cover = box0["cover"]
    bbox = [(Fraction(a), Fraction(b)) for a, b in cover["root"]]
    leaves = checker_cover.parse_cover(cover, bbox, s.n, len(lie), "state-wise", "cover")
    cond = [X for X, reason in leaves if reason == "cond"]
    l = np.array([[float(c[0]) for c in X] for X in cond])
    h = np.array([[float(c[1]) for c in X] for X in cond])
    a, b = tests.affine_parts(l, h)
    nat = intervals.iadd(a, intervals.imul(b, network_bounds.network_range(bnn, W, l, h)))[0]
    assert (nat <= 0).sum() > 0
    assert check_certificate(cert)["verdict"] == "ACCEPT"


def test_outward_rounding_is_at_least_nextafter_and_at_most_two_floats():
    """intervals.down/up (the generator's fast outward rounding): for every float64, including
    0, subnormals, the ends of the range, infinities and nan, down(x) <= nextafter(x, -inf) and at
    most two floats below x (three near the subnormals); up mirrored; scalars as arrays."""
    with np.errstate(all="ignore"):   # overflow to inf and inf - inf are part of the test
        rng = np.random.default_rng(7)
        tiny, big = 5e-324, np.finfo(np.float64).max
        special = np.array([0.0, tiny, -tiny, 3 * tiny, 2.0 ** -1022, -(2.0 ** -1022), 2.0 ** -1000, 1.0, -1.0,
                            2.0, 0.5, big, -big, np.inf, -np.inf, 2.0 ** 1023, -(2.0 ** 1023)])
        x = np.concatenate([special, rng.normal(size=20000) * 10.0 ** rng.integers(-320, 308, 20000),
                            rng.integers(-2**62, 2**62, 20000).view(np.float64)])
        x = x[~np.isnan(x)]
        for f, way in ((intervals.down, -np.inf), (intervals.up, np.inf)):
            got, one = f(x), np.nextafter(x, way)
            two = np.nextafter(one, way)
            three = np.nextafter(two, way)
            assert ((got <= one) if way < 0 else (got >= one)).all()
            normal = np.abs(x) >= 2.0 ** -1000    # near the subnormals, eta can add one more float
            assert (((got >= two) if way < 0 else (got <= two)) | ~normal).all()
            assert ((got >= three) if way < 0 else (got <= three)).all()
            assert all(f(float(v)) == g for v, g in zip(x[:200], got[:200]))
            assert np.isnan(f(np.array([np.nan]))).all()
        assert intervals.down(np.inf) == big and intervals.up(-np.inf) == -big
        assert intervals.down(np.float32(1.0)) == np.nextafter(np.float32(1.0), np.float32(-np.inf))


@pytest.mark.parametrize("name", ["pendulum_all", "chesi_4d"])
def test_sensitivities_are_the_weight_gradients_at_the_mean(name):
    """radius.sensitivities (forward-mode autograd, one pass per weight) is max over the points
    of |d pi / d w_k| sigma_k: against central differences of the numpy forward pass in every
    weight (points away from relu kinks, with and without a fixed first layer)."""
    from certsym.phase2.radius import sensitivities
    s = load_system(BENCH / f"{name}.toml")
    bnn = BNN.load(s.weights_path, s.n)
    box = np.array([[float(a), float(b)] for a, b in s.domain.bounding_box()])
    pts = np.random.default_rng(4).uniform(box[:, 0], box[:, 1], size=(40, s.n))
    g = sensitivities(bnn, pts)
    w0, h = bnn.mean_vector(), 1e-6
    ref = np.zeros(bnn.n_bayes)
    for k in range(bnn.n_bayes):
        e = np.zeros(bnn.n_bayes)
        e[k] = h
        up_, dn = (bnn.forward(pts, bnn.params_from_vector(w0 + d)) for d in (e, -e))
        ref[k] = np.abs((up_ - dn) / (2 * h)).max()
    assert np.allclose(g, ref * bnn.std_vector(), rtol=1e-5, atol=1e-9)
