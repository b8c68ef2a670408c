"""Cover leaves (docs/CERTIFICATE.md, "`weights` (phase 2)": COVER, the leaf tests, proofs B
and C): reading the preorder k-d tree of one weight box, whose root must contain the Lie
bounding box, and discharging each leaf by its reason (B>0, B<0, out:j, cond, tube)."""

import contextlib
import gc
import re

import mpmath.libmp as libmp

from .arithmetic import IV_PREC, ZERO, frac, isub, midpoint, rat_interval, span_interval
from .kernel import PolySet, Powers, ends_ints, idot, iv_poly, mean_value_form
from .limits import MAX_LEAVES, at_most
from .network import Network, Pattern, Patterns, iv_hidden, iv_network
from .problem import Problem
from . import values as V
from .values import Malformed, dct, integer, lst, rat

LEAF_FAILURES = 20  # failing leaves reported per weight box before its cover check stops
REASON = re.compile(r"B>0|B<0|cond|tube|out:(0|[1-9][0-9]*)")


class LeafTests:
    """The discharge test of every REASON, compiled once: check() -> None if it holds, else why."""

    def __init__(self, P: Problem, N: Network, target: str):
        self.N, self.target, self.gamma = N, target, P.gamma
        self.pB, self.pD, self.pc = Powers(), Powers(), Powers()  # B; grad B; cond or tube
        self.B = iv_poly(P.B, self.pB)
        self.dB = [iv_poly(d, self.pD) for d in P.dB]
        self.lie = [(pw, iv_poly(g, pw)) for g, pw in ((g, Powers()) for g in P.lie[0])]
        c = lambda q: iv_poly(q, self.pc)  # noqa: E731
        if target == "state-wise":
            self.parts = [(c(d), c(m.F0), c(m.F1), span_interval(*m.R0), span_interval(*m.R1))
                          for d, m in zip(P.dB, P.models)]
            # the mean-value form of the condition: second derivatives of B, first of F0, F1
            self.second = [[(c(d.derivative(k)), c(m.F0.derivative(k)), c(m.F1.derivative(k)))
                            for d, m in zip(P.dB, P.models)] for k in range(P.S.n)]
        else:
            self.p = c(P.p)
        # kernel: the polynomials evaluated together on a leaf are PolySets (each monomial once)
        # (with their Powers: on a leaf whose ends are integers times one power of 2, the power
        # and monomial ranges are exact, Powers.exact and PolySet.exact)
        self.set_B, self.set_dB = PolySet([self.B], powers=self.pB), PolySet(self.dB, powers=self.pD)
        self.set_lie = [PolySet([g], powers=pw) for pw, g in self.lie]
        if target == "state-wise":
            # kernel: F0_i + R0_i and F1_i + R1_i as one exact sum each (R0_i, R1_i the inits)
            self.set_parts = PolySet([q for part in self.parts for q in part[:3]],
                                     [r for _, _, _, R0, R1 in self.parts for r in (ZERO, R0, R1)], self.pc)
            self.pairs = sorted({(min(i, k), max(i, k)) for k, row in enumerate(self.second)
                                 for i, (ddB, _, _) in enumerate(row) if ddB})
            self.set_second = PolySet([self.second[k][i][0] for i, k in self.pairs]
                                      + [q for row in self.second for _, dF0, dF1 in row for q in (dF0, dF1)],
                                      powers=self.pc)
            # where each term of gradient_terms is in set_second's values: the Hessian's (i, k) and
            # the derivatives dF0_i/dx_k, dF1_i/dx_k of coordinate k
            hess = {pair: h for h, pair in enumerate(self.pairs)}
            base = len(self.pairs)
            self.grad_plan = [([(hess[(min(i, k), max(i, k))], i) for i, (ddB, _, _) in enumerate(row) if ddB],
                               [(i, base + 2 * (k * len(row) + i)) for i, (_, dF0, _) in enumerate(row) if dF0],
                               [(i, base + 2 * (k * len(row) + i) + 1) for i, (_, _, dF1) in enumerate(row) if dF1])
                              for k, row in enumerate(self.second)]
            # kernel: dBb_k = sum_i d2B/dx_i dx_k F1s_i + D_i dF1_i/dx_k is the same on every leaf
            # when the second derivatives of B it uses and those F1s are constants and no dF1 is
            # nonzero: then computed once, here, as every leaf would (the parts at any point)
            const = lambda q: all(not slots for _, slots in q)  # noqa: E731
            self.dBb = None
            if all(not dF1 and (not ddB or const(ddB) and const(self.parts[i][2]))
                   for row in self.second for i, (ddB, _, dF1) in enumerate(row)):
                pw0 = self.pc.compute([ZERO] * P.S.n)
                _, _, D0, F0s0, F1s0 = self.affine(pw0)
                self.dBb = [idot(ZERO, dBb) for _, dBb in self.gradient_terms(pw0, D0, F0s0, F1s0)]
        else:
            self.set_p = PolySet([self.p], powers=self.pc)
        # interval operations of one leaf test at most (the cover budget, limits.py): every
        # compiled polynomial twice (the extension and the mean-value form), the network's
        # passes over both layers (forward pass, Jacobian) for every coordinate
        polys = [self.B, *self.dB, *(g for _, g in self.lie)]
        polys += ([q for part in self.parts for q in part[:3]] + [q for row in self.second for t in row for q in t]
                  if target == "state-wise" else [self.p])
        units = len(N.mean["b_0"]) * (N.n_in + 2) + (0 if N.fixed is None else len(N.fixed[1]) * P.S.n)
        self.ops = 2 * sum(sum(len(s) + 1 for _, s in q) for q in polys) + 3 * units * (P.S.n + 1)

    def affine(self, pw: list) -> tuple:
        """A = sum_i D_i (F0_i + R0_i), Bb = sum_i D_i (F1_i + R1_i), and the parts D_i,
        F0_i + R0_i, F1_i + R1_i."""
        vals = self.set_parts(pw)
        D, F0s, F1s = vals[0::3], vals[1::3], vals[2::3]
        return idot(ZERO, zip(D, F0s)), idot(ZERO, zip(D, F1s)), D, F0s, F1s

    def gradient_terms(self, pw, D: list, F0s: list, F1s: list, with_dBb: bool = True) -> list:
        """Per coordinate k, the products whose sums are dA/dx_k and dBb/dx_k on the leaf:
        d2B/dx_i dx_k (F0_i + R0_i) + D_i dF0_i/dx_k, and the same with F1 (with_dBb False:
        dA's alone, dBb's [])."""
        vals = self.set_second(pw)   # kernel: d2B/dx_i dx_k = d2B/dx_k dx_i, each evaluated once
        out = []
        # kernel: the terms' places in vals, fixed (grad_plan); a product with an empty
        # polynomial (exactly 0) is left out
        for hess, dF0, dF1 in self.grad_plan:
            dA = [(vals[h], F0s[i]) for h, i in hess] + [(D[i], vals[f]) for i, f in dF0]
            dBb = ([(vals[h], F1s[i]) for h, i in hess] + [(D[i], vals[f]) for i, f in dF1]) if with_dBb else []
            out.append((dA, dBb))
        return out

    def cond_mean_value(self, X, pw, Bb, D, F0s, F1s, U, pattern: Pattern):
        """Lower end of the mean-value form of A + Bb*pi at the midpoint (docs/CERTIFICATE.md)."""
        C = [(m, m) for m in map(midpoint, X)]
        Ci = ends_ints(C)
        Ac, Bc, _, _, _ = self.affine(self.pc.table(C, Ci))
        G = []
        for k, (dA, dBb) in enumerate(self.gradient_terms(pw, D, F0s, F1s, self.dBb is None)):
            dBb_k = self.dBb[k] if self.dBb is not None else idot(ZERO, dBb)
            G.append(idot(ZERO, dA + [(dBb_k, U), (Bb, pattern.J[k])]))
        return mean_value_form(idot(Ac, [(Bc, pattern.at_point(C, Ci))]), G, X, C)[0]

    def B_natural(self, X: list, Xi: tuple | None = None) -> tuple:
        """The natural extension of B over X (Xi: X's ends as integers, ends_ints, if computed)."""
        return self.set_B(self.pB.table(X, Xi))[0]

    def B_mean_value(self, X: list, Xi: tuple | None = None) -> tuple:
        """The mean-value form of B over X at its midpoint."""
        C = [(m, m) for m in map(midpoint, X)]
        return mean_value_form(self.set_B(self.pB.table(C, ends_ints(C)))[0], self.set_dB(self.pD.table(X, Xi)), X, C)

    def B_range(self, X: list, forms: tuple | None = None) -> tuple:
        """B(X): the natural extension intersected with the mean-value form at the midpoint
        (forms: the two, computed already)."""
        (lo, hi), mv = forms or (self.B_natural(X), self.B_mean_value(X))
        return (lo if libmp.mpf_ge(lo, mv[0]) else mv[0]), (hi if libmp.mpf_le(hi, mv[1]) else mv[1])

    def check(self, reason: str, X: list, Wiv, chunk: "ChunkState | None" = None) -> str | None:
        """None if the leaf X discharges by its reason over the weight box Wiv, else why;
        chunk: what the leaf tests of a chunk on that weight box share (kernel)."""
        chunk = chunk or ChunkState(self.N, Wiv)
        Xi = ends_ints(X)
        if reason in ("B>0", "B<0"):
            # kernel: lower(B(X)) > 0 holds iff it holds for one of the two forms (the intersection
            # takes the larger lower end): the form that discharged the chunk's last B leaf first
            holds = (lambda v: libmp.mpf_sign(v[0]) > 0) if reason == "B>0" else (lambda v: libmp.mpf_sign(v[1]) < 0)
            forms = [self.B_natural, self.B_mean_value]
            if chunk.mean_value_first:
                forms.reverse()
            first = forms[0](X, Xi)
            if holds(first):
                return None
            second = forms[1](X, Xi)
            if holds(second):
                chunk.mean_value_first = not chunk.mean_value_first
                return None
            lo, hi = self.B_range(X, (second, first) if chunk.mean_value_first else (first, second))
            if reason == "B>0":
                return f"lower(B(X)) = {libmp.to_str(lo, 8)} is not > 0"
            return f"upper(B(X)) = {libmp.to_str(hi, 8)} is not < 0"
        if reason.startswith("out:"):
            j = int(reason[4:])
            hi = self.set_lie[j](self.lie[j][0].table(X, Xi))[0][1]
            return None if libmp.mpf_sign(hi) < 0 else f"upper(g_{j}(X)) = {libmp.to_str(hi, 8)} is not < 0"
        pw = self.pc.table(X, Xi)
        d0, d1, h = iv_hidden(self.N, Wiv, X, Xi)
        pattern = chunk.patterns.of(len(X), d0, d1)
        U = pattern.forward(h)
        if reason == "cond":
            A, Bb, D, F0s, F1s = self.affine(pw)
            lo = idot(A, [(Bb, U)])[0]
            if libmp.mpf_sign(lo) > 0:
                return None
            mv = self.cond_mean_value(X, pw, Bb, D, F0s, F1s, U, pattern)
            if libmp.mpf_sign(mv) > 0:
                return None
            return f"lower(A + Bb*U) = {libmp.to_str(lo, 8)} and its mean-value form {libmp.to_str(mv, 8)} are not > 0"
        lo, hi = isub(U, self.set_p(pw)[0], IV_PREC)
        if -self.gamma <= frac(lo) and frac(hi) <= self.gamma:
            return None
        return f"U - p(X) in [{libmp.to_str(lo, 8)}, {libmp.to_str(hi, 8)}] is not inside [-gamma, gamma]"


