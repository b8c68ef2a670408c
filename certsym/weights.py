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

import math
import time
from dataclasses import dataclass
from fractions import Fraction

import flint
import numpy as np

from . import polynomial as P
from .errors import CertsymError, NotCertified

INF = np.inf
SAFETY = 1e-12        # a leaf counts only with this much room (the checker's rounding differs)


def _ftz_is_off() -> bool:
    return np.float64(2.0 ** -1060) * np.float64(2.0 ** -10) != 0


if not _ftz_is_off():                                          # pragma: no cover
    raise ImportError("floating point flushes subnormals to zero; outward rounding is unsound")


def down(x):
    return np.nextafter(x, -INF)


def up(x):
    return np.nextafter(x, INF)


def float_down(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) <= q else float(np.nextafter(f, -INF))


def float_up(q: Fraction) -> float:
    f = float(q)
    return f if Fraction(f) >= q else float(np.nextafter(f, INF))


# ---------------------------------------------------------------- interval kernel (numpy)

def iadd(a, b):
    return down(a[0] + b[0]), up(a[1] + b[1])


def imul(a, b):
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
    hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
    return down(lo), up(hi)


def ipow(a, k: int):
    """Exact power range of an interval (even powers are >= 0), outward."""
    if k == 0:
        one = np.ones_like(a[0])
        return one, one
    lo, hi = a
    alo, ahi = np.abs(lo), np.abs(hi)
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(alo, ahi))
    mx = np.maximum(alo, ahi)
    plo, phi = mn, mx
    for _ in range(k - 1):
        plo, phi = down(plo * mn), up(phi * mx)
    if k % 2 == 0:
        return np.where(mn == 0, 0.0, plo), phi
    # odd: monotone
    neg_lo = lo < 0
    lo_k = np.where(neg_lo, -_abs_pow_up(alo, k), _abs_pow_down(alo, k))
    hi_k = np.where(hi < 0, -_abs_pow_down(ahi, k), _abs_pow_up(ahi, k))
    return lo_k, hi_k


def _abs_pow_up(a, k):
    r = a
    for _ in range(k - 1):
        r = up(r * a)
    return r


def _abs_pow_down(a, k):
    r = a
    for _ in range(k - 1):
        r = down(r * a)
    return r


def irelu(a):
    return np.maximum(a[0], 0.0), np.maximum(a[1], 0.0)


def midpoints(lo, hi):
    """The float midpoint of every box (inside it)."""
    return np.minimum(np.maximum(lo + (hi - lo) / 2, lo), hi)


class IntervalPoly:
    """Natural interval extension of sum_alpha c_alpha prod_i X_i^alpha_i, terms in the
    certificate's order (sorted exponent vectors), coefficients enclosed outward."""

    def __init__(self, poly):
        terms = sorted((tuple(int(v) for v in e), c) for e, c in poly.to_dict().items())
        self.exps = [e for e, _ in terms]
        self.clo = [float_down(Fraction(int(c.p), int(c.q))) for _, c in terms]
        self.chi = [float_up(Fraction(int(c.p), int(c.q))) for _, c in terms]

    def __call__(self, lo: np.ndarray, hi: np.ndarray):
        N = lo.shape[0]
        acc = (np.zeros(N), np.zeros(N))
        for e, cl, ch in zip(self.exps, self.clo, self.chi):
            term = (np.full(N, cl), np.full(N, ch))
            for i, k in enumerate(e):
                if k:
                    term = imul(term, ipow((lo[:, i], hi[:, i]), k))
            acc = iadd(acc, term)
        return acc


@dataclass
class WeightBox:
    """Bounds of every parameter array (deterministic ones are points), exact and float."""
    lo: dict
    hi: dict
    exact_lo: list[Fraction]          # over the Bayesian vector
    exact_hi: list[Fraction]


