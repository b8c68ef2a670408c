"""Tests of the trusted checker with hand-made certificates (every identity worked out by hand).

1-D toy: dx/dt = -x + u (or -x + u + sin(x)/10), B = 1 - x^2, p = -x, gamma = 1/2.
2-D toy: dx/dt = -x, dy/dt = -y + u, B = 1 - x^2 - y^2, p = 0, gamma = 1/4 (ball, polys, equality).
"""

import copy
import hashlib
import json
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest
import sympy

from certsym.checker import check_certificate, is_psd, main
from conftest import json_paths
from certsym.checker.values import parse_expr
from certsym.checker.models import verify_range
from certsym.checker.problem import read_system
from certsym.checker.sets import contains_reasons, parse_region

ROOT = Path(__file__).resolve().parents[1]


def gram(basis, matrix):
    return {"basis": basis, "matrix": [[str(Fraction(q)) for q in row] for row in matrix]}


def one(c):  # a constant 1-D Gram
    return gram([[0]], [[c]])


TOY_TOML = """name = "toy"
title = "Toy"
states = ["x"]
control = "u"

[dynamics]
x = "{dyn}"

[domain]
box = [["-2", "2"]]

[initial]
box = [["-0.5", "0.5"]]

[[unsafe]]
box = [["1.5", "2"]]

[[unsafe]]
outside_box = [["-1.5", "1.5"]]

[controller]
weights = "toy.npz"
"""


def toy_cert(sin=False):
    """1-D: F0 = a*x with remainder [-r, r]; Lie vertices e = +-1/2, delta0 = +-r."""
    a, r = (Fraction(-9, 10), Fraction(3, 25)) if sin else (Fraction(-1), Fraction(1, 100))
    lie = []
    for e in (Fraction(-1, 2), Fraction(1, 2)):
        for d0 in (-r, r):
            c = d0 + e  # L - lambda*B - 1 = -2a x^2 - 2c x + 1 with lambda = -2
            lie.append({"kind": "lie", "e": str(e), "delta0": [str(d0)], "delta1": ["0"],
                        "lambda": [[[0], "-2"]], "margin": "1",
                        "sos": gram([[0], [1]], [[1, -c], [-c, -2 * a]]),
                        "multipliers": [], "eq_multipliers": []})
    system = {
        "name": "toy", "title": "Toy", "states": ["x"], "control": "u",
        "dynamics": {"x": "-x + u + sin(x)/10" if sin else "-x + u"},
        "domain": {"box": [["-2", "2"]]},
        "initial": {"box": [["-0.5", "0.5"]]},
        "unsafe": [{"box": [["1.5", "2"]]}, {"outside_box": [["-1.5", "1.5"]]}],
        "sha256": {"system": "0" * 64, "weights": "0" * 64},
    }
    return {
        "format": "certsym-certificate", "schema_version": 1,
        "barrier": {
            "system": system,
            "sets": {"domain": {"box": [["-2", "2"]]}, "initial": {"box": [["-1/2", "1/2"]]},
                     "unsafe": [{"box": [["3/2", "2"]]}, {"outside_box": [["-3/2", "3/2"]]}]},
            "p": [[[1], "-1"]], "gamma": "1/2", "B": [[[0], "1"], [[2], "-1"]],
            "dynamics_models": [{"state": "x", "f0": [[[1], str(a)]], "f0_remainder": [str(-r), str(r)],
                                 "f1": [[[0], "1"]], "f1_remainder": ["0", "0"], "box": [["-2", "2"]]}],
            "claims": [
                # B - 1/2 = 1/4 + 1 * (1/4 - x^2)
                {"kind": "initial", "margin": "1/2", "sos": one("1/4"),
                 "multipliers": [{"constraint": 0, "gram": one(1)}], "eq_multipliers": []},
                # -B - 1/4 = (7/4 - 7/2 x + 2 x^2) + 1 * (x - 3/2)(2 - x)
                {"kind": "unsafe", "piece": 0, "margin": "1/4",
                 "sos": gram([[0], [1]], [["7/4", "-7/4"], ["-7/4", 2]]),
                 "multipliers": [{"constraint": 0, "gram": one(1)}], "eq_multipliers": []},
                # -B - 1/2 = (x + 1)^2 + 1/2 + 2 * (-3/2 - x)
                {"kind": "unsafe", "piece": 1, "margin": "1/2",
                 "sos": gram([[0], [1]], [["3/2", 1], [1, 1]]),
                 "multipliers": [{"constraint": 0, "gram": one(2)}], "eq_multipliers": []},
                # -B - 1/2 = (x - 1)^2 + 1/2 + 2 * (x - 3/2)
                {"kind": "unsafe", "piece": 2, "margin": "1/2",
                 "sos": gram([[0], [1]], [["3/2", -1], [-1, 1]]),
                 "multipliers": [{"constraint": 0, "gram": one(2)}], "eq_multipliers": []},
            ] + lie,
        },
        "meta": {"generator": "hand"},
    }


