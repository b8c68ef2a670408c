"""Refutations: checked counterexamples to "W(R) is safe" (docs/CERTIFICATE.md, "Refutations
(format certsym-refutation, version 1)"). Untrusted: the trusted checker re-verifies the file.

1. Search (float simulation, tools/simulate.py): a constant weight vector w in
   W(R) = mu +- R sigma (the mean for R = 0, else a vertex: the vertices that make u extreme
   at points of an adversarial trajectory, then random ones) and a start x0 in Theta whose
   closed loop enters X_u.
2. Proof: a validated enclosure of that trajectory from the exact rational x0, step by step
   with the trusted checker's own step (checker/enclosure.py): an a-priori box E_k
   (X_k + [0, h] F(E_k) inside E_k), then a Taylor step of order p where every ReLU sign is
   fixed over E_k, or a first-order step of tiny length across a switching surface. The step
   size comes from the Taylor coefficients at X_k (Jorba-Zou), cut so that E_k keeps its ReLU
   signs; an unsafe piece with an equality on a state of constant rate (collision's y == 0
   with y' = -1) is reached at its exact time.
3. The file is checked by the trusted checker and only then written (atomically).
"""

from __future__ import annotations

import json
import math
import time
from fractions import Fraction

import numpy as np

from certsym.checker import enclosure as CE, refutation as CR
from certsym.checker.arithmetic import ARB_PRECS, MAX_ORDER, arb_ball, arb_precision
from certsym.checker.values import Malformed
from certsym.errors import CertsymError, NotCertified
from certsym.io.certificate import atomic_write_text, relative_system_file, validate_exact
from certsym.phase2.section import network_json
from certsym.poly.polynomial import rational_str
from certsym.tools.simulate import (adversarial_starts, find_adversarial_trajectory, first_hit,
                                    region_membership, simulate, vertex_candidates)

PREC = 128              # arb precision of the enclosure (bits)
ORDER = 16              # Taylor order of the smooth steps
TOLS = (Fraction(1, 2 ** 64), Fraction(1, 2 ** 110))   # target sizes of the last Taylor term per step, tried in turn
CROSS_H = Fraction(1, 2 ** 50)  # below this a switching surface is crossed by a first-order step
MAX_STEPS = 20_000


# ----------------------------------------------------------------------------- exact data

def parse_radius(system, text) -> Fraction:
    """--radius: 'mean' (R = 0), 'paper' (the system file's r_S, as its decimal) or a number."""
    if text in (None, "mean"):
        return Fraction(0)
    if text == "paper":
        if "r_S" not in system.paper:
            raise CertsymError(f"{system.name}: the system file has no [paper] r_S")
        return Fraction(repr(float(system.paper["r_S"])))
    try:
        r = Fraction(str(text))        # "2.3", 2.3 and Fraction(23, 10) alike: 23/10
    except (ValueError, ZeroDivisionError):
        raise CertsymError(f"--radius: expected a number, 'paper' or 'mean', got {text!r}") from None
    if r < 0:
        raise CertsymError(f"--radius: expected a radius >= 0, got {text!r}")
    return r


def vertex(bnn, R: Fraction, signs) -> list[Fraction]:
    """The exact weights mu + s_k R sigma_k (s_k = +-1; signs None: the mean)."""
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    if signs is None:
        return list(mu)
    return [m + int(s) * R * d for m, s, d in zip(mu, signs, sd)]


def _signs_of(bnn, prm: dict) -> np.ndarray:
    """The vertex signs of full parameter arrays (from simulate.vertex_candidates)."""
    return np.array([1 if prm[p].ravel()[i] >= bnn.mean[p].ravel()[i] else -1 for p, i in bnn.bayes_index])


