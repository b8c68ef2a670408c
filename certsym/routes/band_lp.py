"""Radius homotopy for the network route: B re-chosen at each radius by a band LP, each step
judged by the rigorous cover (untrusted search; the cover and then the checker decide).

A barrier only has to work on its zero set {B = 0}. Given a B_ref that verifies at radius
r_ok, the next radius r > r_ok is tried with a B close to B_ref, chosen by a linear program
over sampled states of the band |B_ref| <= rho * max|B_ref| (where the new zero set will lie):
    a(x) + b(x) u + mu * sign(B_ref(x)) * B(x) >= t     for u at both ends of pi_W(r)(x)
(a = grad B . f0, b = grad B . f1 as in phase 2; the network's range at a point is exact for
one hidden layer; the mu term relaxes the condition away from B = 0 and is exact on it),
sign(B_ref) * B >= w_sign * t on the samples outside the band (the zero set stays in the
band), B >= t/10 on Theta and B <= -t/10 on X_u samples, B = 1 at Theta's centre, t <= 1.
The rigorous cover at r (phase2.cover.build_cover) then judges B; its open leaves are
counterexamples that join the samples, and after a few rounds without success the step is
halved. A seeded homotopy (lp.proximal, network_route.certify's seed_barrier) first tries the
last verified B as it is at the new radius (its open leaves become counterexamples), and its
LPs' second stage picks the B nearest to B_ref with PROXIMAL of the best margin, so that a seed
is kept while it verifies and changed only as far as a step needs. The result is only a hint: the set claims are proved exactly afterwards and the
certificate is checked as on every route.
"""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np

from certsym import progress
from certsym.phase2.network_bounds import network_range, weight_box
from certsym.routes.lp_rows import linprog_rows

MUS = (4.0, 0.5, 20.0)   # relaxations of the condition away from B = 0 (y units per time), tried in turn
GOOD_MARGIN = 0.01       # a margin that ends the search over MUS
RHO = 0.15          # the band: |B_ref| <= RHO * max |B_ref| over the samples
W_SIGN = 0.05       # sign rows outside the band, relative to the margin t
T_CAP = 1.0
COEF_CAP = 100.0         # |coefficients| of B (y units, B = 1 at Theta's centre)
COEF_CAP_SMOOTH = 1e4    # the cap with the second stage (which keeps the coefficients small)
MAX_SIGN_ROWS = 4000     # sign rows outside the band, a random subset
REGULARIZE = 0.5         # second stage: this fraction of the best margin, least sum |coefficients|
PROXIMAL = 0.5           # second stage of a seeded homotopy: this fraction, nearest to B_ref
SECOND_STAGE_TIME = 20.0  # seconds for a second-stage LP (HiGHS stops; the first stage's B is kept)


def band_lp(lp, bref: np.ndarray, r: float, extra=None, rng=None, k_zero: int = 4000, mu: float = MUS[0]):
    """One band LP at radius r around the coefficient vector bref (y coordinates, the basis
    of `lp`, a routes.network_route.NetworkBarrierLP). With `lp.smooth` set, a second stage
    keeps REGULARIZE of the best margin and minimizes sum |coefficients| (cap COEF_CAP_SMOOTH).
    Returns (b, t) or (None, -inf)."""
    smooth = lp.smooth
    cap = COEF_CAP_SMOOTH if smooth else COEF_CAP
    rng = rng or np.random.default_rng(0)
    M_lie, G_lie = _lie_features(lp)
    vmax = float(np.max(np.abs(M_lie @ bref))) or 1.0
    pts = [_beside_zero_set(lp, bref, vmax, k_zero, rng)]
    if extra is not None and len(extra):
        pts.append(extra)
    X_new = np.vstack(pts)
    M_new, G_new = lp.features(X_new)
    X, M, G = np.vstack([lp.samples.lie, X_new]), np.vstack([M_lie, M_new]), np.vstack([G_lie, G_new])
    v = M @ bref
    band = np.abs(v) <= RHO * vmax
    if not band.any():
        return None, -np.inf
    W = weight_box(lp.bnn, Fraction(r).limit_denominator(2 ** 20))
    Xb = X[band]
    ulo, uhi = network_range(lp.bnn, W, Xb, Xb)
    F0, F1 = lp.drift(Xb)
    a = np.einsum("kci,ki->kc", G[band], F0)
    b = np.einsum("kci,ki->kc", G[band], F1)
    sg = np.sign(v[band])[:, None]
    relax = mu * sg * M[band]
    cond = np.vstack([a + b * ulo[:, None] + relax, a + b * uhi[:, None] + relax])
    out = np.flatnonzero(~band)
    if len(out) > MAX_SIGN_ROWS:
        out = rng.choice(out, MAX_SIGN_ROWS, replace=False)
    sign_rows = np.sign(v[out])[:, None] * M[out]
    Mt, _ = lp.features(lp.samples.theta)
    Mu, _ = lp.features(lp.samples.unsafe)
    nb = len(lp.basis)
    ones = lambda k, w=1.0: np.full((k, 1), w)
    # variables [c (nb), t]; rows A x <= 0
    A_ub = np.vstack([np.hstack([-cond, ones(len(cond))]),
                      np.hstack([-sign_rows, ones(len(sign_rows), W_SIGN)]),
                      np.hstack([-Mt, ones(len(Mt), 0.1)]),
                      np.hstack([Mu, ones(len(Mu), 0.1)])])
    tc = np.array([(float(lo) + float(hi)) / 2 for lo, hi in lp.system.initial.bounding_box()])
    Mc, _ = lp.features(tc[None, :])
    res = linprog_rows(np.r_[np.zeros(nb), -1.0], A_ub, np.zeros(len(A_ub)),
                       A_eq=np.hstack([Mc, np.zeros((1, 1))]), b_eq=[1.0],
                       bounds=[(-cap, cap)] * nb + [(None, T_CAP)])
    if res.status != 0:
        return None, -np.inf
    t_best = float(res.x[-1])
    if getattr(lp, "proximal", False) and t_best > 0:
        b_near = _nearest(A_ub, Mc, nb, PROXIMAL * t_best, cap, bref)
        if b_near is not None:
            return b_near, PROXIMAL * t_best
    if smooth and t_best > 0:
        b_small = _nearest(A_ub, Mc, nb, REGULARIZE * t_best, cap, np.zeros(nb))
        if b_small is not None:
            return b_small, REGULARIZE * t_best
    return res.x[:nb], t_best


