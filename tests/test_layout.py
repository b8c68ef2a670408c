"""The package layout (README, "Module map"): the import graph has no cycles, the trusted checker
imports nothing else from certsym and runs with its own dependencies alone, the generator never
imports the tools, no module imports another's private names, function-level imports are only
of optional heavy libraries; the JSON Schema is true of every committed certificate."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "certsym"
CHECKER_LIBS = {"sympy", "mpmath", "flint", "numpy"}
LAZY_OK = {"torch", "matplotlib", "dask", "distributed", "threadpoolctl"}   # optional heavy libraries, imported where used
CHECKER_OPTIONAL = {"certsym.checker.distributed": {"dask", "distributed", "threadpoolctl"}}   # the checker's one optional import
GENERATOR = ("certsym.errors", "certsym.executor", "certsym.version", "certsym.lazy", "certsym.progress", "certsym.generator", "certsym.io",
             "certsym.poly", "certsym.phase1", "certsym.phase2", "certsym.routes")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_package(name: str) -> bool:
    return (ROOT / Path(*name.split(".")) / "__init__.py").exists()


def resolve(importer: str, node) -> list[str]:
    """The modules an import statement names (a `from P import m` of a submodule m names P.m)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = importer if is_package(importer) else importer.rpartition(".")[0]
    for _ in range(node.level - 1):
        base = base.rpartition(".")[0]
    mod = node.module if node.level == 0 else ".".join(p for p in (base, node.module) if p)
    subs = [f"{mod}.{a.name}" for a in node.names if is_module(f"{mod}.{a.name}")]
    return subs if len(subs) == len(node.names) else [mod] + subs   # the package itself only for its names


def is_module(name: str) -> bool:
    return (ROOT / Path(*name.split("."))).with_suffix(".py").exists() or is_package(name)


def dynamic_imports(tree) -> list[tuple[str, int]]:
    """__import__("x"), importlib.import_module("x") and lazy_module("x") calls: (name, line)."""
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
        if name in ("__import__", "import_module", "lazy_module"):
            arg = node.args[0] if node.args else None
            out.append((arg.value if isinstance(arg, ast.Constant) else "<computed>", node.lineno))
    return out


def scan(source: str, name: str):
    """(imported modules, dynamic imports, function-level imports, private names imported)."""
    tree = ast.parse(source)
    imports, local, private, aliases = [], [], [], set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = resolve(name, node)
            imports += mods
            if isinstance(node, ast.ImportFrom) and mods[0].startswith("certsym"):
                private += [a.name for a in node.names if a.name.startswith("_") and a.name != "__version__"]
            aliases |= {a.asname or a.name for a in node.names if any(m.endswith(a.name) for m in mods[1:] + mods)
                        and mods[0].startswith("certsym")}
    private += [n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                and n.value.id in aliases and n.attr.startswith("_") and not n.attr.startswith("__")]
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    local += [m for m in resolve(name, node) if m.split(".")[0] not in LAZY_OK]
    return imports, dynamic_imports(tree), local, private


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}
SCANS = {name: scan(path.read_text(), name) for name, path in MODULES.items()}


def graph() -> dict[str, set[str]]:
    edges = {}
    for name, (imports, dynamic, _, _) in SCANS.items():
        targets = set(imports) | {m for m, _ in dynamic}
        edges[name] = {t for t in targets if t in MODULES and t != name}
    return edges


def test_the_scanner_sees_every_kind_of_import():
    """The checks below are not vacuous: each kind of import is found (the old test's
    __import__ branch was dead code)."""
    src = ("import os\nfrom certsym.io import system\nfrom . import values\nimport importlib\n"
           "def f():\n    import torch\n    import scipy\n    return __import__('certsym.api')\n"
           "m = importlib.import_module('certsym.cli')\nn = lazy_module('certsym.tools.bench')\n"
           "from certsym.phase2.cover import _private\nfrom certsym.phase2 import section as S\nS._hidden()\n")
    imports, dynamic, local, private = scan(src, "certsym.checker.verdict")
    assert {"os", "certsym.io.system", "certsym.checker.values", "importlib"} <= set(imports)
    assert sorted(m for m, _ in dynamic) == ["certsym.api", "certsym.cli", "certsym.tools.bench"]
    assert local == ["scipy"] and private == ["_private", "_hidden"]


