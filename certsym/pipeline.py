"""Phase 1 end to end: system file -> p -> barrier search -> exact claims -> certificate."""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np

from . import __version__
from . import approximation as A
from . import exact as X
from . import polynomial as P
from .barrier import Search, even_ceil, make_problem
from .controller import BNN
from .errors import CertsymError, NotCertified
from .proof import claim_json, prove_sos, to_x
from .simulate import dynamics_function
from .system import System, fraction_str

MARGIN = Fraction(1, 2 ** 15)        # eps of every claim (< T_MIN / 2)


def region_sampler(region, rng):
    box = [(float(a), float(b)) for a, b in region.bounding_box()]
    if region.kind == "ball":
        c = [float(v) for v in region.center]
        return lambda g, k: A.sample_ball(g, c, float(region.radius), k)
    return lambda g, k: A.sample_box(g, box, k)


def fit_p(system: System, bnn: BNN, degree: int, method: str, rng, log):
    """The polynomial abstraction of the mean network (sampled error is a report only)."""
    box = [(float(a), float(b)) for a, b in (system.lie_bounding_box()
                                              or system.domain.bounding_box())]
    if method in ("trajectories", "mixed"):
        pts = A.trajectory_states(dynamics_function(system), bnn, region_sampler(system.initial, rng),
                                  box, 10.0, 40, rng)
        if method == "mixed":
            pts = np.vstack([pts, A.sample_box(rng, box, 2000)])
    elif method in ("region", "minimax"):
        pts = A.sample_box(rng, box, 4000)
    else:
        raise CertsymError(f"unknown fit method {method!r} (trajectories, mixed, region, minimax)")
    if len(pts) < 50:
        pts = np.vstack([pts, A.sample_box(rng, box, 2000)])
    fit = A.fit_minimax if method == "minimax" else A.fit_least_squares
    terms, err = fit(bnn, pts, degree)
    log(f"  fitted p (degree {degree}, {method}, {len(pts)} states): sampled max error {err:.3g}")
    return P.from_terms(terms, system.n), err, len(pts)


def certify_barrier(system: System, bnn: BNN, deg_p: int = 2, deg_B: int = 2,
                    fit: str = "region", taylor_degree: int = 5, seed: int = 0,
                    max_candidates: int = 6, log=print, deg_B_max: int | None = None,
                    search_time: float = 40.0) -> dict:
    """Run phase 1; return the certificate dict (not yet checked or written).

    deg_B_max: when the search finds no barrier of degree deg_B, retry with deg_B + 2, ...
    up to deg_B_max. search_time: seconds for the numerical search (all degrees together;
    each degree gets at least a quarter of it)."""
    t0 = time.time()
    rng = np.random.default_rng(seed)
    p, fit_err, n_fit = fit_p(system, bnn, deg_p, fit, rng, log)
    degrees = [deg_B] + list(range(deg_B + 2, (deg_B_max or deg_B) + 1, 2))
    for k, deg_B in enumerate(degrees):
        prob = make_problem(system, p, deg_B, taylor_degree)
        log(f"  {len(prob.vertices)} Lie vertices, {len(prob.pieces)} unsafe pieces, "
            f"Taylor remainders: " + ", ".join(
                f"{m.state}:[{float(m.R0[0]):.2g},{float(m.R0[1]):.2g}]" for m in prob.models
                if m.R0 != (0, 0)) or "none")
        try:
            search = Search(prob, log=log)
            candidates = search.run(time_budget=max(search_time - (time.time() - t0),
                                                    search_time / 4))
            break
        except NotCertified as exc:
            if k + 1 == len(degrees):
                raise
            log(f"  deg B = {deg_B}: {exc}; trying deg B = {degrees[k + 1]}")
    t_search = time.time() - t0
    n = system.n
    log(f"  search: best gamma {candidates[0][1]:.5g} ({search.solves} SOS solves, "
        f"{t_search:.1f} s)")
    failures = []
    for B_num, gamma in candidates[:max_candidates]:
        gamma_q = Fraction(int(np.floor(gamma * (1 - 1e-3) * 2 ** 16)), 2 ** 16) \
            if gamma > 0 else Fraction(0)
        B_y = P.context(n).from_dict({e: X.round_dyadic(c, 30) for e, c in B_num.items()
                                      if X.round_dyadic(c, 30) != 0})
        try:
            claims = _prove_claims(prob, search, B_y, gamma_q, log)
            break
        except CertsymError as exc:
            failures.append(f"gamma {float(gamma_q):.4g}: {exc}")
            log(f"  candidate gamma = {float(gamma_q):.5g} not certified: {exc}")
    else:
        raise NotCertified(f"{system.name}: no candidate barrier could be certified exactly "
                           f"(deg B = {deg_B}); first failure: {failures[0]}")
    gamma = float(gamma_q)
    log(f"  certified gamma = {gamma:.5g} exactly")
    B_x = P.inverse_affine_substitution(B_y, prob.center, prob.scale)
    t_total = time.time() - t0
    barrier = barrier_section(system, prob, p, gamma_q, B_x, claims)
    meta = {"generator": f"certsym {__version__}", "deg_p": deg_p, "deg_B": deg_B,
            "fit": fit, "fit_points": n_fit, "fit_max_error_sampled": float(fit_err),
            "taylor_degree": taylor_degree, "gamma_search_best": float(candidates[0][1]),
            "scaling": {"center": [fraction_str(c) for c in prob.center],
                        "scale": [fraction_str(s) for s in prob.scale]},
            "sos_solves": search.solves, "time_search_s": round(t_search, 2),
            "time_phase1_s": round(t_total, 2),
            "paper": {k: v for k, v in system.paper.items()}}
    return {"format": "certsym-certificate", "schema_version": 2, "barrier": barrier,
            "meta": meta}


