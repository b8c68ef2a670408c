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
Usage: python -m certsym.checker FILE [--system TOML] [--json]   (exit 0 ACCEPT or REFUTED, 1 REJECT)"""

import argparse
import json

from . import problem, refutation
from .cover import LeafTests, check_cover
from .models import BOX_BUDGET, check_models
from .network import check_bayes_index, decimal_down, mass_lower, parse_boxes, parse_network
from .provenance import check_npz, check_system_file
from .sets import contains_reasons, parse_region
from .sos_claims import check_claims
from .values import Malformed, dct, lst, rat

FORMAT = "certsym-certificate"
SCHEMA_VERSIONS = (1, 2)  # 2 = 1 + barrier.level_set


def check_weights(cert, P: problem.Problem, reasons: list, info: dict, npz_path: str | None = None) -> None:
    """Phase 2: network (and NPZ), weight boxes, one cover per box, the Gaussian mass."""
    w = dct(cert["weights"], "weights", ("target", "network", "bayes_index", "boxes", "mass_lower_bound"))
    boxes = lst(w["boxes"], "weights.boxes")
    first = boxes[0] if boxes and isinstance(boxes[0], dict) else {}
    info["box_radius"] = next((first[k] for k in ("radius", "inner_radius") if isinstance(first.get(k), str)), None)
    target = w["target"]
    if target not in ("state-wise", "tube"):
        raise Malformed(f"weights.target: expected 'state-wise' or 'tube', got {target!r:.80}")
    N = parse_network(w["network"], P.S.n)
    check_bayes_index(N, w["bayes_index"], "weights.bayes_index")
    if npz_path is not None:
        check_npz(N, npz_path, reasons)
    parsed = parse_boxes(N, boxes, reasons)
    claim = rat(w["mass_lower_bound"], "weights.mass_lower_bound")
    if claim < 0:
        raise Malformed(f"weights.mass_lower_bound {claim} < 0")
    if P.bbox is None:
        raise Malformed("weights: the cover needs the Lie bounding box, and this domain has none")
    tests = LeafTests(P, N, target)
    for b, (lo, hi) in enumerate(parsed):
        reasons += check_cover(P, N, tests, b, boxes[b], lo, hi)
    bound = mass_lower(N, parsed)
    info["mass_recomputed"] = decimal_down(bound)
    if claim > 0 and claim > bound:
        reasons.append(f"weights.mass_lower_bound {claim} exceeds the recomputed lower bound {decimal_down(bound)}")
    info["mass_claim"] = w["mass_lower_bound"]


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


def _check(cert, system_path, reasons: list, info: dict, budget: int) -> None:
    _header(cert, info)
    P = problem.build(cert)
    npz_path = None if system_path is None else check_system_file(cert["barrier"]["system"], system_path, reasons)
    reasons += [r for key, raw, ex in P.regions
                for r in contains_reasons(parse_region(raw, P.S.n, False, f"barrier.system.{key}"), ex, f"set {key}")]
    reasons += check_models(P, budget)
    reasons += check_claims(P, cert["barrier"]["claims"])
    if "weights" in cert:
        check_weights(cert, P, reasons, info, npz_path)


def check_certificate(cert: dict, system_path: str | None = None, budget: int = BOX_BUDGET) -> dict:
    """Check a parsed certificate; never raises. Returns verdict, system, gamma, reasons,
    mass_lower_bound (the claim, on ACCEPT), box_radius (of boxes[0]) and mass_recomputed."""
    reasons: list = []
    info = {"system": "?", "gamma": "?", "box_radius": None, "mass_recomputed": None, "mass_claim": None}
    try:
        if isinstance(cert, Malformed):  # main: the file could not be read
            raise cert
        _check(cert, system_path, reasons, info, budget)
    except Malformed as exc:
        reasons.append(str(exc))
    except Exception as exc:  # a malformed certificate must never crash the checker
        reasons.append(f"malformed certificate ({type(exc).__name__}: {exc})")
    return {"verdict": "REJECT" if reasons else "ACCEPT", "system": info["system"],
            "gamma": info["gamma"], "reasons": reasons,
            "mass_lower_bound": None if reasons else info["mass_claim"],
            "box_radius": info["box_radius"], "mass_recomputed": info["mass_recomputed"]}


def main(argv=None) -> int:
    """The command line of both file formats: a certificate (ACCEPT) or, by its "format" field,
    a refutation (REFUTED, refutation.py)."""
    ap = argparse.ArgumentParser(prog="python -m certsym.checker",
                                 description="Check a certsym certificate or refutation file.")
    ap.add_argument("file")
    ap.add_argument("--system", metavar="TOML", help="the system file the file must be about")
    ap.add_argument("--json", action="store_true", help="print the verdict as JSON")
    args = ap.parse_args(argv)
    try:
        with open(args.file, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:
        doc = Malformed(f"cannot read {args.file}: {exc}")
    if refutation.is_refutation(doc):
        result = refutation.check_refutation(doc, args.system)
        good, line = "REFUTED", refutation.summary(result)
    else:
        result = check_certificate(doc, args.system)
        good, line = "ACCEPT", _accept_line(result)
    if args.json:
        print(json.dumps(result, indent=2))
    elif result["verdict"] == good:
        print(line)
    else:
        print("\n".join([f"REJECT {result['system']}"] + [f"  {r}" for r in result["reasons"]]))
    return 0 if result["verdict"] == good else 1


def _accept_line(result: dict) -> str:
    extra = "" if result["mass_lower_bound"] is None else f" mass>={result['mass_lower_bound']}"
    extra += "" if result["box_radius"] is None else f" r={result['box_radius']}"
    tube = f"gamma={result['gamma']}" if result["gamma"] is not None else "level-set=cover"
    return f"ACCEPT {result['system']} {tube}{extra}"