def weight_box(bnn, radius: Fraction | None = None, lo_vec=None, hi_vec=None) -> WeightBox:
    """mu +- radius*sigma (or explicit bounds) over the Bayesian weights, outward in float."""
    mu = bnn.exact_mean_vector()
    sd = bnn.exact_std_vector()
    if radius is not None:
        lo_vec = [m - radius * s for m, s in zip(mu, sd)]
        hi_vec = [m + radius * s for m, s in zip(mu, sd)]
    lo = {p: bnn.mean[p].astype(float).copy() for p in ("W_0", "b_0", "W_1", "b_1")}
    hi = {p: bnn.mean[p].astype(float).copy() for p in ("W_0", "b_0", "W_1", "b_1")}
    for (p, idx), a, b in zip(bnn.bayes_index, lo_vec, hi_vec):
        lo[p].reshape(-1)[idx] = float_down(a)
        hi[p].reshape(-1)[idx] = float_up(b)
    return WeightBox(lo, hi, list(lo_vec), list(hi_vec))


def network_range(bnn, W: WeightBox, lo: np.ndarray, hi: np.ndarray):
    """Enclosure of pi_w(x) over x in [lo, hi] (N boxes) and w in W (natural extension)."""
    x = (lo, hi)
    if bnn.mW is not None:
        mW, mb = bnn.mW.astype(float), bnn.mb.astype(float)
        m = mW.shape[1]
        h = []
        for k in range(m):
            acc = (np.full(lo.shape[0], mb[k]), np.full(lo.shape[0], mb[k]))
            for i in range(lo.shape[1]):
                w = np.full(lo.shape[0], mW[i, k])
                acc = iadd(acc, imul((x[0][:, i], x[1][:, i]), (w, w)))
            h.append(irelu(acc))
        h0 = (np.stack([a for a, _ in h], 1), np.stack([b for _, b in h], 1))
    else:
        h0 = x
    W0lo, W0hi, b0lo, b0hi = W.lo["W_0"], W.hi["W_0"], W.lo["b_0"], W.hi["b_0"]
    N, n_in = h0[0].shape
    H = W0lo.shape[1]
    acc = (np.broadcast_to(b0lo, (N, H)).copy(), np.broadcast_to(b0hi, (N, H)).copy())
    for i in range(n_in):
        xi = (h0[0][:, i:i + 1], h0[1][:, i:i + 1])
        acc = iadd(acc, imul(xi, (W0lo[i][None, :], W0hi[i][None, :])))
    h1 = irelu(acc)
    W1lo, W1hi = W.lo["W_1"][:, 0], W.hi["W_1"][:, 0]
    out = (np.full(N, W.lo["b_1"][0]), np.full(N, W.hi["b_1"][0]))
    for j in range(H):
        out = iadd(out, imul((h1[0][:, j], h1[1][:, j]), (np.full(N, W1lo[j]), np.full(N, W1hi[j]))))
    return out


def _drelu(z):
    """Clarke derivative range of relu over the interval z: 1, 0, or [0, 1]."""
    return np.where(z[0] > 0, 1.0, 0.0), np.where(z[1] < 0, 0.0, 1.0)


