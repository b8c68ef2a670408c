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
7. `weights` (phase 2), when present: the network is well formed (shapes fit the states, exact
   rationals, std >= 0) and `bayes_index` lists exactly its entries with std > 0, in order;
   with `--system FILE`, the NPZ the file names holds exactly these means and stds (every
   float as its exact binary value; a missing dP is 0, a 0-d dP applies to every entry). Every
   weight box has one bound pair per Bayesian weight, lo <= hi, and with a radius r >= 0
   exactly mean -+ r*std; the boxes have pairwise disjoint interiors. Every box's cover is a
   binary tree (preorder, splits strictly inside) whose root contains the Lie bounding box,
   and each leaf's reason holds in outward-rounded interval arithmetic (mpmath, 53 bits):
   B > 0, B < 0, a Lie-region inequality < 0, or the condition of the target (`cond`:
   lower(A + Bb*U) > 0; `tube`: U - p inside [-gamma, gamma]) with U the interval forward
   pass over the leaf and the weight box; B and `cond` also by mean-value forms at the
   leaf's midpoint (docs/CERTIFICATE.md). The claimed mass does not exceed the lower end of
   sum_boxes prod_k (erf(z_hi) - erf(z_lo)) / 2 computed in arb.

Usage: python -m certsym.checker FILE [--system TOML] [--json]   (exit 0 ACCEPT, 1 REJECT)
"""

from __future__ import annotations

import argparse
import ast
import collections
import functools
import hashlib
import itertools
import json
import keyword
import math
import operator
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
from mpmath.libmp import libmpi

BOX_BUDGET = 200_000  # boxes one remainder claim may use before it is rejected
BFS_BOXES = 4096  # of which the first are taken breadth first
MAX_EXPONENT = 10_000  # largest exponent accepted in a POLY, a GRAM basis or an expression
FUNCS = {"sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "exp": sympy.exp, "sqrt": sympy.sqrt}
IV_FUNCS = {sympy.sin: iv.sin, sympy.cos: iv.cos, sympy.tan: iv.tan, sympy.exp: iv.exp}
REGION_KINDS = ("box", "ball", "outside_box", "polys")
RESERVED = set(FUNCS) | {"pi", "Integer", "Rational", "Float", "Symbol", "Function", "Lambda"}  # sympify's own


class Malformed(Exception):
    """A part of the certificate that cannot be read; the message is the reason."""


# ----------------------------------------------------------------------------- plain values

_RAT = re.compile(r"[+-]?[0-9]+(/[0-9]+)?")


def rat(v, what: str) -> Fraction:
    """An exact rational written as a string: "3", "-3/8" (no floats, no decimals)."""
    if not isinstance(v, str) or not _RAT.fullmatch(v):
        raise Malformed(f"{what}: expected a rational string like \"-3/8\", got {v!r:.80}")
    try:
        return Fraction(v)
    except (ZeroDivisionError, ValueError) as exc:
        raise Malformed(f"{what}: bad rational {v!r} ({exc})") from None


def integer(v, what: str, lo: int = 0, hi: float = math.inf) -> int:
    if type(v) is not int or not lo <= v <= hi:
        raise Malformed(f"{what}: expected an integer in [{lo}, {hi}], got {v!r:.80}")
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


# ----------------------------------------------------------------------------- expressions

def _check_ast(node, names: set, what: str, exponent: bool = False) -> None:
    """Allow only numbers, known names, + - * / ** (^), unary +-, and calls of FUNCS."""
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        if exponent and abs(node.value) > MAX_EXPONENT:
            raise Malformed(f"{what}: exponent {node.value} too large")
    elif isinstance(node, ast.Name):
        if exponent:
            raise Malformed(f"{what}: exponents must be numbers, got {node.id!r}")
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


def Q_(q: Fraction):
    return sympy.Rational(q.numerator, q.denominator)


def terms_to_expr(terms: dict, syms: list):
    return sympy.Add(*[Q_(c) * sympy.Mul(*[s**k for s, k in zip(syms, m)]) for m, c in terms.items()])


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
        op = operator.add if isinstance(e, sympy.Add) else operator.mul
        fs = [iv_compile(a, index) for a in e.args]
        return lambda X: functools.reduce(op, (f(X) for f in fs[1:]), fs[0](X))
    if isinstance(e, sympy.Pow) and e.exp.is_Rational and e.exp.q in (1, 2):
        b, k = iv_compile(e.base, index), int(e.exp.p)
        return (lambda X: b(X) ** k) if e.exp.q == 1 else (lambda X: iv.sqrt(b(X)) ** k)
    raise Malformed(f"cannot evaluate {e} in interval arithmetic")


def _ends(x) -> list:
    """The exact end points of an interval as Fractions, None for +-inf and nan."""
    return [None if t in (libmp.finf, libmp.fninf, libmp.fnan) else Fraction(*libmp.to_rational(t)) for t in x._mpi_]


def _inside(x, lo: Fraction, hi: Fraction) -> bool:
    a, b = _ends(x)
    return a is not None and b is not None and lo <= a and b <= hi


def _outside(x, lo: Fraction, hi: Fraction) -> bool:
    a, b = _ends(x)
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
            a, b = _ends(x)
            if a is not None and a > 0:
                return 1
            if b is not None and b < 0:
                return -1
        return None
    finally:
        iv.prec = old


def verify_range(e, syms: list, box, lo: Fraction, hi: Fraction, budget: int = BOX_BUDGET) -> str | None:
    """Prove lo <= e(x) <= hi for all x in box (rational bounds); None if proven, else why not.

    Bisection of the widest coordinate e depends on, breadth first for the first BFS_BOXES
    boxes (to meet counterexamples early), then depth first (to reach thin boxes). A box is done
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
            end = lambda q, j: mpmath.mp.make_mpf(_iv_rat(q)._mpi_[j])  # noqa: E731  (outward)
            queue = collections.deque([[(end(a, 0), end(b, 1)) for a, b in box]])
            count = 0
            while queue:
                count += 1
                if count > budget:
                    return f"not proven within {budget} boxes"
                B = queue.popleft() if count <= BFS_BOXES else queue.pop()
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
                queue.append(B[:k] + [(a, m)] + B[k + 1:])
                queue.append(B[:k] + [(m, b)] + B[k + 1:])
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
    """The n states: sympy symbols, and exact polynomials in them as python-flint fmpq_mpoly."""

    def __init__(self, names: list):
        self.names, self.n = names, len(names)
        self.syms = [sympy.Symbol(s) for s in names]
        self.by_name = dict(zip(names, self.syms))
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
        """GRAM -> (polynomial z^T Q z, Q as a list of lists of Fraction)."""
        v = dct(v, what, ("basis", "matrix"))
        basis = [self.exps(e, f"{what} basis[{i}]") for i, e in enumerate(lst(v["basis"], f"{what} basis"))]
        m = len(basis)
        Q = [[rat(s, f"{what} matrix[{i}][{j}]") for j, s in enumerate(lst(row, f"{what} matrix[{i}]", m))]
             for i, row in enumerate(lst(v["matrix"], f"{what} matrix", m))]
        acc: dict = {}
        for i in range(m):
            for j in range(i, m):
                if Q[i][j]:
                    key = tuple(a + b for a, b in zip(basis[i], basis[j]))
                    acc[key] = acc.get(key, 0) + (Q[i][j] if i == j else 2 * Q[i][j])
        return self.poly(acc), Q

    def monomial(self, m: tuple) -> str:
        return "*".join(n if k == 1 else f"{n}^{k}" for n, k in zip(self.names, m) if k) or "1"


