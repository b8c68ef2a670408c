"""OPTIONAL, PERFORMANCE ONLY: fixed chunks of pure work run on dask.distributed (imported
lazily, here and nowhere else in the checker, and only for more than one worker or a scheduler;
a worker also limits its BLAS to one thread with threadpoolctl, where installed).

Executor(workers, scheduler).map(fn, shared, chunks) returns [fn(shared, c) for c in chunks], in
chunk order, whoever computed them: with one worker and no scheduler exactly that list
comprehension in this process (dask is not imported); otherwise a local cluster of `workers`
single-threaded worker processes (LocalCluster, forked), or the cluster of a scheduler address,
started in the background; map waits up to START_WAIT for it (computing here meanwhile
starves its start of the GIL), computes chunks from the end of the list only while there is
no cluster, and otherwise only hands out chunks (the map's chunks are broadcast to every worker
once; each task names its chunk by index). A chunk whose worker dies is re-run by dask (or here,
when dask gives up or the cluster is gone), so the list is the same. The chunks are fixed by the caller, independent of the workers; fn must be pure. The
checker verifies that every chunk answered for all of its items (cover.py).

Executor.auto() (the command line's default: as many workers as this process may use cores)
starts its local cluster only at the first map of at least MIN_CHUNKS chunks; smaller maps run
here, so a small job never imports dask."""

import importlib.util
import multiprocessing
import os
import pickle
import threading

