"""Refutations: checked counterexamples to "W(R) is safe" (docs/CERTIFICATE.md, "Refutations
(format certsym-refutation, version 1)", which states the checks, the theorem and its proof).

REFUTED means that all of the following were verified:
1. The raw system parses as for certificates (problem.read_system) and the network is well
   formed; with --system, the TOML and NPZ are the file's (provenance.py).
2. w is a constant weight vector in W(R): |w_k - mu_k| <= R sigma_k exactly, R >= 0; every
   other parameter is its mean.
3. x0 lies in Theta and in Psi (exact comparisons with the raw sets; irrational raw constants
   enclosed at CONST_PREC bits).
4. For every step k with X_0 = {x0}, time step h_k > 0, Taylor order p_k and boxes E_k, X_{k+1}
   from the file (enclosure.py, arb at the file's precision): X_k + [0, h_k] F(E_k) lies in E_k,
   E_k in Psi union X_u, and the enclosure of x(t_{k+1}) (order 1, or order p_k >= 2 where every
   ReLU sign is fixed over E_k) in X_{k+1}.
5. The last box X_N lies in one piece of X_u.
Then the trajectory from x0 under the constant weights w stays in Psi until it first meets X_u,
which it does by t_N = sum h_k: W(R) is not safe, and no certificate can prove it safe."""

from dataclasses import dataclass
from fractions import Fraction

from . import values as V
from .arithmetic import ARB_PRECS, CONST_PREC, MAX_ORDER, arb_precision, compile_expr, ends
from .limits import MAX_STEPS, Work, at_most
from .enclosure import Loop, build_loop, enclose_step, subset
from .network import PARAMS, check_bayes_index, parse_network
from .problem import read_system
from .provenance import check_npz, check_system_file
from .sets import parse_region, relation
from .values import Malformed, dct, integer, lst, rat, shown

FORMAT = "certsym-refutation"
VERSION = 1
STEP_FAILURES = 10      # failing steps reported before the check stops


# ----------------------------------------------------------------------------- raw regions

def constant(e) -> tuple[Fraction, Fraction]:
    """An exact enclosure [lo, hi] of a raw real constant (lo == hi when it is rational)."""
    if e.is_Rational:
        return (Fraction(int(e.p), int(e.q)),) * 2
    try:
        lo, hi = ends(compile_expr(e, {}, CONST_PREC)([]))
    except (ArithmeticError, ValueError):
        lo = hi = None
    if lo is None or hi is None:
        raise Malformed(f"cannot enclose the constant {e}")
    return lo, hi


def poly_range(terms: dict, box: list) -> tuple[Fraction, Fraction]:
    """Exact natural interval extension of a rational polynomial {exponents: c} over a box."""
    lo = hi = Fraction(0)
    for m, c in terms.items():
        t = (c, c)
        for (a, b), k in zip(box, m):
            if k:
                p = (Fraction(0), max(-a, b) ** k) if k % 2 == 0 and a < 0 < b else sorted((a ** k, b ** k))
                t = min(x * y for x in t for y in p), max(x * y for x in t for y in p)
        lo, hi = lo + t[0], hi + t[1]
    return lo, hi


class Region:
    """A raw region (the system file's strings) with exact enclosures of its constants.
    `has(box)` is a sufficient test that a box of Fraction pairs lies in the region; for an
    outside_box, in one of its 2n half-spaces (`pieces` lists them as separate regions)."""

    def __init__(self, S, raw, what: str):
        self.kind, data = parse_region(raw, S.n, False, what)
        if self.kind in ("box", "outside_box"):
            self.box = [(constant(a), constant(b)) for a, b in data]
        elif self.kind == "ball":
            self.center, self.radius = [constant(c) for c in data[0]], constant(data[1])
        else:
            self.rels = [(kind, {tuple(int(e) for e in m): Fraction(int(c.p), int(c.q))
                                 for m, c in g.to_dict().items()}) for kind, g in (relation(S, s, what) for s in data)]

    def pieces(self) -> list:
        if self.kind != "outside_box":
            return [self]
        return [HalfSpace(i, c, side) for i, (lo, hi) in enumerate(self.box) for c, side in ((lo[0], -1), (hi[1], 1))]

    def has(self, box) -> bool:
        if self.kind == "box":
            return all(r[0][1] <= a and b <= r[1][0] for (a, b), r in zip(box, self.box))
        if self.kind == "ball":
            far = sum(max(abs(b - c[0]), abs(c[1] - a)) ** 2 for (a, b), c in zip(box, self.center))
            return self.radius[0] >= 0 and far <= self.radius[0] ** 2
        if self.kind == "polys":
            return all(lo >= 0 if kind == "ineq" else (lo, hi) == (0, 0)
                       for kind, g in self.rels for lo, hi in [poly_range(g, box)])
        return any(p.has(box) for p in self.pieces())

    def inner_box(self) -> list:
        """The outer enclosure of the inner box of an outside_box."""
        return [(lo[0], hi[1]) for lo, hi in self.box]


