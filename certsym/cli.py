"""The certsym command line.

  certsym barrier SYSTEM.toml [--deg-p N] [--deg-b N] [--fit M] [-o FILE]   phase 1
  certsym check [--json] FILE [--system SYSTEM.toml]                         re-check
  certsym falsify SYSTEM.toml                                                simulate

Exit codes: 0 success / ACCEPT, 1 REJECT, 2 bad input, 3 not certified.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from . import certificate
from .errors import CertsymError, NotCertified


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _load(system_path):
    from .controller import BNN
    from .system import load_system
    system = load_system(system_path)
    bnn = BNN.load(system.weights_path, system.n)
    return system, bnn


def default_output(system_name: str) -> Path:
    return Path("certificates") / f"{system_name}.json"


def cmd_barrier(args) -> int:
    from . import checker
    from .pipeline import certify_barrier
    system, bnn = _load(args.system)
    deg_p = args.deg_p if args.deg_p is not None else int(system.paper.get("deg_p", 2))
    deg_b = args.deg_b if args.deg_b is not None else int(system.paper.get("deg_B", 2))
    _log(f"certsym barrier {system.name}: deg p = {deg_p}, deg B = {deg_b}, fit = {args.fit}")
    t0 = time.time()
    cert = certify_barrier(system, bnn, deg_p=deg_p, deg_B=deg_b, fit=args.fit,
                           taylor_degree=args.taylor_degree, seed=args.seed, log=_log,
                           deg_B_max=args.deg_b_max, search_time=args.search_time)
    deg_b = cert["meta"]["deg_B"]
    verdict = checker.check_certificate(cert, str(system.source_path))
    if verdict["verdict"] != "ACCEPT":
        raise NotCertified(f"{system.name}: the generated certificate fails its own check "
                           f"({'; '.join(verdict['reasons'][:3])}); nothing written")
    out = Path(args.output) if args.output else default_output(system.name)
    cert["meta"]["system_file"] = str(Path(args.system))
    certificate.write(cert, out)
    print(f"{system.name}: gamma = {cert['barrier']['gamma']} "
          f"(~{float(eval_fraction(cert['barrier']['gamma'])):.4g}), deg B = {deg_b}, "
          f"{len(cert['barrier']['claims'])} exact SOS claims, checked ACCEPT, "
          f"{time.time() - t0:.1f} s -> {out}")
    return 0


def _system_of(cert: dict, given):
    if given:
        return given
    path = cert.get("meta", {}).get("system_file")
    if not path:
        raise CertsymError("the certificate does not name its system file; pass --system")
    return path


def cmd_weights(args) -> int:
    cert = certificate.read(args.certificate)
    system, bnn = _load(_system_of(cert, args.system))
    if system.sha256 != cert["barrier"]["system"]["sha256"]:
        raise CertsymError(f"{args.certificate}: the certificate speaks of other system or "
                           f"weights files than {system.source_path.name} (sha256 differs)")
    return _add_weights(cert, system, bnn, args, Path(args.output or args.certificate))


def _add_weights(cert, system, bnn, args, out: Path) -> int:
    from . import checker
    from .weights import certify_weights
    _log(f"certsym weights {system.name}: target {args.target}, {bnn.n_bayes} Bayesian weights")
    section, stats = certify_weights(cert, system, bnn, target=args.target, log=_log,
                                     max_boxes=args.max_boxes)
    cert = dict(cert)
    cert["weights"] = section
    cert.setdefault("meta", {})["phase2"] = stats
    cert = _extend(cert, system, bnn, args)
    section, stats = cert["weights"], cert["meta"]["phase2"]
    verdict = checker.check_certificate(cert, str(system.source_path))
    if verdict["verdict"] != "ACCEPT":
        raise NotCertified(f"{system.name}: the weight-set certificate fails its own check "
                           f"({'; '.join(verdict['reasons'][:3])}); nothing written")
    certificate.write(cert, out)
    print(f"{system.name}: box S = mu +- {stats['box_radius_float']:.4g} sigma, mass >= "
          f"{section['mass_lower_bound']} (~{stats['mass_float']:.4g}), "
          f"{stats['boxes']} box(es), {stats['cover_leaves']} cover leaves, checked ACCEPT, "
          f"{stats['time_phase2_s']:.1f} s -> {out}")
    return 0


def eval_fraction(text: str):
    from fractions import Fraction
    return Fraction(text)


def cmd_check(args) -> int:
    from . import checker
    argv = [args.file] + (["--system", args.system] if args.system else []) + \
        (["--json"] if args.json else [])
    return checker.main(argv)


def _falsify_radius(system, text: str) -> float:
    if text == "paper":
        if "r_S" not in system.paper:
            raise CertsymError(f"{system.name}: the system file has no [paper] r_S")
        return float(system.paper["r_S"])
    try:
        r = float(text)
    except ValueError:
        raise CertsymError(f"--radius: expected a number or 'paper', got {text!r}") from None
    if not (r >= 0 and np.isfinite(r)):
        raise CertsymError(f"--radius: expected a finite radius >= 0, got {text!r}")
    return r


def cmd_falsify(args) -> int:
    from .simulate import find_unsafe_trajectory
    system, bnn = _load(args.system)
    rng = np.random.default_rng(args.seed)
    if args.samples is None:
        args.samples = 200 if args.radius is None else 100
    if args.radius is None and (args.search or args.strategies):
        raise CertsymError("--search and --strategies need --radius R")
    if args.radius is not None:
        return _falsify_adversarial(system, bnn, _falsify_radius(system, args.radius), rng, args)
    hit = find_unsafe_trajectory(system, lambda t, x: bnn.forward(x[None])[0], rng,
                                 k=args.samples, t_final=args.time)
    if hit is None:
        print(f"{system.name}: no sampled trajectory of the mean network from Theta reached X_u "
              f"({args.samples} starts, t <= {args.time}); this is testing, not a proof")
        return 0
    x0, x_hit = hit
    print(f"{system.name}: the mean network's closed loop from {np.round(x0, 6).tolist()} "
          f"reaches X_u at {np.round(x_hit, 6).tolist()} (float simulation)")
    return 1


def _starts_text(system, k: int) -> str:
    extra = {"box": " and the corners of Theta", "ball": " and the axis extremes of Theta"}
    return f"{k} starts{extra.get(system.initial.kind, '')}"


def _falsify_adversarial(system, bnn, r: float, rng, args) -> int:
    """Weights varying in time inside W(r) = mu +- r sigma: an attacker steers u(t) within the
    range of the network over W(r) at the current state (simulate.find_adversarial_trajectory)."""
    from .simulate import STRATEGIES, find_adversarial_trajectory, find_constant_weight_violation
    if bnn.n_bayes == 0:
        raise CertsymError(f"{system.name}: the network has no Bayesian weights")
    strategies = tuple(args.strategies.split(",")) if args.strategies else STRATEGIES
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad:
        raise CertsymError(f"--strategies: unknown {', '.join(bad)} "
                           f"(known: {', '.join(STRATEGIES)})")
    t0 = time.time()
    if args.search:
        return _falsify_search(system, bnn, r, strategies, args)
    hit = find_adversarial_trajectory(system, bnn, r, rng, k=args.samples, t_final=args.time,
                                      strategies=strategies)
    if hit is None:
        print(f"{system.name}: no adversarial trajectory found with weights varying in "
              f"W(r = {r:.10g}) ({_starts_text(system, args.samples)}, strategies "
              f"{', '.join(strategies)}, t <= {args.time}, {time.time() - t0:.1f} s); "
              f"this is testing, not a proof")
        return 0
    x0, x_hit, strategy = hit
    const = find_constant_weight_violation(system, bnn, r, x0, [x0, x_hit], rng,
                                           t_final=args.time)
    if const is None:
        extra = "constant weights tried (the extreme vertices at the start and the hit, 20 " \
                "random vertices of W) stayed safe"
    else:
        extra = f"even constant weights ({const[0]}) reach X_u at " \
                f"{np.round(const[1], 6).tolist()}"
    print(f"{system.name}: with weights varying in W(r = {r:.10g}) an attacker drives the closed "
          f"loop from {np.round(x0, 6).tolist()} into X_u at {np.round(x_hit, 6).tolist()} "
          f"(strategy {strategy}, float simulation): no certificate can prove W({r:.10g}) safe; "
          f"{extra}")
    return 1


def _falsify_search(system, bnn, r_hi: float, strategies, args) -> int:
    from .simulate import smallest_adversarial_radius
    t0 = time.time()
    r, hit = smallest_adversarial_radius(system, bnn, r_hi=r_hi, steps=args.search_steps,
                                         seed=args.seed, k=args.samples, t_final=args.time,
                                         strategies=strategies)
    if hit is None:
        print(f"{system.name}: no adversarial trajectory found with weights varying in "
              f"W(r = {r_hi:.10g}), the upper end of the search "
              f"({_starts_text(system, args.samples)}, t <= {args.time}, {time.time() - t0:.1f} s); this is testing, "
              f"not a proof")
        return 0
    x0, x_hit, strategy = hit
    print(f"{system.name}: smallest attacked radius by bisection on [0, {r_hi:.10g}] "
          f"({args.search_steps} steps): r = {r:.10g}; with weights varying in W(r = {r:.10g}) an "
          f"attacker drives the closed loop from {np.round(x0, 6).tolist()} into X_u at "
          f"{np.round(x_hit, 6).tolist()} (strategy {strategy}, float simulation): no "
          f"certificate can prove W({r:.10g}) safe ({time.time() - t0:.1f} s)")
    return 1


def cmd_generate(args) -> int:
    """Both phases by the chosen route; `best` keeps the certificate with the larger mass."""
    from . import checker
    system, bnn = _load(args.system)
    out = Path(args.output) if args.output else default_output(system.name)
    results, failures = [], []
    if args.route in ("network", "best"):
        try:
            results.append(_network_route(system, bnn, args))
        except NotCertified as exc:
            failures.append(f"network route: {exc}")
            _log(f"  network route failed: {exc}")
    if args.route in ("sos", "best"):
        try:
            results.append(_sos_route(system, bnn, args))
        except NotCertified as exc:
            failures.append(f"sos route: {exc}")
            _log(f"  sos route failed: {exc}")
    if not results:
        from .simulate import find_unsafe_trajectory
        hit = find_unsafe_trajectory(system, lambda t, x: bnn.forward(x[None])[0],
                                     np.random.default_rng(args.seed), k=100)
        if hit is not None:
            failures.insert(0, "the mean network's closed loop from "
                            f"{np.round(hit[0], 4).tolist()} reaches X_u at "
                            f"{np.round(hit[1], 4).tolist()} (simulation): no certificate can "
                            "exist for this network")
        raise NotCertified("; ".join(failures))
    cert = max(results, key=lambda c: eval_fraction(c["weights"]["mass_lower_bound"]))
    cert = _extend(cert, system, bnn, args)
    cert["meta"]["system_file"] = str(Path(args.system))
    if failures:
        cert["meta"]["routes_failed"] = failures
    verdict = checker.check_certificate(cert, str(system.source_path))
    if verdict["verdict"] != "ACCEPT":
        raise NotCertified(f"{system.name}: the certificate fails its own check "
                           f"({'; '.join(verdict['reasons'][:3])}); nothing written")
    certificate.write(cert, out)
    w = cert["weights"]
    box = w["boxes"][0]
    r = box.get("radius", box.get("inner_radius"))
    shape = "box S = mu +-" if "radius" in box else "shaped box containing S = mu +-"
    more = f" and {len(w['boxes']) - 1} more boxes" if len(w["boxes"]) > 1 else ""
    print(f"{system.name}: route {cert['meta'].get('route', 'sos')}, {shape} "
          f"{float(eval_fraction(r)):.4g} sigma{more}, mass >= "
          f"{float(eval_fraction(w['mass_lower_bound'])):.10g}, checked ACCEPT -> {out}")
    return 0


def _extend(cert, system, bnn, args):
    """Add the union (or sampled) boxes of --weight-set to the certificate's first box."""
    from fractions import Fraction
    from .weights import extend_weights
    if args.weight_set == "box":
        return cert
    section, stats = extend_weights(cert, cert["weights"], cert["meta"].get("phase2", {}), system,
                                    bnn, args.weight_set, log=_log, max_boxes=args.max_boxes,
                                    budget=args.union_time, delta=Fraction(args.delta),
                                    samples=args.samples, seed=args.seed)
    cert = dict(cert)
    cert["weights"] = section
    cert["meta"] = {**cert["meta"], "phase2": stats}
    return cert


