"""Refutations (checked counterexamples): generator end to end on small systems built here,
tamper tests on the committed refutations, malformed files, the checker's imports."""

import ast
import copy
import json
import random
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from certsym.checker import arithmetic, enclosure, main as checker_main, network
from certsym.checker.refutation import check_refutation
from certsym.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
REFUTATIONS = ROOT / "certificates" / "refutations"
BENCH = ROOT / "examples" / "benchmarks"

# x1' = 1/5 + u grows once u = relu(x1)/2 + relu(-x1 + x2/2)/4 switches to x1/2 at x1 = 0
TINY = """name = "tiny"
title = "Tiny"
states = ["x1", "{second}"]
control = "u"

[dynamics]
x1 = "0.2 + u"
{second} = "{second_dyn}"

[domain]
box = [["-2", "2"], {second_domain}]

[initial]
box = [["-0.2", "0"], {second_initial}]

[[unsafe]]
{unsafe}

[controller]
weights = "tiny.npz"
"""


def tiny_system(tmp_path, equality=False):
    """A 2-D system whose mean closed loop leaves Theta for X_u; with equality, the second state
    is y' = -1 from y = 1 and X_u = {x1 >= 1/10, y == 0} (reached at exactly t = 1)."""
    if equality:
        text = TINY.format(second="y", second_dyn="-1", second_domain='["-1", "1"]',
                           second_initial='["1", "1"]', unsafe='polys = ["x1 >= 0.1", "y == 0"]')
    else:
        text = TINY.format(second="x2", second_dyn="-x2", second_domain='["-2", "2"]',
                           second_initial='["-0.1", "0.1"]', unsafe='box = [["1", "2"], ["-2", "2"]]')
    f32 = np.float32
    np.savez(tmp_path / "tiny.npz", mW_0=np.array([[1, -1], [0, 0.5]], f32), mb_0=np.zeros(2, f32),
             mW_1=np.array([[0.5], [0.25]], f32), mb_1=np.zeros(1, f32),
             dW_1=np.array([[0.125], [0.0625]], f32))
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def refuted(doc, system=None):
    v = check_refutation(doc, None if system is None else str(system))
    assert v["verdict"] == "REFUTED", v["reasons"]
    return v


def rejects(doc, text, system=None):
    v = check_refutation(doc, None if system is None else str(system))
    assert v["verdict"] == "REJECT"
    assert any(text in r for r in v["reasons"]), v["reasons"]
    return v


def load(name):
    return json.loads((REFUTATIONS / f"{name}.json").read_text())


# ----------------------------------------------------------------------------- end to end

