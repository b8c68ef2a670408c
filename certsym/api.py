"""The public Python API of certsym; the command line (cli.py) is a thin layer on it.

    import certsym
    result = certsym.generate("examples/benchmarks/dubins_car.toml", output="/tmp/dubins.json")
    print(result.verdict.verdict, result.route, result.box_radius, float(result.mass))
    check = certsym.check("/tmp/dubins.json", system="examples/benchmarks/dubins_car.toml")
    assert check.accepted
    refuted = certsym.refute("examples/benchmarks/collision_avoidance.toml")   # the mean weights
    print(refuted.verdict["verdict"], refuted.x0, refuted.hit_time)

Options are those of the command line (generate.Options: route, deg_p, deg_b, fit, ...,
weight_set, union_time, ...). Errors are certsym.errors.CertsymError (bad input) and its
subclass NotCertified (no certificate found, with the reason). Every certificate returned has
passed the independent checker; it is written (atomically) only when `output` is given.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

from certsym import checker, executor, generator as G, progress
from certsym.errors import CertsymError, NotCertified
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import System
from certsym.tools import latex, plot, refute as R, torch_import
from certsym.tools.simulate import find_unsafe_trajectory


class LoadedSystem(NamedTuple):
    """A system file and the Bayesian network it names."""
    system: System
    bnn: BNN


@dataclass(frozen=True)
class CheckResult:
    """The independent checker's verdict (docs/CERTIFICATE.md, "Checker verdict")."""
    verdict: str                      # "ACCEPT" or "REJECT"
    reasons: list
    system: str
    system_verified: bool             # checked against a system file (else: the system is the certificate's)
    gamma: str | None                 # None on the network route (level_set cover)
    mass: Fraction | None             # the claimed mass lower bound, on ACCEPT
    box_radius: Fraction | None       # radius (or inner radius) of the first weight box
    mass_recomputed: str | None       # the checker's own lower bound (a decimal, rounded down)

    @property
    def accepted(self) -> bool:
        return self.verdict == "ACCEPT"

    @classmethod
    def of(cls, r: dict) -> "CheckResult":
        frac = lambda v: None if v is None else Fraction(v)  # noqa: E731
        return cls(r["verdict"], list(r["reasons"]), r["system"], r["system_verified"], r["gamma"],
                   frac(r["mass_lower_bound"]), frac(r["box_radius"]), r["mass_recomputed"])


@dataclass(frozen=True)
class GenerateResult:
    """A checked certificate and its figures."""
    certificate: dict
    verdict: CheckResult
    route: str                        # "sos" or "network"
    uniform_radius: float | None      # r of S = mu +- r sigma (float), phase 2
    box_radius: Fraction | None       # radius or inner radius of the first box (exact)
    mass: Fraction | None             # the proven mass lower bound of W
    timings: dict = field(default_factory=dict)   # seconds: phase1, phase2, union, total
    path: Path | None = None          # where it was written, if anywhere


@dataclass(frozen=True)
class RefuteResult:
    """A checked refutation of "W(R) is safe" (docs/CERTIFICATE.md, "Refutations")."""
    refutation: dict                  # the refutation file's content
    verdict: dict                     # the trusted checker's verdict ("REFUTED", system, time, ...)
    radius: Fraction                  # R of W(R) = mu +- R sigma (0: the mean weights)
    weights: str                      # which constant w: "the mean weights", "the vertex of W ..."
    x0: list                          # the start in Theta, exact
    hit_time: Fraction                # t_N: the closed loop is in X_u by then, inside Psi until
    steps: int
    crossing_steps: int               # first-order steps across ReLU switching surfaces
    timings: dict = field(default_factory=dict)   # seconds: generate (search and enclosure), check
    path: Path | None = None          # where it was written, if anywhere


def load_system(path) -> LoadedSystem:
    """Read a system file (examples/benchmarks/README.md) and its network."""
    return LoadedSystem(*G.load(path))


def _options(options: dict) -> G.Options:
    return G.Options().with_changes(**options)