def _network_route(system, bnn, args) -> dict:
    from . import network_barrier
    deg = args.deg_b if args.deg_b is not None else 4
    _log(f"certsym generate {system.name}: network route, deg B = {deg}")
    return network_barrier.certify(system, bnn, deg_B=deg, taylor_degree=args.taylor_degree,
                                   seed=args.seed, log=_log, max_boxes=args.max_boxes)


def _sos_route(system, bnn, args) -> dict:
    from .pipeline import certify_barrier
    from .weights import certify_weights
    deg_p = args.deg_p if args.deg_p is not None else int(system.paper.get("deg_p", 2))
    deg_b = args.deg_b if args.deg_b is not None else int(system.paper.get("deg_B", 2))
    _log(f"certsym generate {system.name}: sos route, deg p = {deg_p}, deg B = {deg_b}")
    cert = certify_barrier(system, bnn, deg_p=deg_p, deg_B=deg_b, fit=args.fit,
                           taylor_degree=args.taylor_degree, seed=args.seed, log=_log,
                           deg_B_max=args.deg_b_max or max(deg_b, 4),
                           search_time=args.search_time)
    cert["meta"]["route"] = "sos"
    section, stats = certify_weights(cert, system, bnn, target=args.target, log=_log,
                                     max_boxes=args.max_boxes)
    cert["weights"] = section
    cert["meta"]["phase2"] = stats
    return cert