START_WAIT = 60.0  # seconds map waits for the cluster to start before computing here
MIN_CHUNKS = 4     # Executor.auto(): maps of fewer chunks run in this process
# a local cluster's workers do not sample their stacks every 10 ms for dask's profiler (no
# dashboard here; the bicycle's check on 2 workers: 13.3 -> 13.1 s, 3 interleaved runs)
_QUIET = {"distributed.worker.profile.enabled": False}


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS reports it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class Executor:
    def __init__(self, workers: int = 1, scheduler: str | None = None, lazy: bool = False):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers, self.scheduler, self.lazy = workers, scheduler, lazy
        self.client = self.cluster = self.error = None
        self.capacity, self.scattered = 2, (None, None)   # scattered: (the shared object, its future)
        self.computed = {"here": 0, "cluster": 0}           # chunks computed by this process, by the cluster
        self.ready, self.starting = threading.Event(), False
        if not self.parallel:
            self.ready.set()
        elif not lazy:
            self._begin()

    @classmethod
    def of(cls, workers: int | None, scheduler: str | None = None) -> "Executor":
        """The executor of the options: workers=None is the command line's default, auto()
        (with a scheduler: that scheduler's cluster alone)."""
        if workers is not None:
            return cls(workers, scheduler)
        return cls.auto() if scheduler is None else cls(1, scheduler)

    @classmethod
    def auto(cls) -> "Executor":
        """machine_cores() workers, the cluster started by the first map of MIN_CHUNKS chunks;
        this process alone where distributed is not installed (the checker's own install)."""
        try:
            found = importlib.util.find_spec("distributed") is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            return cls(1)
        return cls(machine_cores(), None, lazy=True)

    def _begin(self) -> None:
        if not self.starting:
            self.starting = True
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
                import dask  # noqa: PLC0415
                # the first workers are forked (they start in 0.2 s, not 1-4 s); the setting is
                # scoped to this start: set globally, it made every later cluster of the process
                # fork its workers (and a nanny's restart of a dead worker) from a process with
                # other clusters' threads running, where a child can inherit a held lock
                method = "fork" if "fork" in multiprocessing.get_all_start_methods() else \
                    dask.config.get("distributed.worker.multiprocessing-method")
                with dask.config.set({"distributed.worker.multiprocessing-method": method, **_QUIET}):
                    # no dashboard, and the scheduler's HTTP routes on a free port: on its default,
                    # 8787, a second cluster of the machine (another run's) printed dask's warning
                    self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                dashboard_address=None, silence_logs=50,
                                                scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"})
                self.client = Client(self.cluster)
            self.client.wait_for_workers(1, timeout=60)
            self.capacity = 2 * len(self.client.nthreads())
        except Exception as exc:  # no cluster: this process computes every chunk
            self.error = exc
        finally:
            self.ready.set()

    def _alone(self, n: int) -> bool:
        return not self.parallel or n == 0 or (self.lazy and not self.starting and n < MIN_CHUNKS)

    def map_async(self, fn, shared, chunks: list, progress=None) -> "Pending":
        """map(...) begun now: on a cluster, in a background thread of this process, which
        meanwhile does other work (the checker: the SOS claims, and the remainder claims' tasks,
        while the cluster checks the leaves); in this process alone, at result(), so the work is done in the order
        of a plain map. Pending.result() is map's list; Pending.stop() gives the map up."""
        return Pending(self, fn, shared, chunks, progress, not self._alone(len(chunks)))

    def map(self, fn, shared, chunks: list, progress=None, stop=None, handed=None) -> list | None:
        """[fn(shared, c) for c in chunks]; progress(chunks done, chunks) after each chunk. With
        stop (a threading.Event) set, the map ends early and returns None (no chunk is handed out
        after it). handed (an Event), if given, is set once the first chunks are on the cluster
        (or this process computes them)."""
        n, results = len(chunks), {}
        handed_out = handed.set if handed is not None else (lambda: None)
        if self._alone(n):
            handed_out()
            for i, c in enumerate(chunks):
                results[i] = fn(shared, c)
                if progress is not None:
                    progress(i + 1, n)
            return [results[i] for i in range(n)]
        # the cluster's start (a background thread) needs the GIL: computing chunks here
        # meanwhile starved it (a local cluster was ready after 33 s instead of 0.1 s), so wait
        self._begin()
        self.ready.wait(START_WAIT)
        run = _Run(self, fn, shared, chunks)
        while len(run.results) < n:
            if stop is not None and stop.is_set():
                with run.lock:
                    run.front, running = run.back + 1, list(run.running)   # nothing more is submitted
                try:
                    if running and self.client is not None:
                        self.client.cancel(running)
                except Exception:
                    pass
                return None
            run.start_cluster()
            with run.lock:   # this process computes only until the cluster runs (and what it gave up)
                alone = not run.started or self.client is None
                take = run.back if alone and run.front <= run.back else None
                if take is not None:
                    run.back -= 1
                redo, run.failed = run.failed, []
            handed_out()
            for i in redo + ([] if take is None else [take]):   # chunks dask gave up on, then ours
                r = self._here(fn, shared, chunks[i])
                with run.lock:
                    run.results.setdefault(i, r)
            if take is None and not redo:
                run.wake.wait(0.05)
                run.wake.clear()
                if self.client is None:         # the cluster is gone: what it still had, here
                    with run.lock:
                        run.failed += [i for i in run.running.values() if i not in run.results]
                        run.running.clear()
            if progress is not None:
                progress(len(run.results), n)
        return [run.results[i] for i in range(n)]

    def calls(self, fn, shared, items: list) -> "Calls":
        """fn(shared, item) for each item, as one task each on the cluster, all submitted now
        (their arguments sent with them, nothing broadcast: a broadcast while a worker dies can
        wait forever), while other maps run there; Calls.result(i) is the i-th answer. In this
        process when there is no cluster (computed at result(i)), or when dask gives a task up
        (its workers died) or the cluster is gone. The same answers either way (fn pure)."""
        futures = None
        if not self._alone(len(items)):
            self._begin()
            self.ready.wait(START_WAIT)
            client = self.client
            if client is not None:
                try:
                    futures = [client.submit(fn, shared, item, pure=False) for item in items]
                except Exception:
                    futures = None
        return Calls(self, fn, shared, items, futures)

    def threads(self) -> int:
        """The cluster's worker threads (waiting up to START_WAIT for its start); 1 without a
        cluster: this process alone, or an Executor.auto() one that no map has started yet."""
        if not self.parallel or (self.lazy and not self.starting):
            return 1
        self.ready.wait(START_WAIT)
        return max(1, self.capacity // 2) if self.client is not None else 1

    def start(self) -> None:
        """Start the cluster now (an Executor.auto() one too: the caller knows that a map of at
        least MIN_CHUNKS chunks follows)."""
        if self.parallel:
            self._begin()

    def _here(self, fn, shared, chunk):
        self.computed["here"] += 1
        return fn(shared, chunk)

    def close(self) -> None:
        if not self.parallel or not self.starting:
            return
        self.ready.wait()
        self.scattered = (None, None)
        for obj in (self.client, self.cluster):
            try:
                if obj is not None:
                    obj.close()
            except Exception:
                pass


class Calls:
    """The tasks of Executor.calls."""

    def __init__(self, ex: Executor, fn, shared, items: list, futures: list | None):
        self.ex, self.fn, self.shared, self.items, self.futures = ex, fn, shared, items, futures

    def result(self, i: int):
        if self.futures is not None:
            try:
                out = self.futures[i].result()
                self.ex.computed["cluster"] += 1
                return out
            except Exception:
                pass
        return self.ex._here(self.fn, self.shared, self.items[i])

    def cancel(self) -> None:
        """Give up the tasks not yet answered (their answers are not wanted)."""
        try:
            if self.futures is not None and self.ex.client is not None:
                self.ex.client.cancel([f for f in self.futures if not f.done()])
        except Exception:
            pass


class Pending:
    """A map begun by Executor.map_async."""

    def __init__(self, ex: Executor, fn, shared, chunks: list, progress, background: bool):
        self.call = lambda stop=None, handed=None: ex.map(fn, shared, chunks, progress, stop, handed)
        self.flag, self.handed, self.out, self.thread = threading.Event(), threading.Event(), None, None
        if background:
            self.thread = threading.Thread(target=self._run, daemon=True)
            self.thread.start()
            # the cluster's start and the hand-out need this process's GIL: work done here
            # meanwhile starved them (the bicycle's first leaves began 4.7 s after the start
            # instead of 1.7 s), so wait
            self.handed.wait(START_WAIT + 30)

    def _run(self) -> None:
        try:
            self.out = (True, self.call(self.flag, self.handed))
        except BaseException as exc:  # re-raised by result(), in the caller's thread
            self.out = (False, exc)
        finally:
            self.handed.set()

    def result(self) -> list:
        if self.thread is None:
            return self.call()
        self.thread.join()
        ok, value = self.out
        if not ok:
            raise value
        return value

    def stop(self) -> None:
        """Give the map up (its result is not wanted): no further chunk is handed out."""
        self.flag.set()
        if self.thread is not None:
            self.thread.join()


class _Run:
    """One map on the cluster: chunks [0, front) went to the cluster (a finished chunk's callback
    submits the next, so the workers never wait for this process), [back + 1, n) were taken
    here; failed: chunks whose futures raised (computed here)."""

    def __init__(self, ex: Executor, fn, shared, chunks: list):
        self.ex, self.fn, self.shared, self.chunks = ex, fn, shared, chunks
        self.front, self.back, self.results, self.running, self.failed = 0, len(chunks) - 1, {}, {}, []
        self.lock, self.wake, self.started = threading.Lock(), threading.Event(), False
        self.sent = None   # the chunks on the workers (one broadcast _Sealed), once the cluster runs
        self.shared_future = None   # shared on the workers (its own: another map may scatter another)

    def start_cluster(self) -> None:
        ex = self.ex
        if self.started or not ex.ready.is_set() or ex.client is None:
            return
        self.started = True
        try:
            if not _same(ex.scattered[0], self.shared):
                ex.scattered = self.shared, ex.client.scatter(self.shared, broadcast=True, hash=False)
            self.shared_future = ex.scattered[1]
            # the chunks go to every worker once (not through the scheduler with each task),
            # each pickled here on its own: a worker unpickles only the chunks it computes (dask's
            # own serialization of the chunks as one object took 1 s of the bicycle's check)
            self.sent = ex.client.scatter(_Sealed([pickle.dumps(c, protocol=5) for c in self.chunks]),
                                          broadcast=True, hash=False)
            self.submit()
        except Exception:  # the cluster is gone: this process computes the rest
            ex.client = None

    def submit(self) -> None:
        with self.lock:
            while len(self.running) < self.ex.capacity and self.front <= self.back:
                f = self.ex.client.submit(_call, self.fn, self.shared_future, self.sent, self.front, pure=False)
                self.running[f] = self.front
                self.front += 1
                f.add_done_callback(self.done)

    def done(self, f) -> None:
        try:
            r, ok = f.result(), True
        except Exception:  # dask gave up on it (KilledWorker, ...) or the cluster closed
            r, ok = None, False
        with self.lock:
            i = self.running.pop(f, None)
            if i is not None and ok:
                self.results.setdefault(i, r)
                self.ex.computed["cluster"] += 1
            elif i is not None:
                self.failed.append(i)
        try:
            if self.ex.client is not None:
                self.submit()
        except Exception:
            self.ex.client = None
        self.wake.set()


class _Sealed:
    """The pickled chunks as one object for dask: dask walks every list and tuple of a task's
    arguments looking for futures (chesi_4d's check: 10 s of this process's time on 46,757
    leaves), and the scheduler unpickled every task's chunk on its way to a worker."""

    def __init__(self, value):
        self.value = value


def _call(fn, shared, sealed: _Sealed, i: int):
    _one_blas_thread()
    return fn(shared, pickle.loads(sealed.value[i]))


_BLAS_LIMITED = [None]   # the process whose BLAS pools are limited to one thread


def _one_blas_thread() -> None:
    """A worker's BLAS (OpenBLAS: numpy's matrix products) computes in its own thread only, once
    per process. A forked worker inherits the pool of the process that forked it (one thread per
    core; OMP_NUM_THREADS set after numpy's import changes nothing), and two such workers on
    two cores spin for each other: the bicycle's two halves of a cover took 1.15-1.51 s each,
    the whole 1.63-1.72 s in one worker; with one BLAS thread 0.89-0.96 s."""
    if _BLAS_LIMITED[0] == os.getpid():
        return
    _BLAS_LIMITED[0] = os.getpid()
    try:
        from threadpoolctl import threadpool_limits  # noqa: PLC0415 (optional, lazy)
        threadpool_limits(1)
    except Exception:   # no threadpoolctl: the same results, more slowly
        pass


def _same(a, b) -> bool:
    """a is b, or tuples of the same objects (the cache holds a, so no id is reused)."""
    return a is b or (type(a) is tuple and type(b) is tuple and len(a) == len(b)
                      and all(x is y for x, y in zip(a, b)))