def network_jacobian(bnn, W: WeightBox, lo: np.ndarray, hi: np.ndarray) -> list:
    """Enclosures of d pi_w(x) / d x_k over the boxes and W, k = 1..n: the chain rule with
    relu derivative ranges (Clarke gradients; Lebourg's mean-value theorem)."""
    N, n = lo.shape
    full = lambda v: (np.full(N, v), np.full(N, v))            # noqa: E731
    if bnn.mW is not None:
        mW, mb = bnn.mW.astype(float), bnn.mb.astype(float)
        h, dh = [], []
        for q in range(mW.shape[1]):
            acc = full(mb[q])
            for i in range(n):
                acc = iadd(acc, imul((lo[:, i], hi[:, i]), full(mW[i, q])))
            h.append(irelu(acc))
            r = _drelu(acc)
            dh.append([imul(r, full(mW[k, q])) for k in range(n)])
    else:
        h, dh = [(lo[:, i], hi[:, i]) for i in range(n)], None
    W0lo, W0hi, b0lo, b0hi = W.lo["W_0"], W.hi["W_0"], W.lo["b_0"], W.hi["b_0"]
    W1lo, W1hi = W.lo["W_1"][:, 0], W.hi["W_1"][:, 0]
    J = [(np.zeros(N), np.zeros(N)) for _ in range(n)]
    for j in range(W0lo.shape[1]):
        z = (np.full(N, b0lo[j]), np.full(N, b0hi[j]))
        for i, h_i in enumerate(h):
            z = iadd(z, imul(h_i, (np.full(N, W0lo[i, j]), np.full(N, W0hi[i, j]))))
        r = _drelu(z)
        if not r[1].any():
            continue
        gain = imul(r, (np.full(N, W1lo[j]), np.full(N, W1hi[j])))
        for k in range(n):
            if dh is None:
                t = (np.full(N, W0lo[k, j]), np.full(N, W0hi[k, j]))
            else:
                t = (np.zeros(N), np.zeros(N))
                for i in range(len(h)):
                    t = iadd(t, imul(dh[i][k], (np.full(N, W0lo[i, j]), np.full(N, W0hi[i, j]))))
            J[k] = iadd(J[k], imul(gain, t))
    return J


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

    def B_range(self, lo, hi):
        """B over the boxes: the natural extension intersected with the mean-value form
        B(c) + sum_k dB/dx_k(X) (X_k - c_k) at the midpoints c (docs/CERTIFICATE.md)."""
        Blo, Bhi = self.B(lo, hi)
        c = midpoints(lo, hi)
        mv = self.B(c, c)
        for k in range(self.n):
            mv = iadd(mv, imul(self.dB[k](lo, hi), (down(lo[:, k] - c[:, k]), up(hi[:, k] - c[:, k]))))
        return np.maximum(Blo, mv[0]), np.minimum(Bhi, mv[1])

    def affine_parts(self, lo, hi):
        """a = sum_i dB_i * (F0_i + R0_i), b = sum_i dB_i * (F1_i + R1_i) as intervals."""
        N = lo.shape[0]
        a = (np.zeros(N), np.zeros(N))
        b = (np.zeros(N), np.zeros(N))
        for i in range(self.n):
            d = self.dB[i](lo, hi)
            f0 = iadd(self.F0[i](lo, hi), (np.full(N, self.R0[i][0]), np.full(N, self.R0[i][1])))
            f1 = iadd(self.F1[i](lo, hi), (np.full(N, self.R1[i][0]), np.full(N, self.R1[i][1])))
            a = iadd(a, imul(d, f0))
            b = iadd(b, imul(d, f1))
        return a, b

    def cond_mean_value(self, bnn, W, lo, hi, blo, bhi, ulo, uhi):
        """Lower end of the mean-value form of g = a + b pi_w at the midpoints c, for every
        fixed remainder value and weight: g(c) + sum_k G_k (X_k - c_k) with
        G_k = da/dx_k + db/dx_k U + b J_k, da/dx_k = sum_i (d2B/dx_i dx_k (F0_i + R0_i) +
        dB/dx_i dF0_i/dx_k), db/dx_k likewise with F1, R1 (docs/CERTIFICATE.md)."""
        N = lo.shape[0]
        c = midpoints(lo, hi)
        ac, bc = self.affine_parts(c, c)
        g = iadd(ac, imul(bc, network_range(bnn, W, c, c)))
        J = network_jacobian(bnn, W, lo, hi)
        D = [self.dB[i](lo, hi) for i in range(self.n)]
        F0 = [iadd(self.F0[i](lo, hi), (np.full(N, self.R0[i][0]), np.full(N, self.R0[i][1])))
              for i in range(self.n)]
        F1 = [iadd(self.F1[i](lo, hi), (np.full(N, self.R1[i][0]), np.full(N, self.R1[i][1])))
              for i in range(self.n)]
        for k in range(self.n):
            da = (np.zeros(N), np.zeros(N))
            db = (np.zeros(N), np.zeros(N))
            for i in range(self.n):
                Hik = self.ddB[i][k](lo, hi)
                da = iadd(da, iadd(imul(Hik, F0[i]), imul(D[i], self.dF0[i][k](lo, hi))))
                db = iadd(db, iadd(imul(Hik, F1[i]), imul(D[i], self.dF1[i][k](lo, hi))))
            G = iadd(iadd(da, imul(db, (ulo, uhi))), imul((blo, bhi), J[k]))
            g = iadd(g, imul(G, (down(lo[:, k] - c[:, k]), up(hi[:, k] - c[:, k]))))
        return g[0]

    def classify(self, bnn, W: WeightBox, lo, hi) -> np.ndarray:
        """Reason code per box: 0 open, 1 'B>0', 2 'B<0', 3 'cond'/'tube', 10+j 'out:j'."""
        N = lo.shape[0]
        code = np.zeros(N, np.int64)
        Blo, Bhi = self.B_range(lo, hi)
        code[Blo > SAFETY] = 1
        code[(code == 0) & (Bhi < -SAFETY)] = 2
        for j, g in enumerate(self.lie):
            open_ = code == 0
            if not open_.any():
                break
            _, ghi = g(lo[open_], hi[open_])
            idx = np.flatnonzero(open_)[ghi < -SAFETY]
            code[idx] = 10 + j
        open_ = np.flatnonzero(code == 0)
        if open_.size:
            l, h = lo[open_], hi[open_]
            U = network_range(bnn, W, l, h)
            if self.target == "state-wise":
                a, b = self.affine_parts(l, h)
                val = iadd(a, imul(b, U))
                ok = val[0] > SAFETY
                rest = np.flatnonzero(~ok)
                if rest.size:
                    mv = self.cond_mean_value(bnn, W, l[rest], h[rest], b[0][rest], b[1][rest],
                                              U[0][rest], U[1][rest])
                    ok[rest[mv > SAFETY]] = True
            else:
                pl, ph = self.p(l, h)
                dlo, dhi = down(U[0] - ph), up(U[1] - pl)
                ok = (dlo >= -self.gamma + SAFETY) & (dhi <= self.gamma - SAFETY)
            code[open_[ok]] = 3
        return code


