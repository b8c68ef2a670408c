"""Hostile input (issue 9): crafted certificates, system files, weights and refutations. Every
case runs the checker's command line in a child process forked from one that has imported the
checker, with its memory and time bounded by the kernel: RLIMIT_AS at the parent's address
space + 500 MB (a MemoryError would surface as the wrong reason), RLIMIT_CPU at 5 s more
than the child has used, and a 5 s SIGALRM. A case passes when the child ends normally with the
expected exit code and reason; the figures (seconds, MB) are kept in HOSTILE_FIGURES."""

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import zipfile
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from test_checker import TOY_TOML, toy_cert

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"
LIMIT_MB, LIMIT_S = 500, 5

RUNNER = r"""
import contextlib, io, json, os, resource, signal, sys, time
from certsym.checker import main
LIMIT_MB, LIMIT_S = int(sys.argv[1]), int(sys.argv[2])

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

base = status("VmSize:")
results = {}
for label, argv in json.load(sys.stdin):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        limit = base + LIMIT_MB * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        used = resource.getrusage(resource.RUSAGE_SELF)
        cpu = int(used.ru_utime + used.ru_stime) + LIMIT_S
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
        signal.alarm(LIMIT_S)
        out, err = io.StringIO(), io.StringIO()
        rss0, t0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, time.monotonic()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as exc:
                rc = exc.code
        res = {"rc": rc, "out": out.getvalue(), "err": err.getvalue(), "s": time.monotonic() - t0,
               "vm_mb": (status("VmPeak:") - base) / 2**20,
               "rss_mb": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024}
        os.write(w, json.dumps(res).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        data = fh.read()
    _, st = os.waitpid(pid, 0)
    results[label] = json.loads(data) if data else {"killed": st}
print(json.dumps(results))
"""

HOSTILE_FIGURES: dict = {}


