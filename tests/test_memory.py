"""certsym/memory.py: glibc takes both allocator thresholds (on this Linux machine), and the
command line sets them before any work (their effect, a faster cover stage, is measured by
`certsym bench --scaling`, not here)."""

import ctypes.util
import platform

import numpy as np
import pytest

from certsym import cli, memory


@pytest.mark.skipif(platform.system() != "Linux" or "libc" not in (ctypes.util.find_library("c") or ""),
                    reason="glibc's mallopt")
def test_glibc_takes_both_thresholds_and_arrays_still_work():
    assert memory.tune_allocator() is True
    a = np.ones((4096, 1024))                 # 32 MB, at the mmap threshold
    assert float(a.sum()) == 4096 * 1024


def test_the_command_line_tunes_the_allocator_first(monkeypatch):
    calls = []
    monkeypatch.setattr(memory, "tune_allocator", lambda: calls.append(1) or True)
    assert cli.main(["check", "/nonexistent/cert.json"]) == 2
    assert calls == [1]
