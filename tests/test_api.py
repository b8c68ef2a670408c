"""The public Python API (api.py, re-exported by `import certsym`), and the README's example."""

import json
import re
from fractions import Fraction
from pathlib import Path

import pytest

import certsym
import certsym.io.certificate
from certsym.errors import CertsymError, NotCertified

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"


def test_check_a_committed_certificate():
    r = certsym.check(ROOT / "certificates" / "dubins_car.json", system=BENCH / "dubins_car.toml")
    assert r.accepted and r.verdict == "ACCEPT" and r.reasons == []
    assert r.gamma is None and isinstance(r.mass, Fraction) and 0 < r.mass < 1
    assert isinstance(r.box_radius, Fraction) and r.box_radius > 0
    assert Fraction(r.mass_recomputed) >= r.mass
    bad = certsym.check(ROOT / "certificates" / "dubins_car.json", system=BENCH / "pendulum.toml")
    assert not bad.accepted and any("sha256 differs" in x for x in bad.reasons)


def test_load_system_and_options():
    system, bnn = certsym.load_system(BENCH / "unstable_lds.toml")
    assert system.name == "unstable_lds" and bnn.n_bayes > 0
    with pytest.raises(CertsymError, match="unknown option"):
        certsym.generate(BENCH / "unstable_lds.toml", no_such_option=1)


def test_barrier_and_writers(tmp_path):
    """Phase 1 alone, count limits only (no clock), then the writers; the README's example
    below runs generate()."""
    quiet = lambda *a, **k: None  # noqa: E731
    p1 = certsym.barrier(BENCH / "unstable_lds.toml", log=quiet, search_time=None)
    assert p1.route == "sos" and p1.path is None and p1.verdict.accepted and p1.mass is None
    assert "weights" not in p1.certificate and Fraction(p1.verdict.gamma) > 0
    out = certsym.write_json(p1.certificate, tmp_path / "p1.json")
    assert certsym.check(out, system=BENCH / "unstable_lds.toml").accepted
    full = ROOT / "certificates" / "unstable_lds.json"
    tex = certsym.write_latex(certsym.io.certificate.read(full), tmp_path / "lds.tex", cert_path=str(full))
    assert "\\begin{document}" in tex.read_text()


def test_write_plot(tmp_path):
    png = certsym.write_plot(ROOT / "certificates" / "unstable_lds.json", tmp_path / "lds.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_not_certified_names_the_reason():
    with pytest.raises(NotCertified, match="simulation"):
        certsym.generate(BENCH / "collision_avoidance.toml", log=lambda *a, **k: None, route="sos",
                         deg_b=2, deg_b_max=2, search_time=None, weight_set="box")


def test_refute_the_mean_network(tmp_path):
    """refute(): a checked counterexample (collision_avoidance's mean network, a few seconds),
    written, and REFUTED again by the checker against the system file."""
    from certsym.checker import check_refutation
    quiet = lambda *a, **k: None  # noqa: E731
    r = certsym.refute(BENCH / "collision_avoidance.toml", output=tmp_path / "ref.json", log=quiet)
    assert isinstance(r, certsym.RefuteResult) and r.verdict["verdict"] == "REFUTED" and r.path == tmp_path / "ref.json"
    assert r.radius == 0 and r.weights == "the mean weights" and r.hit_time == 5 and r.x0[2] == 5
    assert r.steps == len(r.refutation["steps"]) and r.refutation == json.loads(r.path.read_text())
    assert check_refutation(r.refutation, str(BENCH / "collision_avoidance.toml"))["verdict"] == "REFUTED"
    with pytest.raises(CertsymError, match="--radius"):
        certsym.refute(BENCH / "collision_avoidance.toml", radius="-1", log=quiet)


def test_the_readme_example_runs(tmp_path, monkeypatch):
    """The README's Python example, run as written (from the repository root)."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- api example begin -->\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(ROOT)
    namespace = {}
    exec(compile(block.replace("/tmp/", f"{tmp_path}/"), "README.md", "exec"), namespace)
    assert namespace["result"].verdict.accepted