class ChunkState:
    """kernel: what the leaf tests of one chunk (one weight box) share: the activation patterns
    seen (network.Patterns), and which of B's two forms discharged its last B leaf."""

    def __init__(self, N: Network, Wiv: dict):
        self.patterns, self.mean_value_first = Patterns(N, Wiv), False


def parse_cover(v, bbox, n: int, n_lie: int, target: str, what: str) -> list:
    """COVER -> the leaves [(box, reason)], box a tuple of (lo, hi, raw lo down, raw hi up)."""
    v = dct(v, what, ("root", "nodes"))
    root = V.box(v["root"], n, f"{what}.root")
    for i, ((a, b), (c, d)) in enumerate(zip(root, bbox)):
        if a > c or b < d:
            raise Malformed(f"{what}.root does not contain the Lie bounding box in coordinate {i} "
                            f"([{a}, {b}] vs [{c}, {d}])")
    nodes = lst(v["nodes"], f"{what}.nodes")
    stack, leaves = [tuple((a, b) + span_interval(a, b) for a, b in root)], []
    ok_reasons = {"B>0", "B<0", "cond" if target == "state-wise" else "tube"}
    points, reasons = {}, set()   # kernel: each distinct split string and reason read once
    pop, push, leaf = stack.pop, stack.append, leaves.append
    for k, node in enumerate(nodes):
        if not stack:
            raise Malformed(f"{what}.nodes[{k}]: the tree is already complete ({len(nodes) - k} nodes too many)")
        box = pop()
        if type(node) is not list or len(node) != 3 and len(node) != 2:
            if not isinstance(node, list) or not node or node[0] not in ("s", "l"):
                raise Malformed(f"{what}.nodes[{k}]: expected [\"s\", dim, \"at\"] or [\"l\", reason], got {node!r:.80}")
            lst(node, f"{what}.nodes[{k}]", 3 if node[0] == "s" else 2)
        kind = node[0]
        if kind == "s":
            if len(node) != 3:
                lst(node, f"{what}.nodes[{k}]", 3)
            _, d, at = node
            if type(d) is not int or not 0 <= d < n:
                integer(d, f"{what}.nodes[{k}] dimension", 0, n - 1)
            got = points.get(at) if type(at) is str else None
            if got is None:
                q = rat(at, f"{what}.nodes[{k}] split point")
                got = points[at] = (q, rat_interval(q))
            at, ia = got
            a, b, ra, rb = box[d]
            if not a < at < b:
                raise Malformed(f"{what}.nodes[{k}]: split point {at} not inside ({a}, {b}) in coordinate {d}")
            push(box[:d] + ((at, b, ia[0], rb),) + box[d + 1:])  # right, taken second
            push(box[:d] + ((a, at, ra, ia[1]),) + box[d + 1:])
        elif kind == "l":
            if len(node) != 2:
                lst(node, f"{what}.nodes[{k}]", 2)
            reason = node[1]
            if type(reason) is not str or reason not in reasons:
                if not isinstance(reason, str) or not REASON.fullmatch(reason):
                    raise Malformed(f"{what}.nodes[{k}]: unknown reason {reason!r:.80}")
                if reason.startswith("out:") and int(reason[4:]) >= n_lie:
                    raise Malformed(f"{what}.nodes[{k}]: {reason}: the Lie region has {n_lie} inequalities")
                if not reason.startswith("out:") and reason not in ok_reasons:
                    raise Malformed(f"{what}.nodes[{k}]: reason {reason!r} is not allowed with target {target!r}")
                reasons.add(reason)
            leaf((box, reason))
        else:
            raise Malformed(f"{what}.nodes[{k}]: expected [\"s\", dim, \"at\"] or [\"l\", reason], got {node!r:.80}")
    if stack:
        raise Malformed(f"{what}.nodes: the tree is incomplete ({len(stack)} subtrees missing)")
    return leaves


