"""Paths (issue 9): certificates name their system file relative to their own folder, plot,
latex and weights find it from any working directory (older certificates, which name it
relative to the project root, too), --system overrides it, output files get mode 0666 less the
umask, and `certsym bench` runs from an installed (non-editable) copy with explicit folders and
writes only there."""

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import certsym
from certsym.io import certificate
from conftest import write_tiny

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"
QUIET = lambda *a, **k: None  # noqa: E731


def cli(*args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "certsym", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


@pytest.fixture(scope="module")
def tiny_project(tmp_path_factory):
    """A project folder with systems/tiny.toml and certs/tiny.json generated into it."""
    project = tmp_path_factory.mktemp("project")
    toml = write_tiny(project / "systems")
    r = cli("generate", "systems/tiny.toml", "-o", "certs/tiny.json", cwd=project)
    assert r.returncode == 0, r.stderr[-2000:]
    return project, toml


def test_old_certificates_are_found_from_any_directory(tmp_path, monkeypatch):
    """Older committed certificates (the phase-1 ones) name examples/benchmarks/NAME.toml
    (relative to the repository): found from the certificate's folders upwards, whatever the
    working directory."""
    monkeypatch.chdir(tmp_path)
    for name in ("dubins_car", "chesi_4d"):
        path = ROOT / "certificates" / "phase1" / f"{name}.json"
        cert = certificate.read(path)
        assert cert["meta"]["system_file"] == f"examples/benchmarks/{name}.toml"
        assert certificate.resolve_system_file(cert, path) == (BENCH / f"{name}.toml").resolve()
    ref = ROOT / "certificates" / "refutations" / "lalo20_r2.5.json"
    assert certificate.resolve_system_file(json.loads(ref.read_text()), ref) == (BENCH / "lalo20.toml").resolve()


def test_new_certificates_name_the_system_relative_to_themselves(tiny_project, tmp_path):
    project, toml = tiny_project
    cert = json.loads((project / "certs" / "tiny.json").read_text())
    assert cert["meta"]["system_file"] == "../systems/tiny.toml"
    assert cert["meta"]["system_file_base"] == "certificate"
    moved = tmp_path / "elsewhere"
    shutil.copytree(project, moved)          # the project moves: the link holds
    assert certificate.resolve_system_file(cert, moved / "certs" / "tiny.json") == (moved / "systems" / "tiny.toml")
    r = cli("latex", moved / "certs" / "tiny.json", "-o", tmp_path / "t.tex", cwd=project)
    assert r.returncode == 0, r.stderr
    tex = (tmp_path / "t.tex").read_text()
    assert "\\path{tiny.json} \\texttt{-{}-system} \\path{tiny.toml}" in tex   # outside the working dir: names only
    assert str(tmp_path) not in tex
    r = cli("latex", "certs/tiny.json", "-o", "t.tex", cwd=moved)
    assert "\\path{certs/tiny.json} \\texttt{-{}-system} \\path{systems/tiny.toml}" in (moved / "t.tex").read_text()
    # phase 2 again on the moved certificate, written to another folder: the path is re-based
    r = cli("weights", moved / "certs" / "tiny.json", "--weight-set", "box", "-o", tmp_path / "w" / "tiny.json",
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    w = json.loads((tmp_path / "w" / "tiny.json").read_text())
    assert w["meta"]["system_file"] == "../elsewhere/systems/tiny.toml"
    assert cli("check", tmp_path / "w" / "tiny.json", "--system", moved / "systems" / "tiny.toml",
               cwd=tmp_path).returncode == 0


def test_plot_and_latex_from_another_directory_and_system_overrides(tmp_path):
    r = cli("plot", ROOT / "certificates" / "unstable_lds_all.json", "-o", tmp_path / "p.png", cwd=tmp_path)
    assert r.returncode == 0 and (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG", r.stderr
    r = cli("latex", ROOT / "certificates" / "pendulum.json", "-o", tmp_path / "p.tex", cwd=tmp_path)
    assert r.returncode == 0 and "Zeng et al." in (tmp_path / "p.tex").read_text()   # the [paper] table was found
    # --system overrides what the certificate names: another file of the same content
    other = tmp_path / "copies"
    other.mkdir()
    shutil.copy(BENCH / "pendulum.toml", other / "my_pendulum.toml")
    shutil.copy(BENCH / "pendulum.npz", other / "pendulum.npz")
    r = cli("latex", ROOT / "certificates" / "pendulum.json", "--system", "copies/my_pendulum.toml", "-o", "q.tex",
            cwd=tmp_path)
    assert r.returncode == 0 and "\\path{copies/my_pendulum.toml}" in (tmp_path / "q.tex").read_text()
    lost = json.loads((ROOT / "certificates" / "pendulum_all.json").read_text())
    lost["meta"]["system_file"] = "nowhere/pendulum_all.toml"
    (tmp_path / "lost.json").write_text(json.dumps(lost))
    r = cli("plot", tmp_path / "lost.json", "-o", tmp_path / "l.png", cwd=tmp_path)
    assert r.returncode == 2 and "pass --system" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_output_files_respect_the_umask(tmp_path, mask, mode):
    old = os.umask(mask)
    try:
        certsym.write_json(json.loads((ROOT / "certificates" / "pendulum_all.json").read_text()), tmp_path / "c.json")
        certificate.atomic_write_text(tmp_path / "t.txt", "x")
    finally:
        os.umask(old)
    for name in ("c.json", "t.txt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode


def test_bench_from_an_installed_copy_writes_only_where_told(tmp_path):
    """A non-editable install (pip --target) runs `certsym bench` on a folder of systems; the
    certificates and tables go to --out, nothing to the working directory or the package."""
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--target", str(site), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    env = dict(os.environ, PYTHONPATH=str(site))
    work, examples, out = tmp_path / "work", tmp_path / "systems", tmp_path / "results"
    work.mkdir()
    write_tiny(examples)
    where = subprocess.run([sys.executable, "-c", "import certsym; print(certsym.__file__)"], env=env, cwd=work,
                           capture_output=True, text=True).stdout
    assert where.startswith(str(site)), where
    before = sorted(p for p in site.rglob("*") if "__pycache__" not in p.parts)
    r = cli("bench", "tiny", "--examples", examples, "--out", out, cwd=work, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(p.name for p in out.iterdir()) == ["bench.json", "bench.md", "table1.tex", "table2.tex", "tiny.json"]
    assert json.loads((out / "bench.json").read_text())["rows"][0]["status"] == "ACCEPT"
    assert list(work.iterdir()) == []
    assert sorted(p for p in site.rglob("*") if "__pycache__" not in p.parts) == before
    r = cli("bench", "--out", out, cwd=work, env=env)      # no examples folder here: a one-line error
    assert r.returncode == 2 and "pass --examples DIR" in r.stderr