def plane_cert():
    """2-D: ball domain, polys initial set, polys unsafe piece with an equality, ball unsafe."""
    lie = []
    for e in (Fraction(-1, 4), Fraction(1, 4)):
        # L + B - 1/2 = x^2 + y^2 - 2 e y + 1/2
        lie.append({"kind": "lie", "e": str(e), "delta0": ["0", "0"], "delta1": ["0", "0"],
                    "lambda": [[[0, 0], "-1"]], "margin": "1/2",
                    "sos": gram([[0, 0], [1, 0], [0, 1]], [["1/2", 0, -e], [0, 1, 0], [-e, 0, 1]]),
                    "multipliers": [], "eq_multipliers": []})
    system = {
        "name": "plane", "title": "Plane", "states": ["x", "y"], "control": "u",
        "dynamics": {"x": "-x", "y": "-y + u"},
        "domain": {"ball": {"center": ["0", "0"], "radius": "2"}},
        "initial": {"polys": ["x**2 + y**2 <= 0.25"]},
        "unsafe": [{"polys": ["x - 1.5 >= 0", "y == 0"]}, {"ball": {"center": ["-2", "0"], "radius": "0.5"}}],
    }
    box = [["-2", "2"], ["-2", "2"]]
    return {
        "format": "certsym-certificate", "schema_version": 1,
        "barrier": {
            "system": system,
            "sets": {"domain": {"ball": {"center": ["0", "0"], "radius": "2"}},
                     "initial": {"polys": ["x**2 + y**2 <= 0.25"]},
                     "unsafe": [{"polys": ["x - 1.5 >= 0", "y == 0"]},
                                {"ball": {"center": ["-2", "0"], "radius": "1/2"}}]},
            "p": [], "gamma": "1/4", "B": [[[0, 0], "1"], [[2, 0], "-1"], [[0, 2], "-1"]],
            "dynamics_models": [
                {"state": "x", "f0": [[[1, 0], "-1"]], "f0_remainder": ["0", "0"],
                 "f1": [], "f1_remainder": ["0", "0"], "box": box},
                {"state": "y", "f0": [[[0, 1], "-1"]], "f0_remainder": ["0", "0"],
                 "f1": [[[0, 0], "1"]], "f1_remainder": ["0", "0"], "box": box}],
            "claims": [
                # B - 1/2 = 1/4 + 1 * (1/4 - x^2 - y^2)
                {"kind": "initial", "margin": "1/2", "sos": gram([[0, 0]], [["1/4"]]),
                 "multipliers": [{"constraint": 0, "gram": gram([[0, 0]], [[1]])}], "eq_multipliers": []},
                # -B - 1/2 = ((x - 1)^2 + 1/2) + 2 * (x - 3/2) + y * y   (singular Gram)
                {"kind": "unsafe", "piece": 0, "margin": "1/2",
                 "sos": gram([[0, 0], [1, 0], [0, 1]], [["3/2", -1, 0], [-1, 1, 0], [0, 0, 0]]),
                 "multipliers": [{"constraint": 0, "gram": gram([[0, 0]], [[2]])}],
                 "eq_multipliers": [{"constraint": 0, "poly": [[[0, 1], "1"]]}]},
                # -B - 1/2 = (2x^2 + 4x + 2y^2 + 9/4) + 1 * (1/4 - (x + 2)^2 - y^2)
                {"kind": "unsafe", "piece": 1, "margin": "1/2",
                 "sos": gram([[0, 0], [1, 0], [0, 1]], [["9/4", 2, 0], [2, 2, 0], [0, 0, 2]]),
                 "multipliers": [{"constraint": 0, "gram": gram([[0, 0]], [[1]])}], "eq_multipliers": []},
            ] + lie,
        },
    }