def _nearest(A_ub, Mc, nb, t, cap, bref):
    """Second stage: among the B with margin >= t on the same rows, the one nearest to bref,
    least sum |c - bref|. With bref = 0 (the continuation's `smooth` stage) the least sum of
    |coefficients|: the first stage's optimum is degenerate once t sits at its cap, and a vertex
    far out gives a B that is steep between the samples. With bref = B_ref (a seeded homotopy)
    the step changes the verified B only as far as the new radius needs. Variables [c, s, t];
    HiGHS stops after SECOND_STAGE_TIME seconds (None: the caller keeps the first stage's B)."""
    k = len(A_ub)
    I = np.eye(nb)
    A = np.vstack([np.hstack([A_ub[:, :nb], np.zeros((k, nb)), A_ub[:, nb:]]),
                   np.hstack([I, -I, np.zeros((nb, 1))]),
                   np.hstack([-I, -I, np.zeros((nb, 1))])])
    res = linprog_rows(np.r_[np.zeros(nb), np.ones(nb), 0.0], A, np.r_[np.zeros(k), bref, -bref],
                       A_eq=np.hstack([Mc, np.zeros((1, nb + 1))]), b_eq=[1.0],
                       bounds=[(-cap, cap)] * nb + [(0, None)] * nb + [(t, T_CAP)],
                       keep=np.arange(k, k + 2 * nb), cap=SECOND_STAGE_TIME)
    return res.x[:nb] if res.status == 0 else None


def best_band_lp(lp, bref, r, extra, rng):
    """band_lp with the relaxations MUS in turn, the one that worked last first, until the
    margin reaches GOOD_MARGIN; the largest margin found. (A large mu keeps the zero set where
    it is, a small one lets it move: systems differ in which they need.)"""
    order = sorted(MUS, key=lambda m: m != getattr(lp, "band_mu", MUS[0]))
    best = (None, -np.inf, None)
    for mu in order:
        b, t = band_lp(lp, bref, r, extra, rng, mu=mu)
        if t > best[1]:
            best = (b, t, mu)
        if t >= GOOD_MARGIN:
            break
    if best[2] is not None:
        lp.band_mu = best[2]
    return best[0], best[1]


def _lie_features(lp):
    """The features of the fixed Lie-region samples, computed once per sample set."""
    key = (id(lp.samples.lie), len(lp.samples.lie))
    if getattr(lp, "_lie_cache", (None,))[0] != key:
        lp._lie_cache = (key, lp.features(lp.samples.lie))
    return lp._lie_cache[1]


def _beside_zero_set(lp, bref, vmax, k, rng, levels=(0.01,)):
    """Points on both sides of {B_ref = 0}, where B_ref = +-level * vmax (one Newton step from
    the zero set along grad B_ref): dense samples of the band whose side (the sign of the mu
    term) is known; points exactly on the zero set would have no side."""
    Z = lp.zero_set_points(bref, k, rng)
    if not len(Z):
        return Z
    _, G = lp.features(Z)
    g = np.einsum("kci,c->ki", G, bref) / lp.s          # dB/dx
    d = g / np.maximum((g * g).sum(1), 1e-12)[:, None]
    out = [Z + sgn * lev * vmax * d for lev in levels for sgn in (1, -1)]
    return lp.samples._in_lie(np.clip(np.vstack(out), lp.samples.box[:, 0], lp.samples.box[:, 1]))


