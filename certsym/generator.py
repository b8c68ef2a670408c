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
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path

from certsym import checker
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import System, load_system
from certsym.phase2.section import certify_weights, extend_weights
from certsym.routes import network_route
from certsym.routes.sos_route import certify_barrier

ROUTES = ("best", "network", "sos")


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
    phase2_time: float | None = 180.0   # the first weight box of each candidate, seconds
    network_time: float | None = 180.0  # the network route's phase 1, seconds
    improve_time: float | None = 240.0  # the network route's radius rounds, seconds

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
    section, stats = certify_weights(cert, system, bnn, target=opts.target, log=log,
                                     max_boxes=opts.max_boxes, time_budget=opts.phase2_time)
    cert = {**cert, "weights": section}
    cert["meta"] = {**cert.get("meta", {}), "phase2": stats}
    return extend(cert, system, bnn, opts, log)


def _network(system: System, bnn: BNN, opts: Options, log) -> dict:
    deg = opts.deg_b if opts.deg_b is not None else 4
    log(f"certsym generate {system.name}: network route, deg B = {deg}")
    return network_route.certify(system, bnn, deg_B=deg, taylor_degree=opts.taylor_degree,
                                 seed=opts.seed, log=log, max_boxes=opts.max_boxes,
                                 time_budget=opts.network_time, improve_budget=opts.improve_time,
                                 phase2_time=opts.phase2_time)


def _sos(system: System, bnn: BNN, opts: Options, log) -> dict:
    deg_p, deg_b = _degrees(system, opts)
    log(f"certsym generate {system.name}: sos route, deg p = {deg_p}, deg B = {deg_b}")
    cert = certify_barrier(system, bnn, deg_p=deg_p, deg_B=deg_b, fit=opts.fit,
                           taylor_degree=opts.taylor_degree, seed=opts.seed, log=log,
                           deg_B_max=opts.deg_b_max or max(deg_b, 4), search_time=opts.search_time)
    cert["meta"]["route"] = "sos"
    section, stats = certify_weights(cert, system, bnn, target=opts.target, log=log,
                                     max_boxes=opts.max_boxes, time_budget=opts.phase2_time)
    cert["weights"] = section
    cert["meta"]["phase2"] = stats
    return cert


def both(system: System, bnn: BNN, opts: Options, log=log_stderr) -> dict:
    """Both phases by opts.route (`best` keeps the larger mass), then opts.weight_set's boxes.
    NotCertified lists every route's failure."""
    if opts.route not in ROUTES:
        raise CertsymError(f"unknown route {opts.route!r} ({', '.join(ROUTES)})")
    results, failures = [], []
    for name, route in (("network", _network), ("sos", _sos)):
        if opts.route in (name, "best"):
            try:
                results.append(route(system, bnn, opts, log))
            except NotCertified as exc:
                failures.append(f"{name} route: {exc}")
                log(f"  {name} route failed: {exc}")
    if not results:
        raise NotCertified("; ".join(failures))
    cert = max(results, key=lambda c: Fraction(c["weights"]["mass_lower_bound"]))
    cert = extend(cert, system, bnn, opts, log)
    if failures:
        cert["meta"]["routes_failed"] = failures
    return cert


def check(cert: dict, system: System) -> dict:
    """The independent checker's verdict against the system file; NotCertified on REJECT."""
    verdict = checker.check_certificate(cert, str(system.source_path))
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
