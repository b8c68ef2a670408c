"""The network-aware route: a barrier B chosen for the network itself, not for p +- gamma.

The phase-1 barrier is built for the tube p +- gamma, and p fits the network only roughly;
on several benchmarks that B is not a barrier for the network at all. Here B is searched
directly against the network's output range over weight boxes W(r) = mu +- r sigma:
first a linear program at sampled states for the mean network (untrusted, a hint) with
    grad B(x) . f(x, u) - lambda * B(x) >= t  for u = pi_mu(x)
(search, with a trust-region refit when no constant lambda works), B >= t on Theta samples
and B <= -t on X_u samples; then the radius homotopy of band_lp.py, in which the rigorous
cover of phase 2 judges B at every radius and its open leaves become samples. Afterwards
B >= eps on Theta and B <= -eps on X_u are proved by exact SOS identities (phase 1's
machinery) and the level-set condition by the rigorous cover of phase 2 (target state-wise);
the certificate records this route as barrier.level_set = "cover".
"""

from __future__ import annotations

import itertools
import time
from fractions import Fraction

import numpy as np
import sympy as sp

from tqdm import tqdm

from certsym import progress
from certsym.deadline import hard
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.io.system import System, dynamics_function, sample_region
from certsym.phase1 import exact as X
from certsym.phase1.problem import make_problem, scaling
from certsym.phase1.proof import MARGIN, barrier_section, prove_set_claims
from certsym.phase2.cover import build_cover, cover_root
from certsym.phase2.leaf_tests import LeafTests
from certsym.phase2.network_bounds import network_range, weight_box
from certsym.phase2.section import certify_weights
from certsym.poly import polynomial as P
from certsym.routes import band_lp
from certsym.routes.lp_rows import linprog_rows
from certsym.version import __version__


