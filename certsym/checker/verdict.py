"""The verdict (docs/CERTIFICATE.md, "Checker verdict"): read the header, build the Problem
(problem.py), run each claim kind and collect the reasons; ACCEPT when there are none, i.e.
  sets.py        every exact region has its raw region's kind and contains it;
  models.py      the Taylor-remainder claims, on boxes containing the Lie bounding box;
  sos_claims.py  gamma >= 0; exactly the required claims, PSD Gram matrices, exact identities;
  provenance.py  with --system: file hashes, raw strings, NPZ contents;
  network.py     a well formed network and Bayesian index, disjoint boxes with their radii,
                 the claimed mass <= the mass of W recomputed in arb;
  cover.py       each box's cover: a tree over the Lie bounding box, every leaf discharged.
A file whose "format" is certsym-refutation is a refutation instead (refutation.py: REFUTED).
Usage: python -m certsym.checker FILE [--system TOML] [--json]   (exit 0 ACCEPT or REFUTED, 1 REJECT, 2 bad input)"""

import argparse
import json
import sys
import time
from fractions import Fraction

from . import problem, refutation
from .cover import CHUNK, LeafTests, check_chunk, count_leaves, cover_chunks, cover_reasons
from .distributed import MIN_CHUNKS, Executor
from .files import read_file, read_json
from .limits import MAX_TOML_BYTES, Work
from .models import begin_models, check_models
from .network import check_bayes_index, decimal_down, mass_lower, mass_text, parse_boxes, parse_network
from .provenance import check_npz, check_system_file
from .sets import contains_reasons, parse_region
from .sos_claims import check_claims
from .values import Malformed, dct, lst, rat, shown

FORMAT = "certsym-certificate"
SCHEMA_VERSIONS = (1, 2)  # 2 = 1 + barrier.level_set


def check_weights(cert, P: problem.Problem, reasons: list, info: dict, work: Work, npz: bytes | None = None,
                  progress=None, executor=None) -> None:
    """Phase 2: network (and NPZ), weight boxes, one cover per box (its leaves in fixed chunks,
    run by the executor, distributed.py, or here), the Gaussian mass."""
    WeightsCheck(cert, P, info, work, npz, progress, executor).finish(reasons)


class WeightsCheck:
    """check_weights in two steps: everything up to the cover's chunks now, and the map of the
    leaf tests begun (on a cluster it runs while this process checks other claims); finish()
    waits for it and gives what one step gives: info's fields, the reasons in the same order,
    or the same exception (raised there, not here)."""

    def __init__(self, cert, P: problem.Problem, info: dict, work: Work, npz: bytes | None = None,
                 progress=None, executor=None):
        self.reasons, self.info, self.updates, self.error, self.pending = [], info, {}, None, None
        try:
            self._begin(cert, P, work, npz, progress, executor)
        except Exception as exc:
            self.error = exc

    def _begin(self, cert, P, work, npz, progress, executor) -> None:
        w = dct(cert["weights"], "weights", ("target", "network", "bayes_index", "boxes", "mass_lower_bound"))
        boxes = lst(w["boxes"], "weights.boxes")
        first = boxes[0] if boxes and isinstance(boxes[0], dict) else {}
        self.updates["box_radius"] = next((first[k] for k in ("radius", "inner_radius") if isinstance(first.get(k), str)), None)
        self.updates["box_kind"] = next((k for k in ("radius", "inner_radius") if isinstance(first.get(k), str)), None)
        target = w["target"]
        if target not in ("state-wise", "tube"):
            raise Malformed(f"weights.target: expected 'state-wise' or 'tube', got {target!r:.80}")
        self.N = N = parse_network(w["network"], P.S.n)
        check_bayes_index(N, w["bayes_index"], "weights.bayes_index")
        if npz is not None:
            check_npz(N, npz, self.reasons)
        self.parsed = parse_boxes(N, boxes, self.reasons, work)
        self.claim, self.claim_text = rat(w["mass_lower_bound"], "weights.mass_lower_bound"), w["mass_lower_bound"]
        if self.claim < 0:
            raise Malformed(f"weights.mass_lower_bound {self.claim} < 0")
        if P.bbox is None:
            raise Malformed("weights: the cover needs the Lie bounding box, and this domain has none")
        tests = LeafTests(P, N, target)
        total = count_leaves(boxes)   # every limit before the first leaf test
        work.spend("cover", total * tests.ops, f"weights: {total} cover leaves")
        self.covers = [cover_chunks(P, N, tests, b, boxes[b], lo, hi) for b, (lo, hi) in enumerate(self.parsed)]
        chunks = [c for _, cs in self.covers for c in cs]
        sizes = [len(c[2]) for c in chunks]
        tick = None if progress is None else (lambda done, n: progress(sum(sizes[:done]), total, "weights: cover"))
        self.pending = (executor or Executor()).map_async(check_chunk, tests, chunks, tick)

    def stop(self) -> None:
        if self.pending is not None:
            self.pending.stop()

    def finish(self, reasons: list) -> None:
        self.info.update(self.updates)
        reasons += self.reasons
        if self.error is not None:
            raise self.error
        answers = self.pending.result()
        for b, (leaves, cs) in enumerate(self.covers):
            reasons += cover_reasons(b, leaves, cs, answers[:len(cs)])
            answers = answers[len(cs):]
        bound = mass_lower(self.N, self.parsed)
        self.info["mass_recomputed"] = decimal_down(bound)
        if self.claim > 0 and self.claim > bound:
            reasons.append(f"weights.mass_lower_bound {self.claim} exceeds the recomputed lower bound {decimal_down(bound)}")
        self.info["mass_claim"] = self.claim_text


