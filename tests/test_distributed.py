"""Scale-out on dask.distributed (certsym/checker/distributed.py, certsym/executor.py): the
checker's verdict and reasons and the generator's covers are byte for byte the ones of one
process, on a 2-worker LocalCluster and when a worker dies in the middle of the run."""

import copy
import dataclasses
import json
import os
from fractions import Fraction
from pathlib import Path

import dask
import numpy as np
import pytest
from distributed import Client, LocalCluster

import certsym
from certsym import cli, executor
from certsym.checker import check_certificate
from certsym.checker.distributed import Executor
from certsym.errors import CertsymError
from certsym.phase2 import cover as C
from certsym.phase2.network_bounds import weight_box
from certsym.phase2.section import leaf_tests_for

ROOT = Path(__file__).resolve().parents[1]
CERT = ROOT / "certificates" / "dubins_car.json"       # 4985 leaves: 5 chunks of the checker
SYSTEM = ROOT / "examples" / "benchmarks" / "dubins_car.toml"


def _dump(x) -> bytes:
    return json.dumps(x, sort_keys=True).encode()


@pytest.fixture(scope="module")
def cert():
    return json.loads(CERT.read_text())


@pytest.fixture(scope="module")
def tampered(cert):
    """Two leaves of the first cover relabelled: a REJECT with reasons."""
    bad = copy.deepcopy(cert)
    nodes = bad["weights"]["boxes"][0]["cover"]["nodes"]
    cond = [k for k, node in enumerate(nodes) if node == ["l", "cond"]]
    for k in (cond[0], cond[-1]):
        nodes[k] = ["l", "B>0"]
    return bad


