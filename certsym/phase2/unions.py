"""Safe weight sets made of several boxes: a branch-and-bound union, and the paper's sampling.

Both return disjoint weight boxes, each verified by its own rigorous cover (cover.build_cover);
the mass of the union is the sum of the boxes' masses (mass.box_mass_lower, arb). Float
computations here (sensitivities, mass estimates for ordering) only steer the search.

Branch and bound (`grow_union`): around a verified core box C (S or the shaped box) take an
outer box O = mu +- rho_k sigma_k with rho_k > the core's radius in weight k. O minus C is the
disjoint union of 2K slabs: for weight number k (in an order) and a side, the slab has weights
before k inside C, weight k in the shell between C and O on that side, and weights after k
anywhere in O. Each slab is tested; one that fails is halved along the weight with the
largest sensitivity times width, and so on, largest estimated mass first, within a time,
box and leaf budget. The verified pieces join C.

The paper's Algorithm 1 (`sampled_boxes`): boxes w' +- Delta sigma around weights w' drawn
from the posterior, kept when they verify. The paper then combined the kept boxes per
coordinate, which is not sound (a product of unions is larger than the union of products);
here only boxes disjoint from those already kept are added, and the mass is their sum.
"""

from __future__ import annotations

import heapq
import math
import time
from fractions import Fraction

import numpy as np

from tqdm import tqdm

from certsym import executor, progress
from certsym.phase2.cover import build_cover
from certsym.phase2.network_bounds import weight_box


def _log_mass_estimate(lo, hi, mu, sd) -> float:
    """log of the Gaussian mass of a box, in floats (ordering only)."""
    total = 0.0
    for a, b, m, s in zip(lo, hi, mu, sd):
        za, zb = float((a - m) / s) / math.sqrt(2), float((b - m) / s) / math.sqrt(2)
        if za >= 0:
            p = (math.erfc(za) - math.erfc(zb)) / 2
        elif zb <= 0:
            p = (math.erfc(-zb) - math.erfc(-za)) / 2
        else:
            p = (math.erf(zb) - math.erf(za)) / 2
        if p <= 0:
            return -math.inf
        total += math.log(p)
    return total


BATCH = 8    # slabs popped and verified together (a fixed count: the same union on any executor)


def _verify(tests, bnn, root, lo, hi, max_boxes, runner=None):
    cover = build_cover(tests, bnn, weight_box(bnn, lo_vec=lo, hi_vec=hi), root, max_boxes, runner=runner)
    return cover if cover.complete else None


def verify_chunk(shared: tuple, box: tuple):
    """The complete cover of one weight box, or None (pure: the same wherever it runs; built
    in the process that runs the chunk, whose own executor may be a copy of the run's)."""
    tests, bnn, root, max_boxes = shared
    return _verify(tests, bnn, root, *box, max_boxes, runner=executor.serial())


def slabs(core_lo, core_hi, out_lo, out_hi, order) -> list[tuple[list, list]]:
    """The disjoint slabs whose union with the core C is the outer box O (C inside O)."""
    pieces = []
    lo, hi = list(out_lo), list(out_hi)
    for k in order:
        if out_lo[k] < core_lo[k]:
            a, b = list(lo), list(hi)
            a[k], b[k] = out_lo[k], core_lo[k]
            pieces.append((a, b))
        if core_hi[k] < out_hi[k]:
            a, b = list(lo), list(hi)
            a[k], b[k] = core_hi[k], out_hi[k]
            pieces.append((a, b))
        lo[k], hi[k] = core_lo[k], core_hi[k]      # later slabs keep weight k inside C
    return pieces


def outer_radii(core_lo, core_hi, mu, sd, grow: float, cap: float = 8.0) -> list[Fraction]:
    """rho_k = grow * (core radius in weight k) + 1/4, at most cap, on a 1/1024 grid."""
    out = []
    for a, b, m, s in zip(core_lo, core_hi, mu, sd):
        r = float(min(m - a, b - m) / s)
        out.append(Fraction(math.floor(min(cap, max(r, grow * r + 0.25)) * 1024), 1024))
    return out