def verdict(cert, **kw):
    return check_certificate(cert, **kw)


def accepts(cert, **kw):
    r = verdict(cert, **kw)
    assert r["verdict"] == "ACCEPT", r["reasons"]
    return r


def rejects(cert, *fragments, **kw):
    r = verdict(cert, **kw)
    assert r["verdict"] == "REJECT"
    assert r["reasons"]
    text = "\n".join(r["reasons"])
    for f in fragments:
        assert f in text, text
    return r


def claim(cert, kind, **match):
    for c in cert["barrier"]["claims"]:
        if c["kind"] == kind and all(c.get(k) == v for k, v in match.items()):
            return c
    raise KeyError((kind, match))


# ----------------------------------------------------------------------------- valid ones

def test_valid_certificates_accept():
    r = accepts(toy_cert())
    assert r == {"verdict": "ACCEPT", "system": "toy", "system_verified": False, "gamma": "1/2", "reasons": [],
                 "mass_lower_bound": None, "box_radius": None, "box_kind": None, "mass_recomputed": None}
    accepts(plane_cert())
    accepts(toy_cert(sin=True))


# ----------------------------------------------------------------------------- tampering

def test_tampered_B_rejects():
    c = toy_cert()
    c["barrier"]["B"][0][1] = "2"
    r = rejects(c, "identity fails")
    assert len(r["reasons"]) >= 5  # initial, every unsafe and lie claim


def test_tampered_gram_entry_rejects():
    c = toy_cert()
    claim(c, "initial")["sos"]["matrix"][0][0] = "1/3"
    rejects(c, "claims[0] (initial): identity fails at monomial 1")
    c = plane_cert()
    claim(c, "unsafe", piece=1)["sos"]["matrix"][0][1] = "3"  # no longer symmetric
    rejects(c, "not symmetric")


def test_tampered_p_rejects():
    c = toy_cert()
    c["barrier"]["p"][0][1] = "-2"
    rejects(c, "(lie e=-1/2", "identity fails at monomial x^2")


def test_tampered_gamma_rejects():
    c = toy_cert()
    c["barrier"]["gamma"] = "1/3"
    rejects(c, "missing claim: lie e=-1/3", "not a required claim")
    c["barrier"]["gamma"] = "-1/2"
    rejects(c, "gamma -1/2 < 0")


def test_tampered_remainder_rejects():
    c = toy_cert()
    c["barrier"]["dynamics_models"][0]["f0_remainder"] = ["-1/50", "1/100"]
    rejects(c, "missing claim")
    c = toy_cert()
    c["barrier"]["dynamics_models"][0]["f1_remainder"] = ["1/100", "1/50"]
    rejects(c, "f1 - F1 in [1/100, 1/50] fails")
    c = toy_cert()  # the polynomial model is wrong: -x + u modelled as -x/2
    c["barrier"]["dynamics_models"][0]["f0"] = [[[1], "-1/2"]]
    rejects(c, "f0 - F0 in [-1/100, 1/100] not verified: false at")


def test_tampered_margins_reject():
    c = toy_cert()
    claim(c, "lie")["margin"] = "2"
    rejects(c, "identity fails at monomial 1")
    # margins that make the identity hold but are not allowed
    c = toy_cert()
    u = claim(c, "unsafe", piece=1)  # -B = (x^2 + 2x + 2) + 2 (-3/2 - x)
    u["margin"], u["sos"] = "0", gram([[0], [1]], [[2, 1], [1, 1]])
    rejects(c, "claims[2] (unsafe piece 1): margin 0 <= 0")
    c = toy_cert()
    i = claim(c, "initial")  # B + 1/2 = 5/4 + (1/4 - x^2)
    i["margin"], i["sos"] = "-1/2", one("5/4")
    rejects(c, "margin -1/2 < 0")
    i["margin"], i["sos"] = "0", one("3/4")  # margin 0 is fine for the initial claim
    accepts(c)


