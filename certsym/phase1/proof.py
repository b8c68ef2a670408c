"""Turn a hint (B, gamma) into exact claims, one SOS identity at a time: the set claims (B >= eps
on Theta, B <= -eps on every unsafe piece), the Lie claims of the sos route, and the barrier
section of the certificate that records them.

With B and gamma fixed to rationals every claim is an independent linear SDP. Each is
re-solved for a well-centred point (maximize a common lower eigenvalue bound s of all its
Gram matrices), then rounded, projected and proved PSD exactly (exact.py). The proof is found
in the scaled coordinates y = (x - c)/s and mapped back to x exactly: polynomials by
substitution, Gram matrices by the congruence M^T Q M, which preserves PSD.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import cvxpy as cp
import numpy as np
from tqdm import tqdm

from certsym import progress
from certsym.deadline import TimeLimitReached
from certsym.errors import CertsymError
from certsym.phase1 import exact as X
from certsym.phase1.sos_program import FixedPoly, LinPoly, SOSProgram, encode_monomials, solve
from certsym.poly import polynomial as P
from certsym.poly.polynomial import even_ceil, even_floor, rational_str

BITS = (20, 28, 36, 48, 64)
MARGIN = Fraction(1, 2 ** 15)        # eps of every claim (< search.T_MIN / 2)


@dataclass
class ExactSOS:
    """target - margin == s0 + sum_j sigma_j g_j + sum_k mu_k h_k, all exact (y coords)."""
    gram: tuple[list, list]                       # (basis, matrix) of s0
    multipliers: list[tuple[int, list, list]] = field(default_factory=list)   # (j, basis, Q)
    eq_multipliers: list[tuple[int, object]] = field(default_factory=list)   # (k, poly)
    min_eig: float = 0.0
    bits: int = 0


def _floats_of(fixed_poly) -> FixedPoly:
    return FixedPoly.from_floats(P.to_floats(fixed_poly), fixed_poly.context().nvars())


def prove_sos(target, ineqs, eqs, D: int, n: int, what: str) -> ExactSOS:
    """Exact SOS identity for `target` with the given constraints, or CertsymError."""
    progress.detail(what)
    prog = SOSProgram(n)
    sblock, sl = prog.scalar()
    s = sblock.var[0]
    parts = LinPoly()
    mult_info, eq_info, eig_cons = [], [], []
    for j, g in enumerate(ineqs):
        d = even_floor(D - P.total_degree(g))
        basis = P.monomials(n, d // 2)
        block, lin = prog.gram(encode_monomials(basis, n))
        eig_cons.append(block.var - s * np.eye(len(basis)) >> 0)
        mult_info.append((j, g, basis, block))
        parts = parts + lin.times(_floats_of(g))
    for k, h in enumerate(eqs):
        d = D - P.total_degree(h)
        if d < 0:
            continue
        basis = P.monomials(n, d)
        block, lin = prog.free(encode_monomials(basis, n))
        eq_info.append((k, h, basis, block))
        parts = parts + lin.times(_floats_of(h))
    main_basis = P.monomials(n, D // 2)
    qblock, ql = prog.gram(encode_monomials(main_basis, n))
    eig_cons.append(qblock.var - s * np.eye(len(main_basis)) >> 0)
    prog.identity(LinPoly.constant(_floats_of(target)) - parts - ql)
    base = prog.problem(cp.Maximize(s))
    bound = [s <= 1]
    for _, _, basis, block in eq_info:
        bound.append(cp.norm(block.var, "inf") <= 1e4)
    problem = cp.Problem(base.objective, base.constraints + eig_cons + bound)
    if not solve(problem, what):
        raise CertsymError(f"{what}: the SOS program has no accurate solution "
                           f"(solver status {problem.status})")
    margin = float(s.value)
    if margin <= 0:
        raise CertsymError(f"{what}: no strictly feasible SOS point (eigenvalue margin "
                           f"{margin:.3g} <= 0)")
    last = "no precision tried"
    for bits in BITS:
        result, last = _round_and_project(target, mult_info, eq_info, main_basis,
                                          qblock.var.value, n, bits)
        if result is not None:
            result.min_eig = margin
            result.bits = bits
            return result
    raise CertsymError(f"{what}: exact rounding failed at every precision up to "
                       f"{BITS[-1]} bits ({last}; eigenvalue margin {margin:.3g})")


def _round_and_project(target, mult_info, eq_info, main_basis, Qnum, n, bits):
    residual = target
    multipliers, eq_multipliers = [], []
    for j, g, basis, block in mult_info:
        Q = X.round_matrix(block.var.value, bits)
        if not X.is_psd(Q):
            return None, f"multiplier {j} not PSD after rounding at {bits} bits"
        residual = residual - X.gram_poly(basis, Q, n) * g
        multipliers.append((j, basis, Q))
    for k, h, basis, block in eq_info:
        mu = X.round_poly(dict(zip(basis, block.var.value)), n, bits)
        residual = residual - mu * h
        eq_multipliers.append((k, mu))
    Q = X.round_matrix(Qnum, bits)
    Q = X.project_gram(main_basis, Q, residual)
    if Q is None:
        return None, "residual outside the span of the Gram basis"
    if not X.is_psd(Q):
        return None, f"projected Gram matrix not PSD at {bits} bits"
    return ExactSOS((main_basis, Q), multipliers, eq_multipliers), ""


def to_x(sos: ExactSOS, center, scale, n: int) -> ExactSOS:
    """Map an exact identity in y = (x - c)/s to the same identity in x."""
    def gram(basis, Q):
        return basis, X.congruence(X.basis_change(basis, center, scale, n), Q)
    return ExactSOS(gram(*sos.gram),
                    [(j, *gram(b, Q)) for j, b, Q in sos.multipliers],
                    [(k, P.inverse_affine_substitution(mu, center, scale))
                     for k, mu in sos.eq_multipliers],
                    sos.min_eig, sos.bits)


def encode_gram(basis, Q) -> dict:
    return {"basis": [list(e) for e in basis], "matrix": X.matrix_strings(Q)}


def claim_json(sos: ExactSOS) -> dict:
    return {"sos": encode_gram(*sos.gram),
            "multipliers": [{"constraint": j, "gram": encode_gram(b, Q)}
                            for j, b, Q in sos.multipliers],
            "eq_multipliers": [{"constraint": k, "poly": P.encode(mu)}
                               for k, mu in sos.eq_multipliers]}


def barrier_section(system, prob, p, gamma_q, B_x, claims) -> dict:
    """The barrier section; p and gamma are None on the network route (level_set cover)."""
    section = {
        "system": system.system_table(),
        "sets": system.sets_table(),
        "level_set": "sos" if p is not None else "cover",
        "p": P.encode(p) if p is not None else None,
        "gamma": rational_str(gamma_q) if p is not None else None,
        "B": P.encode(B_x),
        "dynamics_models": [
            {"state": m.state, "f0": P.encode(m.F0), "f0_remainder": [rational_str(v) for v in m.R0],
             "f1": P.encode(m.F1), "f1_remainder": [rational_str(v) for v in m.R1],
             "box": [[rational_str(a), rational_str(b)] for a, b in m.box]}
            for m in prob.models],
        "claims": claims,
    }
    return section


def prove_set_claims(prob, B_y, log) -> list[dict]:
    """B >= eps on Theta and B <= -eps on every unsafe piece, exactly. A claim that fails
    at the degree of B is retried once with multipliers of two degrees more."""
    progress.phase("exact set claims (Theta, X_u)")
    n = prob.n
    D_set = even_ceil(prob.deg_B)
    eps = P.fmpq_of(MARGIN)

    def prove(target, ineqs, eqs, what):
        try:
            return prove_sos(target, ineqs, eqs, D_set, n, what)
        except TimeLimitReached:
            raise
        except CertsymError:
            return prove_sos(target, ineqs, eqs, D_set + 2, n, what)

    def prove_x(target, ineqs, eqs, what, frame):
        """In the problem's scaled coordinates, or else in a frame fitted to the set itself
        (a small unsafe ball far from the centre is ill-conditioned in the global one)."""
        try:
            return to_x(prove(target, ineqs, eqs, what), prob.center, prob.scale, n)
        except TimeLimitReached:
            raise
        except CertsymError:
            if frame is None:
                raise
        c, s = frame
        move = lambda g: P.affine_substitution(                               # noqa: E731
            P.inverse_affine_substitution(g, prob.center, prob.scale), c, s)
        log(f"  {what}: retried in a frame fitted to the set")
        return to_x(prove(move(target), [move(g) for g in ineqs], [move(h) for h in eqs], what),
                    c, s, n)

    claims = []
    sos = prove_x(B_y - eps, *prob.theta, "initial-set claim", _frame(prob.system.initial))
    claims.append({"kind": "initial", "margin": rational_str(MARGIN), **claim_json(sos)})
    frames = piece_frames(prob.system)
    for i, (ineqs, eqs) in enumerate(prob.pieces):
        sos = prove_x(-B_y - eps, ineqs, eqs, f"unsafe-piece {i} claim", frames[i])
        claims.append({"kind": "unsafe", "piece": i, "margin": rational_str(MARGIN),
                       **claim_json(sos)})
    return claims


def piece_boxes(system) -> list:
    """A bounding box of every unsafe piece within the domain (None where unknown), in
    certificate order; an outside_box region has one slab per face."""
    dom = system.domain.bounding_box()
    out = []
    for region in system.unsafe:
        if region.kind == "outside_box" and dom is not None:
            for i, (lo, hi) in enumerate(region.box):
                for a, b in ((dom[i][0], lo), (hi, dom[i][1])):
                    box = list(dom)
                    box[i] = (min(a, b), max(a, b))
                    out.append(box)
        else:
            out.extend([region.bounding_box()] * len(region.pieces(system.xs)))
    return out


def piece_frames(system) -> list:
    return [None if box is None else _frame_of_box(box) for box in piece_boxes(system)]


def _frame(region):
    box = region.bounding_box()
    return None if box is None else _frame_of_box(box)


def _frame_of_box(box):
    """Centre and half-widths (simple dyadics) of a box."""
    c = [Fraction(round((a + b) / 2 * 64), 64) for a, b in box]
    s = [Fraction(max(1, round((b - a) / 2 * 64)), 64) for a, b in box]
    return c, s


def prove_claims(prob, D_lie: int, B_y, gamma_q, log) -> list[dict]:
    """The set claims, then one exact Lie claim per vertex (e, delta0, delta1) of the sos route."""
    n = prob.n
    eps = P.fmpq_of(MARGIN)
    claims = prove_set_claims(prob, B_y, log)
    lie_ineqs, lie_eqs = prob.lie
    gq = P.fmpq_of(gamma_q)
    grads = [B_y.derivative(i) for i in range(n)]
    # with gamma = 0 the vertices e = -gamma and e = +gamma coincide: one claim each
    vertices = [v for v in prob.vertices if gamma_q != 0 or v.e_sign == 1]
    progress.phase(f"exact Lie claims ({len(vertices)})")
    for k, v in enumerate(tqdm(vertices, desc="exact Lie claims", unit="claim",
                               leave=False, disable=None)):
        L = P.context(n).from_dict({})
        for i in range(n):
            s = P.fmpq_of(prob.scale[i])
            F1 = prob.F1y[i] + P.fmpq_of(v.delta1[i]) / s
            G = prob.F0y[i] + P.fmpq_of(v.delta0[i]) / s + F1 * (prob.py + v.e_sign * gq)
            L = L + grads[i] * G
        sos = prove_sos(L - eps, lie_ineqs, list(lie_eqs) + [B_y], D_lie, n,
                        f"Lie claim at vertex {k}")
        lam = [mu for j, mu in sos.eq_multipliers if j == len(lie_eqs)]
        sos.eq_multipliers = [(j, mu) for j, mu in sos.eq_multipliers if j < len(lie_eqs)]
        lam_y = lam[0] if lam else P.context(n).from_dict({})
        sx = to_x(sos, prob.center, prob.scale, n)
        lam_x = P.inverse_affine_substitution(lam_y, prob.center, prob.scale)
        claims.append({"kind": "lie", "e": rational_str(v.e_sign * gamma_q),
                       "delta0": [rational_str(d) for d in v.delta0],
                       "delta1": [rational_str(d) for d in v.delta1],
                       "lambda": P.encode(lam_x), "margin": rational_str(MARGIN),
                       **claim_json(sx)})
    log(f"  proved {len(claims)} SOS identities exactly")
    return claims
