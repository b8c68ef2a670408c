"""Cover leaves (docs/CERTIFICATE.md, "`weights` (phase 2)": COVER, the leaf tests, proofs B
and C): reading the preorder k-d tree of one weight box, whose root must contain the Lie
bounding box, and discharging each leaf by its reason (B>0, B<0, out:j, cond, tube)."""

import re

import mpmath.libmp as libmp

from .arithmetic import (IV_PREC, ZERO, Powers, frac, iadd, imul, isub, iv_eval, iv_poly, mean_value_form,
                         midpoint, rat_interval, span_interval)
from .limits import MAX_LEAVES, at_most
from .network import Network, iv_forward, iv_jacobian, iv_network, iv_preactivations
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
        # interval operations of one leaf test at most (the cover budget, limits.py): every
        # compiled polynomial twice (the extension and the mean-value form), the network's
        # passes over both layers (forward pass, Jacobian) for every coordinate
        polys = [self.B, *self.dB, *(g for _, g in self.lie)]
        polys += ([q for part in self.parts for q in part[:3]] + [q for row in self.second for t in row for q in t]
                  if target == "state-wise" else [self.p])
        units = len(N.mean["b_0"]) * (N.n_in + 2) + (0 if N.fixed is None else len(N.fixed[1]) * P.S.n)
        self.ops = 2 * sum(sum(len(s) + 1 for _, s in q) for q in polys) + 3 * units * (P.S.n + 1)

    def affine(self, pw: list) -> tuple:
        """A = sum_i D_i (F0_i + R0_i), Bb = sum_i D_i (F1_i + R1_i), and the parts."""
        A, Bb, D, F0s, F1s = ZERO, ZERO, [], [], []
        for dB, F0, F1, R0, R1 in self.parts:
            D.append(iv_eval(dB, pw))
            F0s.append(iadd(iv_eval(F0, pw), R0, IV_PREC))
            F1s.append(iadd(iv_eval(F1, pw), R1, IV_PREC))
            A = iadd(A, imul(D[-1], F0s[-1], IV_PREC), IV_PREC)
            Bb = iadd(Bb, imul(D[-1], F1s[-1], IV_PREC), IV_PREC)
        return A, Bb, D, F0s, F1s

    def cond_mean_value(self, X, Wiv, pw, Bb, D, F0s, F1s, U, pre):
        """Lower end of the mean-value form of A + Bb*pi at the midpoint (docs/CERTIFICATE.md)."""
        C = [(m, m) for m in map(midpoint, X)]
        Ac, Bc, _, _, _ = self.affine(self.pc.compute(C))
        J = iv_jacobian(self.N, Wiv, X, pre)
        hessian, G = {}, []      # kernel: d2B/dx_i dx_k = d2B/dx_k dx_i, each evaluated once
        for k, row in enumerate(self.second):
            dA = dBb = ZERO
            for i, (ddB, dF0, dF1) in enumerate(row):
                if (i, k) not in hessian:
                    hessian[(i, k)] = hessian[(k, i)] = iv_eval(ddB, pw)
                H = hessian[(i, k)]
                dA = iadd(dA, iadd(imul(H, F0s[i], IV_PREC), imul(D[i], iv_eval(dF0, pw), IV_PREC), IV_PREC), IV_PREC)
                dBb = iadd(dBb, iadd(imul(H, F1s[i], IV_PREC), imul(D[i], iv_eval(dF1, pw), IV_PREC), IV_PREC),
                           IV_PREC)
            G.append(iadd(iadd(dA, imul(dBb, U, IV_PREC), IV_PREC), imul(Bb, J[k], IV_PREC), IV_PREC))
        return mean_value_form(iadd(Ac, imul(Bc, iv_forward(self.N, Wiv, C), IV_PREC), IV_PREC), G, X, C)[0]

    def B_range(self, X: list) -> tuple:
        """B(X): the natural extension intersected with the mean-value form at the midpoint."""
        lo, hi = iv_eval(self.B, self.pB.compute(X))
        C, D = [(m, m) for m in map(midpoint, X)], self.pD.compute(X)
        mv = mean_value_form(iv_eval(self.B, self.pB.compute(C)), [iv_eval(d, D) for d in self.dB], X, C)
        return (lo if libmp.mpf_ge(lo, mv[0]) else mv[0]), (hi if libmp.mpf_le(hi, mv[1]) else mv[1])

    def check(self, reason: str, X: list, Wiv) -> str | None:
        if reason in ("B>0", "B<0"):
            lo, hi = self.B_range(X)
            if reason == "B>0":
                return None if libmp.mpf_sign(lo) > 0 else f"lower(B(X)) = {libmp.to_str(lo, 8)} is not > 0"
            return None if libmp.mpf_sign(hi) < 0 else f"upper(B(X)) = {libmp.to_str(hi, 8)} is not < 0"
        if reason.startswith("out:"):
            j = int(reason[4:])
            pw, g = self.lie[j]
            hi = iv_eval(g, pw.compute(X))[1]
            return None if libmp.mpf_sign(hi) < 0 else f"upper(g_{j}(X)) = {libmp.to_str(hi, 8)} is not < 0"
        pw = self.pc.compute(X)
        pre = iv_preactivations(self.N, Wiv, X)
        U = iv_forward(self.N, Wiv, X, pre)
        if reason == "cond":
            A, Bb, D, F0s, F1s = self.affine(pw)
            lo = iadd(A, imul(Bb, U, IV_PREC), IV_PREC)[0]
            if libmp.mpf_sign(lo) > 0:
                return None
            mv = self.cond_mean_value(X, Wiv, pw, Bb, D, F0s, F1s, U, pre)
            if libmp.mpf_sign(mv) > 0:
                return None
            return f"lower(A + Bb*U) = {libmp.to_str(lo, 8)} and its mean-value form {libmp.to_str(mv, 8)} are not > 0"
        lo, hi = isub(U, iv_eval(self.p, pw), IV_PREC)
        if -self.gamma <= frac(lo) and frac(hi) <= self.gamma:
            return None
        return f"U - p(X) in [{libmp.to_str(lo, 8)}, {libmp.to_str(hi, 8)}] is not inside [-gamma, gamma]"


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
    for k, node in enumerate(nodes):
        w = f"{what}.nodes[{k}]"
        if not stack:
            raise Malformed(f"{w}: the tree is already complete ({len(nodes) - k} nodes too many)")
        box = stack.pop()
        if not isinstance(node, list) or not node or node[0] not in ("s", "l"):
            raise Malformed(f"{w}: expected [\"s\", dim, \"at\"] or [\"l\", reason], got {node!r:.80}")
        if node[0] == "s":
            _, d, at = lst(node, w, 3)
            d = integer(d, f"{w} dimension", 0, n - 1)
            at = rat(at, f"{w} split point")
            a, b, ra, rb = box[d]
            if not a < at < b:
                raise Malformed(f"{w}: split point {at} not inside ({a}, {b}) in coordinate {d}")
            ia = rat_interval(at)
            stack.append(box[:d] + ((at, b, ia[0], rb),) + box[d + 1:])  # right, taken second
            stack.append(box[:d] + ((a, at, ra, ia[1]),) + box[d + 1:])
        else:
            _, reason = lst(node, w, 2)
            if not isinstance(reason, str) or not REASON.fullmatch(reason):
                raise Malformed(f"{w}: unknown reason {reason!r:.80}")
            if reason.startswith("out:") and int(reason[4:]) >= n_lie:
                raise Malformed(f"{w}: {reason}: the Lie region has {n_lie} inequalities")
            if not reason.startswith("out:") and reason not in ok_reasons:
                raise Malformed(f"{w}: reason {reason!r} is not allowed with target {target!r}")
            leaves.append((box, reason))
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


