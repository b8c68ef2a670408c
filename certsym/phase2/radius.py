"""The first weight box: the largest verified S = mu +- r sigma by bisection on r, and boxes
shaped per weight from torch-autograd output sensitivities on B = 0 (kept when their mass is
larger)."""

from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np
from tqdm import tqdm

from certsym import progress
from certsym.checker.network import mass_text
from certsym.errors import NotCertified
from certsym.phase2.cover import build_cover
from certsym.phase2.mass import box_mass_lower
from certsym.phase2.network_bounds import weight_box


def find_radius(tests, bnn, root, log, r_max: float = 8.0, steps: int = 10,
                max_boxes: int = 200_000, deadline: float | None = None, feedback=None, beat=None,
                r_lo: Fraction = Fraction(0)):
    """Largest r (bisection) for which the box mu +- r sigma verifies; returns (r, cover).
    Past the deadline (time.time() value) the bisection stops with the best r so far.
    `feedback` (a dict), if given, receives the open leaves of the smallest radius that
    failed ("r_fail", "open_boxes"): counterexamples for a better barrier. With `beat` (a
    mass found before, --route best), NotCertified as soon as a radius fails whose box has no
    more mass than beat: no S of this bisection can beat it. With r_lo > 0 (a radius the
    search already verified, a multiple of 1/1024), the bisection starts there: it must verify,
    and 5 steps halve [r_lo, 1.15 r_lo + 0.1] (or up to r_max): the homotopy's radius is
    near the end already."""
    best = None
    t0 = time.time()
    r_lo = Fraction(r_lo)
    progress.phase(f"first weight box: r = {float(r_lo):.4g}" + (" (the mean weights)" if not r_lo else ""))
    W = weight_box(bnn, r_lo)
    cover = build_cover(tests, bnn, W, root, max_boxes)
    if not cover.complete:
        raise NotCertified(f"the condition fails for r = {float(r_lo):.4g} on part of "
                           "the zero level set of B; B is not a barrier for this network")
    best = (r_lo, cover)
    lo, hi = float(r_lo), r_max
    if r_lo > 0:
        hi, steps = min(r_max, 1.15 * float(r_lo) + 0.1), 5
    for step in tqdm(range(steps), desc="weight-box radius", unit="step", leave=False, disable=None):
        if deadline is not None and time.time() > deadline:
            log("  time budget reached: keeping the best verified radius")
            break
        mid = (lo + hi) / 2
        r = Fraction(round(mid * 1024), 1024)
        progress.phase(f"first weight box: r = {float(r):.4g} (bisection step {step + 1} of {steps})")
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
            if beat is not None and math.erf(float(r) / math.sqrt(2)) ** bnn.n_bayes <= beat:
                raise NotCertified(f"stopped: r = {float(r):.4g} fails, and S = mu +- r sigma has mass at most "
                                   f"{math.erf(float(r) / math.sqrt(2)) ** bnn.n_bayes:.6g}, not above the "
                                   f"{mass_text(beat)} found before")
    return best


def sensitivities(bnn, points: np.ndarray) -> np.ndarray:
    """max over the points of |d pi / d w_k| * sigma_k at the mean: how far one standard
    deviation of weight k moves the output where it matters (on B = 0). The gradient of
    pi = W_1^T relu(W_0^T h0 + b_0) + b_1 in closed form (relu' = 1 above 0, else 0, as torch's
    autograd has it): d/db_1 = 1, d/dW_1[j] = h1_j, d/db_0[j] = W_1[j] relu'(z_j),
    d/dW_0[i, j] = W_1[j] relu'(z_j) h0_i. (torch's reverse-mode Jacobian, a pass per point,
    took 2.3 s on the bicycle's 4,000 points, and importing torch 1.5 s more.)"""
    x = np.asarray(points, float)[:4000]
    m = bnn.mean
    h0 = bnn._first(x)                                     # (N, n_in)
    z = h0 @ m["W_0"] + m["b_0"]                           # (N, H)
    gate = (z > 0).astype(float) * m["W_1"][:, 0]          # W_1[j] relu'(z_j)
    grad = {"b_1": np.ones((x.shape[0], 1)), "W_1": np.maximum(z, 0.0), "b_0": gate,
            "W_0": (h0[:, :, None] * gate[:, None, :]).reshape(x.shape[0], -1)}
    g = np.array([np.abs(grad[p][:, i]).max() for p, i in bnn.bayes_index])
    return g * bnn.std_vector()


def shaped_radii(g: np.ndarray, K: float, r_min: float, r_cap: float = 8.0) -> np.ndarray:
    """Per-weight radii: insensitive weights get wide intervals. Maximizing sum_k log
    erf(r_k/sqrt 2) under a linearized budget sum_k g_k r_k gives e^{-r_k^2/2} ~ g_k / K."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(np.maximum(2 * np.log(K / np.maximum(g, 1e-300)), 0.0))
    return np.clip(np.where(g > 0, r, r_cap), r_min, r_cap)


def shape_box(tests, bnn, root, r_S: Fraction, points, log, max_boxes, deadline, steps: int = 8):
    """A shaped box by bisection on K, every radius >= r_S so that it contains S (the uniform
    radius the certificate proves stays r_S), a weight insensitive at the mean (a dead unit,
    which may come alive over a wide box) counted as sensitive as the least sensitive tenth of
    the others; as (W, cover, mass, inner radius), or None. (A second family with radii from 0
    was dropped in session 12: it never gave the first box of a committed certificate, it
    would lower the proven uniform radius when it did, and it cost `steps` covers per run.)"""
    g = sensitivities(bnn, points)
    pos = g[g > 0]
    if pos.size == 0:
        return None
    return _shape_family(tests, bnn, root, np.maximum(g, np.quantile(pos, 0.1)), float(r_S), log,
                         max_boxes, deadline, steps)


def _shape_family(tests, bnn, root, g, floor, log, max_boxes, deadline, steps):
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    lo_k, hi_k = np.log(g[g > 0].min()), np.log(g.max()) + 30
    best = None
    for _ in range(steps):
        if deadline is not None and time.time() > deadline:
            break
        mid = (lo_k + hi_k) / 2
        progress.phase(f"shaped box: K = e^{mid:.2f} (floor {floor:.3g})")
        radii = shaped_radii(g, float(np.exp(mid)), floor)
        rq = [Fraction(int(float(v) * 1024), 1024) for v in radii]
        lo_v = [m - r * s for m, r, s in zip(mu, rq, sd)]
        hi_v = [m + r * s for m, r, s in zip(mu, rq, sd)]
        W = weight_box(bnn, lo_vec=lo_v, hi_vec=hi_v)
        cover = build_cover(tests, bnn, W, root, max_boxes)
        if cover.complete:
            mass = box_mass_lower(lo_v, hi_v, mu, sd)
            log(f"  shaped box K = e^{mid:.2f} (floor {floor:.3g}): verified, mass >= {mass_text(mass)}")
            if best is None or mass > best[2]:
                best = (W, cover, mass, min(rq))
            lo_k = mid
        else:
            log(f"  shaped box K = e^{mid:.2f} (floor {floor:.3g}): open")
            hi_k = mid
    return best
