"""Taylor-remainder claims (docs/CERTIFICATE.md, "`barrier` claims", MODEL): each model box
contains the Lie bounding box, and for all x in it f0(x) - F0(x) and f1(x) - F1(x) lie in the
claimed intervals: exactly when the difference is identically zero, otherwise by interval
bisection with a mean-value form (verify_range). On a cluster (distributed.py) the bisections
run on the workers, all at once, and their work is charged in order afterwards, so the reasons
and limits are those of this process alone (check_models)."""

import collections
from fractions import Fraction

import mpmath.libmp as libmp
import sympy

from .arithmetic import (COS_SIN, IV_PREC, ONE, Space, compile_expr, ends, imul, inside, ipow, midpoint, rat_interval,
                         span_interval)
from .cover import no_gc
from .kernel import PolySet, Powers, idot, iv_poly, mean_value_form
from .limits import Malformed, Work
from .problem import Problem
from .values import terms_to_expr

BOX_BUDGET = 200_000  # boxes one remainder claim may use before it is rejected
BFS_BOXES = 4096  # of which the first are taken breadth first


def _monomial(t, index: dict) -> tuple | None:
    """(c, exponents) if the term t is a rational c times a product of positive integer powers
    of the states (read from its syntax tree alone), else None."""
    c, rest = t.as_coeff_Mul()
    if not c.is_Rational:
        return None
    m = [0] * len(index)
    for f in sympy.Mul.make_args(rest):
        if f == 1:
            continue
        b, k = (f.base, f.exp) if f.is_Pow else (f, sympy.Integer(1))
        if b not in index or not (k.is_Integer and k > 0):
            return None
        m[index[b]] += int(k)
    return Fraction(int(c.p), int(c.q)), tuple(m)


class Sums:
    """Expressions evaluated as sums of their terms on a box (kernel): an expression's monomial
    terms (a rational times positive integer powers of the states, _monomial) as one PolySet,
    the powers shared by all the expressions (its exact sum rounded once); every other term the
    product of its rational coefficient and its factors, each distinct factor compiled once
    (compile_expr) and evaluated once per box for all the expressions (sin a and cos a from one
    COS_SIN of a); an expression's value is idot(its polynomial part, [(term, [1, 1])]) over
    its other terms: the exact sum of the parts' ends, rounded outward once, so it contains the
    expression's range."""

    def __init__(self, exprs: list, syms: list):
        index, space = {s: i for i, s in enumerate(syms)}, Space([s.name for s in syms])
        self.powers, self.polys, self.terms, self.factors, slot = Powers(), [], [], [], {}
        for e in exprs:
            terms, other = {}, []
            for t in sympy.Add.make_args(e):
                got = _monomial(t, index)
                if got is not None:
                    terms[got[1]] = terms.get(got[1], 0) + got[0]
                    continue
                c, rest = t.as_coeff_Mul()
                parts = []
                for f in sympy.Mul.make_args(rest):
                    k = 1   # kernel: a power g^k of a function g as ipow of g's value (compile_expr's)
                    if f.is_Pow and f.exp.is_Integer and f.exp > 1 and f.base.is_Function:
                        f, k = f.base, int(f.exp)
                    which, key = None, f
                    if type(f) in (sympy.sin, sympy.cos):   # kernel: cos and sin of one argument by one call
                        which, key = int(type(f) is sympy.sin), ("cos_sin", f.args[0])
                    if key not in slot:
                        slot[key] = len(self.factors)
                        g = compile_expr(f if which is None else f.args[0], index)
                        self.factors.append(g if which is None else (lambda X, a=g: COS_SIN(a(X), IV_PREC)))
                    parts.append((slot[key], which, k))
                other.append((rat_interval(Fraction(int(c.p), int(c.q))), parts))
            self.polys.append(PolySet([iv_poly(space.poly(terms), self.powers)]))
            self.terms.append(other)

    def at(self, X: list) -> "Sums.Box":
        return Sums.Box(self, X)

    class Box:
        """The values on one box X: the powers and each factor computed once, when first needed."""

        def __init__(self, sums: "Sums", X: list):
            self.sums, self.X, self.known, self.pw = sums, X, {}, None

        def value(self, j: int) -> tuple:
            S = self.sums
            if self.pw is None:
                self.pw = S.powers.compute(self.X)
            pairs = []
            for c, parts in S.terms[j]:
                t = c
                for k, which, power in parts:
                    if k not in self.known:
                        self.known[k] = S.factors[k](self.X)
                    v = self.known[k] if which is None else self.known[k][which]
                    t = imul(t, v if power == 1 else ipow(v, power, IV_PREC), IV_PREC)
                pairs.append((t, ONE))
            return idot(S.polys[j](self.pw)[0], pairs)