def test_no_import_cycles():
    edges, state, stack = graph(), {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_the_checker_imports_only_itself_and_its_libraries():
    stdlib = sys.stdlib_module_names
    for name, (imports, dynamic, local, _) in SCANS.items():
        if not name.startswith("certsym.checker"):
            continue
        assert not dynamic, f"{name}: dynamic import {dynamic}"
        optional = CHECKER_OPTIONAL.get(name, set())
        assert not local, f"{name}: function-level import {local}"
        for m in imports:
            top = m.split(".")[0]
            if top in optional:
                continue
            if top == "certsym":
                assert m.startswith("certsym.checker"), f"{name} imports {m}"
            else:
                assert top in stdlib or top in CHECKER_LIBS, f"{name} imports {m}"


def test_the_generator_does_not_import_the_tools():
    edges = graph()
    reach = {}

    def closure(m):
        if m not in reach:
            reach[m] = set()
            for t in edges[m]:
                reach[m] |= {t} | closure(t)
        return reach[m]

    for name in MODULES:
        if name.startswith(GENERATOR):
            bad = sorted(t for t in closure(name) if t.startswith(("certsym.tools", "certsym.api", "certsym.cli")))
            assert not bad, f"{name} reaches {bad}"


def test_no_private_imports_and_no_hidden_function_level_imports():
    for name, (_, _, local, private) in SCANS.items():
        assert not private, f"{name} imports private names {private}"
        assert not local, f"{name}: function-level imports {local} (only {sorted(LAZY_OK)} may be)"


BLOCKER = """
import sys
BLOCKED = ("torch", "cvxpy", "scipy", "clarabel", "matplotlib", "tqdm", "dask", "distributed")
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the checker must not need it")
sys.meta_path.insert(0, Block())
from certsym.checker import check_certificate, main
import json
cert = json.load(open(sys.argv[1]))
r = check_certificate(cert, sys.argv[2])
assert r["verdict"] == "ACCEPT", r["reasons"]
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not loaded, loaded
outside = sorted(m for m in sys.modules if m.startswith("certsym.") and not m.startswith("certsym.checker")
                 and m not in ("certsym.lazy", "certsym.version", "certsym.api"))
assert not outside, outside
assert type(sys.modules["certsym.api"]).__name__ == "_LazyModule", "the API was loaded"
assert main([sys.argv[1], "--system", sys.argv[2]]) == 0
print("isolated ACCEPT")
"""


def test_the_checker_runs_without_the_generators_libraries():
    """torch, cvxpy, scipy, clarabel, matplotlib (and tqdm, dask, distributed) blocked: the checker still imports
    and accepts a committed certificate (certsym/__init__ loads the API only on use)."""
    # dubins_car: 5 chunks of leaves, so main's default (the machine's cores) would start a
    # cluster where distributed is installed; here it checks them in this process, silently
    r = subprocess.run([sys.executable, "-c", BLOCKER, str(ROOT / "certificates" / "dubins_car.json"),
                        str(ROOT / "examples" / "benchmarks" / "dubins_car.toml")],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0 and "isolated ACCEPT" in r.stdout, r.stdout + r.stderr
    assert "no dask cluster" not in r.stderr, r.stderr


SCHEMA = json.loads((PKG / "schema" / "certificate.schema.json").read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)
CERTS = sorted(p for p in (ROOT / "certificates").rglob("*.json")
               if "refutations" not in p.parts)   # refutation files: docs/CERTIFICATE.md, "Refutations"


def test_the_schema_is_a_valid_schema_naming_its_version():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert SCHEMA["$id"].endswith("schema-version-2")
    from certsym.checker.values import RATIONAL
    assert SCHEMA["$defs"]["rational"]["pattern"] == "^" + RATIONAL.pattern + "$"


@pytest.mark.parametrize("path", CERTS, ids=[f"{p.parent.name}/{p.stem}" for p in CERTS])
def test_every_committed_certificate_meets_the_schema(path):
    cert = json.loads(path.read_text())
    errors = [f"{list(e.absolute_path)[:6]}: {e.message[:120]}" for e in VALIDATOR.iter_errors(cert)]
    assert not errors, errors[:5]


def test_the_schema_rejects_what_the_checker_rejects():
    cert = json.loads((ROOT / "certificates" / "pendulum_all.json").read_text())
    for edit in (lambda c: c["weights"].pop("boxes"),
                 lambda c: c["weights"].__setitem__("mass_lower_bound", 0.5),
                 lambda c: c["weights"]["boxes"][0]["cover"]["nodes"].append(["l", "B>=0"]),
                 lambda c: c["barrier"].__setitem__("gamma", "1.5"),
                 lambda c: c["weights"]["network"]["mean"].pop("W_1")):
        bad = json.loads(json.dumps(cert))
        edit(bad)
        assert not VALIDATOR.is_valid(bad)
