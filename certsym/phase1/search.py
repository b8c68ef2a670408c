"""Phase 1: a polynomial barrier B for the safe control set [p - gamma, p + gamma].

The conditions (docs/CERTIFICATE.md has the exact identities):
  B >= eps on Theta;  B <= -eps on every unsafe piece (within Psi);
  L_v - lambda_v B >= eps on the Lie region for every vertex v of (e, delta0, delta1),
where L_v = grad B . (F0 + delta0 + (F1 + delta1)(p + e)), e = +-gamma and delta the Taylor
remainder bounds. The product lambda_v * B is bilinear, so the search alternates (no BMI
solver) between B steps (lambda fixed: an SOS program in B) and lambda steps (B fixed: an
SOS program in lambda, and gamma).

Search (Search.run):
  1. B steps with constant lambda, maximizing the common margin of all claims (balanced).
  2. If none is feasible at gamma = 0: lambda steps (maximize the level-set margin) alternate
     with *decoupled* B steps, which keep the set claims as hard constraints (margin TS_HARD)
     and maximize the level-set margin only. The set claims do not involve lambda, so they
     can always be met; a balanced B step instead trades the level-set margin against the set
     margins and stalls. A balanced B step re-centres the first feasible B.
  3. gamma growth: a lambda step gives the largest gamma for the current B; then a B step
     with those lambdas is tried at a multiple of it (it usually has much more room), the
     factor adapting to success and failure; a B step at 0.995 gamma re-centres otherwise.
Everything numerical happens in scaled coordinates y = (x - c) / s where the Lie region is
about [-1, 1]^n; the final exact proof is mapped back to x exactly (substitution and Gram
congruence). Every solve is only a hint: the exact stage (proof.py) proves each claim.
"""
from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from certsym import progress
from certsym.errors import NotCertified
from certsym.phase1.problem import BarrierProblem, Vertex
from certsym.phase1.sos_program import FixedPoly, LinPoly, SOSProgram, encode_monomials, solve
from certsym.poly import polynomial as P
from certsym.poly.polynomial import even_ceil, even_floor

T_MIN = 1e-4          # the margin the level-set condition keeps while gamma grows
TS_HARD = 1e-3        # set margin (B(theta_c) = 1 units) the decoupled B step keeps
# Clarabel stores a dense (m(m+1)/2)^2 block per m x m Gram matrix (and factors it): m = 120
# (degree 3 monomials in 7 variables) needs more than 10 GB and minutes per solve, in the
# search and again in the exact stage. Larger programs are refused up front.
MAX_GRAM = 100


def _fixed(poly, n) -> FixedPoly:
    return FixedPoly.from_floats(P.to_floats(poly), n)