@dataclass(frozen=True)
class HalfSpace:
    """x_i <= c (side -1) or x_i >= c (side +1): one piece of an outside_box."""
    i: int
    c: Fraction
    side: int

    def has(self, box) -> bool:
        a, b = box[self.i]
        return b <= self.c if self.side < 0 else a >= self.c


@dataclass(frozen=True)
class Refutation:
    """Everything of a refutation file but its steps, read and checked (load)."""
    n: int
    prec: int
    domain: Region
    initial: Region
    pieces: tuple       # the pieces of X_u (an outside_box's half-spaces separately)
    outside: tuple      # the inner boxes (outer enclosures) of the outside_box unsafe regions
    x0: list            # the start as a box of points
    loop: Loop


def in_domain_or_unsafe(box, P: Refutation) -> bool:
    """A sufficient test that the box lies in Psi union X_u: in Psi, in one unsafe piece, or
    (Psi a box) the part of the box inside the inner box I of an outside_box lies in Psi
    (the rest of the box is in X_u, the closed complement of the open I)."""
    if P.domain.has(box) or any(p.has(box) for p in P.pieces):
        return True
    if P.domain.kind != "box":
        return False
    for inner in P.outside:
        cut = [(max(a, c), min(b, d)) for (a, b), (c, d) in zip(box, inner)]
        if any(a > b for a, b in cut) or P.domain.has(cut):
            return True
    return False


# ----------------------------------------------------------------------------- the file

def renamed(text: str) -> str:
    """The certificate readers' messages, with this file's key names."""
    return text.replace("barrier.system", "system").replace("weights.network", "network")


