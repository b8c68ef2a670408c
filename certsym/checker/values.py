"""Readers of the certificate's values (docs/CERTIFICATE.md, "Encodings", "`barrier.system`"):
rationals as strings, integers, lists, objects, intervals, exponents, POLY, GRAM, and expression
strings: checked as a Python AST against a whitelist (numbers, names, + - * / ** ^, unary +-,
sin cos tan exp sqrt), parsed by sympy (decimals exact) and checked again. Malformed if not."""

import ast
import math
import re
from fractions import Fraction

import sympy

MAX_EXPONENT = 10_000  # largest exponent accepted in a POLY, a GRAM basis or an expression
RATIONAL = re.compile(r"[+-]?[0-9]+(/[0-9]+)?")


class Malformed(Exception):
    """A part of the certificate that cannot be read; the message is the reason."""


def rat(v, what: str) -> Fraction:
    """An exact rational written as a string: "3", "-3/8" (no floats, no decimals)."""
    if not isinstance(v, str) or not RATIONAL.fullmatch(v):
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


def box(v, n: int, what: str) -> list:  # n intervals
    return [interval(b, f"{what}[{i}]") for i, b in enumerate(lst(v, what, n))]


def exponents(v, n: int, what: str) -> tuple:
    return tuple(integer(e, what, 0, MAX_EXPONENT) for e in lst(v, what, n))


def poly(v, n: int, what: str) -> dict:
    """POLY -> {exponents: Fraction} (repeated exponent vectors summed)."""
    terms: dict = {}
    for k, t in enumerate(lst(v, what)):
        e, c = lst(t, f"{what} term {k}", 2)
        m = exponents(e, n, f"{what} term {k} exponents")
        terms[m] = terms.get(m, 0) + rat(c, f"{what} term {k} coefficient")
    return terms


def gram(v, n: int, what: str) -> tuple[dict, list]:
    """GRAM -> (the terms of z^T Q z, Q as a list of lists of Fraction)."""
    v = dct(v, what, ("basis", "matrix"))
    basis = [exponents(e, n, f"{what} basis[{i}]") for i, e in enumerate(lst(v["basis"], f"{what} basis"))]
    m = len(basis)
    Q = [[rat(s, f"{what} matrix[{i}][{j}]") for j, s in enumerate(lst(row, f"{what} matrix[{i}]", m))]
         for i, row in enumerate(lst(v["matrix"], f"{what} matrix", m))]
    terms: dict = {}
    for i in range(m):
        for j in range(i, m):
            if Q[i][j]:
                key = tuple(a + b for a, b in zip(basis[i], basis[j]))
                terms[key] = terms.get(key, 0) + (Q[i][j] if i == j else 2 * Q[i][j])
    return terms, Q


# ----------------------------------------------------------------------------- expressions

FUNCS = {"sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "exp": sympy.exp, "sqrt": sympy.sqrt}
FUNCTION_CLASSES = (sympy.sin, sympy.cos, sympy.tan, sympy.exp)  # sqrt parses to a Pow
RESERVED = set(FUNCS) | {"pi", "Integer", "Rational", "Float", "Symbol", "Function", "Lambda"}  # sympify's own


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


def check_tree(e, allowed: set, what: str) -> None:
    """The parsed expression uses only allowed symbols, rationals, pi, E and the FUNCS."""
    if e.is_Symbol:
        if e not in allowed:
            raise Malformed(f"{what}: unknown symbol {e}")
    elif e.is_Rational or e in (sympy.pi, sympy.E):
        pass
    elif isinstance(e, (sympy.Add, sympy.Mul, sympy.Pow)) or type(e) in FUNCTION_CLASSES:
        for a in e.args:
            check_tree(a, allowed, what)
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
    check_tree(e, set(symbols.values()), what)
    return e


def poly_terms(e, syms: list, what: str) -> dict:
    """{exponents: Fraction} of a polynomial with rational coefficients, or Malformed."""
    try:
        P = sympy.Poly(e, *syms)
        if not (P.domain.is_ZZ or P.domain.is_QQ):
            raise ValueError
    except Exception:
        raise Malformed(f"{what}: {e} is not a polynomial with rational coefficients") from None
    return {m: Fraction(int(c.p), int(c.q)) for m, c in P.terms() if c != 0}


def Q_(q: Fraction):
    return sympy.Rational(q.numerator, q.denominator)


def terms_to_expr(terms: dict, syms: list):
    return sympy.Add(*[Q_(c) * sympy.Mul(*[s**k for s, k in zip(syms, m)]) for m, c in terms.items()])