def cmd_latex(args) -> int:
    from .export import latex_appendix
    cert = certificate.read(args.certificate)
    tex = latex_appendix(cert, args.certificate, fragment=args.fragment)
    out = Path(args.output) if args.output else Path(args.certificate).with_suffix(".tex")
    certificate.atomic_write_text(out, tex)
    print(f"wrote {out}")
    return 0


def cmd_plot(args) -> int:
    from .export import plot_certificate
    if args.certificate.endswith(".toml"):          # a system without certificate
        cert, (system, bnn) = None, _load(args.certificate)
    else:
        cert = certificate.read(args.certificate)
        system, bnn = _load(_system_of(cert, args.system))
    out = Path(args.output) if args.output else Path(args.certificate).with_suffix(".png")
    plot_certificate(cert, system, bnn, out)
    print(f"wrote {out}")
    return 0


def cmd_bench(args) -> int:
    from . import bench
    if args.intervals:
        for name in args.names or ["unstable_lds", "unstable_lds_all", "chesi_4d"]:
            bench.interval_throughput(name, log=_log)
        return 0
    if args.phase1:
        return bench.phase1(args.names, Path(args.out) / "phase1", not args.no_readme, log=_log)
    return bench.main(args.names, Path(args.out), [], not args.no_readme, log=_log,
                      jobs=args.jobs)