@pytest.mark.parametrize("radius", ["mean", "1"])
def test_refute_tiny_system_end_to_end(tmp_path, capsys, radius):
    toml = tiny_system(tmp_path)
    out = tmp_path / "ref.json"
    assert cli_main(["refute", str(toml), "--radius", radius, "--samples", "4", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "certsym-refutation" and doc["radius"] == ("0" if radius == "mean" else "1")
    assert any(s["order"] == 1 for s in doc["steps"])          # a switching surface was crossed
    assert any(s["order"] > 1 for s in doc["steps"])
    capsys.readouterr()
    assert cli_main(["check", str(out), "--system", str(toml)]) == 0
    assert capsys.readouterr().out.startswith("REFUTED tiny")
    assert cli_main(["check", "--json", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "REFUTED"


def test_refute_equality_at_exact_time(tmp_path):
    toml = tiny_system(tmp_path, equality=True)
    out = tmp_path / "ref.json"
    assert cli_main(["refute", str(toml), "--samples", "4", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    v = refuted(doc, toml)
    assert Fraction(v["time"]) == 1 and sum(Fraction(s["h"]) for s in doc["steps"]) == 1
    assert doc["steps"][-1]["X"][1] == ["0", "0"]                # y is carried exactly
    # one step short of t = 1 the equality y == 0 fails
    short = copy.deepcopy(doc)
    short["steps"].pop()
    rejects(short, "is not inside a piece of X_u")


def test_refute_bad_radius(tmp_path, capsys):
    toml = tiny_system(tmp_path)
    for bad in ("-1", "x", "paper"):       # the tiny system has no [paper] r_S
        assert cli_main(["refute", str(toml), "--radius", bad, "-o", str(tmp_path / "r.json")]) == 2
        assert capsys.readouterr().err.startswith("certsym: error:")


def test_refute_rejects_dynamics_the_enclosure_cannot_read(tmp_path, capsys):
    """A negative power (bicycle_steering_box's d/du has cos(x3)**(-2)) stops the command at
    once, before the search, with one line and exit 2 (it ended in a traceback, session 19)."""
    toml = tiny_system(tmp_path)
    toml.write_text(toml.read_text().replace('x1 = "0.2 + u"', 'x1 = "0.2 + u/cos(x2)**2"'))
    out = tmp_path / "ref.json"
    assert cli_main(["refute", str(toml), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("certsym: error: tiny: the refutation checker cannot enclose") and "cos(x2)**(-2)" in err[-1]
    assert len(err) == 2 and "Traceback" not in err[0] and not out.exists()   # the header line, then the error


def test_refute_reports_not_refuted(tmp_path, capsys):
    toml = tiny_system(tmp_path)
    text = toml.read_text().replace('box = [["1", "2"], ["-2", "2"]]', 'box = [["-2", "-1.5"], ["-2", "2"]]')
    toml.write_text(text)               # X_u behind the start: x1 only grows
    out = tmp_path / "ref.json"
    assert cli_main(["refute", str(toml), "--samples", "4", "--time", "3", "-o", str(out)]) == 3
    assert "not refuted" in capsys.readouterr().err and not out.exists()


# ----------------------------------------------------------------------------- the committed files

COMMITTED = ["collision_avoidance", "collision_avoidance_all", "unstable_lds_all", "lalo20", "pendulum_all",
             "unstable_lds_all_r0.69", "pendulum_all_r0.3604", "lalo20_r2.42", "unstable_lds_r3.6875",
             "dubins_car_r6.1875", "oscillator_r3.625"]


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_refutations_check(name):
    v = refuted(load(name), BENCH / f"{re.sub(r'_r[0-9.]+$', '', name)}.toml")
    if name == "unstable_lds_all_r0.69":
        # W(0.69) is unsafe: 0.625, the committed certificate's box_radius, is 0.906 of it
        assert v["radius"] == "69/100" and float(v["time"]) > 60


def test_tamper_x0_outside_theta():
    doc = load("collision_avoidance")
    doc["x0"][2] = "49/10"             # Theta pins y = 5
    rejects(doc, "is not (provably) in Theta")
    doc = load("unstable_lds_all")
    doc["x0"][0] = "-41/100"           # Theta is [-0.4, 0.4]^2; the corner is -2/5
    rejects(doc, "is not (provably) in Theta")


def test_tamper_w_outside_box():
    doc = load("unstable_lds_all")
    N = network.parse_network(doc["network"], 2)
    (p, f), k = N.bayes[3], 3
    doc["w"][k] = str(N.mean[p][f] + Fraction(231, 100) * N.std[p][f])   # R = 2.3
    rejects(doc, "w[3] is outside W(R)")
    doc = load("unstable_lds_all")
    doc["radius"] = "2"                # the vertex of W(2.3) is not in W(2)
    rejects(doc, "outside W(R)")
    doc = load("collision_avoidance")  # the mean: any change leaves W(0)
    doc["w"][0] = str(Fraction(doc["w"][0]) + Fraction(1, 10 ** 9))
    rejects(doc, "w[0] is outside W(R)")


def test_tamper_shrunk_enclosure():
    doc = load("unstable_lds_all")
    k = len(doc["steps"]) // 2
    E = doc["steps"][k]["E"]
    prev = doc["steps"][k - 1]["X"]
    doc["steps"][k]["E"] = [[a, b] for (a, _), (_, b) in zip(prev, prev)]   # E = X_k: too small
    rejects(doc, f"steps[{k}]: X_k + [0, h] F(E)")
    doc = load("lalo20")
    lo, hi = (Fraction(v) for v in doc["steps"][5]["E"][1])
    doc["steps"][5]["E"][1] = [str(lo + (hi - lo) / 4), str(hi)]
    rejects(doc, "steps[5]: X_k + [0, h] F(E)")
    assert E                            # (the original box was there)


def test_tamper_end_box_and_steps():
    doc = load("unstable_lds_all")
    doc["steps"] = doc["steps"][:-1]    # one step short: the box has not left the inner box
    rejects(doc, "is not inside a piece of X_u")
    doc = load("collision_avoidance")
    doc["steps"] = doc["steps"][:-1]    # y > 0: y == 0 fails
    rejects(doc, "is not inside a piece of X_u")
    doc = load("collision_avoidance")
    X = doc["steps"][-1]["X"]
    X[0] = ["2", "2"]                   # a claimed end box in X_u, not the enclosure's
    rejects(doc, f"steps[{len(doc['steps']) - 1}]: the enclosure")
    doc = load("pendulum_all")
    doc["steps"][10]["h"] = str(Fraction(doc["steps"][10]["h"]) * 2)
    rejects(doc, "steps[10]")
    doc = load("lalo20")               # a middle box moved by ten of its (tiny) widths: the
    k = len(doc["steps"]) // 2         # step's Taylor enclosure no longer fits in it
    lo, hi = (Fraction(v) for v in doc["steps"][k]["X"][2])
    doc["steps"][k]["X"][2] = [str(lo + 10 * (hi - lo)), str(hi + 10 * (hi - lo))]
    rejects(doc, f"steps[{k}]: the enclosure")
    doc = load("pendulum_all")
    k = next(i for i, s in enumerate(doc["steps"]) if s["order"] == 1)
    doc["steps"][k]["order"] = 16       # a crossing step is not smooth
    rejects(doc, f"steps[{k}]: order 16 needs every ReLU sign fixed over E")
    doc = load("lalo20")
    doc["steps"][0]["h"] = "0"
    rejects(doc, "steps[0]: h = 0 is not > 0")


def test_tamper_domain_and_system(tmp_path, system_copy):
    doc = load("collision_avoidance")
    doc["system"]["domain"] = {"box": [["-2", "2"], ["-2", "2"], ["-1", "4.5"]]}   # y starts at 5
    v = rejects(doc, "is not (provably) in Psi")
    assert any("is not inside Psi union X_u" in r for r in v["reasons"])
    doc = load("collision_avoidance")
    toml = system_copy("collision_avoidance", {'title = "Collision avoid."': 'title = "Other"'})
    rejects(doc, "'title' differs", toml)
    doc = load("collision_avoidance")
    doc["system"]["dynamics"]["y"] = "-2"                                         # a different system
    rejects(doc, "steps[")
    doc = load("collision_avoidance")
    doc["network"]["mean"]["b_1"][0] = "0"
    rejects(doc, "mb_1 differs from network.mean.b_1", BENCH / "collision_avoidance.toml")


# ----------------------------------------------------------------------------- malformed files

def _paths(obj, pre=()):
    yield pre
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, pre + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            yield from _paths(v, pre + (i,))


def test_malformed_never_crash(tmp_path):
    toml = tiny_system(tmp_path)
    out = tmp_path / "ref.json"
    assert cli_main(["refute", str(toml), "--samples", "4", "-o", str(out)]) == 0
    base = json.loads(out.read_text())
    junk = [None, 7, 0.5, "x", "1/0", "-", [], {}, [["1", "0"]], ["1e9999"], "9" * 400, -1]
    rng = random.Random(0)
    paths = [p for p in _paths(base) if p and p[0] != "meta"]
    for path in paths:
        doc = copy.deepcopy(base)
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = rng.choice(junk)
        v = check_refutation(doc)
        assert v["verdict"] in ("REFUTED", "REJECT") and isinstance(v["reasons"], list)
        if v["verdict"] == "REJECT":
            assert v["reasons"] and all(isinstance(r, str) and r for r in v["reasons"])
    for doc in (None, [], "x", {"format": "certsym-refutation"}, dict(base, version=2),
                dict(base, steps=[]), dict(base, prec=10 ** 6), dict(base, format="other")):
        assert check_refutation(doc)["verdict"] == "REJECT"


def test_unreadable_and_non_json_files(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "certsym-refutation", "steps": [')
    assert cli_main(["check", str(bad)]) == 2      # bad input: one line on stderr
    assert "not JSON" in capsys.readouterr().err
    assert checker_main([str(tmp_path / "missing.json")]) == 2
    assert "missing.json: cannot open" in capsys.readouterr().err
    doc = load("collision_avoidance")
    doc["steps"][0]["E"] = "not a box"
    (tmp_path / "m.json").write_text(json.dumps(doc))
    assert cli_main(["check", str(tmp_path / "m.json")]) == 1
    out = capsys.readouterr().out
    assert out.startswith("REJECT collision_avoidance") and "steps[0].E" in out


# ----------------------------------------------------------------------------- trusted base

def test_taylor_coefficients_are_not_truncated():
    """x' = x: c_j = x0 / j!, up to the highest order (python-flint caps series at 10 terms by
    default: the checker raises its cap and refuses truncated series)."""
    from flint import arb
    ident = lambda V: list(V)  # noqa: E731
    with arithmetic.arb_precision(128):
        c = [arithmetic.arb_ends(cj) for cj in enclosure.taylor(ident, [arb(1)], arithmetic.MAX_ORDER + 1)[0]]
    fact = 1
    for j, (lo, hi) in enumerate(c):
        fact *= max(j, 1)
        assert lo <= Fraction(1, fact) <= hi and hi - lo < Fraction(1, 10 ** 30)
    with pytest.raises(ArithmeticError):
        enclosure.taylor(ident, [arb(1)], 17)    # outside arb_precision: the default cap of 10


def test_refutation_checker_imports():
    """The refutation modules are part of the trusted base: they import only the checker's own
    modules, the standard library and python-flint / sympy (tests/test_layout.py checks every
    checker module the same way), and `certsym check` reaches them through the verdict."""
    from certsym.checker import refutation, verdict
    allowed = {"dataclasses", "fractions", "flint", "sympy"}
    for module in (refutation, enclosure):
        for node in ast.walk(ast.parse(Path(module.__file__).read_text())):
            if isinstance(node, ast.Import):
                assert all(a.name in allowed for a in node.names), [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 1 or node.module in allowed, node.module
            elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "__import__":
                raise AssertionError("dynamic import")
    assert verdict.refutation is refutation


def test_bench_table_links_refutations(monkeypatch):
    from certsym.tools import bench
    monkeypatch.chdir(ROOT)
    rows = [{"name": "collision_avoidance", "title": "Collision avoid.", "status": "not certified",
             "reason": "certsym: not certified: no barrier", "paper": {"r_S": 3.4}},
            {"name": "lalo20", "title": "LALO20", "status": "not certified", "reason": "x",
             "paper": {"r_S": 2.9}}]
    table = bench.markdown(rows)
    assert "[checked refutation](certificates/refutations/collision_avoidance.json)" in table
    assert "2.9 ([refuted](certificates/refutations/lalo20.json))" in table