def _header(cert, info: dict) -> None:
    cert = dct(cert, "certificate", ("format", "schema_version", "barrier"))
    if cert["format"] != FORMAT:
        raise Malformed(f"format is {cert['format']!r:.80}, expected {FORMAT!r}")
    if type(cert["schema_version"]) is not int or cert["schema_version"] not in SCHEMA_VERSIONS:
        raise Malformed(f"schema_version {cert['schema_version']!r:.80} is not supported (expected 1 or 2)")
    barrier = dct(cert["barrier"], "barrier", ("system", "sets", "p", "gamma", "B", "dynamics_models", "claims"))
    # level_set "sos": phase-1 Lie claims for p +- gamma; "cover" (schema 2): no Lie claims,
    # the state-wise cover of the weights section proves the level-set condition instead
    level_set, w = barrier.get("level_set", "sos"), cert.get("weights")
    if level_set not in ("sos", "cover") or (level_set == "cover" and cert["schema_version"] < 2):
        raise Malformed(f"barrier.level_set {level_set!r:.80} is not supported")
    if level_set == "cover" and (barrier["p"] is not None or barrier["gamma"] is not None):
        raise Malformed("barrier.level_set 'cover' has no tube: p and gamma must be null")
    if level_set == "cover" and not (isinstance(w, dict) and w.get("target") == "state-wise"):
        raise Malformed("barrier.level_set 'cover' needs a weights section with target "
                        "'state-wise' (it proves the level-set condition)")
    if level_set == "cover" or isinstance(barrier["gamma"], str):
        info["gamma"] = None if level_set == "cover" else barrier["gamma"]
    if isinstance(barrier["system"], dict) and isinstance(barrier["system"].get("name"), str):
        info["system"] = barrier["system"]["name"]


def _leaves(cert) -> int:
    """The cover leaves the weights section claims (0 if it is malformed: WeightsCheck says why)."""
    try:
        return count_leaves(lst(dct(cert["weights"], "weights", ("boxes",))["boxes"], "weights.boxes"))
    except Malformed:
        return 0


def _check(cert, system_path, reasons: list, info: dict, progress, executor) -> None:
    _header(cert, info)
    work = Work()
    P = problem.build(cert)
    npz = None if system_path is None else check_system_file(cert["barrier"]["system"], system_path, reasons)
    reasons += [r for key, raw, ex in P.regions
                for r in contains_reasons(parse_region(raw, P.S.n, False, f"barrier.system.{key}"), ex, f"set {key}")]
    # kernel: on a cluster the remainder claims' bisections start there first (all at once,
    # models.py), the cover's leaves follow, and this process checks the SOS claims meanwhile
    early = begun = None
    if "weights" in cert and executor is not None and executor.parallel:
        if executor.lazy and _leaves(cert) >= MIN_CHUNKS * CHUNK:
            executor.start()       # the leaves' map will start it: start it for the claims already
        begun = begin_models(P, executor)
        early = WeightsCheck(cert, P, info, work, npz, progress, executor)
    try:
        reasons += check_models(P, work, executor if early is not None else None, begun=begun)
        reasons += check_claims(P, cert["barrier"]["claims"], work)
    except BaseException:
        if early is not None:
            early.stop()
        raise
    if early is not None:
        early.finish(reasons)
    elif "weights" in cert:
        check_weights(cert, P, reasons, info, work, npz, progress, executor)


def check_certificate(cert: dict, system_path: str | None = None, progress=None, executor=None) -> dict:
    """Check a parsed certificate; never raises. Returns verdict, system, system_verified (the
    certificate was compared with the system file system_path), gamma, reasons,
    mass_lower_bound (the claim, on ACCEPT), box_radius (of boxes[0]) and mass_recomputed.
    progress(done, total, what), if given, is called now and then during the cover checks.
    executor: a distributed.Executor for the cover leaves (None: this process alone); the
    verdict and reasons do not depend on it."""
    reasons: list = []
    info = {"system": "?", "gamma": "?", "box_radius": None, "box_kind": None, "mass_recomputed": None,
            "mass_claim": None}
    try:
        if isinstance(cert, Malformed):  # the file could not be read
            raise cert
        _check(cert, system_path, reasons, info, progress, executor)
    except Malformed as exc:
        reasons.append(str(exc))
    except Exception as exc:  # a malformed certificate must never crash the checker
        reasons.append(f"malformed certificate ({type(exc).__name__}: {shown(exc)[:200]})")
    return {"verdict": "REJECT" if reasons else "ACCEPT", "system": info["system"],
            "system_verified": system_path is not None, "gamma": info["gamma"], "reasons": reasons,
            "mass_lower_bound": None if reasons else info["mass_claim"],
            "box_radius": info["box_radius"], "box_kind": info["box_kind"],
            "mass_recomputed": info["mass_recomputed"]}