# ----------------------------------------------------------------------------- regions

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
            if ek == "box":  # the box may only grow
                need(rlo - Q_(elo), (0, 1), f"exact lo {elo} <= raw lo {rlo} (coordinate {i})")
                need(Q_(ehi) - rhi, (0, 1), f"exact hi {ehi} >= raw hi {rhi} (coordinate {i})")
                if elo > ehi:
                    out.append(f"{what}: empty exact box in coordinate {i}")
            else:  # the open inner box may only shrink
                need(Q_(elo) - rlo, (0, 1), f"exact lo {elo} >= raw lo {rlo} (coordinate {i})")
                need(rhi - Q_(ehi), (0, 1), f"exact hi {ehi} <= raw hi {rhi} (coordinate {i})")
                if not elo < ehi:
                    out.append(f"{what}: exact inner box needs lo < hi in coordinate {i}")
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


def constraints(S: Space, region, what: str):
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


# ----------------------------------------------------------------------------- the check

class Problem:
    """Everything the claims are checked against, derived here from the certificate."""


def _system(sysraw) -> Problem:
    """Parse barrier.system: names, and f0 = f|u=0, f1 = df/du of every dynamics (affine in u)."""
    P = Problem()
    sysraw = dct(sysraw, "barrier.system", ("name", "states", "control", "dynamics", "domain", "initial", "unsafe"))
    if not isinstance(sysraw["name"], str):
        raise Malformed(f"barrier.system.name: expected a string, got {sysraw['name']!r:.80}")
    states, control = lst(sysraw["states"], "barrier.system.states"), sysraw["control"]
    for s in states + [control]:
        if not isinstance(s, str) or not s.isidentifier() or keyword.iskeyword(s) or s in RESERVED:
            raise Malformed(f"barrier.system: bad variable name {s!r:.80}")
    if len(set(states + [control])) != len(states) + 1 or not states:
        raise Malformed("barrier.system: states and control must be distinct, with at least one state")
    P.S = S = Space(states)
    u = sympy.Symbol(control)
    dyn = dct(sysraw["dynamics"], "barrier.system.dynamics", states)
    if set(dyn) != set(states):
        raise Malformed("barrier.system.dynamics: keys must be exactly the states")
    P.f0, P.f1 = [], []
    for s in states:
        f = parse_expr(dyn[s], dict(S.by_name, **{control: u}), f"dynamics of {s}")
        f0, f1 = f.subs(u, 0), sympy.diff(f, u).subs(u, 0)
        _check_tree(f0, set(S.syms), f"dynamics of {s} at {control}=0")
        _check_tree(f1, set(S.syms), f"d/d{control} of the dynamics of {s}")
        if sympy.expand(f - f0 - f1 * u) != 0:
            raise Malformed(f"dynamics of {s} is not affine in {control}: {f}")
        P.f0.append(f0)
        P.f1.append(f1)
    return P


def _sets(P: Problem, barrier, reasons: list) -> None:
    """Exact regions contain the raw ones; constraint lists, unsafe pieces, Lie region and box."""
    S, sysraw = P.S, barrier["system"]
    sets = dct(barrier["sets"], "barrier.sets", ("domain", "initial", "unsafe"))
    raw_unsafe = lst(sysraw["unsafe"], "barrier.system.unsafe")
    pairs = [("domain", sysraw["domain"], sets["domain"]), ("initial", sysraw["initial"], sets["initial"])]
    pairs += [(f"unsafe[{i}]", r, e) for i, (r, e) in
              enumerate(zip(raw_unsafe, lst(sets["unsafe"], "barrier.sets.unsafe", len(raw_unsafe))))]
    R = {}
    for key, raw, ex in pairs:
        R[key] = parse_region(ex, S.n, True, f"barrier.sets.{key}")
        reasons += contains_reasons(parse_region(raw, S.n, False, f"barrier.system.{key}"), R[key], f"set {key}")
    P.domain = constraints(S, R["domain"], "domain")
    P.initial = constraints(S, R["initial"], "initial")
    unsafe = [R[f"unsafe[{i}]"] for i in range(len(raw_unsafe))]
    P.pieces = [pc for i, reg in enumerate(unsafe) for pc in unsafe_pieces(S, reg, f"unsafe[{i}]")]
    kind, data = R["domain"]
    box = data if kind == "box" else [(c - data[1], c + data[1]) for c in data[0]] if kind == "ball" else None
    lie = list(P.domain[0])
    for kind, data in unsafe:
        if kind == "outside_box":
            lie += constraints(S, ("box", data), "inner box")[0]
            box = data if box is None else [(max(a, c), min(b, d)) for (a, b), (c, d) in zip(box, data)]
    P.lie, P.bbox = (lie, P.domain[1]), box


def _models(P: Problem, barrier, reasons: list, budget: int) -> None:
    """Parse F0, F1 and verify the remainder claims of every dynamics model."""
    S = P.S
    P.F0, P.F1, P.delta0, P.delta1 = [], [], [], []
    for i, model in enumerate(lst(barrier["dynamics_models"], "barrier.dynamics_models", S.n)):
        what = f"dynamics_models[{i}]"
        model = dct(model, what, ("state", "f0", "f0_remainder", "f1", "f1_remainder", "box"))
        if model["state"] != S.names[i]:
            raise Malformed(f"{what}: state {model['state']!r:.80}, expected {S.names[i]!r}")
        what += f" ({S.names[i]})"
        box = [interval(b, f"{what}.box[{k}]") for k, b in enumerate(lst(model["box"], f"{what}.box", S.n))]
        if P.bbox is not None and any(a > c or b < d for (a, b), (c, d) in zip(box, P.bbox)):
            reasons.append(f"{what}: box does not contain the Lie bounding box {[[str(c), str(d)] for c, d in P.bbox]}")
        for part, f, F, ends in (("f0", P.f0[i], P.F0, P.delta0), ("f1", P.f1[i], P.F1, P.delta1)):
            terms = S.parse_poly(model[part], f"{what}.{part}")
            lo, hi = interval(model[part + "_remainder"], f"{what}.{part}_remainder")
            F.append(S.poly(terms))
            ends.append(sorted({lo, hi}))
            d = f - terms_to_expr(terms, S.syms)
            label = f"{what}: {part} - {part.upper()} in [{lo}, {hi}]"
            if sympy.expand(d) == 0:
                if not lo <= 0 <= hi:
                    reasons.append(f"{label} fails: the difference is 0")
            elif P.bbox is None:
                reasons.append(f"{label}: not exact, and the Lie region has no bounding box")
            elif why := verify_range(d, S.syms, box, lo, hi, budget):
                reasons.append(f"{label} not verified: {why}")


