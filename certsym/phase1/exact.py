"""From numerical SOS hints to exact proofs: rounding, projection, exact PSD.

A numerical Gram matrix is a hint. It becomes a proof in three steps:
1. round the multipliers (Gram matrices of the SOS multipliers, free polynomials) to dyadic
   rationals and compute the exact residual r = target - sum sigma_j g_j - sum mu_k h_k;
2. project the rounded main Gram matrix onto the affine space {Q : z^T Q z = r} exactly
   (Peyrl-Parrilo: the space decouples per monomial m; spread the defect of m evenly over
   the entries (i, j) with z_i z_j = m);
3. prove every Gram matrix PSD exactly (LDL^T over the rationals with diagonal pivoting).
"""

from __future__ import annotations


import flint
import numpy as np

from certsym.poly import polynomial as P


def round_dyadic(value: float, bits: int) -> flint.fmpq:
    scale = 1 << bits
    return flint.fmpq(int(round(float(value) * scale)), scale)


def round_matrix(Q: np.ndarray, bits: int) -> list[list[flint.fmpq]]:
    Q = (np.asarray(Q, float) + np.asarray(Q, float).T) / 2
    m = Q.shape[0]
    out = [[None] * m for _ in range(m)]
    for i in range(m):
        for j in range(i, m):
            out[i][j] = out[j][i] = round_dyadic(Q[i, j], bits)
    return out


def round_poly(terms_codes: dict, n: int, bits: int):
    return P.context(n).from_dict({e: round_dyadic(v, bits) for e, v in terms_codes.items()
                                   if round_dyadic(v, bits) != 0})


def gram_poly(basis: list[tuple[int, ...]], Q, n: int):
    """z^T Q z exactly (dict accumulation, then one flint polynomial)."""
    acc: dict[tuple[int, ...], flint.fmpq] = {}
    m = len(basis)
    for i in range(m):
        bi = basis[i]
        for j in range(i, m):
            q = Q[i][j]
            if q == 0:
                continue
            e = tuple(a + b for a, b in zip(bi, basis[j]))
            acc[e] = acc.get(e, 0) + (q if i == j else 2 * q)
    return P.context(n).from_dict({e: c for e, c in acc.items() if c != 0})


def project_gram(basis, Q, residual) -> list[list[flint.fmpq]] | None:
    """Exact orthogonal projection of symmetric Q onto {Q : z^T Q z == residual}.

    None when the residual has a monomial that no product z_i z_j reaches.
    """
    m = len(basis)
    pairs: dict[tuple[int, ...], list[tuple[int, int]]] = {}
    for i in range(m):
        for j in range(m):
            e = tuple(a + b for a, b in zip(basis[i], basis[j]))
            pairs.setdefault(e, []).append((i, j))
    target = {tuple(int(v) for v in e): c for e, c in residual.to_dict().items()}
    if any(e not in pairs for e in target):
        return None
    out = [row[:] for row in Q]
    for e, entries in pairs.items():
        current = sum((Q[i][j] for i, j in entries), flint.fmpq(0))
        defect = (target.get(e, flint.fmpq(0)) - current) / len(entries)
        if defect != 0:
            for i, j in entries:
                out[i][j] = Q[i][j] + defect
    return out


def is_psd(Q) -> bool:
    """Exact PSD test: LDL^T over Q with diagonal pivoting (complete for singular PSD)."""
    m = len(Q)
    A = [[flint.fmpq(v) for v in row] for row in Q]
    if any(A[i][j] != A[j][i] for i in range(m) for j in range(i)):
        return False
    remaining = list(range(m))
    while remaining:
        k = max(remaining, key=lambda i: A[i][i])
        d = A[k][k]
        remaining.remove(k)
        if d < 0:
            return False
        if d == 0:
            if any(A[k][i] != 0 for i in remaining):
                return False
            continue
        col = [(i, A[i][k]) for i in remaining if A[i][k] != 0]
        for a, (i, aik) in enumerate(col):
            f = aik / d
            row = A[i]
            for j, ajk in col[a:]:
                row[j] -= f * ajk
                if j != i:
                    A[j][i] = row[j]
    return True


def min_eigenvalue(Q) -> float:
    return float(np.linalg.eigvalsh(np.array([[float(v) for v in row] for row in Q]))[0])


def basis_change(basis, center, scale, n):
    """M with z_y((x - c)/s) = M z_x for a degree-closed monomial basis (exact)."""
    index = {e: k for k, e in enumerate(basis)}
    M = [[flint.fmpq(0)] * len(basis) for _ in basis]
    for k, e in enumerate(basis):
        poly = P.inverse_affine_substitution(P.monomial(e, n), center, scale)
        for f, c in poly.to_dict().items():
            M[k][index[tuple(int(v) for v in f)]] = c
    return M


def congruence(M, Q):
    """M^T Q M exactly."""
    m = len(M)
    Mm = flint.fmpq_mat(m, m, [c for row in M for c in row])
    Qm = flint.fmpq_mat(m, m, [c for row in Q for c in row])
    R = Mm.transpose() * Qm * Mm
    return [[R[i, j] for j in range(m)] for i in range(m)]


def matrix_strings(Q) -> list[list[str]]:
    return [[P.rational_str(v) for v in row] for row in Q]
