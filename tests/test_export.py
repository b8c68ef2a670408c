"""LaTeX export: structure, exact numbers parsed back, compiles when pdflatex is present;
plots are written."""

import re
import shutil
import subprocess
import copy
from fractions import Fraction
from pathlib import Path

import pytest

from certsym.tools.latex import latex_appendix, tex_rational
from certsym.tools.plot import plot_certificate

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"


@pytest.fixture
def cert_and_system(lds_full):
    s, bnn, cert, _ = lds_full
    return copy.deepcopy(cert), s, bnn


def _frac(tex: str) -> Fraction:
    m = re.fullmatch(r"(-?)\\frac\{(\d+)\}\{(\d+)\}|(-?\d+)", tex.strip())
    assert m, tex
    if m.group(4):
        return Fraction(int(m.group(4)))
    return Fraction(int(m.group(2)), int(m.group(3))) * (-1 if m.group(1) else 1)


def test_tex_rational_roundtrip():
    for q in [Fraction(-3, 8), Fraction(5), Fraction(0), Fraction(123456789, 2 ** 40)]:
        assert _frac(tex_rational(q)) == q


def test_latex_numbers_are_the_certificate(cert_and_system):
    cert, _, _ = cert_and_system
    tex = latex_appendix(cert, "certificates/unstable_lds.json")
    assert tex.startswith("\\documentclass") and tex.rstrip().endswith("\\end{document}")
    g = re.search(r"\\gamma = (\S+) \\quad", tex).group(1)
    assert _frac(g) == Fraction(cert["barrier"]["gamma"])
    r = re.search(r"(?:has|with) \$r = (.+?)\$", tex).group(1)
    box = cert["weights"]["boxes"][0]
    assert _frac(r) == Fraction(box.get("radius", box.get("inner_radius")))
    m = re.search(r"P\(W\) \\ge (.+?)\$", tex).group(1)
    assert _frac(m) == Fraction(cert["weights"]["mass_lower_bound"])
    # every B coefficient appears exactly
    block = tex[tex.index("B(x) ={}&"):]
    block = block[: block.index("\\end{align*}")]
    coeffs = [_frac(c) for c in re.findall(r"\\frac\{\d+\}\{\d+\}", block)]
    for _, c in cert["barrier"]["B"]:
        q = abs(Fraction(c))
        assert q == 1 or q.denominator == 1 or q in coeffs
    assert "\\texttt{certsym check} \\path{certificates/unstable_lds.json}" in tex
    frag = latex_appendix(cert, fragment=True)
    assert "\\documentclass" not in frag and "\\section*" in frag


def pdflatex(tmp_path, name: str) -> str:
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", name],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:]
    assert (tmp_path / name).with_suffix(".pdf").stat().st_size > 1000
    return (tmp_path / name).with_suffix(".log").read_text(errors="replace")


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_latex_compiles(cert_and_system, tmp_path):
    cert, _, _ = cert_and_system
    (tmp_path / "a.tex").write_text(latex_appendix(cert))
    assert "Overfull" not in pdflatex(tmp_path, "a.tex")


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_latex_of_a_system_without_paper_table(cert_and_system, tmp_path, monkeypatch):
    """A system file without [paper]: no published rows, T1 fonts, B<0 in math, masses rounded
    down, project-relative breakable paths; pdflatex reports no overfull box."""
    import certsym
    cert, _, _ = cert_and_system
    cert = copy.deepcopy(cert)
    cert["meta"].pop("paper", None)
    project = tmp_path / "a very long project folder name" / "with sub folders"
    (project / "systems").mkdir(parents=True)
    text = (BENCH / "unstable_lds.toml").read_text()
    (project / "systems" / "my_unstable_linear_dynamical_system_without_a_paper_table.toml").write_text(
        text[:text.index("[paper]")])
    shutil.copy(BENCH / "unstable_lds.npz", project / "systems" / "unstable_lds.npz")
    cert["meta"]["system_file"] = str(project / "systems" / "my_unstable_linear_dynamical_system_without_a_paper_table.toml")
    monkeypatch.chdir(project)
    certsym.write_json(cert, project / "certificates" / "my_unstable_linear_dynamical_system_certificate.json")
    tex = certsym.write_latex(certsym.io.certificate.read("certificates/my_unstable_linear_dynamical_system_certificate.json"),
                              project / "a.tex", cert_path="certificates/my_unstable_linear_dynamical_system_certificate.json")
    body = tex.read_text()
    assert "\\usepackage[T1]{fontenc}" in body and "$B>0$" in body and "B<0:" not in body.replace("$B<0$:", "")
    assert "Zeng" not in body and "published" not in body and "Lechner" not in body
    assert ("\\path{certificates/my_unstable_linear_dynamical_system_certificate.json} \\texttt{-{}-system} "
            "\\path{systems/my_unstable_linear_dynamical_system_without_a_paper_table.toml}") in body
    assert str(tmp_path) not in body
    log = pdflatex(project, "a.tex")
    assert "Overfull" not in log and "T1/lmr" in log


def test_masses_and_radii_print_rounded_down():
    from certsym.tools.latex import tex_decimal, tex_mass
    assert tex_mass(Fraction(99999, 100000)) == "1 - 1 \\cdot 10^{-5}"
    assert tex_mass(Fraction(9999, 10000)) == "0.9999" and tex_mass(Fraction(999999, 10**6) - Fraction(1, 10**20)) \
        == "1 - 1.1 \\cdot 10^{-6}"
    assert tex_mass(1 - Fraction(44, 10**6) - Fraction(1, 10**9)) == "1 - 4.5 \\cdot 10^{-5}"
    assert tex_mass(Fraction(755435, 10**152)) == "7.55435 \\cdot 10^{-147}"
    assert tex_decimal(Fraction(2345, 512)) == "4.58"      # 4.580078...
    assert tex_decimal(Fraction(2, 3), 3) == "0.666"


def test_plot_is_written(cert_and_system, tmp_path):
    cert, s, bnn = cert_and_system
    out = plot_certificate(cert, s, bnn, tmp_path / "p.png", n_traj=3)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
