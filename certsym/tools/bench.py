"""`certsym bench`: generate and check the bundled benchmarks, and tabulate the results
next to the paper's figures (results JSON, markdown, and the README table)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
from mpmath import iv
from tqdm import tqdm

from certsym.checker.network import decimal_down, mass_text
from certsym.errors import CertsymError
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import load_system
from certsym.phase2.network_bounds import network_range, weight_box

OPTIONS_FILE = "bench_options.json"   # a benchmark's own generate options (Layout.options)
README_BEGIN = "<!-- bench table begin -->"
README_END = "<!-- bench table end -->"

ORDER = ["unstable_lds", "unstable_lds_all", "pendulum", "pendulum_all", "collision_avoidance",
         "collision_avoidance_all", "dubins_car", "oscillator", "academic_3d",
         "bicycle_steering", "bicycle_steering_box", "chesi_4d", "lalo20"]


@dataclass(frozen=True)
class Layout:
    """Where bench reads and writes, all given or relative to the working directory (never
    to the installed package): the system files, the certificates, the tables and timings,
    and the README whose table is updated (None: none)."""
    examples: Path
    out: Path
    results: Path
    readme: Path | None

    @classmethod
    def make(cls, examples=None, out=None, results=None, readme=None, no_readme: bool = False) -> "Layout":
        """Defaults: examples/ and certificates/ of the working directory; the tables in
        docs/results/ when the certificates go to certificates/ beside a docs/ folder (this
        repository), else beside the certificates; README.md of the working directory when it
        has the bench table's markers."""
        examples = Path(examples) if examples is not None else Path("examples")
        if not examples.is_dir():
            raise CertsymError(f"no folder of system files at {examples}: pass --examples DIR")
        out = Path(out) if out is not None else Path("certificates")
        if results is None:
            results = Path("docs/results") if out == Path("certificates") and Path("docs").is_dir() else out
        if no_readme:
            readme = None
        elif readme is None:
            readme = Path("README.md") if Path("README.md").is_file() and README_BEGIN in Path("README.md").read_text() \
                else None
        return cls(examples, out, Path(results), None if readme is None else Path(readme))

    def toml(self, name: str) -> Path:
        """NAME.toml in the examples folder, or in its benchmarks/ or variants/ subfolder."""
        for folder in (self.examples, self.examples / "benchmarks", self.examples / "variants"):
            if (folder / f"{name}.toml").is_file():
                return folder / f"{name}.toml"
        return self.examples / f"{name}.toml"

    def options(self, name: str) -> list[str]:
        """The benchmark's own `certsym generate` options ({"options": {NAME: [arguments]}}) from
        the first OPTIONS_FILE that names it: beside its system file, in the examples folder's
        benchmarks/ subfolder, in the examples folder (none if no file names it), so that a
        README row is made by the command it names."""
        for path in dict.fromkeys((self.toml(name).parent / OPTIONS_FILE, self.examples / "benchmarks" / OPTIONS_FILE,
                                   self.examples / OPTIONS_FILE)):
            if not path.is_file():
                continue
            try:
                table = json.loads(path.read_text()).get("options", {})
                args = table.get(name)
            except (ValueError, AttributeError) as exc:
                raise CertsymError(f"{path}: not a JSON object of options ({exc})") from None
            if args is None:
                continue
            if not (isinstance(args, list) and all(isinstance(a, str) for a in args)):
                raise CertsymError(f"{path}: options of {name!r} must be a list of strings")
            return args
        return []

    def names(self) -> list[str]:
        """The benchmarks in ORDER that exist, then every other system file, by name."""
        found = {p.stem for folder in (self.examples, self.examples / "benchmarks", self.examples / "variants")
                 for p in folder.glob("*.toml")}
        return [n for n in ORDER if n in found] + sorted(found - set(ORDER))

    def link(self, path: Path) -> str:
        """A path as a link in the README (relative to its folder) or in the tables."""
        base = self.readme.parent if self.readme is not None else Path(".")
        return Path(os.path.relpath(path, base)).as_posix()




