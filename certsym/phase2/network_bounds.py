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


def _fixed_layer(bnn, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """The fixed first layer relu(x mW + mb) over the boxes (N, m), every unit at once: per unit
    the products with x_1, x_2, ... summed in that order, each step rounded outward."""
    mW, mb = bnn.mW.astype(float), bnn.mb.astype(float)
    N = lo.shape[0]
    acc = (np.broadcast_to(mb, (N, mb.size)).copy(), np.broadcast_to(mb, (N, mb.size)).copy())
    for i in range(lo.shape[1]):
        acc = iadd(acc, imul((lo[:, i:i + 1], hi[:, i:i + 1]), (mW[i][None, :], mW[i][None, :])))
    return acc


def _hidden_pre(h0: tuple, W: WeightBox) -> tuple:
    """The hidden layer's pre-activation b_0 + sum_i h0_i W_0[i, :] over the boxes and W (N, H),
    summed over i in order, each step rounded outward."""
    W0lo, W0hi, b0lo, b0hi = W.lo["W_0"], W.hi["W_0"], W.lo["b_0"], W.hi["b_0"]
    N, H = h0[0].shape[0], W0lo.shape[1]
    acc = (np.broadcast_to(b0lo, (N, H)).copy(), np.broadcast_to(b0hi, (N, H)).copy())
    for i in range(h0[0].shape[1]):
        acc = iadd(acc, imul((h0[0][:, i:i + 1], h0[1][:, i:i + 1]), (W0lo[i][None, :], W0hi[i][None, :])))
    return acc


def _sum_columns(start: tuple, terms: tuple, columns) -> tuple:
    """start + terms[:, j] for j in columns, in that order, each step rounded outward."""
    acc = start
    for j in columns:
        acc = iadd(acc, (terms[0][:, j], terms[1][:, j]))
    return acc


def network_range(bnn, W: WeightBox, lo: np.ndarray, hi: np.ndarray):
    """Enclosure of pi_w(x) over x in [lo, hi] (N boxes) and w in W (natural extension): the
    layers' products for all units at once, the sums over a layer's inputs in their order."""
    h0 = irelu(_fixed_layer(bnn, lo, hi)) if bnn.mW is not None else (lo, hi)
    h1 = irelu(_hidden_pre(h0, W))
    N, H = lo.shape[0], h1[0].shape[1]
    W1lo, W1hi = W.lo["W_1"][:, 0], W.hi["W_1"][:, 0]
    out = (np.full(N, W.lo["b_1"][0]), np.full(N, W.hi["b_1"][0]))
    return _sum_columns(out, imul(h1, (W1lo[None, :], W1hi[None, :])), range(H))


def drelu(z):
    """Clarke derivative range of relu over the interval z: 1, 0, or [0, 1]."""
    return np.where(z[0] > 0, 1.0, 0.0), np.where(z[1] < 0, 0.0, 1.0)


def network_jacobian(bnn, W: WeightBox, lo: np.ndarray, hi: np.ndarray) -> list:
    """Enclosures of d pi_w(x) / d x_k over the boxes and W, k = 1..n: the chain rule with
    relu derivative ranges (Clarke gradients; Lebourg's mean-value theorem). Per hidden unit j
    (those active somewhere, in order): gain_j = relu'(z_j) W_1[j], t_jk = dz_j/dx_k, and
    J_k += gain_j t_jk; the products for all units at once, the sums in their order."""
    N, n = lo.shape
    W0lo, W0hi = W.lo["W_0"], W.hi["W_0"]
    W1lo, W1hi = W.lo["W_1"][:, 0], W.hi["W_1"][:, 0]
    H = W0lo.shape[1]
    if bnn.mW is not None:
        mW = bnn.mW.astype(float)
        a = _fixed_layer(bnn, lo, hi)
        h, r0 = irelu(a), drelu(a)                      # (N, m)
        # dh_i/dx_k = relu'(a_i) mW[k, i]; t_jk = sum_i dh_i/dx_k W_0[i, j], i in order
        dh = [imul(r0, (mW[k][None, :], mW[k][None, :])) for k in range(n)]
    else:
        h, dh = (lo, hi), None
    z = _hidden_pre(h, W)
    r = drelu(z)
    active = np.flatnonzero(r[1].any(axis=0))
    gain = imul(r, (W1lo[None, :], W1hi[None, :]))
    J = []
    for k in range(n):
        if dh is None:
            t = (np.broadcast_to(W0lo[k][None, :], (N, H)), np.broadcast_to(W0hi[k][None, :], (N, H)))
        else:
            t = (np.zeros((N, H)), np.zeros((N, H)))
            for i in range(dh[k][0].shape[1]):
                t = iadd(t, imul((dh[k][0][:, i:i + 1], dh[k][1][:, i:i + 1]), (W0lo[i][None, :], W0hi[i][None, :])))
        J.append(_sum_columns((np.zeros(N), np.zeros(N)), imul(gain, t), active))
    return J