def _claim(P: Problem, k: int, claim, seen: dict) -> list:
    """Check one claim (margin, Gram matrices, identity); records its key in seen."""
    S, out = P.S, []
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
        d0, d1 = ([rat(v, f"claims[{k}].{f}") for v in lst(claim[f], f"claims[{k}].{f}", S.n)]
                  for f in ("delta0", "delta1"))
        key = ("lie", e, tuple(d0), tuple(d1))
        label = f"claims[{k}] ({_vertex(key)})"
        lam = S.poly(S.parse_poly(claim["lambda"], f"{label} lambda"))
        u = P.p + S.const(e)
        L = sum((P.dB[i] * (P.F0[i] + S.const(d0[i]) + (P.F1[i] + S.const(d1[i])) * u) for i in range(S.n)), S.const(0))
        lhs, (ineqs, eqs) = L - lam * P.B - S.const(eps), P.lie
    else:
        raise Malformed(f"claims[{k}]: unknown kind {kind!r:.80}")
    if eps < 0 or (eps == 0 and kind != "initial"):
        out.append(f"{label}: margin {eps} " + ("< 0" if kind == "initial" else "<= 0"))
    if key in seen:
        out.append(f"{label}: duplicate of claims[{seen[key]}]")
    seen.setdefault(key, k)
    rhs, Q = S.parse_gram(claim["sos"], f"{label} sos")
    grams = [("sos", Q)]
    for j, mult in enumerate(lst(claim["multipliers"], f"{label} multipliers")):
        w = f"{label} multipliers[{j}]"
        mult = dct(mult, w, ("constraint", "gram"))
        c = integer(mult["constraint"], f"{w}.constraint", 0, len(ineqs) - 1)
        sigma, Q = S.parse_gram(mult["gram"], w)
        rhs += sigma * ineqs[c]
        grams.append((f"multipliers[{j}] (constraint {c})", Q))
    for j, mult in enumerate(lst(claim["eq_multipliers"], f"{label} eq_multipliers")):
        w = f"{label} eq_multipliers[{j}]"
        mult = dct(mult, w, ("constraint", "poly"))
        c = integer(mult["constraint"], f"{w}.constraint", 0, len(eqs) - 1)
        rhs += S.poly(S.parse_poly(mult["poly"], f"{w}.poly")) * eqs[c]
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


def _vertex(key) -> str:
    _, e, d0, d1 = key
    return f"lie e={e} delta0=[{', '.join(map(str, d0))}] delta1=[{', '.join(map(str, d1))}]"


def _coverage(P: Problem, gamma: Fraction, seen: dict, reasons: list) -> None:
    """Exactly the required claims: initial, one per unsafe piece, one per Lie vertex."""
    required = {("initial",)} | {("unsafe", i) for i in range(len(P.pieces))}
    if gamma is not None:        # level_set "sos": one Lie claim per vertex
        required |= {("lie",) + v for v in itertools.product(
            sorted({-gamma, gamma}), itertools.product(*P.delta0), itertools.product(*P.delta1))}
    missing = sorted((key for key in required if key not in seen), key=str)
    for key in missing[:10]:
        reasons.append("missing claim: " + (" ".join(map(str, key)) if key[0] != "lie" else _vertex(key)))
    if len(missing) > 10:
        reasons.append(f"... and {len(missing) - 10} more missing claims")
    for key, k in seen.items():
        if key not in required:
            reasons.append(f"claims[{k}] is not a required claim (lie vertex outside the required set)")


# ----------------------------------------------------------------------------- phase 2: weights
#
# Leaf boxes are evaluated with mpmath's interval arithmetic on raw endpoint pairs (the
# functions mpmath.iv uses internally: mpi_add, mpi_mul, mpi_pow_int), at IV_PREC bits and
# outward rounded; every rational is enclosed by rounding its two ends down and up. Working
# on raw pairs skips the object overhead of iv.mpf, which matters at ~50,000 leaves.

PARAMS = ("W_0", "b_0", "W_1", "b_1")
NPZ_KEYS = {"mW", "mb"} | {"m" + p for p in PARAMS} | {"d" + p for p in PARAMS}
IV_PREC = 53
LEAF_FAILURES = 20  # failing leaves reported per weight box before its cover check stops
MASS_PREC = 128  # arb working precision of the mass bound
_ZERO = (libmp.fzero, libmp.fzero)
_iadd, _isub, _imul, _ipow = libmpi.mpi_add, libmpi.mpi_sub, libmpi.mpi_mul, libmpi.mpi_pow_int
_REASON = re.compile(r"B>0|B<0|cond|tube|out:(0|[1-9][0-9]*)")


def rat_interval(q: Fraction) -> tuple:
    """The raw mpmath interval [round_down(q), round_up(q)] (IV_PREC bits): it contains q."""
    p, d = q.numerator, q.denominator
    return (libmp.from_rational(p, d, IV_PREC, libmp.round_floor),
            libmp.from_rational(p, d, IV_PREC, libmp.round_ceiling))


def span_interval(a: Fraction, b: Fraction) -> tuple:
    """The raw mpmath interval [round_down(a), round_up(b)]: it contains [a, b]."""
    return rat_interval(a)[0], rat_interval(b)[1]


def _frac(x) -> Fraction:
    """The exact value of a finite raw mpf."""
    return Fraction(*libmp.to_rational(x))


def _midpoint(x: tuple):
    """A point of the interval x = (a, b): (a + b) / 2 rounded to nearest lies in [a, b]."""
    return libmp.mpf_shift(libmp.mpf_add(x[0], x[1], IV_PREC + 1, libmp.round_nearest), -1)


def _relu(z: tuple) -> tuple:
    a, b = z
    return (a if libmp.mpf_sign(a) >= 0 else libmp.fzero, b if libmp.mpf_sign(b) >= 0 else libmp.fzero)


