"""The hard end of a run (`certsym generate --time-limit`): steps that cannot stop by
themselves (one SOS solve can take minutes) run in a forked child process that is killed
when the deadline passes.

`hard(end)` sets the deadline (a time.time() value) for a block; `bounded(fn, *args)` calls
fn(*args) in this process when no deadline is set, else in a child forked for the call,
whose pickled result comes back through a pipe; at the deadline the child is killed and
TimeLimitReached is raised. fn must not use the run's dask executor (the child shares no
connection with it). Untrusted side only: this bounds time, it decides nothing."""

from __future__ import annotations

import contextlib
import multiprocessing
import pickle
import time

from certsym.errors import NotCertified

_ends: list[float] = []


class TimeLimitReached(NotCertified):
    """The run's time limit passed during (or before) a step that was then abandoned."""


def current() -> float | None:
    """The innermost deadline (time.time() value), or None."""
    return _ends[-1] if _ends else None


@contextlib.contextmanager
def hard(end: float | None):
    """Bound the block's `bounded` calls by `end` (None: no bound; an outer bound still holds)."""
    outer = current()
    _ends.append(end if outer is None else outer if end is None else min(end, outer))
    try:
        yield
    finally:
        _ends.pop()


def _child(conn, fn, args):
    try:
        out = ("ok", fn(*args))
    except BaseException as exc:                       # re-raised in the parent
        out = ("error", exc)
    try:
        conn.send_bytes(pickle.dumps(out))
    except Exception as exc:                           # pragma: no cover  (unpicklable result)
        conn.send_bytes(pickle.dumps(("error", RuntimeError(f"result not picklable: {exc}"))))
    conn.close()


def bounded(fn, *args, what: str = "a step"):
    """fn(*args), killed at the current deadline (then TimeLimitReached)."""
    end = current()
    if end is None:
        return fn(*args)
    if time.time() >= end:
        raise TimeLimitReached(f"the time limit was reached before {what}")
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, fn, args), daemon=True)
    proc.start()
    send.close()
    try:
        if not recv.poll(max(end - time.time(), 0.0)):
            raise TimeLimitReached(f"the time limit was reached during {what} (stopped)")
        try:
            kind, value = pickle.loads(recv.recv_bytes())
        except EOFError:
            raise RuntimeError(f"{what}: the child process ended without a result "
                               f"(exit code {proc.exitcode})") from None
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        recv.close()
    if kind == "error":
        raise value
    return value


def highs_options(cap: float | None = None) -> dict:
    """linprog options that stop a HiGHS solve at the current deadline (and after `cap`
    seconds when given): an LP of the network route in 7 states takes minutes, runs in this
    process, and would otherwise overrun --time-limit. A stopped solve has status != 0, which
    the callers treat as no solution."""
    end = current()
    left = None if end is None else max(end - time.time(), 1.0)
    limit = left if cap is None else cap if left is None else min(cap, left)
    return {} if limit is None else {"time_limit": limit}