def check_cover(P: Problem, N: Network, tests: LeafTests, b: int, box: dict, lo: list, hi: list,
                progress=None, done: int = 0, total: int = 0) -> list:
    """Every leaf of weights.boxes[b].cover holds for the weight box [lo, hi]; progress(leaves
    checked, total, what) now and then (done: the leaves of the boxes before)."""
    wb, out = f"weights.boxes[{b}]", []
    leaves = parse_cover(box["cover"], P.bbox, P.S.n, len(P.lie[0]), tests.target, f"{wb}.cover")
    Wiv = iv_network(N, lo, hi)
    # kernel: the cheap reasons (one polynomial) first, then those with the network
    order = sorted(range(len(leaves)), key=lambda k: leaves[k][1] in ("cond", "tube"))
    for count, k in enumerate(order, 1):
        if progress is not None and count % 512 == 0:
            progress(done + count, total, f"{wb}.cover")
        X, reason = leaves[k]
        why = tests.check(reason, [(c[2], c[3]) for c in X], Wiv)
        if why is not None:
            text = ", ".join(f"[{float(a):.6g}, {float(b):.6g}]" for a, b, _, _ in X)
            out.append(f"{wb}.cover: leaf {k} ({reason!r}) on [{text}] fails: {why}")
            if len(out) == LEAF_FAILURES:
                out.append(f"{wb}.cover: stopped after {LEAF_FAILURES} failing leaves "
                           f"({len(leaves) - count} leaves not checked)")
                break
    return out