def grow_union(tests, bnn, root, core, sens, log, max_boxes: int, deadline: float | None,
               leaf_budget: int, grow: float = 1.1, max_pieces: int = 48,
               max_depth: int = 6, max_tests: int | None = None):
    """Verified disjoint boxes outside the core (core = (lo, hi, cover)); see the module text.
    Stops after max_pieces kept, max_tests boxes tested or at the deadline (time.time(); None:
    none). Returns [(lo, hi, cover)] (the core not included)."""
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    core_lo, core_hi, core_cover = core
    rho = outer_radii(core_lo, core_hi, mu, sd, grow)
    out_lo = [min(m - r * s, a) for m, r, s, a in zip(mu, rho, sd, core_lo)]
    out_hi = [max(m + r * s, b) for m, r, s, b in zip(mu, rho, sd, core_hi)]
    order = list(np.argsort(-np.asarray(sens)))   # the most sensitive weight first
    heap, tick = [], 0
    for lo, hi in slabs(core_lo, core_hi, out_lo, out_hi, order):
        heapq.heappush(heap, (-_log_mass_estimate(lo, hi, mu, sd), tick, 0, lo, hi))
        tick += 1
    kept, leaves, tested = [], core_cover.leaves, 0
    # a piece whose cover needs far more leaves than the core's is abandoned early
    max_boxes = min(max_boxes, 4 * core_cover.leaves + 2000)
    bar = tqdm(total=max_pieces, desc="weight-space branch and bound", unit="box",
               leave=False, disable=None)
    while (heap and len(kept) < max_pieces and (max_tests is None or tested < max_tests)
           and (deadline is None or time.time() < deadline)):
        batch = []
        while heap and len(batch) < min(BATCH, max_pieces - len(kept),
                                         BATCH if max_tests is None else max_tests - tested):
            entry = heapq.heappop(heap)
            if entry[0] != math.inf:
                batch.append(entry)
        if not batch:
            continue
        progress.phase(f"union (branch and bound): {len(kept)} boxes kept of {tested} tested, {leaves} leaves")
        covers = executor.current().map(verify_chunk, (tests, bnn, root, max_boxes),
                                        [(lo, hi) for _, _, _, lo, hi in batch])
        for (_, _, depth, lo, hi), cover in zip(batch, covers):
            tested += 1
            if cover is not None and leaves + cover.leaves <= leaf_budget and len(kept) < max_pieces:
                kept.append((lo, hi, cover))
                leaves += cover.leaves
                bar.update(1)
                continue
            if cover is not None or depth >= max_depth:
                continue
            _split(heap, lo, hi, depth, sd, sens, mu, tick)
            tick += 2
    bar.close()
    log(f"  branch and bound: {len(kept)} of {tested} weight boxes verified "
        f"({leaves} cover leaves in all)")
    return kept


def _split(heap, lo, hi, depth, sd, sens, mu, tick):
    """Halve a failed slab along the weight of largest sensitivity times width (in sigmas)."""
    widths = [float((b - a) / s) * g for a, b, s, g in zip(lo, hi, sd, sens)]
    j = int(np.argmax(widths))
    if widths[j] <= 0:
        return
    mid = (lo[j] + hi[j]) / 2
    for k, (a_, b_) in enumerate(((lo[j], mid), (mid, hi[j]))):
        l2, h2 = list(lo), list(hi)
        l2[j], h2[j] = a_, b_
        heapq.heappush(heap, (-_log_mass_estimate(l2, h2, mu, sd), tick + k, depth + 1, l2, h2))


def _disjoint(lo, hi, boxes) -> bool:
    return all(any(hi[k] <= b_lo[k] or b_hi[k] <= lo[k] for k in range(len(lo)))
               for b_lo, b_hi, _ in boxes)


def sampled_boxes(tests, bnn, root, delta: Fraction, count: int, rng, log, max_boxes: int,
                  deadline: float | None, leaf_budget: int, max_pieces: int = 48,
                  avoid=()):
    """The paper's Algorithm 1, made sound: boxes w' +- delta*sigma at posterior samples w',
    kept when verified and disjoint from the boxes kept before. Returns [(lo, hi, cover)]."""
    mu, sd = bnn.exact_mean_vector(), bnn.exact_std_vector()
    kept, leaves = [], 0
    avoid = list(avoid)
    for _ in range(count):
        if (deadline is not None and time.time() > deadline) or len(kept) >= max_pieces:
            break
        z = rng.standard_normal(len(mu))
        centre = [m + Fraction(round(float(v) * 1024), 1024) * s for m, v, s in zip(mu, z, sd)]
        lo = [c - delta * s for c, s in zip(centre, sd)]
        hi = [c + delta * s for c, s in zip(centre, sd)]
        if not _disjoint(lo, hi, kept + avoid):
            continue
        progress.phase(f"sampled boxes: {len(kept)} kept")
        cover = _verify(tests, bnn, root, lo, hi, max_boxes)
        if cover is not None and leaves + cover.leaves <= leaf_budget:
            kept.append((lo, hi, cover))
            leaves += cover.leaves
    log(f"  sampled boxes (Algorithm 1, delta = {float(delta):g}): {len(kept)} of {count} kept")
    return kept
