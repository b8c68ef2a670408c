"""Tests of the checker's phase 2 (`weights`), on a real unstable_lds certificate.

The fixture runs the generator (phase 1 and phase 2, a few seconds); each test tampers with a
deep copy. Only the checker under test must not import the generator; these tests may.
"""

import copy
import dataclasses
import hashlib
import itertools
import json
import random
import shutil
from fractions import Fraction
from pathlib import Path

import flint
import mpmath.libmp as libmp
import numpy as np
import pytest

from certsym.poly import polynomial as Pm
from certsym.phase2 import leaf_tests, network_bounds
from certsym.phase2.section import certify_weights, network_json
from certsym.phase2.cover import build_cover, cover_root, encode_cover
from certsym.checker import Malformed, arithmetic, kernel, network, problem, provenance, verdict
from certsym.checker import check_certificate, main
from certsym.checker.limits import Work
from certsym.checker.network import mass_text
from conftest import json_paths
from certsym.io.controller import BNN
from certsym.io.system import load_system

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"
TOML = BENCH / "unstable_lds.toml"
quiet = lambda *a, **k: None  # noqa: E731


@pytest.fixture(scope="module")
def made(lds_phase1):
    s, bnn, cert, _ = lds_phase1
    cert = copy.deepcopy(cert)
    section, stats = certify_weights_quiet(cert, s, bnn)
    cert["weights"] = section
    return {"cert": cert, "system": s, "bnn": bnn, "stats": stats}


def certify_weights_quiet(cert, s, bnn, **kw):
    kw.setdefault("shape", False)          # the uniform box S (tests below edit its radius)
    return certify_weights(cert, s, bnn, log=quiet, **kw)


@pytest.fixture
def cert(made):
    return copy.deepcopy(made["cert"])


def accepts(c, **kw):
    r = check_certificate(c, **kw)
    assert r["verdict"] == "ACCEPT", r["reasons"][:5]
    return r


def rejects(c, *fragments, **kw):
    r = check_certificate(c, **kw)
    assert r["verdict"] == "REJECT" and r["reasons"]
    text = "\n".join(r["reasons"])
    for f in fragments:
        assert f in text, text[:3000]
    assert r["mass_lower_bound"] is None
    return r


def q(f: Fraction) -> str:
    return str(f.numerator) if f.denominator == 1 else f"{f.numerator}/{f.denominator}"


def box0(c):
    return c["weights"]["boxes"][0]


def nodes(c):
    return box0(c)["cover"]["nodes"]


def leaf_indices(c, reason=None):
    return [k for k, nd in enumerate(nodes(c)) if nd[0] == "l" and (reason is None or nd[1] == reason)]


def with_cover(made, cover_root, r, target="state-wise", barrier=None):
    """A copy of the certificate whose one box (mu +- r sigma) has a cover built here."""
    c = copy.deepcopy(made["cert"])
    if barrier is not None:
        c["barrier"] = copy.deepcopy(barrier)
    s, bnn = made["system"], made["bnn"]
    lie = [Pm.from_sympy(g, s.xs) for g in s.lie_region()[0]]
    tests = leaf_tests.LeafTests(c["barrier"], s.n, lie, target)
    W = network_bounds.weight_box(bnn, r)
    cover = build_cover(tests, bnn, W, cover_root)
    assert cover.complete
    c["weights"]["target"] = target
    c["weights"]["boxes"] = [{"radius": q(r), "lo": [q(v) for v in W.exact_lo], "hi": [q(v) for v in W.exact_hi],
                              "cover": encode_cover(cover, target)}]
    c["weights"]["mass_lower_bound"] = "0"
    return c


# ----------------------------------------------------------------------------- accept

