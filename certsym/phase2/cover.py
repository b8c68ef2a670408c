"""The cover: an adaptive k-d tree over the Lie bounding box whose every leaf is discharged by
a reason of docs/CERTIFICATE.md (B>0, B<0, out:j, cond, tube), built breadth first with the
vectorized leaf tests, and its encoding as the certificate's preorder node list."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from certsym import executor, progress
from certsym.errors import CertsymError
from certsym.phase2.intervals import float_down, float_up
from certsym.phase2.leaf_tests import LeafTests
from certsym.phase2.network_bounds import WeightBox
from certsym.poly import polynomial as P


CHUNK_ROWS = 512    # boxes per chunk of a level (fixed: the chunks do not depend on the workers)
SPREAD_ROWS = 2048  # levels of fewer boxes are classified here: a round trip would cost more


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
        progress.detail(f"cover level {depth}: {total} boxes tested, {lo.shape[0]} to test")
        code = classify(tests, bnn, W, lo, hi)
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


def classify_chunk(shared: tuple, chunk: tuple) -> np.ndarray:
    tests, bnn, W = shared
    return tests.classify(bnn, W, *chunk)


def classify(tests: LeafTests, bnn, W: WeightBox, lo, hi) -> np.ndarray:
    """tests.classify over the boxes, in chunks of CHUNK_ROWS through the run's executor (each
    box's code depends on that box alone: the same codes for any chunking and any worker)."""
    if lo.shape[0] < max(SPREAD_ROWS, 2 * CHUNK_ROWS) or not executor.current().parallel:
        return tests.classify(bnn, W, lo, hi)
    chunks = [(lo[i:i + CHUNK_ROWS], hi[i:i + CHUNK_ROWS]) for i in range(0, lo.shape[0], CHUNK_ROWS)]
    return np.concatenate(executor.current().map(classify_chunk, (tests, bnn, W), chunks))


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
