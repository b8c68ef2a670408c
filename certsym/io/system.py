"""System files: parse the TOML format of examples/benchmarks/README.md into exact SymPy.

Every number is exact ("0.51" is 51/100). Irrational set data (pi/16) is enclosed by a
dyadic rational on the side that only enlarges the set (domain, initial set and unsafe set
all grow), which keeps every proof about the enlarged sets valid for the stated ones.
Sets become canonical constraint lists (inequalities g >= 0, equalities h == 0) in the order
docs/CERTIFICATE.md fixes, so that the independent checker derives the same lists.
"""

from __future__ import annotations

import decimal
import random
import re
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np
import sympy as sp

from certsym.checker.files import read_toml
from certsym.checker.values import Malformed, parse_expr
from certsym.errors import CertsymError
from certsym.io.controller import file_sha256
from certsym.poly.polynomial import rational_str

ENCLOSURE_BITS = 40          # irrational bounds are enclosed by k / 2**40
ALLOWED_FUNCTIONS = {"sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp,
                     "sqrt": sp.sqrt, "pi": sp.pi}
REGION_KINDS = ("box", "ball", "outside_box", "polys")


def parse_expression(text, symbols: dict[str, sp.Symbol], where: str) -> sp.Expr:
    """Parse an expression exactly as the checker does (certsym.checker.values.parse_expr: the
    same whitelist, limits and reading, decimals exact), with the generator's symbols."""
    try:
        expr = parse_expr(text, symbols, where)
    except Malformed as exc:
        raise CertsymError(str(exc)) from None
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise CertsymError(f"{where}: {text!r} is not finite")
    return expr


def parse_number(text, where: str) -> sp.Expr:
    value = parse_expression(text, {}, where)
    if value.free_symbols or not value.is_real:
        raise CertsymError(f"{where}: {text!r} is not a real constant")
    return value


def enclose(value: sp.Expr, direction: str) -> Fraction:
    """A rational below ('down') or above ('up') the exact real value; exact if rational."""
    if value.is_Rational:
        return Fraction(int(value.p), int(value.q))
    scale = 2 ** ENCLOSURE_BITS
    k = sp.floor(value * scale) if direction == "down" else sp.ceiling(value * scale)
    return Fraction(int(k), scale)


fraction_str = rational_str        # the certificate's exact number format


@dataclass
class Region:
    """One region of a system file: the raw TOML table and its exact enclosure."""
    kind: str
    raw: object                      # the TOML value, strings untouched
    box: list[tuple[Fraction, Fraction]] | None = None
    center: list[Fraction] | None = None
    radius: Fraction | None = None
    polys: list[tuple[str, sp.Expr]] | None = None   # (relation, lhs - rhs) with rel in >=, ==

    def exact_table(self) -> dict:
        """The exact region for the certificate's `sets` section."""
        if self.kind in ("box", "outside_box"):
            return {self.kind: [[fraction_str(a), fraction_str(b)] for a, b in self.box]}
        if self.kind == "ball":
            return {"ball": {"center": [fraction_str(c) for c in self.center],
                             "radius": fraction_str(self.radius)}}
        return {"polys": list(self.raw)}

    def constraints(self, xs: list[sp.Symbol]) -> tuple[list[sp.Expr], list[sp.Expr]]:
        """Canonical (inequalities >= 0, equalities == 0) of a box, ball or polys region."""
        ineqs, eqs = [], []
        if self.kind == "box":
            for x, (lo, hi) in zip(xs, self.box):
                if lo == hi:
                    eqs.append(x - sp.Rational(lo))
                else:
                    ineqs.append((x - sp.Rational(lo)) * (sp.Rational(hi) - x))
        elif self.kind == "ball":
            ineqs.append(sp.Rational(self.radius) ** 2
                         - sum((x - sp.Rational(c)) ** 2 for x, c in zip(xs, self.center)))
        elif self.kind == "polys":
            for rel, expr in self.polys:
                (ineqs if rel == ">=" else eqs).append(expr)
        else:
            raise CertsymError("an outside_box region is a union: use pieces()")
        return ineqs, eqs

    def pieces(self, xs) -> list[tuple[list[sp.Expr], list[sp.Expr]]]:
        """The region as a union of basic semi-algebraic pieces."""
        if self.kind != "outside_box":
            return [self.constraints(xs)]
        out = []
        for x, (lo, hi) in zip(xs, self.box):
            out.append(([sp.Rational(lo) - x], []))
            out.append(([x - sp.Rational(hi)], []))
        return out

    def inner_box_constraints(self, xs) -> list[sp.Expr]:
        return [(x - sp.Rational(lo)) * (sp.Rational(hi) - x) for x, (lo, hi) in zip(xs, self.box)]

    def bounding_box(self) -> list[tuple[Fraction, Fraction]] | None:
        if self.kind == "box":
            return list(self.box)
        if self.kind == "ball":
            return [(c - self.radius, c + self.radius) for c in self.center]
        return None

    def contains(self, point: list[Fraction], xs) -> bool:
        """Exact membership of a rational point (used for witnesses of Theta meeting X_u)."""
        subs = dict(zip(xs, [sp.Rational(v.numerator, v.denominator) for v in point]))
        for ineqs, eqs in self.pieces(xs):
            if all(g.subs(subs) >= 0 for g in ineqs) and all(h.subs(subs) == 0 for h in eqs):
                return True
        return False


