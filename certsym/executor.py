"""The executor of a run (performance only): the generator's covers grow their subtrees in
fixed groups through it, the union search verifies its slabs through it, and the final check
uses it for the leaves. `using(workers,
scheduler)` sets it for a block (a local dask cluster of `workers` processes,
or a scheduler's cluster: certsym/checker/distributed.py); outside, `current()` is the serial
executor (this process alone, dask not imported). Results never depend on it."""

from __future__ import annotations

import contextlib

from certsym.checker.distributed import Executor
from certsym.errors import CertsymError

_current = [Executor()]


def current() -> Executor:
    return _current[-1]


def serial() -> Executor:
    """This process alone (for work that runs inside a chunk: there, current() may be a forked
    copy of the run's cluster executor, or the cluster's own worker thread)."""
    return _current[0]


@contextlib.contextmanager
def using(workers: int | None = 1, scheduler: str | None = None):
    """The executor for the block (started in the background, closed at the end). workers=None:
    the machine's cores, the local cluster started only by work of several chunks
    (Executor.auto; with a scheduler, that scheduler's cluster alone)."""
    if workers is not None and (type(workers) is not int or workers < 1):
        raise CertsymError(f"workers must be an integer >= 1 or None (the machine's cores), got {workers!r}")
    ex = Executor.of(workers, scheduler)
    _current.append(ex)
    try:
        yield ex
    finally:
        _current.pop()
        ex.close()
