"""Phase 1's problem: the dynamics models (polynomial plus rigorous Taylor remainder on the Lie
bounding box), the scaled coordinates y = (x - c) / s in which every numerical step works (the
Lie region is about [-1, 1]^n there), the constraint lists of Theta, the unsafe pieces and the
Lie region in y, and the vertices (e, delta0, delta1) of the Lie claims."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from fractions import Fraction

from certsym.checker.models import verify_range   # the checker's own remainder test
from certsym.errors import CertsymError
from certsym.io.system import System
from certsym.poly import polynomial as P
from certsym.poly.taylor import affine_in_control, taylor_model


@dataclass
class DynamicsModel:
    """f_i(x, u) in F0 + R0 + (F1 + R1) u on `box`, in x coordinates (exact)."""
    state: str
    F0: object
    R0: tuple[Fraction, Fraction]
    F1: object
    R1: tuple[Fraction, Fraction]
    box: list[tuple[Fraction, Fraction]]


@dataclass
class Vertex:
    e_sign: int                        # e = e_sign * gamma
    delta0: tuple[Fraction, ...]       # x units
    delta1: tuple[Fraction, ...]


@dataclass
class BarrierProblem:
    system: System
    p: object                          # flint poly in x
    models: list[DynamicsModel]
    center: list[Fraction]
    scale: list[Fraction]
    deg_B: int
    # y-coordinate data (exact)
    F0y: list = field(default_factory=list)
    F1y: list = field(default_factory=list)
    py: object = None
    theta: tuple = ((), ())
    pieces: list = field(default_factory=list)
    lie: tuple = ((), ())
    vertices: list[Vertex] = field(default_factory=list)
    theta_center_y: list[float] = field(default_factory=list)

    @property
    def n(self) -> int:
        return self.system.n


PRECHECK_BOXES = 20_000    # a remainder must be proved by the checker's test within this many boxes
WIDENINGS = (1, 3 / 2, 2, 3, 4, 8, 16, 32, 64)   # factors tried in turn on a remainder it cannot prove
_MODELS: dict = {}         # (id(system), degree) -> (system, models): built once per run


def build_models(system: System, degree: int) -> list[DynamicsModel]:
    """The Taylor models of f0 and f1 on the Lie bounding box, each remainder one that the
    checker's own procedure proves (provable_remainder), built once per system and degree."""
    key = (id(system), degree)
    if key in _MODELS and _MODELS[key][0] is system:
        return _MODELS[key][1]
    box = system.lie_bounding_box()
    models = []
    for name, f in zip(system.states, system.dynamics):
        f0, f1 = affine_in_control(f, system.u)
        parts = []
        for label, part in (("f0", f0), ("f1", f1)):
            if box is None:
                terms, rem = _poly_terms_or_fail(part, system), (Fraction(0), Fraction(0))
            else:
                terms, rem = taylor_model(part, system.xs, box, degree)
                rem = provable_remainder(part, terms, rem, system, box, f"{system.name}: {label} of {name}",
                                         degree)
            parts.append((P.from_terms(terms, system.n), rem))
        models.append(DynamicsModel(name, parts[0][0], parts[0][1], parts[1][0], parts[1][1],
                                    box if box is not None else []))
    _MODELS[key] = (system, models)
    return models


def provable_remainder(expr, terms, rem, system: System, box, what: str, degree: int):
    """rem, or the least of it widened by WIDENINGS (still sound: a superset), such that the
    checker's remainder test (checker.models.verify_range: bisection with the mean-value form)
    proves expr - P in it within PRECHECK_BOXES boxes, a tenth of the checker's budget. A tight
    remainder of a high-degree model is true (the Taylor model proves it) but may need more
    boxes than the checker allows (the certificate would then fail its own check only after
    the whole run), or most of the check's time (the bicycle's degree-7 drift: 11.8 s as it is,
    5.8 s twice as wide). A CertsymError if no factor works; an exact model (remainder
    [0, 0]) is kept as it is."""
    if rem[0] == 0 and rem[1] == 0:
        return rem
    d = expr - P.to_sympy(P.from_terms(terms, system.n), system.xs)
    mid = (rem[0] + rem[1]) / 2
    for k in WIDENINGS:
        lo, hi = mid + (rem[0] - mid) * Fraction(k), mid + (rem[1] - mid) * Fraction(k)
        lo, hi = min(lo, rem[0]), max(hi, rem[1])
        if verify_range(d, system.xs, box, lo, hi, budget=PRECHECK_BOXES) is None:
            return lo, hi
    raise CertsymError(f"{what}: the checker's remainder test cannot prove the degree-{degree} Taylor model "
                       f"within {PRECHECK_BOXES} boxes, even {WIDENINGS[-1]} times wider than its "
                       f"[{float(rem[0]):.3g}, {float(rem[1]):.3g}]: use a lower --taylor-degree")


def _poly_terms_or_fail(expr, system):
    poly = P.from_sympy(expr, system.xs, f"{system.name}: dynamics term {expr}")
    return P.to_terms(poly)


def scaling(system: System) -> tuple[list[Fraction], list[Fraction]]:
    box = system.lie_bounding_box() or system.domain.bounding_box()
    center, scale = [], []
    for lo, hi in box:
        c = (lo + hi) / 2
        s = (hi - lo) / 2
        # simple numbers keep the exact certificate small
        c = Fraction(round(c * 64), 64)
        s = Fraction(max(1, round(s * 16)), 16) if s > 0 else Fraction(1)
        center.append(c)
        scale.append(s)
    return center, scale


def make_problem(system: System, p, deg_B: int, taylor_degree: int = 5) -> BarrierProblem:
    models = build_models(system, taylor_degree)
    center, scale = scaling(system)
    prob = BarrierProblem(system, p, models, center, scale, deg_B)
    sub = lambda poly: P.affine_substitution(poly, center, scale)
    prob.F0y = [sub(m.F0) / P.fmpq_of(s) for m, s in zip(models, scale)]
    prob.F1y = [sub(m.F1) / P.fmpq_of(s) for m, s in zip(models, scale)]
    prob.py = sub(p)
    xs = system.xs

    def exact_list(exprs, where):
        return [sub(P.from_sympy(g, xs, where)) for g in exprs]

    th_i, th_e = system.initial.constraints(xs)
    prob.theta = (exact_list(th_i, "initial set"), exact_list(th_e, "initial set"))
    dom_i, dom_e = system.domain.constraints(xs)
    dom_i, dom_e = exact_list(dom_i, "domain"), exact_list(dom_e, "domain")
    prob.pieces = []
    for ineqs, eqs in system.unsafe_pieces():
        prob.pieces.append((exact_list(ineqs, "unsafe set") + dom_i,
                            exact_list(eqs, "unsafe set") + dom_e))
    lie_i, lie_e = system.lie_region()
    prob.lie = (exact_list(lie_i, "Lie region"), exact_list(lie_e, "Lie region"))
    choices0 = [sorted({m.R0[0], m.R0[1]}) for m in models]
    choices1 = [sorted({m.R1[0], m.R1[1]}) for m in models]
    for e_sign in (-1, 1):
        for d0 in itertools.product(*choices0):
            for d1 in itertools.product(*choices1):
                prob.vertices.append(Vertex(e_sign, tuple(d0), tuple(d1)))
    tb = system.initial.bounding_box()
    tc = [(a + b) / 2 for a, b in tb]
    prob.theta_center_y = [float((c - cc) / s) for c, cc, s in zip(tc, center, scale)]
    return prob
