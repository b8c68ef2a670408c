"""SOS identities and vertex coverage (docs/CERTIFICATE.md, "`barrier` claims", CLAIM):
exactly one `initial` claim, one `unsafe` claim per unsafe piece and, on level_set "sos", one
`lie` claim per vertex (e in {+-gamma}, delta0_i and delta1_i at the ends of the remainder
intervals), nothing else; margins > 0 (initial >= 0); every Gram matrix symmetric and PSD
(exact); every polynomial identity exact, with the constraint lists built by the checker."""

import itertools
import math

from . import values as V
from .arithmetic import is_psd
from .limits import psd_units
from .problem import Problem
from .values import Malformed, dct, integer, lst, rat


def _vertex(key) -> str:
    _, e, d0, d1 = key
    return f"lie e={e} delta0=[{', '.join(map(str, d0))}] delta1=[{', '.join(map(str, d1))}]"


def _claim(P: Problem, k: int, claim, seen: dict, work) -> list:
    """Check one claim (margin, Gram matrices, identity); records its key in seen."""
    S, out, n = P.S, [], P.S.n
    claim = dct(claim, f"claims[{k}]", ("kind", "margin", "sos", "multipliers", "eq_multipliers"))
    kind, eps = claim["kind"], rat(claim["margin"], f"claims[{k}].margin")
    if kind == "initial":
        label, key, (ineqs, eqs), lhs = f"claims[{k}] (initial)", ("initial",), P.initial, P.B - S.const(eps)
    elif kind == "unsafe":
        i = integer(claim.get("piece"), f"claims[{k}].piece", 0, len(P.pieces) - 1)
        label, key, lhs = f"claims[{k}] (unsafe piece {i})", ("unsafe", i), -P.B - S.const(eps)
        ineqs, eqs = P.pieces[i][0] + P.domain[0], P.pieces[i][1] + P.domain[1]
    elif kind == "lie":
        if P.p is None:
            raise Malformed(f"claims[{k}]: a lie claim in a level_set 'cover' certificate")
        claim = dct(claim, f"claims[{k}]", ("e", "delta0", "delta1", "lambda"))
        e = rat(claim["e"], f"claims[{k}].e")
        d0, d1 = ([rat(v, f"claims[{k}].{f}") for v in lst(claim[f], f"claims[{k}].{f}", n)]
                  for f in ("delta0", "delta1"))
        key = ("lie", e, tuple(d0), tuple(d1))
        label = f"claims[{k}] ({_vertex(key)})"
        lam = S.poly(V.poly(claim["lambda"], n, f"{label} lambda"))
        u = P.p + S.const(e)
        work.spend("products", sum(len(d) * (len(m.F0) + 1 + (len(m.F1) + 1) * len(u)) for d, m in zip(P.dB, P.models))
                   + len(lam) * len(P.B), label)
        L = sum((P.dB[i] * (m.F0 + S.const(d0[i]) + (m.F1 + S.const(d1[i])) * u) for i, m in enumerate(P.models)),
                S.const(0))
        lhs, (ineqs, eqs) = L - lam * P.B - S.const(eps), P.lie
    else:
        raise Malformed(f"claims[{k}]: unknown kind {kind!r:.80}")
    if eps < 0 or (eps == 0 and kind != "initial"):
        out.append(f"{label}: margin {eps} " + ("< 0" if kind == "initial" else "<= 0"))
    if key in seen:
        out.append(f"{label}: duplicate of claims[{seen[key]}]")
    seen.setdefault(key, k)
    terms, Q = V.gram(claim["sos"], n, f"{label} sos")
    rhs, grams = S.poly(terms), [("sos", Q)]
    for field, part, cons in (("multipliers", "gram", ineqs), ("eq_multipliers", "poly", eqs)):
        for j, mult in enumerate(lst(claim[field], f"{label} {field}")):
            w = f"{label} {field}[{j}]"
            mult = dct(mult, w, ("constraint", part))
            c = integer(mult["constraint"], f"{w}.constraint", 0, len(cons) - 1)
            if part == "gram":  # an SOS multiplier sigma_j of inequality c
                terms, Q = V.gram(mult["gram"], n, w)
                grams.append((f"multipliers[{j}] (constraint {c})", Q))
            else:               # a free multiplier of equality c
                terms = V.poly(mult["poly"], n, f"{w}.poly")
            work.spend("products", len(terms) * len(cons[c]), w)
            rhs += S.poly(terms) * cons[c]
    for name, Q in grams:  # every budget first, then the PSD tests
        work.spend("psd", psd_units(Q), f"{label}: {name} Gram matrix")
    for name, Q in grams:
        if not is_psd(Q):
            sym = all(Q[a][b] == Q[b][a] for a in range(len(Q)) for b in range(a))
            out.append(f"{label}: {name} Gram matrix is " + ("not positive semidefinite" if sym else "not symmetric"))
    diff = lhs - rhs
    if not diff.is_zero():
        bad = sorted(diff.monoms(), key=lambda m: (sum(m), m))
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        out.append(f"{label}: identity fails at monomial {S.monomial(bad[0])}{more}")
    return out


def check_claims(P: Problem, claims, work) -> list:
    """Every claim, then exactly the required ones: initial, one per unsafe piece, one per
    Lie vertex (level_set "sos", gamma >= 0). No more claims than required are read."""
    out, seen = [], {}
    if P.gamma is not None and P.gamma < 0:
        out.append(f"gamma {P.gamma} < 0")
    ends0, ends1 = ([sorted(set(getattr(m, r))) for m in P.models] for r in ("R0", "R1"))
    count = 1 + len(P.pieces)
    if P.gamma is not None:
        count += len({-P.gamma, P.gamma}) * math.prod(len(e) for e in ends0 + ends1)
    if len(lst(claims, "barrier.claims")) > count:  # before any claim is read
        raise Malformed(f"barrier.claims: {len(claims)} claims, but the certificate needs {count} (the initial "
                        "claim, one per unsafe piece, one per Lie vertex)")
    for k, claim in enumerate(claims):
        try:
            out += _claim(P, k, claim, seen, work)
        except Malformed as exc:
            out.append(str(exc))
    def required():  # initial, the unsafe pieces, the Lie vertices (lazily: there may be many)
        yield ("initial",)
        yield from (("unsafe", i) for i in range(len(P.pieces)))
        if P.gamma is not None:
            yield from (("lie",) + v for v in itertools.product(
                sorted({-P.gamma, P.gamma}), itertools.product(*ends0), itertools.product(*ends1)))

    def is_required(key) -> bool:
        if key[0] != "lie":
            return True  # _claim checked the piece index
        _, e, d0, d1 = key
        return (P.gamma is not None and e in (-P.gamma, P.gamma) and all(d in ends for d, ends in zip(d0, ends0))
                and all(d in ends for d, ends in zip(d1, ends1)))

    extra = [k for key, k in seen.items() if not is_required(key)]
    n_missing = count - (len(seen) - len(extra))
    for key in itertools.islice((key for key in required() if key not in seen), 10):
        out.append("missing claim: " + (" ".join(map(str, key)) if key[0] != "lie" else _vertex(key)))
    if n_missing > 10:
        out.append(f"... and {n_missing - 10} more missing claims")
    for k in extra:
        out.append(f"claims[{k}] is not a required claim (lie vertex outside the required set)")
    return out
