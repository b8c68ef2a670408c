"""The certsym command line: argument parsing only; each command calls the API (api.py) or a
tool (tools/).

  certsym barrier SYSTEM.toml [--deg-p N] [--deg-b N] [--fit M] [-o FILE]   phase 1 (sos route)
  certsym weights CERT [--target T] [--weight-set S] [-o FILE]              phase 2 on a phase-1 CERT
  certsym generate SYSTEM.toml [--route best|network|sos] [-o FILE]         both phases
  certsym check [--json] FILE [--system SYSTEM.toml]                        the independent checker
  certsym falsify SYSTEM.toml [--radius R|paper [--search]]                 simulation and attacks
  certsym refute SYSTEM.toml [--radius R|paper|mean] [-o FILE]              checked counterexample
  certsym latex CERT [-o FILE] [--fragment]                                 paper-appendix LaTeX
  certsym plot CERT|SYSTEM.toml [-o FILE.png]                               level set, trajectories
  certsym bench [NAMES...] [--phase1|--scaling] [--jobs N]                  the benchmarks, tables
  certsym import-torch MODEL.pt -o WEIGHTS.npz                              a PyTorch BNN as certsym's NPZ

Exit codes: 0 success / ACCEPT, 1 REJECT, 2 bad input, 3 not certified.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

from certsym import checker, memory
from certsym.checker.network import decimal_down
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.lazy import lazy_module
from certsym.version import __version__

api = lazy_module("certsym.api")                  # the generator: loaded by the commands using it
bench = lazy_module("certsym.tools.bench")
scaling = lazy_module("certsym.tools.scaling")
simulate = lazy_module("certsym.tools.simulate")


def _log(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


BARRIER_OPTIONS = ("deg_p", "deg_b", "fit", "taylor_degree", "seed", "deg_b_max", "search_time")
CLUSTER_OPTIONS = ("workers", "scheduler")
WEIGHTS_OPTIONS = ("target", "max_boxes", "weight_set", "union_time", "delta", "samples", "seed", "keep_uniform")
GENERATE_OPTIONS = ("time_limit", "seed_barrier", "improve_time")


def default_output(system_name: str) -> Path:
    return Path("certificates") / f"{system_name}.json"


def _options(args, names) -> dict:
    return {k: getattr(args, k) for k in names}


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {text!r}")
    return v


def _output(args, system_path) -> Path:
    return Path(args.output) if args.output else default_output(api.load_system(system_path).system.name)


def cmd_barrier(args) -> int:
    t0 = time.time()
    r = api.barrier(args.system, output=_output(args, args.system), log=_log, **_options(args, BARRIER_OPTIONS))
    cert = r.certificate
    print(f"{cert['barrier']['system']['name']}: gamma = {cert['barrier']['gamma']} "
          f"(>= {decimal_down(Fraction(cert['barrier']['gamma']), 4)}), deg B = {cert['meta']['deg_B']}, "
          f"{len(cert['barrier']['claims'])} exact SOS claims, checked ACCEPT, "
          f"{time.time() - t0:.1f} s -> {r.path}")
    return 0


def cmd_weights(args) -> int:
    r = api.weights(args.certificate, system=args.system, output=Path(args.output or args.certificate), log=_log,
                    **_options(args, WEIGHTS_OPTIONS + CLUSTER_OPTIONS))
    stats = r.certificate["meta"]["phase2"]
    print(f"{r.verdict.system}: {api.summary(r.certificate)}; {stats['cover_leaves']} cover leaves, checked ACCEPT, "
          f"{stats['time_phase2_s']:.1f} s -> {r.path}")
    return 0


def cmd_generate(args) -> int:
    r = api.generate(args.system, output=_output(args, args.system), log=_log, route=args.route,
                     **_options(args, BARRIER_OPTIONS + WEIGHTS_OPTIONS + CLUSTER_OPTIONS + GENERATE_OPTIONS))
    print(f"{r.verdict.system}: route {r.route}; {api.summary(r.certificate)}; checked ACCEPT -> {r.path}")
    return 0


def _cluster_options(p) -> None:
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="a local dask cluster of N single-threaded worker processes for the covers (default: "
                        "the machine's cores, started only for work of several chunks; 1: this process alone, "
                        "dask not imported); the result is the same")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="also use the dask cluster of this scheduler (tcp://HOST:PORT; start `dask scheduler` "
                        "and `dask worker ADDRESS` on the machines)")


def cmd_check(args) -> int:
    """Certificates and refutation files alike (the checker dispatches on "format")."""
    argv = [args.file] + (["--system", args.system] if args.system else []) + (["--json"] if args.json else [])
    argv += (["--workers", str(args.workers)] if args.workers is not None else []) + (
        ["--scheduler", args.scheduler] if args.scheduler else [])
    return checker.main(argv)


def cmd_refute(args) -> int:
    system = api.load_system(args.system).system
    out = Path(args.output) if args.output else Path("certificates") / "refutations" / f"{system.name}.json"
    try:
        r = api.refute(args.system, radius=args.radius, output=out, log=_log, seed=args.seed,
                       samples=args.samples, t_final=args.time, order=args.order, prec=args.prec)
    except NotCertified as exc:
        print(f"certsym: not refuted: {exc}", file=sys.stderr)
        return 3
    print(f"{system.name}: REFUTED W(R = {r.refutation['radius']}) with {r.weights}: from x0 = "
          f"[{', '.join(f'{float(v):.6g}' for v in r.x0)}] the closed loop reaches X_u by t = "
          f"{float(r.hit_time):.10g} ({r.steps} steps, {r.crossing_steps} first-order), checked REFUTED "
          f"in {r.timings['check']} s -> {out}")
    return 0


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
    system, bnn = api.load_system(args.system)
    rng = np.random.default_rng(args.seed)
    if args.samples is None:
        args.samples = 200 if args.radius is None else 100
    if args.radius is None and (args.search or args.strategies):
        raise CertsymError("--search and --strategies need --radius R")
    if args.radius is not None:
        return _falsify_adversarial(system, bnn, _falsify_radius(system, args.radius), rng, args)
    hit = simulate.find_unsafe_trajectory(system, lambda t, x: bnn.forward(x[None])[0], rng,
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
    range of the network over W(r) at the current state (tools/simulate.py)."""
    if bnn.n_bayes == 0:
        raise CertsymError(f"{system.name}: the network has no Bayesian weights")
    strategies = tuple(args.strategies.split(",")) if args.strategies else simulate.STRATEGIES
    bad = [s for s in strategies if s not in simulate.STRATEGIES]
    if bad:
        raise CertsymError(f"--strategies: unknown {', '.join(bad)} "
                           f"(known: {', '.join(simulate.STRATEGIES)})")
    t0 = time.time()
    if args.search:
        return _falsify_search(system, bnn, r, strategies, args)
    hit = simulate.find_adversarial_trajectory(system, bnn, r, rng, k=args.samples, t_final=args.time,
                                      strategies=strategies)
    if hit is None:
        print(f"{system.name}: no adversarial trajectory found with weights varying in "
              f"W(r = {r:.10g}) ({_starts_text(system, args.samples)}, strategies "
              f"{', '.join(strategies)}, t <= {args.time}, {time.time() - t0:.1f} s); "
              f"this is testing, not a proof")
        return 0
    x0, x_hit, strategy = hit
    const = simulate.find_constant_weight_violation(system, bnn, r, x0, [x0, x_hit], rng,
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
    t0 = time.time()
    r, hit = simulate.smallest_adversarial_radius(system, bnn, r_hi=r_hi, steps=args.search_steps,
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


def cmd_latex(args) -> int:
    out = Path(args.output) if args.output else Path(args.certificate).with_suffix(".tex")
    api.write_latex(certificate.read(args.certificate), out, args.certificate, fragment=args.fragment,
                    system=args.system)
    print(f"wrote {out}")
    return 0


def cmd_plot(args) -> int:
    out = Path(args.output) if args.output else Path(args.certificate).with_suffix(".png")
    api.write_plot(args.certificate, out, system=args.system)
    print(f"wrote {out}")
    return 0


def cmd_import_torch(args) -> int:
    layers = None if args.layers is None else tuple(args.layers.split(","))
    out = api.import_torch(args.model, args.output, layers=layers, fixed=args.fixed)
    print(f"wrote {out.path}: {out.description}")
    return 0


def cmd_bench(args) -> int:
    layout = bench.Layout.make(args.examples, args.out, args.results, args.readme, args.no_readme)
    if args.intervals:
        for name in args.names or ["unstable_lds", "unstable_lds_all", "chesi_4d"]:
            bench.interval_throughput(name, layout, log=_log)
        return 0
    if args.phase1:
        return bench.phase1(args.names, layout, log=_log)
    if args.scaling:
        print(scaling.table(scaling.run(layout, args.scheduler, log=_log, repeat=args.rounds)), end="")
        return 0
    return bench.main(args.names, layout, ["--time-limit", repr(args.time_limit)], log=_log, jobs=args.jobs)


def _barrier_options(b) -> None:
    b.add_argument("system", help="the system file (TOML, examples/benchmarks/README.md)")
    b.add_argument("--deg-p", type=int, default=None,
                   help="degree of the polynomial controller p (sos route; default: [paper] deg_p of the system "
                        "file, else 2)")
    b.add_argument("--deg-b", type=int, default=None,
                   help="degree of B (default: sos route [paper] deg_B of the system file, else 2; network route 4)")
    b.add_argument("--fit", default="region", choices=["region", "trajectories", "mixed", "minimax"],
                   help="where p is fitted to the mean network (default: region)")
    b.add_argument("--taylor-degree", type=int, default=5,
                   help="degree of the Taylor models of non-polynomial dynamics (default 5)")
    b.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0; the runs are repeatable)")
    b.add_argument("-o", "--output", default=None, help="the certificate file (default: certificates/NAME.json)")
    b.add_argument("--deg-b-max", type=int, default=None,
                   help="if no barrier of degree --deg-b is found, retry with degree +2, ... up "
                        "to this (e.g. pendulum_all: --deg-b-max 4)")
    b.add_argument("--search-time", type=float, default=40.0,
                   help="seconds for the numerical barrier search (default 40)")


def _weights_options(w) -> None:
    w.add_argument("--target", default="state-wise", choices=["state-wise", "tube"],
                   help="state-wise (default): dB/dt > 0 on B = 0 for the network itself; tube: the network "
                        "stays within p +- gamma (the paper's condition)")
    w.add_argument("--max-boxes", type=int, default=200_000,
                   help="cover size limit per radius tried (default 200000)")
    w.add_argument("--weight-set", default="union", choices=["box", "union", "sampled"],
                   help="box: S (or the shaped box) alone; union (default): more disjoint boxes "
                        "by branch and bound in weight space; sampled: the paper's Algorithm 1 "
                        "(boxes w' +- delta*sigma at posterior samples, disjoint ones kept)")
    w.add_argument("--keep-uniform", action="store_true",
                   help="keep S = mu +- r sigma (with its own cover) as the first box, never a shaped box, so "
                        "that 'every weight within r sigma' is in the certificate; the union grows around S")
    w.add_argument("--union-time", type=float, default=120.0,
                   help="seconds for the union or sampled boxes (default 120)")
    w.add_argument("--delta", default="1/2", help="half-width of the sampled boxes, in sigmas (default 1/2)")
    w.add_argument("--samples", type=int, default=200, help="posterior samples of --weight-set sampled (default 200)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="certsym", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"certsym {__version__}",
                    help="print the version and exit")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("barrier", help="phase 1: barrier certificate for p +- gamma")
    _barrier_options(b)
    b.set_defaults(func=cmd_barrier)
    w = sub.add_parser("weights", help="phase 2: add a verified safe weight set to a certificate")
    w.add_argument("certificate", help="a phase-1 certificate (certsym barrier)")
    w.add_argument("--system", default=None,
                   help="its system file (default: the one the certificate names, found relative to it)")
    _weights_options(w)
    _cluster_options(w)
    w.add_argument("--seed", type=int, default=0, help="seed of the sampled boxes (default 0)")
    w.add_argument("-o", "--output", default=None, help="the certificate file (default: overwrite the certificate)")
    w.set_defaults(func=cmd_weights)
    g = sub.add_parser("generate", help="phase 1 and phase 2")
    _barrier_options(g)
    _weights_options(g)
    _cluster_options(g)
    g.add_argument("--route", default="best", choices=["best", "network", "sos"],
                   help="network: B searched against the network; sos: the paper's B for "
                        "p +- gamma; best (default): both, keep the larger mass (a route that cannot beat "
                        "the mass found stops)")
    g.add_argument("--time-limit", type=_seconds, default=600.0, metavar="SECONDS",
                   help="bound of the whole run (default 600): every stage's budget is cut to what is left, "
                        "the best certificate found so far is checked and written, or exit 3 with the reason")
    g.add_argument("--homotopy-time", dest="improve_time", type=_seconds, default=220.0, metavar="SECONDS",
                   help="network route: seconds for the radius homotopy, all degrees of B (default 220; "
                        "within --time-limit)")
    g.add_argument("--seed-barrier", default=None, metavar="EXPR",
                   help="network route: start the radius homotopy from this polynomial B(x) in the states "
                        "(degree <= deg B; B > 0 on Theta, B < 0 on X_u) instead of the mean network's LP, "
                        "with Theta's boundary sampled densely (a hint: the certificate proves what the "
                        "homotopy ends with)")
    g.set_defaults(func=cmd_generate)
    c = sub.add_parser("check", help="re-check a certificate (or a refutation) with the independent checker")
    c.add_argument("file", help="a certificate or refutation file (JSON)")
    c.add_argument("--system", default=None, metavar="SYSTEM.toml",
                   help="also confirm it speaks of this system file (without it, the system is taken from "
                        "the file and not verified)")
    c.add_argument("--json", action="store_true", help="print the verdict as JSON on stdout (masses as fractions)")
    _cluster_options(c)
    c.set_defaults(func=cmd_check)
    lx = sub.add_parser("latex", help="paper-appendix LaTeX of a certificate")
    lx.add_argument("certificate", help="a certificate file")
    lx.add_argument("-o", "--output", default=None, help="the .tex file (default: CERT.tex)")
    lx.add_argument("--fragment", action="store_true", help="a body to \\input into a paper")
    lx.add_argument("--system", default=None, metavar="SYSTEM.toml",
                    help="the certificate's system file (default: the one it names, found relative to it)")
    lx.set_defaults(func=cmd_latex)
    pl = sub.add_parser("plot", help="zero level set, sets and closed-loop trajectories")
    pl.add_argument("certificate", help="a certificate, or a system file (no B: mean-network paths)")
    pl.add_argument("--system", default=None, metavar="SYSTEM.toml",
                    help="the certificate's system file (default: the one it names, found relative to it)")
    pl.add_argument("-o", "--output", default=None, help="the PNG file (default: CERT.png)")
    pl.set_defaults(func=cmd_plot)
    bn = sub.add_parser("bench", help="generate and check the bundled benchmarks; tables")
    bn.add_argument("names", nargs="*", help="benchmark names (default: every system file of --examples; "
                    "in this repository the 12 benchmarks and the bicycle variant)")
    bn.add_argument("--examples", default=None, metavar="DIR",
                    help="folder of the system files: NAME.toml there or in its benchmarks/ or variants/ "
                         "(default: ./examples)")
    bn.add_argument("--out", default=None, metavar="DIR", help="folder for the certificates (default: ./certificates)")
    bn.add_argument("--results", default=None, metavar="DIR",
                    help="folder for the tables and timings (default: ./docs/results when --out is the default "
                         "and ./docs exists, else the --out folder)")
    bn.add_argument("--readme", default=None, metavar="FILE",
                    help="README whose bench table is replaced (default: ./README.md if it has the table's markers)")
    bn.add_argument("--no-readme", action="store_true", help="do not update any README")
    bn.add_argument("--jobs", type=_count, default=1, help="benchmarks run at the same time (default 1)")
    bn.add_argument("--time-limit", type=_seconds, default=300.0, metavar="SECONDS",
                    help="each benchmark's `generate --time-limit` (default 300: five minutes end to end)")
    bn.add_argument("--phase1", action="store_true",
                    help="only phase 1 (the SOS route); certificates in OUT/phase1/")
    bn.add_argument("--scaling", action="store_true",
                    help="only time `certsym check` of the largest certificate of --out and its cover stage on 1 and "
                         "2 workers (and on --scheduler); RESULTS/scaling.md and the README's scaling table")
    bn.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="with --scaling: also time on the dask cluster of this scheduler")
    bn.add_argument("--rounds", type=_count, default=3, metavar="N",
                    help="with --scaling: rounds of every setting, interleaved; medians (default 3)")
    bn.add_argument("--intervals", action="store_true",
                    help="only measure interval box checks per second (numpy vs mpmath)")
    bn.set_defaults(func=cmd_bench)
    rf = sub.add_parser("refute", help="a checked counterexample: constant weights in W(R) whose "
                        "closed loop from Theta reaches X_u (validated enclosure)")
    rf.add_argument("system", help="the system file (TOML)")
    rf.add_argument("--radius", default="mean", metavar="R",
                    help="W(R) = mu +- R sigma: a number, 'paper' (the [paper] r_S) or 'mean' "
                         "(R = 0, the mean weights; default)")
    rf.add_argument("-o", "--output", default=None, help="the refutation file (default: certificates/refutations/NAME.json)")
    rf.add_argument("--samples", type=int, default=100, help="sampled starts in Theta, plus its corners (default 100)")
    rf.add_argument("--time", type=float, default=10.0,
                    help="simulated horizon of the search (default 10; raise it for slow escapes)")
    rf.add_argument("--order", type=int, default=16, help="Taylor order of the smooth steps (default 16)")
    rf.add_argument("--prec", type=int, default=128, help="arb precision in bits (default 128)")
    rf.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    rf.set_defaults(func=cmd_refute)
    f = sub.add_parser("falsify", help="simulate the mean network (or, with --radius, an "
                       "attacker steering the weights inside W(r)) from Theta, look for X_u")
    f.add_argument("system", help="the system file (TOML)")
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
    f.add_argument("--search-steps", type=int, default=8, help="bisection steps of --search (default 8)")
    f.add_argument("--time", type=float, default=10.0,
                   help="simulated horizon in time units (default 10; a slow escape needs more: "
                        "unstable_lds_all's takes 65 time units at r = 0.69, 135 at 0.65)")
    f.add_argument("--seed", type=int, default=0, help="seed of the sampled starts and weights (default 0)")
    f.set_defaults(func=cmd_falsify)
    it = sub.add_parser("import-torch", help="convert a PyTorch BNN (mean and std tensors, or a Pyro AutoNormal "
                        "guide's parameters) to certsym's NPZ, bit for bit")
    it.add_argument("model", help="a .pt file holding a state_dict (or a dict of tensors), loaded with "
                    "torch.load(weights_only=True)")
    it.add_argument("-o", "--output", required=True, help="the NPZ file to write")
    it.add_argument("--layers", default=None, metavar="FIRST,SECOND",
                    help="the prefixes of the hidden and the output layer (default: found from the keys and shapes)")
    it.add_argument("--fixed", default=None, metavar="PREFIX",
                    help="the prefix of a deterministic first layer (mW, mb), applied with a ReLU before the hidden layer")
    it.set_defaults(func=cmd_import_torch)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    memory.tune_allocator()   # the covers' arrays reuse the heap (performance only)
    try:
        rc = args.func(args)
        if argv is None and args.func is cmd_check:
            # the command line's check (certsym.checker.__main__ alike): the verdict is printed
            # and flushed; exit without tearing down the parsed certificate
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        return rc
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