def _barrier_options(b) -> None:
    b.add_argument("system")
    b.add_argument("--deg-p", type=int, default=None, help="degree of p (default: the paper's)")
    b.add_argument("--deg-b", type=int, default=None, help="degree of B (default: the paper's)")
    b.add_argument("--fit", default="region", choices=["region", "trajectories", "mixed", "minimax"],
                   help="where p is fitted to the mean network (default: region)")
    b.add_argument("--taylor-degree", type=int, default=5)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("-o", "--output", default=None, help="default: certificates/NAME.json")
    b.add_argument("--deg-b-max", type=int, default=None,
                   help="if no barrier of degree --deg-b is found, retry with degree +2, ... up "
                        "to this (e.g. pendulum_all: --deg-b-max 4)")
    b.add_argument("--search-time", type=float, default=40.0,
                   help="seconds for the numerical barrier search (default 40)")


def _weights_options(w) -> None:
    w.add_argument("--target", default="state-wise", choices=["state-wise", "tube"])
    w.add_argument("--max-boxes", type=int, default=200_000,
                   help="cover size limit per radius tried")
    w.add_argument("--weight-set", default="union", choices=["box", "union", "sampled"],
                   help="box: S (or the shaped box) alone; union (default): more disjoint boxes "
                        "by branch and bound in weight space; sampled: the paper's Algorithm 1 "
                        "(boxes w' +- delta*sigma at posterior samples, disjoint ones kept)")
    w.add_argument("--union-time", type=float, default=120.0,
                   help="seconds for the union or sampled boxes (default 120)")
    w.add_argument("--delta", default="1/2", help="half-width of the sampled boxes, in sigmas")
    w.add_argument("--samples", type=int, default=200, help="posterior samples (sampled)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="certsym", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("barrier", help="phase 1: barrier certificate for p +- gamma")
    _barrier_options(b)
    b.set_defaults(func=cmd_barrier)
    w = sub.add_parser("weights", help="phase 2: add a verified safe weight set to a certificate")
    w.add_argument("certificate")
    w.add_argument("--system", default=None, help="default: the system file the certificate names")
    _weights_options(w)
    w.add_argument("-o", "--output", default=None, help="default: overwrite the certificate")
    w.set_defaults(func=cmd_weights)
    g = sub.add_parser("generate", help="phase 1 and phase 2")
    _barrier_options(g)
    _weights_options(g)
    g.add_argument("--route", default="best", choices=["best", "network", "sos"],
                   help="network: B searched against the network; sos: the paper's B for "
                        "p +- gamma; best (default): both, keep the larger mass")
    g.set_defaults(func=cmd_generate)
    c = sub.add_parser("check", help="re-check a certificate with the independent checker")
    c.add_argument("file")
    c.add_argument("--system", default=None, help="also confirm it speaks of this system file")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_check)
    lx = sub.add_parser("latex", help="paper-appendix LaTeX of a certificate")
    lx.add_argument("certificate")
    lx.add_argument("-o", "--output", default=None, help="default: CERT.tex")
    lx.add_argument("--fragment", action="store_true", help="a body to \\input into a paper")
    lx.set_defaults(func=cmd_latex)
    pl = sub.add_parser("plot", help="zero level set, sets and closed-loop trajectories")
    pl.add_argument("certificate", help="a certificate, or a system file (no B: mean-network paths)")
    pl.add_argument("--system", default=None)
    pl.add_argument("-o", "--output", default=None, help="default: CERT.png")
    pl.set_defaults(func=cmd_plot)
    bn = sub.add_parser("bench", help="generate and check the bundled benchmarks; tables")
    bn.add_argument("names", nargs="*", help="benchmark names (default: all twelve)")
    bn.add_argument("--out", default="certificates", help="folder for certificates and tables")
    bn.add_argument("--no-readme", action="store_true", help="do not update README.md")
    bn.add_argument("--jobs", type=int, default=1, help="benchmarks run at the same time")
    bn.add_argument("--phase1", action="store_true",
                    help="only phase 1 (the SOS route); certificates in OUT/phase1/")
    bn.add_argument("--intervals", action="store_true",
                    help="only measure interval box checks per second (numpy vs mpmath)")
    bn.set_defaults(func=cmd_bench)
    f = sub.add_parser("falsify", help="simulate the mean network (or, with --radius, an "
                       "attacker steering the weights inside W(r)) from Theta, look for X_u")
    f.add_argument("system")
    f.add_argument("--radius", default=None, metavar="R",
                   help="attack with weights varying in time inside W(R) = mu +- R sigma; R a "
                        "number or 'paper' (the [paper] r_S of the system file)")
    f.add_argument("--strategies", default=None,
                   help="with --radius: comma-separated subset of greedy,lookahead,lo,hi,random")
    f.add_argument("--samples", type=int, default=None,
                   help="sampled starts in Theta (default 200; with --radius 100, plus corners)")
    f.add_argument("--search", action="store_true",
                   help="with --radius R: bisection on [0, R] for the smallest radius at which "
                        "the attack succeeds (an upper bound of the safe radii, float evidence)")
    f.add_argument("--search-steps", type=int, default=8)
    f.add_argument("--time", type=float, default=10.0)
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=cmd_falsify)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except NotCertified as exc:
        print(f"certsym: not certified: {exc}", file=sys.stderr)
        return 3
    except CertsymError as exc:
        print(f"certsym: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("certsym: interrupted; nothing written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
