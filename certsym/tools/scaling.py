"""`certsym bench --scaling`: the wall time of `certsym check` of the largest committed
certificate and of the cover stages of `generate` (phase 2 again on the certificate's
barrier: the radius bisection and the shaped boxes, as generate runs it; the covers of the
certificate's weight boxes built again; and the weight-space union search around its first
box) on 1 and 2 workers (and on a --scheduler cluster when given); leaves per second; the
one-worker check of SINGLE_CORE (chesi_4d) when --out has it, its leaves per second; a table in
RESULTS/scaling.md and .json, and in the README between its scaling markers."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

from certsym import executor
from certsym.checker.cover import count_leaves
from certsym.errors import CertsymError
from certsym.io import certificate
from certsym.io.controller import BNN
from certsym.io.system import load_system
from certsym.memory import tune_allocator
from certsym.phase2.cover import build_cover, cover_root
from certsym.phase2.network_bounds import weight_box
from certsym.phase2.section import certify_weights, extend_weights, leaf_tests_for
from certsym.tools.bench import update_readme

BEGIN, END = "<!-- scaling table begin -->", "<!-- scaling table end -->"


def largest_certificate(out: Path) -> Path:
    files = [p for p in out.glob("*.json") if p.is_file()]
    if not files:
        raise CertsymError(f"no certificate in {out}")
    return max(files, key=lambda p: p.stat().st_size)


def time_check(cert: Path, workers: int, scheduler: str | None = None) -> tuple[float, str]:
    """Wall time of `python -m certsym.checker CERT --workers N` (start-up included) and its line."""
    cmd = [sys.executable, "-m", "certsym.checker", str(cert), "--workers", str(workers)]
    cmd += ["--scheduler", scheduler] if scheduler else []
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if r.returncode != 0:
        raise CertsymError(f"{cert.name}: the check failed ({r.stdout.strip()[:200]} {r.stderr.strip()[-200:]})")
    return elapsed, r.stdout.split(" ")[0]


def time_covers(cert: dict, toml: Path, workers: int, scheduler: str | None = None) -> tuple[float, float, int]:
    """(seconds to start the executor, seconds of the cover stage, leaves): every weight box's
    cover built again on a started executor (a run of generate starts it once)."""
    system = load_system(toml)
    bnn = BNN.load(system.weights_path, system.n)
    tests = leaf_tests_for(cert, system, cert["weights"]["target"])
    root = cover_root(system)
    t0 = time.perf_counter()
    with executor.using(workers, scheduler) as ex:
        ex.ready.wait()
        started = time.perf_counter() - t0
        t1, leaves = time.perf_counter(), 0
        for box in cert["weights"]["boxes"]:
            W = weight_box(bnn, lo_vec=[Fraction(v) for v in box["lo"]], hi_vec=[Fraction(v) for v in box["hi"]])
            c = build_cover(tests, bnn, W, root)
            leaves += c.leaves
        return started, time.perf_counter() - t1, leaves


UNION_TESTS = 8    # weight boxes the timed union search tests, one batch of grow_union (a count: the same work
                   # on any executor; each is a cover about as large as the certificate's, 56,019 leaves on the bicycle)


def time_union(cert: dict, toml: Path, workers: int, scheduler: str | None = None) -> tuple[float, int]:
    """(seconds, boxes kept) of the weight-space union search (generate's last stage) around
    the certificate's first box, UNION_TESTS boxes tested, on a started executor; the boxes
    kept are the same on any executor (the run's certificate is)."""
    system = load_system(toml)
    bnn = BNN.load(system.weights_path, system.n)
    with executor.using(workers, scheduler) as ex:
        ex.ready.wait()
        t0 = time.perf_counter()
        # no leaf budget: generate skips a union whose core alone fills it (the bicycle's), but
        # this times the search's parallel work, UNION_TESTS covers, whatever is kept
        section, _ = extend_weights(cert, {**cert["weights"], "boxes": cert["weights"]["boxes"][:1]}, {},
                                    system, bnn, "union", log=lambda *a: None, max_tests=UNION_TESTS,
                                    leaf_budget=10**9)
        return time.perf_counter() - t0, len(section["boxes"]) - 1


def time_phase2(cert: dict, toml: Path, workers: int, scheduler: str | None = None) -> tuple[float, str]:
    """(seconds, the radius found) of phase 2 (section.certify_weights: the radius bisection's
    covers, the shaped boxes' covers and what runs between them, in this process) on the
    certificate's barrier and target, with generate's defaults, on a started executor."""
    system = load_system(toml)
    bnn = BNN.load(system.weights_path, system.n)
    with executor.using(workers, scheduler) as ex:
        ex.ready.wait()
        t0 = time.perf_counter()
        section, _ = certify_weights(cert, system, bnn, cert["weights"]["target"], log=lambda *a: None)
        return time.perf_counter() - t0, section["boxes"][0]["radius"]


def time_stages(cert: Path, toml: Path, workers: int, scheduler: str | None = None) -> tuple:
    """time_covers, time_union and time_phase2 in a fresh process (`python -m certsym.tools.scaling`, with
    the command line's allocator settings), as time_check is: timed in this process, the
    cover stage of one setting drifted from round to round with what the process had done
    before (1.32, 1.5, 1.78 s)."""
    cmd = [sys.executable, "-m", "certsym.tools.scaling", str(cert), str(toml), str(workers)] + ([scheduler] if scheduler else [])
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise CertsymError(f"{cert.name}: timing the cover stages failed ({r.stderr.strip()[-300:]})")
    return tuple(json.loads(r.stdout.strip().splitlines()[-1]))


def _stages_main(argv: list) -> None:
    tune_allocator()
    cert_path, toml, workers = Path(argv[0]), Path(argv[1]), int(argv[2])
    sched = argv[3] if len(argv) > 3 else None
    cert = json.loads(cert_path.read_text())
    t_start, t_cover, leaves = time_covers(cert, toml, workers, sched)
    t_union, kept = time_union(cert, toml, workers, sched)
    t_phase2, radius = time_phase2(cert, toml, workers, sched)
    print(json.dumps([t_start, t_cover, leaves, t_union, kept, t_phase2, radius]))


REPEAT = 3   # rounds; the settings alternate within a round and each figure is the median
SINGLE_CORE = "chesi_4d.json"   # the certificate whose one-worker check rate issue 11 names (leaves/s)


def run(layout, scheduler: str | None = None, log=print, repeat: int = REPEAT) -> dict:
    """Each setting timed `repeat` times, the settings interleaved round by round (this
    machine's cores are shared: the same check ran 12-22 s within minutes), medians kept."""
    cert_path = largest_certificate(layout.out)
    cert = json.loads(cert_path.read_text())
    name = cert["barrier"]["system"]["name"]
    settings = [(1, None), (2, None)] + ([(1, scheduler)] if scheduler else [])
    runs = {k: [] for k in range(len(settings))}
    single = layout.out / SINGLE_CORE
    single_runs = []
    for round_ in range(repeat):
        if single.is_file():
            log(f"scaling: {single.name}, 1 worker, round {round_ + 1} of {repeat}: check (the single-core rate)")
            single_runs.append(round(time_check(single, 1)[0], 2))
        for k, (workers, sched) in enumerate(settings):
            label = _label(workers, sched)
            log(f"scaling: {name}, {label}, round {round_ + 1} of {repeat}: check, then the cover stage")
            t_check, verdict = time_check(cert_path, workers, sched)
            t_start, t_cover, leaves, t_union, kept, t_phase2, radius = time_stages(cert_path, layout.toml(name),
                                                                                   workers, sched)
            runs[k].append((t_check, verdict, t_start, t_cover, leaves, t_union, kept, t_phase2, radius))
    rows = []
    for k, (workers, sched) in enumerate(settings):
        got = runs[k]
        med = lambda i: statistics.median(g[i] for g in got)  # noqa: E731
        check_s = med(0)
        rows.append({"setting": _label(workers, sched), "workers": workers, "scheduler": sched,
                     "verdict": got[0][1], "rounds": len(got), "check_s": round(check_s, 2),
                     "check_s_runs": [round(g[0], 2) for g in got], "leaves": got[0][4],
                     "leaves_per_s": round(got[0][4] / check_s), "cluster_start_s": round(med(2), 2),
                     "cover_s": round(med(3), 2), "cover_s_runs": [round(g[3], 2) for g in got],
                     "union_s": round(med(5), 2), "union_s_runs": [round(g[5], 2) for g in got],
                     "union_kept": got[0][6], "phase2_s": round(med(7), 2),
                     "phase2_s_runs": [round(g[7], 2) for g in got], "phase2_radius": got[0][8]})
    base = rows[0]
    for r in rows:
        r["check_speedup"] = round(base["check_s"] / r["check_s"], 2)
        r["cover_speedup"] = round(base["cover_s"] / r["cover_s"], 2)
        r["union_speedup"] = round(base["union_s"] / r["union_s"], 2)
        r["phase2_speedup"] = round(base["phase2_s"] / r["phase2_s"], 2)
    result = {"certificate": cert_path.name, "system": name, "rounds": repeat, "rows": rows}
    if single_runs:
        leaves = count_leaves(json.loads(single.read_text())["weights"]["boxes"])   # the checker's count
        result["single_core"] = {"certificate": single.name, "leaves": leaves, "check_s_runs": single_runs,
                                 "check_s": statistics.median(single_runs),
                                 "leaves_per_s": round(leaves / statistics.median(single_runs))}
    write(result, layout)
    return result


def _label(workers: int, sched: str | None) -> str:
    return f"{workers} worker{'s' if workers > 1 else ''}" if sched is None else f"cluster {sched} (+ this process)"


def table(result: dict) -> str:
    lines = [f"`certsym bench --scaling` on {result['certificate']} ({result['rows'][0]['leaves']} leaves; medians of "
             f"{result.get('rounds', 1)} interleaved rounds, every run in scaling.json):", "",
             "| setting | check s | speed-up | leaves/s | phase 2 s (r found) | speed-up | covers rebuilt s | speed-up | "
             f"union search ({UNION_TESTS} boxes tested) s | speed-up | boxes kept | cluster start s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        phase2 = (f"{r['phase2_s']} ({r['phase2_radius']}) | {r['phase2_speedup']}x" if "phase2_s" in r
                  else "- | -")
        lines.append(f"| {r['setting']} | {r['check_s']} | {r['check_speedup']}x | {r['leaves_per_s']:,} | {phase2} | "
                     f"{r['cover_s']} | {r['cover_speedup']}x | {r['union_s']} | {r['union_speedup']}x | "
                     f"{r['union_kept']} | {r['cluster_start_s']} |")
    one = result.get("single_core")
    if one is not None:
        lines += ["", f"Single core: `python -m certsym.checker {one['certificate']} --workers 1` ({one['leaves']} "
                      f"leaves, start-up included) {one['check_s']} s, the median of {one['check_s_runs']} (one per "
                      f"round, before the round's other runs): **{one['leaves_per_s']:,} leaves/s**."]
    return "\n".join(lines) + "\n"


def write(result: dict, layout) -> None:
    certificate.atomic_write_text(layout.results / "scaling.json", json.dumps(result, indent=1) + "\n")
    text = table(result)
    certificate.atomic_write_text(layout.results / "scaling.md", text)
    if layout.readme is not None and BEGIN in layout.readme.read_text():
        update_readme(text, layout.readme, BEGIN, END)


if __name__ == "__main__":
    _stages_main(sys.argv[1:])
