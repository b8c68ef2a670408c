"""Readers of the certificate's values (docs/CERTIFICATE.md, "Encodings", "`barrier.system`"):
rationals as strings, integers, lists, objects, intervals, exponents, POLY, GRAM, and expression
strings: ASCII text whose Python syntax tree (after ^ -> **, as sympy reads it) uses only
numbers, names, + - * / **, unary +-, sin cos tan exp sqrt, checked against the limits
(limits.py: length, depth, exponents evaluated exactly, the size of the expansion estimated)
and then built into a sympy expression node by node (decimals exact; no eval). Malformed if not."""

import ast
import math
import re
from fractions import Fraction

import sympy

from .limits import (MAX_COEFF_BITS, MAX_EXPANDED_BITS, MAX_EXPANDED_TERMS, MAX_EXPONENT, MAX_EXPONENT_BITS,
                     MAX_EXPR_CHARS, MAX_EXPR_DEPTH, MAX_GRAM, MAX_LITERAL_CHARS, MAX_LITERAL_EXP, MAX_POLY_DEGREE,
                     MAX_POLY_TERMS, MAX_ROOT_BITS, Malformed, at_most, bits, comb_capped, log2_ceil)

RATIONAL = re.compile(r"[+-]?[0-9]+(/[0-9]+)?")
NUMBER = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE]([+-]?[0-9]+))?")


def shown(s) -> str:
    """A string from a file as printed: printable ASCII as is, anything else escaped like
    Python's unicode_escape (no control character or terminal escape sequence is printed)."""
    return "".join(c if " " <= c <= "~" else c.encode("unicode_escape").decode("ascii") if c != "\x7f"
                   else "\\x7f" for c in str(s))


def lg(q: Fraction) -> int:
    """An upper bound of log2 |numerator| + log2 denominator (0 for +-1)."""
    return (abs(q.numerator) - 1).bit_length() + (q.denominator - 1).bit_length() if q else 0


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
    m = tuple(integer(e, what, 0, MAX_EXPONENT) for e in lst(v, what, n))
    at_most(sum(m), MAX_POLY_DEGREE, f"{what}: total degree")
    return m


def poly(v, n: int, what: str) -> dict:
    """POLY -> {exponents: Fraction} (repeated exponent vectors summed)."""
    terms: dict = {}
    at_most(len(lst(v, what)), MAX_POLY_TERMS, f"{what}: terms")
    for k, t in enumerate(v):
        e, c = lst(t, f"{what} term {k}", 2)
        m = exponents(e, n, f"{what} term {k} exponents")
        terms[m] = terms.get(m, 0) + rat(c, f"{what} term {k} coefficient")
    return terms


def gram(v, n: int, what: str) -> tuple[dict, list]:
    """GRAM -> (the terms of z^T Q z, Q as a list of lists of Fraction)."""
    v = dct(v, what, ("basis", "matrix"))
    at_most(len(lst(v["basis"], f"{what} basis")), MAX_GRAM, f"{what}: Gram matrix size")
    basis = [exponents(e, n, f"{what} basis[{i}]") for i, e in enumerate(v["basis"])]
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
OPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
       ast.Div: lambda a, b: a / b}


