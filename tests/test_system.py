"""System files: exact parsing, canonical constraints, and one-line errors on bad input."""

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from certsym.errors import CertsymError
from certsym.io.system import load_system

NAMES = ["academic_3d", "bicycle_steering", "chesi_4d", "collision_avoidance",
         "collision_avoidance_all", "dubins_car", "lalo20", "oscillator", "pendulum",
         "pendulum_all", "unstable_lds", "unstable_lds_all"]


@pytest.mark.parametrize("name", NAMES)
def test_benchmarks_parse(bench, name):
    s = load_system(bench / f"{name}.toml")
    assert s.name == name and len(s.dynamics) == s.n
    assert len(s.sha256["system"]) == 64


def test_decimals_are_exact(bench):
    s = load_system(bench / "oscillator.toml")
    assert s.initial.box[0] == (Fraction(-51, 100), Fraction(-49, 100))
    p = load_system(bench / "pendulum.toml")
    assert p.dynamics[1] == 15 * sp.sin(p.xs[0]) + sp.Rational(75, 8) * p.u


def test_pi_is_enclosed_outward(bench):
    d = load_system(bench / "dubins_car.toml")
    lo, hi = d.domain.box[1]
    assert lo < -7 * sp.pi / 10 < hi and hi - lo - sp.Rational(7, 5) * sp.pi < 1e-11
    # the inner box of outside_box shrinks (the unsafe set grows)
    ulo, uhi = d.unsafe[0].box[1]
    assert -sp.pi / 2 < ulo and uhi < sp.pi / 2


def test_canonical_constraints(bench):
    s = load_system(bench / "collision_avoidance.toml")
    ineqs, eqs = s.initial.constraints(s.xs)
    x1, x2, y = s.xs
    assert sp.expand(ineqs[0] - (x1 + 2) * (2 - x1)) == 0 and eqs == [y - 5]
    pieces = load_system(bench / "unstable_lds.toml").unsafe_pieces()
    assert len(pieces) == 4


BAD = [
    ({'x2 = "(1 - x1**2)*x2 - x1 + u"': 'x2 = "(1 - x1**2)*x2 - z + u"'}, "", "unknown symbol"),
    ({'x2 = "(1 - x1**2)*x2 - x1 + u"': 'x2 = "foo(x1) + u"'}, "", "unknown function"),
    ({'x2 = "(1 - x1**2)*x2 - x1 + u"': ''}, "", "no entry for state"),
    ({'x1 = "x2"': 'x1 = "x2"\nx3 = "x1"'}, "", "unknown state"),
    ({'box = [["-2", "2"], ["-2", "2"]]': 'box = [["2", "-2"], ["-2", "2"]]'}, "", "inverted"),
    ({'box = [["-2", "2"], ["-2", "2"]]': 'box = [["-2", "2"]]'}, "", "needs 2 intervals"),
    ({'box = [["-0.4", "0.1"], ["0.2", "0.35"]]': 'polys = ["sin(x1) >= 0"]'}, "", "not polynomial"),
    ({'box = [["-0.4", "0.1"], ["0.2", "0.35"]]': 'box = [["-0.6", "0.1"], ["0.2", "0.55"]]'},
     "", "meets unsafe"),
    ({'weights = "oscillator.npz"': 'weights = "missing.npz"'}, "", "not found"),
    ({'x1 = "x2"': 'x1 = "x2 +"'}, "", "cannot parse"),
    ({'name = "oscillator"': 'name = "Osc illator"'}, "", "name must match"),
    ({'x1 = "x2"': 'x1 = "x2/0"'}, "", "not finite"),
]


@pytest.mark.parametrize("replace,append,message", BAD)
def test_bad_input_one_line_error(system_copy, replace, append, message):
    path = system_copy("oscillator", replace, append)
    with pytest.raises(CertsymError) as err:
        load_system(path)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_malformed_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = [unclosed\n")
    with pytest.raises(CertsymError, match="malformed TOML"):
        load_system(p)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "certsym", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_cli_bad_input_exit_codes(system_copy, tmp_path):
    path = system_copy("oscillator", {'x1 = "x2"': 'x1 = "q + x2"'})
    r = _cli("barrier", path, "-o", tmp_path / "out.json")
    assert r.returncode == 2 and "unknown symbol" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out.json").exists()
    r = _cli("barrier", tmp_path / "nope.toml")
    assert r.returncode == 2 and "no such system file" in r.stderr


def test_cli_bad_weights(system_copy, tmp_path):
    path = system_copy("oscillator")
    data = dict(np.load(tmp_path / "oscillator.npz"))
    data["mW_0"] = data["mW_0"].copy()
    data["mW_0"][0, 0] = np.nan
    np.savez(tmp_path / "oscillator.npz", **data)
    r = _cli("barrier", path, "-o", tmp_path / "out.json")
    assert r.returncode == 2 and "nan" in r.stderr.lower(), r.stderr
    data["mW_0"] = np.zeros((3, 16), np.float32)
    np.savez(tmp_path / "oscillator.npz", **data)
    r = _cli("barrier", path, "-o", tmp_path / "out.json")
    assert r.returncode == 2 and "shape" in r.stderr


def test_singular_dynamics_refused(bench, tmp_path):
    r = _cli("barrier", bench / "bicycle_steering.toml", "-o", tmp_path / "b.json")
    assert r.returncode == 2 and "pole" in r.stderr