def count_leaves(boxes: list) -> int:
    """The leaves the covers of the weight boxes claim (their "l" nodes), at most MAX_LEAVES."""
    total = 0
    for b, box in enumerate(boxes):
        nodes = dct(dct(box, f"weights.boxes[{b}]", ("cover",))["cover"], f"weights.boxes[{b}].cover",
                    ("nodes",))["nodes"]
        total += sum(1 for node in lst(nodes, f"weights.boxes[{b}].cover.nodes") if isinstance(node, list) and node and node[0] == "l")
        at_most(total, MAX_LEAVES, "weights: cover leaves")
    return total


CHUNK = 1024  # leaves per chunk of work (fixed: the chunks do not depend on the workers)


def check_chunk(tests: LeafTests, chunk: tuple) -> tuple:
    """(first, leaves checked, [(k, why)]) for chunk = (first, Wiv, [(k, reason, X)]): the leaf
    tests of one chunk, at most LEAF_FAILURES failures (pure: the same answer wherever it runs)."""
    first, Wiv, items = chunk
    failures, count, state = [], 0, ChunkState(tests.N, Wiv)
    with no_gc():
        for k, reason, X in items:
            count += 1
            why = tests.check(reason, X, Wiv, state)
            if why is not None:
                failures.append((k, why))
                if len(failures) == LEAF_FAILURES:
                    break
    return first, count, failures