def test_deleted_lie_vertex_rejects():
    c = toy_cert()
    claims = c["barrier"]["claims"]
    claims.remove(claim(c, "lie", e="1/2", delta0=["-1/100"]))
    rejects(c, "missing claim: lie e=1/2 delta0=[-1/100] delta1=[0]")
    c = toy_cert()
    c["barrier"]["claims"].remove(claim(c, "unsafe", piece=2))
    rejects(c, "missing claim: unsafe 2")
    c = toy_cert()
    c["barrier"]["claims"].append(copy.deepcopy(claim(c, "initial")))
    rejects(c, "9 claims, but the certificate needs 8")    # more claims than required: none is read
    c["barrier"]["claims"].remove(claim(c, "unsafe", piece=2))
    rejects(c, "duplicate of claims[0]", "missing claim: unsafe 2")


def test_multiplier_index_and_wrong_constraint_reject():
    c = toy_cert()
    claim(c, "initial")["multipliers"][0]["constraint"] = 1
    rejects(c, "constraint")
    c = plane_cert()  # the equality multiplier is required
    claim(c, "unsafe", piece=0)["eq_multipliers"] = []
    rejects(c, "identity fails at monomial y^2")


# ----------------------------------------------------------------------------- PSD

@pytest.mark.parametrize("Q, psd", [
    ([[1, 1], [1, 1]], True), ([[1, 2], [2, 1]], False), ([[0, 0], [0, 1]], True),
    ([[0, 1], [1, 1]], False), ([[0]], True), ([[-1]], False), ([], True),
    ([[2, 1, 0], [1, 2, 1], [0, 1, 2]], True), ([[1, 1, 1], [1, 1, 1], [1, 1, 1]], True),
    ([[1, 1, 0], [1, 1, 1], [0, 1, 1]], False), ([[1, 2], [0, 5]], False),
    ([[Fraction(1, 3), Fraction(1, 6)], [Fraction(1, 6), Fraction(1, 12)]], True),
    ([[Fraction(1, 3), Fraction(1, 6)], [Fraction(1, 6), Fraction(1, 11)]], True), ([[Fraction(1, 3), Fraction(1, 6)], [Fraction(1, 6), Fraction(1, 13)]], False),
    ([[Fraction(1, 3), Fraction(1, 6)], [Fraction(1, 6), Fraction(1, 12) - Fraction(1, 10**30)]], False),
])
def test_is_psd(Q, psd):
    Q = [[Fraction(x) for x in row] for row in Q]
    assert is_psd(Q) is psd


def test_is_psd_larger():
    import random
    rnd = random.Random(5)
    V = [[Fraction(rnd.randint(-9, 9), rnd.randint(1, 9)) for _ in range(6)] for _ in range(30)]
    Q = [[sum(V[i][k] * V[j][k] for k in range(6)) for j in range(30)] for i in range(30)]  # rank 6
    assert is_psd(Q)
    Q[7][7] -= Fraction(1, 10**12)
    assert not is_psd(Q)


def test_psd_singular_gram_in_certificate():
    c = toy_cert()  # B - 3/4 = 0 + (1/4 - x^2): a zero Gram
    i = claim(c, "initial")
    i["margin"], i["sos"] = "3/4", one(0)
    accepts(c)
    i["sos"] = gram([[0], [1]], [[0, 0], [0, 0]])
    accepts(c)
    i["sos"] = gram([[0], [1]], [[0, "1/2"], ["1/2", -1]])  # represents x - x^2 + ... not PSD
    rejects(c, "not positive semidefinite")


# ----------------------------------------------------------------------------- remainders