class Powers:
    """The power ranges X_i^k one leaf test needs, each computed once per leaf (mpi_pow_int:
    exact range of the power, even powers >= 0)."""

    def __init__(self):
        self.pairs: list = []
        self.slot: dict = {}

    def index(self, i: int, k: int) -> int:
        if (i, k) not in self.slot:
            self.slot[(i, k)] = len(self.pairs)
            self.pairs.append((i, k))
        return self.slot[(i, k)]

    def compute(self, X: list) -> list:
        return [X[i] if k == 1 else _ipow(X[i], k, IV_PREC) for i, k in self.pairs]


def iv_poly(poly, powers: Powers) -> list:
    """Compile an exact fmpq_mpoly into [(coefficient interval, power slots)], terms sorted by
    exponent vector (the order of the certificate's POLY lists), zero coefficients dropped."""
    terms = sorted((tuple(int(e) for e in m), Fraction(int(c.p), int(c.q))) for m, c in poly.to_dict().items())
    return [(rat_interval(c), tuple(powers.index(i, k) for i, k in enumerate(m) if k)) for m, c in terms if c]


def iv_eval(terms: list, pw: list) -> tuple:
    """Natural interval extension: 0 + sum over terms of ((c * X_i1^k1) * X_i2^k2) * ..."""
    acc = _ZERO
    for c, slots in terms:
        t = c
        for s in slots:
            t = _imul(t, pw[s], IV_PREC)
        acc = _iadd(acc, t, IV_PREC)
    return acc


class Network:
    """The certificate's network: exact parameters (flat, row-major) and the Bayesian index."""


def _matrix(v, what: str, rows: int | None, cols: int | None) -> list:
    v = lst(v, what, rows)
    if not v:
        raise Malformed(f"{what}: expected at least one row")
    cols = len(lst(v[0], f"{what}[0]")) if cols is None else cols
    if cols < 1:
        raise Malformed(f"{what}: expected at least one column")
    return [[rat(s, f"{what}[{i}][{j}]") for j, s in enumerate(lst(row, f"{what}[{i}]", cols))]
            for i, row in enumerate(v)]


def _vector(v, what: str, n: int | None) -> list:
    v = lst(v, what, n)
    if not v:
        raise Malformed(f"{what}: expected at least one entry")
    return [rat(s, f"{what}[{i}]") for i, s in enumerate(v)]


def parse_network(v, n: int) -> Network:
    """weights.network: shapes consistent with the n states, rational entries, std >= 0."""
    v = dct(v, "weights.network", ("fixed_layer", "mean", "std"))
    N = Network()
    N.fixed = None
    if v["fixed_layer"] is not None:
        fl = dct(v["fixed_layer"], "weights.network.fixed_layer", ("W", "b"))
        W = _matrix(fl["W"], "weights.network.fixed_layer.W", n, None)
        N.fixed = (W, _vector(fl["b"], "weights.network.fixed_layer.b", len(W[0])))
    n_in = n if N.fixed is None else len(N.fixed[1])
    N.mean, N.std, N.shape = {}, {}, {}
    for part in ("mean", "std"):
        d = dct(v[part], f"weights.network.{part}", PARAMS)
        w = f"weights.network.{part}"
        W0 = _matrix(d["W_0"], f"{w}.W_0", n_in, N.shape["W_0"][1] if "W_0" in N.shape else None)
        H = len(W0[0])
        arrays = {"W_0": W0, "b_0": [_vector(d["b_0"], f"{w}.b_0", H)],
                  "W_1": _matrix(d["W_1"], f"{w}.W_1", H, 1), "b_1": [_vector(d["b_1"], f"{w}.b_1", 1)]}
        N.shape.update({"W_0": (n_in, H), "b_0": (H,), "W_1": (H, 1), "b_1": (1,)})
        getattr(N, part).update({p: [q for row in a for q in row] for p, a in arrays.items()})
    N.n_in, N.H = n_in, N.shape["W_0"][1]
    for p in PARAMS:
        if any(s < 0 for s in N.std[p]):
            raise Malformed(f"weights.network.std.{p}: negative standard deviation")
    N.bayes = [(p, k) for p in PARAMS for k, s in enumerate(N.std[p]) if s > 0]
    return N


def _check_npz(N: Network, path: str, reasons: list) -> None:
    """The NPZ file holds exactly the certificate's network (each float as its exact value)."""
    what = f"weights file {path}"
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw = {k: np.asarray(npz[k]) for k in npz.files}
    except Exception as exc:  # noqa: BLE001  (numpy raises many kinds on a bad file)
        reasons.append(f"{what}: cannot read as NPZ ({type(exc).__name__}: {exc})")
        return
    if set(raw) - NPZ_KEYS:
        reasons.append(f"{what}: unexpected keys {sorted(set(raw) - NPZ_KEYS)}")
        return

    def exact(key):
        a = raw[key]
        if a.dtype.kind not in "fiu" or (a.dtype.kind == "f" and a.dtype.itemsize > 8):
            raise Malformed(f"{what}: key {key!r} has dtype {a.dtype}")
        try:
            return a.shape, [Fraction(x) for x in a.ravel().tolist()]  # floats convert exactly
        except (ValueError, OverflowError):
            raise Malformed(f"{what}: key {key!r} holds NaN or infinite values") from None

    try:
        if ("mW" in raw or "mb" in raw) != (N.fixed is not None):
            file_has, cert_has = ("absent", "present") if N.fixed is not None else ("present", "absent")
            reasons.append(f"{what}: the fixed layer (mW, mb) is {file_has} in the file but {cert_has} in the certificate")
        elif N.fixed is not None:
            for key, want, vals in (("mW", (len(N.fixed[0]), N.n_in), [q for row in N.fixed[0] for q in row]),
                                    ("mb", (N.n_in,), N.fixed[1])):
                if key not in raw:
                    reasons.append(f"{what}: key {key!r} missing")
                    continue
                shape, got = exact(key)
                if shape != want or got != vals:
                    reasons.append(f"{what}: {key} differs from weights.network.fixed_layer")
        for p in PARAMS:
            if "m" + p not in raw:
                reasons.append(f"{what}: key 'm{p}' missing")
                continue
            shape, got = exact("m" + p)
            if shape != N.shape[p] or got != N.mean[p]:
                reasons.append(f"{what}: m{p} differs from weights.network.mean.{p}")
            if "d" + p not in raw:
                shape, sd = N.shape[p], [Fraction(0)] * len(N.std[p])
            else:
                shape, sd = exact("d" + p)
                if shape == ():  # a scalar std applies to every entry
                    shape, sd = N.shape[p], sd * len(N.std[p])
            if shape != N.shape[p] or sd != N.std[p]:
                reasons.append(f"{what}: d{p} differs from weights.network.std.{p}")
    except Malformed as exc:
        reasons.append(str(exc))