@dataclass
class System:
    name: str
    title: str
    states: list[str]
    control: str
    dynamics_raw: dict[str, str]
    dynamics: list[sp.Expr]
    domain: Region
    initial: Region
    unsafe: list[Region]
    weights_path: Path
    paper: dict
    source_path: Path
    sha256: dict[str, str] = field(default_factory=dict)

    @property
    def xs(self) -> list[sp.Symbol]:
        return [sp.Symbol(s, real=True) for s in self.states]

    @property
    def u(self) -> sp.Symbol:
        return sp.Symbol(self.control, real=True)

    @property
    def n(self) -> int:
        return len(self.states)

    def unsafe_pieces(self):
        """Each unsafe piece as (inequalities, equalities), in certificate order."""
        return [piece for region in self.unsafe for piece in region.pieces(self.xs)]

    def lie_region(self):
        """Domain constraints, then the inner box of every outside_box unsafe region."""
        ineqs, eqs = self.domain.constraints(self.xs)
        ineqs = list(ineqs)
        for region in self.unsafe:
            if region.kind == "outside_box":
                ineqs += region.inner_box_constraints(self.xs)
        return ineqs, list(eqs)

    def lie_bounding_box(self) -> list[tuple[Fraction, Fraction]] | None:
        box = self.domain.bounding_box()
        if box is None:
            return None
        for region in self.unsafe:
            if region.kind == "outside_box":
                box = [(max(a, c), min(b, d)) for (a, b), (c, d) in zip(box, region.box)]
        return box

    def system_table(self) -> dict:
        """The raw problem for the certificate's barrier.system section."""
        return {"name": self.name, "title": self.title, "states": list(self.states),
                "control": self.control, "dynamics": dict(self.dynamics_raw),
                "domain": {self.domain.kind: self.domain.raw},
                "initial": {self.initial.kind: self.initial.raw},
                "unsafe": [{r.kind: r.raw} for r in self.unsafe],
                "sha256": dict(self.sha256)}

    def sets_table(self) -> dict:
        return {"domain": self.domain.exact_table(), "initial": self.initial.exact_table(),
                "unsafe": [r.exact_table() for r in self.unsafe]}





def _bound_pair(pair, where):
    if not isinstance(pair, list) or len(pair) != 2:
        raise CertsymError(f"{where}: expected a pair [lo, hi], got {pair!r}")
    lo, hi = (parse_number(v, where) for v in pair)
    if bool(lo > hi):
        raise CertsymError(f"{where}: inverted interval [{pair[0]}, {pair[1]}] (lo > hi)")
    return lo, hi