def test_sin_remainder_true_and_too_small():
    accepts(toy_cert(sin=True))
    c = toy_cert(sin=True)  # |sin(x) - x|/10 reaches 0.109 on [-2, 2]
    c["barrier"]["dynamics_models"][0]["f0_remainder"] = ["-1/10", "1/10"]
    for cl in c["barrier"]["claims"]:
        if cl["kind"] == "lie":
            cl["delta0"] = ["-1/10"] if cl["delta0"][0].startswith("-") else ["1/10"]
            e = Fraction(cl["e"]) + Fraction(cl["delta0"][0])
            cl["sos"] = gram([[0], [1]], [[1, -e], [-e, Fraction(9, 5)]])
    rejects(c, "not verified: false at")
    # the same interval claim but on a smaller box that still covers the Lie box [-3/2, 3/2]
    c["barrier"]["dynamics_models"][0]["box"] = [["-3/2", "3/2"]]
    accepts(c)
    c["barrier"]["dynamics_models"][0]["box"] = [["-1", "3/2"]]
    rejects(c, "box does not contain the Lie bounding box")


def test_sums_enclose_expressions_on_random_boxes():
    """The remainder test's evaluator (models.Sums: polynomial terms as one exact sum, each
    factor once per box, sin and cos of one argument from one COS_SIN) contains the value of
    every expression at sampled points of random boxes (mpmath at 60 digits); COS_SIN gives
    the intervals mpi_cos and mpi_sin give, the guard included."""
    import random
    import mpmath
    from certsym.checker import arithmetic
    from certsym.checker.models import Sums
    x, y, z = syms = sympy.symbols("x y z")
    exprs = [30 * sympy.sin(x) + 300 * sympy.cos(x) * sympy.tan(z) - x**7 / 168 + 5 * x**3 * z - 300 * z,
             sympy.cos(x) * (sympy.tan(z)**2 + 1) - sympy.sin(x) * y**2 + sympy.Rational(1, 3) * x * y * z,
             sympy.exp(y) * sympy.sin(x + y) ** 2 - sympy.sqrt(y + 2) + (x + 1) ** 3, sympy.Integer(7), x - x]
    sums = Sums(exprs, syms)
    rng = random.Random(8)
    mpmath.mp.dps = 60
    for _ in range(300):
        box = []
        for _ in syms:
            a = Fraction(rng.randint(-1000, 1000), 1000)
            box.append((a, a + Fraction(rng.choice([0, 1, 10, 300]), 1000)))
        on = sums.at([arithmetic.span_interval(a, b) for a, b in box])
        for j, e in enumerate(exprs):
            lo, hi = (arithmetic.frac(v) for v in on.value(j))
            f = sympy.lambdify(syms, e, "mpmath")
            for _ in range(3):
                p = [a + (b - a) * Fraction(rng.randint(0, 100), 100) for a, b in box]
                v = f(*[mpmath.mpf(q.numerator) / q.denominator for q in p])
                assert mpmath.mpf(lo.numerator) / lo.denominator <= v <= mpmath.mpf(hi.numerator) / hi.denominator
    for a, b in ((Fraction(-1, 3), Fraction(2)), (Fraction(5), Fraction(5)), (Fraction(-2**21), Fraction(0))):
        X = arithmetic.span_interval(a, b)
        cos, sin = arithmetic.COS_SIN(X, 53)
        assert cos == arithmetic.FUNCTIONS[sympy.cos](X, 53) and sin == arithmetic.FUNCTIONS[sympy.sin](X, 53)


def test_verify_range_direct():
    x, y = sympy.symbols("x y")
    e = sympy.sin(x) - x
    assert verify_range(e, [x, y], [(Fraction(-1), Fraction(1)), (Fraction(0), Fraction(1))],
                                Fraction(-17, 100), Fraction(17, 100)) is None
    why = verify_range(e, [x, y], [(Fraction(-1), Fraction(1)), (Fraction(0), Fraction(1))],
                               Fraction(-1, 10), Fraction(1, 10))
    assert why and "false at" in why
    # sin(1) - 1 = -0.15853: the bound -0.1585 is false only by 3e-5
    assert verify_range(e, [x], [(Fraction(0), Fraction(1))], Fraction(-1585, 10000), Fraction(1, 100))
    assert verify_range(e, [x], [(Fraction(0), Fraction(1))], Fraction(-1586, 10000), Fraction(1, 100)) is None
    # a bound touching the function (sin(x) - x <= 0, equality at 0) cannot be proven: reject
    assert verify_range(e, [x], [(Fraction(0), Fraction(1))], Fraction(-1586, 10000), Fraction(0))
    # a pole inside the box can never be enclosed
    assert verify_range(sympy.tan(x), [x], [(Fraction(1), Fraction(2))], Fraction(-100), Fraction(100),
                                budget=2000)
    # rational constants are enclosed exactly, not rounded: x/3 - x*(1/3) == 0 on the dot
    assert verify_range(x * sympy.Rational(1, 3), [x], [(Fraction(3), Fraction(3))],
                                Fraction(1), Fraction(1)) is not None  # interval of 1/3*3 is not a point
    assert verify_range(x * sympy.Rational(1, 3), [x], [(Fraction(3), Fraction(3))],
                                Fraction(99999, 100000), Fraction(100001, 100000)) is None