@pytest.fixture
def cluster():
    """An in-process cluster, closed after each test (later tests fork worker processes from
    this process, better without another cluster's threads running in it)."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as c:
        yield c


def _nodes(cover: tuple) -> bytes:
    return cover[0]


def _cover_parts(cert, name: str) -> tuple:
    """(bnn, leaf tests, the first weight box, the cover's root) of the benchmark `name`."""
    system, bnn = certsym.load_system(ROOT / "examples" / "benchmarks" / f"{name}.toml")
    tests = leaf_tests_for(cert, system, cert["weights"]["target"])
    box = cert["weights"]["boxes"][0]
    W = weight_box(bnn, lo_vec=[Fraction(v) for v in box["lo"]], hi_vec=[Fraction(v) for v in box["hi"]])
    return bnn, tests, W, C.cover_root(system)


def _cover(cert, name: str, max_boxes: int = 200_000):
    bnn, tests, W, root = _cover_parts(cert, name)
    c = C.build_cover(tests, bnn, W, root, max_boxes)
    if not c.complete:
        return c.leaves, c.open_boxes.tobytes()
    return _dump(C.encode_cover(c, cert["weights"]["target"])), np.asarray(c.level_points).tobytes()


def test_check_on_two_workers_equals_one_process(cert, tampered, cluster):
    ex = Executor(scheduler=cluster.scheduler_address)
    ex.ready.wait()          # connected: every chunk goes to the cluster
    try:
        for doc in (cert, tampered):
            one = check_certificate(doc, str(SYSTEM))
            two = check_certificate(doc, str(SYSTEM), executor=ex)
            assert _dump(two) == _dump(one)
        assert one["verdict"] == "REJECT" and sum("fails" in r for r in one["reasons"]) == 2, one["reasons"]
        assert ex.error is None and ex.computed["here"] == 0 and ex.computed["cluster"] > 0, ex.computed
    finally:
        ex.close()


def _mixed(cert):
    """Reasons from several claim kinds at once: a remainder claim that fails (models.py) with
    a cover that fails, and with a weights section that is malformed."""
    bad = copy.deepcopy(cert)
    bad["barrier"]["dynamics_models"][0]["f0_remainder"] = ["0", "0"]
    nodes = bad["weights"]["boxes"][0]["cover"]["nodes"]
    nodes[next(k for k, node in enumerate(nodes) if node == ["l", "cond"])] = ["l", "B<0"]
    worse = copy.deepcopy(bad)
    worse["weights"]["mass_lower_bound"] = "-1"
    return bad, worse


def test_claims_checked_beside_the_cluster_give_the_reasons_of_one_process(cert, cluster):
    """On a cluster the cover's leaves start before the remainder and SOS claims are checked
    here (verdict.WeightsCheck): the reasons, their order and the other fields are still those
    of one process, with and without a malformed weights section."""
    ex = Executor(scheduler=cluster.scheduler_address)
    ex.ready.wait()
    try:
        for doc in _mixed(cert):
            one = check_certificate(doc, str(SYSTEM))
            two = check_certificate(doc, str(SYSTEM), executor=ex)
            assert _dump(two) == _dump(one)
            assert one["verdict"] == "REJECT" and "dynamics_models[0]" in one["reasons"][0], one["reasons"]
            assert len(one["reasons"]) == 2 and ("fails" in one["reasons"][1] or "< 0" in one["reasons"][1])
    finally:
        ex.close()


def test_remainder_claims_on_the_cluster_spend_the_same_work_and_stop_at_the_same_limit(cert, cluster, monkeypatch):
    """The remainder claims' bisections run on the cluster all at once (models.remainder_task,
    each from no work spent, charged in order afterwards): with the models budget lowered so
    that the first claim, or only the second, passes it, the cluster and one process give the
    same reason (the limit, with the same claim named), and with the budget as it is the same
    verdict and the same work spent."""
    from certsym.checker import limits, models, problem
    P = problem.build(cert)
    P = dataclasses.replace(P, models=P.models * 2)   # dubins_car's one claim with a bisection, twice
    here, there = limits.Work(), limits.Work()
    ex = Executor(scheduler=cluster.scheduler_address)
    ex.ready.wait()
    try:
        assert models.check_models(P, here) == models.check_models(P, there, ex) == []
        assert here.used == there.used and here.used["models"] > 0
        done = ex.computed["cluster"]
        assert done == 2 and ex.computed["here"] == 0, ex.computed
        spent = []      # the work of the first k models' claims, k = 1, 2, ...
        for k in range(1, len(P.models) + 1):
            w = limits.Work()
            models.check_models(dataclasses.replace(P, models=P.models[:k]), w)
            spent.append(w.used["models"])
        first = next(v for v in spent if v > 0)
        assert first < here.used["models"]          # a second claim needs bisection too
        unit, said = limits.BUDGETS["models"][1], []
        for budget in (first / 2, (first + here.used["models"]) / 2):
            monkeypatch.setitem(limits.BUDGETS, "models", (budget, unit))
            outcomes = []
            for executor in (None, ex):
                try:
                    models.check_models(P, limits.Work(), executor)
                    outcomes.append(None)
                except limits.Malformed as exc:
                    outcomes.append(str(exc))
            assert outcomes[0] is not None and outcomes[0] == outcomes[1], outcomes
            assert "over the checker's limit" in outcomes[0]
            said.append(outcomes[0])
        assert said[0].split(":")[0] != said[1].split(":")[0], said     # the first claim, then a later one
        assert ex.computed["cluster"] > done
    finally:
        ex.close()


def test_a_claim_that_stops_the_check_stops_the_cluster_s_leaves(cert, cluster, monkeypatch):
    """A remainder claim over the checker's budget (Malformed) while the cluster checks the
    leaves: the same verdict as in one process (the weights are never reported), and the map
    begun for the leaves is given up."""
    from certsym.checker import verdict
    from certsym.checker.values import Malformed

    def over_budget(P, work, executor=None, begun=None):
        raise Malformed("dynamics_models[0]: over the checker's limit")
    monkeypatch.setattr(verdict, "check_models", over_budget)
    stopped = []
    real_stop = verdict.WeightsCheck.stop
    monkeypatch.setattr(verdict.WeightsCheck, "stop", lambda self: stopped.append(1) or real_stop(self))
    ex = Executor(scheduler=cluster.scheduler_address)
    ex.ready.wait()
    try:
        one = check_certificate(cert, str(SYSTEM))
        two = check_certificate(cert, str(SYSTEM), executor=ex)
    finally:
        ex.close()
    assert _dump(two) == _dump(one)
    assert one["reasons"] == ["dynamics_models[0]: over the checker's limit"] and one["box_radius"] is None
    assert stopped == [1]


def _nap(shared, chunk):
    import time
    time.sleep(shared)
    return chunk


def test_a_map_begun_early_is_the_map_and_stops_when_given_up(cluster):
    """Executor.map_async: the result of map on a cluster; given up (stop), it hands out no
    further chunk; in one process it computes at result(), not before."""
    ex = Executor(scheduler=cluster.scheduler_address)
    ex.ready.wait()
    try:
        big = list(range(40))
        assert ex.map_async(_square, 3, big).result() == [3 * c * c for c in big]
        before = dict(ex.computed)
        ex.map_async(_nap, 0.05, list(range(400))).stop()
        done = ex.computed["here"] + ex.computed["cluster"] - before["here"] - before["cluster"]
        assert done < 400, done
    finally:
        ex.close()
    alone, calls = Executor(1), []
    pending = alone.map_async(lambda s, c: calls.append(c) or c, None, [1, 2])
    assert calls == [] and pending.result() == [1, 2] and calls == [1, 2]


def test_cover_on_two_workers_equals_one_process(cert, cluster, monkeypatch):
    """The generator's cover handed out as groups of at most 8 subtrees from the first level of
    64 boxes, in a chunk per worker, on the cluster: the same nodes and level points as in one process with the same
    grouping, and the same nodes as without groups (each box's subtree depends on it alone)."""
    whole = _cover(cert, "dubins_car")
    monkeypatch.setattr(C, "GROUP_BOXES", 8)
    monkeypatch.setattr(C, "SPREAD_BOXES", 64)
    one, cut_one = _cover(cert, "dubins_car"), _cover(cert, "dubins_car", 1200)
    with executor.using(scheduler=cluster.scheduler_address) as ex:
        calls = []
        real = ex.map
        monkeypatch.setattr(ex, "map", lambda *a, **k: calls.append(len(a[2])) or real(*a, **k))
        two, cut_two = _cover(cert, "dubins_car"), _cover(cert, "dubins_car", 1200)
    assert calls and max(calls) == 2, calls          # subtrees handed out, one chunk of groups per worker
    assert two == one
    assert isinstance(cut_one[0], int) and cut_two == cut_one   # cut by the budget: the same open boxes
    assert _nodes(two) == _nodes(whole)


def test_groups_grown_as_one_batch_equal_each_group_grown_alone(cert):
    """cover._grow_groups (the levels of several groups classified together) gives every group
    exactly what it gives that group alone: subtrees, leaves, boxes tested, open boxes in order,
    depths, max_depth stops and level points, with budgets that complete a group, cut it, or
    stop it before its first level, and with a max_depth that stops every group; and a group
    stops where breadth first must: within its budget, with the next level over it, or at the
    first level a box would pass max_depth."""
    bnn, tests, W, root = _cover_parts(cert, "dubins_car")
    rlo, rhi = np.array([a for a, _ in root]), np.array([b for _, b in root])
    w0 = rhi - rlo
    first = C._grow(tests, bnn, W, rlo[None], rhi[None], np.zeros(1, np.int64), w0, 10**6, 40, 256)
    lo, hi, dep = first.open_lo, first.open_hi, first.open_depth
    groups = [np.arange(k, len(lo), 5) for k in range(5)]
    full = [C._grow(tests, bnn, W, lo[k], hi[k], dep[k], w0, 10**6, 40, None).tested for k in groups]
    cut = [10**6, full[1] // 2, 0, full[3] - 1, full[4] // 3]
    seen = set()
    for budgets, max_depth in (([10**6] * 5, 40), (cut, 40), ([10**6] * 5, int(dep.max()) + 3)):
        alone = [C._grow(tests, bnn, W, lo[k], hi[k], dep[k], w0, b, max_depth, None) for k, b in zip(groups, budgets)]
        batch = C._grow_groups(tests, bnn, W, [(lo[k], hi[k], dep[k], b) for k, b in zip(groups, budgets)], w0, max_depth)
        for a, b in zip(alone, batch, strict=True):
            assert (a.trees, a.leaves, a.tested, a.too_deep) == (b.trees, b.leaves, b.tested, b.too_deep)
            for f in ("open_lo", "open_hi", "open_depth"):
                assert np.array_equal(getattr(a, f), getattr(b, f)), f
            assert len(a.level_points) == len(b.level_points)
            assert all(np.array_equal(p, q) for p, q in zip(a.level_points, b.level_points))
            seen.add((len(a.open_lo) > 0, a.too_deep))
        for a, b in zip(alone, budgets):
            assert a.tested <= b
            if len(a.open_lo) and not a.too_deep:          # cut: the open level does not fit
                assert a.tested + len(a.open_lo) > b
            if a.too_deep:                                 # stopped at the first level too deep
                assert (a.open_depth + 1 > max_depth).any() and (a.open_depth <= max_depth).all()
    assert seen >= {(False, False), (True, False), (True, True)}, seen    # complete, cut, too deep


def test_union_search_on_two_workers_equals_one_process(cluster, monkeypatch):
    """The weight-space union (slabs verified BATCH at a time through the executor, each cover
    built whole in the process that runs it): the same slabs tested, with the same verdicts
    and covers, and the same section on the cluster as in one process."""
    from certsym.phase2 import unions
    from certsym.phase2.section import extend_weights
    name = "pendulum_all"
    doc = json.loads((ROOT / "certificates" / f"{name}.json").read_text())
    system, bnn = certsym.load_system(ROOT / "examples" / "benchmarks" / f"{name}.toml")
    first = {**doc["weights"], "boxes": doc["weights"]["boxes"][:1]}

    def union(ex):
        seen, real = [], ex.map

        def record(fn, shared, chunks, progress=None):
            out = real(fn, shared, chunks, progress)
            if fn is unions.verify_chunk:
                seen.extend((c, None if r is None else _dump(C.encode_cover(r, "state-wise"))) for c, r in zip(chunks, out))
            return out
        monkeypatch.setattr(ex, "map", record)
        section, _ = extend_weights(doc, first, {}, system, bnn, "union", log=lambda *a: None, max_tests=10)
        return _dump(section), seen

    one = union(executor.current())
    with executor.using(scheduler=cluster.scheduler_address) as ex:
        ex.ready.wait()
        two = union(ex)
        assert ex.computed["cluster"] > 0, ex.computed
    assert len(one[1]) == 10 and two == one


KILL_RUN = r"""
import json, os, sys
from pathlib import Path
from distributed import Client, LocalCluster
from distributed.diagnostics.plugin import WorkerPlugin
from certsym.checker import check_certificate
from certsym.checker.distributed import Executor


class KillOnce(WorkerPlugin):
    # the first task to start executing on any worker kills its process (once: the flag file,
    # created atomically, so of two workers starting tasks at once only one dies)
    def __init__(self, flag):
        self.flag = flag

    def transition(self, key, start, finish, **kwargs):
        if finish != "executing":
            return
        try:
            os.close(os.open(self.flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
        os._exit(1)


if __name__ == "__main__":
    cert, system, flag, out = sys.argv[1:]
    doc = json.loads(Path(cert).read_text())
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=50) as c, Client(c) as client:
        client.register_plugin(KillOnce(flag))
        ex = Executor(scheduler=c.scheduler_address)
        ex.ready.wait()      # connected, so the chunks go to the workers and one of them dies
        try:
            verdict = check_certificate(doc, system, executor=ex)
        finally:
            ex.close()
    Path(out).write_text(json.dumps({"verdict": verdict, "error": repr(ex.error)}))
"""


def test_a_worker_killed_mid_run_changes_nothing(tampered, tmp_path):
    """In a fresh process (as the command line runs; a worker forked or restarted from pytest's
    process, which runs this module's in-process cluster, could inherit a held lock): a worker
    dies at its first task, its chunk is re-run, and the verdict and reasons are those of one
    process. The child is killed if it hangs (a failure, not a verdict)."""
    import signal
    import subprocess
    import sys
    one = check_certificate(tampered, str(SYSTEM))
    (tmp_path / "run.py").write_text(KILL_RUN)
    (tmp_path / "cert.json").write_text(json.dumps(tampered))
    flag, out = tmp_path / "killed", tmp_path / "out.json"
    child = subprocess.Popen([sys.executable, str(tmp_path / "run.py"), str(tmp_path / "cert.json"), str(SYSTEM),
                              str(flag), str(out)], start_new_session=True, cwd=tmp_path)
    try:
        child.wait(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
        pytest.fail("the run with a killed worker hung (600 s)")
    assert child.returncode == 0
    assert flag.exists(), "no worker was killed"
    two = json.loads(out.read_text())["verdict"]
    assert _dump(two) == _dump(one)


def test_bad_worker_counts_are_refused():
    with pytest.raises(CertsymError, match="workers"):
        with executor.using(0):
            pass
    assert cli.main(["check", str(CERT), "--workers", "0"]) == 2


def _square(shared, chunk):
    return shared * chunk * chunk


def test_the_default_executor_starts_its_cluster_only_for_several_chunks(monkeypatch):
    """Executor.auto() (the command line's default, the machine's cores): maps of fewer than
    MIN_CHUNKS chunks run here without a cluster; a larger one starts it, and the answers are
    those of one process either way."""
    from certsym.checker import distributed as D
    monkeypatch.setattr(D, "machine_cores", lambda: 2)
    ex = Executor.auto()
    try:
        assert ex.parallel and ex.lazy and not ex.starting
        small = list(range(D.MIN_CHUNKS - 1))
        assert ex.map(_square, 3, small) == [3 * c * c for c in small]
        assert not ex.starting and ex.client is None and ex.computed == {"here": 0, "cluster": 0}
        big = list(range(3 * D.MIN_CHUNKS))
        assert ex.map(_square, 3, big) == [3 * c * c for c in big]
        assert ex.starting and ex.ready.is_set()
        assert ex.computed["here"] + ex.computed["cluster"] == len(big)
    finally:
        ex.close()
    assert D.machine_cores() >= 1


def test_the_command_line_default_is_the_machine_s_cores(monkeypatch):
    """Without --workers, `check` runs on Executor.auto() (the machine's cores, started only for
    several chunks); `generate` and `weights` pass workers=None (executor.using: the same)."""
    p = cli.build_parser()
    for argv in (["check", str(CERT)], ["generate", str(SYSTEM)], ["weights", str(CERT)]):
        assert p.parse_args(argv).workers is None
    assert p.parse_args(["check", str(CERT), "--workers", "1"]).workers == 1
    made = []
    monkeypatch.setattr(Executor, "auto", classmethod(lambda cls: made.append(1) or cls(1)))
    assert cli.main(["check", str(CERT)]) == 0
    assert made == [1]
    with executor.using(None) as ex:
        assert made == [1, 1] and ex.workers == 1


def test_a_local_cluster_leaves_dask_s_start_method_as_it_was():
    """The local cluster forks its first workers under a scoped setting (their BLAS limited to
    one thread each): afterwards dask's start method is what it was (set globally, every later
    cluster of the process forked its workers, and its nannies' restarts, from a process running
    other clusters' threads)."""
    before = dask.config.get("distributed.worker.multiprocessing-method")
    ex = Executor(2)
    try:
        assert ex.ready.wait(120) and ex.error is None, ex.error
        assert ex.map(_square, 2, [1, 2, 3, 4]) == [2, 8, 18, 32]
        # and its workers' BLAS computes in one thread each (forked, they inherit one per core)
        assert set(ex.map(_blas_threads, None, [1, 2, 3, 4])) == {1}
    finally:
        ex.close()
    assert dask.config.get("distributed.worker.multiprocessing-method") == before


def _blas_threads(shared, chunk):
    from threadpoolctl import threadpool_info
    return max(d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas")


def test_prefetched_first_levels_give_the_tree_of_breadth_first(cert, monkeypatch):
    """The cover's first levels classified beforehand in one call (cover._Prefetched): every
    box of those levels is found (the same split floats) and gets the code LeafTests.classify
    gives it; the cover is the one grown without prefetching, complete or cut by a budget or a
    max_depth inside the prefetched levels."""
    bnn, tests, W, root = _cover_parts(cert, "dubins_car")
    rlo, rhi = np.array([a for a, _ in root]), np.array([b for _, b in root])
    pre = C._Prefetched(tests, bnn, W, rlo, rhi, rhi - rlo, 8, 10**6)
    assert len(pre.known) == 255
    seen, asked = [], []
    real = tests.classify
    monkeypatch.setattr(tests, "classify", lambda b, w, lo, hi: asked.append(len(lo)) or real(b, w, lo, hi))
    g = C._grow(pre, bnn, W, rlo[None], rhi[None], np.zeros(1, np.int64), rhi - rlo, 10**6, 40, 64)
    assert asked == [] and g.tested > 0              # the levels to 64 boxes: all prefetched
    lo = np.vstack([g.open_lo, rlo[None]])
    hi = np.vstack([g.open_hi, rhi[None]])
    assert np.array_equal(pre.classify(bnn, W, lo, hi), real(bnn, W, lo, hi))
    monkeypatch.setattr(tests, "classify", real)
    for max_boxes, max_depth in ((200_000, 40), (40, 40), (1200, 40), (200_000, 3)):
        with_pre = C.build_cover(tests, bnn, W, root, max_boxes, max_depth)
        monkeypatch.setattr(C, "PREFETCH_LEVELS", 0)
        without = C.build_cover(tests, bnn, W, root, max_boxes, max_depth)
        monkeypatch.undo()
        assert (with_pre.nodes, with_pre.leaves, with_pre.complete) == (without.nodes, without.leaves, without.complete)
        if not without.complete:
            assert np.array_equal(with_pre.open_boxes, without.open_boxes)
        seen.append(without.complete)
    assert True in seen and False in seen


def test_a_local_cluster_beside_another_prints_no_port_warning():
    """With dask's default HTTP port (8787) taken (here by a socket; in use, by another run's
    cluster), a local cluster starts with no warning: the scheduler's routes take a free port."""
    import socket
    import warnings
    held = socket.socket()
    try:
        held.bind(("127.0.0.1", 8787))
        held.listen(1)
    except OSError:          # taken already: the case under test all the same
        pass
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            ex = Executor(2)
            try:
                assert ex.ready.wait(120) and ex.error is None, ex.error
                assert ex.map(_square, 2, [1, 2, 3, 4]) == [2, 8, 18, 32]
            finally:
                ex.close()
        assert not [w for w in seen if "already in use" in str(w.message)], [str(w.message) for w in seen]
    finally:
        held.close()