def header(system, bnn, R: Fraction, w: list, x0: list, prec: int = PREC) -> dict:
    return {"format": CR.FORMAT, "version": CR.VERSION, "system": system.system_table(),
            "network": network_json(bnn), "bayes_index": [[p, i] for p, i in bnn.bayes_index],
            "radius": rational_str(R), "w": [rational_str(v) for v in w],
            "x0": [rational_str(v) for v in x0], "prec": prec, "steps": []}


def rational_start(P: CR.Refutation, x0) -> list[Fraction]:
    """A rational point near the float x0 inside Theta (6 decimals, moved inside a box Theta)."""
    q = [Fraction(round(float(v), 6)).limit_denominator(10 ** 6) for v in x0]
    init = P.initial
    if init.kind == "box":
        for i, ((lo, hi), v) in enumerate(zip(init.box, q)):
            a = Fraction(math.ceil(lo[1] * 10 ** 6), 10 ** 6)     # >= the raw lower bound
            b = Fraction(math.floor(hi[0] * 10 ** 6), 10 ** 6)
            if a <= b:
                q[i] = min(max(v, a), b)
    elif init.kind == "ball" and not init.has([(v, v) for v in q]):   # pull a boundary point in
        c = [(lo + hi) / 2 for lo, hi in init.center]
        q = [ci + (v - ci) * Fraction(999, 1000) for ci, v in zip(c, q)]
        q = [Fraction(round(float(v), 6)).limit_denominator(10 ** 6) for v in q]
    return q


# ----------------------------------------------------------------------------- float search