def parse_region(table, n: int, symbols, where: str, role: str) -> Region:
    if not isinstance(table, dict) or len(table) != 1 or next(iter(table)) not in REGION_KINDS:
        raise CertsymError(f"{where}: a region is exactly one of {', '.join(REGION_KINDS)}")
    kind, raw = next(iter(table.items()))
    if kind in ("box", "outside_box"):
        if not isinstance(raw, list) or len(raw) != n:
            raise CertsymError(f"{where}: {kind} needs {n} intervals, one per state")
        pairs = [_bound_pair(p, f"{where}.{kind}[{i}]") for i, p in enumerate(raw)]
        if kind == "box":      # enlarge: lo down, hi up
            box = [(enclose(a, "down"), enclose(b, "up")) for a, b in pairs]
        else:                  # the complement of the open box grows when the box shrinks
            box = [(enclose(a, "up"), enclose(b, "down")) for a, b in pairs]
            if any(a >= b for a, b in box):
                raise CertsymError(f"{where}: outside_box needs lo < hi in every coordinate")
        return Region(kind, raw, box=box)
    if kind == "ball":
        if not isinstance(raw, dict) or set(raw) != {"center", "radius"}:
            raise CertsymError(f"{where}: ball needs exactly center and radius")
        if not isinstance(raw["center"], list) or len(raw["center"]) != n:
            raise CertsymError(f"{where}: ball center needs {n} coordinates")
        center = []
        for c in raw["center"]:
            value = parse_number(c, f"{where}.ball.center")
            if not value.is_Rational:
                raise CertsymError(f"{where}: ball center {c!r} must be rational")
            center.append(enclose(value, "down"))
        radius = parse_number(raw["radius"], f"{where}.ball.radius")
        if bool(radius < 0):
            raise CertsymError(f"{where}: negative ball radius {raw['radius']!r}")
        return Region(kind, raw, center=center, radius=enclose(radius, "up"))
    if not isinstance(raw, list) or not raw:
        raise CertsymError(f"{where}: polys needs a non-empty list of constraints")
    polys = []
    for text in raw:
        m = re.fullmatch(r"\s*(.+?)\s*(>=|<=|==)\s*(.+?)\s*", str(text))
        if not m:
            raise CertsymError(f"{where}: constraint {text!r} needs one of >=, <=, ==")
        lhs = parse_expression(m.group(1), symbols, where)
        rhs = parse_expression(m.group(3), symbols, where)
        expr = sp.expand(lhs - rhs if m.group(2) != "<=" else rhs - lhs)
        try:
            poly = sp.Poly(expr, *symbols.values())
        except sp.PolynomialError:
            raise CertsymError(f"{where}: constraint {text!r} is not polynomial") from None
        if not all(c.is_Rational for c in poly.coeffs()):
            raise CertsymError(f"{where}: constraint {text!r} must have rational coefficients")
        polys.append(("==" if m.group(2) == "==" else ">=", expr))
    return Region(kind, raw, polys=polys)