def iv_network(N: Network, lo: list, hi: list) -> dict:
    """Interval parameters of one weight box: [lo_k, hi_k] for Bayesian weight k, else the mean."""
    out = {p: [rat_interval(q) for q in N.mean[p]] for p in PARAMS}
    for (p, f), a, b in zip(N.bayes, lo, hi):
        out[p][f] = span_interval(a, b)
    if N.fixed is not None:
        out["mW"] = [[rat_interval(q) for q in row] for row in N.fixed[0]]
        out["mb"] = [rat_interval(q) for q in N.fixed[1]]
    return out


def iv_preactivations(N: Network, Wiv: dict, X: list) -> tuple:
    """(z0, z1): the pre-activations mb + x mW of the fixed layer (None without one) and
    b0_j + sum_i h0_i W0_ij of the hidden layer, h0 = relu(z0) or x."""
    if N.fixed is not None:
        mW, z0 = Wiv["mW"], []
        for k, z in enumerate(Wiv["mb"]):
            for i, x in enumerate(X):
                z = _iadd(z, _imul(x, mW[i][k], IV_PREC), IV_PREC)
            z0.append(z)
        h0 = [_relu(z) for z in z0]
    else:
        z0, h0 = None, X
    W0, b0 = Wiv["W_0"], Wiv["b_0"]
    H = len(b0)
    z1 = []
    for j in range(H):
        z = b0[j]
        for i, h in enumerate(h0):
            z = _iadd(z, _imul(h, W0[i * H + j], IV_PREC), IV_PREC)
        z1.append(z)
    return z0, z1


def iv_forward(N: Network, Wiv: dict, X: list, pre=None) -> tuple:
    """U = b1 + sum_j h1_j W1_j, h1 = relu(b0_j + sum_i h0_i W0_ij), h0 = relu(mb + x mW) or x."""
    _, z1 = pre or iv_preactivations(N, Wiv, X)
    U = Wiv["b_1"][0]
    for z, w1 in zip(z1, Wiv["W_1"]):
        h = _relu(z)
        if h != _ZERO:  # adding the product 0 would give U again
            U = _iadd(U, _imul(h, w1, IV_PREC), IV_PREC)
    return U


def _drelu(z: tuple) -> tuple:
    """The range of relu' over z (Clarke's gradient where z contains 0): 1, 0 or [0, 1]."""
    one, zero = libmp.fone, libmp.fzero
    if libmp.mpf_sign(z[0]) > 0:
        return (one, one)
    return (zero, zero) if libmp.mpf_sign(z[1]) < 0 else (zero, one)


def iv_jacobian(N: Network, Wiv: dict, X: list, pre=None) -> list:
    """Intervals containing d pi_w(x) / d x_k for all x in X, w in the box (the chain rule
    through both layers with relu' ranges), k = 1..n."""
    n = len(X)
    z0, z1 = pre or iv_preactivations(N, Wiv, X)
    W0, W1 = Wiv["W_0"], Wiv["W_1"]
    H = len(z1)
    if z0 is not None:           # d h0_q / d x_k = relu'(z0_q) mW_kq
        dh0 = [[_imul(_drelu(z), Wiv["mW"][k][q], IV_PREC) for k in range(n)] for q, z in enumerate(z0)]
    J = [_ZERO] * n
    for j, z in enumerate(z1):
        r = _drelu(z)
        if r == _ZERO:
            continue
        gain = _imul(r, W1[j], IV_PREC)
        for k in range(n):
            if z0 is None:       # d h0_i / d x_k is 1 for i = k, else 0
                t = W0[k * H + j]
            else:
                t = _ZERO
                for q in range(len(z0)):
                    t = _iadd(t, _imul(dh0[q][k], W0[q * H + j], IV_PREC), IV_PREC)
            J[k] = _iadd(J[k], _imul(gain, t, IV_PREC), IV_PREC)
    return J


