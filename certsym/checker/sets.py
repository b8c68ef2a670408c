"""Regions (docs/CERTIFICATE.md, "`barrier.sets`"): reading raw and exact regions, the claim
that each exact region contains its raw one, the canonical constraint lists, the unsafe
pieces, the Lie region and its bounding box."""

from .arithmetic import Space, constant_sign
from .values import Malformed, Q_, dct, lst, parse_expr, poly_terms, rat

REGION_KINDS = ("box", "ball", "outside_box", "polys")


def parse_region(v, n: int, exact: bool, what: str):
    """REGION_RAW (sympy constants) or REGION_EXACT (Fractions) -> (kind, data)."""
    v = dct(v, what)
    if len(v) != 1 or next(iter(v)) not in REGION_KINDS:
        raise Malformed(f"{what}: expected exactly one of {', '.join(REGION_KINDS)}, got keys {list(v)}")
    kind, body = next(iter(v.items()))
    num = rat if exact else (lambda s, w: parse_expr(s, {}, w))
    if kind in ("box", "outside_box"):
        data = [tuple(num(s, f"{what} {kind}[{i}]") for s in lst(b, f"{what} {kind}[{i}]", 2))
                for i, b in enumerate(lst(body, f"{what} {kind}", n))]
    elif kind == "ball":
        body = dct(body, f"{what} ball", ("center", "radius"))
        data = ([num(s, f"{what} ball center") for s in lst(body["center"], f"{what} ball center", n)],
                num(body["radius"], f"{what} ball radius"))
    else:
        data = lst(body, f"{what} polys")
        if not all(isinstance(s, str) for s in data):
            raise Malformed(f"{what} polys: expected strings, got {data!r:.80}")
    return kind, data


def contains_reasons(raw, exact, what: str) -> list:
    """Reasons why the exact region does not provably contain the raw one (irrational raw
    constants by constant_sign: exactly when the difference is rational, else by intervals)."""
    (rk, rd), (ek, ed) = raw, exact
    if rk != ek:
        return [f"{what}: exact region is a {ek} but the raw region is a {rk}"]
    out = []

    def need(sign_expr, ok_signs, text):
        s = constant_sign(sign_expr)
        if s is None:
            out.append(f"{what}: cannot decide {text}")
        elif s not in ok_signs:
            out.append(f"{what}: {text} is false")

    if ek in ("box", "outside_box"):  # a box may only grow, the open inner box only shrink
        s, (le, ge) = (1, ("<=", ">=")) if ek == "box" else (-1, (">=", "<="))
        for i, ((rlo, rhi), (elo, ehi)) in enumerate(zip(rd, ed)):
            need(s * (rlo - Q_(elo)), (0, 1), f"exact lo {elo} {le} raw lo {rlo} (coordinate {i})")
            need(s * (Q_(ehi) - rhi), (0, 1), f"exact hi {ehi} {ge} raw hi {rhi} (coordinate {i})")
            if elo > ehi or (s < 0 and elo == ehi):
                out.append(f"{what}: " + ("empty exact box" if s > 0 else "exact inner box needs lo < hi")
                           + f" in coordinate {i}")
    elif ek == "ball":
        for rc, ec in zip(rd[0], ed[0]):
            need(rc - Q_(ec), (0,), f"exact centre {ec} == raw centre {rc}")
        need(Q_(ed[1]) - rd[1], (0, 1), f"exact radius {ed[1]} >= raw radius {rd[1]}")
        if ed[1] < 0:
            out.append(f"{what}: negative exact radius")
    elif rd != ed:
        out.append(f"{what}: exact polys differ from the raw polys")
    return out


def relation(S: Space, s: str, what: str):
    """ "a >= b" -> ("ineq", a - b), "a <= b" -> ("ineq", b - a), "a == b" -> ("eq", a - b)."""
    ops = [op for op in (">=", "<=", "==") for _ in range(s.count(op))]
    if len(ops) != 1:
        raise Malformed(f"{what}: expected exactly one of >=, <=, == in {s!r}")
    a, b = (parse_expr(t, S.by_name, what) for t in s.split(ops[0]))
    return ("eq" if ops[0] == "==" else "ineq"), S.poly(poly_terms(b - a if ops[0] == "<=" else a - b, S.syms, what))


def constraints(S: Space, region, what: str) -> tuple[list, list]:
    """Canonical (inequalities g >= 0, equalities h == 0) of a box, ball or polys region."""
    kind, data = region
    ineqs, eqs = [], []
    if kind == "box":
        for xi, (lo, hi) in zip(S.x, data):
            if lo == hi:
                eqs.append(xi - S.const(lo))
            else:
                ineqs.append((xi - S.const(lo)) * (S.const(hi) - xi))
    elif kind == "ball":
        ineqs.append(S.const(data[1] ** 2) - sum(((xi - S.const(c)) ** 2 for xi, c in zip(S.x, data[0])), S.const(0)))
    elif kind == "polys":
        for s in data:
            t, g = relation(S, s, what)
            (eqs if t == "eq" else ineqs).append(g)
    else:
        raise Malformed(f"{what}: a {kind} region cannot be used here")
    return ineqs, eqs


def unsafe_pieces(S: Space, region, what: str) -> list:
    """One piece (ineqs, eqs), or 2n pieces x_i <= lo_i, x_i >= hi_i for an outside_box."""
    if region[0] != "outside_box":
        return [constraints(S, region, what)]
    return [([g], []) for xi, (lo, hi) in zip(S.x, region[1]) for g in (S.const(lo) - xi, xi - S.const(hi))]


def lie_region(S: Space, domain, unsafe: list) -> tuple[tuple, list | None]:
    """The Lie region (domain, then every outside_box's inner box) and its bounding box or None."""
    kind, data = domain
    box = data if kind == "box" else [(c - data[1], c + data[1]) for c in data[0]] if kind == "ball" else None
    ineqs, eqs = constraints(S, domain, "domain")
    for kind, data in unsafe:
        if kind == "outside_box":
            ineqs = ineqs + constraints(S, ("box", data), "inner box")[0]
            box = data if box is None else [(max(a, c), min(b, d)) for (a, b), (c, d) in zip(box, data)]
    return (ineqs, eqs), box