def run_one(name: str, layout: Layout, extra: list[str], log) -> dict:
    """Run `certsym generate` and `certsym check` in subprocesses (fresh memory, timing)."""
    toml = layout.toml(name)
    try:
        system = load_system(toml)
    except CertsymError as exc:
        log(f"{name}: {exc}")
        return {"name": name, "title": name, "paper": {}, "status": "not certified", "reason": f"error: {exc}"}
    out = layout.out / f"{name}.json"
    t0 = time.time()
    own = layout.options(name)
    gen = subprocess.run([sys.executable, "-m", "certsym", "generate", str(toml), "-o", str(out), *extra, *own],
                         capture_output=True, text=True)
    t_gen = time.time() - t0
    row = {"name": name, "title": system.title, "paper": system.paper, "time_generate_s": round(t_gen, 1)}
    if own:
        row["options"] = own
    if gen.returncode != 0:
        row["status"] = "not certified"
        row["reason"] = (gen.stderr.strip().splitlines() or ["?"])[-1]
        log(f"{name}: {row['reason']}")
        return row
    t0 = time.time()
    chk = subprocess.run([sys.executable, "-m", "certsym", "check", "--json", str(out),
                          "--system", str(toml)], capture_output=True, text=True)
    row["time_check_s"] = round(time.time() - t0, 1)
    verdict = json.loads(chk.stdout) if chk.stdout.strip().startswith("{") else {"verdict": "REJECT"}
    cert = certificate.read(out)
    meta = cert.get("meta", {})
    w = cert.get("weights", {})
    row.update({
        "status": verdict["verdict"],
        "route": meta.get("route", "sos"),
        "deg_B": meta.get("deg_B"),
        "gamma": cert["barrier"].get("gamma"),
        "r": (w["boxes"][0].get("radius") or w["boxes"][0].get("inner_radius")) if w else None,
        "mass": w.get("mass_lower_bound"),
        "leaves": meta.get("phase2", {}).get("cover_leaves"),
        "shaped": meta.get("phase2", {}).get("shaped", False),
        "boxes": len(w.get("boxes", [])) if w else None,
        "mass_core": meta.get("phase2", {}).get("mass_core_float"),
        "uniform_r": meta.get("phase2", {}).get("uniform_r_float"),
        "uniform_mass": meta.get("phase2", {}).get("mass_uniform_S") or meta.get("phase2", {}).get("mass_uniform_S_float"),
        "time_phase1_s": meta.get("time_phase1_s"),
        "time_phase2_s": meta.get("phase2", {}).get("time_phase2_s"),
    })
    log(f"{name}: {row['status']} route {row['route']} r {row['r']} mass {row['mass']}")
    return row


def _f(q, digits=3):
    """A radius or gamma (exact string or float), rounded down: the figures are lower bounds."""
    return "-" if q is None else decimal_down(Fraction(q), digits)


def _mass(q) -> str:
    """A mass rounded down, with its distance to 1 (rounded up) when it is close to 1."""
    return "-" if q is None else mass_text(Fraction(q))


_g = _f


def refutation_link(name: str, layout: Layout | None = None):
    """(R, link) of the refutation OUT/refutations/NAME.json (a checked counterexample to
    "W(R) is safe", `certsym refute`), or None."""
    layout = layout or Layout(Path("examples"), Path("certificates"), Path("docs/results"), Path("README.md"))
    path = layout.out / "refutations" / f"{name}.json"
    try:
        return json.loads(path.read_text()).get("radius"), layout.link(path)
    except (OSError, ValueError):
        return None