def verify_range(e, syms: list, box, lo, hi, budget: int = BOX_BUDGET, work=None, what: str = "") -> str | None:
    """Prove lo <= e(x) <= hi for all x in box; None if proven, else why not. Bisection of the
    widest coordinate e depends on, breadth first for BFS_BOXES boxes (counterexamples early),
    then depth first (thin boxes). A box is done when the natural extension e(X) or the
    mean-value form at its midpoint m lies in [lo, hi]; e(m) outside it is a counterexample.
    e and its derivatives are evaluated as Sums. work (limits.Work), if given, is charged the
    size of the expressions evaluated per box."""
    used = [i for i, s in enumerate(syms) if s in e.free_symbols]
    derivatives = [sympy.diff(e, syms[i]) for i in used]
    sums = Sums([e] + derivatives, syms)
    f = lambda X: sums.at(X).value(0)  # noqa: E731
    ops = sum(sympy.count_ops(t) + 1 for t in [e, e] + derivatives)
    queue = collections.deque([[span_interval(a, b) for a, b in box]])
    count = 0
    while queue:
        count += 1
        if count > budget:
            return f"not proven within {budget} boxes"
        if work is not None:
            work.spend("models", ops, what)
        X = queue.popleft() if count <= BFS_BOXES else queue.pop()
        mid = [midpoint(x) for x in X]
        M = [(m, m) if i in used else X[i] for i, m in enumerate(mid)]
        where = lambda: "(" + ", ".join(f"{s}={libmp.to_str(m, 8)}" for s, m in zip(syms, mid)) + ")"  # noqa
        try:
            fm = f(M)
            a, b = ends(fm)
            if (a is not None and a > hi) or (b is not None and b < lo):
                return f"false at {where()}: value in [{libmp.to_str(fm[0], 8)}, {libmp.to_str(fm[1], 8)}]"
            on = sums.at(X)
            proven = inside(on.value(0), lo, hi)  # natural interval extension
            if not proven and used:  # mean-value form
                G = [on.value(1 + j) for j in range(len(used))]
                proven = inside(mean_value_form(fm, G, [X[i] for i in used], [M[i] for i in used]), lo, hi)
        except (ArithmeticError, ValueError):
            proven = False  # e.g. sqrt of a negative part or a pole: split further
        if proven:
            continue
        if not used:
            return f"cannot enclose the constant {e}"
        k = max(used, key=lambda i: libmp.to_float(libmp.mpf_sub(X[i][1], X[i][0], IV_PREC)))
        (a, b), m = X[k], mid[k]
        if not (libmp.mpf_lt(a, m) and libmp.mpf_lt(m, b)):
            return f"cannot enclose near {where()}"
        queue.extend([X[:k] + [(a, m)] + X[k + 1:], X[:k] + [(m, b)] + X[k + 1:]])
    return None


def remainder_task(_, job: tuple) -> tuple:
    """verify_range of one claim from no work spent: (why, error, work spent), error the message
    of a limit passed (Malformed), raised again by the caller (pure)."""
    e, syms, box, lo, hi, what = job
    work = Work()
    try:
        with no_gc():
            why = verify_range(e, syms, box, lo, hi, work=work, what=what)
    except Malformed as exc:
        return None, str(exc), work.used["models"]
    return why, None, work.used["models"]


def _claims(P: Problem) -> list:
    """Every remainder claim in the certificate's order: (label, reason or None, job or None),
    job the arguments of a bisection (verify_range) when the difference is not exactly zero."""
    S, out = P.S, []
    for i, m in enumerate(P.models):
        what = f"dynamics_models[{i}] ({m.state})"
        if P.bbox is not None and any(a > c or b < d for (a, b), (c, d) in zip(m.box, P.bbox)):
            out.append((what, f"{what}: box does not contain the Lie bounding box "
                              f"{[[str(c), str(d)] for c, d in P.bbox]}", None))
        for part, f, terms, (lo, hi) in (("f0", m.f0, m.terms0, m.R0), ("f1", m.f1, m.terms1, m.R1)):
            d = f - terms_to_expr(terms, S.syms)
            label = f"{what}: {part} - {part.upper()} in [{lo}, {hi}]"
            if sympy.expand(d) == 0:
                out.append((label, None if lo <= 0 <= hi else f"{label} fails: the difference is 0", None))
            elif P.bbox is None:
                out.append((label, f"{label}: not exact, and the Lie region has no bounding box", None))
            else:
                out.append((label, None, (d, S.syms, m.box, lo, hi, label)))
    return out


def begin_models(P: Problem, executor) -> tuple:
    """On a cluster: (the claims, their tasks), every bisection of the remainder claims
    submitted now, each as its own task from no work spent (check_models charges each claim's
    work after those before it)."""
    claims = _claims(P)
    return claims, executor.calls(remainder_task, None, [job for _, _, job in claims if job is not None])


def check_models(P: Problem, work, executor=None, begun=None) -> list:
    """The remainder claims of every dynamics model, in order. On a cluster (executor, or the
    claims and tasks of begin_models) the bisections run there, all at once, while the cover's leaves are
    checked: each from no work spent, then charged to work in order. verify_range spends whole
    units (exact in floats) and only raises once the budget is passed, so the charge raises
    exactly when the claim, begun with the work before it, would have passed the budget, and
    with its message; a claim that passed it from no work would pass it from more."""
    if executor is not None and executor.parallel and begun is None:
        begun = begin_models(P, executor)
    out, (claims, begun) = [], (_claims(P), None) if begun is None else begun
    k = 0
    try:
        for label, reason, job in claims:
            if job is None:
                why = reason
            elif begun is None:
                why = verify_range(*job[:5], work=work, what=label)
            else:
                why, error, used = begun.result(k)
                k += 1
                if error is not None:
                    raise Malformed(error)
                work.spend("models", used, label)
            if why:
                out.append(why if job is None else f"{label} not verified: {why}")
    finally:
        if begun is not None:
            begun.cancel()
    return out
