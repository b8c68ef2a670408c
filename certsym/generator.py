"""The generator's one entry: route selection, the one certificate, its check, its file.

Phase 1 and phase 2 come from the two routes (docs/CERTIFICATE.md, `barrier.level_set`):
  sos      routes/sos_route.py (p, gamma, B by alternating SOS programs, exact Lie claims),
           then phase2/section.py (the weight box S or a shaped box, its cover, the mass);
  network  routes/network_route.py (B for the network itself by a sampled LP, exact set
           claims, the level-set condition by the cover of phase 2);
  best     both, keeping the certificate of larger mass.
Then the weight set grows by more disjoint boxes (--weight-set union or sampled), the
independent checker (certsym.checker) re-checks the whole certificate, and only an accepted
certificate is written (atomically). Every limit is a count; the time limits below are the
command line's defaults and may be None (no limit).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path

import sympy as sp

from certsym import checker, deadline, executor, progress
from certsym.checker.network import decimal_down, mass_text
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import System, load_system, parse_expression
from certsym.phase2.section import certify_weights, extend_weights
from certsym.routes import network_route
from certsym.routes.sos_route import certify_barrier

ROUTES = ("best", "network", "sos")
SKIP_GAIN = Fraction(1, 10**6)    # --route best: a later route is skipped when the mass found is within this of 1


@dataclass(frozen=True)
class Options:
    """Every option of `certsym barrier`, `weights` and `generate`, with the CLI's defaults."""
    route: str = "best"
    deg_p: int | None = None            # default: the paper's ([paper] deg_p of the system file)
    deg_b: int | None = None            # default: the paper's (sos), 4 (network)
    fit: str = "region"
    taylor_degree: int = 5
    seed: int = 0
    deg_b_max: int | None = None
    search_time: float | None = 40.0    # the SOS barrier search, seconds
    target: str = "state-wise"
    max_boxes: int = 200_000
    weight_set: str = "union"
    union_time: float | None = 120.0    # the union (or sampled) boxes, seconds
    delta: str = "1/2"
    samples: int = 200
    keep_uniform: bool = False          # the first box is S = mu +- r sigma (its own cover), never a shaped box
    phase2_time: float | None = 180.0   # the first weight box of each candidate, seconds
    network_time: float | None = 180.0  # the network route's phase 1, seconds
    improve_time: float | None = 220.0  # the network route's radius homotopy (all degrees), seconds
    time_limit: float | None = 600.0    # the whole run (both routes, the union, the check), seconds
    seed_barrier: str | None = None     # network route: the homotopy starts from this B(x) (seed_barrier())
    end: float | None = None            # set by both(): the time.time() by which the routes end

    def with_changes(self, **changes) -> "Options":
        unknown = sorted(set(changes) - set(self.__dataclass_fields__))
        if unknown:
            raise CertsymError(f"unknown option(s): {', '.join(unknown)}")
        return replace(self, **changes)


def log_stderr(*args) -> None:
    """A line on stderr (looked up when called: the stream may be replaced, e.g. by pytest)."""
    print(*args, file=sys.stderr, flush=True)


def load(system_path) -> tuple[System, BNN]:
    """The system file and the network it names."""
    system = load_system(system_path)
    return system, BNN.load(system.weights_path, system.n)


def _degrees(system: System, opts: Options) -> tuple[int, int]:
    deg_p = opts.deg_p if opts.deg_p is not None else int(system.paper.get("deg_p", 2))
    deg_b = opts.deg_b if opts.deg_b is not None else int(system.paper.get("deg_B", 2))
    return deg_p, deg_b


def barrier(system: System, bnn: BNN, opts: Options, log=log_stderr) -> dict:
    """Phase 1 alone (the paper's route): p, gamma, B and the exact SOS claims."""
    deg_p, deg_b = _degrees(system, opts)
    log(f"certsym barrier {system.name}: deg p = {deg_p}, deg B = {deg_b}, fit = {opts.fit}")
    return certify_barrier(system, bnn, deg_p=deg_p, deg_B=deg_b, fit=opts.fit,
                           taylor_degree=opts.taylor_degree, seed=opts.seed, log=log,
                           deg_B_max=opts.deg_b_max, search_time=opts.search_time)


