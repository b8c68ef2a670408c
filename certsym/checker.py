"""certsym.checker: the independent, trusted checker of certsym certificates (schema version 1).

This module is the whole trusted base. It imports nothing from the rest of `certsym`, only the
standard library, sympy (parsing and symbolic differentiation), python-flint (exact rational
polynomials and integers), mpmath (outward-rounded interval arithmetic) and numpy (arrays of
exact flint integers). It decides every claim from the certificate alone (docs/CERTIFICATE.md).

ACCEPT means that all of the following were verified:
1. `barrier.system`: the state, control and dynamics strings parse with sympy in a restricted
   namespace (states, control, sin, cos, tan, exp, sqrt, pi; decimals are exact rationals),
   and every dynamics is affine in u: f == f0 + f1*u identically, f0 = f|u=0, f1 = df/du.
2. `barrier.sets`: each exact region has the kind and dimension of its raw region and contains
   it (box and ball grow, the inner box of outside_box shrinks, polys are copied unchanged and
   are polynomials with rational coefficients). Comparisons with irrational raw constants are
   decided rigorously: exactly when the difference is rational, else by interval evaluation.
3. gamma >= 0; p and B are polynomials with rational coefficients.
4. `dynamics_models`: one per state, in order; each model box contains the Lie bounding box
   (there must be one unless the remainders are exact) and, for all x in the box,
   f0(x) - F0(x) and f1(x) - F1(x) lie in the claimed intervals: exactly when the difference is
   identically zero, otherwise by interval bisection with a mean-value form.
5. `claims`: exactly one `initial` claim, exactly one `unsafe` claim per unsafe piece and
   exactly one `lie` claim per required vertex (e in {+-gamma}, delta0_i and delta1_i in the
   ends of the remainder intervals), nothing else; margins > 0 (initial >= 0); every Gram
   matrix is symmetric and positive semidefinite (exact LDL^T); every polynomial identity
   holds exactly, with the constraint lists, unsafe pieces and Lie region built here.
6. With `--system FILE`: the sha256 of the TOML file and of the weights NPZ it names match
   `barrier.system.sha256`, and the TOML's name, title, states, control, dynamics, domain,
   initial and unsafe tables equal the raw strings in the certificate.
A `weights` section (phase 2) cannot be verified yet and makes the certificate REJECT.

Usage: python -m certsym.checker FILE [--system TOML] [--json]   (exit 0 ACCEPT, 1 REJECT)
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import itertools
import json
import keyword
import math
import os
import re
import sys
import tomllib
from fractions import Fraction

import flint
import mpmath
import numpy as np
import sympy
from mpmath import iv, libmp

BOX_BUDGET = 200_000  # boxes one remainder claim may use before it is rejected
MAX_EXPONENT = 10_000  # largest exponent accepted in a POLY, a GRAM basis or an expression
FUNCS = {"sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "exp": sympy.exp, "sqrt": sympy.sqrt}
IV_FUNCS = {sympy.sin: iv.sin, sympy.cos: iv.cos, sympy.tan: iv.tan, sympy.exp: iv.exp}
REGION_KINDS = ("box", "ball", "outside_box", "polys")


class Malformed(Exception):
    """A part of the certificate that cannot be read; the message is the reason."""


# ----------------------------------------------------------------------------- plain values

_RAT = re.compile(r"[+-]?[0-9]+(/[0-9]+)?")


def rat(v, what: str) -> Fraction:
    """An exact rational written as a string: "3", "-3/8" (no floats, no decimals)."""
    if not isinstance(v, str) or not _RAT.fullmatch(v):
        raise Malformed(f"{what}: expected a rational string like \"-3/8\", got {v!r}")
    try:
        return Fraction(v)
    except (ZeroDivisionError, ValueError) as exc:
        raise Malformed(f"{what}: bad rational {v!r} ({exc})") from None


def integer(v, what: str, lo: int = 0, hi: int | None = None) -> int:
    if type(v) is not int or v < lo or (hi is not None and v > hi):
        raise Malformed(f"{what}: expected an integer in [{lo}, {hi if hi is not None else 'inf'}], got {v!r}")
    return v


def lst(v, what: str, n: int | None = None) -> list:
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise Malformed(f"{what}: expected a list" + (f" of length {n}" if n is not None else "") + f", got {v!r:.80}")
    return v


def dct(v, what: str, keys=()) -> dict:
    if not isinstance(v, dict):
        raise Malformed(f"{what}: expected an object, got {v!r:.80}")
    for k in keys:
        if k not in v:
            raise Malformed(f"{what}: missing key {k!r}")
    return v


def interval(v, what: str) -> tuple[Fraction, Fraction]:
    lo, hi = (rat(s, what) for s in lst(v, what, 2))
    if lo > hi:
        raise Malformed(f"{what}: empty interval [{lo}, {hi}]")
    return lo, hi


def fmt(q: Fraction) -> str:
    return str(q)


# ----------------------------------------------------------------------------- expressions

def _check_ast(node, names: set, what: str, exponent: bool = False) -> None:
    """Allow only numbers, known names, + - * / ** (^), unary +-, and calls of FUNCS."""
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        if exponent and abs(node.value) > MAX_EXPONENT:
            raise Malformed(f"{what}: exponent {node.value} too large")
    elif isinstance(node, ast.Name) and not exponent:
        if node.id not in names:
            raise Malformed(f"{what}: unknown name {node.id!r}")
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        _check_ast(node.operand, names, what, exponent)
    elif isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)):
        _check_ast(node.left, names, what, exponent)
        _check_ast(node.right, names, what, exponent)
    elif isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Pow, ast.BitXor)) and not exponent:
        _check_ast(node.left, names, what)
        _check_ast(node.right, names, what, exponent=True)  # constant exponents only
    elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FUNCS
          and len(node.args) == 1 and not node.keywords and not exponent):
        _check_ast(node.args[0], names, what)
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id not in FUNCS:
        raise Malformed(f"{what}: unknown name {node.func.id!r}")
    else:
        raise Malformed(f"{what}: unsupported syntax {ast.dump(node)[:60]}")


def _check_tree(e, allowed: set, what: str) -> None:
    """The parsed expression uses only allowed symbols, rationals, pi, E and the FUNCS."""
    if e.is_Symbol:
        if e not in allowed:
            raise Malformed(f"{what}: unknown symbol {e}")
    elif e.is_Rational or e in (sympy.pi, sympy.E):
        pass
    elif isinstance(e, (sympy.Add, sympy.Mul, sympy.Pow)) or type(e) in IV_FUNCS:
        for a in e.args:
            _check_tree(a, allowed, what)
    else:
        raise Malformed(f"{what}: unsupported value {e} ({type(e).__name__})")


def parse_expr(s, symbols: dict, what: str):
    """Parse an expression string over the given symbols (name -> sympy.Symbol)."""
    if not isinstance(s, str):
        raise Malformed(f"{what}: expected an expression string, got {s!r:.80}")
    names = set(symbols) | set(FUNCS) | {"pi"}
    try:
        tree = ast.parse(s.strip(), mode="eval")
    except SyntaxError:
        raise Malformed(f"{what}: cannot parse {s!r}") from None
    _check_ast(tree.body, names, what)
    local = dict(FUNCS, pi=sympy.pi, **symbols)
    try:
        e = sympy.sympify(s, rational=True, locals=local)
    except Exception as exc:  # sympy raises many kinds
        raise Malformed(f"{what}: cannot parse {s!r} ({exc})") from None
    _check_tree(e, set(symbols.values()), what)
    return e


def poly_terms(e, syms: list, what: str) -> dict:
    """{exponents: Fraction} of a polynomial with rational coefficients, or Malformed."""
    try:
        P = sympy.Poly(e, *syms)
        ok = P.domain.is_ZZ or P.domain.is_QQ
    except Exception:
        ok = False
    if not ok:
        raise Malformed(f"{what}: {e} is not a polynomial with rational coefficients")
    return {m: Fraction(int(c.p), int(c.q)) for m, c in P.terms() if c != 0}


def terms_to_expr(terms: dict, syms: list):
    return sympy.Add(*[sympy.Rational(c.numerator, c.denominator) * sympy.Mul(*[s**k for s, k in zip(syms, m)])
                       for m, c in terms.items()])


# ----------------------------------------------------------------------------- intervals

def _iv_rat(q: Fraction):
    return iv.mpf(q.numerator) / q.denominator  # outward rounded: contains q


def iv_compile(e, index: dict):
    """A function X -> interval enclosing e, X a list of intervals indexed by index[symbol]."""
    if e.is_Symbol:
        i = index[e]
        return lambda X: X[i]
    if e.is_Rational:
        c = _iv_rat(Fraction(int(e.p), int(e.q)))
        return lambda X: c
    if e == sympy.pi:
        return lambda X: iv.pi
    if e == sympy.E:
        return lambda X: iv.e
    if type(e) in IV_FUNCS:
        g, a = IV_FUNCS[type(e)], iv_compile(e.args[0], index)
        return lambda X: g(a(X))
    if isinstance(e, (sympy.Add, sympy.Mul)):
        fs = [iv_compile(a, index) for a in e.args]
        if isinstance(e, sympy.Add):
            return lambda X: sum((f(X) for f in fs[1:]), fs[0](X))
        def mul(X):
            r = fs[0](X)
            for f in fs[1:]:
                r = r * f(X)
            return r
        return mul
    if isinstance(e, sympy.Pow) and e.exp.is_Rational and e.exp.q in (1, 2):
        b, k = iv_compile(e.base, index), int(e.exp.p)
        if e.exp.q == 1:
            return lambda X: b(X) ** k
        return lambda X: iv.sqrt(b(X)) ** k
    raise Malformed(f"cannot evaluate {e} in interval arithmetic")


def _frac(t) -> Fraction | None:
    """The exact value of a raw mpf tuple, None for +-inf and nan."""
    if t in (libmp.finf, libmp.fninf, libmp.fnan):
        return None
    p, q = libmp.to_rational(t)
    return Fraction(p, q)


def _inside(x, lo: Fraction, hi: Fraction) -> bool:
    a, b = (_frac(t) for t in x._mpi_)
    return a is not None and b is not None and lo <= a and b <= hi


def _outside(x, lo: Fraction, hi: Fraction) -> bool:
    a, b = (_frac(t) for t in x._mpi_)
    return (a is not None and a > hi) or (b is not None and b < lo)


def constant_sign(e) -> int | None:
    """Sign of a real constant expression, decided rigorously; None if undecided."""
    e = sympy.sympify(e)
    if e.is_Rational:
        return (e.p > 0) - (e.p < 0)
    old = iv.prec
    try:
        for prec in (53, 113, 333, 1000):
            iv.prec = prec
            try:
                x = iv_compile(e, {})([])
            except (ArithmeticError, ValueError):
                continue
            a, b = (_frac(t) for t in x._mpi_)
            if a is not None and a > 0:
                return 1
            if b is not None and b < 0:
                return -1
        return None
    finally:
        iv.prec = old


def verify_range(e, syms: list, box, lo: Fraction, hi: Fraction, budget: int = BOX_BUDGET) -> str | None:
    """Prove lo <= e(x) <= hi for all x in box (rational bounds); None if proven, else why not.

    Recursive bisection (depth first) of the widest coordinate e depends on. A box is done
    when the natural interval extension e(X) or the mean-value form
    e(m) + sum_i de/dx_i(X) * (X_i - m_i) lies in [lo, hi] (mpmath.iv, outward rounded,
    53 bits). A point enclosure e(m) outside [lo, hi] is a counterexample."""
    index = {s: i for i, s in enumerate(syms)}
    used = [i for i, s in enumerate(syms) if s in e.free_symbols]
    old_iv = iv.prec
    iv.prec = 53
    try:
        with mpmath.workprec(53):
            f = iv_compile(e, index)
            grads = [(i, iv_compile(sympy.diff(e, syms[i]), index)) for i in used]
            stack = [[(mpmath.mp.make_mpf(_iv_rat(a)._mpi_[0]), mpmath.mp.make_mpf(_iv_rat(b)._mpi_[1]))
                      for a, b in box]]
            count = 0
            while stack:
                count += 1
                if count > budget:
                    return f"not proven within {budget} boxes"
                B = stack.pop()
                X = [iv.mpf([a, b]) for a, b in B]
                mid = [(a + b) / 2 for a, b in B]
                M = [iv.mpf(m) if i in used else X[i] for i, m in enumerate(mid)]
                where = lambda: "(" + ", ".join(f"{s}={mpmath.nstr(m, 8)}" for s, m in zip(syms, mid)) + ")"  # noqa
                try:
                    fm = f(M)
                    if _outside(fm, lo, hi):
                        return f"false at {where()}: value in {fm}"
                    proven = _inside(f(X), lo, hi)  # natural interval extension
                    if not proven and used:  # mean-value form
                        mvf = fm + sum((g(X) * (X[i] - M[i]) for i, g in grads), iv.mpf(0))
                        proven = _inside(mvf, lo, hi)
                except (ArithmeticError, ValueError):
                    proven = False  # e.g. sqrt of a negative part or a pole: split further
                if proven:
                    continue
                if not used:
                    return f"cannot enclose the constant {e}"
                k = max(used, key=lambda i: B[i][1] - B[i][0])
                a, b = B[k]
                m = mid[k]
                if not a < m < b:
                    return f"cannot enclose near {where()}"
                stack.append(B[:k] + [(a, m)] + B[k + 1:])
                stack.append(B[:k] + [(m, b)] + B[k + 1:])
            return None
    finally:
        iv.prec = old_iv


# ----------------------------------------------------------------------------- exact PSD

def is_psd(Q) -> bool:
    """Exact test that a square symmetric rational matrix is positive semidefinite.

    LDL^T with diagonal (symmetric) pivoting, computed fraction-free on Q scaled to integers:
    after k pivots the working matrix is M_k times the Schur complement of the pivot block
    (M_k > 0, the pivot block's determinant, Bareiss/Sylvester), so its entries stay exact
    integers (the division by the previous pivot is exact) and its signs are those of LDL^T.
    A negative pivot means not PSD; a zero pivot needs its whole row to be zero (then that
    index is dropped); a positive pivot is eliminated."""
    m = len(Q)
    if any(len(row) != m for row in Q):
        return False
    if any(Q[i][j] != Q[j][i] for i in range(m) for j in range(i)):
        return False
    if m == 0:
        return True
    den = 1
    for row in Q:
        for x in row:
            den = den * x.denominator // math.gcd(den, x.denominator)
    A = np.array([[flint.fmpz(x.numerator * (den // x.denominator)) for x in row] for row in Q], dtype=object)
    prev = flint.fmpz(1)
    while A.shape[0]:
        d = A.diagonal()
        if any(x < 0 for x in d):
            return False
        keep = [i for i, x in enumerate(d) if x != 0]
        if len(keep) < len(d):
            if any(A[i, j] != 0 for i, x in enumerate(d) if x == 0 for j in range(len(d))):
                return False
            A = A[np.ix_(keep, keep)]
            if not keep:
                return True
        p, col = A[0, 0], A[1:, 0]
        A = (p * A[1:, 1:] - np.outer(col, col)) // prev
        prev = p
    return True


# ----------------------------------------------------------------------------- polynomials

class Space:
    """Exact polynomials in the n states, as python-flint fmpq_mpoly."""

    def __init__(self, names: list):
        self.names, self.n = names, len(names)
        self.ctx = flint.fmpq_mpoly_ctx.get(("x", self.n), "degrevlex")
        self.x = self.ctx.gens()

    def poly(self, terms: dict):
        return self.ctx.from_dict({m: flint.fmpq(c.numerator, c.denominator) for m, c in terms.items() if c})

    def const(self, c: Fraction):
        return self.poly({(0,) * self.n: c})

    def exps(self, v, what: str) -> tuple:
        return tuple(integer(e, what, 0, MAX_EXPONENT) for e in lst(v, what, self.n))

    def parse_poly(self, v, what: str) -> dict:
        """POLY -> {exponents: Fraction} (repeated exponents summed)."""
        terms: dict = {}
        for k, t in enumerate(lst(v, what)):
            e, c = lst(t, f"{what} term {k}", 2)
            m = self.exps(e, f"{what} term {k} exponents")
            terms[m] = terms.get(m, 0) + rat(c, f"{what} term {k} coefficient")
        return terms

    def parse_gram(self, v, what: str):
        """GRAM -> (polynomial z^T Q z, Q as list of lists of Fraction)."""
        v = dct(v, what, ("basis", "matrix"))
        basis = [self.exps(e, f"{what} basis[{i}]") for i, e in enumerate(lst(v["basis"], f"{what} basis"))]
        m = len(basis)
        Q = [[rat(s, f"{what} matrix[{i}][{j}]") for j, s in enumerate(lst(row, f"{what} matrix[{i}]", m))]
             for i, row in enumerate(lst(v["matrix"], f"{what} matrix", m))]
        acc: dict = {}
        for i in range(m):
            zi, Qi = basis[i], Q[i]
            for j in range(i, m):
                if Qi[j]:
                    key = tuple(a + b for a, b in zip(zi, basis[j]))
                    acc[key] = acc.get(key, 0) + (Qi[j] if i == j else 2 * Qi[j])
        return self.poly(acc), Q

    def monomial(self, m: tuple) -> str:
        s = "*".join(n if k == 1 else f"{n}^{k}" for n, k in zip(self.names, m) if k)
        return s or "1"


# ----------------------------------------------------------------------------- regions

def parse_region(v, n: int, exact: bool, what: str, state_syms: dict | None = None):
    """REGION_RAW (sympy constants) or REGION_EXACT (Fractions) -> (kind, data)."""
    v = dct(v, what)
    if len(v) != 1 or next(iter(v)) not in REGION_KINDS:
        raise Malformed(f"{what}: expected exactly one of {', '.join(REGION_KINDS)}, got keys {list(v)}")
    kind, body = next(iter(v.items()))
    num = (lambda s, w: rat(s, w)) if exact else (lambda s, w: parse_expr(s, {}, w))
    if kind in ("box", "outside_box"):
        data = [tuple(num(s, f"{what} {kind}[{i}]") for s in lst(b, f"{what} {kind}[{i}]", 2))
                for i, b in enumerate(lst(body, f"{what} {kind}", n))]
    elif kind == "ball":
        body = dct(body, f"{what} ball", ("center", "radius"))
        data = ([num(s, f"{what} ball center") for s in lst(body["center"], f"{what} ball center", n)],
                num(body["radius"], f"{what} ball radius"))
    else:
        data = lst(body, f"{what} polys")
        for s in data:
            if not isinstance(s, str):
                raise Malformed(f"{what} polys: expected strings, got {s!r}")
    return kind, data


def contains_reasons(raw, exact, what: str) -> list:
    """Reasons why the exact region does not provably contain the raw region (empty: it does)."""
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

    if ek in ("box", "outside_box"):
        for i, ((rlo, rhi), (elo, ehi)) in enumerate(zip(rd, ed)):
            q = lambda x: sympy.Rational(x.numerator, x.denominator)  # noqa: E731
            if ek == "box":
                need(rlo - q(elo), (0, 1), f"exact lo {elo} <= raw lo {rlo} (coordinate {i})")
                need(q(ehi) - rhi, (0, 1), f"exact hi {ehi} >= raw hi {rhi} (coordinate {i})")
                if elo > ehi:
                    out.append(f"{what}: empty exact box in coordinate {i}")
            else:
                need(q(elo) - rlo, (0, 1), f"exact lo {elo} >= raw lo {rlo} (coordinate {i})")
                need(rhi - q(ehi), (0, 1), f"exact hi {ehi} <= raw hi {rhi} (coordinate {i})")
                if not elo < ehi:
                    out.append(f"{what}: exact inner box needs lo < hi in coordinate {i}")
    elif ek == "ball":
        for i, (rc, ec) in enumerate(zip(rd[0], ed[0])):
            need(rc - sympy.Rational(ec.numerator, ec.denominator), (0,), f"exact centre {ec} == raw centre {rc}")
        er = sympy.Rational(ed[1].numerator, ed[1].denominator)
        need(er - rd[1], (0, 1), f"exact radius {ed[1]} >= raw radius {rd[1]}")
        if ed[1] < 0:
            out.append(f"{what}: negative exact radius")
    elif rd != ed:
        out.append(f"{what}: exact polys differ from the raw polys")
    return out


def relation(s: str, state_syms: dict, syms: list, what: str):
    """"a >= b" -> ('ineq', a - b) etc., as {exponents: Fraction}."""
    ops = [op for op in (">=", "<=", "==") for _ in range(s.count(op))]
    if len(ops) != 1:
        raise Malformed(f"{what}: expected exactly one of >=, <=, == in {s!r}")
    a, b = (parse_expr(t, state_syms, what) for t in s.split(ops[0]))
    d = b - a if ops[0] == "<=" else a - b
    return ("eq" if ops[0] == "==" else "ineq"), poly_terms(d, syms, what)


def constraints(space: Space, region, state_syms: dict, syms: list, what: str):
    """Canonical (inequalities g >= 0, equalities h == 0) of a box, ball or polys region."""
    kind, data = region
    ineqs, eqs = [], []
    if kind == "box":
        for i, (lo, hi) in enumerate(data):
            xi = space.x[i]
            if lo == hi:
                eqs.append(xi - space.const(lo))
            else:
                ineqs.append((xi - space.const(lo)) * (space.const(hi) - xi))
    elif kind == "ball":
        c, r = data
        g = space.const(r * r)
        for i in range(space.n):
            g = g - (space.x[i] - space.const(c[i])) ** 2
        ineqs.append(g)
    elif kind == "polys":
        for s in data:
            t, terms = relation(s, state_syms, syms, what)
            (eqs if t == "eq" else ineqs).append(space.poly(terms))
    else:
        raise Malformed(f"{what}: a {kind} region cannot be used here")
    return ineqs, eqs


def unsafe_pieces(space: Space, region, state_syms: dict, syms: list, what: str) -> list:
    kind, data = region
    if kind != "outside_box":
        return [constraints(space, region, state_syms, syms, what)]
    pieces = []
    for i, (lo, hi) in enumerate(data):
        pieces.append(([space.const(lo) - space.x[i]], []))
        pieces.append(([space.x[i] - space.const(hi)], []))
    return pieces


# ----------------------------------------------------------------------------- the check

class _Problem:
    """Everything the claims are checked against, derived from the certificate here."""


def _system(sysraw) -> _Problem:
    P = _Problem()
    sysraw = dct(sysraw, "barrier.system", ("name", "states", "control", "dynamics", "domain", "initial", "unsafe"))
    if not isinstance(sysraw["name"], str):
        raise Malformed(f"barrier.system.name: expected a string, got {sysraw['name']!r:.80}")
    states = lst(sysraw["states"], "barrier.system.states")
    control = sysraw["control"]
    names = states + [control]
    for s in names:
        if (not isinstance(s, str) or not s.isidentifier() or s in FUNCS or s == "pi"
                or keyword.iskeyword(s)):
            raise Malformed(f"barrier.system: bad variable name {s!r}")
    if len(set(names)) != len(names) or not states:
        raise Malformed("barrier.system: states and control must be distinct, at least one state")
    P.space = Space(states)
    P.syms = [sympy.Symbol(s) for s in states]
    P.state_syms = dict(zip(states, P.syms))
    u = sympy.Symbol(control)
    dyn = dct(sysraw["dynamics"], "barrier.system.dynamics", states)
    if set(dyn) != set(states):
        raise Malformed("barrier.system.dynamics: keys must be exactly the states")
    P.f0, P.f1 = [], []
    for s in states:
        f = parse_expr(dyn[s], dict(P.state_syms, **{control: u}), f"dynamics of {s}")
        f0, f1 = f.subs(u, 0), sympy.diff(f, u).subs(u, 0)
        _check_tree(f0, set(P.syms), f"dynamics of {s} at u=0")
        _check_tree(f1, set(P.syms), f"d/du of the dynamics of {s}")
        if sympy.expand(f - f0 - f1 * u) != 0:
            raise Malformed(f"dynamics of {s} is not affine in {control}: {f}")
        P.f0.append(f0)
        P.f1.append(f1)
    return P


def _sets(P: _Problem, barrier, reasons: list) -> None:
    sysraw, n = barrier["system"], P.space.n
    sets = dct(barrier["sets"], "barrier.sets", ("domain", "initial", "unsafe"))
    raw_unsafe = lst(sysraw["unsafe"], "barrier.system.unsafe")
    ex_unsafe = lst(sets["unsafe"], "barrier.sets.unsafe", len(raw_unsafe))
    P.regions = {}
    for key, raw, ex in ([("domain", sysraw["domain"], sets["domain"]), ("initial", sysraw["initial"], sets["initial"])]
                         + [(f"unsafe[{i}]", r, e) for i, (r, e) in enumerate(zip(raw_unsafe, ex_unsafe))]):
        exact = parse_region(ex, n, True, f"barrier.sets.{key}")
        reasons += contains_reasons(parse_region(raw, n, False, f"barrier.system.{key}"), exact, f"set {key}")
        P.regions[key] = exact
    P.domain = constraints(P.space, P.regions["domain"], P.state_syms, P.syms, "domain")
    P.initial = constraints(P.space, P.regions["initial"], P.state_syms, P.syms, "initial")
    P.pieces = []
    for i in range(len(ex_unsafe)):
        P.pieces += unsafe_pieces(P.space, P.regions[f"unsafe[{i}]"], P.state_syms, P.syms, f"unsafe[{i}]")
    kind, data = P.regions["domain"]
    bbox = list(data) if kind == "box" else [(c - data[1], c + data[1]) for c in data[0]] if kind == "ball" else None
    lie_ineqs = list(P.domain[0])
    for i in range(len(ex_unsafe)):
        kind, data = P.regions[f"unsafe[{i}]"]
        if kind == "outside_box":
            lie_ineqs += constraints(P.space, ("box", data), P.state_syms, P.syms, "inner box")[0]
            bbox = list(data) if bbox is None else [(max(a, c), min(b, d)) for (a, b), (c, d) in zip(bbox, data)]
    P.lie = (lie_ineqs, P.domain[1])
    P.bbox = bbox


def _models(P: _Problem, barrier, reasons: list, budget: int) -> None:
    n = P.space.n
    P.F0, P.F1, P.delta0, P.delta1 = [], [], [], []
    for i, model in enumerate(lst(barrier["dynamics_models"], "barrier.dynamics_models", n)):
        what = f"dynamics_models[{i}]"
        model = dct(model, what, ("state", "f0", "f0_remainder", "f1", "f1_remainder", "box"))
        if model["state"] != P.space.names[i]:
            raise Malformed(f"{what}: state {model['state']!r}, expected {P.space.names[i]!r}")
        box = [interval(b, f"{what}.box[{k}]") for k, b in enumerate(lst(model["box"], f"{what}.box", n))]
        if P.bbox is not None and any(a > c or b < d for (a, b), (c, d) in zip(box, P.bbox)):
            reasons.append(f"{what} ({model['state']}): box does not contain the Lie bounding box "
                           + str([[fmt(c), fmt(d)] for c, d in P.bbox]))
        for part, f, F, ends in (("f0", P.f0[i], P.F0, P.delta0), ("f1", P.f1[i], P.F1, P.delta1)):
            terms = P.space.parse_poly(model[part], f"{what}.{part}")
            lo, hi = interval(model[part + "_remainder"], f"{what}.{part}_remainder")
            F.append(P.space.poly(terms))
            ends.append(sorted({lo, hi}))
            d = f - terms_to_expr(terms, P.syms)
            label = f"{what} ({model['state']}): {part} - {part.upper()} in [{fmt(lo)}, {fmt(hi)}]"
            if sympy.expand(d) == 0:
                if not lo <= 0 <= hi:
                    reasons.append(f"{label} fails: the difference is 0")
            elif P.bbox is None:
                reasons.append(f"{label}: not exact, and the Lie region has no bounding box")
            else:
                why = verify_range(d, P.syms, box, lo, hi, budget)
                if why:
                    reasons.append(f"{label} not verified: {why}")


def _claim(P: _Problem, k: int, claim, seen: dict) -> list:
    """Check one claim; returns its failures and records its key in seen."""
    S = P.space
    claim = dct(claim, f"claims[{k}]", ("kind", "margin", "sos", "multipliers", "eq_multipliers"))
    kind, eps = claim["kind"], rat(claim["margin"], f"claims[{k}].margin")
    out = []
    if kind == "initial":
        label, key, (ineqs, eqs), lhs = f"claims[{k}] (initial)", ("initial",), P.initial, P.B - S.const(eps)
        if eps < 0:
            out.append(f"{label}: margin {eps} < 0")
    elif kind == "unsafe":
        i = integer(claim.get("piece"), f"claims[{k}].piece", 0, len(P.pieces) - 1)
        label, key, lhs = f"claims[{k}] (unsafe piece {i})", ("unsafe", i), -P.B - S.const(eps)
        ineqs, eqs = P.pieces[i][0] + P.domain[0], P.pieces[i][1] + P.domain[1]
    elif kind == "lie":
        claim = dct(claim, f"claims[{k}]", ("e", "delta0", "delta1", "lambda"))
        e = rat(claim["e"], f"claims[{k}].e")
        d0 = [rat(v, f"claims[{k}].delta0") for v in lst(claim["delta0"], f"claims[{k}].delta0", S.n)]
        d1 = [rat(v, f"claims[{k}].delta1") for v in lst(claim["delta1"], f"claims[{k}].delta1", S.n)]
        key = ("lie", e, tuple(d0), tuple(d1))
        label = f"claims[{k}] (lie e={e} delta0=[{', '.join(map(str, d0))}] delta1=[{', '.join(map(str, d1))}])"
        lam = S.poly(S.parse_poly(claim["lambda"], f"claims[{k}].lambda"))
        u = P.p + S.const(e)
        L = S.const(Fraction(0))
        for i in range(S.n):
            L += P.dB[i] * (P.F0[i] + S.const(d0[i]) + (P.F1[i] + S.const(d1[i])) * u)
        lhs, (ineqs, eqs) = L - lam * P.B - S.const(eps), P.lie
    else:
        raise Malformed(f"claims[{k}]: unknown kind {kind!r}")
    if kind != "initial" and eps <= 0:
        out.append(f"{label}: margin {eps} <= 0")
    if key in seen:
        out.append(f"{label}: duplicate of claims[{seen[key]}]")
    seen.setdefault(key, k)
    rhs, Q = S.parse_gram(claim["sos"], f"{label} sos")
    grams = [("sos", Q)]
    for j, mult in enumerate(lst(claim["multipliers"], f"{label} multipliers")):
        mult = dct(mult, f"{label} multipliers[{j}]", ("constraint", "gram"))
        c = integer(mult["constraint"], f"{label} multipliers[{j}].constraint", 0, len(ineqs) - 1)
        sigma, Q = S.parse_gram(mult["gram"], f"{label} multipliers[{j}]")
        rhs += sigma * ineqs[c]
        grams.append((f"multipliers[{j}] (constraint {c})", Q))
    for j, mult in enumerate(lst(claim["eq_multipliers"], f"{label} eq_multipliers")):
        mult = dct(mult, f"{label} eq_multipliers[{j}]", ("constraint", "poly"))
        c = integer(mult["constraint"], f"{label} eq_multipliers[{j}].constraint", 0, len(eqs) - 1)
        rhs += S.poly(S.parse_poly(mult["poly"], f"{label} eq_multipliers[{j}].poly")) * eqs[c]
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


def _check_weights(cert, P: _Problem, reasons: list) -> None:
    """Phase 2 (`weights`): not verified by this checker version."""
    reasons.append("weights section present but this checker version cannot verify it")


def _check(cert, system_path, reasons: list, info: dict, budget: int) -> None:
    cert = dct(cert, "certificate", ("format", "schema_version", "barrier"))
    if cert["format"] != "certsym-certificate":
        raise Malformed(f"format is {cert['format']!r}, expected 'certsym-certificate'")
    if type(cert["schema_version"]) is not int or cert["schema_version"] != 1:
        raise Malformed(f"schema_version {cert['schema_version']!r} is not supported (expected 1)")
    barrier = dct(cert["barrier"], "barrier", ("system", "sets", "p", "gamma", "B", "dynamics_models", "claims"))
    if isinstance(barrier["gamma"], str):
        info["gamma"] = barrier["gamma"]
    if isinstance(barrier["system"], dict) and isinstance(barrier["system"].get("name"), str):
        info["system"] = barrier["system"]["name"]
    P = _system(barrier["system"])
    if system_path is not None:
        _check_system_file(barrier["system"], system_path, reasons)
    _sets(P, barrier, reasons)
    S = P.space
    gamma = rat(barrier["gamma"], "barrier.gamma")
    if gamma < 0:
        reasons.append(f"gamma {gamma} < 0")
    P.p = S.poly(S.parse_poly(barrier["p"], "barrier.p"))
    P.B = S.poly(S.parse_poly(barrier["B"], "barrier.B"))
    P.dB = [P.B.derivative(i) for i in range(S.n)]
    _models(P, barrier, reasons, budget)
    seen: dict = {}
    for k, claim in enumerate(lst(barrier["claims"], "barrier.claims")):
        try:
            reasons += _claim(P, k, claim, seen)
        except Malformed as exc:
            reasons.append(str(exc))
    required = {("initial",)} | {("unsafe", i) for i in range(len(P.pieces))}
    for v in itertools.product(sorted({-gamma, gamma}), itertools.product(*P.delta0), itertools.product(*P.delta1)):
        required.add(("lie",) + v)
    missing = [key for key in required if key not in seen]
    for key in sorted(missing, key=str)[:10]:
        reasons.append("missing claim: " + (f"lie e={key[1]} delta0={list(map(str, key[2]))} delta1={list(map(str, key[3]))}"
                                             if key[0] == "lie" else " ".join(map(str, key))))
    if len(missing) > 10:
        reasons.append(f"... and {len(missing) - 10} more missing claims")
    for key, k in seen.items():
        if key not in required:
            reasons.append(f"claims[{k}] is not a required claim (lie vertex outside the required set)")
    if "weights" in cert:
        _check_weights(cert, P, reasons)


def _sha(path: str) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _check_system_file(sysraw, path: str, reasons: list) -> None:
    """The certificate's raw system is the system file (and its weights) byte for byte."""
    sha = sysraw.get("sha256") if isinstance(sysraw.get("sha256"), dict) else {}
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        toml = tomllib.loads(data.decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        reasons.append(f"system file {path}: cannot read ({exc})")
        return
    if hashlib.sha256(data).hexdigest() != sha.get("system"):
        reasons.append(f"system file {path}: sha256 differs from barrier.system.sha256.system")
    weights = toml.get("controller", {}).get("weights") if isinstance(toml.get("controller"), dict) else None
    if not isinstance(weights, str):
        reasons.append(f"system file {path}: no controller.weights")
    else:
        wpath = os.path.join(os.path.dirname(os.path.abspath(path)), weights)
        try:
            if _sha(wpath) != sha.get("weights"):
                reasons.append(f"weights file {wpath}: sha256 differs from barrier.system.sha256.weights")
        except OSError as exc:
            reasons.append(f"weights file {wpath}: cannot read ({exc})")
    for key in ("name", "title", "states", "control", "dynamics", "domain", "initial", "unsafe"):
        if toml.get(key) != sysraw.get(key):
            reasons.append(f"system file {path}: {key!r} differs from barrier.system")


def check_certificate(cert: dict, system_path: str | None = None, budget: int = BOX_BUDGET) -> dict:
    """Check a parsed certificate; never raises. Returns verdict, system, gamma, reasons."""
    reasons: list = []
    info = {"system": "?", "gamma": "?"}
    try:
        _check(cert, system_path, reasons, info, budget)
    except Malformed as exc:
        reasons.append(str(exc))
    except Exception as exc:  # a malformed certificate must never crash the checker
        reasons.append(f"malformed certificate ({type(exc).__name__}: {exc})")
    return {"verdict": "REJECT" if reasons else "ACCEPT", "system": info["system"],
            "gamma": info["gamma"], "reasons": reasons}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m certsym.checker", description="Check a certsym certificate.")
    ap.add_argument("file")
    ap.add_argument("--system", metavar="TOML", help="the system file the certificate must be about")
    ap.add_argument("--json", action="store_true", help="print the verdict as JSON")
    args = ap.parse_args(argv)
    try:
        with open(args.file, encoding="utf-8") as fh:
            cert = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:
        result = {"verdict": "REJECT", "system": "?", "gamma": "?", "reasons": [f"cannot read {args.file}: {exc}"]}
    else:
        result = check_certificate(cert, args.system)
    if args.json:
        print(json.dumps(result, indent=2))
    elif result["verdict"] == "ACCEPT":
        print(f"ACCEPT {result['system']} gamma={result['gamma']}")
    else:
        print(f"REJECT {result['system']}")
        for r in result["reasons"]:
            print(f"  {r}")
    return 0 if result["verdict"] == "ACCEPT" else 1


if __name__ == "__main__":
    sys.exit(main())
