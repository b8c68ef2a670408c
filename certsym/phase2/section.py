"""The weights section of a certificate: phase 2 on a phase-1 certificate (certify_weights: the
first box S or a shaped box, its cover and mass) and its extension by more disjoint boxes
(extend_weights: the union by branch and bound, or the paper's sampled boxes, in unions.py)."""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np

from certsym.checker.network import decimal_down, mass_text
from certsym.errors import CertsymError, NotCertified
from certsym.phase2 import unions
from certsym.phase2.cover import Cover, build_cover, cover_root, encode_cover
from certsym.phase2.leaf_tests import LeafTests
from certsym.phase2.mass import box_mass_lower, radius_mass_lower, short_lower
from certsym.phase2.network_bounds import weight_box
from certsym.phase2.radius import find_radius, sensitivities, shape_box
from certsym.poly import polynomial as P

_q = P.rational_str
WEIGHT_SETS = ("box", "union", "sampled")


def network_json(bnn) -> dict:
    ex = bnn.to_json_exact()
    fixed = None if ex["mW"] is None else {"W": ex["mW"], "b": ex["mb"]}
    return {"fixed_layer": fixed, "mean": ex["mean"], "std": ex["std"]}


def certify_weights(cert: dict, system, bnn, target: str = "state-wise", log=print,
                    max_boxes: int = 200_000, r_max: float = 8.0,
                    time_budget: float | None = None, shape: bool = True, feedback=None,
                    weight_set: str = "box", keep_uniform: bool = False, beat=None, r_lo=Fraction(0),
                    **set_options) -> dict:
    """Phase 2 on a phase-1 certificate: the largest verified box S = mu +- r sigma, the
    shaped box around it when that has more mass (unless keep_uniform: S stays the first box,
    with its own cover, and the shaped box's mass is only reported), and with weight_set
    "union" or "sampled" more disjoint boxes (extend_weights). time_budget: seconds (None: no
    limit; the bisection's and the shaping's step counts stop them). beat: a mass found before
    (the bisection stops when S cannot beat it, find_radius). r_lo: a radius already verified
    (find_radius starts there). Returns (section, stats)."""
    if weight_set not in WEIGHT_SETS:
        raise CertsymError(f"unknown weight set {weight_set!r} ({', '.join(WEIGHT_SETS)})")
    if target not in ("state-wise", "tube"):
        raise CertsymError(f"unknown target {target!r} (state-wise or tube)")
    if bnn.n_bayes == 0:
        raise CertsymError(f"{system.name}: the network has no Bayesian weights")
    t0 = time.time()
    deadline = None if time_budget is None else t0 + time_budget
    tests = leaf_tests_for(cert, system, target)
    root = cover_root(system)
    r, cover = find_radius(tests, bnn, root, log, r_max=r_max, max_boxes=max_boxes,
                           deadline=deadline, feedback=feedback, beat=beat, r_lo=r_lo)
    W = weight_box(bnn, r)
    mass = mass_S = radius_mass_lower(r, bnn.n_bayes)
    box = {"radius": _q(r)}
    shaped, unused = None, None
    if (shape and (deadline is None or time.time() < deadline) and cover.level_points is not None
            and len(cover.level_points)):
        shaped = shape_box(tests, bnn, root, r, cover.level_points, log, max_boxes, deadline=deadline)
    if shaped is not None and shaped[2] > mass and keep_uniform:
        unused = shaped[2]
        log(f"  --keep-uniform: the first box stays S = mu +- {decimal_down(r, 4)} sigma (mass >= {mass_text(mass)}); "
            f"the shaped box, not kept, has mass >= {mass_text(unused)}")
    elif shaped is not None and shaped[2] > mass:
        W, cover, mass, r_inner = shaped
        box = {"inner_radius": _q(r_inner)}
    claimed = short_lower(mass)
    section = {
        "target": target,
        "network": network_json(bnn),
        "bayes_index": [[p, i] for p, i in bnn.bayes_index],
        "boxes": [{**box, "lo": [_q(v) for v in W.exact_lo], "hi": [_q(v) for v in W.exact_hi],
                   "cover": encode_cover(cover, target)}],
        "mass_lower_bound": _q(claimed),
    }
    stats = {"target": target, "mass_float": float(claimed),
             "box_radius_float": float(Fraction(box.get("radius", box.get("inner_radius")))),
             "shaped": "inner_radius" in box, "uniform_r_float": float(r),
             "mass_uniform_S_float": float(short_lower(mass_S)),
             "uniform_r": _q(r), "mass_uniform_S": _q(short_lower(mass_S)), "mass_first_box": _q(claimed),
             "keep_uniform": keep_uniform, "mass_shaped_not_kept": None if unused is None else _q(short_lower(unused)),
             "weight_set": "box", "boxes": 1, "mass_core_float": float(claimed),
             **_leaf_stats(section), "time_phase2_s": round(time.time() - t0, 2)}
    if weight_set != "box":
        section, stats = extend_weights(cert, section, stats, system, bnn, weight_set, log=log,
                                        max_boxes=max_boxes, core_cover=cover, **set_options)
    return section, stats