@dataclass
class Cover:
    root: list[tuple[float, float]]
    nodes: list                     # preorder: ("s", dim, at) or ("l", reason)
    leaves: int
    complete: bool
    open_boxes: np.ndarray | None = None
    level_points: np.ndarray | None = None     # centres of the 'cond'/'tube' leaves


def build_cover(tests: LeafTests, bnn, W: WeightBox, root, max_boxes: int = 200_000,
                max_depth: int = 40) -> Cover:
    """Adaptive k-d tree, breadth first; split the widest side (relative to the root)."""
    rlo = np.array([a for a, _ in root], float)
    rhi = np.array([b for _, b in root], float)
    width0 = np.maximum(rhi - rlo, 1e-300)
    lo, hi = rlo[None, :].copy(), rhi[None, :].copy()
    ids = np.zeros(1, np.int64)
    # node table: kind (0 leaf / 1 split), reason, dim, at, children
    reason = {}
    split = {}
    next_id = 1
    total = 0
    complete = True
    depth = 0
    level = []
    while lo.shape[0]:
        total += lo.shape[0]
        code = tests.classify(bnn, W, lo, hi)
        done = code != 0
        level.append((lo[code == 3] + hi[code == 3]) / 2)
        for k in np.flatnonzero(done):
            reason[int(ids[k])] = int(code[k])
        lo, hi, ids = lo[~done], hi[~done], ids[~done]
        if not lo.shape[0]:
            break
        depth += 1
        if total + 2 * lo.shape[0] > max_boxes or depth > max_depth:
            complete = False
            break
        dim = np.argmax((hi - lo) / width0, axis=1)
        rows = np.arange(lo.shape[0])
        at = (lo[rows, dim] + hi[rows, dim]) / 2
        left_hi, right_lo = hi.copy(), lo.copy()
        left_hi[rows, dim] = at
        right_lo[rows, dim] = at
        child = next_id + 2 * rows
        for k in range(lo.shape[0]):
            split[int(ids[k])] = (int(dim[k]), float(at[k]), int(child[k]), int(child[k]) + 1)
        next_id += 2 * lo.shape[0]
        lo = np.vstack([lo, right_lo])
        hi = np.vstack([left_hi, hi])
        ids = np.concatenate([child, child + 1])
    if not complete:
        return Cover(root, [], len(reason), False, np.stack([lo, hi], 2))
    nodes = []
    stack = [0]
    while stack:
        node = stack.pop()
        if node in split:
            d, a, l, r = split[node]
            nodes.append(("s", d, a))
            stack.append(r)
            stack.append(l)
        else:
            nodes.append(("l", reason[node]))
    return Cover(root, nodes, len(reason), True, level_points=np.vstack(level))