class LeafTests:
    """The discharge test of every REASON, compiled once: leaf(X) -> None if it holds, else why."""

    def __init__(self, P: Problem, N: Network, target: str):
        self.N, self.target, self.gamma = N, target, P.gamma
        n = P.S.n
        self.pB = Powers()
        self.B = iv_poly(P.B, self.pB)
        self.pD = Powers()  # the gradient of B, for the mean-value form of B
        self.dB = [iv_poly(d, self.pD) for d in P.dB]
        self.lie = []
        for g in P.lie[0]:
            pw = Powers()
            self.lie.append((pw, iv_poly(g, pw)))
        self.pc = Powers()  # cond: dB, F0, F1; tube: p
        if target == "state-wise":
            self.parts = [(iv_poly(P.dB[i], self.pc), iv_poly(P.F0[i], self.pc), iv_poly(P.F1[i], self.pc),
                           span_interval(P.delta0[i][0], P.delta0[i][-1]),
                           span_interval(P.delta1[i][0], P.delta1[i][-1])) for i in range(n)]
            # the mean-value form of the condition: second derivatives of B, first of F0, F1
            self.second = [[(iv_poly(P.dB[i].derivative(k), self.pc), iv_poly(P.F0[i].derivative(k), self.pc),
                             iv_poly(P.F1[i].derivative(k), self.pc)) for i in range(n)] for k in range(n)]
        else:
            self.p = iv_poly(P.p, self.pc)

    def affine(self, pw: list) -> tuple:
        """A = sum_i D_i (F0_i + R0_i), Bb = sum_i D_i (F1_i + R1_i), and the parts."""
        A = Bb = _ZERO
        D, F0s, F1s = [], [], []
        for dB, F0, F1, R0, R1 in self.parts:
            D.append(iv_eval(dB, pw))
            F0s.append(_iadd(iv_eval(F0, pw), R0, IV_PREC))
            F1s.append(_iadd(iv_eval(F1, pw), R1, IV_PREC))
            A = _iadd(A, _imul(D[-1], F0s[-1], IV_PREC), IV_PREC)
            Bb = _iadd(Bb, _imul(D[-1], F1s[-1], IV_PREC), IV_PREC)
        return A, Bb, D, F0s, F1s

    def cond_mean_value(self, X, Wiv, pw, Bb, D, F0s, F1s, U, pre):
        """Lower end of g(c) + sum_k G_k (X_k - c_k), g = A + Bb*pi for each fixed remainder
        value and weight, c the midpoint: G_k = dA_k + dBb_k*U + Bb*J_k with
        dA_k = sum_i (d2B/dx_i dx_k (F0_i + R0_i) + D_i dF0_i/dx_k), dBb_k likewise (F1, R1),
        J_k the interval derivative of the network (iv_jacobian)."""
        C = [(m, m) for m in (_midpoint(x) for x in X)]
        Ac, Bc, _, _, _ = self.affine(self.pc.compute(C))
        g = _iadd(Ac, _imul(Bc, iv_forward(self.N, Wiv, C), IV_PREC), IV_PREC)
        J = iv_jacobian(self.N, Wiv, X, pre)
        hessian = {}             # d2B/dx_i dx_k = d2B/dx_k dx_i: each evaluated once
        for k, row in enumerate(self.second):
            dA = dBb = _ZERO
            for i, (ddB, dF0, dF1) in enumerate(row):
                if (i, k) not in hessian:
                    hessian[(i, k)] = hessian[(k, i)] = iv_eval(ddB, pw)
                H = hessian[(i, k)]
                dA = _iadd(dA, _iadd(_imul(H, F0s[i], IV_PREC), _imul(D[i], iv_eval(dF0, pw), IV_PREC),
                                     IV_PREC), IV_PREC)
                dBb = _iadd(dBb, _iadd(_imul(H, F1s[i], IV_PREC), _imul(D[i], iv_eval(dF1, pw), IV_PREC),
                                       IV_PREC), IV_PREC)
            G = _iadd(_iadd(dA, _imul(dBb, U, IV_PREC), IV_PREC), _imul(Bb, J[k], IV_PREC), IV_PREC)
            g = _iadd(g, _imul(G, _isub(X[k], C[k], IV_PREC), IV_PREC), IV_PREC)
        return g[0]

    def B_range(self, X: list) -> tuple:
        """B(X), natural extension intersected with the mean-value form at the midpoint c:
        B(c) + sum_k dB/dx_k(X) (X_k - c_k) (c a float point of X, as the point interval)."""
        lo, hi = iv_eval(self.B, self.pB.compute(X))
        C = [(m, m) for m in (_midpoint(x) for x in X)]
        mv = iv_eval(self.B, self.pB.compute(C))
        D = self.pD.compute(X)
        for k, d in enumerate(self.dB):
            mv = _iadd(mv, _imul(iv_eval(d, D), _isub(X[k], C[k], IV_PREC), IV_PREC), IV_PREC)
        return (lo if libmp.mpf_ge(lo, mv[0]) else mv[0]), (hi if libmp.mpf_le(hi, mv[1]) else mv[1])

    def check(self, reason: str, X: list, Wiv) -> str | None:
        if reason in ("B>0", "B<0"):
            lo, hi = self.B_range(X)
            if reason == "B>0":
                return None if libmp.mpf_sign(lo) > 0 else f"lower(B(X)) = {libmp.to_str(lo, 8)} is not > 0"
            return None if libmp.mpf_sign(hi) < 0 else f"upper(B(X)) = {libmp.to_str(hi, 8)} is not < 0"
        if reason.startswith("out:"):
            j = int(reason[4:])
            pw, g = self.lie[j]
            hi = iv_eval(g, pw.compute(X))[1]
            return None if libmp.mpf_sign(hi) < 0 else f"upper(g_{j}(X)) = {libmp.to_str(hi, 8)} is not < 0"
        pw = self.pc.compute(X)
        pre = iv_preactivations(self.N, Wiv, X)
        U = iv_forward(self.N, Wiv, X, pre)
        if reason == "cond":
            A, Bb, D, F0s, F1s = self.affine(pw)
            lo = _iadd(A, _imul(Bb, U, IV_PREC), IV_PREC)[0]
            if libmp.mpf_sign(lo) > 0:
                return None
            mv = self.cond_mean_value(X, Wiv, pw, Bb, D, F0s, F1s, U, pre)
            if libmp.mpf_sign(mv) > 0:
                return None
            return (f"lower(A + Bb*U) = {libmp.to_str(lo, 8)} and its mean-value form "
                    f"{libmp.to_str(mv, 8)} are not > 0")
        lo, hi = _isub(U, iv_eval(self.p, pw), IV_PREC)
        if -self.gamma <= _frac(lo) and _frac(hi) <= self.gamma:
            return None
        return f"U - p(X) in [{libmp.to_str(lo, 8)}, {libmp.to_str(hi, 8)}] is not inside [-gamma, gamma]"


def parse_cover(v, bbox, n: int, n_lie: int, target: str, what: str) -> list:
    """COVER -> the leaves [(box, reason)], box a tuple of (lo, hi, raw lo down, raw hi up)."""
    v = dct(v, what, ("root", "nodes"))
    root = [interval(b, f"{what}.root[{i}]") for i, b in enumerate(lst(v["root"], f"{what}.root", n))]
    for i, ((a, b), (c, d)) in enumerate(zip(root, bbox)):
        if a > c or b < d:
            raise Malformed(f"{what}.root does not contain the Lie bounding box in coordinate {i} "
                            f"([{a}, {b}] vs [{c}, {d}])")
    nodes = lst(v["nodes"], f"{what}.nodes")
    stack = [tuple((a, b) + span_interval(a, b) for a, b in root)]
    leaves = []
    ok_reasons = {"B>0", "B<0", "cond" if target == "state-wise" else "tube"}
    for k, node in enumerate(nodes):
        w = f"{what}.nodes[{k}]"
        if not stack:
            raise Malformed(f"{w}: the tree is already complete ({len(nodes) - k} nodes too many)")
        box = stack.pop()
        if not isinstance(node, list) or not node or node[0] not in ("s", "l"):
            raise Malformed(f"{w}: expected [\"s\", dim, \"at\"] or [\"l\", reason], got {node!r:.80}")
        if node[0] == "s":
            _, d, at = lst(node, w, 3)
            d = integer(d, f"{w} dimension", 0, n - 1)
            at = rat(at, f"{w} split point")
            a, b, ra, rb = box[d]
            if not a < at < b:
                raise Malformed(f"{w}: split point {at} not inside ({a}, {b}) in coordinate {d}")
            ia = rat_interval(at)
            stack.append(box[:d] + ((at, b, ia[0], rb),) + box[d + 1:])  # right, taken second
            stack.append(box[:d] + ((a, at, ra, ia[1]),) + box[d + 1:])
        else:
            _, reason = lst(node, w, 2)
            if not isinstance(reason, str) or not _REASON.fullmatch(reason):
                raise Malformed(f"{w}: unknown reason {reason!r:.80}")
            if reason.startswith("out:") and int(reason[4:]) >= n_lie:
                raise Malformed(f"{w}: {reason}: the Lie region has {n_lie} inequalities")
            if not reason.startswith("out:") and reason not in ok_reasons:
                raise Malformed(f"{w}: reason {reason!r} is not allowed with target {target!r}")
            leaves.append((box, reason))
    if stack:
        raise Malformed(f"{what}.nodes: the tree is incomplete ({len(stack)} subtrees missing)")
    return leaves


def _box_text(box) -> str:
    return "[" + ", ".join(f"[{float(a):.6g}, {float(b):.6g}]" for a, b, _, _ in box) + "]"