# ----------------------------------------------------------------------------- sets

def test_misdirected_exact_box_rejects():
    c = toy_cert()
    c["barrier"]["sets"]["domain"] = {"box": [["-19/10", "2"]]}
    rejects(c, "set domain: exact lo -19/10 <= raw lo -2 (coordinate 0) is false")
    c = toy_cert()
    c["barrier"]["sets"]["unsafe"][1] = {"outside_box": [["-8/5", "3/2"]]}
    rejects(c, "set unsafe[1]: exact lo -8/5 >= raw lo -3/2 (coordinate 0) is false")
    c = toy_cert()
    c["barrier"]["sets"]["initial"] = {"box": [["-1/2", "49/100"]]}
    rejects(c, "exact hi 49/100 >= raw hi 1/2")
    c = plane_cert()
    c["barrier"]["sets"]["unsafe"][1]["ball"]["radius"] = "49/100"
    rejects(c, "exact radius 49/100 >= raw radius")
    c = plane_cert()
    c["barrier"]["sets"]["unsafe"][0]["polys"] = ["x - 1.5 >= 0"]
    rejects(c, "exact polys differ")


def test_irrational_bounds_are_compared_rigorously():
    def reasons(raw, exact):
        return contains_reasons(parse_region(raw, 1, False, "raw"),
                                        parse_region(exact, 1, True, "exact"), "s")
    assert reasons({"box": [["-pi", "pi/6"]]}, {"box": [["-22/7", "22/42"]]}) == []
    assert reasons({"box": [["-pi", "pi"]]}, {"box": [["-355/113", "355/113"]]}) == []
    bad = reasons({"box": [["-pi", "pi"]]}, {"box": [["-314159/100000", "314159/100000"]]})
    assert len(bad) == 2 and all("is false" in r for r in bad)
    # pi to 30 digits: below pi by ~1.6e-31, decided at higher precision
    p30 = "3141592653589793238462643383279/1000000000000000000000000000000"
    assert len(reasons({"box": [["-1", "pi"]]}, {"box": [["-1", p30]]})) == 1
    assert reasons({"box": [["-1", "sqrt(2)*sqrt(2)"]]}, {"box": [["-1", "2"]]}) == []
    assert reasons({"outside_box": [["-pi/2", "pi/2"]]}, {"outside_box": [["-1570796/1000000", "157/100"]]}) == []
    assert reasons({"outside_box": [["-pi/2", "pi/2"]]}, {"outside_box": [["-1571/1000", "157/100"]]})


# ----------------------------------------------------------------------------- system parsing

@pytest.mark.parametrize("dyn, fragment", [
    ("-x + log(x) + u", "unknown name 'log'"),
    ("-x + z + u", "unknown name 'z'"),
    ("__import__('os').system('true')", "unsupported syntax"),
    ("__import__('os')", "unknown name '__import__'"),
    ("x.real + u", "unsupported syntax"),
    ("x*u**2", "not affine in u"),
    ("sin(u)", "not affine in u"),
    ("-x + E + u", "unknown name 'E'"),
    ("x**x + u", "exponents must be numbers"),
    ("1/u", "unsupported value zoo"),
    ("x +", "cannot parse"),
    ("2**2**2**2**2**2 + u", "exponent 2**2**2**2**2 too large"),
    ("x**100000 + u", "exponent 100000 too large"),
    ("sin(x, x) + u", "unsupported syntax"),
    ("x > 1", "unsupported syntax"),
])
def test_bad_dynamics_reject(dyn, fragment):
    c = toy_cert()
    c["barrier"]["system"]["dynamics"]["x"] = dyn
    r = verdict(c)
    assert r["verdict"] == "REJECT"
    assert any(fragment in s for s in r["reasons"]), r["reasons"]


