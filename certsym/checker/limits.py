"""The checker's hard limits (docs/CERTIFICATE.md, "Limits"): a hostile file must neither hang
the checker nor exhaust its memory. Each limit is checked before the work it bounds, and going
over one is a one-line reason (REJECT), or, for the file itself, a bad-input error (exit 2).
Sizes are counts of what the file holds; the work budgets are counts of operations estimated
from those sizes (never a clock), calibrated to about a minute of this 2-core machine each."""

import math


class Malformed(Exception):
    """A part of a file that cannot be read, or is over a limit; the message is the reason
    (values.py re-exports it: the readers raise it too)."""


MiB = 1 << 20
MAX_FILE_BYTES = 16 * MiB      # a certificate or refutation JSON (committed: 4.6 MB at most; JSON costs up to 25x its size)
MAX_TOML_BYTES = 1 * MiB       # a system file
MAX_NPZ_BYTES = 64 * MiB       # a weights file, and the sum of its members' uncompressed sizes
MAX_STATES = 16                # states of a system
MAX_UNITS = 1024               # units of a network layer (the benchmarks have 16)
MAX_PATTERN_ENTRIES = 1_000_000  # network entries a chunk's activation-pattern cache keeps (network.Patterns)
MAX_BOXES = 1000               # weight boxes of a certificate
MAX_STEPS = 100_000            # steps of a refutation (committed: 482 at most)
MAX_LEAVES = 500_000           # cover leaves of a certificate, all boxes together (committed: 46757)

# expressions (values.parse_expr), checked on the text and its syntax tree before sympy sees it
MAX_EXPR_CHARS = 10_000        # characters of one expression string
MAX_EXPR_DEPTH = 100           # nesting depth of its syntax tree
MAX_LITERAL_CHARS = 100        # characters of one number literal ("0.51", "1e-3")
MAX_LITERAL_EXP = 1000         # |e| of a literal's decimal exponent
MAX_EXPONENT = 10_000          # |exponent| of a power (its value, evaluated exactly), and a POLY exponent
MAX_EXPONENT_BITS = 64         # bits of every intermediate value while an exponent is evaluated
MAX_EXPANDED_TERMS = 5_000     # terms of the expression and its parts when expanded (an estimate from the tree)
MAX_EXPANDED_BITS = 2_000_000  # those terms times their coefficients' bits
MAX_COEFF_BITS = 4_000         # bits of one expanded coefficient (numerator and denominator)
MAX_ROOT_BITS = 1_000          # bits of a rational constant raised to a non-integer power (sympy factors it)
EXP_GUARD = 1 << 20            # exp, sin, cos, tan of intervals reaching beyond +-2^20: see arithmetic.py

# polynomials of the claims (POLY, GRAM)
MAX_POLY_TERMS = 100_000       # terms of one POLY
MAX_POLY_DEGREE = 200          # total degree of one POLY or GRAM basis monomial
MAX_GRAM = 150                 # size of one Gram matrix (the generator stops at 100)

# Work budgets: (limit, what the unit counts).
BUDGETS = {
    # the exact PSD test of a Gram matrix of size m whose scaled integer entries have b bits
    "psd": (5e11, "m^4 * b summed over the Gram matrices (exact PSD tests)"),
    # exact polynomial identities: products of term counts of the polynomials multiplied
    "products": (5e8, "term products in the exact SOS identities"),
    # interval operations of the leaf tests: leaves times the operations of one leaf
    "cover": (4e8, "interval operations of the cover leaves"),
    # the remainder claims: boxes of the bisection times the size of the expressions
    "models": (2e8, "interval operations of the remainder claims"),
    # pairwise disjointness of the weight boxes: pairs times Bayesian weights
    "disjoint": (5e7, "coordinate comparisons of the weight boxes"),
    # refutation steps: series terms (order + 1)^2 times the size of the closed loop, at 128 bits
    "steps": (2e9, "arb operations of the refutation steps"),
}


class Work:
    """The work one check has spent of each budget; spend() before the work it counts."""

    def __init__(self):
        self.used = dict.fromkeys(BUDGETS, 0.0)

    def spend(self, kind: str, units: float, what: str) -> None:
        limit, unit = BUDGETS[kind]
        self.used[kind] += units
        if self.used[kind] > limit:
            raise Malformed(f"{what}: over the checker's limit of {limit:.3g} {unit} "
                            "(docs/CERTIFICATE.md, Limits)")


def at_most(count: int, limit: int, what: str) -> None:
    if count > limit:
        raise Malformed(f"{what}: {count} is over the checker's limit of {limit}")


def bits(q) -> int:
    """Bit size of a rational (numerator and denominator)."""
    return abs(q.numerator).bit_length() + q.denominator.bit_length()


def psd_units(Q: list) -> float:
    """m^4 * b for the exact PSD test of Q, b bounding the bits of its entries scaled to
    integers (the numerators' bits plus those of the lcm of the denominators, which is formed
    only while its size stays within the budget)."""
    m = len(Q)
    if m == 0:
        return 0.0
    cap, den = BUDGETS["psd"][0] / m ** 4, 1
    for d in {x.denominator for row in Q for x in row}:
        den = math.lcm(den, d)
        if den.bit_length() > cap:
            return math.inf
    return float(m) ** 4 * (max(abs(x.numerator).bit_length() for row in Q for x in row) + den.bit_length() + 1)


def comb_capped(n: int, k: int, cap: int) -> int:
    """min(C(n, k), cap + 1), without computing a huge binomial."""
    k = min(k, n - k)
    if k < 0:
        return 0
    c = 1
    for i in range(1, k + 1):
        c = c * (n - k + i) // i
        if c > cap:
            return cap + 1
    return c


def log2_ceil(t: int) -> int:
    return max(0, math.ceil(math.log2(t))) if t > 1 else 0
