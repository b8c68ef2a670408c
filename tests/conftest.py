import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "examples" / "benchmarks"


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
