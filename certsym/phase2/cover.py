"""The cover: an adaptive k-d tree over the Lie bounding box whose every leaf is discharged by
a reason of docs/CERTIFICATE.md (B>0, B<0, out:j, cond, tube), built breadth first with the
vectorized leaf tests, and its encoding as the certificate's preorder node list."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from certsym import executor, progress
from certsym.checker.cover import no_gc
from certsym.errors import CertsymError
from certsym.phase2.intervals import float_down, float_up
from certsym.phase2.leaf_tests import LeafTests
from certsym.phase2.network_bounds import WeightBox
from certsym.poly import polynomial as P


SPREAD_BOXES = 2048  # from the first level with this many boxes to test, subtrees are handed out
GROUP_BOXES = 1024   # boxes per group of subtrees at most (fixed: the groups do not depend on the workers)
CLASSIFY_BOXES = 4096  # a batch's level is classified in slices of at most this many boxes
GROUP_MULTIPLE = 4   # the groups of a round come in multiples of this, so 2 or 4 workers share them evenly
PREFETCH_LEVELS = 10  # the first levels' boxes (of a full tree: 1023) are classified in one call


@dataclass
class Cover:
    root: list[tuple[float, float]]
    nodes: list                     # preorder: ("s", dim, at) or ("l", reason)
    leaves: int
    complete: bool
    open_boxes: np.ndarray | None = None
    level_points: np.ndarray | None = None     # centres of the 'cond'/'tube' leaves


@dataclass
class _Grown:
    """The subtrees of a list of boxes, grown breadth first (_grow): per box its preorder
    nodes with None for a box left open; the open boxes in that preorder, with their depths."""
    trees: list
    leaves: int
    tested: int
    open_lo: np.ndarray
    open_hi: np.ndarray
    open_depth: np.ndarray
    too_deep: bool
    level_points: list
    open_counts: list   # per box: how many of its subtree's nodes are open (None)


def build_cover(tests: LeafTests, bnn, W: WeightBox, root, max_boxes: int = 200_000,
                max_depth: int = 40, runner=None) -> Cover:
    """Adaptive k-d tree; split the widest side (relative to the root) at its midpoint. Grown
    breadth first here until a level has SPREAD_BOXES boxes to test; from then on in rounds:
    the open (untested) boxes in fixed groups of at most GROUP_BOXES (every G-th box) through
    the run's executor (in chunks of groups, each chunk's groups grown as one batch), each
    group grown with its share (by boxes) of the budget left, until none is open, or the
    budget cannot test the open boxes (as breadth first: the cover is incomplete when a
    level's boxes would exceed max_boxes), or a box would exceed max_depth. Each box's subtree
    depends on that box alone, and every round on the boxes and constants alone: the cover is
    the same for any executor (and, when complete, the same tree as breadth first). runner:
    the executor of the groups (default the run's, certsym.executor.current())."""
    rlo = np.array([a for a, _ in root], float)
    rhi = np.array([b for _, b in root], float)
    width0 = np.maximum(rhi - rlo, 1e-300)
    first = _Prefetched(tests, bnn, W, rlo, rhi, width0, min(PREFETCH_LEVELS, max_depth + 1), max_boxes)
    g = _grow(first, bnn, W, rlo[None, :], rhi[None, :], np.zeros(1, np.int64), width0,
              max_boxes, max_depth, SPREAD_BOXES)
    tree, leaves, tested, levels = g.trees[0], g.leaves, g.tested, list(g.level_points)
    lo, hi, dep, too_deep = g.open_lo, g.open_hi, g.open_depth, g.too_deep
    while lo.shape[0] and not too_deep and tested + lo.shape[0] <= max_boxes:
        n, left = lo.shape[0], max_boxes - tested
        # group g takes the open boxes g, g + G, g + 2G, ... (G groups): neighbouring boxes, whose
        # subtrees are alike (deep near B's zero set), go to different groups
        G = GROUP_MULTIPLE * -(-n // (GROUP_MULTIPLE * GROUP_BOXES))
        groups = [np.arange(g, n, G) for g in range(G)]
        budgets = [(left * len(k)) // n for k in groups]
        ex = runner or executor.current()
        # kernel: the groups go out in K chunks, one per worker thread, each grown as one batch
        # (_grow_groups: the same subtrees as group by group); K depends on the executor, the
        # groups do not. (The bicycle on 2 workers: 0.86-0.92 s with 2 chunks, 0.95-1.1 s with
        # 4: a worker's result was fetched while it computed its next chunk.)
        K = min(G, ex.threads())
        shares = [list(range(c, G, K)) for c in range(K)]
        chunks = [([(lo[groups[g]], hi[groups[g]], dep[groups[g]], budgets[g]) for g in share], width0, max_depth)
                  for share in shares]
        progress.detail(f"cover: {tested} boxes tested, {n} open in {G} groups of subtrees")
        grown = ex.map(grow_chunk, (tests, bnn, W), chunks)
        parts = [None] * G
        for share, got in zip(shares, grown):
            for g, part in zip(share, got):
                parts[g] = part
        subtrees, opened = [None] * n, [None] * n   # per open box: its subtree, its open boxes
        for k, part in zip(groups, parts):
            at = np.cumsum([0] + part.open_counts)   # kernel: counted where the subtrees grew
            for j, (box, t) in enumerate(zip(k, part.trees)):
                subtrees[box], opened[box] = t, slice(at[j], at[j + 1])
        tree = _graft(tree, subtrees)
        leaves += sum(part.leaves for part in parts)
        tested += sum(part.tested for part in parts)
        levels += [p for part in parts for p in part.level_points]
        part_of = {box: part for k, part in zip(groups, parts) for box in k.tolist()}
        lo = np.vstack([part_of[b].open_lo[opened[b]] for b in range(n)])
        hi = np.vstack([part_of[b].open_hi[opened[b]] for b in range(n)])
        dep = np.concatenate([part_of[b].open_depth[opened[b]] for b in range(n)])
        too_deep = any(part.too_deep for part in parts)
    if lo.shape[0]:
        return Cover(root, [], leaves, False, np.stack([lo, hi], 2))
    return Cover(root, tree, leaves, True, level_points=np.vstack(levels))


def _halves(lo, hi, width0) -> tuple:
    """The cover's split of every box: the widest side relative to the root's (the first such)
    at its midpoint. (axis, at, the left halves' hi, the right halves' lo)."""
    axis = np.argmax((hi - lo) / width0, axis=1)
    rows = np.arange(lo.shape[0])
    at = (lo[rows, axis] + hi[rows, axis]) / 2
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[rows, axis] = at
    right_lo[rows, axis] = at
    return axis, at, left_hi, right_lo


class _Prefetched:
    """The leaf tests with the codes of the first `levels` levels of the full tree below the
    root (every box split by _halves, as _grow_groups splits it) classified beforehand in
    one call: breadth first, those levels are 10 calls of 1 to 512 boxes, each with the fixed
    cost of some 600 array operations (5-6 ms on the bicycle), and the tree is nearly full
    there. Each box's code depends on that box alone (LeafTests.classify), so a code looked up
    is the code the box gets; a box not among them (a level past them) is classified then."""

    def __init__(self, tests: LeafTests, bnn, W, rlo, rhi, width0, levels: int, max_boxes: int):
        self.tests, self.known = tests, {}
        lo, hi, parts = rlo[None, :], rhi[None, :], []
        for _ in range(levels):
            if sum(len(a) for a, _ in parts) + len(lo) > max_boxes:
                break
            parts.append((lo, hi))
            _, _, left_hi, right_lo = _halves(lo, hi, width0)
            lo, hi = np.vstack([lo, right_lo]), np.vstack([left_hi, hi])
        if parts:
            lo, hi = np.vstack([a for a, _ in parts]), np.vstack([b for _, b in parts])
            code = tests.classify(bnn, W, lo, hi)
            self.known = {(a.tobytes(), b.tobytes()): int(c) for a, b, c in zip(lo, hi, code)}

    def classify(self, bnn, W, lo, hi) -> np.ndarray:
        got = [self.known.get((a.tobytes(), b.tobytes())) for a, b in zip(lo, hi)]
        miss = np.array([k for k, c in enumerate(got) if c is None], np.int64)
        code = np.array([0 if c is None else c for c in got], np.int64)
        if miss.size:
            code[miss] = self.tests.classify(bnn, W, lo[miss], hi[miss])
        return code


def grow_chunk(shared: tuple, chunk: tuple) -> list:
    """Groups of subtrees, each grown within its budget, as one batch (pure: the same answer
    wherever it runs): [_Grown per group]."""
    tests, bnn, W = shared
    groups, width0, max_depth = chunk
    with no_gc():
        return _grow_groups(tests, bnn, W, groups, width0, max_depth)


def _graft(tree: list, subtrees: list) -> list:
    """The preorder list `tree` with its open boxes (None), in order, replaced by `subtrees`."""
    it = iter(subtrees)
    out = [node for part in tree for node in (next(it) if part is None else [part])]
    if next(it, False) is not False:
        raise AssertionError("cover: more subtrees than open boxes")    # pragma: no cover
    return out


def _grow(tests, bnn, W, lo, hi, dep, width0, budget, max_depth, stop_at) -> _Grown:
    """The subtrees of the boxes [lo, hi] (depths dep), breadth first, while the boxes tested
    stay within `budget` and no box passes max_depth: the first level that would exceed the
    budget (or, with stop_at, that has stop_at boxes) is left open, untested. Python's cycle
    collector is paused meanwhile (the trees are many small tuples and dicts, no cycles; its
    full collections had taken about a tenth of the bicycle's cover)."""
    with no_gc():
        return _grow_tree(tests, bnn, W, lo, hi, dep, width0, budget, max_depth, stop_at)


def _grow_tree(tests, bnn, W, lo, hi, dep, width0, budget, max_depth, stop_at) -> _Grown:
    return _grow_groups(tests, bnn, W, [(lo, hi, dep, budget)], width0, max_depth, stop_at)[0]


def _trees(roots, split: dict, reason: dict, open_at: dict) -> tuple:
    """(preorder nodes per root, None for an open box; the open boxes' indices in that order;
    leaves; the open boxes per root) of the split tree below the roots."""
    trees, order, leaves, counts = [], [], 0, []
    for r in roots:
        before = len(order)
        nodes, stack = [], [r]
        while stack:
            node = stack.pop()
            if node in split:
                d, a, left, right = split[node]
                nodes.append(("s", d, a))
                stack.append(right)
                stack.append(left)
            elif node in open_at:
                nodes.append(None)
                order.append(open_at[node])
            else:
                nodes.append(("l", reason[node]))
                leaves += 1
        trees.append(nodes)
        counts.append(len(order) - before)
    return trees, np.array(order, dtype=np.int64), leaves, counts


def _grow_groups(tests, bnn, W, groups: list, width0, max_depth, stop_at=None) -> list:
    """The subtrees of every group (lo, hi, dep, budget), each grown breadth first as _grow
    describes, the levels of all groups classified together: per group the _Grown it would
    have alone. Each box's test depends on that box alone; within a group the boxes keep their
    order (left children, then right children; a group's boxes are picked by masks, which keep
    it), and each group stops on its own (its budget, stop_at, max_depth), its boxes then left
    open."""
    n_groups = len(groups)
    lo = np.vstack([g[0] for g in groups])
    hi = np.vstack([g[1] for g in groups])
    dep = np.concatenate([g[2] for g in groups])
    gid = np.concatenate([np.full(len(g[0]), k, np.int64) for k, g in enumerate(groups)])
    budget = np.array([g[3] for g in groups], np.int64)
    roots = np.cumsum([0] + [len(g[0]) for g in groups])
    ids = np.arange(len(lo), dtype=np.int64)
    reason, split, levels = {}, {}, [[] for _ in range(n_groups)]
    total, too_deep = np.zeros(n_groups, np.int64), [False] * n_groups
    opened = [None] * n_groups           # per group: its open boxes (lo, hi, dep, ids), once it stops
    next_id = len(lo)

    def close(stop, deep: bool) -> None:   # the groups in stop leave their boxes open
        nonlocal lo, hi, dep, ids, gid
        for k in np.flatnonzero(stop):
            at = gid == k
            opened[k] = (lo[at], hi[at], dep[at], ids[at])
            too_deep[k] = deep
        keep = ~stop[gid]
        lo, hi, dep, ids, gid = lo[keep], hi[keep], dep[keep], ids[keep], gid[keep]

    while lo.shape[0]:
        count = np.bincount(gid, minlength=n_groups)
        close((count > 0) & ((total + count > budget) | (stop_at is not None and count >= stop_at)), False)
        if not lo.shape[0]:
            break
        total += np.bincount(gid, minlength=n_groups)
        progress.detail(f"cover level {int(dep.max())}: {int(total.sum())} boxes tested, {lo.shape[0]} to test")
        # kernel: classified in slices of at most CLASSIFY_BOXES (each box's code depends on it
        # alone): whole levels of a batch were slower (the bicycle's union search: 20 -> 24-29 s,
        # with 3-9 times the system time: fresh pages for the larger arrays), and so were slices
        # of 1024 or 2048 (more calls)
        code = np.concatenate([tests.classify(bnn, W, lo[i:i + CLASSIFY_BOXES], hi[i:i + CLASSIFY_BOXES])
                               for i in range(0, lo.shape[0], CLASSIFY_BOXES)])
        done = code != 0
        cond = code == 3
        for k in np.unique(gid[cond]):
            at = cond & (gid == k)
            levels[k].append((lo[at] + hi[at]) / 2)
        for k in np.flatnonzero(done):
            reason[int(ids[k])] = int(code[k])
        lo, hi, ids, dep, gid = lo[~done], hi[~done], ids[~done], dep[~done], gid[~done]
        if not lo.shape[0]:
            break
        deep = np.zeros(n_groups, bool)
        deep[gid[dep + 1 > max_depth]] = True
        close(deep, True)
        if not lo.shape[0]:
            break
        axis, at, left_hi, right_lo = _halves(lo, hi, width0)
        rows = np.arange(lo.shape[0])
        child = next_id + 2 * rows
        for k in range(lo.shape[0]):
            split[int(ids[k])] = (int(axis[k]), float(at[k]), int(child[k]), int(child[k]) + 1)
        next_id += 2 * lo.shape[0]
        # within each group: its left children, then its right children (_grow_tree's order)
        lo, hi = np.vstack([lo, right_lo]), np.vstack([left_hi, hi])
        ids, dep, gid = np.concatenate([child, child + 1]), np.concatenate([dep, dep]) + 1, np.concatenate([gid, gid])
    out = []
    for k in range(n_groups):
        olo, ohi, odep, oids = opened[k] if opened[k] is not None else (np.zeros((0, lo.shape[1])), np.zeros((0, lo.shape[1])),
                                                                          np.zeros(0, np.int64), np.zeros(0, np.int64))
        open_at = {int(i): j for j, i in enumerate(oids.tolist())}
        trees, perm, leaves, counts = _trees(range(roots[k], roots[k + 1]), split, reason, open_at)
        out.append(_Grown(trees, leaves, int(total[k]), olo[perm], ohi[perm], odep[perm], too_deep[k],
                          [p for p in levels[k] if len(p)] or [np.zeros((0, len(width0)))], counts))
    return out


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


def cover_root(system) -> list[tuple[float, float]]:
    box = system.lie_bounding_box()
    if box is None:
        raise CertsymError(f"{system.name}: the cover needs a box or ball domain")
    return [(float_down(a), float_up(b)) for a, b in box]