class Search:
    """Alternating SOS search for (B, lambda, gamma); every solve is a hint."""

    def __init__(self, prob: BarrierProblem, log=print):
        self.prob = prob
        self.n = prob.n
        self.log = log
        n = self.n
        self.B_basis = P.monomials(n, prob.deg_B)
        self.B_codes = encode_monomials(self.B_basis, n)
        g_deg = max(max(P.total_degree(F0), P.total_degree(F1) + P.total_degree(prob.py), 0)
                    for F0, F1 in zip(prob.F0y, prob.F1y))
        g_deg = max(g_deg, max(P.total_degree(F1) for F1 in prob.F1y))
        self.D_lie = even_ceil(max(prob.deg_B - 1 + g_deg, prob.deg_B))
        self.deg_lambda = self.D_lie - prob.deg_B
        self.D_set = even_ceil(prob.deg_B)
        self.solves = 0
        self.gram_size = len(P.monomials(n, max(self.D_lie, self.D_set) // 2))
        if self.gram_size > MAX_GRAM:
            t = self.gram_size * (self.gram_size + 1) // 2
            raise NotCertified(
                f"deg B = {prob.deg_B} needs Lie claims of degree {self.D_lie} in {n} variables, "
                f"i.e. Gram matrices of size {self.gram_size} (limit {MAX_GRAM}); Clarabel keeps "
                f"a dense {t} x {t} block ({t * t * 8 / 2 ** 30:.1f} GB) per such matrix, in the "
                f"search and in the exact stage: use a lower degree")

    # --- pieces of LinPolys
    def _sos_side(self, prog: SOSProgram, ineqs, eqs, D):
        """sum_j sigma_j g_j + sum_k mu_k h_k + z^T Q z, with fresh variables."""
        n = self.n
        total = LinPoly()
        for g in ineqs:
            d = even_floor(D - P.total_degree(g))
            basis = encode_monomials(P.monomials(n, d // 2), n)
            _, s = prog.gram(basis)
            total = total + s.times(_fixed(g, n))
        for h in eqs:
            d = D - P.total_degree(h)
            if d < 0:
                continue
            _, mu = prog.free(encode_monomials(P.monomials(n, d), n))
            total = total + mu.times(_fixed(h, n))
        _, q = prog.gram(encode_monomials(P.monomials(n, D // 2), n))
        return total + q

    def _G(self, v: Vertex, gamma: float):
        """Per state: the fixed polynomial F0 + d0 + (F1 + d1)(p + e) in y coordinates."""
        n, prob = self.n, self.prob
        out = []
        for i in range(n):
            s = P.fmpq_of(prob.scale[i])
            F1 = prob.F1y[i] + P.fmpq_of(v.delta1[i]) / s
            g = prob.F0y[i] + P.fmpq_of(v.delta0[i]) / s + F1 * prob.py
            gf = _fixed(g, n)
            f1 = _fixed(F1, n)
            out.append((gf, f1))
        return out

    def _grad_B_var(self, col_offset_block):
        """d(B)/dy_i as LinPolys for B = sum b_k m_k (b the block)."""
        grads = []
        for i in range(self.n):
            codes, cols, vals = [], [], []
            for k, e in enumerate(self.B_basis):
                if e[i] > 0:
                    f = list(e)
                    f[i] -= 1
                    codes.append(encode_monomials([f], self.n)[0])
                    cols.append(col_offset_block.offset + k)
                    vals.append(e[i])
            grads.append(LinPoly(codes, cols, vals))
        return grads

    def step_B(self, lambdas: list[FixedPoly], gamma: float, ts_min: float | None = None):
        """lambda fixed: a B step (normalized B(theta_c) = 1, margins capped at 1).

        Balanced (ts_min None): maximize min(t_sets, t_lie). Decoupled (ts_min given): the set
        claims are hard constraints with margin >= ts_min and only t_lie is maximized. The set
        claims do not involve lambda, so they can always be met; keeping them hard stops the
        alternation from trading the Lie margin against the set margins (where it stalls).
        Returns (B, t_sets, t_lie).
        """
        prob, n = self.prob, self.n
        prog = SOSProgram(n)
        bblock, Bl = prog.free(self.B_codes)
        sblock, ts = prog.scalar()
        lblock, tl = prog.scalar()
        prog.identity(Bl - ts - self._sos_side(prog, *prob.theta, self.D_set))
        for ineqs, eqs in prob.pieces:
            prog.identity(-Bl - ts - self._sos_side(prog, ineqs, eqs, self.D_set))
        grads = self._grad_B_var(bblock)
        for v, lam in zip(prob.vertices, lambdas):
            L = LinPoly()
            for gi, (gf, f1) in zip(grads, self._G(v, gamma)):
                L = L + gi.times(gf) + gi.times(f1).scale(v.e_sign * gamma)
            prog.identity(L - Bl.times(lam) - tl - self._sos_side(prog, *prob.lie, self.D_lie))
        b = bblock.var
        t = cp.Variable()
        mono = np.array([np.prod(np.power(prob.theta_center_y, e)) for e in self.B_basis])
        extra = [mono @ b == 1, t <= lblock.var[0], sblock.var <= 1,
                 lblock.var <= 1, cp.norm(b, "inf") <= 1e3]
        extra.append(t <= sblock.var[0] if ts_min is None else sblock.var[0] >= ts_min)
        base = prog.problem(cp.Maximize(t))
        problem = cp.Problem(base.objective, base.constraints + extra)
        self.solves += 1
        progress.detail(f"SOS solve {self.solves} (B step, gamma {gamma:.4g})")
        if not solve(problem, "B step", accept_inaccurate=True):
            return None, -np.inf, -np.inf
        B = {e: float(c) for e, c in zip(self.B_basis, b.value)}
        return B, float(sblock.var.value[0]), float(lblock.var.value[0])

    def _B_fixed(self, B: dict):
        return FixedPoly.from_floats(B, self.n)

    def _grad_B_fixed(self, B: dict):
        grads = []
        for i in range(self.n):
            terms = {}
            for e, c in B.items():
                if e[i] > 0:
                    f = list(e)
                    f[i] -= 1
                    terms[tuple(f)] = terms.get(tuple(f), 0.0) + e[i] * c
            grads.append(FixedPoly.from_floats(terms, self.n))
        return grads

    def step_lambda(self, B: dict, gamma: float | None, t_fixed: float | None):
        """B fixed: either maximize t at fixed gamma, or maximize gamma at margin t_fixed."""
        prob, n = self.prob, self.n
        prog = SOSProgram(n)
        Bf = self._B_fixed(B)
        grads = self._grad_B_fixed(B)
        lam_codes = encode_monomials(P.monomials(n, self.deg_lambda), n)
        if gamma is None:
            gblock, gl = prog.scalar()
        tblock, tl = prog.scalar()
        lam_blocks = []
        for v in prob.vertices:
            lblock, ll = prog.free(lam_codes)
            lam_blocks.append(lblock)
            base = LinPoly()
            slope = LinPoly()
            for gi, (gf, f1) in zip(grads, self._G(v, 0.0)):
                base = base + LinPoly.constant(_mul(gi, gf))
                slope = slope + LinPoly.constant(_mul(gi, f1))
            if gamma is None:
                gslope = LinPoly(slope.const.codes, np.full(slope.const.codes.size,
                                 gblock.offset), slope.const.vals * v.e_sign)
                L = base + gslope
            else:
                L = base + slope.scale(v.e_sign * gamma)
            prog.identity(L - ll.times(Bf) - tl - self._sos_side(prog, *prob.lie, self.D_lie))
        extra = [tblock.var <= 1]
        # a small penalty keeps lambda moderate: an extreme lambda leaves the next B step
        # ill-conditioned
        penalty = 1e-5 * sum(cp.norm(bl.var, 1) for bl in lam_blocks)
        if gamma is None:
            extra += [tblock.var == t_fixed, gblock.var >= 0]
            objective = cp.Maximize(gblock.var[0] - penalty)
        else:
            objective = cp.Maximize(tblock.var[0] - penalty)
        base_problem = prog.problem(objective)
        problem = cp.Problem(objective, base_problem.constraints + extra)
        self.solves += 1
        progress.detail(f"SOS solve {self.solves} (lambda step)")
        if not solve(problem, "lambda step", accept_inaccurate=True):
            return None, None, -np.inf
        lambdas = [FixedPoly(lam_codes.copy(), np.array(bl.var.value, float)) for bl in lam_blocks]
        g = float(gblock.var.value[0]) if gamma is None else gamma
        return lambdas, g, float(tblock.var.value[0])

    def run(self, max_rounds: int = 40, gamma_rounds: int = 30, time_budget: float | None = None):
        """Candidates (B, gamma), best gamma first: feasibility at gamma = 0 by alternation,
        then gamma grown by coordinate ascent. Each is only a hint for the exact stage.

        `time_budget` (seconds) bounds the alternation and the gamma growth: when it is used
        up, the search stops with what it has (a feasible B at gamma = 0 is still required).
        """
        t_start = time.time()
        progress.phase(f"SOS search for B (deg {self.prob.deg_B}) and gamma")
        over = lambda: time_budget is not None and time.time() - t_start > time_budget  # noqa: E731
        best = None
        for c0 in (-1.0, -0.1, 0.0, 0.1):
            lam = [FixedPoly(np.zeros(1, np.int64), np.array([c0]))] * len(self.prob.vertices)
            B, ts, tl = self.step_B(lam, 0.0)
            self.log(f"  init lambda = {c0:+.1f}: margins sets {ts:.3g}, level set {tl:.3g}")
            if B is not None and (best is None or min(ts, tl) > min(best[1], best[2])):
                best = (B, ts, tl, lam)
            if min(ts, tl) > T_MIN or (best is not None and over()):
                break
        if best is None:
            raise NotCertified("barrier search: every initial SOS program failed "
                               f"(deg B = {self.prob.deg_B}); the problem may be infeasible")
        B, ts, tl, lambdas = best
        rounds = 0
        if min(ts, tl) <= T_MIN:
            B, ts, tl, lambdas, rounds, why = self._alternate(B, ts, tl, lambdas, max_rounds,
                                                              over)
            if min(ts, tl) <= T_MIN:
                raise NotCertified(
                    f"no barrier of degree {self.prob.deg_B} found even for gamma = 0: the "
                    f"alternation {why} with margins {ts:.3g} (Theta/X_u) and {tl:.3g} "
                    f"(level set) after {rounds} rounds")
        candidates = [(B, 0.0)]
        best_g, factor = 0.0, 2.0
        for r in range(gamma_rounds):
            if over():
                self.log(f"  gamma growth stopped: time budget {time_budget:g} s used up")
                break
            lam_new, g, _ = self.step_lambda(B, None, T_MIN)
            if lam_new is None:
                break
            self.log(f"  gamma round {r + 1}: lambda step, gamma = {g:.4g}")
            candidates.append((B, g))
            grew = g > best_g * (1 + 2e-3) + 1e-9
            best_g = max(best_g, g)
            # B step at a larger gamma with these lambdas (it often has far more room than
            # the lambda step shows); on failure shrink the factor, finally re-centre at g
            step, tried = None, []
            while factor > 1.02:
                if over():
                    break
                target = best_g * factor
                B_new, ts, tl = self.step_B(lam_new, target)
                tried.append(f"{target:.4g}")
                if B_new is not None and min(ts, tl) > 10 * T_MIN:
                    step = (B_new, target, ts, tl)
                    factor = min(1 + 2 * (factor - 1), 4.0)
                    break
                factor = 1 + (factor - 1) / 3
            if step is None:
                if not grew:
                    break
                B_new, ts, tl = self.step_B(lam_new, 0.995 * g)
                if B_new is None or min(ts, tl) <= T_MIN:
                    break
                step = (B_new, 0.995 * g, ts, tl)
                factor = 1.1
            B, g_b, ts, tl = step
            self.log(f"    B step at gamma {g_b:.4g} (tried {', '.join(tried) or '-'}): "
                     f"margins sets {ts:.3g}, level set {tl:.3g}")
            candidates.append((B, g_b))
            best_g = max(best_g, g_b)
        return sorted(candidates, key=lambda c: -c[1])

    def _alternate(self, B, ts, tl, lambdas, max_rounds, over):
        """Feasibility at gamma = 0: lambda steps (B fixed, maximize the level-set margin)
        alternating with decoupled B steps (set margins >= TS_HARD kept hard, maximize the
        level-set margin), so the level-set margin never decreases once the sets hold.
        Ends with one balanced B step that re-centres the feasible B.
        Returns (B, ts, tl, lambdas, rounds, why-it-stopped)."""
        rounds, why, history = 0, "stalled", []
        while True:
            if rounds >= max_rounds:
                why = f"reached its round limit {max_rounds}"
                break
            if over():
                why = "ran out of its time budget"
                break
            rounds += 1
            lam_new, _, tl_new = self.step_lambda(B, 0.0, None)
            if lam_new is not None and tl_new > tl:
                lambdas, tl = lam_new, tl_new
                self.log(f"  round {rounds}: lambda step, level-set margin {tl:.3g}")
            if min(ts, tl) > T_MIN:
                break
            B_new, ts_new, tl_new = self.step_B(lambdas, 0.0, ts_min=TS_HARD)
            if B_new is None:
                self.log(f"  round {rounds}: decoupled B step failed")
                break
            B, ts, tl = B_new, ts_new, tl_new
            self.log(f"  round {rounds}: B step, margins sets {ts:.3g}, level set {tl:.3g}")
            if min(ts, tl) > T_MIN:
                break
            history.append(tl)
            if len(history) >= 4:
                # average progress of the last three rounds; stop when it cannot plausibly
                # reach a positive margin within the remaining rounds
                rate = (history[-1] - history[-4]) / 3
                if rate <= 1e-6 * max(1.0, abs(tl)) or \
                        tl + rate * (max_rounds - rounds) < T_MIN:
                    why = f"stalled (level-set margin improving by {rate:.2g} per round)"
                    break
        if min(ts, tl) > T_MIN:
            B_c, ts_c, tl_c = self.step_B(lambdas, 0.0)
            if B_c is not None and min(ts_c, tl_c) > min(ts, tl):
                B, ts, tl = B_c, ts_c, tl_c
                self.log(f"  re-centred B: margins sets {ts:.3g}, level set {tl:.3g}")
        return B, ts, tl, lambdas, rounds, why


def _mul(a: FixedPoly, b: FixedPoly) -> FixedPoly:
    if a.codes.size == 0 or b.codes.size == 0:
        return FixedPoly(np.zeros(0, np.int64), np.zeros(0))
    return FixedPoly((a.codes[:, None] + b.codes[None, :]).ravel(),
                     (a.vals[:, None] * b.vals[None, :]).ravel())