def extend(cert: dict, system: System, bnn: BNN, opts: Options, log=log_stderr) -> dict:
    """Add the union (or sampled) boxes of opts.weight_set to the certificate's first box."""
    if opts.weight_set == "box":
        return cert
    section, stats = extend_weights(cert, cert["weights"], cert["meta"].get("phase2", {}), system,
                                    bnn, opts.weight_set, log=log, max_boxes=opts.max_boxes,
                                    budget=opts.union_time, delta=Fraction(opts.delta),
                                    samples=opts.samples, seed=opts.seed)
    return {**cert, "weights": section, "meta": {**cert["meta"], "phase2": stats}}


def weights(cert: dict, system: System, bnn: BNN, opts: Options, log=log_stderr) -> dict:
    """Phase 2 on a phase-1 certificate: the first box, then opts.weight_set's boxes."""
    log(f"certsym weights {system.name}: target {opts.target}, {bnn.n_bayes} Bayesian weights")
    section, stats = certify_weights(cert, system, bnn, target=opts.target, log=log, max_boxes=opts.max_boxes,
                                     time_budget=opts.phase2_time, keep_uniform=opts.keep_uniform)
    cert = {**cert, "weights": section}
    cert["meta"] = {**cert.get("meta", {}), "phase2": stats}
    return extend(cert, system, bnn, opts, log)


def seed_barrier(system: System, opts: Options):
    """opts.seed_barrier as a SymPy polynomial in the states (None without one), read as the
    system file's expressions are, or a CertsymError: not for the sos route, not a polynomial
    in the states, a constant, or of degree over the network route's deg B. A hint, not a
    claim: the homotopy changes it, and the certificate proves what it ends with."""
    if opts.seed_barrier is None:
        return None
    where = "--seed-barrier"
    if opts.route == "sos":
        raise CertsymError(f"{where}: a start for the network route's homotopy; --route sos does not use one")
    expr = parse_expression(opts.seed_barrier, {str(x): x for x in system.xs}, where)
    deg = opts.deg_b if opts.deg_b is not None else 4
    if not expr.free_symbols <= set(system.xs) or not expr.is_polynomial(*system.xs):
        raise CertsymError(f"{where}: expected a polynomial in the states {', '.join(map(str, system.xs))}, "
                           f"got {opts.seed_barrier!r}")
    if not expr.free_symbols:
        raise CertsymError(f"{where}: {opts.seed_barrier!r} is a constant")
    degree = sp.Poly(expr, *system.xs).total_degree()
    if degree > deg:
        raise CertsymError(f"{where}: degree {degree}, over the network route's deg B = {deg} (--deg-b)")
    box = system.initial.bounding_box()
    if box is not None:
        centre = {x: (lo + hi) / 2 for x, (lo, hi) in zip(system.xs, box)}
        value = expr.xreplace({x: sp.Rational(c.numerator, c.denominator) for x, c in centre.items()})
        if not value > 0:
            raise CertsymError(f"{where}: {value} at the centre of Theta's box; a barrier is > 0 on Theta")
        expr = sp.expand(expr / value)          # B = 1 there, as the band LPs normalize B
    return expr


def _network(system: System, bnn: BNN, opts: Options, log, beat=None) -> dict:
    deg = opts.deg_b if opts.deg_b is not None else 4
    log(f"certsym generate {system.name}: network route, deg B = {deg}")
    cert = network_route.certify(system, bnn, deg_B=deg, taylor_degree=opts.taylor_degree,
                                 seed=opts.seed, log=log, max_boxes=opts.max_boxes,
                                 time_budget=opts.network_time, improve_budget=opts.improve_time,
                                 phase2_time=opts.phase2_time, keep_uniform=opts.keep_uniform,
                                 end=opts.end, seed_barrier=seed_barrier(system, opts))
    if opts.seed_barrier is not None:
        cert["meta"]["seed_barrier"] = opts.seed_barrier
    return cert