def reason_name(code: int, target: str) -> str:
    if code == 1:
        return "B>0"
    if code == 2:
        return "B<0"
    if code == 3:
        return "cond" if target == "state-wise" else "tube"
    return f"out:{code - 10}"


def encode_cover(cover: Cover, target: str) -> dict:
    q = P.rational_str                  # split points and root bounds are exact floats
    nodes = []
    for node in cover.nodes:
        if node[0] == "s":
            nodes.append(["s", node[1], q(node[2])])
        else:
            nodes.append(["l", reason_name(node[1], target)])
    return {"root": [[q(a), q(b)] for a, b in cover.root], "nodes": nodes}


# ------------------------------------------------------------------- Gaussian mass (arb)

def box_mass_lower(lo_vec, hi_vec, mu, sd) -> Fraction:
    """Rigorous lower bound of the Gaussian mass of one box (python-flint arb)."""
    total = flint.arb(1)
    sqrt2 = flint.arb(2).sqrt()
    for a, b, m, s in zip(lo_vec, hi_vec, mu, sd):
        za = (flint.arb(P.fmpq_of(a)) - flint.arb(P.fmpq_of(m))) / (flint.arb(P.fmpq_of(s)) * sqrt2)
        zb = (flint.arb(P.fmpq_of(b)) - flint.arb(P.fmpq_of(m))) / (flint.arb(P.fmpq_of(s)) * sqrt2)
        total *= (zb.erf() - za.erf()) / 2
    return _arb_to_fraction_down(total)


def _arb_to_fraction_down(x) -> Fraction:
    """The exact binary value of an arb lower endpoint (radius 0), as a Fraction."""
    m, e = x.lower().man_exp()
    return Fraction(int(m)) * (Fraction(2) ** int(e))


def radius_mass_lower(r: Fraction, k: int) -> Fraction:
    z = flint.arb(P.fmpq_of(r)) / flint.arb(2).sqrt()
    return _arb_to_fraction_down(z.erf() ** k)


def cover_root(system) -> list[tuple[float, float]]:
    box = system.lie_bounding_box()
    if box is None:
        raise CertsymError(f"{system.name}: the cover needs a box or ball domain")
    return [(float_down(a), float_up(b)) for a, b in box]


def find_radius(tests, bnn, root, log, r_max: float = 8.0, steps: int = 10,
                max_boxes: int = 200_000, deadline: float | None = None, feedback=None):
    """Largest r (bisection) for which the box mu +- r sigma verifies; returns (r, cover).
    Past the deadline (time.time() value) the bisection stops with the best r so far.
    `feedback` (a dict), if given, receives the open leaves of the smallest radius that
    failed ("r_fail", "open_boxes"): counterexamples for a better barrier."""
    best = None
    t0 = time.time()
    W = weight_box(bnn, Fraction(0))
    cover = build_cover(tests, bnn, W, root, max_boxes)
    if not cover.complete:
        raise NotCertified("the condition fails even for the mean weights (r = 0) on part of "
                           "the zero level set of B; B is not a barrier for this network")
    best = (Fraction(0), cover)
    lo, hi = 0.0, r_max
    from tqdm import tqdm
    for _ in tqdm(range(steps), desc="weight-box radius", unit="step", leave=False, disable=None):
        if deadline is not None and time.time() > deadline:
            log("  time budget reached: keeping the best verified radius")
            break
        mid = (lo + hi) / 2
        r = Fraction(round(mid * 1024), 1024)
        cover = build_cover(tests, bnn, weight_box(bnn, r), root, max_boxes)
        log(f"  r = {float(r):.4f}: {'verified' if cover.complete else 'open'} "
            f"({cover.leaves} leaves, {time.time() - t0:.1f} s)")
        if cover.complete:
            best = (r, cover)
            lo = mid
        else:
            hi = mid
            if feedback is not None:
                feedback.update(r_fail=r, open_boxes=cover.open_boxes)
    return best


