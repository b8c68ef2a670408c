"""System files: exact parsing, canonical constraints, and one-line errors on bad input."""

import json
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
    ({'x2 = "(1 - x1**2)*x2 - x1 + u"': 'x2 = "(1 - x1**2)*x2 - z + u"'}, "", "unknown name 'z'"),
    ({'x2 = "(1 - x1**2)*x2 - x1 + u"': 'x2 = "foo(x1) + u"'}, "", "unknown name 'foo'"),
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
    ({'x1 = "x2"': 'x1 = "x2/0"'}, "", "unsupported value zoo"),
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
    with pytest.raises(CertsymError, match="not TOML"):
        load_system(p)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "certsym", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_cli_bad_input_exit_codes(system_copy, tmp_path):
    path = system_copy("oscillator", {'x1 = "x2"': 'x1 = "q + x2"'})
    r = _cli("barrier", path, "-o", tmp_path / "out.json")
    assert r.returncode == 2 and "unknown name 'q'" in r.stderr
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


# ----------------------------------------------------------------------------- TOML numbers (issue 9)

NUMBERS = {'outside_box = [["-1.2", "1.2"], ["-1.2", "1.2"]]': "outside_box = [[-1.2, 1.2], [-12e-1, 1.20]]",
           'box = [["-1.2", "1.2"], ["-1.2", "1.2"]]': "box = [[-1.2, 1.2], [-1.2, 1.2]]",
           'box = [["-0.4", "0.4"], ["-0.4", "0.4"]]': "box = [[-0.4, 4e-1], [-0.4, 0.4]]"}


def test_toml_numbers_are_read_from_their_text(system_copy, tmp_path):
    """Numbers written as TOML numbers are exact (decimals from their text, never through a
    float), and the certificate stores them as the checker reads them back from the file."""
    from certsym.checker.files import read_toml
    s = load_system(system_copy("unstable_lds", NUMBERS))
    assert s.domain.box == [(Fraction(-6, 5), Fraction(6, 5))] * 2
    assert s.initial.box == [(Fraction(-2, 5), Fraction(2, 5))] * 2 and s.unsafe[0].raw[1] == ["-1.2", "1.20"]
    table = s.system_table()
    _, toml = read_toml(s.source_path)
    assert all(table[k] == toml[k] for k in ("dynamics", "domain", "initial", "unsafe"))
    ball = system_copy("pendulum", {'outside_box = [["-0.9", "0.9"], ["-2", "2"]]':
                                    "ball = {center = [2, -1], radius = 0.35}"})
    b = load_system(ball).unsafe[0]
    assert b.center == [2, -1] and b.radius == Fraction(35, 100) and b.raw == {"center": ["2", "-1"], "radius": "0.35"}


@pytest.mark.parametrize("value, message", [("true", "got bool"), ("inf", "not a finite number"),
                                            ("nan", "not a finite number"), ("1979-05-27", "got date")])
def test_toml_values_that_are_not_numbers_are_refused(system_copy, value, message):
    path = system_copy("unstable_lds", {'box = [["-0.4", "0.4"], ["-0.4", "0.4"]]':
                                        f'box = [["-0.4", {value}], ["-0.4", "0.4"]]'})
    with pytest.raises(CertsymError, match="initial.box\\[0\\]\\[1\\]: ") as err:
        load_system(path)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_certificate_of_a_file_with_toml_numbers_checks_against_it(system_copy, tmp_path):
    """End to end: phase 1 on unstable_lds written with TOML numbers, then `certsym check
    --system` on that file: ACCEPT."""
    path = system_copy("unstable_lds", NUMBERS)
    out = tmp_path / "lds.json"
    r = _cli("barrier", path, "-o", out, "--search-time", "120")
    assert r.returncode == 0, r.stderr[-2000:]
    cert = json.loads(out.read_text())
    assert cert["barrier"]["system"]["domain"] == {"box": [["-1.2", "1.2"], ["-1.2", "1.2"]]}
    r = _cli("check", out, "--system", path)
    assert r.returncode == 0 and r.stdout.startswith("ACCEPT unstable_lds") and "system verified" in r.stdout, r.stdout


def test_dynamics_not_affine_in_the_control_are_refused_at_load(system_copy):
    path = system_copy("oscillator", {'x2 = "(1 - x1**2)*x2 - x1 + u"': 'x2 = "(1 - x1**2)*x2 - x1 + u**2"'})
    with pytest.raises(CertsymError, match="dynamics.x2 = .* is not affine in the control u") as err:
        load_system(path)
    assert "\n" not in str(err.value)
    r = _cli("generate", path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "not affine" in r.stderr
