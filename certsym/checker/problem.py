"""The problem every claim is checked against, built once as a frozen value (docs/CERTIFICATE.md,
"`barrier.system`", "`barrier.sets`", "`barrier` claims"): f0 = f|u=0 and f1 = df/du (affine
in u), the exact regions and constraint lists, unsafe pieces, the Lie region and bounding box,
p, gamma, B and the dynamics models. Building only reads; the claims are checked elsewhere."""

import collections
import keyword
from dataclasses import dataclass
from fractions import Fraction

import sympy

from . import values as V
from .arithmetic import Space
from .limits import MAX_STATES, at_most
from .sets import constraints, lie_region, parse_region, unsafe_pieces
from .values import RESERVED, Malformed, check_tree, dct, interval, lst, parse_expr, rat


# dynamics_models[i]: f0 - F0 in R0 and f1 - F1 in R1 on box (f0, f1 derived from the system)
Model = collections.namedtuple("Model", "state f0 f1 F0 F1 terms0 terms1 R0 R1 box")


@dataclass(frozen=True)
class Problem:
    S: Space
    regions: tuple      # (key, raw table, exact (kind, data)) for domain, initial, unsafe[i]
    domain: tuple       # (inequalities, equalities) of the exact domain
    initial: tuple
    pieces: tuple       # unsafe pieces, each (inequalities, equalities)
    lie: tuple          # the Lie region (inequalities, equalities)
    bbox: tuple | None  # the Lie bounding box
    level_set: str      # "sos" or "cover"
    p: object           # None on level_set "cover"
    gamma: Fraction | None
    B: object
    dB: tuple
    models: tuple


def read_system(sysraw) -> tuple:
    """(Space, [f0], [f1]) of barrier.system; the names must be fresh identifiers."""
    sysraw = dct(sysraw, "barrier.system", ("name", "states", "control", "dynamics", "domain", "initial", "unsafe"))
    if not isinstance(sysraw["name"], str):
        raise Malformed(f"barrier.system.name: expected a string, got {sysraw['name']!r:.80}")
    states, control = lst(sysraw["states"], "barrier.system.states"), sysraw["control"]
    at_most(len(states), MAX_STATES, "barrier.system.states: states")
    for s in states + [control]:  # ASCII: Python's parser NFKC-normalises identifiers (a fullwidth x is x)
        if not isinstance(s, str) or not s.isascii() or not s.isidentifier() or keyword.iskeyword(s) or s in RESERVED:
            raise Malformed(f"barrier.system: bad variable name {s!r:.80} (ASCII identifiers only)")
    if len(set(states + [control])) != len(states) + 1 or not states:
        raise Malformed("barrier.system: states and control must be distinct, with at least one state")
    S, u = Space(states), sympy.Symbol(control)
    dyn = dct(sysraw["dynamics"], "barrier.system.dynamics", states)
    if set(dyn) != set(states):
        raise Malformed("barrier.system.dynamics: keys must be exactly the states")
    parts = []
    for s in states:
        f = parse_expr(dyn[s], dict(S.by_name, **{control: u}), f"dynamics of {s}")
        f0, f1 = f.subs(u, 0), sympy.diff(f, u).subs(u, 0)
        check_tree(f0, set(S.syms), f"dynamics of {s} at {control}=0")
        check_tree(f1, set(S.syms), f"d/d{control} of the dynamics of {s}")
        if sympy.expand(f - f0 - f1 * u) != 0:
            raise Malformed(f"dynamics of {s} is not affine in {control}: {f}")
        parts.append((f0, f1))
    return S, [f0 for f0, _ in parts], [f1 for _, f1 in parts]


def _models(S: Space, v, f0s, f1s) -> tuple:
    out = []
    for i, m in enumerate(lst(v, "barrier.dynamics_models", S.n)):
        what = f"dynamics_models[{i}]"
        m = dct(m, what, ("state", "f0", "f0_remainder", "f1", "f1_remainder", "box"))
        if m["state"] != S.names[i]:
            raise Malformed(f"{what}: state {m['state']!r:.80}, expected {S.names[i]!r}")
        what += f" ({S.names[i]})"
        box = tuple(V.box(m["box"], S.n, f"{what}.box"))
        t0, t1 = (V.poly(m[part], S.n, f"{what}.{part}") for part in ("f0", "f1"))
        R0, R1 = (interval(m[part], f"{what}.{part}") for part in ("f0_remainder", "f1_remainder"))
        out.append(Model(S.names[i], f0s[i], f1s[i], S.poly(t0), S.poly(t1), t0, t1, R0, R1, box))
    return tuple(out)


def build(cert: dict) -> Problem:
    """The Problem of a certificate whose header has been read (Malformed if unreadable)."""
    barrier = dct(cert["barrier"], "barrier", ("system", "sets", "p", "gamma", "B", "dynamics_models", "claims"))
    S, f0s, f1s = read_system(sysraw := barrier["system"])
    sets = dct(barrier["sets"], "barrier.sets", ("domain", "initial", "unsafe"))
    raw_unsafe = lst(sysraw["unsafe"], "barrier.system.unsafe")
    keyed = [("domain", sysraw["domain"], sets["domain"]), ("initial", sysraw["initial"], sets["initial"])]
    keyed += [(f"unsafe[{i}]", r, e) for i, (r, e) in
              enumerate(zip(raw_unsafe, lst(sets["unsafe"], "barrier.sets.unsafe", len(raw_unsafe))))]
    regions = tuple((key, raw, parse_region(ex, S.n, True, f"barrier.sets.{key}")) for key, raw, ex in keyed)
    domain, unsafe = regions[0][2], [r[2] for r in regions[2:]]
    pieces = tuple(pc for i, reg in enumerate(unsafe) for pc in unsafe_pieces(S, reg, f"unsafe[{i}]"))
    lie, bbox = lie_region(S, domain, unsafe)
    level_set = barrier.get("level_set", "sos")
    p = gamma = None
    if level_set == "sos":
        gamma = rat(barrier["gamma"], "barrier.gamma")
        p = S.poly(V.poly(barrier["p"], S.n, "barrier.p"))
    B = S.poly(V.poly(barrier["B"], S.n, "barrier.B"))
    return Problem(S, regions, constraints(S, domain, "domain"), constraints(S, regions[1][2], "initial"),
                   pieces, lie, None if bbox is None else tuple(bbox), level_set, p, gamma, B,
                   tuple(B.derivative(i) for i in range(S.n)), _models(S, barrier["dynamics_models"], f0s, f1s))
