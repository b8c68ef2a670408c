"""OPTIONAL, PERFORMANCE ONLY: fixed chunks of pure work run on dask.distributed (imported
lazily, here and nowhere else in the checker, and only for more than one worker or a scheduler).

Executor(workers, scheduler).map(fn, shared, chunks) returns [fn(shared, c) for c in chunks], in
chunk order, whoever computed them: with one worker and no scheduler exactly that list
comprehension in this process (dask is not imported); otherwise a local cluster of workers - 1
single-threaded worker processes (LocalCluster), or the cluster of a scheduler address, started
in the background, while this process computes chunks from the end of the list until they meet.
A chunk whose worker dies is re-run by dask (or here, when dask gives up), so the list is the
same. The chunks are fixed by the caller, independent of the workers; fn must be pure. The
checker verifies that every chunk answered for all of its items (cover.py)."""

import threading
import time


class Executor:
    def __init__(self, workers: int = 1, scheduler: str | None = None):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers, self.scheduler = workers, scheduler
        self.client = self.cluster = self.error = None
        self.capacity, self.scattered = 2, (None, None)   # scattered: (the shared object, its future)
        self.ready = threading.Event()
        if self.parallel:
            threading.Thread(target=self._start, daemon=True).start()

    @property
    def parallel(self) -> bool:
        return self.workers > 1 or self.scheduler is not None

    def _start(self) -> None:
        try:
            from distributed import Client, LocalCluster  # noqa: PLC0415 (optional, lazy)
            if self.scheduler is not None:
                self.client = Client(self.scheduler, timeout="30s")
            else:
                self.cluster = LocalCluster(n_workers=self.workers - 1, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=50)
                self.client = Client(self.cluster)
            self.client.wait_for_workers(1, timeout=60)
            self.capacity, self.scattered = 2, (None, None)   # scattered: (the shared object, its future) * len(self.client.nthreads())
        except Exception as exc:  # no cluster: this process computes every chunk
            self.error = exc
        finally:
            self.ready.set()

    def map(self, fn, shared, chunks: list, progress=None) -> list:
        """[fn(shared, c) for c in chunks]; progress(chunks done, chunks) after each chunk."""
        n, results = len(chunks), {}
        if not self.parallel or n == 0:
            for i, c in enumerate(chunks):
                results[i] = fn(shared, c)
                if progress is not None:
                    progress(i + 1, n)
            return [results[i] for i in range(n)]
        front, back, running = 0, n - 1, {}
        while len(results) < n:
            if self.ready.is_set() and self.client is not None and front < back:   # the last one is ours
                try:
                    if not _same(self.scattered[0], shared):
                        self.scattered = shared, self.client.scatter(shared, broadcast=True, hash=False)
                    shared_f = self.scattered[1]
                    while len(running) < self.capacity and front < back:
                        running[self.client.submit(fn, shared_f, chunks[front], pure=False)] = front
                        front += 1
                except Exception:  # the cluster is gone: compute the rest here
                    self.client = None
            for f in [f for f in running if f.done()]:
                i = running.pop(f)
                try:
                    results.setdefault(i, f.result())
                except Exception:  # dask gave up on it (KilledWorker...): compute it here
                    results.setdefault(i, fn(shared, chunks[i]))
                if progress is not None:
                    progress(len(results), n)
            if front <= back:                       # this process works from the end
                if back not in results:
                    results[back] = fn(shared, chunks[back])
                    if progress is not None:
                        progress(len(results), n)
                back -= 1
            elif running:
                if self.client is None:             # lost: every outstanding chunk here
                    for f, i in running.items():
                        results.setdefault(i, fn(shared, chunks[i]))
                    running.clear()
                else:
                    time.sleep(0.005)
        return [results[i] for i in range(n)]

    def close(self) -> None:
        if not self.parallel:
            return
        self.ready.wait()
        self.scattered = (None, None)
        for obj in (self.client, self.cluster):
            try:
                if obj is not None:
                    obj.close()
            except Exception:
                pass


def _same(a, b) -> bool:
    """a is b, or tuples of the same objects (the cache holds a, so no id is reused)."""
    return a is b or (type(a) is tuple and type(b) is tuple and len(a) == len(b)
                      and all(x is y for x, y in zip(a, b)))