def leaf_tests_for(cert, system, target):
    lie_ineqs, _ = system.lie_region()
    return LeafTests(cert["barrier"], system.n, [P.from_sympy(g, system.xs) for g in lie_ineqs],
                     target)


def _leaf_stats(section) -> dict:
    counts = {}
    for b in section["boxes"]:
        for node in b["cover"]["nodes"]:
            if node[0] == "l":
                counts[node[1]] = counts.get(node[1], 0) + 1
    return {"cover_leaves": sum(counts.values()), "leaf_reasons": counts}


def _cover_leaves(box: dict) -> int:
    return _leaf_stats({"boxes": [box]})["cover_leaves"]


def extend_weights(cert, section, stats, system, bnn, weight_set: str = "union", log=print,
                   max_boxes: int = 200_000, core_cover: Cover | None = None,
                   budget: float | None = None, delta: Fraction = Fraction(1, 2), samples: int = 200,
                   seed: int = 0, leaf_budget: int | None = None, max_tests: int | None = None):
    """More disjoint verified boxes beside the section's first box (the core): "union" by
    branch and bound in weight space, "sampled" by the paper's Algorithm 1 (unions.py).
    The mass claim becomes the sum of the boxes' lower bounds. budget: seconds (None: no
    limit); max_tests: weight boxes the union may test (None: no limit)."""
    t0 = time.time()
    if leaf_budget is None:
        # about 10 s of checking in all (measured: 0.24 ms per leaf in 2-D, 0.37 ms in 4-D)
        leaf_budget = int(40_000 * (3 / max(system.n, 3)) ** 2)
    target = section["target"]
    tests = leaf_tests_for(cert, system, target)
    root = cover_root(system)
    first = section["boxes"][0]
    lo = [Fraction(v) for v in first["lo"]]
    hi = [Fraction(v) for v in first["hi"]]
    core_leaves = _cover_leaves(first)
    if weight_set == "union" and core_leaves >= leaf_budget:
        # the union's boxes must fit in leaf_budget together with the core's leaves: none can
        log(f"  the first box's cover has {core_leaves} leaves, the union's leaf budget is "
            f"{leaf_budget}: no box can be added")
        return section, stats
    if core_cover is None:
        core_cover = build_cover(tests, bnn, weight_box(bnn, lo_vec=lo, hi_vec=hi), root, max_boxes)
        if not core_cover.complete:
            raise NotCertified("the first weight box no longer verifies")
    if core_cover.level_points is None or not len(core_cover.level_points):
        log("  no leaf needs the network: nothing to gain from more boxes")
        return section, stats
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    mass = box_mass_lower(lo, hi, mu, sd)
    if mass > 1 - Fraction(1, 10**6):
        log("  the first box has mass > 1 - 1e-6: not worth more boxes")
        return section, stats
    deadline = None if budget is None else t0 + budget
    if weight_set == "union":
        g = sensitivities(bnn, core_cover.level_points)
        extra = unions.grow_union(tests, bnn, root, (lo, hi, core_cover), g, log, max_boxes,
                                  deadline, leaf_budget=leaf_budget, max_tests=max_tests)
    elif weight_set == "sampled":
        extra = unions.sampled_boxes(tests, bnn, root, delta, samples, np.random.default_rng(seed),
                                     log, max_boxes, deadline, leaf_budget=leaf_budget,
                                     avoid=[(lo, hi, None)])
    else:
        raise CertsymError(f"unknown weight set {weight_set!r} (union or sampled)")
    for lo_v, hi_v, _ in extra:
        mass += box_mass_lower(lo_v, hi_v, mu, sd)
    claimed = short_lower(mass)
    section = dict(section)
    section["boxes"] = [first] + [{"lo": [_q(v) for v in lo_v], "hi": [_q(v) for v in hi_v],
                                   "cover": encode_cover(c, target)} for lo_v, hi_v, c in extra]
    if claimed > Fraction(section["mass_lower_bound"]):
        section["mass_lower_bound"] = _q(claimed)
    stats = {**stats, "weight_set": weight_set, "boxes": len(section["boxes"]),
             "mass_float": float(Fraction(section["mass_lower_bound"])), **_leaf_stats(section),
             "time_phase2_s": round(stats.get("time_phase2_s", 0) + time.time() - t0, 2),
             "time_union_s": round(time.time() - t0, 2)}
    return section, stats