@contextlib.contextmanager
def no_gc():
    """kernel: Python's cycle collector paused for a chunk of leaf tests (they make no reference
    cycles, only many short-lived tuples, and a dask worker's heap made each collection slow)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def cover_chunks(P: Problem, N: Network, tests: LeafTests, b: int, box: dict, lo: list, hi: list) -> tuple:
    """The leaves of weights.boxes[b].cover for the weight box [lo, hi], and their chunks."""
    leaves = parse_cover(box["cover"], P.bbox, P.S.n, len(P.lie[0]), tests.target, f"weights.boxes[{b}].cover")
    Wiv = iv_network(N, lo, hi)
    # kernel: the cheap reasons (one polynomial) first, then those with the network
    net = [k for k, (_, reason) in enumerate(leaves) if reason in ("cond", "tube")]
    items = [(k, reason, [(c[2], c[3]) for c in X]) for k, (X, reason) in enumerate(leaves)
             if reason not in ("cond", "tube")]
    items += [(k, leaves[k][1], [(c[2], c[3]) for c in leaves[k][0]]) for k in net]
    return leaves, [(i, Wiv, items[i:i + CHUNK]) for i in range(0, len(items), CHUNK)]


def cover_reasons(b: int, leaves: list, chunks: list, answers: list) -> list:
    """The reasons of one box from the answers of its chunks, in chunk order: every leaf must
    have been checked (each chunk answered for all of its leaves, or stopped at a failure)."""
    wb, out, stopped = f"weights.boxes[{b}]", [], False
    for (first, _, items), (got, count, failures) in zip(chunks, answers, strict=True):
        if got != first or not (count == len(items) or len(failures) == LEAF_FAILURES and count <= len(items)):
            raise RuntimeError(f"{wb}.cover: chunk {first} answered for the wrong leaves")  # not with a sound executor
        stopped |= count < len(items)
        for k, why in failures:
            if len(out) == LEAF_FAILURES:
                stopped = True
                break
            text = ", ".join(f"[{float(a):.6g}, {float(b):.6g}]" for a, b, _, _ in leaves[k][0])
            out.append(f"{wb}.cover: leaf {k} ({leaves[k][1]!r}) on [{text}] fails: {why}")
    if stopped:
        out.append(f"{wb}.cover: stopped after {LEAF_FAILURES} failing leaves (the others are not reported)")
    return out
