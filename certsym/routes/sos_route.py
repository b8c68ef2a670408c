"""The sos route's phase 1 (the paper's): p fitted to the mean network, B and the largest gamma by
alternating SOS programs (phase1/search.py), every claim an exact SOS identity (phase1/proof.py):
system file -> p -> barrier search -> exact claims -> certificate (without weights)."""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np

from certsym.deadline import TimeLimitReached
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import System, dynamics_function
from certsym.phase1 import exact as X
from certsym.phase1 import fit as A
from certsym.phase1.problem import make_problem
from certsym.phase1.proof import barrier_section, prove_claims
from certsym.phase1.search import Search
from certsym.poly import polynomial as P
from certsym.poly.polynomial import rational_str
from certsym.version import __version__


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
                    search_time: float | None = None) -> dict:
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
            candidates = search.run(time_budget=None if search_time is None else
                                    max(search_time - (time.time() - t0), search_time / 4))
            break
        except NotCertified as exc:
            if k + 1 == len(degrees) or isinstance(exc, TimeLimitReached):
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
            claims = prove_claims(prob, search.D_lie, B_y, gamma_q, log)
            break
        except TimeLimitReached:
            raise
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
            "scaling": {"center": [rational_str(c) for c in prob.center],
                        "scale": [rational_str(s) for s in prob.scale]},
            "sos_solves": search.solves, "time_search_s": round(t_search, 2),
            "time_phase1_s": round(t_total, 2),
            "paper": {k: v for k, v in system.paper.items()}}
    return certificate.assemble(barrier, meta)