def test_generated_certificate_accepts(made, cert, tmp_path, capsys):
    w = cert["weights"]
    r = accepts(cert)
    assert r["mass_lower_bound"] == w["mass_lower_bound"] and r["box_radius"] == box0(cert)["radius"]
    assert Fraction(r["mass_recomputed"]) >= Fraction(w["mass_lower_bound"]) > 0
    assert set(r) == {"verdict", "system", "system_verified", "gamma", "reasons", "mass_lower_bound", "box_radius",
                      "box_kind", "mass_recomputed"}
    r = accepts(cert, system_path=str(TOML))
    assert r["mass_lower_bound"] == w["mass_lower_bound"]
    # the leaves really are of several kinds, and the tree is not trivial
    kinds = {nodes(cert)[k][1] for k in leaf_indices(cert)}
    assert {"B>0", "B<0", "cond"} <= kinds and len(leaf_indices(cert)) > 500
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cert))
    assert main([str(path)]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith(f"ACCEPT unstable_lds gamma={cert['barrier']['gamma']} mass >= "
                          f"{mass_text(Fraction(w['mass_lower_bound']))} r={box0(cert)['radius']} "
                          "(S = mu +- r sigma: every weight within r sigma of its mean) (system taken from the file")


def test_mass_recomputed_matches_the_radius_formula(made, cert):
    """One box mu +- r sigma: the mass is erf(r / sqrt 2)^K; the checker's bound is below it."""
    r = Fraction(box0(cert)["radius"])
    K = len(cert["weights"]["bayes_index"])
    exact = float((flint.arb(flint.fmpq(r.numerator, r.denominator)) / flint.arb(2).sqrt()).erf() ** K)
    got = Fraction(check_certificate(cert)["mass_recomputed"])
    assert abs(float(got) - exact) <= 1e-14 * exact
    assert got >= Fraction(cert["weights"]["mass_lower_bound"])


def test_refined_cover_accepts(cert):
    """Every leaf split once more along each axis (4x the leaves): still a valid cover."""
    cov = box0(cert)["cover"]
    box0(cert)["cover"] = refine(cov, 2)
    assert len(leaf_indices(cert)) == 4 * sum(1 for nd in cov["nodes"] if nd[0] == "l")
    accepts(cert)


def test_out_reasons(made):
    """A root larger than the Lie bounding box: leaves outside the Lie region are `out:j`."""
    c = with_cover(made, [(-2.0, 2.0), (-1.5, 3.0)], Fraction(95, 64))
    outs = leaf_indices(c, "out:1")
    assert outs
    accepts(c)
    bad = copy.deepcopy(c)
    nodes(bad)[outs[0]][1] = "out:0"  # x1 is inside [-6/5, 6/5] on these leaves
    rejects(bad, "('out:0')", "is not < 0")
    bad = copy.deepcopy(c)
    nodes(bad)[outs[0]][1] = "out:4"  # the Lie region has 4 inequalities
    rejects(bad, "the Lie region has 4 inequalities")


def test_tube_target(made):
    """target tube on the repository's unstable_lds certificate (larger gamma)."""
    barrier = json.loads((ROOT / "certificates" / "phase1" / "unstable_lds.json").read_text())["barrier"]
    c = with_cover(made, cover_root(made["system"]), Fraction(1, 4), "tube", barrier)
    assert leaf_indices(c, "tube")
    r = accepts(c, system_path=str(TOML))
    assert Fraction(r["mass_recomputed"]) > 0
    c["weights"]["mass_lower_bound"] = q(Fraction(r["mass_recomputed"]))
    assert accepts(c)["mass_lower_bound"] == c["weights"]["mass_lower_bound"]
    bad = copy.deepcopy(c)
    bad["barrier"]["gamma"] = q(Fraction(bad["barrier"]["gamma"]) / 4)
    rejects(bad, "is not inside [-gamma, gamma]")  # (the phase-1 claims fail too)
    bad = copy.deepcopy(c)
    nodes(bad)[leaf_indices(bad, "tube")[0]][1] = "cond"
    rejects(bad, "reason 'cond' is not allowed with target 'tube'")


# ----------------------------------------------------------------------------- weight boxes

def test_widened_box_rejects(cert):
    c = copy.deepcopy(cert)
    hi = box0(c)["hi"]
    hi[3] = q(Fraction(hi[3]) + Fraction(1, 2**20))
    rejects(c, "weights.boxes[0]: lo, hi differ from mean -+")
    # without the radius the box may be anything, but the cover must hold on it: it does not
    c = copy.deepcopy(cert)
    del box0(c)["radius"]
    accepts(c)
    hi = box0(c)["hi"]
    for k in range(len(hi)):
        hi[k] = q(Fraction(hi[k]) + 2)
    rejects(c, "fails: lower(A + Bb*U)")


def test_radius_increased_rejects(cert):
    c = copy.deepcopy(cert)
    box0(c)["radius"] = q(Fraction(box0(c)["radius"]) + Fraction(1, 64))
    rejects(c, "lo, hi differ from mean -+")
    # consistently widened to 4 r: the cover fails, and the check stops after 20 leaves
    c = copy.deepcopy(cert)
    w = c["weights"]
    r = 4 * Fraction(box0(c)["radius"])
    mu = [Fraction(w["network"]["mean"][p][k] if p[0] == "b" else w["network"]["mean"][p][k][0])
          for p, k in w["bayes_index"]]
    sd = [Fraction(w["network"]["std"][p][k] if p[0] == "b" else w["network"]["std"][p][k][0])
          for p, k in w["bayes_index"]]
    box0(c).update(radius=q(r), lo=[q(m - r * s) for m, s in zip(mu, sd)], hi=[q(m + r * s) for m, s in zip(mu, sd)])
    res = rejects(c, "stopped after 20 failing leaves", "('cond') on [[")
    assert sum("fails:" in x for x in res["reasons"]) == 20
    assert res["box_radius"] == q(r)


def test_box_bounds_malformed(cert):
    c = copy.deepcopy(cert)
    box0(c)["lo"][0], box0(c)["hi"][0] = box0(c)["hi"][0], box0(c)["lo"][0]
    rejects(c, "empty in Bayesian weight 0")
    c = copy.deepcopy(cert)
    box0(c)["lo"].pop()
    rejects(c, "weights.boxes[0].lo: expected a list of length 17")
    c = copy.deepcopy(cert)
    box0(c)["radius"] = "-1"
    rejects(c, "radius -1 < 0")
    c = copy.deepcopy(cert)
    c["weights"]["boxes"] = []
    rejects(c, "expected at least one box")


def test_overlapping_boxes_reject(cert):
    c = copy.deepcopy(cert)
    c["weights"]["boxes"].append(copy.deepcopy(box0(c)))
    rejects(c, "weights.boxes[0] and weights.boxes[1] overlap")
    # two boxes that only touch: fine, and their masses add up
    c = copy.deepcopy(cert)
    b = box0(c)
    del b["radius"]
    upper = copy.deepcopy(b)
    k = 5
    mid = q((Fraction(b["lo"][k]) + Fraction(b["hi"][k])) / 2)
    b["hi"][k], upper["lo"][k] = mid, mid
    c["weights"]["boxes"].append(upper)
    r = accepts(c)
    assert abs(Fraction(r["mass_recomputed"]) - Fraction(check_certificate(cert)["mass_recomputed"])) < Fraction(1, 10**9)
    upper["lo"][k] = q(Fraction(mid) - Fraction(1, 2**30))
    rejects(c, "overlap")


def test_mass_claim(cert):
    c = copy.deepcopy(cert)
    bound = Fraction(check_certificate(c)["mass_recomputed"])
    c["weights"]["mass_lower_bound"] = q(bound + Fraction(1, 10**9))
    rejects(c, "exceeds the recomputed lower bound")
    c["weights"]["mass_lower_bound"] = q(bound)  # rounded down: still below the true bound
    accepts(c)
    c["weights"]["mass_lower_bound"] = "-1/2"
    rejects(c, "mass_lower_bound -1/2 < 0")
    c["weights"]["mass_lower_bound"] = "0.5"
    rejects(c, "expected a rational string")


# ----------------------------------------------------------------------------- covers

def test_dropped_leaf_rejects(cert):
    for k in (leaf_indices(cert)[0], leaf_indices(cert)[-1], len(nodes(cert)) // 2):
        c = copy.deepcopy(cert)
        del nodes(c)[k]
        rejects(c, "weights.boxes[0].cover")
    c = copy.deepcopy(cert)
    del nodes(c)[-1]
    rejects(c, "the tree is incomplete")
    c = copy.deepcopy(cert)
    nodes(c).append(["l", "B>0"])
    rejects(c, "the tree is already complete")


def test_changed_reason_rejects(cert):
    for old, new in (("B>0", "B<0"), ("B<0", "B>0"), ("cond", "B>0")):
        c = copy.deepcopy(cert)
        k = leaf_indices(c, old)[len(leaf_indices(c, old)) // 2]
        nodes(c)[k][1] = new
        rejects(c, f"leaf {leaf_indices(cert).index(k)} ('{new}')")
    # a leaf with B > 0 may satisfy the condition too (then 'cond' is a valid reason); far
    # from the zero set some do not, and relabelled they are rejected
    pos = leaf_indices(cert, "B>0")
    rejected = 0
    for k in pos[:: max(1, len(pos) // 40)]:
        c = copy.deepcopy(cert)
        nodes(c)[k][1] = "cond"
        r = check_certificate(c)
        if r["verdict"] == "REJECT":
            assert any(f"leaf {leaf_indices(cert).index(k)} ('cond')" in x for x in r["reasons"])
            rejected += 1
    assert rejected > 0
    c = copy.deepcopy(cert)
    nodes(c)[leaf_indices(c)[0]][1] = "B>=0"
    rejects(c, "unknown reason 'B>=0'")


def test_moved_split_rejects(cert):
    splits = [k for k, nd in enumerate(nodes(cert)) if nd[0] == "s"]
    c = copy.deepcopy(cert)
    nodes(c)[0][2] = "1/2"  # the first cut at x1 = 0 moves to 1/2: later cuts fall outside
    rejects(c, "weights.boxes[0].cover")
    c = copy.deepcopy(cert)
    nodes(c)[0][2] = "2"  # outside the root
    rejects(c, "split point 2 not inside")
    c = copy.deepcopy(cert)
    nodes(c)[1][2] = nodes(c)[0][2] if nodes(c)[1][1] == nodes(c)[0][1] else "-2"
    rejects(c, "not inside")
    moved = 0
    # deep cuts moved by a bit: the leaves change and are re-checked; a leaf that grew may
    # still hold (the mean-value forms are tight), but not all of them do
    for k in splits[len(splits) // 2: len(splits) // 2 + 16]:
        c = copy.deepcopy(cert)
        nd = nodes(c)[k]
        nd[2] = q(Fraction(nd[2]) + Fraction(1, 2**12))
        moved += check_certificate(c)["verdict"] == "REJECT"
    assert moved >= 2


def test_changed_split_dimension_rejects(cert):
    c = copy.deepcopy(cert)
    nodes(c)[0][1] = 1 - nodes(c)[0][1]
    rejects(c, "weights.boxes[0].cover")
    c = copy.deepcopy(cert)
    nodes(c)[0][1] = 2
    rejects(c, "dimension: expected an integer in [0, 1]")
    c = copy.deepcopy(cert)
    nodes(c)[0][1] = True
    rejects(c, "dimension")


def test_shrunk_root_rejects(cert):
    c = copy.deepcopy(cert)
    root = box0(c)["cover"]["root"]
    root[1][1] = "6/5"  # exactly the Lie bounding box: still fine
    root[0][0] = "-6/5"
    accepts(c)
    root[1][1] = q(Fraction(6, 5) - Fraction(1, 10**6))
    rejects(c, "root does not contain the Lie bounding box in coordinate 1")


# ----------------------------------------------------------------------------- network

def test_network_mean_altered_rejects(cert):
    c = copy.deepcopy(cert)
    W1 = c["weights"]["network"]["mean"]["W_1"]
    W1[0][0] = q(Fraction(W1[0][0]) + Fraction(1, 2**30))  # a Bayesian weight: its box moves
    rejects(c, "lo, hi differ from mean -+")
    c = copy.deepcopy(cert)
    W0 = c["weights"]["network"]["mean"]["W_0"]
    W0[0][0] = q(Fraction(W0[0][0]) + Fraction(1, 2**30))  # a fixed weight: the file says otherwise
    rejects(c, "mW_0 differs from weights.network.mean.W_0", system_path=str(TOML))
    c = copy.deepcopy(cert)
    W0 = c["weights"]["network"]["mean"]["W_0"]
    W0[0] = [q(Fraction(v) * 3) for v in W0[0]]  # a large change: the cover fails as well
    rejects(c, "fails:")
    c = copy.deepcopy(cert)
    c["weights"]["network"]["std"]["b_1"] = ["0"]
    rejects(c, "bayes_index: must list the 16 entries")


def test_network_shapes(cert):
    net = cert["weights"]["network"]
    cases = [
        (lambda n: n["mean"]["W_0"].pop(), "expected a list of length 2"),
        (lambda n: n["mean"]["b_0"].pop(), "weights.network.mean.b_0: expected a list of length 16"),
        (lambda n: n["std"]["W_1"][0].append("0"), "weights.network.std.W_1[0]: expected a list of length 1"),
        (lambda n: n["mean"]["b_1"].append("0"), "weights.network.mean.b_1: expected a list of length 1"),
        (lambda n: n["std"]["W_1"].__setitem__(3, ["-1"]), "negative standard deviation"),
        (lambda n: n["mean"]["W_0"][1].__setitem__(0, "1.5"), "expected a rational string"),
        (lambda n: n.__setitem__("fixed_layer", {"W": [["1"], ["2"]], "b": ["0"]}), "expected a list of length 1"),
        (lambda n: n["std"].pop("b_0"), "missing key 'b_0'"),
    ]
    for edit, fragment in cases:
        c = copy.deepcopy(cert)
        edit(c["weights"]["network"])
        rejects(c, fragment)
    assert net == cert["weights"]["network"]


def test_bayes_index_altered_rejects(cert):
    for edit in (lambda b: b.pop(), lambda b: b.reverse(), lambda b: b[0].__setitem__(1, 1),
                 lambda b: b.append(["W_0", 0]), lambda b: b.__setitem__(0, ["W_1", True]),
                 lambda b: b.__setitem__(16, ["b_0", 0]), lambda b: b.__setitem__(2, b[1])):
        c = copy.deepcopy(cert)
        edit(c["weights"]["bayes_index"])
        rejects(c, "weights.bayes_index")


def test_target_switched_to_tube_rejects(cert):
    c = copy.deepcopy(cert)
    c["weights"]["target"] = "tube"
    rejects(c, "reason 'cond' is not allowed with target 'tube'")
    c["weights"]["target"] = "both"
    rejects(c, "weights.target")


def test_system_file_with_other_weights_rejects(made, cert, tmp_path):
    """TOML and NPZ copied; one mean changed in the NPZ: both the sha256 and the content differ."""
    shutil.copy(TOML, tmp_path / TOML.name)
    arrays = dict(np.load(BENCH / "unstable_lds.npz"))
    arrays["mW_0"] = arrays["mW_0"].copy()
    arrays["mW_0"][1, 3] = np.nextafter(arrays["mW_0"][1, 3], np.float32(10))
    np.savez(tmp_path / "unstable_lds.npz", **arrays)
    r = rejects(cert, "sha256 differs from barrier.system.sha256.weights", system_path=str(tmp_path / TOML.name))
    assert not any("mW_0 differs" in x for x in r["reasons"])   # a mismatched NPZ is not unpacked
    # with the hash updated, the content check alone still fires
    c = copy.deepcopy(cert)
    c["barrier"]["system"]["sha256"]["weights"] = hashlib.sha256((tmp_path / "unstable_lds.npz").read_bytes()).hexdigest()
    r = rejects(c, system_path=str(tmp_path / TOML.name))
    assert len(r["reasons"]) == 1 and "mW_0 differs from weights.network.mean.W_0" in r["reasons"][0]
    # a std changed, and a std added where the certificate has none
    for key, edit in (("dW_1", lambda a: a * np.float32(2)), ("db_0", None)):
        arr = dict(np.load(BENCH / "unstable_lds.npz"))
        arr[key] = edit(arr[key]) if edit else np.full(16, np.float32(0.1))
        np.savez(tmp_path / "unstable_lds.npz", **arr)
        c["barrier"]["system"]["sha256"]["weights"] = hashlib.sha256(
            (tmp_path / "unstable_lds.npz").read_bytes()).hexdigest()
        rejects(c, f"{key} differs from weights.network.std.{key[1:]}", system_path=str(tmp_path / TOML.name))
    (tmp_path / "unstable_lds.npz").write_bytes(b"not an npz")
    c["barrier"]["system"]["sha256"]["weights"] = hashlib.sha256(b"not an npz").hexdigest()
    rejects(c, "cannot read as NPZ", system_path=str(tmp_path / TOML.name))


@pytest.mark.parametrize("name", ["collision_avoidance", "unstable_lds_all", "pendulum"])
def test_npz_comparison_on_benchmarks(name):
    """0-d int64 dW_0 (collision_avoidance) and the fixed layer (unstable_lds_all) compare exactly."""
    s = load_system(str(BENCH / f"{name}.toml"))
    bnn = BNN.load(s.weights_path, s.n)
    net = network_json(bnn)
    N = network.parse_network(net, s.n)
    assert [[p, k] for p, k in N.bayes] == [[p, k] for p, k in bnn.bayes_index]
    reasons = []
    provenance.check_npz(N, s.weights_path.read_bytes(), reasons)
    assert reasons == []
    if net["fixed_layer"] is not None:
        net["fixed_layer"]["b"][0] = q(Fraction(net["fixed_layer"]["b"][0]) + 1)
        provenance.check_npz(network.parse_network(net, s.n), s.weights_path.read_bytes(), reasons)
        assert reasons and "mb differs" in reasons[0]
        net["fixed_layer"] = None
        with pytest.raises(Malformed):  # W_0 has 4 rows, not 2
            network.parse_network(net, s.n)


# ----------------------------------------------------------------------------- robustness

def test_junk_in_the_weights_section_never_crashes(cert):
    """Replace nodes of the weights section by junk (a sample): always a REJECT verdict."""
    junk = [None, 1.5, "x", [], {}, -1, True, "1/0", "1/3"]
    every = list(json_paths(cert["weights"], ("weights",), nodes_cap=6))
    rng = random.Random(7)
    sample = every[:12] + rng.sample(every[12:], 60)
    for n, path in enumerate(sample):
        c = copy.deepcopy(cert)
        node = c
        for k in path[:-1]:
            node = node[k]
        old = node[path[-1]]
        new = junk[n % len(junk)]
        if new == old or (new == "1/3" and path[-2:] == ("boxes", 0)):
            continue
        node[path[-1]] = new
        r = check_certificate(c)
        assert r["verdict"] == "REJECT", (path, new)
        assert not any(x.startswith("malformed certificate (") for x in r["reasons"]), (path, new, r["reasons"])
    c = copy.deepcopy(cert)
    del c["weights"]["network"]
    rejects(c, "weights: missing key 'network'")


def test_no_lie_bounding_box_rejects(cert):
    """The checker's own Lie bounding box is required (a polys domain has none)."""
    P = problem.build(cert)
    reasons, info = [], {}
    verdict.check_weights(cert, P, reasons, info, Work())
    assert reasons == [] and info["mass_claim"] == cert["weights"]["mass_lower_bound"]
    with pytest.raises(Malformed, match="needs the Lie bounding box"):
        verdict.check_weights(cert, dataclasses.replace(P, bbox=None), reasons, info, Work())


# ----------------------------------------------------------------------------- interval kernels

def test_interval_polynomial_encloses_exact_values():
    """PolySet (polynomials evaluated together, each monomial's range once, the coefficients
    aligned once, a constant or zero polynomial computed once): every value encloses its
    polynomial's exact values on the box, and equals idot over the (monomial range,
    coefficient) pairs of its terms; with inits (the cond test's remainders R0, R1), idot from
    init, which encloses the values plus the init's interval."""
    rng = random.Random(3)
    ctx = flint.fmpq_mpoly_ctx.get(("x", 2), "degrevlex")
    for trial in range(20):
        pw, polys, compiled = kernel.Powers(), [], []
        constant = {(0, 0): Fraction(rng.randint(-9, 9), rng.choice([3, 7, 2**40 + 1]))}
        for k in range(5):
            terms = {(i, j): Fraction(rng.randint(-9, 9), rng.choice([1, 3, 7, 10, 2**40 + 1]))
                     for i in range(5) for j in range(5) if i + j <= 5 and rng.random() < 0.6}
            terms = constant if k == 1 else {} if k == 3 else terms
            polys.append(terms)
            compiled.append(kernel.iv_poly(ctx.from_dict({m: flint.fmpq(c.numerator, c.denominator)
                                                          for m, c in terms.items() if c}), pw))
        box = []
        for _ in range(2):
            a = Fraction(rng.randint(-30, 30), rng.choice([7, 10, 3]))
            box.append((a, a + Fraction(rng.randint(0, 30), rng.choice([7, 10, 3]))))
        X = [arithmetic.span_interval(a, b) for a, b in box]
        ps = kernel.PolySet(compiled)
        powers = pw.compute(X)
        values = ps(powers)
        assert len(ps.const) >= 2 and len(values) == len(compiled)

        def monomial(slots):
            t = arithmetic.ONE if not slots else powers[slots[0]]
            for s_ in slots[1:]:
                t = arithmetic.imul(t, powers[s_])
            return t
        points = list(itertools.product(*box))
        points += [tuple(a + (b - a) * Fraction(rng.randint(0, 16), 16) for a, b in box) for _ in range(10)]
        inits = [arithmetic.span_interval(Fraction(rng.randint(-9, 0), 7), Fraction(rng.randint(0, 9), 3))
                 for _ in compiled]   # the remainder intervals of the cond test's parts
        with_inits = kernel.PolySet(compiled, inits)(powers)
        for terms, comp, value, init, v_init in zip(polys, compiled, values, inits, with_inits, strict=True):
            assert value == kernel.idot(arithmetic.ZERO, [(monomial(slots), c) for c, slots in comp])
            assert v_init == kernel.idot(init, [(monomial(slots), c) for c, slots in comp])
            lo, hi = (arithmetic.frac(e) for e in value)
            rlo, rhi = (arithmetic.frac(e) for e in init)
            ilo, ihi = (arithmetic.frac(e) for e in v_init)
            for x in points:
                v = sum(c * x[0] ** i * x[1] ** j for (i, j), c in terms.items())
                assert lo <= v <= hi and ilo <= v + rlo and v + rhi <= ihi, (trial, x)
    # even powers: the exact range, 0 included when the box straddles 0
    pw = kernel.Powers()
    sq = kernel.PolySet([kernel.iv_poly(ctx.from_dict({(2, 0): 1}), pw)])
    lo, hi = (arithmetic.frac(e) for e in sq(pw.compute([arithmetic.span_interval(Fraction(-1, 2), Fraction(1, 4)),
                                                          arithmetic.span_interval(Fraction(0), Fraction(0))]))[0])
    assert lo == 0 and hi == Fraction(1, 4)


def test_exact_power_tables_give_the_exact_interval_sums_rounded_once():
    """Powers.exact and PolySet.exact (a leaf whose ends are integers times one power of 2):
    each power's range is exact, and each polynomial's value is the exact interval-arithmetic
    sum (the monomials' ranges as exact interval products, each term's [min, max] of the four
    end products with its coefficient's interval, plus the init) rounded outward once, so it
    lies inside the mpf path's value (Powers.compute, imul) and contains every exact value on
    the box. Boxes with dyadic ends, with 53-bit ends, straddling 0, points; with infinite ends
    or ends finer than 2^-EXACT_MAX_EXP, ends_ints is None and table() gives the mpf powers."""
    rng = random.Random(11)
    ctx = flint.fmpq_mpoly_ctx.get(("x", 3), "degrevlex")
    F = arithmetic.frac

    def mul(x, y):
        t = [a * b for a in x for b in y]
        return min(t), max(t)
    checked = 0
    for trial in range(40):
        pw, polys, compiled = kernel.Powers(), [], []
        for k in range(4):
            terms = {m: Fraction(rng.randint(-9, 9), rng.choice([1, 3, 7, 2**40 + 1]))
                     for m in itertools.product(range(5), repeat=3) if sum(m) <= 5 and rng.random() < 0.3}
            terms = {(0, 0, 0): Fraction(5, 3)} if k == 3 else terms
            polys.append(terms)
            compiled.append(kernel.iv_poly(ctx.from_dict({m: flint.fmpq(c.numerator, c.denominator)
                                                          for m, c in terms.items() if c}), pw))
        inits = [arithmetic.span_interval(Fraction(rng.randint(-9, 0), 7), Fraction(rng.randint(0, 9), 3))
                 for _ in compiled]
        ps = kernel.PolySet(compiled, inits, powers=pw)
        box = []
        for _ in range(3):
            den = rng.choice([1, 4, 64, 2**20, 7, 10])     # 7 and 10: 53-bit ends
            a = Fraction(rng.randint(-40, 40), den)
            box.append((a, a if rng.random() < 0.2 else a + Fraction(rng.randint(1, 40), den)))
        X = [arithmetic.span_interval(a, b) for a, b in box]
        Xi = kernel.ends_ints(X)
        assert Xi is not None and pw.table(X, None) == pw.compute(X)
        table = pw.table(X, Xi)
        for (i, k), (lo, hi) in zip(pw.pairs, table[0], strict=True):    # the exact power ranges
            a, b = F(X[i][0]), F(X[i][1])
            ends = [a ** k, b ** k] + ([Fraction(0)] if a < 0 < b else [])
            assert Fraction(lo) * Fraction(2) ** (k * table[1]) == min(ends)
            assert Fraction(hi) * Fraction(2) ** (k * table[1]) == max(ends)
        exact, rounded = ps(table), ps(pw.compute(X))
        points = list(itertools.product(*box))
        for terms, comp, value, mpf_value, init in zip(polys, compiled, exact, rounded, inits, strict=True):
            lo, hi = F(init[0]), F(init[1])
            for c, slots in comp:
                m = (Fraction(1), Fraction(1))
                for s_ in slots:
                    i, k = pw.pairs[s_]
                    a, b = F(X[i][0]), F(X[i][1])
                    m = mul(m, (a ** k, b ** k) if k % 2 or a >= 0 else (b ** k, a ** k) if b <= 0
                            else (Fraction(0), max(-a, b) ** k))
                t = mul((F(c[0]), F(c[1])), m)
                lo, hi = lo + t[0], hi + t[1]
            once = (libmp.from_rational(lo.numerator, lo.denominator, 53, libmp.round_floor),
                    libmp.from_rational(hi.numerator, hi.denominator, 53, libmp.round_ceiling))
            assert value == once, trial
            assert F(mpf_value[0]) <= F(value[0]) and F(value[1]) <= F(mpf_value[1])
            for x in points:
                v = sum(c * x[0] ** i * x[1] ** j * x[2] ** k for (i, j, k), c in terms.items())
                assert F(value[0]) - F(init[0]) <= v <= F(value[1]) - F(init[1])
            checked += 1
    assert checked == 160
    # no common exponent: infinite ends, or ends finer than 2^-EXACT_MAX_EXP
    fine = libmp.from_man_exp(3, -kernel.EXACT_MAX_EXP - 2)
    for X in ([(libmp.fninf, libmp.fone)] * 3, [(libmp.fzero, fine)] * 3):
        assert kernel.ends_ints(X) is None
    assert kernel.ends_ints([(libmp.fzero, libmp.from_man_exp(3, -kernel.EXACT_MAX_EXP))] * 3) is not None


def test_interval_network_encloses_exact_values():
    rng = random.Random(5)
    rq = lambda: q(Fraction(rng.randint(-40, 40), rng.choice([8, 10, 3])))  # noqa: E731
    net = {"fixed_layer": {"W": [[rq() for _ in range(3)] for _ in range(2)], "b": [rq() for _ in range(3)]},
           "mean": {"W_0": [[rq() for _ in range(4)] for _ in range(3)], "b_0": [rq() for _ in range(4)],
                    "W_1": [[rq()] for _ in range(4)], "b_1": [rq()]},
           "std": {"W_0": [["0", "1/4", "0", "0"], ["0"] * 4, ["0"] * 4], "b_0": ["0", "0", "1/3", "0"],
                   "W_1": [["0"], ["1/2"], ["0"], ["0"]], "b_1": ["1/10"]}}
    N = network.parse_network(net, 2)
    assert N.bayes == [("W_0", 1), ("b_0", 2), ("W_1", 1), ("b_1", 0)]
    mean = {p: [Fraction(v) for v in N.mean[p]] for p in network.PARAMS}
    r = Fraction(3, 2)
    lo = [mean[p][k] - r * N.std[p][k] for p, k in N.bayes]
    hi = [mean[p][k] + r * N.std[p][k] for p, k in N.bayes]
    Wiv = network.iv_network(N, lo, hi)
    relu = lambda v: max(v, 0)  # noqa: E731

    def exact(x, w):
        prm = {p: list(mean[p]) for p in network.PARAMS}
        for (p, k), v in zip(N.bayes, w):
            prm[p][k] = v
        mW, mb = N.fixed
        h0 = [relu(mb[k] + sum(x[i] * mW[i][k] for i in range(2))) for k in range(3)]
        h1 = [relu(prm["b_0"][j] + sum(h0[i] * prm["W_0"][i * 4 + j] for i in range(3))) for j in range(4)]
        return prm["b_1"][0] + sum(h1[j] * prm["W_1"][j] for j in range(4))

    for trial in range(10):
        box = []
        for _ in range(2):
            a = Fraction(rng.randint(-20, 20), 10)
            box.append((a, a + Fraction(rng.randint(0, 10), 10)))
        U = network.iv_forward(N, Wiv, [arithmetic.span_interval(a, b) for a, b in box])
        ulo, uhi = arithmetic.frac(U[0]), arithmetic.frac(U[1])
        for x in itertools.product(*box):
            for w in itertools.product(*zip(lo, hi)):
                assert ulo <= exact(x, w) <= uhi, (trial, x, w)
        for _ in range(20):
            x = [a + (b - a) * Fraction(rng.randint(0, 8), 8) for a, b in box]
            w = [a + (b - a) * Fraction(rng.randint(0, 8), 8) for a, b in zip(lo, hi)]
            assert ulo <= exact(x, w) <= uhi


def test_rational_enclosure_is_outward():
    for v in (Fraction(1, 3), Fraction(-1, 3), Fraction(1, 10), Fraction(2**60 + 1), Fraction(-7, 2**80 * 3)):
        a, b = arithmetic.rat_interval(v)
        assert arithmetic.frac(a) <= v <= arithmetic.frac(b)
        assert arithmetic.frac(a) < arithmetic.frac(b)
    a, b = arithmetic.rat_interval(Fraction(3, 8))
    assert arithmetic.frac(a) == arithmetic.frac(b) == Fraction(3, 8)


# ----------------------------------------------------------------------------- helpers

def refine(cover, depth):
    """Split every leaf `depth` more times (the axes in turn, at midpoints), same reason."""
    root = [(Fraction(a), Fraction(b)) for a, b in cover["root"]]
    n, out, stack = len(root), [], [root]

    def sub(box, k, node):
        if k == depth:
            out.append(list(node))
            return
        d = k % n
        m = (box[d][0] + box[d][1]) / 2
        out.append(["s", d, q(m)])
        sub(box[:d] + [(box[d][0], m)] + box[d + 1:], k + 1, node)
        sub(box[:d] + [(m, box[d][1])] + box[d + 1:], k + 1, node)

    for node in cover["nodes"]:
        box = stack.pop()
        if node[0] == "s":
            d, at = node[1], Fraction(node[2])
            out.append(list(node))
            stack.append(box[:d] + [(at, box[d][1])] + box[d + 1:])
            stack.append(box[:d] + [(box[d][0], at)] + box[d + 1:])
        else:
            sub(box, 0, node)
    return {"root": cover["root"], "nodes": out}


@pytest.mark.slow   # 25 s: the shaping's bisection (the committed shaped boxes are checked by test_checker)
def test_shaped_box_with_inner_radius(made):
    """A box shaped per weight carries inner_radius: it must contain mean +- r*std."""
    c = copy.deepcopy(made["cert"])
    section, stats = certify_weights(c, made["system"], made["bnn"], log=quiet, shape=True)
    c["weights"] = section
    box = box0(c)
    if "inner_radius" not in box:
        pytest.skip("the shaped box did not beat S on this benchmark")
    r = accepts(c)
    assert r["box_radius"] == box["inner_radius"]
    bad = copy.deepcopy(c)
    box0(bad)["inner_radius"] = q(Fraction(box["inner_radius"]) * 2)
    assert check_certificate(bad)["verdict"] == "REJECT"