@pytest.mark.parametrize("name", ["Integer", "sin", "pi", "lambda", "x y", "u"])
def test_bad_variable_names_reject(name):
    c = toy_cert()
    c["barrier"]["system"]["states"] = [name]
    c["barrier"]["system"]["dynamics"] = {name: "-1"}
    rejects(c, "barrier.system")


def test_xor_power_and_decimals_parse():
    x = sympy.Symbol("x")
    assert parse_expr("0.51*x^2", {"x": x}, "t") == sympy.Rational(51, 100) * x**2
    assert parse_expr("1e-3", {}, "t") == sympy.Rational(1, 1000)


def test_weights_section_is_checked():
    """An empty or junk weights section rejects (real ones: tests/test_checker_weights.py)."""
    c = toy_cert()
    c["weights"] = {}
    rejects(c, "weights: missing key 'target'")
    c["weights"] = []
    rejects(c, "weights: expected an object")
    c["weights"] = {"target": "state-wise", "network": None, "bayes_index": [], "boxes": [], "mass_lower_bound": "0"}
    rejects(c, "weights.network: expected an object")


def test_malformed_certificates_never_crash():
    assert verdict(None)["verdict"] == "REJECT"
    assert verdict([])["verdict"] == "REJECT"
    c = toy_cert()
    del c["barrier"]["claims"][0]["sos"]
    rejects(c, "missing key 'sos'")
    c = toy_cert()
    c["barrier"]["gamma"] = 0.5
    rejects(c, "barrier.gamma")
    c = toy_cert()
    c["barrier"]["B"][0][1] = "0.5"  # decimals are not allowed in certificate numbers
    rejects(c, "expected a rational string")
    c = toy_cert()
    c["barrier"]["B"][0][0] = [0, 0]
    rejects(c, "length 1")
    c = toy_cert()
    c["schema_version"] = 3
    rejects(c, "schema_version")

    # replace every node of the certificate by junk, one at a time: always a dict verdict
    base = toy_cert()
    junk = [None, 1.5, "x", [], {}, -1, True, "1/0"]
    for n, path in enumerate(json_paths(base)):
        if not path or path[0] == "meta":
            continue
        c = copy.deepcopy(base)
        node = c
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = junk[n % len(junk)]
        r = verdict(c)
        assert set(r) == {"verdict", "system", "system_verified", "gamma", "reasons", "mass_lower_bound",
                          "box_radius", "box_kind", "mass_recomputed"}
        if path[:3] not in (("barrier", "system", "sha256"), ("barrier", "system", "title")):
            assert r["verdict"] == "REJECT", (path, junk[n % len(junk)])


# ----------------------------------------------------------------------------- --system

def write_system(tmp_path, cert, dyn="-x + u"):
    toml = (tmp_path / "toy.toml")
    toml.write_text(TOY_TOML.format(dyn=dyn))
    (tmp_path / "toy.npz").write_bytes(b"not really an npz, but bytes are bytes")
    cert["barrier"]["system"]["sha256"] = {
        "system": hashlib.sha256(toml.read_bytes()).hexdigest(),
        "weights": hashlib.sha256((tmp_path / "toy.npz").read_bytes()).hexdigest()}
    return toml


def test_system_file(tmp_path):
    c = toy_cert()
    toml = write_system(tmp_path, c)
    accepts(c, system_path=str(toml))
    toml.write_text(toml.read_text().replace('"1.5", "2"', '"1.6", "2"'))
    rejects(c, "sha256 differs from barrier.system.sha256.system", "'unsafe' differs", system_path=str(toml))
    c = toy_cert()
    toml = write_system(tmp_path, c)
    (tmp_path / "toy.npz").write_bytes(b"other weights")
    rejects(c, "sha256 differs from barrier.system.sha256.weights", system_path=str(toml))
    (tmp_path / "toy.npz").unlink()
    rejects(c, "toy.npz: cannot open", system_path=str(toml))
    c = toy_cert()
    toml = write_system(tmp_path, c, dyn="-x + 2*u")  # hashes match the file, strings do not
    rejects(c, "'dynamics' differs", system_path=str(toml))
    rejects(c, "missing.toml: cannot open", system_path=str(tmp_path / "missing.toml"))