def _result(cert: dict, verdict: dict, started: float, out: Path | None) -> GenerateResult:
    meta, w = cert.get("meta", {}), cert.get("weights")
    p2 = meta.get("phase2", {})
    timings = {k: meta.get(f"time_{k}_s", p2.get(f"time_{k}_s")) for k in ("phase1", "phase2", "union")}
    timings["total"] = round(time.time() - started, 2)
    return GenerateResult(cert, CheckResult.of(verdict), meta.get("route", "sos"), p2.get("uniform_r_float"),
                          CheckResult.of(verdict).box_radius,
                          Fraction(w["mass_lower_bound"]) if w else None, timings, out)


def _diagnosis(system: System, bnn: BNN, seed: int) -> str | None:
    """A simulated trajectory of the mean network from Theta into X_u, if one is found
    (testing, not proof: it explains why no certificate can exist)."""
    hit = find_unsafe_trajectory(system, lambda t, x: bnn.forward(x[None])[0],
                                 np.random.default_rng(seed), k=100)
    if hit is None:
        return None
    return (f"the mean network's closed loop from {np.round(hit[0], 4).tolist()} reaches X_u at "
            f"{np.round(hit[1], 4).tolist()} (simulation): no certificate can exist for this network")


def generate(system_path, output=None, log=G.log_stderr, workers: int | None = 1, scheduler: str | None = None,
             **options) -> GenerateResult:
    """Both phases by options['route'] (best, network, sos) and the weight set; checked, and
    written to `output` when given."""
    t0 = time.time()
    opts = _options(options)
    system, bnn = G.load(system_path)
    with progress.heartbeat(log) as log, executor.using(workers, scheduler):
        try:
            cert = G.both(system, bnn, opts, log, started=t0)
        except NotCertified as exc:
            why = _diagnosis(system, bnn, opts.seed)
            raise NotCertified(f"{why}; {exc}" if why else str(exc)) from None
        cert["meta"]["system_file"] = str(system.source_path)   # written relative to the certificate
        out = None if output is None else Path(output)
        return _result(cert, G.finish(cert, system, out), t0, out)


def barrier(system_path, output=None, log=G.log_stderr, workers: int | None = 1, scheduler: str | None = None,
             **options) -> GenerateResult:
    """Phase 1 alone (the paper's route); checked, and written to `output` when given."""
    t0 = time.time()
    opts = _options(options)
    system, bnn = G.load(system_path)
    with progress.heartbeat(log) as log, executor.using(workers, scheduler):
        cert = G.barrier(system, bnn, opts, log)
        verdict = G.check(cert, system)
    cert["meta"]["system_file"] = str(system.source_path)
    out = None if output is None else Path(output)
    if out is not None:
        certificate.write(cert, out)
    return _result(cert, verdict, t0, out)


def system_of(cert: dict, given=None, cert_path=None):
    """The system file given, else the one the certificate names (meta.system_file, relative
    to the certificate's folder; older certificates: to a folder above it or the working
    directory; certificate.resolve_system_file)."""
    if given:
        return given
    name = cert.get("meta", {}).get("system_file")
    if not name:
        raise CertsymError("the certificate does not name its system file; pass --system")
    path = certificate.resolve_system_file(cert, cert_path)
    if path is None:
        raise CertsymError(f"the certificate's system file {name} is not found (relative to the certificate "
                           f"{cert_path or '(not a file)'} or the working directory); pass --system")
    return path


def weights(cert_path, system=None, output=None, log=G.log_stderr, workers: int | None = 1, scheduler: str | None = None,
            **options) -> GenerateResult:
    """Phase 2 on a phase-1 certificate file; checked, and written to `output` when given."""
    t0 = time.time()
    opts = _options(options)
    cert = certificate.read(cert_path)
    sysobj, bnn = G.load(system_of(cert, system, cert_path))
    cert["meta"]["system_file"] = str(sysobj.source_path)
    if sysobj.sha256 != cert["barrier"]["system"]["sha256"]:
        raise CertsymError(f"{cert_path}: the certificate speaks of other system or weights files "
                           f"than {sysobj.source_path.name} (sha256 differs)")
    with progress.heartbeat(log) as log, executor.using(workers, scheduler):
        cert = G.weights(cert, sysobj, bnn, opts, log)
        out = None if output is None else Path(output)
        return _result(cert, G.finish(cert, sysobj, out), t0, out)


