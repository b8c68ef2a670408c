"""Bounds of the network pi_w over boxes of states and a box of weights: the weight box
(mu +- r sigma or explicit bounds), the natural interval extension of the forward pass, and the
interval Jacobian with relu' in {0, 1, [0, 1]} (docs/CERTIFICATE.md, proof A)."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from certsym.phase2.intervals import float_down, float_up, iadd, imul, irelu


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


def drelu(z):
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
            r = drelu(acc)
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
        r = drelu(z)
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