def test_benchmark_system_tables_parse_with_the_checker():
    """The raw regions of every benchmark file parse (constants such as pi/16 included)."""
    for path in sorted(ROOT.glob("examples/benchmarks/*.toml")):
        import tomllib
        t = tomllib.loads(path.read_text())
        n = read_system(dict(t))[0].n
        for region in [t["domain"], t["initial"]] + t["unsafe"]:
            parse_region(region, n, False, path.name)


REPO_CERTS = sorted((ROOT / "certificates").glob("*.json"))


@pytest.fixture(scope="module")
def machine_executor():
    """The command line's default executor (the machine's cores; a local cluster for covers of
    4 chunks or more): the committed certificates are checked as `certsym check` does."""
    from certsym.checker.distributed import Executor
    ex = Executor.auto()
    yield ex
    ex.close()


@pytest.mark.parametrize("path", REPO_CERTS, ids=[p.stem for p in REPO_CERTS])
def test_repository_certificates(path, machine_executor):
    """The generator's certificates check against their system files (benchmarks or variants);
    a nudged B does not."""
    cert = json.loads(path.read_text())
    toml = next(p for p in (ROOT / "examples" / d / f"{path.stem}.toml" for d in ("benchmarks", "variants"))
                if p.exists())
    accepts(cert, system_path=str(toml), executor=machine_executor)
    term = cert["barrier"]["B"][-1]
    term[1] = str(Fraction(term[1]) + Fraction(1, 10**12))
    rejects(cert, "identity fails", executor=machine_executor)


# ----------------------------------------------------------------------------- CLI and isolation

def test_main(tmp_path, capsys):
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(toy_cert()))
    c = toy_cert()
    c["barrier"]["B"][1][1] = "-2"
    bad.write_text(json.dumps(c))
    assert main([str(good)]) == 0
    assert capsys.readouterr().out.strip() == ("ACCEPT toy gamma=1/2 (system taken from the file, not verified "
                                               "against a system file: pass --system)")
    assert main([str(bad)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "REJECT toy" and len(out) > 1
    assert main([str(bad), "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    assert r["verdict"] == "REJECT" and r["system"] == "toy" and r["reasons"]
    # bad input (exit 2, one line on stderr, nothing on stdout): missing, not JSON, not certsym
    (tmp_path / "junk.json").write_text("{not json")
    (tmp_path / "other.json").write_text('{"format": "something else"}')
    for argv in ([str(tmp_path / "nope.json")], [str(tmp_path / "junk.json"), "--json"], [str(tmp_path)],
                 [str(tmp_path / "other.json")], [str(good), "--system", str(tmp_path / "nope.toml")]):
        assert main(argv) == 2, argv
        out = capsys.readouterr()
        assert out.out == "" and out.err.count("\n") == 1 and out.err.startswith("certsym check: error: "), out
    toml = write_system(tmp_path, c2 := toy_cert())
    good.write_text(json.dumps(c2))
    assert main([str(good), "--system", str(toml)]) == 0
    assert capsys.readouterr().out.strip().endswith(f"(system verified against {toml})")
    assert main([str(good), "--system", str(toml), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["system_verified"] is True
    toml.write_text(toml.read_text() + "\n# edited\n")
    assert main([str(good), "--system", str(toml)]) == 1


def test_subprocess(tmp_path):
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(plane_cert()))
    c = plane_cert()
    del c["barrier"]["claims"][-1]
    bad.write_text(json.dumps(c))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = lambda *a: subprocess.run([sys.executable, "-m", "certsym.checker", *a],  # noqa: E731
                                    capture_output=True, text=True, env=env, timeout=60)
    r = run(str(good))
    assert r.returncode == 0 and r.stdout.startswith("ACCEPT plane gamma=1/4"), r.stdout + r.stderr
    r = run(str(bad), "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["verdict"] == "REJECT"
    assert run(str(tmp_path / "missing.json")).returncode == 2