def mass_lower(N: Network, boxes: list):
    """Lower endpoint (a Fraction) of sum_boxes prod_k (erf(z_hi) - erf(z_lo)) / 2 in arb,
    z = (bound - mu_k) / (sigma_k sqrt 2), each (bound - mu_k) / sigma_k an exact fmpq."""
    mu = [N.mean[p][f] for p, f in N.bayes]
    sd = [N.std[p][f] for p, f in N.bayes]
    old = flint.ctx.prec
    flint.ctx.prec = MASS_PREC
    try:
        sqrt2 = flint.arb(2).sqrt()

        def z(q, m, s):  # (q - m) / (s sqrt 2), the quotient (q - m) / s exact
            t = (q - m) / s
            return flint.arb(flint.fmpq(t.numerator, t.denominator)) / sqrt2

        total = flint.arb(0)
        for lo, hi in boxes:
            prod = flint.arb(1)
            for a, b, m, s in zip(lo, hi, mu, sd):
                prod *= (z(b, m, s).erf() - z(a, m, s).erf()) / 2
            total += prod
        man, exp = total.lower().man_exp()
        return Fraction(int(man)) * Fraction(2) ** int(exp)
    finally:
        flint.ctx.prec = old


def _decimal_down(q: Fraction, sig: int = 20) -> str:
    """max(q, 0) rounded down to sig significant digits, as a decimal string."""
    if q <= 0:
        return "0"
    e = math.floor(math.log10(q.numerator) - math.log10(q.denominator))
    while Fraction(10) ** e > q:
        e -= 1
    while Fraction(10) ** (e + 1) <= q:
        e += 1
    shift = sig - 1 - e  # decimal places kept
    k = math.floor(q * Fraction(10) ** shift)
    if shift <= 0:
        return str(k * 10**-shift)
    if e >= -4:
        d = str(k).rjust(shift + 1, "0")
        return (d[:-shift] + "." + d[-shift:]).rstrip("0").rstrip(".")
    d = str(k)
    return (d[0] + "." + d[1:]).rstrip("0").rstrip(".") + f"e{e}"


