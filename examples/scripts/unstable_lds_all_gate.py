"""unstable_lds_all with a barrier seeded through its "gate" (session 10; uses certsym's own
band-LP homotopy, set claims, phase 2 and checker; the result is checked like any other).

Why a seed: on the segment x2 = 0, x1 in [-1.2, -0.4] the dynamics are f = (0.05 u, 0.2 u), and
for r >= 0.62 the network's range over W(r) contains u = 0 at every point of it (float, 8,001
points: evidence for the search, not a proof) except
x1 in (-0.49, -0.4) (0.65: (-0.451, -0.4); 0.689: none, README "unstable_lds_all"). The zero
set of any B must cross that segment where u's range excludes 0, so for r > 0.6 it must pass
within 0.09 of Theta's edge. The generator's homotopy starts from the mean network's LP
barrier, whose zero set crosses near the domain boundary (x1 ~ -1.2, where the range excludes
0 only up to r ~ 0.61), and the band LP moves the zero set only a little per step: it stops at
0.60. Seeding the homotopy with the superellipse 1 - ((x1 - 0.2)/0.64)^4 - (x2/0.75)^4 (Theta
inside, the zero set through x1 = -0.44 on the segment) lets it pass 0.62.

Usage: python examples/scripts/unstable_lds_all_gate.py [-o certificates/unstable_lds_all.json]
"""

import argparse
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

from certsym import generator
from certsym.errors import CertsymError
from certsym.io.controller import BNN
from certsym.io.system import load_system
from certsym.phase2.section import certify_weights
from certsym.routes import band_lp
from certsym.routes.network_route import BandStage

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "certificates" / "unstable_lds_all.json"))
    ap.add_argument("--homotopy-time", type=float, default=240.0)
    ap.add_argument("--phase2-time", type=float, default=200.0)
    ap.add_argument("--union-time", type=float, default=60.0)
    args = ap.parse_args()
    t0 = time.time()
    system = load_system(ROOT / "examples" / "benchmarks" / "unstable_lds_all.toml")
    bnn = BNN.load(system.weights_path, system.n)
    stage = BandStage(system, bnn, 4, 5, 0, 200_000, print)
    # Theta's edges, densely: the zero set passes close to Theta, and the LP's own Theta samples
    # left B < 0 near (0.158, 0.4) (the exact initial-set claim then fails)
    edge = np.linspace(-0.4, 0.4, 161)
    rim = np.vstack([np.stack([edge, np.full_like(edge, v)], 1) for v in (-0.4, 0.4)]
                    + [np.stack([np.full_like(edge, v), edge], 1) for v in (-0.4, 0.4)])
    stage.lp.samples.theta = np.vstack([stage.lp.samples.theta, rim])
    X = np.random.default_rng(0).uniform(-1.2, 1.2, size=(20000, 2))
    seed = 1 - ((X[:, 0] - 0.2) / 0.64) ** 4 - (X[:, 1] / 0.75) ** 4
    M, _ = stage.lp.features(X)
    b0 = np.linalg.lstsq(M, seed, rcond=None)[0]      # the seed in the LP's basis (degree 4: exact)
    found = band_lp.homotopy(stage.lp, b0, stage.verify, print, step=0.2, max_step=0.2, min_step=1 / 128,
                             r_max=0.69, deadline=time.time() + args.homotopy_time)
    if not found or found[-1][0] <= 0:
        raise SystemExit("unstable_lds_all: the seeded homotopy verified no radius above 0")
    for r, b in reversed(found):
        try:
            cert = stage.make_cert(b, r, 4)
        except CertsymError as exc:
            print(f"r = {r:.4g}: set claims not proved ({exc})")
            continue
        cert["meta"]["seed"] = "superellipse 1 - ((x1 - 0.2)/0.64)^4 - (x2/0.75)^4 (examples/scripts/unstable_lds_all_gate.py)"
        cert["meta"]["time_phase1_s"] = round(time.time() - t0, 2)
        try:
            section, stats = certify_weights(cert, system, bnn, "state-wise", time_budget=args.phase2_time,
                                             weight_set="union", r_lo=Fraction(r),
                                             budget=args.union_time)
        except Exception as exc:   # noqa: BLE001 (the next radius down)
            print(f"r = {r:.4g}: phase 2 failed ({exc})")
            continue
        cert["weights"] = section
        cert["meta"]["phase2"] = stats
        verdict = generator.finish(cert, system, Path(args.output))
        print(f"{verdict['verdict']} unstable_lds_all: box_radius {verdict['box_radius']}, mass >= "
              f"{float(Fraction(verdict['mass_lower_bound'])):.6g} -> {args.output} ({time.time() - t0:.0f} s)")
        return
    raise SystemExit("unstable_lds_all: phase 2 failed at every verified radius")


if __name__ == "__main__":
    main()
