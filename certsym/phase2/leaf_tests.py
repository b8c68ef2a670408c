"""Phase 2: safe weight sets by range inclusion over an adaptive cover of the state space.

Why the controller matters only on the zero level set of B: a trajectory from Theta starts
with B >= eps and B < 0 on X_u, so before it could enter X_u there is a first time t* with
B(x(t*)) = 0, x(t*) in Psi minus X_u (inside the Lie region). If dB/dt > 0 there for the
control the network actually applies, B cannot cross zero downward: contradiction. So it
suffices that for every state x of the Lie region with B(x) = 0 and every weight w in W
  state-wise (default): a(x) + b(x) * pi_w(x) > 0, a = grad B . f0, b = grad B . f1, or
  tube (the paper):     |pi_w(x) - p(x)| <= gamma (then phase 1's claims apply).
A k-d tree over the Lie bounding box discharges each leaf because B is nonzero on it, because
it lies outside the Lie region, or because the condition holds on all of it; other leaves are
split. Every bound is a natural interval extension evaluated in float64 with outward
rounding (np.nextafter after every operation); docs/CERTIFICATE.md fixes the evaluation order
so that the checker's mpmath intervals are contained in these.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from certsym.errors import CertsymError
from certsym.phase2.intervals import IntervalPoly, PolyBatch, Powers, down, float_down, float_up, iadd, imul, midpoints, up
from certsym.phase2.network_bounds import WeightBox, network_jacobian, network_range
from certsym.poly import polynomial as P

SAFETY = 1e-12        # a leaf counts only with this much room (the checker's rounding differs)


class LeafTests:
    """The discharge tests of docs/CERTIFICATE.md, vectorized over boxes."""

    def __init__(self, barrier: dict, n: int, lie_ineqs, target: str):
        B = P.decode(barrier["B"], n)
        self.B = IntervalPoly(B)
        self.dB = [IntervalPoly(B.derivative(i)) for i in range(n)]
        self.ddB = [[IntervalPoly(B.derivative(i).derivative(k)) for k in range(n)] for i in range(n)]
        models = barrier["dynamics_models"]
        f0s = [P.decode(m["f0"], n) for m in models]
        f1s = [P.decode(m["f1"], n) for m in models]
        self.dF0 = [[IntervalPoly(f.derivative(k)) for k in range(n)] for f in f0s]
        self.dF1 = [[IntervalPoly(f.derivative(k)) for k in range(n)] for f in f1s]
        self.F0 = [IntervalPoly(P.decode(m["f0"], n)) for m in models]
        self.F1 = [IntervalPoly(P.decode(m["f1"], n)) for m in models]
        self.R0 = [(float_down(Fraction(m["f0_remainder"][0])), float_up(Fraction(m["f0_remainder"][1])))
                   for m in models]
        self.R1 = [(float_down(Fraction(m["f1_remainder"][0])), float_up(Fraction(m["f1_remainder"][1])))
                   for m in models]
        if target == "tube" and barrier.get("p") is None:
            raise CertsymError("the tube target needs a barrier with p and gamma (level_set sos)")
        self.p = IntervalPoly(P.decode(barrier["p"], n)) if barrier.get("p") is not None else None
        self.gamma = float_down(Fraction(barrier["gamma"])) if barrier.get("gamma") else 0.0
        self.lie = [IntervalPoly(g) for g in lie_ineqs]
        self.target = target
        self.n = n
        # the polynomials each test evaluates on the same boxes, computed together
        self.batch_B = PolyBatch([self.B, *self.dB, *self.lie])
        self.batch_parts = PolyBatch([*self.dB, *self.F0, *self.F1])
        self.batch_mv = PolyBatch([*self.dB, *self.F0, *self.F1, *(q for row in self.ddB for q in row),
                                   *(q for row in self.dF0 for q in row), *(q for row in self.dF1 for q in row)])

    def B_range(self, lo, hi, X: Powers | None = None):
        """B over the boxes: the natural extension intersected with the mean-value form
        B(c) + sum_k dB/dx_k(X) (X_k - c_k) at the midpoints c (docs/CERTIFICATE.md).
        X: the boxes' Powers (their values are shared by the tests on the same boxes)."""
        X = Powers(lo, hi) if X is None else X
        Blo, Bhi = self.B(lo, hi, X)
        c = midpoints(lo, hi)
        mv = self.B(c, c)
        for k in range(self.n):
            mv = iadd(mv, imul(self.dB[k](lo, hi, X), (down(lo[:, k] - c[:, k]), up(hi[:, k] - c[:, k]))))
        return np.maximum(Blo, mv[0]), np.minimum(Bhi, mv[1])

    def affine_parts(self, lo, hi, X: Powers | None = None):
        """a = sum_i dB_i * (F0_i + R0_i), b = sum_i dB_i * (F1_i + R1_i) as intervals."""
        X = Powers(lo, hi) if X is None else X
        self.batch_parts.fill(X)
        N = lo.shape[0]
        a = (np.zeros(N), np.zeros(N))
        b = (np.zeros(N), np.zeros(N))
        for i in range(self.n):
            d = self.dB[i](lo, hi, X)
            f0 = iadd(self.F0[i](lo, hi, X), (np.full(N, self.R0[i][0]), np.full(N, self.R0[i][1])))
            f1 = iadd(self.F1[i](lo, hi, X), (np.full(N, self.R1[i][0]), np.full(N, self.R1[i][1])))
            a = iadd(a, imul(d, f0))
            b = iadd(b, imul(d, f1))
        return a, b

    def cond_mean_value(self, bnn, W, lo, hi, blo, bhi, ulo, uhi, X: Powers | None = None):
        """Lower end of the mean-value form of g = a + b pi_w at the midpoints c, for every
        fixed remainder value and weight: g(c) + sum_k G_k (X_k - c_k) with
        G_k = da/dx_k + db/dx_k U + b J_k, da/dx_k = sum_i (d2B/dx_i dx_k (F0_i + R0_i) +
        dB/dx_i dF0_i/dx_k), db/dx_k likewise with F1, R1 (docs/CERTIFICATE.md). X: the boxes'
        Powers, with the values already computed on them."""
        N = lo.shape[0]
        X = Powers(lo, hi) if X is None else X
        self.batch_mv.fill(X)
        c = midpoints(lo, hi)
        ac, bc = self.affine_parts(c, c)
        g = iadd(ac, imul(bc, network_range(bnn, W, c, c)))
        J = network_jacobian(bnn, W, lo, hi)
        D = [self.dB[i](lo, hi, X) for i in range(self.n)]
        F0 = [iadd(self.F0[i](lo, hi, X), (np.full(N, self.R0[i][0]), np.full(N, self.R0[i][1])))
              for i in range(self.n)]
        F1 = [iadd(self.F1[i](lo, hi, X), (np.full(N, self.R1[i][0]), np.full(N, self.R1[i][1])))
              for i in range(self.n)]
        # every k at once (rows of (n, N) arrays), the sums over i in order: the floats of the
        # loop over k of the formula above
        rows = lambda polys: tuple(np.stack(e) for e in zip(*(q(lo, hi, X) for q in polys)))   # noqa: E731
        da = db = (np.zeros((self.n, N)), np.zeros((self.n, N)))
        for i in range(self.n):
            Hi = rows(self.ddB[i])
            da = iadd(da, iadd(imul(Hi, F0[i]), imul(D[i], rows(self.dF0[i]))))
            db = iadd(db, iadd(imul(Hi, F1[i]), imul(D[i], rows(self.dF1[i]))))
        Jk = (np.stack([j[0] for j in J]), np.stack([j[1] for j in J]))
        G = iadd(iadd(da, imul(db, (ulo, uhi))), imul((blo, bhi), Jk))
        step = imul(G, (down(lo - c).T, up(hi - c).T))
        for k in range(self.n):
            g = iadd(g, (step[0][k], step[1][k]))
        return g[0]

    def classify(self, bnn, W: WeightBox, lo, hi) -> np.ndarray:
        """Reason code per box: 0 open, 1 'B>0', 2 'B<0', 3 'cond'/'tube', 10+j 'out:j'."""
        N = lo.shape[0]
        code = np.zeros(N, np.int64)
        X = Powers(lo, hi)     # B, its gradient and the Lie inequalities share the powers
        self.batch_B.fill(X)
        Blo, Bhi = self.B_range(lo, hi, X)
        code[Blo > SAFETY] = 1
        code[(code == 0) & (Bhi < -SAFETY)] = 2
        for j, g in enumerate(self.lie):
            open_ = code == 0
            if not open_.any():
                break
            _, ghi = g(lo, hi, X)   # per box: the values on the open boxes are theirs alone
            code[open_ & (ghi < -SAFETY)] = 10 + j
        open_ = np.flatnonzero(code == 0)
        if open_.size:
            # the open boxes keep their powers and values (B, grad B): each box's are its own
            Xo = X.subset(open_)
            l, h = Xo.lo, Xo.hi
            U = network_range(bnn, W, l, h)
            if self.target == "state-wise":
                a, b = self.affine_parts(l, h, Xo)
                val = iadd(a, imul(b, U))
                ok = val[0] > SAFETY
                rest = np.flatnonzero(~ok)
                if rest.size:
                    Xr = Xo.subset(rest)
                    mv = self.cond_mean_value(bnn, W, Xr.lo, Xr.hi, b[0][rest], b[1][rest],
                                              U[0][rest], U[1][rest], Xr)
                    ok[rest[mv > SAFETY]] = True
            else:
                pl, ph = self.p(l, h, Xo)
                dlo, dhi = down(U[0] - ph), up(U[1] - pl)
                ok = (dlo >= -self.gamma + SAFETY) & (dhi <= self.gamma - SAFETY)
            code[open_[ok]] = 3
        return code