def _witness_points(region: Region, rng: random.Random, count: int = 200):
    box = region.bounding_box()
    if box is None:
        return []
    points = [[(a + b) / 2 for a, b in box]]
    points += [[rng.choice((a, b)) for a, b in box] for _ in range(count // 2)]
    points += [[a + (b - a) * Fraction(rng.randint(0, 64), 64) for a, b in box]
               for _ in range(count // 2)]
    return points


def check_initial_meets_unsafe(system: System) -> None:
    """Refuse when a rational point of Theta (and Psi) provably lies in X_u.

    Boxes and balls are decided exactly; other shapes are searched for a witness point.
    """
    xs = system.xs
    rng = random.Random(0)
    for index, region in enumerate(system.unsafe):
        witness = _intersection_witness(system.initial, region, xs)
        if witness is None:
            for point in _witness_points(system.initial, rng):
                if system.initial.contains(point, xs) and region.contains(point, xs):
                    witness = point
                    break
        if witness is not None:
            shown = ", ".join(fraction_str(v) for v in witness)
            raise CertsymError(f"{system.name}: the initial set meets unsafe region {index} "
                               f"(both contain the point ({shown})); no barrier can exist")


def _intersection_witness(theta: Region, unsafe: Region, xs):
    """An exact common point of two boxes / balls / half-spaces, or None."""
    if theta.kind == "box" and unsafe.kind == "box":
        lo = [max(a[0], b[0]) for a, b in zip(theta.box, unsafe.box)]
        hi = [min(a[1], b[1]) for a, b in zip(theta.box, unsafe.box)]
        return lo if all(a <= b for a, b in zip(lo, hi)) else None
    if theta.kind == "box" and unsafe.kind in ("ball", "outside_box"):
        if unsafe.kind == "ball":
            point = [min(max(c, a), b) for c, (a, b) in zip(unsafe.center, theta.box)]
        else:
            for i, ((a, b), (lo, hi)) in enumerate(zip(theta.box, unsafe.box)):
                if a <= lo or b >= hi:
                    point = [(p + q) / 2 for p, q in theta.box]
                    point[i] = a if a <= lo else b
                    return point
            return None
        return point if unsafe.contains(point, xs) else None
    if theta.kind == "ball" and unsafe.kind in ("box", "ball"):
        if unsafe.kind == "box":
            point = [min(max(c, a), b) for c, (a, b) in zip(theta.center, unsafe.box)]
            return point if theta.contains(point, xs) else None
        d2 = sum((a - b) ** 2 for a, b in zip(theta.center, unsafe.center))
        if d2 > (theta.radius + unsafe.radius) ** 2:
            return None
        if d2 == 0:
            return list(theta.center)
        # a point on the segment between the centres at distance <= r from both (exact
        # when the balls overlap with rational weight t = r1 / (r1 + r2))
        t = theta.radius / (theta.radius + unsafe.radius)
        point = [a + t * (b - a) for a, b in zip(theta.center, unsafe.center)]
        return point if theta.contains(point, xs) and unsafe.contains(point, xs) else None
    return None


def dynamics_function(system: System):
    """The float dynamics (x, u) -> dx/dt (numpy), for sampling and simulation."""
    f = sp.lambdify([system.xs, system.u], system.dynamics, "numpy")
    return lambda x, u: np.array(f(list(x), u), dtype=float).reshape(-1)


def sample_region(region: Region, rng, k: int) -> np.ndarray:
    """k float points uniform in a box region's box or in a ball (other kinds: their bounding box)."""
    box = np.array([[float(a), float(b)] for a, b in region.bounding_box()])
    X = rng.uniform(box[:, 0], box[:, 1], size=(k, len(box)))
    if region.kind == "ball":
        c = np.array([float(v) for v in region.center])
        d = rng.normal(size=(k, len(c)))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X = c + d * float(region.radius) * rng.uniform(size=(k, 1)) ** (1 / len(c))
    return X


def read_system_file(path) -> tuple[Path, dict]:
    """The TOML table of a system file, read as the checker reads it (certsym.checker.files:
    a regular file within the size limit; numbers in dynamics and regions as their text, so
    that "-3" and -3, "0.35" and 0.35 are the same exact value)."""
    path = Path(path)
    if not path.exists():
        raise CertsymError(f"{path}: no such system file")
    try:
        return path, read_toml(path)[1]
    except Malformed as exc:
        raise CertsymError(str(exc)) from None


def _paper(table, where: str) -> dict:
    """The [paper] table with its decimals as floats (figures for comparison only)."""
    if not isinstance(table, dict):
        raise CertsymError(f"{where}: [paper] must be a table")
    return {k: float(v) if isinstance(v, decimal.Decimal) else v for k, v in table.items()}


def _affine_in_control(system_dynamics, states, u, where: str) -> None:
    """Every dx/dt must be affine in the control (docs/CERTIFICATE.md, MODEL)."""
    for s, f in zip(states, system_dynamics):
        if sp.expand(sp.diff(f, u, 2)) != 0:
            raise CertsymError(f"{where}: dynamics.{s} = {f} is not affine in the control {u} "
                               "(certsym needs dx/dt = f0(x) + f1(x) u)")


def load_system(path) -> System:
    path, data = read_system_file(path)
    where = path.name
    for key in ("name", "states", "control", "dynamics", "domain", "initial", "unsafe",
                "controller"):
        if key not in data:
            raise CertsymError(f"{where}: missing required key '{key}'")
    name = data["name"]
    if not isinstance(name, str) or not re.fullmatch(r"[a-z0-9_]+", name):
        raise CertsymError(f"{where}: name must match [a-z0-9_]+, got {name!r}")
    states = data["states"]
    if (not isinstance(states, list) or not states
            or not all(isinstance(s, str) and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", s)
                       for s in states) or len(set(states)) != len(states)):
        raise CertsymError(f"{where}: states must be a non-empty list of distinct identifiers")
    control = data["control"]
    if not isinstance(control, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", control) \
            or control in states:
        raise CertsymError(f"{where}: control must be one identifier distinct from the states")
    reserved = set(ALLOWED_FUNCTIONS) | {"E", "I", "S", "N", "O", "Q"}
    clash = [s for s in states + [control] if s in reserved]
    if clash:
        raise CertsymError(f"{where}: reserved name(s) used as variables: {', '.join(clash)}")
    xs = {s: sp.Symbol(s, real=True) for s in states}
    with_u = dict(xs)
    with_u[control] = sp.Symbol(control, real=True)
    dyn = data["dynamics"]
    if not isinstance(dyn, dict):
        raise CertsymError(f"{where}: [dynamics] must be a table")
    missing = [s for s in states if s not in dyn]
    extra = [k for k in dyn if k not in states]
    if missing:
        raise CertsymError(f"{where}: [dynamics] has no entry for state(s) {', '.join(missing)}")
    if extra:
        raise CertsymError(f"{where}: [dynamics] has entries for unknown state(s) "
                           f"{', '.join(extra)}")
    dynamics = [parse_expression(dyn[s], with_u, f"{where}: dynamics.{s}") for s in states]
    _affine_in_control(dynamics, states, with_u[control], where)
    n = len(states)
    domain = parse_region(data["domain"], n, xs, f"{where}: domain", "domain")
    initial = parse_region(data["initial"], n, xs, f"{where}: initial", "initial")
    if initial.kind == "outside_box":
        raise CertsymError(f"{where}: the initial set must be one basic region, not outside_box")
    if domain.kind == "outside_box":
        raise CertsymError(f"{where}: the domain must be one basic region, not outside_box")
    unsafe_tables = data["unsafe"]
    if not isinstance(unsafe_tables, list) or not unsafe_tables:
        raise CertsymError(f"{where}: [[unsafe]] needs at least one region")
    unsafe = [parse_region(t, n, xs, f"{where}: unsafe[{i}]", "unsafe")
              for i, t in enumerate(unsafe_tables)]
    controller = data["controller"]
    if not isinstance(controller, dict) or not isinstance(controller.get("weights"), str):
        raise CertsymError(f"{where}: [controller] needs weights = \"FILE.npz\"")
    weights_path = (path.parent / controller["weights"]).resolve()
    if not weights_path.is_file():
        raise CertsymError(f"{where}: weights file {controller['weights']} not found "
                           f"(looked in {path.parent})")
    system = System(name=name, title=str(data.get("title", name)), states=list(states),
                    control=control, dynamics_raw={s: str(dyn[s]) for s in states},
                    dynamics=dynamics, domain=domain, initial=initial, unsafe=unsafe,
                    weights_path=weights_path, paper=_paper(data.get("paper", {}), where),
                    source_path=path.resolve(),
                    sha256={"system": file_sha256(path), "weights": file_sha256(weights_path)})
    check_initial_meets_unsafe(system)
    return system