def _depth(tree) -> int:
    """Nesting depth of a syntax tree (iteratively: the tree may be deep)."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > MAX_EXPR_DEPTH:
            break
        stack += [(c, d + 1) for c in ast.iter_child_nodes(node)]
    return deepest


class _Builder:
    """One expression: each node checked against the whitelist and built into sympy, with an
    estimate (terms, degree, coefficient bits) of its expansion; `terms` sums the estimates of
    every node (what expanding the expression and its parts may create)."""

    def __init__(self, text: str, tree, symbols: dict, what: str):
        self.text, self.symbols, self.what, self.terms = text, symbols, what, 0

    def fail(self, why: str):
        raise Malformed(f"{self.what}: {why}")

    def literal(self, node) -> Fraction:
        text = ast.get_source_segment(self.text, node) or ""
        m = NUMBER.fullmatch(text)
        if type(node.value) not in (int, float) or m is None:
            self.fail(f"unsupported number {shown(text)}")
        if len(text) > MAX_LITERAL_CHARS or (m.group(1) and abs(int(m.group(1))) > MAX_LITERAL_EXP):
            self.fail(f"number {shown(text[:40])} is over the checker's limits")
        return Fraction(text)

    def exponent(self, node) -> Fraction:
        """The exact value of an exponent (numbers, + - * / **, unary +-), every intermediate
        value of at most MAX_EXPONENT_BITS bits."""
        if isinstance(node, ast.Constant):
            v = self.literal(node)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            v = self.exponent(node.operand) * (-1 if isinstance(node.op, ast.USub) else 1)
        elif isinstance(node, ast.BinOp) and type(node.op) in OPS:
            a, b = self.exponent(node.left), self.exponent(node.right)
            if isinstance(node.op, ast.Div) and b == 0:
                self.fail("division by zero in an exponent")
            v = OPS[type(node.op)](a, b)
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            a, b = self.exponent(node.left), self.exponent(node.right)
            if b.denominator != 1 or (a == 0 and b < 0):
                self.fail(f"exponent {shown(ast.get_source_segment(self.text, node))[:40]} is not rational")
            if bits(a) * abs(b.numerator) > 4 * MAX_EXPONENT_BITS:
                self.fail(f"exponent {shown(ast.get_source_segment(self.text, node))[:40]} too large")
            v = a ** b.numerator
        elif isinstance(node, ast.Name):
            self.fail(f"exponents must be numbers, got {shown(node.id)!r}")
        else:
            self.fail("exponents must be numbers")
        if bits(v) > MAX_EXPONENT_BITS:
            self.fail(f"exponent {shown(ast.get_source_segment(self.text, node))[:40]} too large")
        return v

    def build(self, node):
        """(sympy expression, (terms, degree, coefficient bits) of its expansion)."""
        if isinstance(node, ast.Constant):
            q = self.literal(node)
            out = sympy.Rational(q.numerator, q.denominator), (1, 0, lg(q))
        elif isinstance(node, ast.Name):
            if node.id == "pi":
                out = sympy.pi, (1, 1, 0)
            elif node.id in self.symbols:
                out = self.symbols[node.id], (1, 1, 0)
            else:
                self.fail(f"unknown name {shown(node.id)!r}")
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            e, est = self.build(node.operand)
            out = (-e if isinstance(node.op, ast.USub) else e), est
        elif isinstance(node, ast.BinOp) and type(node.op) in OPS:
            (a, (ta, da, ba)), (b, (tb, db, bb)) = self.build(node.left), self.build(node.right)
            if isinstance(node.op, (ast.Add, ast.Sub)):
                est = (ta + tb, max(da, db), max(ba, bb) + 1)
            elif isinstance(node.op, ast.Mult):
                est = (ta * tb, da + db, ba + bb + log2_ceil(min(ta, tb)))
            elif b.is_Rational:
                est = (ta, da, ba + bb)
            else:                    # a / b: b's expansion is a factor of its own
                est = (ta, da + 1, ba)
            out = OPS[type(node.op)](a, b), est
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            q = self.exponent(node.right)
            if abs(q) > MAX_EXPONENT:
                self.fail(f"exponent {q} too large")
            a, (ta, da, ba) = self.build(node.left)
            k = abs(q.numerator) // q.denominator       # the integer part of |q|
            terms = 1 if ta == 1 else comb_capped(ta + k - 1, k, MAX_EXPANDED_TERMS)
            est = (terms, da * k, ba * k + k * log2_ceil(ta))
            self.count(est)
            if q.denominator != 1 and a.is_Rational and bits(Fraction(int(a.p), int(a.q))) > MAX_ROOT_BITS:
                self.fail(f"the root of a number of over {MAX_ROOT_BITS} bits")
            if q < 0:                          # 1 / (the expanded power): a factor of its own
                est = (1, 1, 0)
            elif q.denominator != 1:           # the expanded a^k times a root of a
                est = (terms, da * k + 1, est[2])
            out = a ** sympy.Rational(q.numerator, q.denominator), est
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FUNCS
              and len(node.args) == 1 and not node.keywords):
            a, _ = self.build(node.args[0])
            if node.func.id == "sqrt" and a.is_Rational and bits(Fraction(int(a.p), int(a.q))) > MAX_ROOT_BITS:
                self.fail(f"the root of a number of over {MAX_ROOT_BITS} bits")
            out = FUNCS[node.func.id](a), (1, 1, 0)   # a factor of its own
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id not in FUNCS:
            self.fail(f"unknown name {shown(node.func.id)!r}")
        else:
            self.fail(f"unsupported syntax {shown(ast.dump(node)[:60])}")
        self.count(out[1])
        return out

    def count(self, est) -> None:
        terms, degree, b = est
        self.terms += terms
        if self.terms > MAX_EXPANDED_TERMS or degree > MAX_EXPONENT or b > MAX_COEFF_BITS \
                or terms * b > MAX_EXPANDED_BITS:
            self.fail(f"expression too large when expanded (over the checker's limits of {MAX_EXPANDED_TERMS} "
                      f"terms, degree {MAX_EXPONENT}, {MAX_COEFF_BITS}-bit coefficients)")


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
    """Parse an expression string over the given symbols (name -> sympy.Symbol): sympy's
    reading of it (^ is **, right-associative; decimals exact), built from the checked tree."""
    if not isinstance(s, str):
        raise Malformed(f"{what}: expected an expression string, got {s!r:.80}")
    at_most(len(s), MAX_EXPR_CHARS, f"{what}: characters of the expression")
    if not s.isascii():  # Python's parser would NFKC-normalise identifiers: a fullwidth x is x
        raise Malformed(f"{what}: non-ASCII character in {shown(s)[:80]!r}")
    text = s.strip().replace("^", "**")  # sympy's convert_xor, at the token level
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        raise Malformed(f"{what}: cannot parse {shown(s)[:80]!r}") from None
    at_most(_depth(tree), MAX_EXPR_DEPTH, f"{what}: nesting depth of the expression")
    e, _ = _Builder(text, tree.body, symbols, what).build(tree.body)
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