def check(cert_or_path, system=None, workers: int | None = 1, scheduler: str | None = None) -> CheckResult:
    """The independent checker on a certificate (dict) or file, optionally against its system
    file (sha256, raw strings, weights); the cover leaves on workers processes or a scheduler's
    dask cluster (the verdict is the same)."""
    if not isinstance(cert_or_path, dict):
        cert_or_path = certificate.read(cert_or_path)
    with executor.using(workers, scheduler) as ex:
        return CheckResult.of(checker.check_certificate(cert_or_path, None if system is None else str(system),
                                                        executor=ex))


def refute(system_path, radius="mean", output=None, log=G.log_stderr, seed: int = 0,
           **options) -> RefuteResult:
    """A checked counterexample to "W(radius) is safe": constant weights in W(radius) (a
    number, "paper" for the system file's r_S, or "mean") and a start in Theta whose closed
    loop provably reaches X_u inside Psi; written to `output` when given. Options: samples,
    t_final, order, prec, max_candidates (tools/refute.py). NotCertified when none is found."""
    system, bnn = G.load(system_path)
    out = None if output is None else Path(output)
    R_value = R.parse_radius(system, radius)
    log(f"certsym refute {system.name}: W(R) = mu +- R sigma, R = {radius}")
    with progress.heartbeat(log) as log:
        ref, verdict = R.refute(system, bnn, R_value, out, np.random.default_rng(seed),
                                log=log, system_file=str(system.source_path), **options)
    m = ref["meta"]
    return RefuteResult(ref, verdict, Fraction(ref["radius"]), m["weights"], [Fraction(v) for v in ref["x0"]],
                        sum((Fraction(s["h"]) for s in ref["steps"]), Fraction(0)), m["steps"],
                        m["crossing_steps"], {"generate": m["time_generate_s"], "check": m["time_check_s"]}, out)


def summary(cert: dict) -> str:
    """One line on a certificate's weight set: the uniform box S (radius and mass), the first
    box (S or a shaped box, its inner radius and mass) and the union W, masses rounded down."""
    return G.summary(cert)


def import_torch(model, output, layers=None, fixed=None) -> "torch_import.ImportResult":
    """A PyTorch one-hidden-layer ReLU BNN as certsym's NPZ, bit for bit: model a .pt file
    (a state_dict, loaded with weights_only=True), a state_dict or an nn.Module, with mean and
    std tensors per layer (weight_mu / weight_sigma, weight_rho with sigma = log1p(exp(rho)),
    ...), Pyro AutoNormal parameters, or certsym's names; the accepted conventions are in
    certsym/tools/torch_import.py and the README. layers: the prefixes of the hidden and output
    layer; fixed: of a deterministic first layer. Returns (path, arrays, description)."""
    return torch_import.import_torch(model, output, layers=layers, fixed=fixed)


def write_json(cert: dict, path) -> Path:
    """The certificate as JSON (exact strings only in the claim sections), atomically."""
    certificate.write(cert, path)
    return Path(path)


def write_latex(cert: dict, path, cert_path: str = "CERT.json", fragment: bool = False, system=None) -> Path:
    """The paper-appendix LaTeX of a certificate (fragment: a body to \\input); cert_path is
    where the certificate is (its system file is found from there, unless `system` is given)."""
    system_file = None
    if system is not None or cert.get("meta", {}).get("system_file"):
        try:
            system_file = Path(system_of(cert, system, cert_path if Path(cert_path).is_file() else None))
        except CertsymError:
            system_file = None
    certificate.atomic_write_text(path, latex.latex_appendix(cert, cert_path, fragment=fragment,
                                                             system_file=system_file))
    return Path(path)


def write_plot(cert_or_system, path, system=None) -> Path:
    """A PNG of a certificate (dict or file; its system file from meta, found relative to the
    certificate, or `system`) or of a system file without a certificate (the mean network's
    trajectories)."""
    if not isinstance(cert_or_system, dict) and str(cert_or_system).endswith(".toml"):
        cert, loaded = None, G.load(cert_or_system)
    else:
        cert = cert_or_system if isinstance(cert_or_system, dict) else certificate.read(cert_or_system)
        loaded = G.load(system_of(cert, system, None if isinstance(cert_or_system, dict) else cert_or_system))
    plot.plot_certificate(cert, *loaded, Path(path))
    return Path(path)
