"""The network and the weight set W (docs/CERTIFICATE.md, "`weights` (phase 2)"): reading the
exact parameters and the Bayesian index; the boxes of W (radius, inner radius, disjoint
interiors) and the Gaussian mass of W in arb (python-flint), z = (bound - mu_k)/(sigma_k sqrt 2);
the interval forward pass and Jacobian of pi_w over a leaf and a weight box (proof A)."""

import collections
import decimal
import itertools
from fractions import Fraction

import flint

from .arithmetic import (IV_PREC, MASS_PREC, ONE, ZERO, ZERO_ONE, arb_exact, arb_precision, arb_q, drelu, imul,
                         rat_interval, relu, span_interval)
from .kernel import FixedDot, idot, rounded
from .limits import MAX_BOXES, MAX_PATTERN_ENTRIES, MAX_UNITS, at_most
from .values import Malformed, dct, lst, rat

PARAMS = ("W_0", "b_0", "W_1", "b_1")


# Exact parameters (flat, row-major) of u = h1 W_1 + b_1, h1 = relu(h0 W_0 + b_0), h0 = relu(x mW
# + mb) with a fixed layer (mW rows, mb), else x; bayes: the entries with std > 0, mu, sd theirs.
Network = collections.namedtuple("Network", "fixed mean std shape n_in bayes mu sd")


def _matrix(v, what: str, rows: int | None, cols: int | None) -> list:
    """rows x cols rationals (cols None: as many as the first row has), not empty."""
    v = lst(v, what, rows)
    cols = len(lst(v[0], f"{what}[0]")) if v and cols is None else cols
    if not v or cols < 1:
        raise Malformed(f"{what}: expected a non-empty matrix")
    at_most(cols, MAX_UNITS, f"{what}: units of a layer")
    return [[rat(s, f"{what}[{i}][{j}]") for j, s in enumerate(lst(row, f"{what}[{i}]", cols))]
            for i, row in enumerate(v)]


def _vector(v, what: str, n: int) -> list:  # n >= 1 rationals
    return [rat(s, f"{what}[{i}]") for i, s in enumerate(lst(v, what, n))]


def parse_network(v, n: int) -> Network:
    """weights.network: shapes consistent with the n states, rational entries, std >= 0."""
    v = dct(v, "weights.network", ("fixed_layer", "mean", "std"))
    fixed = None
    if v["fixed_layer"] is not None:
        fl = dct(v["fixed_layer"], "weights.network.fixed_layer", ("W", "b"))
        W = _matrix(fl["W"], "weights.network.fixed_layer.W", n, None)
        fixed = (W, _vector(fl["b"], "weights.network.fixed_layer.b", len(W[0])))
    n_in = n if fixed is None else len(fixed[1])
    parts, shape = {}, {}
    for part in ("mean", "std"):
        d, w = dct(v[part], f"weights.network.{part}", PARAMS), f"weights.network.{part}"
        W0 = _matrix(d["W_0"], f"{w}.W_0", n_in, shape["W_0"][1] if "W_0" in shape else None)
        H = len(W0[0])
        arrays = {"W_0": W0, "b_0": [_vector(d["b_0"], f"{w}.b_0", H)],
                  "W_1": _matrix(d["W_1"], f"{w}.W_1", H, 1), "b_1": [_vector(d["b_1"], f"{w}.b_1", 1)]}
        shape.update({"W_0": (n_in, H), "b_0": (H,), "W_1": (H, 1), "b_1": (1,)})
        parts[part] = {p: [q for row in a for q in row] for p, a in arrays.items()}
    if bad := [p for p in PARAMS if any(s < 0 for s in parts["std"][p])]:
        raise Malformed(f"weights.network.std.{bad[0]}: negative standard deviation")
    bayes = [(p, k) for p in PARAMS for k, s in enumerate(parts["std"][p]) if s > 0]
    return Network(fixed, parts["mean"], parts["std"], shape, n_in, bayes,
                   [parts["mean"][p][k] for p, k in bayes], [parts["std"][p][k] for p, k in bayes])


