"""Signs of life during the long phases of the generator: a heartbeat prints a line whenever
10 s pass without one, saying what the current phase is doing (the loops only record it:
phase() when a phase starts, detail() as it goes, both cheap). The lines go through the same
log as every other line (stderr on the command line). Timing decides only when a line is
printed, never what is computed."""

from __future__ import annotations

import contextlib
import threading
import time

EVERY = 10.0            # seconds without a line after which the heartbeat prints one


class Heartbeat:
    """Wraps a log function; tick() prints the current phase when the log has been quiet for
    `every` seconds (a daemon thread calls it once a second; tests call it with their clock)."""

    def __init__(self, log, every: float = EVERY, clock=time.monotonic):
        self.out, self.every, self.clock = log, every, clock
        self.lock = threading.Lock()
        self.last = self.started = clock()
        self.phase, self.detail, self.phase_started = "starting", "", self.started

    def log(self, *args) -> None:
        with self.lock:
            self.last = self.clock()
            self.out(*args)

    def set_phase(self, text: str) -> None:
        self.phase, self.detail, self.phase_started = text, "", self.clock()

    def tick(self) -> None:
        now = self.clock()
        if now - self.last >= self.every:
            more = f": {self.detail}" if self.detail else ""
            self.log(f"  ... {self.phase}{more} ({now - self.phase_started:.0f} s in this phase, "
                     f"{now - self.started:.0f} s in all)")


_active: list[Heartbeat] = []


def phase(text: str) -> None:
    """The current phase ("first weight box: r = 2.5", "SOS search round 3")."""
    for hb in _active[-1:]:
        hb.set_phase(text)


def detail(text: str) -> None:
    """How far the current phase is ("cover: level 12, 40000 boxes")."""
    for hb in _active[-1:]:
        hb.detail = text


@contextlib.contextmanager
def heartbeat(log, every: float = EVERY):
    """Within the block, log lines go through the returned function and a line is printed at
    least every `every` seconds."""
    hb = Heartbeat(log, every)
    stop = threading.Event()

    def beat():
        while not stop.wait(1.0):
            hb.tick()
    thread = threading.Thread(target=beat, name="certsym heartbeat", daemon=True)
    _active.append(hb)
    thread.start()
    try:
        yield hb.log
    finally:
        stop.set()
        thread.join()
        _active.remove(hb)