def _sos(system: System, bnn: BNN, opts: Options, log, beat=None) -> dict:
    deg_p, deg_b = _degrees(system, opts)
    log(f"certsym generate {system.name}: sos route, deg p = {deg_p}, deg B = {deg_b}")
    cert = certify_barrier(system, bnn, deg_p=deg_p, deg_B=deg_b, fit=opts.fit,
                           taylor_degree=opts.taylor_degree, seed=opts.seed, log=log,
                           deg_B_max=opts.deg_b_max or max(deg_b, 4), search_time=opts.search_time)
    cert["meta"]["route"] = "sos"
    section, stats = certify_weights(cert, system, bnn, target=opts.target, log=log, max_boxes=opts.max_boxes,
                                     time_budget=opts.phase2_time, keep_uniform=opts.keep_uniform, beat=beat)
    cert["weights"] = section
    cert["meta"]["phase2"] = stats
    return cert


def _mass(cert: dict) -> Fraction:
    return Fraction(cert["weights"]["mass_lower_bound"])


CHECK_SHARE = 0.1     # of --time-limit kept for the independent check
LATE_SHARE = 0.5      # --route best: a later route starts after a certificate only with this share left


def within(opts: Options, end: float | None) -> Options:
    """opts with every time budget cut to what is left before `end` (a time.time() value)."""
    if end is None:
        return opts
    left = max(end - time.time(), 1.0)
    cut = lambda v: left if v is None else min(v, left)  # noqa: E731
    return opts.with_changes(search_time=cut(opts.search_time), union_time=cut(opts.union_time),
                             phase2_time=cut(opts.phase2_time), network_time=cut(opts.network_time),
                             improve_time=cut(opts.improve_time), end=end)


def both(system: System, bnn: BNN, opts: Options, log=log_stderr, started: float | None = None) -> dict:
    """Both phases by opts.route (`best` keeps the larger mass), then opts.weight_set's boxes.
    With `best`, a route that cannot beat the mass found before stops: it is skipped when that
    mass is within SKIP_GAIN of 1, and the sos route's bisection stops once its S cannot beat it
    (find_radius). A summary line per route. NotCertified lists every route's failure.
    opts.time_limit bounds the whole run: every budget is cut to what is left (checked between
    steps; an SOS solve runs in a child process killed at the end: certsym.deadline),
    CHECK_SHARE of it stays for the check, a route that has no time left is skipped (and,
    once a certificate is found, one with less than LATE_SHARE of the limit left: it would
    most likely be stopped before it ends), and the best certificate found so far is kept.
    `started`: when the run began (default now; the API passes the time before loading the
    system)."""
    if opts.route not in ROUTES:
        raise CertsymError(f"unknown route {opts.route!r} ({', '.join(ROUTES)})")
    if opts.time_limit is not None and not opts.time_limit > 0:
        raise CertsymError(f"--time-limit: expected seconds > 0, got {opts.time_limit}")
    seed_barrier(system, opts)       # a bad --seed-barrier stops the run before any work
    started = time.time() if started is None else started
    end = None if opts.time_limit is None else started + (1 - CHECK_SHARE) * opts.time_limit
    results, failures = [], []
    for name, route in (("network", _network), ("sos", _sos)):
        if opts.route not in (name, "best"):
            continue
        if end is not None and time.time() >= end:
            failures.append(f"{name} route: not started, the time limit of {opts.time_limit:g} s was reached")
            log(f"  {name} route skipped: the time limit of {opts.time_limit:g} s was reached")
            continue
        beat = max(map(_mass, results), default=None)
        if beat is not None and end is not None and end - time.time() < LATE_SHARE * opts.time_limit:
            # a later route that starts with little time left would most likely be stopped
            # (certsym.deadline) before it produces anything
            failures.append(f"{name} route: not started, less than {LATE_SHARE:.0%} of the time "
                            f"limit was left after a certificate was found")
            log(f"  {name} route skipped: a certificate is found and less than {LATE_SHARE:.0%} of "
                f"the time limit of {opts.time_limit:g} s is left")
            continue
        if beat is not None and 1 - beat <= SKIP_GAIN:
            log(f"  {name} route skipped: the mass found, >= {mass_text(beat)}, leaves at most "
                f"{float(1 - beat):.2g} to gain")
            continue
        t0 = time.time()
        try:
            with deadline.hard(end):
                results.append(route(system, bnn, within(opts, end), log, beat=beat))
            log(f"  {name} route: {summary(results[-1])} ({time.time() - t0:.0f} s)")
        except NotCertified as exc:
            failures.append(f"{name} route: {exc}")
            log(f"  {name} route: not certified ({time.time() - t0:.0f} s): {exc}")
    if not results:
        raise NotCertified("; ".join(failures))
    cert = max(results, key=lambda c: Fraction(c["weights"]["mass_lower_bound"]))
    if end is None or time.time() < end:
        with deadline.hard(end):
            cert = extend(cert, system, bnn, within(opts, end), log)
    else:
        log(f"  the union is skipped: the time limit of {opts.time_limit:g} s was reached")
    if failures:
        cert["meta"]["routes_failed"] = failures
    return cert


