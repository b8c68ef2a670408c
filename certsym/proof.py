"""Turn the search's hint (B, gamma) into exact claims, one SOS identity at a time.

With B and gamma fixed to rationals every claim is an independent linear SDP. Each is
re-solved for a well-centred point (maximize a common lower eigenvalue bound s of all its
Gram matrices), then rounded, projected and proved PSD exactly (exact.py). The proof is found
in the scaled coordinates y = (x - c)/s and mapped back to x exactly: polynomials by
substitution, Gram matrices by the congruence M^T Q M, which preserves PSD.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from . import exact as X
from . import polynomial as P
from .errors import CertsymError
from .sos import FixedPoly, LinPoly, SOSProgram, encode_monomials, solve

BITS = (20, 28, 36, 48, 64)


def even_floor(d: int) -> int:
    return max(0, d - (d % 2))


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