def run_cases(cases: dict) -> dict:
    """label -> argv of `python -m certsym.checker`; returns label -> result (see RUNNER)."""
    r = subprocess.run([sys.executable, "-c", RUNNER, str(LIMIT_MB), str(LIMIT_S)], cwd=ROOT,
                       input=json.dumps(list(cases.items())), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    HOSTILE_FIGURES.update({k: (round(v.get("s", -1), 2), round(v.get("vm_mb", -1)), round(v.get("rss_mb", -1)))
                            for k, v in out.items()})
    return out


# ----------------------------------------------------------------------------- the files

def write(path: Path, obj) -> str:
    path.write_text(json.dumps(obj))
    return str(path)


def toy_with(tmp: Path, name: str, edit) -> str:
    c = toy_cert()
    edit(c)
    return write(tmp / f"{name}.json", c)


def dyn(expr: str):
    def edit(c):
        c["barrier"]["system"]["dynamics"]["x"] = expr
    return edit


def npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def zip_bomb(path: Path, mb: int) -> None:
    """An NPZ whose one member decompresses to `mb` MB of zeros (a few hundred KB on disk)."""
    n = mb * 2**20 // 8
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("mW_0.npy", "w", force_zip64=True) as fh:
            fh.write(header.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(mb):
                fh.write(chunk)


def lying_npz(path: Path) -> None:
    """A member whose .npy header claims 10^12 float64 values, with 8 bytes of data."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("mW_0.npy", header.getvalue() + bytes(8))


def with_weights(tmp: Path, name: str, write_npz) -> list:
    """pendulum_all's certificate and system file, its NPZ replaced by write_npz(path); the
    certificate's sha256 updated, so that the checker gets to the NPZ's contents."""
    d = tmp / name
    d.mkdir()
    shutil.copy(BENCH / "pendulum_all.toml", d / "pendulum_all.toml")
    write_npz(d / "pendulum_all.npz")
    cert = json.loads((ROOT / "certificates" / "pendulum_all.json").read_text())
    cert["barrier"]["system"]["sha256"]["weights"] = hashlib.sha256((d / "pendulum_all.npz").read_bytes()).hexdigest()
    return [write(d / "c.json", cert), "--system", str(d / "pendulum_all.toml")]


def toy_system(tmp: Path, name: str, weights: str) -> list:
    """The toy certificate against a toy system file whose controller.weights is `weights`."""
    d = tmp / name
    d.mkdir()
    toml = d / "toy.toml"
    toml.write_text(TOY_TOML.format(dyn="-x + u").replace('weights = "toy.npz"', f'weights = "{weights}"'))
    c = toy_cert()
    c["barrier"]["system"]["sha256"]["system"] = hashlib.sha256(toml.read_bytes()).hexdigest()
    return [write(d / "c.json", c), "--system", str(toml)]


def big_gram(m: int, digits: int):
    def edit(c):
        basis = [[k] for k in range(m)]
        big = "1" + "0" * digits
        c["barrier"]["claims"][0]["sos"] = {"basis": basis, "matrix": [[big if i == j else "0" for j in range(m)]
                                                                       for i in range(m)]}
    return edit


def many_vertices(states: int):
    """Polynomial dynamics in `states` states with the remainder [-1, 1] claimed on each model
    (true: the difference is 0): 2 * 2^states Lie vertices are required, the file has 5 claims."""
    def edit(c):
        names = [f"x{i}" for i in range(states)]
        s = c["barrier"]["system"]
        s["states"], s["dynamics"] = names, {v: f"-{v} + u" for v in names}
        box = [["-2", "2"]] * states
        s["domain"], s["initial"] = {"box": box}, {"box": [["-1/2", "1/2"]] * states}
        s["unsafe"] = [{"outside_box": [["-3/2", "3/2"]] * states}]
        c["barrier"]["sets"] = {"domain": {"box": box}, "initial": {"box": [["-1/2", "1/2"]] * states},
                                "unsafe": [{"outside_box": [["-3/2", "3/2"]] * states}]}
        e = lambda i: [int(k == i) for k in range(states)]  # noqa: E731
        c["barrier"]["B"], c["barrier"]["p"] = [[[0] * states, "1"]], []
        c["barrier"]["dynamics_models"] = [{"state": v, "f0": [[e(i), "-1"]], "f0_remainder": ["-1", "1"],
                                            "f1": [[[0] * states, "1"]], "f1_remainder": ["0", "0"], "box": box}
                                           for i, v in enumerate(names)]
        for cl in c["barrier"]["claims"]:
            cl.pop("piece", None)
        c["barrier"]["claims"] = c["barrier"]["claims"][:1]
    return edit


def leaves_cert(tmp: Path, name: str, leaves: int, B_terms: int = 0) -> str:
    """pendulum_all's certificate whose cover lists `leaves` leaves, and optionally a B of
    B_terms terms."""
    cert = json.loads((ROOT / "certificates" / "pendulum_all.json").read_text())
    cert["weights"]["boxes"][0]["cover"]["nodes"] = [["l", "B>0"]] * leaves   # counted before the tree is read
    if B_terms:
        cert["barrier"]["B"] = [[[k % 100, k // 100], "1"] for k in range(B_terms)]
    return write(tmp / f"{name}.json", cert)


TINY_STEP = {"h": "1", "order": 1, "E": [["0", "0"]] * 3, "X": [["0", "0"]] * 3}


def refutation(tmp: Path, name: str, edit) -> str:
    doc = json.loads((ROOT / "certificates" / "refutations" / "collision_avoidance.json").read_text())
    edit(doc)
    return write(tmp / f"{name}.json", doc)


def fifo(tmp: Path, name: str) -> str:
    path = tmp / name
    os.mkfifo(path)
    return str(path)


def sparse(tmp: Path, name: str, size: int) -> str:
    path = tmp / name
    with open(path, "wb") as fh:
        fh.truncate(size)
    return str(path)


def nested_json(tmp: Path, depth: int) -> str:
    path = tmp / "nested.json"
    path.write_text("[" * depth + "]" * depth)
    return str(path)


def duplicate_key(tmp: Path) -> str:
    text = json.dumps(toy_cert())
    path = tmp / "dup.json"
    path.write_text(text.replace('"format": "certsym-certificate"',
                                 '"format": "certsym-certificate", "format": "certsym-certificate"', 1))
    return str(path)


# ----------------------------------------------------------------------------- the cases

def toy(name, edit):
    return lambda tmp: [toy_with(tmp, name, edit)]


# label -> (the checker's argv made in a folder, expected exit code, fragment of the reason)
CASES = {
    # 3. exponents: products inside, ^ right-associative (sympy's reading), towers
    "exponent product": (toy("e1", dyn("x**(10000*10000*10000) + u")), 1, "exponent 1000000000000 too large"),
    "exponent xor tower": (toy("e2", dyn("x^10000^10000 + u")), 1, "exponent 10000**10000 too large"),
    "exponent sum": (toy("e3", dyn("x**(9999 + 9999) + u")), 1, "exponent 19998 too large"),
    "constant tower": (toy("e4", dyn("exp(exp(exp(exp(100)))) - x + u")), 1, "f0 - F0 in [-1/100, 1/100] not verified"),
    "constant power": (toy("e5", dyn("(2**10000)**10000 - x + u")), 1, "expression too large"),
    "big root": (toy("e6", dyn("sqrt(10**400 + 1)*x - x + u")), 1, "the root of a number"),
    "huge literal": (toy("e7", dyn("1e999999*x + u")), 1, "is over the checker's limits"),
    # expression size after expansion, nesting, length
    "expansion": (toy("x1", dyn("(x + u + 1)**10000")), 1, "expression too large when expanded"),
    "expansion in a set": (toy("x2", lambda c: c["barrier"]["system"]["initial"].update(
        box=[["(1 + 1/10**9)**4000 - 1", "1/2"]])), 1, "expression too large when expanded"),
    "nesting": (toy("n1", dyn("sin(" * 120 + "x" + ")" * 120 + " + u")), 1, "nesting depth"),
    "long expression": (toy("n2", dyn("+".join(["x"] * 6000) + " + u")), 1, "characters of the expression"),
    "json nesting": (lambda tmp: [nested_json(tmp, 100_000)], 2, "not JSON"),
    # 4. duplicate keys, non-ASCII names and expressions
    "duplicate key": (lambda tmp: [duplicate_key(tmp)], 2, "duplicate key 'format'"),
    "fullwidth state": (toy("u1", lambda c: c["barrier"]["system"].update(states=["\uff58"], dynamics={"\uff58": "-1"})),
                        1, "ASCII identifiers only"),
    "fullwidth expression": (toy("u2", dyn("-\uff58 + u")), 1, "non-ASCII character"),
    # Gram size, the PSD budget, Lie vertices, polynomials
    "gram size": (toy("g1", big_gram(151, 1)), 1, "Gram matrix size: 151"),
    "psd budget": (toy("g2", big_gram(150, 400)), 1, "exact PSD tests"),
    "lie vertices": (toy("v1", many_vertices(16)), 1, "more missing claims"),
    "poly degree": (toy("p1", lambda c: c["barrier"].update(B=[[[201], "1"]])), 1, "total degree"),
    "poly terms": (toy("p2", lambda c: c["barrier"].update(B=[[[1], "1"]] * 100_001)), 1, "terms: 100001"),
    # leaf count, cover budget
    "leaf count": (lambda tmp: [leaves_cert(tmp, "l1", 500_001)], 1, "cover leaves: 500001"),
    "cover budget": (lambda tmp: [leaves_cert(tmp, "l2", 100_000, B_terms=300)], 1, "interval operations of the cover"),
    # file sizes; regular files; the NPZ's zip directory and array headers
    "certificate size": (lambda tmp: [sparse(tmp, "big.json", 17 * 2**20)], 2, "over the checker's limit of 16777216"),
    "certificate /dev/zero": (lambda tmp: ["/dev/zero"], 2, "not a regular file"),
    "certificate fifo": (lambda tmp: [fifo(tmp, "c.fifo")], 2, "not a regular file"),
    "certificate directory": (lambda tmp: [str(tmp)], 2, "not a regular file"),
    "system size": (lambda tmp: [write(tmp / "s.json", toy_cert()), "--system", sparse(tmp, "big.toml", 2**20 + 1)],
                    2, "over the checker's limit of 1048576"),
    "system fifo": (lambda tmp: [write(tmp / "s2.json", toy_cert()), "--system", fifo(tmp, "s.fifo")], 2,
                    "not a regular file"),
    "weights /dev/zero": (lambda tmp: toy_system(tmp, "w1", "/dev/zero"), 1, "/dev/zero: not a regular file"),
    "weights fifo": (lambda tmp: toy_system(tmp, "w2", fifo(tmp, "w.fifo")), 1, "w.fifo: not a regular file"),
    "weights directory": (lambda tmp: toy_system(tmp, "w3", str(tmp)), 1, "not a regular file"),
    "weights size": (lambda tmp: toy_system(tmp, "w4", sparse(tmp, "big.npz", 64 * 2**20 + 1)), 1,
                     "over the checker's limit of 67108864"),
    "npz bomb": (lambda tmp: with_weights(tmp, "b1", lambda p: zip_bomb(p, 200)), 1, "members decompress to 209715"),
    "npz lying header": (lambda tmp: with_weights(tmp, "b2", lying_npz), 1, "does not match its 8 bytes"),
    # refutations: step count, orders, expressions
    "refutation steps": (lambda tmp: [refutation(tmp, "r1", lambda d: d.update(steps=[TINY_STEP] * 100_001))], 1,
                         "steps: 100001 is over"),
    "refutation orders": (lambda tmp: [refutation(tmp, "r2", lambda d: d.update(
        steps=[dict(d["steps"][0], order=60)] * 20_000))], 1, "arb operations of the refutation steps"),
    "refutation expression": (lambda tmp: [refutation(tmp, "r3", lambda d: d["system"]["dynamics"].update(
        x1="x1**(2**20)"))], 1, "exponent 1048576 too large"),
}


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hostile")
    return run_cases({label: make(tmp) for label, (make, _, _) in CASES.items()})


@pytest.mark.parametrize("label", list(CASES))
def test_hostile_case_ends_early_within_the_bounds(hostile, label):
    """Each case: the expected exit code and reason, within 5 s and 500 MB (enforced)."""
    _, rc, fragment = CASES[label]
    r = hostile[label]
    assert "killed" not in r, f"{label}: killed by a signal or a limit ({r})"
    text = r["out"] + r["err"]
    assert r["rc"] == rc, (label, r["rc"], text[-2000:])
    assert any(fragment in line for line in text.splitlines()), (label, text[-2000:])
    assert "MemoryError" not in text and "malformed certificate (" not in text, text[-2000:]
    if rc == 2:   # bad input: one line on stderr, nothing on stdout
        assert r["out"] == "" and r["err"].count("\n") == 1, r
    else:
        assert r["out"].startswith("REJECT ") and r["err"] == "", r
    assert r["s"] < LIMIT_S and r["vm_mb"] < LIMIT_MB


# ----------------------------------------------------------------------------- what the verdict says

def checker_run(*argv):
    return subprocess.run([sys.executable, "-m", "certsym.checker", *map(str, argv)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_without_system_the_verdict_says_the_system_came_from_the_file(tmp_path):
    """1. pendulum_all with every std divided by 1e6 (radius and mass claim adjusted: the boxes
    are unchanged) and unstable_lds relabelled pendulum both ACCEPT on their own, and the line
    says that the system was not verified; against the system files they REJECT."""
    cert = json.loads((ROOT / "certificates" / "pendulum_all.json").read_text())
    w = cert["weights"]
    for part in w["network"]["std"].values():
        for i, v in enumerate(part):
            if isinstance(v, list):
                part[i] = [str(Fraction(x) / 10**6) for x in v]
            else:
                part[i] = str(Fraction(v) / 10**6)
    key = "radius" if "radius" in w["boxes"][0] else "inner_radius"     # S, or a shaped box around it
    w["boxes"][0][key] = str(Fraction(w["boxes"][0][key]) * 10**6)
    w["mass_lower_bound"] = "99/100"
    tiny = write(tmp_path / "tiny_std.json", cert)
    r = checker_run(tiny)
    assert r.returncode == 0 and r.stdout.startswith("ACCEPT pendulum_all level-set=cover mass >= 0.99 ")
    assert r.stdout.rstrip().endswith("(system taken from the file, not verified against a system file: pass --system)")
    assert json.loads(checker_run(tiny, "--json").stdout)["system_verified"] is False
    r = checker_run(tiny, "--system", BENCH / "pendulum_all.toml")
    assert r.returncode == 1 and "differs from weights.network.std." in r.stdout, r.stdout

    cert = json.loads((ROOT / "certificates" / "unstable_lds_all.json").read_text())
    cert["barrier"]["system"]["name"] = "pendulum"
    relabelled = write(tmp_path / "relabelled.json", cert)
    r = checker_run(relabelled)
    assert r.returncode == 0 and r.stdout.startswith("ACCEPT pendulum ") and "not verified" in r.stdout
    r = checker_run(relabelled, "--system", BENCH / "pendulum.toml", "--json")
    v = json.loads(r.stdout)
    assert r.returncode == 1 and v["system_verified"] is True and v["verdict"] == "REJECT"
    r = checker_run(ROOT / "certificates" / "unstable_lds_all.json", "--system", BENCH / "unstable_lds_all.toml")
    assert r.returncode == 0 and "(system verified against " in r.stdout


def test_echoed_strings_are_escaped(tmp_path):
    """2. A name with a carriage return and terminal escapes cannot make a REJECT look like an
    ACCEPT: every string of the file the checker prints is escaped."""
    evil = "toy\r\x1b[2K\x1b[32mACCEPT toy gamma=1/2\x1b[0m\u202e"
    c = toy_cert()
    c["barrier"]["system"]["name"] = evil
    c["barrier"]["B"][0][1] = "2"            # a REJECT
    c["barrier"]["system"]["dynamics"]["x"] = "-x + u + \x1b[31m"
    path = write(tmp_path / "evil.json", c)
    for argv in ([path], [path, "--json"]):
        r = checker_run(*argv)
        assert r.returncode == 1
        assert not any(ch in r.stdout + r.stderr for ch in "\r\x1b\u202e"), repr(r.stdout)
        assert all(" " <= ch <= "~" for ch in r.stdout.replace("\n", "")), repr(r.stdout)
    r = checker_run(path)
    first = r.stdout.splitlines()[0]
    assert first == "REJECT toy\\r\\x1b[2K\\x1b[32mACCEPT toy gamma=1/2\\x1b[0m\\u202e", first
    assert json.loads(checker_run(path, "--json").stdout)["system"] == evil    # JSON escapes, and keeps the value
