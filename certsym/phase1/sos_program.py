"""Sum-of-squares programs as cvxpy problems (the numerical, untrusted layer).

A program is a set of polynomial identities whose coefficients are affine in decision
variables (Gram matrices, free polynomial coefficients, scalars), like

    target(x) - sum_j sigma_j(x) g_j(x) - sum_k mu_k(x) h_k(x) - margin == z(x)^T Q z(x).

Polynomials with affine coefficients are `LinPoly`: COO triplets (monomial code, column,
value) over one stacked decision vector, plus a constant part; monomials are encoded as
mixed-radix integers so that multiplying monomials is adding codes. The solution is only
a hint: exact.py rounds it and proves it.
"""

from __future__ import annotations

from dataclasses import dataclass

import warnings

import cvxpy as cp
import numpy as np
import scipy.sparse as sps

from certsym import deadline
from certsym.errors import CertsymError

RADIX = 64          # exponents stay below this in every program


def encode_monomials(exponents, n: int) -> np.ndarray:
    weights = RADIX ** np.arange(n, dtype=np.int64)
    return np.asarray(exponents, dtype=np.int64).reshape(-1, n) @ weights


def decode_monomial(code: int, n: int) -> tuple[int, ...]:
    out = []
    for _ in range(n):
        code, e = divmod(int(code), RADIX)
        out.append(e)
    return tuple(out)


@dataclass
class FixedPoly:
    """A numeric polynomial: codes and float coefficients."""
    codes: np.ndarray
    vals: np.ndarray

    @staticmethod
    def from_floats(terms: dict, n: int) -> "FixedPoly":
        if not terms:
            return FixedPoly(np.zeros(0, np.int64), np.zeros(0))
        keys = list(terms)
        return FixedPoly(encode_monomials(keys, n), np.array([terms[k] for k in keys], float))


class LinPoly:
    """sum over entries of vals * z[cols] * x^codes, plus const (codes -> value)."""

    def __init__(self, codes=None, cols=None, vals=None, const: FixedPoly | None = None):
        self.codes = np.zeros(0, np.int64) if codes is None else np.asarray(codes, np.int64)
        self.cols = np.zeros(0, np.int64) if cols is None else np.asarray(cols, np.int64)
        self.vals = np.zeros(0) if vals is None else np.asarray(vals, float)
        self.const = const if const is not None else FixedPoly(np.zeros(0, np.int64), np.zeros(0))

    @staticmethod
    def constant(fixed: FixedPoly) -> "LinPoly":
        return LinPoly(const=fixed)

    def __add__(self, other: "LinPoly") -> "LinPoly":
        return LinPoly(np.concatenate([self.codes, other.codes]),
                       np.concatenate([self.cols, other.cols]),
                       np.concatenate([self.vals, other.vals]),
                       FixedPoly(np.concatenate([self.const.codes, other.const.codes]),
                                 np.concatenate([self.const.vals, other.const.vals])))

    def scale(self, c: float) -> "LinPoly":
        return LinPoly(self.codes, self.cols, self.vals * c,
                       FixedPoly(self.const.codes, self.const.vals * c))

    def __neg__(self):
        return self.scale(-1.0)

    def __sub__(self, other):
        return self + (-other)

    def times(self, q: FixedPoly) -> "LinPoly":
        """Multiply by a fixed polynomial."""
        if q.codes.size == 0:
            return LinPoly()
        codes = (self.codes[:, None] + q.codes[None, :]).ravel()
        cols = np.repeat(self.cols, q.codes.size)
        vals = (self.vals[:, None] * q.vals[None, :]).ravel()
        ccodes = (self.const.codes[:, None] + q.codes[None, :]).ravel()
        cvals = (self.const.vals[:, None] * q.vals[None, :]).ravel()
        return LinPoly(codes, cols, vals, FixedPoly(ccodes, cvals))