def barrier_section(system, prob, p, gamma_q, B_x, claims) -> dict:
    """The barrier section; p and gamma are None on the network route (level_set cover)."""
    section = {
        "system": system.system_table(),
        "sets": system.sets_table(),
        "level_set": "sos" if p is not None else "cover",
        "p": P.encode(p) if p is not None else None,
        "gamma": fraction_str(gamma_q) if p is not None else None,
        "B": P.encode(B_x),
        "dynamics_models": [
            {"state": m.state, "f0": P.encode(m.F0), "f0_remainder": [fraction_str(v) for v in m.R0],
             "f1": P.encode(m.F1), "f1_remainder": [fraction_str(v) for v in m.R1],
             "box": [[fraction_str(a), fraction_str(b)] for a, b in m.box]}
            for m in prob.models],
        "claims": claims,
    }
    return section


def prove_set_claims(prob, B_y, log) -> list[dict]:
    """B >= eps on Theta and B <= -eps on every unsafe piece, exactly. A claim that fails
    at the degree of B is retried once with multipliers of two degrees more."""
    n = prob.n
    D_set = even_ceil(prob.deg_B)
    eps = P.fmpq_of(MARGIN)

    def prove(target, ineqs, eqs, what):
        try:
            return prove_sos(target, ineqs, eqs, D_set, n, what)
        except CertsymError:
            return prove_sos(target, ineqs, eqs, D_set + 2, n, what)

    def prove_x(target, ineqs, eqs, what, frame):
        """In the problem's scaled coordinates, or else in a frame fitted to the set itself
        (a small unsafe ball far from the centre is ill-conditioned in the global one)."""
        try:
            return to_x(prove(target, ineqs, eqs, what), prob.center, prob.scale, n)
        except CertsymError:
            if frame is None:
                raise
        c, s = frame
        move = lambda g: P.affine_substitution(                               # noqa: E731
            P.inverse_affine_substitution(g, prob.center, prob.scale), c, s)
        log(f"  {what}: retried in a frame fitted to the set")
        return to_x(prove(move(target), [move(g) for g in ineqs], [move(h) for h in eqs], what),
                    c, s, n)

    claims = []
    sos = prove_x(B_y - eps, *prob.theta, "initial-set claim", _frame(prob.system.initial))
    claims.append({"kind": "initial", "margin": fraction_str(MARGIN), **claim_json(sos)})
    frames = piece_frames(prob.system)
    for i, (ineqs, eqs) in enumerate(prob.pieces):
        sos = prove_x(-B_y - eps, ineqs, eqs, f"unsafe-piece {i} claim", frames[i])
        claims.append({"kind": "unsafe", "piece": i, "margin": fraction_str(MARGIN),
                       **claim_json(sos)})
    return claims