def markdown(rows: list[dict], layout: Layout | None = None) -> str:
    head = ("| benchmark | route | deg B | gamma | S = mu +- r sigma: r / mass | first box "
            "(S or shaped) | W: boxes / mass (proven) | paper r_S | paper P_S | paper P_SWB | "
            "Lechner r / P | leaves | phase 1 s | phase 2 s | check s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        p = r.get("paper", {})
        lech = f"{p['lechner_r']} / {p['lechner_P']}" if "lechner_r" in p else "-"
        ref = refutation_link(r["name"], layout)
        r_S = p.get("r_S", "-")
        if ref is not None and ref[0] != "0":
            r_S = f"{r_S} ([refuted]({ref[1]}))"
        if r.get("status") != "ACCEPT":
            reason = r.get("reason", "?").replace("certsym: ", "").replace("not certified: ", "")
            if ref is not None and ref[0] == "0":
                reason = f"**refuted**: the mean network reaches X_u ([checked refutation]({ref[1]})); {reason}"
            lines.append(f"| {r['title']} | not certified: {reason} | | | | | | "
                         f"{r_S} | {p.get('P_S', '-')} | {p.get('P_SWB', '-')} | "
                         f"{lech} | | | | |")
            continue
        first = r.get("mass_core")
        first = (f"{_mass(first)} (shaped)" if r.get("shaped") else "S") if first is not None else "-"
        lines.append(
            f"| {r['title']} | {r['route']}{' (seeded)' if '--seed-barrier' in r.get('options', []) else ''} | "
            f"{r['deg_B']} | {_f(r['gamma'])} | "
            f"{_g(r.get('uniform_r'))} / {_mass(r.get('uniform_mass'))} | {first} | "
            f"{r.get('boxes') or 1} / {_mass(r['mass'])} | {r_S} | {p.get('P_S', '-')} | "
            f"{p.get('P_SWB', '-')} | {lech} | {r.get('leaves', '-')} | "
            f"{r.get('time_phase1_s', '-')} | {r.get('time_phase2_s', '-')} | "
            f"{r.get('time_check_s', '-')} |")
    return head + "\n".join(lines) + "\n"


def update_readme(table: str, readme: Path, begin: str = README_BEGIN, end: str = README_END) -> None:
    """Replace the block between the markers of readme (or append it)."""
    text = readme.read_text()
    block = f"{begin}\n{table}{end}"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda m: block, text, flags=re.S)
    else:
        text += "\n" + block + "\n"
    certificate.atomic_write_text(readme, text)


def keep_other_rows(previous: list[dict], rows: list[dict]) -> list[dict]:
    """The rows run now replace theirs among the previous results; the rows of benchmarks not
    run now are kept (so the tables stay complete), in ORDER, unknown names last."""
    old = {r["name"]: r for r in previous}
    old.update({r["name"]: r for r in rows})
    return [old[n] for n in ORDER if n in old] + [r for n, r in old.items() if n not in ORDER]


def main(names: list[str], layout: Layout, extra: list[str], log=print, jobs: int = 1) -> int:
    """Run the named benchmarks (default all the examples), `jobs` at a time. Rows of
    benchmarks not run now are kept from the previous results file, so the tables stay
    complete. Writes only to layout.out, layout.results and layout.readme."""
    everything = layout.names()
    names = names or everything
    unknown = [n for n in names if not layout.toml(n).exists()]
    if unknown:
        raise CertsymError(f"unknown benchmark(s) {', '.join(unknown)}: no such file in {layout.examples}")
    for n in names:
        layout.options(n)       # a malformed options file stops the run before any work
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        futures = [pool.submit(run_one, n, layout, extra, log) for n in names]
        rows = [f.result() for f in tqdm(futures, desc="benchmarks", unit="system", disable=None)]
    previous = layout.results / "bench.json"
    if previous.exists() and set(names) != set(everything):
        rows = keep_other_rows(json.loads(previous.read_text()).get("rows", []), rows)
    total = sum(r.get("time_generate_s", 0) + r.get("time_check_s", 0) for r in rows)
    results = {"rows": rows, "total_time_s": round(total, 1), "jobs": jobs}
    certificate.atomic_write_text(layout.results / "bench.json", json.dumps(results, indent=1) + "\n")
    table = markdown(rows, layout)
    certificate.atomic_write_text(layout.results / "bench.md", table + f"\nTotal time {total:.0f} s.\n")
    for fname, tex in latex_tables(rows).items():
        certificate.atomic_write_text(layout.results / fname, tex)
    if layout.readme is not None:
        own = [r["name"] for r in rows if r.get("options")]
        where = f" ({', '.join(own)}: with their own options from {OPTIONS_FILE})" if own else ""
        update_readme(table + f"\nGenerated by `certsym bench --jobs {jobs}` on this 2-core machine{where}; "
                      f"generate + check times summed over the benchmarks: {total:.0f} s.\n", layout.readme)
    log(f"bench: {sum(r.get('status') == 'ACCEPT' for r in rows)}/{len(rows)} certified, "
        f"{total:.0f} s")
    return 0


