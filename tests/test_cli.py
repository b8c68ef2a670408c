"""The command line (issue 9): --version, help text on every option of every subcommand, one
line and exit 2 for bad input to every command, progress lines at least every 10 s (the
heartbeat, with a test clock), the summary lines of generate (uniform S and the first box,
masses rounded down) and --keep-uniform."""

import argparse
import copy
import json
import re
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest

from certsym import checker, progress
from certsym.cli import build_parser
from certsym.phase2.section import certify_weights
from certsym.version import __version__
from conftest import write_tiny

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "certsym", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def parsers(ap):
    yield ap.prog, ap
    for action in ap._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from parsers(sub)


def test_every_option_of_every_command_has_help():
    seen = 0
    for prog, parser in parsers(build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            seen += 1
            assert action.help and action.help != argparse.SUPPRESS, f"{prog}: {action.option_strings or action.dest}"
    assert seen > 80     # the walk reached every subcommand


def test_version():
    r = cli("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"certsym {__version__}"


@pytest.mark.parametrize("argv", [
    ["barrier", "missing.toml"], ["generate", "missing.toml"], ["refute", "missing.toml"],
    ["falsify", "missing.toml"], ["plot", "missing.toml"], ["weights", "missing.json"], ["latex", "missing.json"],
    ["plot", "missing.json"], ["check", "missing.json"], ["check", "README.md"], ["latex", "README.md"],
    ["bench", "--examples", "missing"], ["import-torch", "missing.pt", "-o", "/tmp/x.npz"],
    ["generate", "examples/benchmarks/README.md"],
])
def test_bad_input_to_every_command_is_one_line_and_exit_2(argv):
    r = cli(*argv)
    assert r.returncode == 2, (argv, r.returncode, r.stderr[-1000:])
    assert len(r.stderr.strip().splitlines()) == 1 and r.stdout == "", (argv, r.stderr, r.stdout)


def test_the_heartbeat_prints_a_line_when_quiet_for_10_s():
    now = [0.0]
    lines = []
    hb = progress.Heartbeat(lines.append, clock=lambda: now[0])
    hb.set_phase("first weight box: r = 2")
    hb.detail = "cover level 7"
    for t in (0.0, 5.0, 9.9):
        now[0] = t
        hb.tick()
    assert lines == []
    now[0] = 10.0
    hb.tick()
    assert lines == ["  ... first weight box: r = 2: cover level 7 (10 s in this phase, 10 s in all)"]
    now[0] = 15.0
    hb.log("  r = 2: verified")                 # any line resets the clock
    now[0] = 24.0
    hb.tick()
    assert len(lines) == 2
    now[0] = 25.0
    hb.tick()
    assert len(lines) == 3 and lines[-1].startswith("  ... first weight box")


def test_phase_and_detail_reach_the_active_heartbeat():
    lines = []
    with progress.heartbeat(lines.append, every=3600) as log:
        progress.phase("union (branch and bound)")
        progress.detail("cover level 3")
        hb = progress._active[-1]
        assert (hb.phase, hb.detail) == ("union (branch and bound)", "cover level 3")
        log("x")
    assert lines == ["x"] and progress._active == []
    progress.phase("no heartbeat: nothing happens")


def test_generate_prints_the_uniform_box_and_the_first_box(tmp_path):
    toml = write_tiny(tmp_path / "sys")
    r = cli("generate", toml, "-o", tmp_path / "t.json", "--keep-uniform", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    line = r.stdout.strip()
    # the homotopy verifies every radius up to its r_max = 8 (the tiny loop is safe for any weights there)
    assert line.startswith("tiny: route network; S = mu +- 8 sigma verified (mass >= 1 - ") and "first box S" in line
    assert not re.search(r"mass >= 1(?! - )", line + r.stderr)      # never rounded up to 1
    assert "  network route: S = mu +- " in r.stderr and "  sos route skipped: the mass found" in r.stderr
    v = json.loads(cli("check", "--json", tmp_path / "t.json", cwd=tmp_path).stdout)
    assert v["box_kind"] == "radius" and Fraction(v["box_radius"]) == 8


def test_keep_uniform_keeps_S_and_reports_the_shaped_box(phase1_copy):
    """unstable_lds (the sos route's B): a shaped box would have more mass than S; with
    keep_uniform the first box is S itself (radius, its own cover), the union grows around it,
    and the checker accepts (boxes disjoint from S) and reports S's radius."""
    system, bnn, cert = phase1_copy
    quiet = lambda *a, **k: None  # noqa: E731
    section, stats = certify_weights(cert, system, bnn, log=quiet, keep_uniform=True, weight_set="union", budget=None,
                                     max_tests=4)
    box = section["boxes"][0]
    assert "radius" in box and Fraction(box["radius"]) == Fraction(stats["uniform_r"])
    assert Fraction(stats["mass_shaped_not_kept"]) > Fraction(stats["mass_uniform_S"])
    assert Fraction(section["mass_lower_bound"]) >= Fraction(stats["mass_uniform_S"])
    c = copy.deepcopy(cert)
    c["weights"] = section
    v = checker.check_certificate(c, str(system.source_path))
    assert v["verdict"] == "ACCEPT" and v["box_kind"] == "radius" and v["box_radius"] == box["radius"], v["reasons"]


def test_bench_phase1_of_one_system_keeps_the_other_rows(tmp_path):
    """`certsym bench --phase1 NAME` replaces NAME's row of phase1.json and keeps the rows of
    the benchmarks not run now (as the main bench does), so the table stays complete."""
    examples = tmp_path / "examples"
    write_tiny(examples)
    (examples / "other.toml").write_text((examples / "tiny.toml").read_text().replace(
        'name = "tiny"', 'name = "other"'))
    out = tmp_path / "out"
    out.mkdir()
    kept = {"name": "other", "title": "kept row", "paper": {}, "time_s": 1.0, "status": "not certified",
            "reason": "from an earlier run"}
    (out / "phase1.json").write_text(json.dumps([kept]))
    r = cli("bench", "--phase1", "tiny", "--examples", examples, "--out", out, "--no-readme")
    assert r.returncode == 0, r.stderr
    rows = {row["name"]: row for row in json.loads((out / "phase1.json").read_text())}
    assert rows["other"] == kept and rows["tiny"]["status"] == "ACCEPT"


@pytest.mark.parametrize("argv", [["bench", "--scaling", "--rounds", "0"], ["bench", "--jobs", "0"],
                                  ["bench", "--scaling", "--rounds", "two"]])
def test_bench_counts_below_one_are_refused_before_any_work(argv):
    """--rounds 0 used to end in a traceback (the median of no runs), after the work began."""
    r = cli(*argv)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-1000:]
    assert "expected" in r.stderr.strip().splitlines()[-1]


def test_scaling_reports_the_single_core_rate_of_chesi_4d():
    """bench --scaling's single-core row: the leaves it counts are the leaves the checker
    reads from chesi_4d's cover, and the table gives their rate at the median time."""
    from certsym.checker import cover, problem
    from certsym.tools import scaling
    cert = json.loads((Path(__file__).parents[1] / "certificates" / scaling.SINGLE_CORE).read_text())
    prob, w = problem.build(cert), cert["weights"]
    parsed = sum(len(cover.parse_cover(box["cover"], prob.bbox, prob.S.n, len(prob.lie[0]), w["target"], "cover"))
                 for box in w["boxes"])
    assert scaling.count_leaves(w["boxes"]) == parsed > 40000
    result = {"certificate": "x.json", "rounds": 3,
              "rows": [{"setting": "1 worker", "leaves": 5, "check_s": 1.0, "check_speedup": 1.0, "leaves_per_s": 5,
                        "cover_s": 1, "cover_speedup": 1, "union_s": 1, "union_speedup": 1, "union_kept": 0,
                        "cluster_start_s": 0}],
              "single_core": {"certificate": scaling.SINGLE_CORE, "leaves": parsed, "check_s_runs": [9.0, 8.0, 12.0],
                              "check_s": 9.0, "leaves_per_s": round(parsed / 9.0)}}
    line = scaling.table(result).strip().splitlines()[-1]
    assert f"**{round(parsed / 9.0):,} leaves/s**" in line and "9.0 s" in line