def piece_boxes(system) -> list:
    """A bounding box of every unsafe piece within the domain (None where unknown), in
    certificate order; an outside_box region has one slab per face."""
    dom = system.domain.bounding_box()
    out = []
    for region in system.unsafe:
        if region.kind == "outside_box" and dom is not None:
            for i, (lo, hi) in enumerate(region.box):
                for a, b in ((dom[i][0], lo), (hi, dom[i][1])):
                    box = list(dom)
                    box[i] = (min(a, b), max(a, b))
                    out.append(box)
        else:
            out.extend([region.bounding_box()] * len(region.pieces(system.xs)))
    return out


def piece_frames(system) -> list:
    return [None if box is None else _frame_of_box(box) for box in piece_boxes(system)]


def _frame(region):
    box = region.bounding_box()
    return None if box is None else _frame_of_box(box)


def _frame_of_box(box):
    """Centre and half-widths (simple dyadics) of a box."""
    c = [Fraction(round((a + b) / 2 * 64), 64) for a, b in box]
    s = [Fraction(max(1, round((b - a) / 2 * 64)), 64) for a, b in box]
    return c, s


def _prove_claims(prob, search, B_y, gamma_q, log) -> list[dict]:
    n = prob.n
    eps = P.fmpq_of(MARGIN)
    claims = prove_set_claims(prob, B_y, log)
    lie_ineqs, lie_eqs = prob.lie
    gq = P.fmpq_of(gamma_q)
    grads = [B_y.derivative(i) for i in range(n)]
    from tqdm import tqdm
    # with gamma = 0 the vertices e = -gamma and e = +gamma coincide: one claim each
    vertices = [v for v in prob.vertices if gamma_q != 0 or v.e_sign == 1]
    for k, v in enumerate(tqdm(vertices, desc="exact Lie claims", unit="claim",
                               leave=False, disable=None)):
        L = P.context(n).from_dict({})
        for i in range(n):
            s = P.fmpq_of(prob.scale[i])
            F1 = prob.F1y[i] + P.fmpq_of(v.delta1[i]) / s
            G = prob.F0y[i] + P.fmpq_of(v.delta0[i]) / s + F1 * (prob.py + v.e_sign * gq)
            L = L + grads[i] * G
        sos = prove_sos(L - eps, lie_ineqs, list(lie_eqs) + [B_y], search.D_lie, n,
                        f"Lie claim at vertex {k}")
        lam = [mu for j, mu in sos.eq_multipliers if j == len(lie_eqs)]
        sos.eq_multipliers = [(j, mu) for j, mu in sos.eq_multipliers if j < len(lie_eqs)]
        lam_y = lam[0] if lam else P.context(n).from_dict({})
        sx = to_x(sos, prob.center, prob.scale, n)
        lam_x = P.inverse_affine_substitution(lam_y, prob.center, prob.scale)
        claims.append({"kind": "lie", "e": fraction_str(v.e_sign * gamma_q),
                       "delta0": [fraction_str(d) for d in v.delta0],
                       "delta1": [fraction_str(d) for d in v.delta1],
                       "lambda": P.encode(lam_x), "margin": fraction_str(MARGIN),
                       **claim_json(sx)})
    log(f"  proved {len(claims)} SOS identities exactly")
    return claims