def sensitivities(bnn, points: np.ndarray) -> np.ndarray:
    """max over the points of |d pi / d w_k| * sigma_k at the mean (torch autograd): how far
    one standard deviation of weight k moves the output where it matters (on B = 0)."""
    import torch
    X = torch.tensor(np.asarray(points, float)[:4000])
    w0 = torch.tensor(bnn.mean_vector(), dtype=torch.float64)
    J = torch.autograd.functional.jacobian(lambda w: bnn.torch_forward(X, w), w0)
    return J.abs().max(dim=0).values.numpy() * bnn.std_vector()


def shaped_radii(g: np.ndarray, K: float, r_min: float, r_cap: float = 8.0) -> np.ndarray:
    """Per-weight radii: insensitive weights get wide intervals. Maximizing sum_k log
    erf(r_k/sqrt 2) under a linearized budget sum_k g_k r_k gives e^{-r_k^2/2} ~ g_k / K."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(np.maximum(2 * np.log(K / np.maximum(g, 1e-300)), 0.0))
    return np.clip(np.where(g > 0, r, r_cap), r_min, r_cap)


def shape_box(tests, bnn, root, r_S: Fraction, points, log, max_boxes, deadline, steps: int = 8):
    """Shaped boxes by bisection on K, in two families; the one of largest mass as
    (W, cover, mass, inner radius), or None. The inner radius is the largest uniform radius
    inside the box (it contains mean +- r*std). Family 1 trades radius freely (radii from 0,
    weights insensitive at the mean up to the cap); family 2 keeps S inside (radii >= r_S)
    and counts a weight insensitive at the mean (a dead unit, which may come alive over a
    wide box) as sensitive as the least sensitive tenth of the others."""
    g = sensitivities(bnn, points)
    pos = g[g > 0]
    if pos.size == 0:
        return None
    best = None
    for g_k, floor in ((g, 0.0), (np.maximum(g, np.quantile(pos, 0.1)), float(r_S))):
        found = _shape_family(tests, bnn, root, g_k, floor, log, max_boxes, deadline, steps)
        if found is not None and (best is None or found[2] > best[2]):
            best = found
    return best


def _shape_family(tests, bnn, root, g, floor, log, max_boxes, deadline, steps):
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    lo_k, hi_k = np.log(g[g > 0].min()), np.log(g.max()) + 30
    best = None
    for _ in range(steps):
        if time.time() > deadline:
            break
        mid = (lo_k + hi_k) / 2
        radii = shaped_radii(g, float(np.exp(mid)), floor)
        rq = [Fraction(int(float(v) * 1024), 1024) for v in radii]
        lo_v = [m - r * s for m, r, s in zip(mu, rq, sd)]
        hi_v = [m + r * s for m, r, s in zip(mu, rq, sd)]
        W = weight_box(bnn, lo_vec=lo_v, hi_vec=hi_v)
        cover = build_cover(tests, bnn, W, root, max_boxes)
        if cover.complete:
            mass = box_mass_lower(lo_v, hi_v, mu, sd)
            log(f"  shaped box K = e^{mid:.2f} (floor {floor:.3g}): verified, mass >= {float(mass):.4g}")
            if best is None or mass > best[2]:
                best = (W, cover, mass, min(rq))
            lo_k = mid
        else:
            log(f"  shaped box K = e^{mid:.2f} (floor {floor:.3g}): open")
            hi_k = mid
    return best


def short_lower(q: Fraction, bits: int = 40) -> Fraction:
    """A rational <= q with about `bits` significant bits (a readable claim)."""
    if q <= 0:
        return Fraction(0)
    k = bits - (q.numerator.bit_length() - q.denominator.bit_length())
    return Fraction(math.floor(q * 2 ** k), 2 ** k) if k > 0 else Fraction(math.floor(q))


_q = P.rational_str


def network_json(bnn) -> dict:
    ex = bnn.to_json_exact()
    fixed = None if ex["mW"] is None else {"W": ex["mW"], "b": ex["mb"]}
    return {"fixed_layer": fixed, "mean": ex["mean"], "std": ex["std"]}


def certify_weights(cert: dict, system, bnn, target: str = "state-wise", log=print,
                    max_boxes: int = 200_000, r_max: float = 8.0,
                    time_budget: float = 180.0, shape: bool = True, feedback=None,
                    weight_set: str = "box", **set_options) -> dict:
    """Phase 2 on a phase-1 certificate: the largest verified box S = mu +- r sigma, the
    shaped box around it when that has more mass, and with weight_set "union" or "sampled"
    more disjoint boxes (extend_weights). Returns (section, stats)."""
    if weight_set not in WEIGHT_SETS:
        raise CertsymError(f"unknown weight set {weight_set!r} ({', '.join(WEIGHT_SETS)})")
    if target not in ("state-wise", "tube"):
        raise CertsymError(f"unknown target {target!r} (state-wise or tube)")
    if bnn.n_bayes == 0:
        raise CertsymError(f"{system.name}: the network has no Bayesian weights")
    t0 = time.time()
    tests = _tests(cert, system, target)
    root = cover_root(system)
    r, cover = find_radius(tests, bnn, root, log, r_max=r_max, max_boxes=max_boxes,
                           deadline=t0 + time_budget, feedback=feedback)
    W = weight_box(bnn, r)
    mass = radius_mass_lower(r, bnn.n_bayes)
    box = {"radius": _q(r)}
    shaped = None
    if shape and time.time() < t0 + time_budget and cover.level_points is not None and len(cover.level_points):
        shaped = shape_box(tests, bnn, root, r, cover.level_points, log, max_boxes,
                           deadline=t0 + time_budget)
    if shaped is not None and shaped[2] > mass:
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
             "mass_uniform_S_float": float(short_lower(radius_mass_lower(r, bnn.n_bayes))),
             "weight_set": "box", "boxes": 1, "mass_core_float": float(claimed),
             **_leaf_stats(section), "time_phase2_s": round(time.time() - t0, 2)}
    if weight_set != "box":
        section, stats = extend_weights(cert, section, stats, system, bnn, weight_set, log=log,
                                        max_boxes=max_boxes, core_cover=cover, **set_options)
    return section, stats


WEIGHT_SETS = ("box", "union", "sampled")


def _tests(cert, system, target):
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


def extend_weights(cert, section, stats, system, bnn, weight_set: str = "union", log=print,
                   max_boxes: int = 200_000, core_cover: Cover | None = None,
                   budget: float = 120.0, delta: Fraction = Fraction(1, 2), samples: int = 200,
                   seed: int = 0, leaf_budget: int | None = None):
    """More disjoint verified boxes beside the section's first box (the core): "union" by
    branch and bound in weight space, "sampled" by the paper's Algorithm 1 (weight_sets).
    The mass claim becomes the sum of the boxes' lower bounds."""
    from . import weight_sets as WS
    t0 = time.time()
    if leaf_budget is None:
        # about 10 s of checking in all (measured: 0.24 ms per leaf in 2-D, 0.37 ms in 4-D)
        leaf_budget = int(40_000 * (3 / max(system.n, 3)) ** 2)
    target = section["target"]
    tests = _tests(cert, system, target)
    root = cover_root(system)
    first = section["boxes"][0]
    lo = [Fraction(v) for v in first["lo"]]
    hi = [Fraction(v) for v in first["hi"]]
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
    deadline = t0 + budget
    if weight_set == "union":
        g = sensitivities(bnn, core_cover.level_points)
        extra = WS.grow_union(tests, bnn, root, (lo, hi, core_cover), g, log, max_boxes,
                              deadline, leaf_budget=leaf_budget)
    elif weight_set == "sampled":
        extra = WS.sampled_boxes(tests, bnn, root, delta, samples, np.random.default_rng(seed),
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