@dataclass
class Block:
    """A group of decision variables occupying columns [offset, offset + size)."""
    var: cp.Variable
    offset: int
    size: int

    @property
    def cols(self) -> np.ndarray:
        return np.arange(self.offset, self.offset + self.size)


class SOSProgram:
    def __init__(self, n: int):
        self.n = n
        self.blocks: list[Block] = []
        self.vectors = []
        self.constraints = []
        self.identities: list[LinPoly] = []
        self.offset = 0
        self.grams: list[Block] = []

    def _block(self, var, flat, size) -> Block:
        block = Block(var, self.offset, size)
        self.offset += size
        self.vectors.append(flat)
        self.blocks.append(block)
        return block

    def gram(self, basis_codes: np.ndarray) -> tuple[Block, LinPoly]:
        """A PSD Gram variable Q and the LinPoly z^T Q z."""
        m = len(basis_codes)
        var = cp.Variable((m, m), symmetric=True)
        block = self._block(var, cp.vec(var, order="C"), m * m)
        self.constraints.append(var >> 0)
        self.grams.append(block)
        codes = (basis_codes[:, None] + basis_codes[None, :]).ravel()
        return block, LinPoly(codes, block.cols, np.ones(m * m))

    def free(self, basis_codes: np.ndarray) -> tuple[Block, LinPoly]:
        """A polynomial with free coefficients over the given monomials."""
        m = len(basis_codes)
        var = cp.Variable(m)
        block = self._block(var, var, m)
        return block, LinPoly(basis_codes, block.cols, np.ones(m))

    def scalar(self) -> tuple[Block, LinPoly]:
        return self.free(np.zeros(1, np.int64))

    def identity(self, lin: LinPoly) -> None:
        """Require lin == 0 coefficient-wise."""
        self.identities.append(lin)

    def problem(self, objective) -> cp.Problem:
        z = cp.hstack(self.vectors) if len(self.vectors) > 1 else self.vectors[0]
        cons = list(self.constraints)
        for lin in self.identities:
            all_codes = np.concatenate([lin.codes, lin.const.codes])
            uniq, inv = np.unique(all_codes, return_inverse=True)
            rows = inv[: lin.codes.size]
            A = sps.coo_matrix((lin.vals, (rows, lin.cols)), shape=(uniq.size, self.offset)).tocsr()
            c = np.zeros(uniq.size)
            np.add.at(c, inv[lin.codes.size:], lin.const.vals)
            cons.append(A @ z + c == 0)
        return cp.Problem(objective, cons)


def solve(problem: cp.Problem, what: str, accept_inaccurate: bool = False) -> bool:
    """Solve with Clarabel at tight tolerances; True for status 'optimal'.

    A search step may take 'optimal_inaccurate' as a hint (accept_inaccurate): nothing it
    yields counts until the exact stage, which never accepts it. Under a deadline
    (certsym.deadline.hard) the solve runs in a child process killed at the deadline
    (TimeLimitReached); the variables' values come back from it.
    """
    if deadline.current() is None:
        return _solve_here(problem, what, accept_inaccurate)[0]
    ok, status, values = deadline.bounded(_solve_here, problem, what, accept_inaccurate,
                                          what=f"an SOS solve ({what})")
    for var, value in zip(problem.variables(), values):
        var.save_value(value)
    problem._status = status
    return ok


def _solve_here(problem: cp.Problem, what: str, accept_inaccurate: bool):
    """(ok, status, the variables' values) of a solve in this process."""
    try:
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9,
                      max_iter=400)
    except cp.error.SolverError:
        return False, problem.status, [v.value for v in problem.variables()]
    except Exception as exc:                                  # pragma: no cover
        raise CertsymError(f"{what}: solver failed ({type(exc).__name__}: {exc})") from None
    ok = problem.status == cp.OPTIMAL or (accept_inaccurate and problem.status == cp.OPTIMAL_INACCURATE)
    return ok, problem.status, [v.value for v in problem.variables()]