def interval_throughput(name: str, layout: Layout, n_boxes: int = 100_000, n_mp: int = 2000,
                        log=print) -> dict:
    """Box checks per second: the verified numpy kernel against mpmath.iv on the same boxes
    (a network range over an input box and the weight box mu +- 2 sigma)."""
    system = load_system(layout.toml(name))
    bnn = BNN.load(system.weights_path, system.n)
    W = weight_box(bnn, Fraction(2))
    rng = np.random.default_rng(0)
    box = np.array([[float(a), float(b)] for a, b in system.lie_bounding_box()])
    lo = rng.uniform(box[:, 0], box[:, 1], size=(n_boxes, system.n))
    hi = lo + 0.01 * (box[:, 1] - box[:, 0])
    t0 = time.perf_counter()
    network_range(bnn, W, lo, hi)
    t_np = time.perf_counter() - t0
    ivx = lambda a, b: iv.mpf([float(a), float(b)])
    Wiv = {p: [[ivx(l, h) for l, h in zip(rl, rh)] for rl, rh in
               zip(np.atleast_2d(W.lo[p]).reshape(len(W.lo[p]), -1), np.atleast_2d(W.hi[p]).reshape(len(W.hi[p]), -1))]
           for p in ("W_0", "b_0", "W_1", "b_1")}
    relu = lambda v: iv.mpf([max(v.a, 0), max(v.b, 0)])
    t0 = time.perf_counter()
    for k in range(n_mp):
        x = [ivx(a, b) for a, b in zip(lo[k], hi[k])]
        if bnn.mW is not None:
            x = [relu(sum((x[i] * float(bnn.mW[i, m]) for i in range(len(x))), iv.mpf(float(bnn.mb[m]))))
                 for m in range(bnn.mW.shape[1])]
        h = [relu(sum((x[i] * Wiv["W_0"][i][j] for i in range(len(x))), Wiv["b_0"][j][0]))
             for j in range(bnn.hidden)]
        sum((h[j] * Wiv["W_1"][j][0] for j in range(bnn.hidden)), Wiv["b_1"][0][0])
    t_mp = time.perf_counter() - t0
    res = {"system": name, "numpy_boxes_per_s": n_boxes / t_np, "mpmath_boxes_per_s": n_mp / t_mp,
           "speedup": (n_boxes / t_np) / (n_mp / t_mp)}
    log(f"{name}: numpy outward-rounded {res['numpy_boxes_per_s']:,.0f} boxes/s, mpmath.iv "
        f"{res['mpmath_boxes_per_s']:,.0f} boxes/s, speed-up {res['speedup']:.0f}x (one process)")
    return res


P1_BEGIN = "<!-- phase1 table begin -->"
P1_END = "<!-- phase1 table end -->"