def check_bayes_index(N: Network, index, what: str) -> None:
    """The Bayesian index lists the entries with std > 0, as [name, flat index], in order."""
    if index != [[p, k] for p, k in N.bayes] or any(type(e[1]) is not int for e in index):
        raise Malformed(f"{what}: must list the {len(N.bayes)} entries with std > 0 "
                        "(W_0 row-major, b_0, W_1, b_1), in order")


def parse_boxes(N: Network, boxes, reasons: list, work) -> list:
    """weights.boxes -> [(lo, hi)]: lo <= hi, exactly mean -+ r*std with a radius, containing
    mean -+ r*std with an inner radius, pairwise disjoint interiors."""
    K, out, mu, sd = len(N.bayes), [], N.mu, N.sd
    at_most(len(lst(boxes, "weights.boxes")), MAX_BOXES, "weights.boxes: boxes")
    work.spend("disjoint", len(boxes) ** 2 / 2 * K, f"weights.boxes: {len(boxes)} boxes of {K} weights")
    for b, box in enumerate(boxes):
        wb = f"weights.boxes[{b}]"
        box = dct(box, wb, ("lo", "hi", "cover"))
        lo, hi = ([rat(s, f"{wb}.{e}[{k}]") for k, s in enumerate(lst(box[e], f"{wb}.{e}", K))] for e in ("lo", "hi"))
        bad = [k for k in range(K) if lo[k] > hi[k]]
        if bad:
            raise Malformed(f"{wb}: empty in Bayesian weight {bad[0]} (lo > hi)")
        for key in [key for key in ("radius", "inner_radius") if key in box]:
            r = rat(box[key], f"{wb}.{key}")
            if r < 0:
                raise Malformed(f"{wb}.{key} {r} < 0")
            if key == "radius":
                bad = [k for k in range(K) if lo[k] != mu[k] - r * sd[k] or hi[k] != mu[k] + r * sd[k]]
                if bad:
                    reasons.append(f"{wb}: lo, hi differ from mean -+ {r}*std at Bayesian weight {bad[0]}"
                                   + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
            elif bad := [k for k in range(K) if lo[k] > mu[k] - r * sd[k] or hi[k] < mu[k] + r * sd[k]]:
                reasons.append(f"{wb}: does not contain mean -+ {r}*std at Bayesian weight {bad[0]}")
        out.append((lo, hi))
    if not out:
        raise Malformed("weights.boxes: expected at least one box")
    for a, b in itertools.combinations(range(len(out)), 2):
        (la, ha), (lb, hb) = out[a], out[b]
        if not any(ha[k] <= lb[k] or hb[k] <= la[k] for k in range(K)):
            reasons.append(f"weights.boxes[{a}] and weights.boxes[{b}] overlap (their interiors intersect)")
    return out


def mass_lower(N: Network, boxes: list) -> Fraction:
    """Lower endpoint of sum_boxes prod_k (erf(z_hi) - erf(z_lo)) / 2 in arb, each
    (bound - mu_k) / sigma_k an exact fmpq."""
    with arb_precision(MASS_PREC):
        sqrt2 = flint.arb(2).sqrt()
        total = flint.arb(0)
        for lo, hi in boxes:
            prod = flint.arb(1)
            for a, b, m, s in zip(lo, hi, N.mu, N.sd):  # z = (q - m) / (s sqrt 2), (q - m) / s exact
                prod *= ((arb_q((b - m) / s) / sqrt2).erf() - (arb_q((a - m) / s) / sqrt2).erf()) / 2
            total += prod
        return arb_exact(total.lower())


def decimal_down(q: Fraction, sig: int = 20) -> str:
    """max(q, 0) rounded down to sig significant digits, as a decimal string."""
    if q <= 0:
        return "0"
    d = decimal.Context(prec=sig, rounding=decimal.ROUND_FLOOR).divide(q.numerator, q.denominator).normalize()
    return f"{d:f}" if d.adjusted() >= -4 else f"{d:e}"


def mass_text(q: Fraction) -> str:
    """A mass as a short decimal never above it: 6 significant digits rounded down, or within
    1e-4 of 1, "1 - d" with d = 1 - q rounded up to 2 significant digits."""
    if 0 < 1 - q < Fraction(1, 10**4):
        d = decimal.Context(prec=2, rounding=decimal.ROUND_CEILING).divide((1 - q).numerator, (1 - q).denominator)
        return f"1 - {d.normalize():e}"
    return decimal_down(q, 6)


def iv_network(N: Network, lo: list, hi: list) -> dict:
    """Interval parameters of one weight box: [lo_k, hi_k] for Bayesian weight k, else the mean."""
    out = {p: [rat_interval(q) for q in N.mean[p]] for p in PARAMS}
    for (p, f), a, b in zip(N.bayes, lo, hi):
        out[p][f] = span_interval(a, b)
    H = len(out["b_0"])
    # kernel: the layers as FixedDot (exact dot products, once-aligned integers), per weight box
    out["L0"] = FixedDot.dense([out["W_0"][i * H:(i + 1) * H] for i in range(N.n_in)], out["b_0"])
    out["L1"] = FixedDot.dense([[w] for w in out["W_1"]], out["b_1"])
    if N.fixed is not None:
        out["mW"] = [[rat_interval(q) for q in row] for row in N.fixed[0]]
        out["mb"] = [rat_interval(q) for q in N.fixed[1]]
        out["Lf"] = FixedDot.dense(out["mW"], out["mb"])
    else:  # kernel: the products [W1_j] W0_kj of iv_jacobian
        out["J"] = FixedDot.dense([[imul(out["W_1"][j], out["W_0"][k * H + j], IV_PREC) for k in range(N.n_in)]
                             for j in range(H)])
    return out


def iv_hidden(N: Network, Wiv: dict, X: list, Xi: tuple | None = None) -> tuple:
    """(d0, d1, h) over the leaf X and the weight box: the relu' ranges of the fixed layer's
    units (None without one) and of the hidden units, and the hidden activations h =
    relu(z1_j), z1_j = b0_j + sum_i h0_i W0_ij (h0 = relu(mb + x mW) or x). kernel: h = (ends,
    e), the ends of every relu(z1_j) as integers times 2^e, z1_j summed exactly and not rounded
    (each end of the rounded layer's interval is its rounding outward, so this interval lies
    inside it and contains the same range); or, where the exact sums are not available
    (infinite ends, exponents spread beyond MAX_SHIFT), h = [relu(z1_j)] of the rounded layer.
    Xi: X's ends as integers (kernel.ends_ints(X)), if computed already."""
    d0, h0 = None, X
    if N.fixed is not None:
        z0 = Wiv["Lf"](X)
        d0, h0 = [drelu(z) for z in z0], [relu(z) for z in z0]
    got = Wiv["L0"].exact_ints(*Xi) if Xi is not None and N.fixed is None and Wiv["L0"].fixed is not None \
        else Wiv["L0"].exact(h0)
    if got is None:
        z1 = Wiv["L0"](h0)
        return d0, [drelu(z) for z in z1], [relu(z) for z in z1]
    ends, e = got
    d1 = [ONE if lo > 0 else ZERO if hi < 0 else ZERO_ONE for lo, hi in zip(ends[0::2], ends[1::2])]
    return d0, d1, ([t if t > 0 else 0 for t in ends], e)


def iv_output(L1: FixedDot, h, units: list | None = None) -> tuple:
    """U = b1 + sum_j h_j W1_j over the units (None: all) of the hidden activations h of
    iv_hidden: one exact sum, rounded outward once."""
    if isinstance(h, tuple):
        ends, e = h
        if units is not None:
            ends = [t for j in units for t in (ends[2 * j], ends[2 * j + 1])]
        return rounded(*L1.exact_ints(ends, e))[0] if L1.fixed is not None else L1(rounded(ends, e))[0]
    return L1(h if units is None else [h[j] for j in units])[0]


def iv_forward(N: Network, Wiv: dict, X: list, hidden: tuple | None = None) -> tuple:
    """U = b1 + sum_j relu(z1_j) W1_j over the leaf X and the weight box (hidden: iv_hidden's
    answer on X)."""
    return iv_output(Wiv["L1"], (hidden or iv_hidden(N, Wiv, X))[2])


def iv_jacobian(N: Network, Wiv: dict, X: list, hidden: tuple | None = None) -> list:
    """J_k containing the Clarke generalized gradient of pi_w in x_k on X, for every w in the
    box: the chain rule through both layers with relu' in drelu (proof A)."""
    d0, d1, _ = hidden or iv_hidden(N, Wiv, X)
    return _jacobian(N, Wiv, len(X), d0, d1)


def _jacobian(N: Network, Wiv: dict, n: int, d0: list | None, d1: list) -> list:
    """iv_jacobian from the relu' ranges d0 (fixed layer, None without one) and d1 (hidden)."""
    if d0 is None:  # d h0_i / d x_k is 1 for i = k, else 0: T_jk = W0_kj
        # kernel: (r [W1_j]) W0_kj is P_kj for r = [1, 1], its hull with 0, r P_kj, for r = [0, 1]
        return Wiv["J"](d1)
    W0, W1, H = Wiv["W_0"], Wiv["W_1"], len(d1)
    dh0 = [[imul(d, Wiv["mW"][k][q], IV_PREC) for k in range(n)] for q, d in enumerate(d0)]  # relu'(z0_q) mW_kq
    gains = [(j, imul(d, W1[j], IV_PREC)) for j, d in enumerate(d1)]
    return [idot(ZERO, [(g, idot(ZERO, [(dh0[q][k], W0[q * H + j]) for q in range(len(d0))]))
                        for j, g in gains if g != ZERO]) for k in range(n)]   # kernel: a unit with relu' = 0 adds 0


class Pattern:
    """What depends on a leaf's activation pattern alone (the relu' range of every ReLU
    pre-activation over the leaf): the Jacobian J, and the output restricted to the hidden
    units that are not inactive there (relu' = [0, 0], so relu(z) = [0, 0] on the leaf and, by
    inclusion isotonicity, at every point of it: such a unit adds exactly 0 to the output's
    sums, so leaving it out gives the same values)."""

    def __init__(self, N: Network, Wiv: dict, n: int, d0: list | None, d1: list):
        self.N, self.Wiv = N, Wiv
        self.J = _jacobian(N, Wiv, n, d0, d1)
        self.units = [j for j, d in enumerate(d1) if d != ZERO]
        self.L1 = FixedDot([[(k, Wiv["W_1"][j]) for k, j in enumerate(self.units)]], [Wiv["b_1"][0]])

    def forward(self, h) -> tuple:
        """iv_forward from the leaf's hidden activations h (iv_hidden's)."""
        return iv_output(self.L1, h, self.units)

    def at_point(self, C: list, Ci: tuple | None = None) -> tuple:
        """iv_forward over the weight box at a point C of the leaf (the whole hidden layer,
        then the output over the pattern's units; Ci: C's ends as integers, kernel.ends_ints)."""
        return self.forward(iv_hidden(self.N, self.Wiv, C, Ci)[2])


class Patterns:
    """kernel: each leaf's Pattern computed once per pattern and weight box (a chunk's leaves
    share few: chesi_4d's 28,209 cond leaves have 1,575 patterns over its 28 chunks). At most
    MAX_PATTERN_ENTRIES entries are kept (a Pattern's size: its key's relu' ranges, its units
    and the Jacobian's n entries); past them, each leaf's Pattern is made for it alone (the same values)."""

    def __init__(self, N: Network, Wiv: dict):
        self.N, self.Wiv, self.seen, self.entries = N, Wiv, {}, 0

    def of(self, n: int, d0: list | None, d1: list) -> Pattern:
        key = (None if d0 is None else tuple(d0), tuple(d1))
        got = self.seen.get(key)
        if got is None:
            got = Pattern(self.N, self.Wiv, n, d0, d1)
            size = len(key[1]) + len(key[0] or ()) + len(got.units) + n
            if self.entries + size <= MAX_PATTERN_ENTRIES:
                self.seen[key], self.entries = got, self.entries + size
        return got