class Progress:
    """Lines on stderr during long cover checks: from 2 s on a terminal (then every 2 s),
    otherwise from 10 s (then every 10 s); never on stdout. The verdict does not depend on it."""

    def __init__(self, stream=None, clock=time.monotonic):
        self.stream, self.clock = stream or sys.stderr, clock
        every = 2.0 if getattr(self.stream, "isatty", lambda: False)() else 10.0
        self.start, self.every, self.next = clock(), every, clock() + every

    def __call__(self, done: int, total: int, what: str) -> None:
        now = self.clock()
        if now >= self.next:
            self.next = now + self.every
            print(f"certsym check: {what}: {done} of {total} leaves checked ({now - self.start:.0f} s)",
                  file=self.stream, flush=True)


def main(argv=None) -> int:
    """The command line of both file formats: a certificate (ACCEPT) or, by its "format" field,
    a refutation (REFUTED, refutation.py). Exit 0 ACCEPT or REFUTED, 1 REJECT, 2 when FILE or
    SYSTEM cannot be read (missing, not a regular file, over the size limit, not JSON or TOML,
    a repeated JSON key) or FILE is not a certsym file (one line on stderr)."""
    ap = argparse.ArgumentParser(prog="python -m certsym.checker",
                                 description="Check a certsym certificate or refutation file.")
    ap.add_argument("file", help="a certificate or refutation file (JSON)")
    ap.add_argument("--system", metavar="TOML", help="the system file the file must be about "
                    "(without it, the system is taken from the file itself and not verified)")
    ap.add_argument("--json", action="store_true", help="print the verdict as JSON (on stdout)")
    ap.add_argument("--workers", type=int, default=None, metavar="N",
                    help="check the cover leaves on a local dask cluster of N single-threaded worker processes "
                         "(default: the machine's cores, the cluster started only for a cover of several "
                         "chunks; 1: this process alone, dask not imported)")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="check the cover leaves on the dask cluster of this scheduler (tcp://HOST:PORT)")
    args = ap.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print(f"certsym check: error: --workers must be at least 1, got {args.workers}", file=sys.stderr)
        return 2
    executor = Executor.of(args.workers, args.scheduler)  # an explicit cluster starts now, in the background
    try:
        return _main(args, executor)
    finally:
        executor.close()
        if executor.error is not None:   # the verdict stands: this process checked every leaf
            print(f"certsym check: note: no dask cluster ({shown(executor.error)[:200]}); all leaves were "
                  "checked in this process", file=sys.stderr)


def _main(args, executor) -> int:
    try:
        doc = read_json(args.file, "certificate file")
        if args.system is not None:
            read_file(args.system, MAX_TOML_BYTES, "system file")
        if not isinstance(doc, dict) or doc.get("format") not in (FORMAT, refutation.FORMAT):
            fmt = doc.get("format") if isinstance(doc, dict) else None
            raise Malformed(f"{shown(args.file)}: not a certsym certificate or refutation (format {fmt!r:.60})")
    except Malformed as exc:
        print(f"certsym check: error: {shown(exc)}", file=sys.stderr)
        return 2
    if refutation.is_refutation(doc):
        result = refutation.check_refutation(doc, args.system)
        good, line = "REFUTED", refutation.summary(result)
    else:
        result = check_certificate(doc, args.system, progress=Progress(), executor=executor)
        good, line = "ACCEPT", _accept_line(result)
    where = ("(system verified against " + shown(args.system) + ")" if result["system_verified"] else
             "(system taken from the file, not verified against a system file: pass --system)")
    if args.json:
        print(json.dumps(result, indent=2))
    elif result["verdict"] == good:
        print(f"{line} {where}")
    else:
        print("\n".join([f"REJECT {shown(result['system'])}"] + [f"  {shown(r)}" for r in result["reasons"]]))
    return 0 if result["verdict"] == good else 1


def _accept_line(result: dict) -> str:
    extra = "" if result["mass_lower_bound"] is None else f" mass >= {mass_text(Fraction(result['mass_lower_bound']))}"
    if result["box_radius"] is not None:
        extra += f" r={shown(result['box_radius'])} " + (
            "(S = mu +- r sigma: every weight within r sigma of its mean)" if result["box_kind"] == "radius"
            else "(the first box contains S = mu +- r sigma)")
    tube = f"gamma={result['gamma']}" if result["gamma"] is not None else "level-set=cover"
    return f"ACCEPT {shown(result['system'])} {tube}{extra}"
