import copy
import faulthandler
import shutil
import sys
from pathlib import Path

import pytest

from certsym.io.controller import BNN
from certsym.io.system import load_system
from certsym.routes.sos_route import certify_barrier

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"


def json_paths(obj, pre=(), nodes_cap=None):
    """Every path (tuple of keys and indices) into a JSON value, itself first; with nodes_cap,
    only the first nodes_cap + 1 entries of each "nodes" list."""
    yield pre
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from json_paths(v, pre + (k,), nodes_cap)
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            if nodes_cap is not None and pre[-1:] == ("nodes",) and k > nodes_cap:
                break
            yield from json_paths(v, pre + (k,), nodes_cap)


HANG_SECONDS = 900   # no test takes a tenth of this; one that does is stuck


@pytest.fixture(autouse=True)
def _a_stuck_test_ends_the_run():
    """A test still running after HANG_SECONDS prints every thread's stack and ends the run
    (exit 1): a deadlock shows where it is instead of running out the CI's clock."""
    faulthandler.dump_traceback_later(HANG_SECONDS, exit=True, file=sys.__stderr__)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def bench():
    return BENCH


@pytest.fixture
def system_copy(tmp_path):
    """Copy a benchmark (TOML and NPZ) into tmp_path; return a function that edits the TOML."""
    def make(name: str, replace: dict | None = None, append: str = "") -> Path:
        shutil.copy(BENCH / f"{name}.npz", tmp_path / f"{name}.npz")
        text = (BENCH / f"{name}.toml").read_text()
        for old, new in (replace or {}).items():
            assert old in text, old
            text = text.replace(old, new)
        path = tmp_path / f"{name}.toml"
        path.write_text(text + append)
        return path
    return make


@pytest.fixture(scope="session")
def lds_phase1():
    """The phase-1 certificate of unstable_lds (deg p = 2, deg B = 2), computed once per test
    session: (system, bnn, cert, system path). Fixtures that extend it take a deep copy."""
    path = BENCH / "unstable_lds.toml"
    system = load_system(path)
    bnn = BNN.load(system.weights_path, system.n)
    cert = certify_barrier(system, bnn, deg_p=2, deg_B=2, log=lambda *a, **k: None)
    return system, bnn, cert, path


@pytest.fixture(scope="session")
def lds_full(lds_phase1):
    """lds_phase1 with phase 2 (certify_weights, default options), computed once per session:
    (system, bnn, cert, stats). Tests that change it take a deep copy."""
    from certsym.phase2.section import certify_weights
    system, bnn, cert, _ = lds_phase1
    cert = copy.deepcopy(cert)
    cert["weights"], stats = certify_weights(cert, system, bnn, log=lambda *a: None)
    return system, bnn, cert, stats


@pytest.fixture
def phase1_copy(lds_phase1):
    """(system, bnn, a deep copy of the phase-1 certificate)."""
    system, bnn, cert, _ = lds_phase1
    return system, bnn, copy.deepcopy(cert)


TINY_TOML = '''name = "tiny"
title = "Tiny"
states = ["x"]
control = "u"

[dynamics]
x = "-x + u"

[domain]
box = [[-2, 2]]

[initial]
box = [[-0.5, 0.5]]

[[unsafe]]
outside_box = [[-1.5, 1.5]]

[controller]
weights = "tiny.npz"
'''


def write_tiny(folder: Path) -> Path:
    """A 1-D system (x' = -x + u, a 4-unit network with its last layer Bayesian) whose whole
    `certsym generate` takes a few seconds; returns the TOML's path."""
    import numpy as np
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    np.savez(folder / "tiny.npz", mW_0=rng.normal(size=(1, 4)).astype(np.float32), mb_0=np.zeros(4, np.float32),
             mW_1=(0.1 * rng.normal(size=(4, 1))).astype(np.float32), mb_1=np.zeros(1, np.float32),
             dW_1=np.full((4, 1), 0.05, np.float32), db_1=np.full(1, 0.05, np.float32))
    (folder / "tiny.toml").write_text(TINY_TOML)
    return folder / "tiny.toml"