def candidates(system, bnn, R: Fraction, rng, samples: int, t_final: float, log):
    """Yield (label, signs or None, x0, t_hit): constant weights in W(R) (the mean for R = 0)
    whose float closed loop from x0 in Theta reaches X_u."""
    in_domain = region_membership(system.domain, system.xs, tol=0)
    unsafe = [region_membership(r, system.xs, tol=0) for r in system.unsafe]
    starts = adversarial_starts(system.initial, rng, samples)
    starts = starts[in_domain(starts)]
    if R == 0:
        control = lambda t, x: bnn.forward(x[None])[0]  # noqa: E731
        for x0 in starts:
            hit = first_hit(system, control, x0, t_final, unsafe)
            if hit is not None:
                yield "the mean weights", None, x0, hit[1]
        return
    hit = find_adversarial_trajectory(system, bnn, float(R), rng, k=samples, t_final=t_final)
    if hit is None:
        log(f"  no adversarial trajectory in W({float(R):.6g}); trying random vertices")
        points = [starts[0]]
    else:
        x0, x_hit, strategy = hit
        log(f"  adversarial hit ({strategy}) from {np.round(x0, 4).tolist()} at {np.round(x_hit, 4).tolist()}")
        _, path = simulate(system, lambda t, x: bnn.forward(x[None])[0], x0, t_final, n_points=40)
        points = [x0, x_hit] + list(path[:: max(1, len(path) // 8)])
        starts = np.vstack([x0[None], starts])
    seen = set()
    for label, prm in vertex_candidates(bnn, R, points, rng):
        s = _signs_of(bnn, prm)
        if s.tobytes() in seen:
            continue
        seen.add(s.tobytes())
        prm = bnn.params_from_vector(np.array([float(v) for v in vertex(bnn, R, s)]))
        control = lambda t, x, prm=prm: bnn.forward(x[None], prm)[0]  # noqa: E731
        for x0 in starts[:8]:
            hit = first_hit(system, control, x0, t_final, unsafe)
            if hit is not None:
                yield label, s, x0, hit[1]
                break


# ----------------------------------------------------------------------------- the enclosure

def _log2_floor(q: Fraction) -> int:
    """floor(log2(q)) of a positive rational, exactly."""
    k = q.numerator.bit_length() - q.denominator.bit_length()
    return k - 1 if Fraction(2) ** k > q else k


def _round_out(box, bits: int = 12, keep=()) -> list:
    """Each interval outward to a dyadic grid about 2^-bits of its width (points kept exact;
    so are the coordinates in keep)."""
    out = []
    for i, (lo, hi) in enumerate(box):
        if lo == hi or i in keep:
            out.append((lo, hi))
            continue
        g = Fraction(2) ** (_log2_floor(hi - lo) - bits)
        out.append((math.floor(lo / g) * g, math.ceil(hi / g) * g))
    return out


def _dyadic_down(h: Fraction, bits: int = 20) -> Fraction:
    g = Fraction(2) ** (_log2_floor(h) - bits)
    return max(math.floor(h / g), 1) * g


def _apriori(P: CR.Refutation, X, h: Fraction, tol: Fraction):
    """An a-priori box E with X + [0, h] F(E) inside E (verified), and its ReLU signs; or None."""
    L, keep = P.loop, set(P.loop.exact)
    try:
        A, _, _ = CE.enclose_step(L, h, 1, X, X, image=False)
        E = A
        for _ in range(8):
            grow = [Fraction(0) if i in keep else (b - a) / 8 + (abs(a) + abs(b) + 1) * tol
                    for i, (a, b) in enumerate(E)]
            E = _round_out([(a - d, b + d) for (a, b), d in zip(E, grow)], 6, keep)
            A, _, signs = CE.enclose_step(L, h, 1, E, X, image=False)
            if CE.subset(A, E):
                # try the tighter box A itself (monotone in exact arithmetic; re-verified)
                E2 = _round_out(A, 6, keep)
                A2, _, s2 = CE.enclose_step(L, h, 1, E2, X, image=False)
                return (E2, s2) if CE.subset(A2, E2) else (E, signs)
            E = [(min(a, c), max(b, d)) for (a, b), (c, d) in zip(E, A)]
    except ArithmeticError:
        pass
    return None


def _taylor_size(P: CR.Refutation, X, p: int):
    """max_i |c_j,i| at the midpoint of X for j = p - 1, p (for the step size), or None."""
    try:
        mid = [arb_ball((a + b) / 2, (a + b) / 2) for a, b in X]
        _, signs = CE.forward(P.loop, mid)
        if 0 in signs:
            return None
        c = CE.taylor(CE.closed_loop(P.loop, signs), mid, p + 1)
        return [max(float(abs(c[i][j].mid())) for i in range(P.n)) for j in (p - 1, p)]
    except ArithmeticError:
        return None


def _width(box) -> float:
    return max(float(b - a) for a, b in box)


def _usable(P: CR.Refutation, r) -> bool:
    """An a-priori box (and signs) from _apriori that a smooth step can use."""
    return r is not None and 0 not in r[1] and CR.in_domain_or_unsafe(r[0], P)


def enclose(P: CR.Refutation, t_end: Fraction | None, t_max: float, log, order: int = ORDER,
            tol: Fraction = TOLS[0], h_max: float = 0.25):
    """The steps of a validated enclosure from P.x0 until the box lies in an unsafe piece (at
    exactly t_end when given). Raises NotCertified when it cannot be completed. Runs inside
    arb_precision(P.prec)."""
    X, t, steps, n_cross = P.x0, Fraction(0), [], 0
    while True:
        if t_end is None and any(pc.has(X) for pc in P.pieces):
            break
        if t_end is not None and t == t_end:
            if any(pc.has(X) for pc in P.pieces):
                break
            raise NotCertified(f"at t = {float(t):.6g} the box {CR.box_text(X)} is not inside X_u")
        if float(t) > t_max or len(steps) >= MAX_STEPS:
            raise NotCertified(f"no box inside X_u by t = {float(t):.6g} ({len(steps)} steps)")
        sizes = _taylor_size(P, X, order)
        if sizes is not None:
            h_tay = min((float(tol) / max(a, 1e-300)) ** (1 / j) for a, j in zip(sizes, (order - 1, order)))
            h = Fraction(min(h_tay, h_max))
        else:
            h = CROSS_H
        if t_end is not None:
            h = min(h, t_end - t)
        h = _dyadic_down(h) if t_end is None or h < t_end - t else h
        step = _smooth_step(P, X, h, order, tol) if sizes is not None else None
        if step is None:
            step = _cross_step(P, X, t_end - t if t_end is not None else None, tol)
            n_cross += 1
            if step is None:
                raise NotCertified(f"no enclosure step from t = {float(t):.6g}, box {CR.box_text(X)}")
        hk, p, E, T = step
        Xn = _round_out(T, 12)
        steps.append({"h": rational_str(hk), "order": p,
                      "E": [[rational_str(a), rational_str(b)] for a, b in E],
                      "X": [[rational_str(a), rational_str(b)] for a, b in Xn]})
        X, t = Xn, t + hk
        if len(steps) % 200 == 0:
            log(f"  step {len(steps)}: t = {float(t):.6g}, width {_width(X):.3g}")
        if _width(X) > 1e-3:
            raise NotCertified(f"the enclosure grew to width {_width(X):.3g} at t = {float(t):.6g}")
    return steps, t, n_cross


def _smooth_step(P: CR.Refutation, X, h: Fraction, p: int, tol: Fraction):
    """A Taylor step of order p, h cut until E keeps every ReLU sign and lies in Psi u X_u
    (then lengthened by bisection towards the first failing h). None when h gets below CROSS_H."""
    ok = bad = None
    while h >= CROSS_H:
        r = _apriori(P, X, h, tol)
        if _usable(P, r):
            ok = (h, r[0])
            break
        bad, h = h, h / 2
    if ok is None:
        return None
    if bad is not None:              # bisection between ok and bad: approach the surface
        lo, hi = ok[0], bad
        for _ in range(5):
            mid = _dyadic_down((lo + hi) / 2)
            if not lo < mid < hi:
                break
            r = _apriori(P, X, mid, tol)
            if _usable(P, r):
                lo, ok = mid, (mid, r[0])
            else:
                hi = mid
    h, E = ok
    try:
        _, T, _ = CE.enclose_step(P.loop, h, p, E, X)
    except ArithmeticError:
        return None
    return h, p, E, T


def _cross_step(P: CR.Refutation, X, remaining, tol: Fraction):
    """A first-order step across a switching surface: the shortest h = CROSS_H * 2^k after
    which the end box has every ReLU sign fixed."""
    h = CROSS_H
    for _ in range(60):
        if remaining is not None and h > remaining:
            h = remaining
        r = _apriori(P, X, h, tol)
        if r is not None and CR.in_domain_or_unsafe(r[0], P):
            try:
                _, T, _ = CE.enclose_step(P.loop, h, 1, r[0], X)
                _, signs = CE.forward(P.loop, [arb_ball(*b) for b in T])
            except ArithmeticError:
                return None
            if 0 not in signs or h == remaining:
                return h, 1, r[0], T
        if h == remaining:
            return None
        h *= 2
    return None


def exact_hit_time(P: CR.Refutation, x0) -> list[Fraction]:
    """Times at which an equality of an unsafe piece, affine in one state of constant rate,
    holds exactly (collision: y == 0 with y' = -1 from y = 5: t = 5)."""
    out, rates = [], P.loop.exact
    for pc in P.pieces:
        for kind, g in getattr(pc, "rels", []):
            if kind != "eq":
                continue
            used = {i for m in g for i, k in enumerate(m) if k}
            if len(used) != 1 or any(sum(m) > 1 for m in g):
                continue
            i = used.pop()
            if i not in rates or rates[i] == 0:
                continue
            a = sum(c for m, c in g.items() if sum(m) == 1)
            b = sum(c for m, c in g.items() if sum(m) == 0)
            t = (-b / a - x0[i]) / rates[i]
            if t > 0:
                out.append(t)
    return sorted(out)


# ----------------------------------------------------------------------------- the command

def refute(system, bnn, R: Fraction, out=None, rng=None, log=print, samples: int = 100,
           t_final: float = 10.0, order: int = ORDER, prec: int = PREC, max_candidates: int = 6,
           system_file: str | None = None) -> tuple[dict, dict]:
    """Search, enclose and check a refutation of "W(R) is safe"; write it to `out` (atomically)
    when given. Returns the file's dict (meta: weights, hit_time, steps, crossing_steps, times)
    and the checker's verdict (REFUTED). NotCertified when no candidate yields one."""
    if R > 0 and bnn.n_bayes == 0:
        raise CertsymError(f"{system.name}: the network has no Bayesian weights")
    if not 2 <= order <= MAX_ORDER:
        raise CertsymError(f"--order: expected 2 to {MAX_ORDER}, got {order}")
    if not ARB_PRECS[0] <= prec <= ARB_PRECS[1]:
        raise CertsymError(f"--prec: expected {ARB_PRECS[0]} to {ARB_PRECS[1]} bits, got {prec}")
    # before any search: the checker's enclosure must be able to read the closed loop (a
    # negative power, like bicycle_steering_box's u/cos(x3)**2, is not supported)
    try:
        CR.load(header(system, bnn, R, vertex(bnn, R, None), [Fraction(0)] * system.n, prec), None, [], {})
    except Malformed as exc:
        raise CertsymError(f"{system.name}: the refutation checker cannot enclose this closed loop: {exc}") from None
    rng = np.random.default_rng(0) if rng is None else rng
    t0 = time.time()
    failures = []
    for k, (label, signs, x0f, t_hit) in enumerate(candidates(system, bnn, R, rng, samples, t_final, log)):
        if k >= max_candidates:
            break
        ref = header(system, bnn, R, vertex(bnn, R, signs), [Fraction(0)] * system.n, prec)
        x0 = rational_start(CR.load(ref, None, [], {}), x0f)
        ref["x0"] = [rational_str(v) for v in x0]
        reasons: list = []
        P = CR.load(ref, None, reasons, {})
        if reasons:
            failures.append(f"{label}: {'; '.join(reasons)}")
            continue
        t_ends = exact_hit_time(P, x0)
        t_end = min(t_ends, key=lambda t: abs(float(t) - t_hit)) if t_ends else None
        log(f"  {label}: float hit from {[float(v) for v in x0]} at t ~ {t_hit:.4g}"
            + (f" (equality reached at exactly t = {t_end})" if t_end is not None else "") + "; enclosing")
        steps = None
        for tol in TOLS:
            try:
                with arb_precision(P.prec):
                    steps, t, n_cross = enclose(P, t_end, 2 * t_hit + 1, log, order, tol)
                break
            except NotCertified as exc:
                err = str(exc)
                log(f"    failed (Taylor term tolerance 2^{math.log2(tol):.0f}): {err}")
        if steps is None:
            failures.append(f"{label}: {err}")
            continue
        ref["steps"] = steps
        ref["meta"] = {"weights": label, "hit_time": f"{float(t):.10g}", "steps": len(steps),
                       "crossing_steps": n_cross, "time_generate_s": round(time.time() - t0, 2),
                       "system_file": system_file or str(system.source_path)}
        validate_exact({key: v for key, v in ref.items() if key != "meta"}, "refutation")
        tc = time.time()
        verdict = CR.check_refutation(ref, str(system.source_path))
        ref["meta"]["time_check_s"] = round(time.time() - tc, 2)
        if verdict["verdict"] != "REFUTED":
            failures.append(f"{label}: the refutation fails its own check ({'; '.join(verdict['reasons'][:3])})")
            continue
        if out is not None:
            ref = relative_system_file(ref, out)
            atomic_write_text(out, json.dumps(ref, indent=1) + "\n")
        return ref, verdict
    what = "the mean weights" if R == 0 else f"constant weights in W({float(R):.6g})"
    raise NotCertified(f"{system.name}: no checked refutation with {what}: "
                       + ("; ".join(failures) if failures else "the float search found no trajectory into X_u"))