def load(ref, system_path, reasons: list, info: dict) -> Refutation:
    """Everything but the steps: system, sets, network and w (checked in W(R)), x0 (checked
    in Theta and Psi), the precision; the arb constants made at that precision."""
    ref = dct(ref, "refutation", ("format", "version", "system", "network", "bayes_index", "radius",
                                  "w", "x0", "prec", "steps"))
    if ref["format"] != FORMAT:
        raise Malformed(f"format is {ref['format']!r:.80}, expected {FORMAT!r}")
    if type(ref["version"]) is not int or ref["version"] != VERSION:
        raise Malformed(f"version {ref['version']!r:.80} is not supported (expected {VERSION})")
    sysraw = dct(ref["system"], "system", ("name",))
    if isinstance(sysraw["name"], str):
        info["system"] = sysraw["name"]
    try:
        S, f0s, f1s = read_system(sysraw)
        N = parse_network(ref["network"], S.n)
        check_bayes_index(N, ref["bayes_index"], "bayes_index")
        if system_path is not None:
            found: list = []
            npz = check_system_file(sysraw, system_path, found)
            if npz is not None:
                check_npz(N, npz, found)
            reasons += [renamed(r) for r in found]
    except Malformed as exc:
        raise Malformed(renamed(str(exc))) from None
    prec = integer(ref["prec"], "prec", *ARB_PRECS)
    domain, initial = Region(S, sysraw["domain"], "system.domain"), Region(S, sysraw["initial"], "system.initial")
    unsafe = [Region(S, r, f"system.unsafe[{i}]") for i, r in enumerate(lst(sysraw["unsafe"], "system.unsafe"))]
    # the constant weights: w in W(R) = mu +- R sigma, every other parameter at its mean
    R = rat(ref["radius"], "radius")
    info["radius"] = ref["radius"]
    if R < 0:
        raise Malformed(f"radius {R} < 0")
    w = [rat(v, f"w[{k}]") for k, v in enumerate(lst(ref["w"], "w", len(N.bayes)))]
    if bad := [k for k, (v, m, s) in enumerate(zip(w, N.mu, N.sd)) if abs(v - m) > R * s]:
        reasons.append(f"w[{bad[0]}] is outside W(R): |w - mu| > R sigma"
                       + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
    params = {p: list(N.mean[p]) for p in PARAMS}
    for (p, k), v in zip(N.bayes, w):
        params[p][k] = v
    x0 = [(v, v) for v in (rat(s, f"x0[{i}]") for i, s in enumerate(lst(ref["x0"], "x0", S.n)))]
    reasons += [f"x0 = {box_text(x0)} is not (provably) in {name}"
                for name, region in (("Theta", initial), ("Psi", domain)) if not region.has(x0)]
    H = N.shape["W_0"][1]
    layers = (N.fixed, [params["W_0"][q * H:(q + 1) * H] for q in range(N.n_in)], params["b_0"],
              params["W_1"], params["b_1"][0])
    with arb_precision(prec):
        loop = build_loop(S, f0s, f1s, layers)
    return Refutation(S.n, prec, domain, initial, tuple(pc for r in unsafe for pc in r.pieces()),
                      tuple(r.inner_box() for r in unsafe if r.kind == "outside_box"), x0, loop)


def check_step(P: Refutation, k: int, step, X: list) -> tuple[list, Fraction, list]:
    """Check step k from the box X; returns (the file's X_{k+1}, h, reasons)."""
    w = f"steps[{k}]"
    step = dct(step, w, ("h", "order", "E", "X"))
    h = rat(step["h"], f"{w}.h")
    p = integer(step["order"], f"{w}.order", 1, MAX_ORDER)
    E, Xn = V.box(step["E"], P.n, f"{w}.E"), V.box(step["X"], P.n, f"{w}.X")
    if h <= 0:
        return Xn, h, [f"{w}: h = {h} is not > 0"]
    try:
        A, T, signs = enclose_step(P.loop, h, p, E, X)
    except ArithmeticError as exc:
        return Xn, h, [f"{w}: no enclosure ({exc}: a pole, or overflow)"]
    out = []
    if not subset(A, E):
        i = next(i for i in range(P.n) if not subset([A[i]], [E[i]]))
        out.append(f"{w}: X_k + [0, h] F(E) = {text(A[i])} is not inside E = {text(E[i])} in coordinate {i}")
    if T is None:
        out.append(f"{w}: order {p} needs every ReLU sign fixed over E, unit {signs.index(0)}'s is not")
    elif not subset(T, Xn):
        i = next(i for i in range(P.n) if not subset([T[i]], [Xn[i]]))
        out.append(f"{w}: the enclosure {text(T[i])} of x(t_(k+1)) is not inside X = {text(Xn[i])} "
                   f"in coordinate {i}")
    if not in_domain_or_unsafe(E, P):
        out.append(f"{w}: E = {box_text(E)} is not inside Psi union X_u")
    return Xn, h, out


def step_units(P: Refutation, steps: list) -> float:
    """arb operations of the steps, estimated (the steps budget, limits.py): series terms
    (order + 1)^2 times the closed loop's size, scaled by the precision."""
    size = P.loop.size
    orders = [s.get("order") if isinstance(s, dict) and type(s.get("order")) is int else MAX_ORDER for s in steps]
    return sum((min(max(p, 1), MAX_ORDER) + 1) ** 2 for p in orders) * size * max(1.0, P.prec / 128) ** 1.5


def _check(ref, system_path, reasons: list, info: dict) -> None:
    P = load(ref, system_path, reasons, info)
    steps = lst(ref["steps"], "steps")
    if not steps:
        raise Malformed("steps: expected at least one step")
    at_most(len(steps), MAX_STEPS, "steps: steps")
    Work().spend("steps", step_units(P, steps), f"steps: {len(steps)} steps")
    X, t, failed = P.x0, Fraction(0), 0
    with arb_precision(P.prec):
        for k, step in enumerate(steps):
            try:
                X, h, why = check_step(P, k, step, X)
                t += h
            except Malformed as exc:
                why = [str(exc)]
            if why:
                reasons += why
                failed += 1
                if failed == STEP_FAILURES:
                    reasons.append(f"stopped after {failed} failing steps")
                    break
    info["steps"], info["time"] = len(steps), t
    if not any(pc.has(X) for pc in P.pieces):
        reasons.append(f"the last box {box_text(X)} is not inside a piece of X_u")


def check_refutation(ref: dict, system_path: str | None = None) -> dict:
    """Check a parsed refutation; never raises. Returns verdict ("REFUTED" or "REJECT"),
    system, radius, steps, time (t_N, a decimal string) and reasons."""
    reasons: list = []
    info = {"system": "?", "system_verified": system_path is not None, "radius": None, "steps": None, "time": None}
    try:
        _check(ref, system_path, reasons, info)
    except Malformed as exc:
        reasons.append(str(exc))
    except Exception as exc:  # a malformed file must never crash the checker
        reasons.append(f"malformed refutation ({type(exc).__name__}: {exc})")
    t = info["time"]
    return {"verdict": "REJECT" if reasons else "REFUTED", "system": info["system"],
            "system_verified": info["system_verified"], "radius": info["radius"], "steps": info["steps"],
            "time": None if t is None else f"{float(t):.10g}", "reasons": reasons}


def is_refutation(doc) -> bool:
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def summary(result: dict) -> str:
    """The REFUTED line of a verdict."""
    w = "the mean weights" if result["radius"] == "0" else f"constant weights in W(R = {shown(result['radius'])})"
    return (f"REFUTED {shown(result['system'])}: {w} drive the closed loop from Theta into X_u within Psi "
            f"by t = {result['time']} ({result['steps']} checked steps)")


def text(b) -> str:
    return f"[{float(b[0]):.17g}, {float(b[1]):.17g}]"


def box_text(box) -> str:
    return "[" + ", ".join(text(b) for b in box) + "]"