class Samples:
    """Sampled states (x coordinates) of the Lie region, Theta and X_u."""

    def __init__(self, system: System, rng, n_lie: int):
        self.system = system
        box = np.array([[float(a), float(b)] for a, b in system.lie_bounding_box()])
        self.box = box
        lie_i, lie_e = system.lie_region()
        if lie_e:
            raise NotCertified(f"{system.name}: the network route needs a Lie region without "
                               "equalities")
        self.lie_tests = [sp.lambdify([system.xs], g, "numpy") for g in lie_i]
        self.lie = self._in_lie(rng.uniform(box[:, 0], box[:, 1], size=(n_lie, system.n)))
        self.theta = np.vstack([sample_region(system.initial, rng, 1600),
                                self._corners(system.initial)])
        if system.initial.kind == "ball":
            c = np.array([float(v) for v in system.initial.center])
            d = rng.normal(size=(1600, len(c)))
            self.theta = np.vstack([self.theta, c + float(system.initial.radius) * d
                                    / np.linalg.norm(d, axis=1, keepdims=True)])
        self.unsafe = self._unsafe_samples(rng, 400)

    def add_initial_rim(self, per_edge: int = 161, cap: int = 8000) -> None:
        """Theta's boundary, densely: a box's edges (per_edge points each, fewer when the
        edges would give more than cap points), a ball's sphere (cap points). A barrier whose
        zero set passes close to Theta needs them: between sparse samples B may dip below 0
        on Theta, and the exact initial-set claim then fails (unstable_lds_all, session 10)."""
        region, n = self.system.initial, self.system.n
        rng = np.random.default_rng(1)
        if region.kind == "box":
            box = [(float(a), float(b)) for a, b in region.box]
            edges = [(i, rest) for i in range(n)
                     for rest in itertools.product(*[box[j] for j in range(n) if j != i])]
            k = max(3, min(per_edge, cap // max(len(edges), 1)))
            rim = []
            for i, rest in edges:
                E = np.empty((k, n))
                E[:, [j for j in range(n) if j != i]] = rest
                E[:, i] = np.linspace(box[i][0], box[i][1], k)
                rim.append(E)
            rim = np.vstack(rim)
        elif region.kind == "ball":
            c = np.array([float(v) for v in region.center])
            d = rng.normal(size=(cap, n))
            rim = c + float(region.radius) * d / np.linalg.norm(d, axis=1, keepdims=True)
        else:
            return
        self.theta = np.vstack([self.theta, rim])

    def _in_lie(self, Xs):
        ok = np.ones(len(Xs), bool)
        for g in self.lie_tests:
            ok &= np.broadcast_to(np.asarray(g(list(Xs.T)), float), ok.shape) >= 0
        return Xs[ok]

    @staticmethod
    def _corners(region):
        if region.kind != "box":
            return np.zeros((0, len(region.box or region.center)))
        return np.array([c for c in itertools.product(*[(float(a), float(b))
                                                        for a, b in region.box])])

    def _unsafe_samples(self, rng, k):
        dom = np.array([[float(a), float(b)] for a, b in self.system.domain.bounding_box()])
        out = []
        for region in self.system.unsafe:
            if region.kind == "outside_box":
                for i, (lo, hi) in enumerate(region.box):
                    for side, end in ((float(lo), dom[i, 0]), (float(hi), dom[i, 1])):
                        Xs = rng.uniform(dom[:, 0], dom[:, 1], size=(k, len(dom)))
                        Xs[:, i] = side        # the face: B < 0 there keeps B = 0 inside
                        out.append(Xs)
                        if end != side:        # and the slab beyond it (the claim's set)
                            Ys = rng.uniform(dom[:, 0], dom[:, 1], size=(k, len(dom)))
                            Ys[:, i] = rng.uniform(min(side, end), max(side, end), size=k)
                            out.append(Ys)
            elif region.kind in ("box", "ball"):
                out.append(sample_region(region, rng, 4 * k))
                if region.kind == "box":
                    out.append(self._corners(region))
                else:   # the sphere itself
                    c = np.array([float(v) for v in region.center])
                    d = rng.normal(size=(4 * k, len(c)))
                    out.append(c + float(region.radius) * d / np.linalg.norm(d, axis=1, keepdims=True))
            else:
                raise NotCertified(f"{self.system.name}: the network route samples box, ball "
                                   "and outside_box unsafe sets only")
        return np.vstack(out)


class NetworkBarrierLP:
    """The sampled LP in scaled coordinates y = (x - c)/s."""

    def __init__(self, system: System, bnn, deg_B: int, samples: Samples):
        self.system, self.bnn, self.deg_B = system, bnn, deg_B
        self.center, self.scale = scaling(system)
        self.c = np.array([float(v) for v in self.center])
        self.s = np.array([float(v) for v in self.scale])
        self.basis = P.monomials(system.n, deg_B)
        self.f = dynamics_function(system)
        self.samples = samples
        self.smooth = False      # band LPs: the second stage, least coefficients (band_lp.band_lp)
        f0, f1 = [], []
        for expr in system.dynamics:
            f0.append(sp.lambdify([system.xs], expr.subs(system.u, 0), "numpy"))
            f1.append(sp.lambdify([system.xs], sp.diff(expr, system.u), "numpy"))
        self.f0, self.f1 = f0, f1

    def y(self, Xs):
        return (Xs - self.c) / self.s

    def features(self, Xs):
        """m_c(y) and d m_c/dy_i at the points."""
        Y = self.y(Xs)
        E = np.array(self.basis)
        n = self.system.n
        # Y_i^k for k <= deg B, each once (np.power of the points' coordinates), then gathered
        # per monomial: Y ** E up to an ulp (numpy's power of long arrays rounds differently),
        # with no power per point and monomial (the Newton projections of degree 8 in 3-D took
        # minutes)
        P = Y.T[None, :, :] ** np.arange(int(E.max(initial=0)) + 1)[:, None, None]   # (k, i, point)

        def monomials(Ex):
            return np.prod(np.stack([P[Ex[:, i], i, :].T for i in range(n)], axis=2), axis=2)

        M = monomials(E)
        G = np.zeros((len(Y), len(self.basis), n))
        for i in range(n):
            Ei = E.copy()
            Ei[:, i] = np.maximum(Ei[:, i] - 1, 0)
            G[:, :, i] = E[None, :, i] * monomials(Ei)
        return M, G

    def drift(self, Xs):
        """f0 and f1 at the points, in y units (dy/dt = f / s)."""
        F0 = np.stack([np.broadcast_to(np.asarray(g(list(Xs.T)), float), (len(Xs),)) for g in self.f0], 1)
        F1 = np.stack([np.broadcast_to(np.asarray(g(list(Xs.T)), float), (len(Xs),)) for g in self.f1], 1)
        return F0 / self.s, F1 / self.s

    def zero_set_points(self, bvec, k: int = 3000, rng=None):
        """Points of the Lie region on {B = 0} (Newton projection of random points)."""
        rng = rng or np.random.default_rng(0)
        box = self.samples.box
        Xs = rng.uniform(box[:, 0], box[:, 1], size=(4 * k, self.system.n))
        for _ in range(12):
            M, G = self.features(Xs)
            v = M @ bvec
            g = np.einsum("kci,c->ki", G, bvec) / self.s      # dB/dx
            Xs = Xs - (v / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
            Xs = np.clip(Xs, box[:, 0], box[:, 1])
        M, _ = self.features(Xs)
        on = np.abs(M @ bvec) < 1e-6
        return self.samples._in_lie(Xs[on])[:k]

    def refine(self, r: float, B0: dict, rounds: int = 8, rho: float = 0.15, log=None):
        """Trust-region LP: B stays within rho of B_prev at every sample, so its zero set
        lies where |B_prev| <= rho; the level-set condition is imposed on that band
        (lambda = 0 there), sampled densely by projecting onto the zero set of B_prev.
        Returns (B, t) of the last round."""
        W = weight_box(self.bnn, Fraction(r).limit_denominator(2 ** 20))
        Mt, _ = self.features(self.samples.theta)
        Mu, _ = self.features(self.samples.unsafe)
        tc = np.array([(float(a_) + float(b_)) / 2 for a_, b_ in self.system.initial.bounding_box()])
        Mc, _ = self.features(tc[None, :])
        nb = len(self.basis)
        bprev = np.array([B0.get(e, 0.0) for e in self.basis])
        c0 = float((Mc @ bprev)[0])
        bprev = bprev / c0 if c0 > 0 else bprev
        t = -np.inf
        for k in range(rounds):
            progress.detail(f"trust-region LP at r = {r:.3f}, round {k + 1} of {rounds}")
            lie = np.vstack([self.samples.lie, self.zero_set_points(bprev)])
            ulo, uhi = network_range(self.bnn, W, lie, lie)
            M, G = self.features(lie)
            F0, F1 = self.drift(lie)
            a = np.einsum("kci,ki->kc", G, F0)
            b = np.einsum("kci,ki->kc", G, F1)
            v = M @ bprev
            band = np.abs(v) <= 1.5 * rho
            if not band.any():
                break
            rows = np.vstack([a[band] + b[band] * ulo[band, None], a[band] + b[band] * uhi[band, None]])
            A_ub = np.vstack([np.hstack([-rows, np.ones((len(rows), 1))]),
                              np.hstack([-Mt, np.ones((len(Mt), 1)) * 0.1]),
                              np.hstack([Mu, np.ones((len(Mu), 1)) * 0.1]),
                              np.hstack([M, np.zeros((len(M), 1))]),
                              np.hstack([-M, np.zeros((len(M), 1))])])
            b_ub = np.r_[np.zeros(len(rows) + len(Mt) + len(Mu)), v + rho, rho - v]
            res = linprog_rows(np.r_[np.zeros(nb), -1.0], A_ub, b_ub,
                               A_eq=np.hstack([Mc, np.zeros((1, 1))]), b_eq=[1.0],
                               bounds=[(-100, 100)] * nb + [(None, 1.0)])
            if res.status != 0:
                break
            bprev, t = res.x[:nb], float(res.x[-1])
            if log:
                log(f"  trust-region LP r = {r:.3f} round {k + 1}: margin {t:.3g} "
                    f"({int(band.sum())} band samples)")
            if t > 0.05:
                break
        return dict(zip(self.basis, bprev)), t

    def solve(self, r: float, lam: float, extra_lie=None):
        progress.detail(f"LP at r = {r:.3f}, lambda = {lam:g}")
        lie = self.samples.lie if extra_lie is None else np.vstack([self.samples.lie, extra_lie])
        W = weight_box(self.bnn, Fraction(r).limit_denominator(2 ** 20))
        ulo, uhi = network_range(self.bnn, W, lie, lie)
        M, G = self.features(lie)
        F0, F1 = self.drift(lie)
        a = np.einsum("kci,ki->kc", G, F0)
        b = np.einsum("kci,ki->kc", G, F1)
        rows = [a + b * ulo[:, None] - lam * M, a + b * uhi[:, None] - lam * M]
        Mt, _ = self.features(self.samples.theta)
        Mu, _ = self.features(self.samples.unsafe)
        A_lie = np.vstack(rows)
        nb = len(self.basis)
        # variables [b (nb), t]; constraints as A_ub x <= b_ub
        A_ub = np.vstack([np.hstack([-A_lie, np.ones((len(A_lie), 1))]),
                          np.hstack([-Mt, np.ones((len(Mt), 1))]),
                          np.hstack([Mu, np.ones((len(Mu), 1))])])
        b_ub = np.zeros(len(A_ub))
        # normalization: B at the centre of Theta is 1
        tc = np.array([(float(a_) + float(b_)) / 2 for a_, b_ in self.system.initial.bounding_box()])
        Mc, _ = self.features(tc[None, :])
        A_eq = np.hstack([Mc, np.zeros((1, 1))])
        bounds = [(-100, 100)] * nb + [(None, 1.0)]
        res = linprog_rows(np.r_[np.zeros(nb), -1.0], A_ub, b_ub, A_eq=A_eq, b_eq=[1.0], bounds=bounds)
        if res.status != 0:
            return None, -np.inf
        return dict(zip(self.basis, res.x[:nb])), float(res.x[-1])


def seed_in_y(system: System, expr: sp.Expr, deg_B: int) -> dict:
    """A seed barrier given in x (a polynomial of degree <= deg_B, generator.seed_barrier) as the
    LP's coefficients in y = (x - c)/s: {exponents: float}."""
    center, scale = scaling(system)
    B_y = P.affine_substitution(P.from_sympy(expr, system.xs, "the seed barrier"), center, scale)
    if P.total_degree(B_y) > deg_B:
        raise CertsymError(f"the seed barrier has degree {P.total_degree(B_y)}, over deg B = {deg_B}")
    return {e: float(c) for e, c in P.to_terms(B_y).items()}


def barrier_in_x(B_y: dict, center, scale, n: int):
    """Round the LP's B (y coordinates) to dyadics and map it to x exactly."""
    poly = P.context(n).from_dict({e: X.round_dyadic(c, 30) for e, c in B_y.items()
                                   if X.round_dyadic(c, 30) != 0})
    return poly, P.inverse_affine_substitution(poly, center, scale)


def search(system: System, bnn, deg_B: int, log, seed: int = 0, n_lie: int | None = None,
           lambdas=(-0.2, -1.0, -3.0, -10.0, -30.0), t_min: float = 1e-4, r_max: float = 8.0,
           steps: int = 9, deadline: float | None = None):
    """Bisection on r of the sampled LP; returns [(r, lam, B_y)] best first."""
    late = lambda: deadline is not None and time.time() > deadline
    rng = np.random.default_rng(seed)
    n_lie = n_lie or {1: 2000, 2: 8000, 3: 20000, 4: 30000}.get(system.n, 40000)
    progress.phase(f"network route: sampling the Lie region, Theta and X_u ({n_lie} states)")
    samples = Samples(system, rng, n_lie)
    lp = NetworkBarrierLP(system, bnn, deg_B, samples)
    progress.phase("network route: the sampled LP for B (bisection on r)")
    results = []
    scored = []
    for lam in lambdas:
        B, t = lp.solve(0.0, lam)
        log(f"  network LP r = 0, lambda = {lam:g}: margin {t:.3g}")
        if B is not None and t > t_min:
            scored.append((t, lam, B))
        if late():
            break
    if not scored and late():
        raise NotCertified(f"{system.name}: the time budget ran out during the sampled LP for B "
                           f"(degree {deg_B}, {len(samples.lie)} states; each LP is stopped at it)")
    scored.sort(key=lambda z: -z[0])
    if scored:
        results.append((0.0, scored[0][1], scored[0][2]))
    lambdas = [lam for _, lam, _ in scored]
    if not scored:
        # no constant lambda works on all samples: refine the best candidate in a band
        # around its zero set (trust region), then grow r with warm starts
        best = None
        for lam in (-1.0, -3.0, -10.0):
            B, t = lp.solve(0.0, lam)
            if B is not None and (best is None or t > best[1]):
                best = (B, t)
        if best is None:
            raise NotCertified(f"{system.name}: the sampled LP failed")
        B, t = lp.refine(0.0, best[0], log=log)
        if t <= t_min:
            raise NotCertified(f"{system.name}: no degree-{deg_B} barrier found for the mean "
                               f"network even at the samples (trust-region LP margin {t:.3g})")
        results.append((0.0, None, B))
        lo, hi = 0.0, r_max
        for _ in range(steps):
            if late():
                break
            mid = (lo + hi) / 2
            Bm, tm = lp.refine(mid, results[-1][2])
            log(f"  trust-region LP r = {mid:.3f}: margin {tm:.3g}")
            if tm > t_min:
                results.append((mid, None, Bm))
                lo = mid
            else:
                hi = mid
        return sorted(results, key=lambda z: -z[0]), lp
    lo, hi = 0.0, r_max
    for _ in tqdm(range(steps), desc="network LP radius", unit="step", leave=False, disable=None):
        if late():
            break
        mid = (lo + hi) / 2
        found = None
        for lam in lambdas:
            B, t = lp.solve(mid, lam)
            if B is not None and t > t_min:
                found = (mid, lam, B)
                break
        log(f"  network LP r = {mid:.3f}: {'feasible' if found else 'infeasible'}")
        if found:
            results.append(found)
            lo = mid
        else:
            hi = mid
    return sorted(results, key=lambda z: -z[0]), lp


class BandStage:
    """The homotopy at one degree of B: the scaled problem (Taylor models, set claims), the
    band LP's samples and basis, the cover as the judge, the certificate of a verified step."""

    def __init__(self, system, bnn, deg, taylor_degree, seed, max_boxes, log, smooth: bool = False):
        n = self.n = system.n
        self.system, self.bnn, self.deg, self.taylor_degree, self.log = system, bnn, deg, taylor_degree, log
        zero = P.context(n).from_dict({})
        self.prob = make_problem(system, zero, deg, taylor_degree)
        self.models = barrier_section(system, self.prob, None, None, zero, [])["dynamics_models"]
        self.lie_ineqs = [P.from_sympy(g, system.xs) for g in system.lie_region()[0]]
        self.root = cover_root(system)
        samples = Samples(system, np.random.default_rng(seed + 2), BAND_SAMPLES.get(n, 40000))
        self.lp = NetworkBarrierLP(system, bnn, deg, samples)
        self.lp.smooth = smooth      # the continuation at a higher degree uses the second stage
        self.budget = min(max_boxes, VERIFY_BOXES.get(n, 200_000))
        # dense states of Theta and X_u (in the domain) for the float sign check of verify
        rng = np.random.default_rng(seed + 3)
        self.dense_theta = np.vstack([sample_region(system.initial, rng, SIGN_CHECK_STATES),
                                      Samples._corners(system.initial)])
        self.dense_unsafe = samples._unsafe_samples(rng, SIGN_CHECK_STATES)
        # the band LPs' own dense sign rows (states independent of the check's), as many per
        # face and slab as LP_SIGN_ENTRIES allows: with 400 per slab the LP's B had bumps of the
        # wrong sign between them, and 9 counterexample rounds of new bumps used up the start
        # at r = 0 (pendulum_all, degree 8, session 18); from degree 6 on only (with them at
        # degree 4 too, bench certified neither unstable_lds nor pendulum within 300 s)
        k = _dense_rows(system, samples, len(self.lp.basis)) if deg >= DENSE_ROWS_FROM_DEGREE else 0
        if k:
            rng_lp = np.random.default_rng(seed + 4)
            samples.theta = np.vstack([samples.theta, sample_region(system.initial, rng_lp, k)])
            samples.unsafe = np.vstack([samples.unsafe, samples._unsafe_samples(rng_lp, k)])

    def coefficients(self, B: dict) -> np.ndarray:
        return np.array([B.get(e, 0.0) for e in self.lp.basis])

    def sign_failures(self, b) -> tuple:
        """The dense states where B's sign already rules out the exact set claims (B >= eps on
        Theta, B <= -eps on X_u, eps = proof.MARGIN), in float: (on Theta, on X_u)."""
        eps = float(MARGIN)
        t = self.dense_theta[self.lp.features(self.dense_theta)[0] @ b < eps]
        u = self.dense_unsafe[self.lp.features(self.dense_unsafe)[0] @ b > -eps]
        return t, u

    def sign_repair(self, b) -> bool:
        """True if B's sign fails on the dense states (sign_failures); those states (at most
        SIGN_ROWS_ADDED of each set) then join the band LPs' sign rows."""
        bad_t, bad_u = self.sign_failures(b)
        if not (len(bad_t) or len(bad_u)):
            return False
        self.log(f"  B's sign fails at {len(bad_t)} sampled states of Theta and {len(bad_u)} of X_u: "
                 "they join the LP's samples")
        rng = np.random.default_rng(len(self.lp.samples.unsafe))
        pick = lambda Z: Z if len(Z) <= SIGN_ROWS_ADDED else Z[rng.choice(len(Z), SIGN_ROWS_ADDED, replace=False)]  # noqa: E731
        self.lp.samples.theta = np.vstack([self.lp.samples.theta, pick(bad_t)])
        self.lp.samples.unsafe = np.vstack([self.lp.samples.unsafe, pick(bad_u)])
        return True

    def verify(self, b, r):
        """True if the cover at r is complete for B, else the open leaves' centres. First a
        float check of B's sign on dense states of Theta and X_u: where it fails, no set claim
        can be proved, so those states join the band LPs' sign rows (samples.theta,
        samples.unsafe) and the step fails with no counterexample for the condition (the
        LP's sparse X_u samples had missed a positive bump of pendulum_all's B on omega >= 2,
        and every step's set claims then failed, session 17)."""
        if self.sign_repair(b):
            return np.zeros((0, self.n))
        _, B_x = barrier_in_x(dict(zip(self.lp.basis, b)), self.prob.center, self.prob.scale, self.n)
        tests = LeafTests({"B": P.encode(B_x), "dynamics_models": self.models}, self.n, self.lie_ineqs,
                          "state-wise")
        cover = build_cover(tests, self.bnn, weight_box(self.bnn, Fraction(r)), self.root, max_boxes=self.budget)
        return True if cover.complete else cover.open_boxes.mean(axis=2)

    def make_cert(self, b, r, deg_search):
        B_y, B_x = barrier_in_x(dict(zip(self.lp.basis, b)), self.prob.center, self.prob.scale, self.n)
        claims = prove_set_claims(self.prob, B_y, self.log)
        barrier = barrier_section(self.system, self.prob, None, None, B_x, claims)
        return certificate.assemble(barrier, {"generator": f"certsym {__version__}", "route": "network",
                                              "deg_B": self.deg, "deg_B_search": deg_search,
                                              "homotopy_radius": r, "taylor_degree": self.taylor_degree})


def certify(system: System, bnn, deg_B: int = 4, taylor_degree: int = 5, seed: int = 0,
            log=print, max_boxes: int = 200_000, time_budget: float | None = None,
            improve_budget: float | None = None, phase2_time: float | None = None,
            keep_uniform: bool = False, degrees=None, end: float | None = None,
            r_max: float = 8.0, shape: bool = True, seed_barrier: sp.Expr | None = None):
    """The whole network route: a sampled LP for the mean network (search at r = 0), the
    radius homotopy by band LPs judged by the rigorous cover (band_lp) at each degree of
    `degrees` in turn, each continuing from the last verified B (default [deg_B, deg_B + 2]
    up to CONTINUE_UP_TO_N states, else [deg_B]; the continuation uses the band LP's second
    stage, least coefficients, which took oscillator from 3.0 to 3.5 at degree 6), exact
    Theta/X_u claims for the B of the largest verified radius (or the next ones down),
    phase 2 from that radius up. Time limits in seconds: time_budget (the
    search), improve_budget (the homotopy, all degrees), phase2_time; end: a time.time()
    value that no stage starts after (each stage's budget is cut to it); r_max: the largest
    radius the homotopy tries; shape: phase 2 also tries a shaped first box (certify_weights);
    seed_barrier: a polynomial in x of degree <= deg_B that replaces the mean network's LP
    search as the homotopy's start (a hint like any other: it must verify at r = 0 after
    counterexample rounds, and every claim is proved as usual), with Theta's boundary added
    densely to the band LPs' samples (Samples.add_initial_rim).

    Returns the certificate dict (barrier with level_set "cover", and weights)."""
    t0 = time.time()

    def until(budget):
        stop = None if budget is None else time.time() + budget
        return end if stop is None else stop if end is None else min(stop, end)

    if seed_barrier is None:
        stop = until(time_budget)
        with hard(stop):                   # its LPs stop at the search's budget too
            candidates, _ = search(system, bnn, deg_B, log, seed=seed, steps=0, deadline=stop)
    else:
        text = str(seed_barrier)
        log(f"  seed barrier {text if len(text) <= 100 else text[:97] + '...'} (instead of the mean network's LP)")
        candidates = [(0.0, None, seed_in_y(system, seed_barrier, deg_B))]
    degrees = degrees or ([deg_B, deg_B + 2] if system.n <= CONTINUE_UP_TO_N else [deg_B])
    homotopy_end = until(improve_budget)
    if end is not None:    # the set claims and phase 2 keep HOMOTOPY_RESERVE of the route's time
        homotopy_end = min(homotopy_end, end - HOMOTOPY_RESERVE * max(end - t0, 0.0))
    failures = []
    for _, _, B_num in candidates:        # at r = 0 (steps=0): one candidate
        steps, r_ok, B_ok = [], None, B_num
        late = False
        for k, deg in enumerate(degrees):
            # no degree starts after the homotopy's end, whether or not one verified (a degree-10
            # stage of academic_3d began after a failed degree 8, past a 900-s --time-limit)
            if homotopy_end is not None and time.time() > homotopy_end:
                late = True
                break
            stage = BandStage(system, bnn, deg, taylor_degree, seed, max_boxes, log, smooth=k > 0)
            if seed_barrier is not None:
                stage.lp.samples.add_initial_rim()
                stage.lp.proximal = True     # band LPs: the B nearest to the last verified one
            progress.phase(f"network route: radius homotopy by band LPs, degree {deg}")
            found = band_lp.homotopy(stage.lp, stage.coefficients(B_ok), stage.verify, log, r_max=r_max,
                                     deadline=homotopy_end, seed=seed, r_start=r_ok,
                                     step=0.5 if r_ok is None else 0.125,
                                     max_step=2.0 if r_ok is None else 0.5,
                                     min_step=1 / 32 if k == len(degrees) - 1 else 1 / 8)
            log(f"  band homotopy, degree {deg}: verified radii {', '.join(f'{r:.4g}' for r, _ in found)}")
            new = [(r, b, stage) for r, b in found if r_ok is None or r > r_ok]
            steps += new
            if steps:
                r_ok, b_ok, st = steps[-1]
                B_ok = dict(zip(st.lp.basis, b_ok))
        if not steps:
            failures.append("the band LP found no B that the cover verifies for the mean network"
                            + (" before the homotopy's time budget ran out" if late else ""))
            continue
        phase1_s = round(time.time() - t0, 2)
        claims_failed = {}
        for r, b, stage in reversed(steps):
            if end is not None and time.time() > end:
                failures.append("the time limit was reached")
                break
            if claims_failed.get(stage.deg, 0) >= 2 and stage is not steps[0][2]:
                continue        # this degree's set claims fail: on to the B of the degree before
            try:
                cert = stage.make_cert(b, r, deg_B)
            except CertsymError as exc:
                log(f"  band step r = {r:.4g} (degree {stage.deg}): set claims not proved ({exc})")
                failures.append(f"r = {r:.4g}: {exc}")
                claims_failed[stage.deg] = claims_failed.get(stage.deg, 0) + 1
                continue
            cert["meta"]["time_phase1_s"] = phase1_s
            try:
                left = until(phase2_time)
                section, stats = certify_weights(cert, system, bnn, "state-wise", log=log,
                                                 time_budget=None if left is None else max(left - time.time(), 1.0),
                                                 max_boxes=max_boxes, keep_uniform=keep_uniform,
                                                 r_lo=Fraction(r), shape=shape)
            except NotCertified as exc:
                log(f"  band step r = {r:.4g}: phase 2 failed ({exc})")
                failures.append(f"r = {r:.4g}: {exc}")
                continue
            cert["weights"] = section
            cert["meta"]["phase2"] = stats
            return cert
    raise NotCertified(f"{system.name}: network route failed (degrees of B {degrees}): "
                       f"{failures[-1] if failures else 'no candidate'}")


def _dense_rows(system, samples, nb: int) -> int:
    """States per face and slab of X_u (and of Theta) for the band LPs' sign rows: up to
    SIGN_CHECK_STATES, fewer when the rows times the basis would exceed LP_SIGN_ENTRIES."""
    per = len(samples._unsafe_samples(np.random.default_rng(0), 1)) + 1   # rows per state count
    k = min(SIGN_CHECK_STATES, LP_SIGN_ENTRIES // max(per * nb, 1))
    return k if k >= 100 else 0


BAND_SAMPLES = {1: 4000, 2: 20000, 3: 30000, 4: 40000}
DENSE_ROWS_FROM_DEGREE = 6   # B's degree from which the band LPs get dense sign rows
HOMOTOPY_RESERVE = 0.2        # of the route's time (to `end`), kept from the homotopy for the claims and phase 2
LP_SIGN_ENTRIES = 3_000_000   # the band LPs' dense sign rows times the basis size, at most
SIGN_CHECK_STATES = 4000  # BandStage.verify: dense states per face and slab of X_u (x4 for a box or ball), and of Theta
SIGN_ROWS_ADDED = 400     # at most this many failing states of each set join the LP's samples per step
CONTINUE_UP_TO_N = 3     # up to this many states the homotopy continues at degree deg_B + 2
VERIFY_BOXES = {1: 20_000, 2: 60_000, 3: 150_000, 4: 200_000}
