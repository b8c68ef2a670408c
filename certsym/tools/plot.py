"""Plots of a certificate (or of a system without one): the zero level set of B with Theta,
X_u and closed-loop trajectories with weights inside W and far outside it, and the weight box.
matplotlib is imported when a plot is drawn (an optional heavy library)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from certsym.checker.network import mass_text
from certsym.io.system import sample_region
from certsym.poly import polynomial as P
from certsym.tools.simulate import simulate


def plot_certificate(cert: dict, system, bnn, out: Path, n_traj: int = 12, seed: int = 0) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = system.n
    Bf = P.to_floats(P.decode(cert["barrier"]["B"], n)) if cert else None
    center = [float((a + c) / 2) for a, c in system.initial.bounding_box()]
    pairs = [(0, 1)] if n == 2 else [(i, i + 1) for i in range(min(n - 1, 3))]
    w = cert.get("weights") if cert else None
    fig, axes = plt.subplots(1, len(pairs) + (1 if w else 0), figsize=(5.2 * (len(pairs) + (1 if w else 0)), 4.9),
                             layout="constrained")
    axes = np.atleast_1d(axes)
    dom = system.domain.bounding_box()
    rng = np.random.default_rng(seed)
    trajs_in, trajs_out = [], []
    if not cert:     # no certificate: the mean network's closed loop from Theta
        for x0 in sample_region(system.initial, rng, n_traj * 2):
            trajs_in.append(simulate(system, lambda t, x: bnn.forward(x[None])[0], x0, 15.0)[1])
    if w:
        box = w["boxes"][0]
        lo = np.array([float(Fraction(v)) for v in box["lo"]])
        hi = np.array([float(Fraction(v)) for v in box["hi"]])
        mu, sd = bnn.mean_vector(), bnn.std_vector()
        r = float(Fraction(box.get("radius", "0")))
        for k, x0 in enumerate(sample_region(system.initial, rng, n_traj)):
            for far, store in ((False, trajs_in), (True, trajs_out)):
                if far and k % 3:
                    continue
                lo_, hi_ = (mu - 3 * max(r, 1) * sd, mu + 3 * max(r, 1) * sd) if far else (lo, hi)
                ws = rng.uniform(lo_, hi_, size=(40, len(lo)))
                prm = [bnn.params_from_vector(v) for v in ws]
                ctl = lambda t, x, prm=prm: bnn.forward(x[None], prm[min(int(t / 0.5), 39)])[0]
                store.append(simulate(system, ctl, x0, 15.0)[1])
    for ax, (i, j) in zip(axes, pairs):
        gi = np.linspace(float(dom[i][0]), float(dom[i][1]), 300)
        gj = np.linspace(float(dom[j][0]), float(dom[j][1]), 300)
        GI, GJ = np.meshgrid(gi, gj)
        pts = np.tile(center, (GI.size, 1))
        pts[:, i], pts[:, j] = GI.ravel(), GJ.ravel()
        if Bf is not None:
            val = sum(c * np.prod(pts ** np.array(e), axis=1) for e, c in Bf.items()).reshape(GI.shape)
            ax.contourf(GI, GJ, val, levels=[0, np.inf], colors=["#d9f0d3"], alpha=0.8)
            ax.contour(GI, GJ, val, levels=[0], colors="green", linewidths=2)
        _draw_region(ax, system.initial, i, j, "blue", "Theta", center)
        for reg in system.unsafe:
            _draw_region(ax, reg, i, j, "red", "X_u", center)
        for X in trajs_in:
            ax.plot(X[:, i], X[:, j], color="black", lw=0.8)
        for X in trajs_out:
            ax.plot(X[:, i], X[:, j], color="orange", lw=0.8, ls="--")
        ax.set_xlim(gi[0], gi[-1])
        ax.set_ylim(gj[0], gj[-1])
        ax.set_xlabel(system.states[i])
        ax.set_ylabel(system.states[j])
        ax.set_title(f"{system.states[i]} - {system.states[j]}" + ("" if n == 2 else " slice"), fontsize=9)
    if w:
        ax = axes[-1]
        box = w["boxes"][0]
        mu, sd = bnn.mean_vector(), bnn.std_vector()
        lo = (np.array([float(Fraction(v)) for v in box["lo"]]) - mu) / sd
        hi = (np.array([float(Fraction(v)) for v in box["hi"]]) - mu) / sd
        idx = np.arange(len(lo))
        more = w["boxes"][1:]
        if more:          # how far the other boxes reach in each weight (their envelope)
            elo = np.min([[float(Fraction(v)) for v in b["lo"]] for b in more], axis=0)
            ehi = np.max([[float(Fraction(v)) for v in b["hi"]] for b in more], axis=0)
            ax.fill_between(idx, (elo - mu) / sd, (ehi - mu) / sd, step="mid", color="#deebf7",
                            label=f"reach of the {len(more)} other boxes")
        ax.fill_between(idx, lo, hi, step="mid", color="#9ecae1", label="first box (contains S)")
        ax.set_xlabel("Bayesian weight index")
        ax.set_ylabel("verified (w - mu) / sigma")
        if more:
            ax.legend(fontsize=7, loc="lower right")
        ax.set_title(f"weight set W ({len(w['boxes'])} disjoint boxes), mass >= "
                     f"{mass_text(Fraction(w['mass_lower_bound']))}", fontsize=9)
    head = "B = 0 (green), Theta (blue), X_u (red)" if cert else "no certificate: mean-network paths"
    fig.suptitle(f"{system.title}: {head}" + ("" if n == 2 else "; slices through Theta's centre, paths projected"),
                 fontsize=10)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out


def _draw_region(ax, region, i, j, color, label, at):
    """The slice of a region through the point `at` in the coordinates other than i, j."""
    from matplotlib.patches import Rectangle, Circle
    others = [k for k in range(len(at)) if k not in (i, j)]
    if region.kind == "box":
        if any(not float(region.box[k][0]) <= at[k] <= float(region.box[k][1]) for k in others):
            return
        (a, b_), (c, d) = region.box[i], region.box[j]
        ax.add_patch(Rectangle((float(a), float(c)), float(b_ - a) or 1e-3, float(d - c) or 1e-3,
                               fill=True, alpha=0.4, color=color, label=label))
    elif region.kind == "ball":
        r2 = float(region.radius) ** 2 - sum((float(region.center[k]) - at[k]) ** 2 for k in others)
        if r2 <= 0:
            return
        ax.add_patch(Circle((float(region.center[i]), float(region.center[j])), r2 ** 0.5,
                            alpha=0.4, color=color, label=label))
    elif region.kind == "outside_box":
        (a, b_), (c, d) = region.box[i], region.box[j]
        ax.add_patch(Rectangle((float(a), float(c)), float(b_ - a), float(d - c), fill=False,
                               ec=color, lw=2, label=label + " boundary"))