def phase1(names: list[str], layout: Layout, log=print) -> int:
    """`certsym barrier` (the paper's SOS route) on each benchmark, certificates in OUT/phase1/;
    the phase-1 table."""
    names = names or layout.names()
    rows = []
    t_all = time.time()
    for name in names:
        toml = layout.toml(name)
        system = load_system(toml)
        out = layout.out / "phase1" / f"{name}.json"
        t0 = time.time()
        r = subprocess.run([sys.executable, "-m", "certsym", "barrier", str(toml),
                            "-o", str(out), "--deg-b-max", "4"], capture_output=True, text=True)
        row = {"name": name, "title": system.title, "paper": system.paper,
               "time_s": round(time.time() - t0, 1)}
        if r.returncode == 0:
            cert = certificate.read(out)
            t1 = time.time()
            chk = subprocess.run([sys.executable, "-m", "certsym", "check", str(out), "--system",
                                  str(toml)], capture_output=True, text=True)
            meta = cert["meta"]
            row.update({"status": "ACCEPT" if chk.returncode == 0 else "REJECT",
                        "deg_p": meta["deg_p"], "deg_B": meta["deg_B"],
                        "gamma": cert["barrier"]["gamma"],
                        "fit_error": meta["fit_max_error_sampled"],
                        "time_phase1_s": meta["time_phase1_s"],
                        "time_check_s": round(time.time() - t1, 1)})
        else:
            row["status"] = "not certified"
            row["reason"] = (r.stderr.strip().splitlines() or ["?"])[-1].replace(
                "certsym: ", "").replace("not certified: ", "", 1)
        log(f"{name}: {row['status']} gamma {row.get('gamma')}")
        rows.append(row)
    previous = layout.results / "phase1.json"
    if previous.exists() and set(names) != set(layout.names()):
        rows = keep_other_rows(json.loads(previous.read_text()), rows)
    table = phase1_table(rows)
    certificate.atomic_write_text(layout.results / "phase1.json", json.dumps(rows, indent=1) + "\n")
    if layout.readme is not None:
        update_readme(f"{table}\n`certsym bench --phase1` took {time.time() - t_all:.0f} s.\n", layout.readme,
                      P1_BEGIN, P1_END)
    return 0


def phase1_table(rows: list[dict]) -> str:
    lines = ["| benchmark | deg p | deg B | gamma (certified) | paper gamma | sampled fit error of p | "
             "phase 1 s | check s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pg = r["paper"].get("gamma", "-")
        if r["status"] == "ACCEPT":
            lines.append(f"| {r['title']} | {r['deg_p']} | {r['deg_B']} | {_f(r['gamma'], 4)} | {pg} | "
                         f"{r['fit_error']:.3g} | {r['time_phase1_s']} | {r['time_check_s']} |")
        else:
            lines.append(f"| {r['title']} | | | not certified: {r['reason']} | {pg} | | "
                         f"{r['time_s']} | |")
    return "\n".join(lines) + "\n"


def latex_tables(rows: list[dict]) -> dict[str, str]:
    """Tables in the layout of the paper's Table 1 (with Lechner et al.) and Table 2, the
    published figures beside ours (booktabs)."""
    out = {}
    for table in (1, 2):
        sel = [r for r in rows if r.get("paper", {}).get("table") == table]
        lech = table == 1
        cols = "l" + "r" * (9 if lech else 7)
        head = ("Benchmark & $\\gamma$ & $r_S$ & $P_S$ & $P_{SWB}$ & "
                + ("Lechner $r$ & Lechner $P$ & " if lech else "")
                + "ours: route & ours: $r$ & ours: mass \\\\")
        lines = [f"\\begin{{tabular}}{{{cols}}}", "\\toprule",
                 " & \\multicolumn{" + ("6" if lech else "4") + "}{c}{Zeng et al. (published)} & "
                 "\\multicolumn{3}{c}{certsym (proven)} \\\\", head, "\\midrule"]
        for r in sel:
            p = r["paper"]
            pub = [str(p.get("gamma", "--")), str(p.get("r_S", "--")), str(p.get("P_S", "--")),
                   str(p.get("P_SWB", "--"))]
            if lech:
                pub += [str(p.get("lechner_r", "--")), str(p.get("lechner_P", "--"))]
            if r.get("status") == "ACCEPT":
                ours = [r["route"], _f(r["r"]), _mass(r["mass"])]
            else:
                ours = ["--", "--", "not certified"]
            lines.append(" & ".join([r["title"].replace("_", "\\_").replace("&", "\\&")] + pub + ours)
                         + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}"]
        out[f"table{table}.tex"] = "\n".join(lines) + "\n"
    return out