def homotopy(lp, b0: np.ndarray, verify, log, step: float = 1.0, r_max: float = 8.0,
             min_step: float = 1 / 32, rounds: int = 3, start_rounds: int = 8,
             t_min: float = 1e-4, deadline: float | None = None, seed: int = 0,
             r_start: float | None = None, max_step: float | None = None):
    """Grow the radius by band LPs. verify(b, r) returns True (the cover at r is complete),
    or the open leaves' centres (counterexamples). Without r_start, b0 is first made to
    verify at r = 0 (counterexample rounds); with it, b0 is known to verify at r_start.
    The step halves on failure and doubles after two successes in a row, up to max_step
    (default: the first step), so that a system with room gets far in few steps.
    Returns the verified steps [(r, b)] in increasing r ([] if even r = 0 fails)."""
    max_step = step if max_step is None else max_step
    rng = np.random.default_rng(seed)
    extra = np.zeros((0, lp.system.n))
    if r_start is not None:
        return _grow(lp, [(r_start, b0)], verify, log, step, r_max, min_step, rounds, t_min,
                     deadline, rng, max_step)
    bref, b = b0, b0
    for k in range(start_rounds + 1):
        progress.phase(f"network route: B for the mean network (round {k + 1} of {start_rounds + 1})")
        verdict = verify(b, 0.0)
        if verdict is True:
            bref = b
            break
        if k:       # the candidate's open leaves; b0's own lie on b0's zero set, with no side
            extra = _more(extra, verdict, rng)
        b, t = best_band_lp(lp, b0, 0.0, extra, rng)
        log(f"  band LP r = 0 round {k + 1}: cover open ({len(verdict)} leaves); new margin {t:.3g}")
        if b is None or t <= t_min or (deadline is not None and time.time() > deadline):
            return []
    else:
        return []
    return _grow(lp, [(0.0, bref)], verify, log, step, r_max, min_step, rounds, t_min, deadline, rng,
                 max_step)


def _grow(lp, steps, verify, log, step, r_max, min_step, rounds, t_min, deadline, rng, max_step):
    """From the last of `steps` (verified), r + step by band LPs; the step halves on failure
    and doubles after two successes in a row (at most max_step); no step goes beyond r_max.
    A radius that failed is tried again from a later B_ref: the band LP moves the zero set
    only a little per step, so a failure says that the step was too long, not that the
    radius is out of reach."""
    r_ok, bref = steps[-1]
    extra = np.zeros((0, lp.system.n))
    streak = 0
    while step >= min_step and r_ok < r_max:
        step = min(step, r_max - r_ok)
        if deadline is not None and time.time() > deadline:
            log("  band homotopy: time limit reached")
            break
        r = r_ok + step
        ok = False
        extra = extra[:0]      # counterexamples of the last radius lie on candidates' zero sets
        if getattr(lp, "proximal", False):     # a seeded homotopy keeps B while it verifies
            verdict = verify(bref, r)
            if verdict is True:
                log(f"  r = {r:.4g}: the last B verifies as it is")
                ok, b = True, bref
            else:
                extra = _more(extra, verdict, rng)
        for k in range(0 if ok else rounds):
            progress.phase(f"network route: band LP at r = {r:.4g} (round {k + 1} of {rounds}; "
                           f"verified r = {r_ok:.4g})")
            b, t = best_band_lp(lp, bref, r, extra, rng)
            if b is None or t <= t_min:
                log(f"  band LP r = {r:.4g}: no margin ({t:.3g})")
                break
            verdict = verify(b, r)
            if verdict is True:
                ok = True
                break
            extra = _more(extra, verdict, rng)
            log(f"  band LP r = {r:.4g} round {k + 1}: margin {t:.3g}, cover open "
                f"({len(verdict)} leaves)")
            if deadline is not None and time.time() > deadline:
                break
        if ok:
            log(f"  band LP r = {r:.4g}: verified")
            r_ok, bref = r, b
            steps.append((r, b))
            streak += 1
            if streak >= 2:     # two successes in a row at this step: try a longer one
                step, streak = min(2 * step, max_step), 0
        else:
            step /= 2
            streak = 0
    return steps


def _more(extra, centres, rng, k: int = 1500, keep: int = 6000):
    """Counterexamples join the samples (at most k new ones, the newest `keep` kept)."""
    cex = np.asarray(centres)
    if len(cex) > k:
        cex = cex[rng.choice(len(cex), k, replace=False)]
    return np.vstack([extra, cex])[-keep:]