def summary(cert: dict) -> str:
    """The uniform box S, the first box and the union W of a certificate, masses rounded down."""
    w, p2 = cert["weights"], cert.get("meta", {}).get("phase2", {})
    box = w["boxes"][0]
    exact = lambda key, fl: Fraction(p2[key]) if p2.get(key) is not None else (  # noqa: E731
        None if p2.get(fl) is None else Fraction(p2[fl]))
    r, m_S, m_1 = exact("uniform_r", "uniform_r_float"), exact("mass_uniform_S", None), exact("mass_first_box", None)
    parts = []
    if r is not None:
        parts.append(f"S = mu +- {decimal_down(r, 4)} sigma verified"
                     + ("" if m_S is None else f" (mass >= {mass_text(m_S)})"))
    if "inner_radius" in box:
        parts.append(f"first box shaped, containing mu +- {decimal_down(Fraction(box['inner_radius']), 4)} sigma"
                     + ("" if m_1 is None else f" (mass >= {mass_text(m_1)})"))
    else:
        parts.append("first box S itself" + (" (--keep-uniform; the shaped box would have mass >= "
                                             f"{mass_text(Fraction(p2['mass_shaped_not_kept']))})"
                                             if p2.get("mass_shaped_not_kept") else ""))
    parts.append(f"W: {len(w['boxes'])} box{'es' if len(w['boxes']) > 1 else ''}, mass >= "
                 f"{mass_text(Fraction(w['mass_lower_bound']))}")
    return "; ".join(parts)


def _check_progress(done: int, total: int, what: str) -> None:
    progress.detail(f"{what}: {done} of {total} leaves")


def check(cert: dict, system: System) -> dict:
    """The independent checker's verdict against the system file; NotCertified on REJECT."""
    progress.phase("the independent check")
    verdict = checker.check_certificate(cert, str(system.source_path), progress=_check_progress,
                                        executor=executor.current())
    if verdict["verdict"] != "ACCEPT":
        raise NotCertified(f"{system.name}: the certificate fails its own check "
                           f"({'; '.join(verdict['reasons'][:3])}); nothing written")
    return verdict


def finish(cert: dict, system: System, out: Path | None) -> dict:
    """Check the certificate and, if accepted and out is given, write it atomically."""
    verdict = check(cert, system)
    if out is not None:
        certificate.write(cert, out)
    return verdict