def _check_weights(cert, P: Problem, reasons: list, info: dict, npz_path: str | None = None) -> None:
    """Phase 2: network (and NPZ), weight boxes, one cover per box, the Gaussian mass."""
    w = dct(cert["weights"], "weights", ("target", "network", "bayes_index", "boxes", "mass_lower_bound"))
    boxes = lst(w["boxes"], "weights.boxes")
    if boxes and isinstance(boxes[0], dict) and isinstance(boxes[0].get("radius"), str):
        info["box_radius"] = boxes[0]["radius"]
    elif boxes and isinstance(boxes[0], dict) and isinstance(boxes[0].get("inner_radius"), str):
        info["box_radius"] = boxes[0]["inner_radius"]
    target = w["target"]
    if target not in ("state-wise", "tube"):
        raise Malformed(f"weights.target: expected 'state-wise' or 'tube', got {target!r:.80}")
    N = parse_network(w["network"], P.S.n)
    index = lst(w["bayes_index"], "weights.bayes_index")
    for k, e in enumerate(index):
        e = lst(e, f"weights.bayes_index[{k}]", 2)
        if e[0] not in PARAMS or type(e[1]) is not int:
            raise Malformed(f"weights.bayes_index[{k}]: expected [parameter name, flat index], got {e!r:.80}")
    if [tuple(e) for e in index] != N.bayes:
        raise Malformed(f"weights.bayes_index: must list the {len(N.bayes)} entries with std > 0 "
                        "(W_0 row-major, b_0, W_1, b_1), in order")
    if npz_path is not None:
        _check_npz(N, npz_path, reasons)
    K = len(N.bayes)
    mu = [N.mean[p][f] for p, f in N.bayes]
    sd = [N.std[p][f] for p, f in N.bayes]
    if not boxes:
        raise Malformed("weights.boxes: expected at least one box")
    claim = rat(w["mass_lower_bound"], "weights.mass_lower_bound")
    if claim < 0:
        raise Malformed(f"weights.mass_lower_bound {claim} < 0")
    if P.bbox is None:
        raise Malformed("weights: the cover needs the Lie bounding box, and this domain has none")
    tests = LeafTests(P, N, target)
    parsed = []
    for b, box in enumerate(boxes):
        wb = f"weights.boxes[{b}]"
        box = dct(box, wb, ("lo", "hi", "cover"))
        lo = [rat(s, f"{wb}.lo[{k}]") for k, s in enumerate(lst(box["lo"], f"{wb}.lo", K))]
        hi = [rat(s, f"{wb}.hi[{k}]") for k, s in enumerate(lst(box["hi"], f"{wb}.hi", K))]
        bad = [k for k in range(K) if lo[k] > hi[k]]
        if bad:
            raise Malformed(f"{wb}: empty in Bayesian weight {bad[0]} (lo > hi)")
        if "radius" in box:
            r = rat(box["radius"], f"{wb}.radius")
            if r < 0:
                raise Malformed(f"{wb}.radius {r} < 0")
            bad = [k for k in range(K) if lo[k] != mu[k] - r * sd[k] or hi[k] != mu[k] + r * sd[k]]
            if bad:
                reasons.append(f"{wb}: lo, hi differ from mean -+ {r}*std at Bayesian weight {bad[0]}"
                               + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
        if "inner_radius" in box:      # a shaped box that contains S = mean +- r*std
            r = rat(box["inner_radius"], f"{wb}.inner_radius")
            if r < 0:
                raise Malformed(f"{wb}.inner_radius {r} < 0")
            bad = [k for k in range(K) if lo[k] > mu[k] - r * sd[k] or hi[k] < mu[k] + r * sd[k]]
            if bad:
                reasons.append(f"{wb}: does not contain mean -+ {r}*std at Bayesian weight {bad[0]}")
        parsed.append((lo, hi))
        leaves = parse_cover(box["cover"], P.bbox, P.S.n, len(P.lie[0]), target, f"{wb}.cover")
        Wiv = iv_network(N, lo, hi)
        failed = 0
        # the cheap reasons (one polynomial) first, then those with the network's forward pass
        order = sorted(range(len(leaves)), key=lambda k: leaves[k][1] in ("cond", "tube"))
        for done, k in enumerate(order, 1):
            X, reason = leaves[k]
            why = tests.check(reason, [(c[2], c[3]) for c in X], Wiv)
            if why is not None:
                failed += 1
                reasons.append(f"{wb}.cover: leaf {k} ({reason!r}) on {_box_text(X)} fails: {why}")
                if failed == LEAF_FAILURES:
                    reasons.append(f"{wb}.cover: stopped after {failed} failing leaves "
                                   f"({len(leaves) - done} leaves not checked)")
                    break
    for a, b in itertools.combinations(range(len(parsed)), 2):
        (la, ha), (lb, hb) = parsed[a], parsed[b]
        if not any(ha[k] <= lb[k] or hb[k] <= la[k] for k in range(K)):
            reasons.append(f"weights.boxes[{a}] and weights.boxes[{b}] overlap (their interiors intersect)")
    bound = mass_lower(N, parsed)
    info["mass_recomputed"] = _decimal_down(bound)
    if claim > 0 and claim > bound:
        reasons.append(f"weights.mass_lower_bound {claim} exceeds the recomputed lower bound "
                       f"{_decimal_down(bound)}")
    info["mass_claim"] = w["mass_lower_bound"]


def _check(cert, system_path, reasons: list, info: dict, budget: int) -> None:
    cert = dct(cert, "certificate", ("format", "schema_version", "barrier"))
    if cert["format"] != "certsym-certificate":
        raise Malformed(f"format is {cert['format']!r:.80}, expected 'certsym-certificate'")
    if type(cert["schema_version"]) is not int or cert["schema_version"] not in (1, 2):
        raise Malformed(f"schema_version {cert['schema_version']!r:.80} is not supported (expected 1 or 2)")
    barrier = dct(cert["barrier"], "barrier", ("system", "sets", "p", "gamma", "B", "dynamics_models", "claims"))
    # level_set "sos": phase-1 Lie claims for p +- gamma; "cover" (schema 2): no Lie claims,
    # the state-wise cover of the weights section proves the level-set condition instead
    level_set = barrier.get("level_set", "sos")
    if level_set not in ("sos", "cover") or (level_set == "cover" and cert["schema_version"] < 2):
        raise Malformed(f"barrier.level_set {level_set!r:.80} is not supported")
    if level_set == "cover":
        if barrier["p"] is not None or barrier["gamma"] is not None:
            raise Malformed("barrier.level_set 'cover' has no tube: p and gamma must be null")
        w = cert.get("weights")
        if not isinstance(w, dict) or w.get("target") != "state-wise":
            raise Malformed("barrier.level_set 'cover' needs a weights section with target "
                            "'state-wise' (it proves the level-set condition)")
        info["gamma"] = None
    elif isinstance(barrier["gamma"], str):
        info["gamma"] = barrier["gamma"]
    if isinstance(barrier["system"], dict) and isinstance(barrier["system"].get("name"), str):
        info["system"] = barrier["system"]["name"]
    P = _system(barrier["system"])
    npz_path = None
    if system_path is not None:
        npz_path = _check_system_file(barrier["system"], system_path, reasons)
    _sets(P, barrier, reasons)
    S = P.S
    if level_set == "sos":
        P.gamma = gamma = rat(barrier["gamma"], "barrier.gamma")
        if gamma < 0:
            reasons.append(f"gamma {gamma} < 0")
        P.p = S.poly(S.parse_poly(barrier["p"], "barrier.p"))
    else:
        P.gamma = gamma = None
        P.p = None
    P.B = S.poly(S.parse_poly(barrier["B"], "barrier.B"))
    P.dB = [P.B.derivative(i) for i in range(S.n)]
    _models(P, barrier, reasons, budget)
    seen: dict = {}
    for k, claim in enumerate(lst(barrier["claims"], "barrier.claims")):
        try:
            reasons += _claim(P, k, claim, seen)
        except Malformed as exc:
            reasons.append(str(exc))
    _coverage(P, gamma, seen, reasons)
    if "weights" in cert:
        _check_weights(cert, P, reasons, info, npz_path)


def _check_system_file(sysraw, path: str, reasons: list) -> str | None:
    """The certificate's raw system is the system file, and the hashes match it and its weights.
    Returns the path of the weights NPZ the file names (None if it names none or is unreadable)."""
    sha = sysraw.get("sha256") if isinstance(sysraw.get("sha256"), dict) else {}
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        toml = tomllib.loads(data.decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        reasons.append(f"system file {path}: cannot read ({exc})")
        return None
    if hashlib.sha256(data).hexdigest() != sha.get("system"):
        reasons.append(f"system file {path}: sha256 differs from barrier.system.sha256.system")
    weights = toml["controller"].get("weights") if isinstance(toml.get("controller"), dict) else None
    wpath = None
    if not isinstance(weights, str):
        reasons.append(f"system file {path}: no controller.weights")
    else:
        wpath = os.path.join(os.path.dirname(os.path.abspath(path)), weights)
        try:
            with open(wpath, "rb") as fh:
                if hashlib.sha256(fh.read()).hexdigest() != sha.get("weights"):
                    reasons.append(f"weights file {wpath}: sha256 differs from barrier.system.sha256.weights")
        except OSError as exc:
            reasons.append(f"weights file {wpath}: cannot read ({exc})")
    for key in ("name", "title", "states", "control", "dynamics", "domain", "initial", "unsafe"):
        if toml.get(key) != sysraw.get(key):
            reasons.append(f"system file {path}: {key!r} differs from barrier.system")
    return wpath


def check_certificate(cert: dict, system_path: str | None = None, budget: int = BOX_BUDGET) -> dict:
    """Check a parsed certificate; never raises. Returns verdict, system, gamma, reasons and
    the phase-2 figures: mass_lower_bound (the claimed mass, only on ACCEPT), box_radius (of
    boxes[0]) and mass_recomputed (this checker's lower bound, a decimal rounded down); each
    None when absent."""
    reasons: list = []
    info = {"system": "?", "gamma": "?", "box_radius": None, "mass_recomputed": None, "mass_claim": None}
    try:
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
    ap = argparse.ArgumentParser(prog="python -m certsym.checker", description="Check a certsym certificate.")
    ap.add_argument("file")
    ap.add_argument("--system", metavar="TOML", help="the system file the certificate must be about")
    ap.add_argument("--json", action="store_true", help="print the verdict as JSON")
    args = ap.parse_args(argv)
    try:
        with open(args.file, encoding="utf-8") as fh:
            cert = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:
        result = {"verdict": "REJECT", "system": "?", "gamma": "?", "reasons": [f"cannot read {args.file}: {exc}"],
                  "mass_lower_bound": None, "box_radius": None, "mass_recomputed": None}
    else:
        result = check_certificate(cert, args.system)
    if args.json:
        print(json.dumps(result, indent=2))
    elif result["verdict"] == "ACCEPT":
        extra = "" if result["mass_lower_bound"] is None else f" mass>={result['mass_lower_bound']}"
        extra += "" if result["box_radius"] is None else f" r={result['box_radius']}"
        tube = f"gamma={result['gamma']}" if result["gamma"] is not None else "level-set=cover"
        print(f"ACCEPT {result['system']} {tube}{extra}")
    else:
        print(f"REJECT {result['system']}")
        for r in result["reasons"]:
            print(f"  {r}")
    return 0 if result["verdict"] == "ACCEPT" else 1


if __name__ == "__main__":
    sys.exit(main())
