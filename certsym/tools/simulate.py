"""Closed-loop simulation: falsification and testing, never verification.

A simulated trajectory that enters X_u is strong evidence that no certificate exists (it is
reported as such); trajectories that stay safe prove nothing.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from certsym.io.system import Region, System, dynamics_function, sample_region
from certsym.phase2.network_bounds import network_range, weight_box


def _piece_functions(region: Region, xs):
    out = []
    for ineqs, eqs in region.pieces(xs):
        out.append(([sp.lambdify([xs], g, "numpy") for g in ineqs],
                    [sp.lambdify([xs], h, "numpy") for h in eqs]))
    return out


def region_membership(region: Region, xs, tol: float = 1e-9):
    """A float test x in region (within tol), vectorized over points (N, n)."""
    pieces = _piece_functions(region, xs)

    def member(X):
        X = np.atleast_2d(X)
        hit = np.zeros(len(X), bool)
        for ineqs, eqs in pieces:
            ok = np.ones(len(X), bool)
            for g in ineqs:
                ok &= np.broadcast_to(np.asarray(g(list(X.T)), float), ok.shape) >= -tol
            for h in eqs:
                ok &= np.abs(np.broadcast_to(np.asarray(h(list(X.T)), float), ok.shape)) <= tol
            hit |= ok
        return hit
    return member


def simulate(system: System, control, x0: np.ndarray, t_final: float, n_points: int = 400):
    """One trajectory with u = control(t, x); stops when it leaves the domain box."""
    f = dynamics_function(system)
    box = np.array([[float(a), float(b)] for a, b in system.domain.bounding_box()])

    def rhs(t, x):
        return f(x, float(control(t, x)))

    def leave(t, x):
        return float(np.min(np.minimum(x - box[:, 0], box[:, 1] - x))) + 1e-9
    leave.terminal = True
    sol = solve_ivp(rhs, (0.0, t_final), np.asarray(x0, float), events=leave, rtol=1e-7,
                    atol=1e-9, max_step=t_final / n_points, dense_output=False)
    return sol.t, sol.y.T


def refined(t: np.ndarray, X: np.ndarray, system: System) -> tuple[np.ndarray, np.ndarray]:
    """(times, states): the samples plus, where an equality of an unsafe piece changes sign
    between two samples, the linearly interpolated crossing point (equalities are thin sets),
    in time order."""
    extra_t, extra_x = [], []
    for region in system.unsafe:
        for _, eqs in region.pieces(system.xs):
            for h in eqs:
                hv = np.broadcast_to(np.asarray(sp.lambdify([system.xs], h, "numpy")(list(X.T)),
                                                float), (len(X),))
                for i in np.nonzero(np.sign(hv[:-1]) * np.sign(hv[1:]) < 0)[0]:
                    w = hv[i] / (hv[i] - hv[i + 1])
                    extra_t.append(t[i] + w * (t[i + 1] - t[i]))
                    extra_x.append(X[i] + w * (X[i + 1] - X[i]))
    if not extra_x:
        return t, X
    t, X = np.concatenate([t, extra_t]), np.vstack([X, np.array(extra_x)])
    order = np.argsort(t, kind="stable")
    return t[order], X[order]


def find_unsafe_trajectory(system: System, control, rng, k: int = 200, t_final: float = 10.0):
    """First sampled start in Theta whose trajectory meets X_u (float evidence) or None."""
    unsafe = [region_membership(r, system.xs, tol=1e-6) for r in system.unsafe]
    for x0 in sample_region(system.initial, rng, k):
        hit = first_hit(system, control, x0, t_final, unsafe)
        if hit is not None:
            return x0, hit[0]
    return None


def first_hit(system: System, control, x0, t_final: float, unsafe: list):
    """(state, time) of the first state of the simulated trajectory (refined) that meets X_u
    (unsafe: one region_membership per region), or None."""
    t, X = refined(*simulate(system, control, x0, t_final), system)
    hit = np.zeros(len(X), bool)
    for member in unsafe:
        hit |= member(X)
    if not hit.any():
        return None
    i = int(np.argmax(hit))
    return X[i], float(t[i])


def vertex_candidates(bnn, radius, points, rng, n_random: int = 20) -> list:
    """(label, parameter arrays) of vertices of W(radius) = mu +- radius sigma: those at which
    the output is smallest and largest at each of `points` (extremal_weights), then n_random
    random vertices, then the extreme vertices again with ties broken towards the corners
    extreme wherever a unit is on (last, so that earlier searches find what they found)."""
    W = weight_box(bnn, Fraction(radius))
    name = lambda e, p: f"the vertex of W {'minimizing' if e == 'lo' else 'maximizing'} u at {np.round(p, 4).tolist()}"  # noqa: E731
    cands = [(name(e, p), extremal_weights(bnn, W, p, e)) for p in points for e in ("lo", "hi")]
    mu, sd = bnn.mean_vector(), bnn.std_vector()
    for i in range(n_random):
        w = mu + float(radius) * sd * rng.choice([-1.0, 1.0], size=len(mu))
        cands.append((f"random vertex {i} of W", bnn.params_from_vector(w)))
    cands += [(name(e, p) + " (ties: extreme wherever on)", extremal_weights(bnn, W, p, e, ties="everywhere"))
              for p in points for e in ("lo", "hi")]
    return cands


# ------------------------------------------------------------------ adversarial weights
#
# With the weights free to vary in time inside W(r) = mu +- r*sigma, the closed loop is the
# differential inclusion dx/dt in f(x, [u_lo(x), u_hi(x)]), [u_lo, u_hi] the range of pi_w(x)
# over w in W(r) (weights.network_range at the point x: exact for one Bayesian hidden layer,
# the ends are attained at vertices of W, see extremal_weights, and every value in between is
# attained since W is connected). f is affine in u, so the attacker plays the ends (bang-bang)
# or, to follow a sliding mode without chattering, a fixed mixture of them: over each
# integration step u(t) = u_lo(x(t)) + c (u_hi(x(t)) - u_lo(x(t))) with c in [0, 1] held, at
# every RK4 stage. That is a genuine selection of the inclusion, so a simulated hit is a
# (float) trajectory of the closed loop for some time-varying weights in W(r).

STRATEGIES = ("greedy", "lookahead", "lo", "hi", "random")


def control_affine_parts(system: System):
    """(F0, F1) with f(x, u) = F0(x) + F1(x) u, vectorized: (N, n) -> (N, n) each."""
    f0 = [sp.sympify(e).subs(system.u, 0) for e in system.dynamics]
    f1 = [sp.diff(e, system.u) for e in system.dynamics]
    if any(sp.diff(e, system.u) != 0 for e in f1):
        raise ValueError(f"{system.name}: the dynamics are not affine in {system.u}")

    def vec(exprs):
        fs = [sp.lambdify([system.xs], e, "numpy") for e in exprs]

        def F(X):
            cols = [np.broadcast_to(np.asarray(g(list(X.T)), float), (len(X),)) for g in fs]
            return np.stack(cols, 1)
        return F
    return vec(f0), vec(f1)


def _distance_functions(system: System):
    """Per unsafe region a smooth-ish 'distance to reach it', (N, n) -> (N,), zero on it:
    box and ball: squared Euclidean distance to the set; outside_box: squared distance to the
    nearest face of the box (the way out); polys: the squared constraint violation."""
    out = []
    for region in system.unsafe:
        if region.kind in ("box", "outside_box"):
            lo = np.array([float(a) for a, _ in region.box])
            hi = np.array([float(b) for _, b in region.box])
            if region.kind == "box":
                out.append(lambda X, lo=lo, hi=hi: np.sum((X - np.clip(X, lo, hi)) ** 2, 1))
            else:
                out.append(lambda X, lo=lo, hi=hi: np.min(
                    np.maximum(np.minimum(X - lo, hi - X), 0.0), 1) ** 2)
        elif region.kind == "ball":
            c = np.array([float(v) for v in region.center])
            R = float(region.radius)
            out.append(lambda X, c=c, R=R: np.maximum(np.linalg.norm(X - c, axis=1) - R, 0.0) ** 2)
        else:
            fs = []
            for ineqs, eqs in region.pieces(system.xs):
                fs.append(([sp.lambdify([system.xs], g, "numpy") for g in ineqs],
                           [sp.lambdify([system.xs], h, "numpy") for h in eqs]))

            def viol(X, fs=fs):
                best = np.full(len(X), np.inf)
                for gs, hs in fs:
                    v = np.zeros(len(X))
                    for g in gs:
                        v += np.minimum(np.broadcast_to(np.asarray(g(list(X.T)), float),
                                                        (len(X),)), 0.0) ** 2
                    for h in hs:
                        v += np.broadcast_to(np.asarray(h(list(X.T)), float), (len(X),)) ** 2
                    best = np.minimum(best, v)
                return best
            out.append(viol)
    return out


def adversarial_starts(region: Region, rng, k: int) -> np.ndarray:
    """k samples of Theta plus its corners (box) or its 2n axis extremes (ball)."""
    X = sample_region(region, rng, k)
    if region.kind == "box":
        box = [sorted({float(a), float(b)}) for a, b in region.box]
        corners = np.array(np.meshgrid(*box, indexing="ij")).reshape(len(box), -1).T
        X = np.vstack([corners, X])
    elif region.kind == "ball":
        c = np.array([float(v) for v in region.center])
        E = np.vstack([np.eye(len(c)), -np.eye(len(c))]) * float(region.radius)
        X = np.vstack([c + E, X])
    return X


def _domain_exit_point(domain: Region, in_domain, box, a: np.ndarray, b: np.ndarray):
    """The point where the chord a -> b (a in the domain, b not) leaves the domain: for a box
    domain on the face (the crossing coordinate set exactly to it), otherwise the last point
    of the chord found inside by bisection."""
    if domain.kind == "box" and box is not None:
        lo, hi = box[:, 0], box[:, 1]
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            s_lo = np.where(b < lo, (lo - a) / d, np.inf)
            s_hi = np.where(b > hi, (hi - a) / d, np.inf)
        s_all = np.minimum(s_lo, s_hi)
        i = np.argmin(s_all, 1)
        rows = np.arange(len(a))
        s = np.clip(s_all[rows, i], 0.0, 1.0)
        x = np.clip(a + s[:, None] * d, lo, hi)
        x[rows, i] = np.where(s_lo[rows, i] <= s_hi[rows, i], lo[i], hi[i])
        return x
    s_in, s_out = np.zeros(len(a)), np.ones(len(a))
    for _ in range(50):                         # bisection: s_in inside, s_out outside
        mid = (s_in + s_out) / 2
        ok = in_domain(a + mid[:, None] * (b - a))
        s_in, s_out = np.where(ok, mid, s_in), np.where(ok, s_out, mid)
    return a + s_in[:, None] * (b - a)


def _feature_size(system: System) -> float:
    """The smallest length an integration step must not jump over: the narrowest side of a
    box unsafe piece, the radius of a ball one, 1/100 of the narrowest side of the domain."""
    sizes = []
    dom = system.domain.bounding_box()
    if dom is not None:
        sizes.append(min(float(b - a) for a, b in dom) / 100)
    for region in system.unsafe:
        if region.kind == "box":
            widths = [float(b - a) for a, b in region.box if b > a]
            if widths:
                sizes.append(min(widths))
        elif region.kind == "ball":
            sizes.append(float(region.radius))
    return min(sizes) if sizes else 1.0


def find_adversarial_trajectory(system: System, bnn, radius, rng, k: int = 100,
                                t_final: float = 10.0, strategies=STRATEGIES,
                                dt: float | None = None, switch_time: float | None = None,
                                horizon: float = 0.5, seeds_random: int = 2,
                                max_steps: int = 10_000, n_mix: int = 9, trace: list | None = None):
    """Search for weights varying in time inside W(radius) that drive a trajectory from Theta
    into X_u (float simulation: evidence, never a proof; None: testing, never a proof).

    Starts: ``k`` samples of Theta and its corners (box) or axis extremes (ball). Strategies,
    each choosing u = u_lo(x) + c (u_hi(x) - u_lo(x)) in the range over W(radius):

    - ``greedy``: the c (of ``n_mix`` values in [0, 1], the ends included) that decreases the
      distance to the nearest unsafe piece fastest, compared after a short RK4 flight with u
      frozen (4 steps' worth of motion: in effect the sign of d/dt of the distance, or of its
      second derivative where u does not enter the first one); for box and ball pieces the
      squared distance to the set, for an outside_box piece the squared distance to the
      nearest face (the way out);
    - ``lookahead``: the same comparison after ``horizon`` time units (a one-input MPC);
    - ``lo`` / ``hi``: always u_lo / always u_hi (c = 0 / 1);
    - ``random``: a random end (c in {0, 1}), switched every ``switch_time`` (default 10*dt)
      time units (``seeds_random`` independent copies of the starts).

    RK4 with a step per trajectory: dt (default t_final / 1000), shortened so that no step
    moves farther than 1/20 of the smallest unsafe piece (no step jumps over X_u); all starts
    and strategies at once. The end is held over a step while u follows it (u = u_e(x) at
    every RK4 stage). A trajectory stops at t_final or when it leaves the domain; its exit
    point (on the face of a box domain) is tested too. Hits: ``region_membership`` with tol 0
    (pieces with equalities: at the interpolated sign change of the equality, tol 1e-9).
    Returns (x0, hit_point, strategy) or None. ``trace``, a list, receives (t, X, strategy
    names) after every step (all trajectories; for plots and debugging).
    """
    with np.errstate(all="ignore"):             # far outside W, lookaheads may overflow
        return _attack(system, bnn, radius, rng, k, t_final, strategies, dt, switch_time,
                       horizon, seeds_random, max_steps, n_mix, trace)


def _attack(system, bnn, radius, rng, k, t_final, strategies, dt, switch_time, horizon,
            seeds_random, max_steps, n_mix, trace):
    unknown = [s for s in strategies if s not in STRATEGIES]
    if unknown:
        raise ValueError(f"unknown strategies {unknown} (known: {', '.join(STRATEGIES)})")
    W = weight_box(bnn, Fraction(float(radius)))
    F0, F1 = control_affine_parts(system)
    dists = _distance_functions(system)
    unsafe = [region_membership(r, system.xs, tol=0) for r in system.unsafe]
    thin = [(region_membership(r, system.xs, tol=1e-9),
             [sp.lambdify([system.xs], h, "numpy") for _, eqs in r.pieces(system.xs) for h in eqs])
            for r in system.unsafe]
    thin = [(m, hs) for m, hs in thin if hs]
    in_domain = region_membership(system.domain, system.xs, tol=0)
    dom = system.domain.bounding_box()
    dbox = None if dom is None else np.array([[float(a), float(b)] for a, b in dom])
    dt_max = float(dt) if dt else t_final / 1000
    max_move = _feature_size(system) / 20
    switch_time = switch_time or 10 * dt_max

    starts = adversarial_starts(system.initial, rng, k)
    starts = starts[in_domain(starts)]
    plan = [s for s in strategies for _ in range(seeds_random if s == "random" else 1)]
    N0 = len(starts)
    X = np.vstack([starts] * len(plan))
    x0 = X.copy()
    strat = np.repeat(np.array(plan), N0)
    # u = u_lo(x) + c * (u_hi(x) - u_lo(x)), c in [0, 1] held over a step
    c = np.where(strat == "lo", 0.0, 1.0)
    grid = np.linspace(0.0, 1.0, n_mix)
    greedy = np.isin(strat, ("greedy", "lookahead"))
    look = strat == "lookahead"
    rand = strat == "random"
    t = np.zeros(len(X))
    period = np.full(len(X), -1)

    def urange(Y):
        return network_range(bnn, W, Y, Y)

    def pick(Y, cc):
        lo, hi = urange(Y)
        return lo + cc * (hi - lo)

    def f(Y, u):
        return F0(Y) + F1(Y) * u[:, None]

    def dmin(Y):
        return np.min(np.stack([d(Y) for d in dists]), 0)

    def frozen_flow(Y, u, h, sub):
        h = (h / sub)[:, None]
        for _ in range(sub):
            k1 = f(Y, u)
            k2 = f(Y + h / 2 * k1, u)
            k3 = f(Y + h / 2 * k2, u)
            k4 = f(Y + h * k3, u)
            Y = Y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return Y

    def hit_at_with(member, points, idx):
        m = member(points)
        if m.any():
            j = int(np.argmax(m))
            return x0[idx[j]], points[j], str(strat[idx[j]])
        return None

    def hit_at(points, idx):
        for member in unsafe:
            found = hit_at_with(member, points, idx)
            if found:
                return found
        return None

    found = hit_at(X, np.arange(len(X)))
    if found:
        return found
    active = np.ones(len(X), bool)
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        Y = X[idx]
        cc = c[idx]
        lo, hi = urange(Y)
        r = rand[idx]
        if r.any():
            per = (t[idx] // switch_time).astype(int)
            new = r & (per != period[idx])
            cc[new] = rng.integers(0, 2, int(new.sum()))
            period[idx[new]] = per[new]
        g = greedy[idx]
        if g.any():
            Yg, lg, hg = Y[g], lo[g], hi[g]
            m = len(Yg)
            lk = look[idx][g]
            vmax = np.maximum(np.linalg.norm(f(Yg, lg), axis=1), np.linalg.norm(f(Yg, hg), axis=1))
            h_g = np.minimum(dt_max, max_move / np.maximum(vmax, 1e-300))
            tau = np.tile(np.where(lk, horizon, 4 * h_g), len(grid))
            ends = np.repeat(grid, m)
            sub = 5 if lk.any() else 1
            d = dmin(frozen_flow(np.tile(Yg, (len(grid), 1)),
                                 np.tile(lg, len(grid)) + ends * np.tile(hg - lg, len(grid)),
                                 tau, sub)).reshape(len(grid), m)
            d = np.where(np.isnan(d), np.inf, d)
            keep = np.all(d == d[:1], 0)          # no choice is better: keep the last one
            cc[g] = np.where(keep, cc[g], grid[np.argmin(d, 0)])
        c[idx] = cc
        k1 = f(Y, lo + cc * (hi - lo))
        speed = np.linalg.norm(k1, axis=1)
        h = np.minimum(dt_max, max_move / np.maximum(speed, 1e-300))
        h = np.minimum(h, t_final - t[idx])
        hh = h[:, None]
        Y2 = Y + hh / 2 * k1
        k2 = f(Y2, pick(Y2, cc))
        Y3 = Y + hh / 2 * k2
        k3 = f(Y3, pick(Y3, cc))
        Y4 = Y + hh * k3
        k4 = f(Y4, pick(Y4, cc))
        Ynew = Y + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t[idx] += h
        finite = np.all(np.isfinite(Ynew), 1)
        Ynew[~finite] = Y[~finite]
        inside = in_domain(Ynew) & finite
        out = ~inside & finite
        if out.any():
            if dbox is not None and system.domain.kind == "box":
                Xe = _domain_exit_point(system.domain, in_domain, dbox, Y[out], Ynew[out])
            else:
                Xe = _domain_exit_point(system.domain, in_domain, None, Y[out], Ynew[out])
            found = hit_at(Xe, idx[out])
            if found:
                return found
        found = hit_at(Ynew[inside], idx[inside])
        if found:
            return found
        for member, hs in thin:
            Ya, Yb, ii = Y[inside], Ynew[inside], idx[inside]
            for hfun in hs:
                ha = np.broadcast_to(np.asarray(hfun(list(Ya.T)), float), (len(Ya),))
                hb = np.broadcast_to(np.asarray(hfun(list(Yb.T)), float), (len(Yb),))
                cross = np.flatnonzero(np.sign(ha) * np.sign(hb) < 0)
                if cross.size:
                    w = (ha[cross] / (ha[cross] - hb[cross]))[:, None]
                    found = hit_at_with(member, Ya[cross] + w * (Yb[cross] - Ya[cross]), ii[cross])
                    if found:
                        return found
        X[idx] = Ynew
        if trace is not None:
            trace.append((t.copy(), X.copy(), strat))
        active[idx] = inside & (t[idx] < t_final * (1 - 1e-12))
    return None


def smallest_adversarial_radius(system: System, bnn, r_hi: float = 16.0, steps: int = 8,
                                seed: int = 0, **kw):
    """Bisection on r in [0, r_hi] for the smallest radius at which the attack succeeds
    (the attack is a heuristic: success need not be monotone in r, the result is an upper
    bound on the radius beyond which W(r) is unsafe). Returns (r, hit) or (None, None) when
    even r_hi fails."""
    def attack(r):
        return find_adversarial_trajectory(system, bnn, r, np.random.default_rng(seed), **kw)
    hit = attack(r_hi)
    if hit is None:
        return None, None
    lo, hi = 0.0, r_hi
    for _ in range(steps):
        mid = (lo + hi) / 2
        h = attack(mid)
        if h is None:
            lo = mid
        else:
            hi, hit = mid, h
    return hi, hit


def extremal_weights(bnn, W, x: np.ndarray, end: str, ties: str = "first") -> dict[str, np.ndarray]:
    """Full parameter arrays of a vertex of the weight box W at which the network output at
    the state x is smallest (end = "lo") or largest ("hi"): per hidden unit the corner of
    (pre-activation end, output weight end) that makes its term extreme (the terms depend on
    disjoint weights, so this is exact up to rounding). Ties (a unit off at x at both ends)
    go to the first corner (ties = "first") or to the corner that is extreme wherever the
    unit's inputs keep their signs at x (ties = "everywhere")."""
    if ties not in ("first", "everywhere"):
        raise ValueError(f"ties: expected 'first' or 'everywhere', got {ties!r}")
    s = -1.0 if end == "lo" else 1.0
    h0 = np.asarray(bnn._first(np.asarray(x, float)[None, :]))[0]
    lo, hi = W.lo, W.hi
    # pre-activation a_j extremes and the W_0 / b_0 choices that attain them
    W0_min = np.where(h0[:, None] >= 0, lo["W_0"], hi["W_0"])
    W0_max = np.where(h0[:, None] >= 0, hi["W_0"], lo["W_0"])
    a_min = h0 @ W0_min + lo["b_0"]
    a_max = h0 @ W0_max + hi["b_0"]
    h_ends = np.stack([np.maximum(a_min, 0), np.maximum(a_max, 0)])          # (2, H)
    w1_ends = np.stack([lo["W_1"][:, 0], hi["W_1"][:, 0]])                   # (2, H)
    terms = h_ends[:, None, :] * w1_ends[None, :, :]                          # (2, 2, H)
    flat = (s * terms).reshape(4, -1)
    pick = np.argmax(flat, 0)
    if ties == "everywhere":
        # the output weight's extreme end, and the larger pre-activation exactly when that
        # weight pushes the output the way wanted: with a fixed ReLU layer in front (h0 >= 0
        # everywhere) this vertex is extreme at every state at once (unstable_lds_all)
        iw_g = np.full(len(pick), 1 if s > 0 else 0)
        ia_g = (s * w1_ends[iw_g, np.arange(len(pick))] > 0).astype(int)
        pick = np.where(flat[2 * ia_g + iw_g, np.arange(len(pick))] >= flat[pick, np.arange(len(pick))],
                        2 * ia_g + iw_g, pick)
    ia, iw = pick // 2, pick % 2
    return {"W_0": np.where(ia[None, :] == 1, W0_max, W0_min),
            "b_0": np.where(ia == 1, hi["b_0"], lo["b_0"]),
            "W_1": np.where(iw == 1, hi["W_1"][:, 0], lo["W_1"][:, 0])[:, None],
            "b_1": (hi if s > 0 else lo)["b_1"].copy()}


def find_constant_weight_violation(system: System, bnn, radius, x0, points, rng,
                                   n_random: int = 20, t_final: float = 10.0):
    """Do constant weights in W(radius) already reach X_u from x0? Tries the vertices that
    make the output extreme (lo and hi) at each of `points`, then `n_random` random vertices
    (vertex_candidates); fixed-weight closed loops simulated with :func:`simulate`, hits with
    tol 0. Returns (description of the weights, hit point) or None (float simulation, testing
    only)."""
    unsafe = [region_membership(r, system.xs, tol=0) for r in system.unsafe]
    for label, prm in vertex_candidates(bnn, radius, points, rng, n_random):
        hit = first_hit(system, lambda t, x, prm=prm: bnn.forward(x[None], prm)[0], x0, t_final, unsafe)
        if hit is not None:
            return label, hit[0]
    return None
