"""The ray executor on a real multi-node Ray cluster, started on this machine and kept on loopback.

Ray's own multi-node test harness (``ray.cluster_utils.Cluster``) runs a head and a second node as separate
raylets, each with its own object store and worker pool, as on two machines; only the file system is shared,
which is why the tests check *who* wrote each file (the driver) rather than only that the files are there.
Contracts checked:

* a sweep through ``run_sweep(..., executor="ray", address=...)`` runs its tasks on both nodes and every shard
  and manifest lands in the driver's folder, written by the driver, with the tables a serial sweep makes;
* removing a node while it trains a run costs nothing: Ray retries the lost task, and every run is finished,
  written and reported exactly once, with nothing left over in the folder.

A machine where Ray cannot start fails these tests (setup error naming the cause); they never skip.
"""

from __future__ import annotations

import ipaddress
import os
import threading
import time

import pandas as pd
import psutil
import pytest

from otta_lib.experiments import storage
from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import execute

# Small nodes: one CPU each (so two runs in flight must use both nodes) and a small object store (a smoke
# shard is a few kB), to keep the test light on a CI machine.
NODE_ARGS = {"num_cpus": 1, "object_store_memory": 100 * 2**20}
SEEDS = [0, 1, 2, 3]
# A hung sweep (a task neither retried nor failed) is a failure, not a stuck CI job. Generous, because it is a hang
# guard and not a speed check: on a slow 2-core machine beside a sweep the node-removal sweep ran past 150 s serially
# and took 372 s beside another xdist worker.
SWEEP_TIMEOUT_S = 480
POLL_S = 0.05  # a smoke run trains for a second or more, so polling this often never misses one
TASK_TITLE = f"ray::{execute.__name__}"  # what Ray titles a worker process while it runs the sweep's task


def _is_loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip.split("%")[0])
    mapped = getattr(address, "ipv4_mapped", None)  # the raylet and GCS listen on ::ffff:127.0.0.1
    return (mapped or address).is_loopback


def _listening_addresses() -> dict[str, list[str]]:
    """Every listening TCP address of the processes this test process started (Ray's nodes and workers)."""
    found = {}
    for process in psutil.Process().children(recursive=True):
        try:
            listening = [f"{c.laddr.ip}:{c.laddr.port}" for c in process.net_connections(kind="inet")
                         if c.status == psutil.CONN_LISTEN]
            name = process.name()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if listening:
            found[f"{name} (pid {process.pid})"] = listening
    return found


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _raylet_pid(node) -> int:
    from ray._private import ray_constants

    return node.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0].process.pid


def _executing(node) -> list[int]:
    """Pids of the node's workers executing a sweep task right now.

    Ray titles a worker process ``ray::<function>`` while it runs a task (``ray::IDLE`` otherwise) and its
    workers are children of their node's raylet: so this sees which node trains a run, from outside Ray (this
    Ray has no dashboard, so no state API to ask).
    """
    try:
        workers = psutil.Process(_raylet_pid(node)).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    pids = []
    for worker in workers:
        try:
            if worker.name() == TASK_TITLE or " ".join(worker.cmdline()).startswith(TASK_TITLE):
                pids.append(worker.pid)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return pids


#: Ray starts its workers at nice 15. Beside the suite's other pytest-xdist worker (nice 0) they get about 3% of
#: a core, and the test that waits on them holds its own worker idle (the Ray tests took 1,200 s of a 2,400 s
#: suite that way); a sweep's results do not depend on it.
WORKER_NICENESS = "0"


@pytest.fixture(scope="module")
def cluster():
    """A head and a second node (one CPU each) on 127.0.0.1, torn down after the module's tests.

    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` makes Ray take 127.0.0.1 as every node's address instead of
    resolving the machine's own: it must be in the environment before the head and the node start, so that
    their processes (and the workers they spawn) inherit it. Ray reads it once, when ``ray`` is first imported,
    so the driver's copy of the flag is set too, in case another test imported ray before this module ran.
    ``RAY_worker_niceness`` is read by each raylet as it starts (see :data:`WORKER_NICENESS`).
    """
    patch = pytest.MonkeyPatch()
    patch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    patch.setenv("RAY_worker_niceness", WORKER_NICENESS)
    import ray
    from ray._private import ray_constants
    from ray.cluster_utils import Cluster

    patch.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
    ray.shutdown()  # a connection another test left open would take the sweeps' tasks instead of this cluster
    ray_cluster = None
    try:
        try:
            # No token auth: the cluster is reachable only on loopback, and the harness would otherwise write a
            # token into the user's ~/.ray. No dashboard: this Ray is installed without its packages.
            ray_cluster = Cluster(initialize_head=True, enable_token_auth=False,
                                  head_node_args={**NODE_ARGS, "include_dashboard": False})
            ray_cluster.add_node(**NODE_ARGS)
            ray_cluster.wait_for_nodes()
        except Exception as err:  # noqa: BLE001 -- any cause: the test must fail and say it, never skip
            pytest.fail(f"could not start a two-node Ray cluster on 127.0.0.1 "
                        f"(ray.cluster_utils.Cluster): {type(err).__name__}: {err}", pytrace=False)
        ray.init(address=ray_cluster.address)
        try:
            nodes = {n["NodeID"]: n for n in ray.nodes() if n["Alive"]}
        finally:
            ray.shutdown()  # the sweeps under test connect by address themselves
        started = {node.node_id for node in ray_cluster.list_all_nodes()}
        assert set(nodes) == started and len(started) == 2, f"live nodes {sorted(nodes)}, started {started}"
        addresses = {n["NodeManagerAddress"] for n in nodes.values()}
        assert addresses == {"127.0.0.1"}, f"nodes bound to {addresses}, not only 127.0.0.1"
        listening = _listening_addresses()
        off_loopback = {p: a for p, a in listening.items() if not all(_is_loopback(x.rsplit(":", 1)[0]) for x in a)}
        assert listening and not off_loopback, f"Ray processes listening off loopback: {off_loopback}"
        yield ray_cluster
    finally:
        ray.shutdown()
        if ray_cluster is not None:
            ray_cluster.shutdown()
        patch.undo()


@pytest.fixture(scope="module")
def serial_tables(tmp_path_factory) -> dict[str, pd.DataFrame]:
    """The tables a serial sweep makes of the smoke specs (all seeds), by run id."""
    out_dir = tmp_path_factory.mktemp("serial")
    report = run_sweep(sweep("novgrid", "smoke", seeds=SEEDS), out_dir, executor="serial", progress=False)
    assert not report.failed, report
    runs, problems = storage.scan(out_dir)
    assert not problems
    return runs


@pytest.fixture
def writes(monkeypatch) -> list[tuple[str, int, bool]]:
    """Every ``storage.write_result`` call made in this process: ``(run id, pid, its files already there)``.

    The driver's sweep writes through it; a Ray worker is another process, where this recorder does not
    exist, so a file that a worker wrote would show up as already there, or as a file no call accounts for.
    """
    calls = []
    real = storage.write_result

    def recording(out_dir, run_id, table, manifest, **kwargs):
        there = storage.shard_path(out_dir, run_id).exists() or storage.manifest_path(out_dir, run_id).exists()
        calls.append((run_id, os.getpid(), there))
        return real(out_dir, run_id, table, manifest, **kwargs)

    monkeypatch.setattr(storage, "write_result", recording)
    return calls


def _watched_sweep(specs, out_dir, address: str, watch) -> tuple:
    """Run the ray sweep in a thread and call ``watch()`` in this one every ``POLL_S`` until it is done.

    Returns ``(report, seconds)``; a sweep still running after ``SWEEP_TIMEOUT_S`` fails the test.
    """
    outcome = {}

    def target():
        try:
            outcome["report"] = run_sweep(specs, out_dir, executor="ray", address=address, progress=False)
        except BaseException as err:  # noqa: BLE001 -- re-raised in the test's thread below
            outcome["error"] = err

    start = time.perf_counter()
    thread = threading.Thread(target=target, name="ray-sweep", daemon=True)
    thread.start()
    while thread.is_alive() and time.perf_counter() - start < SWEEP_TIMEOUT_S:
        watch()
        thread.join(POLL_S)
    if thread.is_alive():
        pytest.fail(f"the ray sweep did not finish within {SWEEP_TIMEOUT_S} s")
    if "error" in outcome:
        raise outcome["error"]
    return outcome["report"], time.perf_counter() - start


def _assert_driver_wrote_everything(out_dir, specs, writes, serial_tables):
    """Each run written once by this process into a folder that holds exactly its files, as a serial sweep's."""
    run_ids = sorted(s.run_id for s in specs)
    assert sorted(run_id for run_id, _, _ in writes) == run_ids, f"driver writes: {writes}"
    assert {pid for _, pid, _ in writes} == {os.getpid()}
    assert not [run_id for run_id, _, there in writes if there], f"files there before the driver wrote: {writes}"
    expected = {f"{r}.{ext}" for r in run_ids for ext in ("parquet", "json")}
    assert {p.name for p in out_dir.iterdir()} == expected  # no .tmp-* or .claim leftovers, nothing else
    runs, problems = storage.scan(out_dir)
    assert not problems, problems
    assert sorted(runs) == run_ids
    for run_id, table in runs.items():
        pd.testing.assert_frame_equal(table.drop(columns="wall_s"),
                                      serial_tables[run_id].drop(columns="wall_s"), obj=run_id)


def test_sweep_on_two_nodes_is_written_by_the_driver(cluster, serial_tables, writes, tmp_path):
    specs = sweep("novgrid", "smoke")
    assert len(specs) == 2
    nodes = cluster.list_all_nodes()
    ran_on = set()

    def watch():
        ran_on.update(node.node_id for node in nodes if _executing(node))

    report, seconds = _watched_sweep(specs, tmp_path, cluster.address, watch)
    print(f"two-node sweep of {len(specs)} runs: {seconds:.1f} s")
    assert sorted(report.finished) == sorted(s.run_id for s in specs) and not report.failed, report
    # Two runs in flight, one CPU per node: one ran on each.
    assert ran_on == {node.node_id for node in nodes}, f"{TASK_TITLE} workers seen on nodes {ran_on} only"
    _assert_driver_wrote_everything(tmp_path, specs, writes, serial_tables)


def test_node_removed_mid_sweep_loses_and_duplicates_nothing(cluster, serial_tables, writes, tmp_path):
    specs = sweep("novgrid", "smoke", seeds=SEEDS)
    victim = next(iter(cluster.worker_nodes))
    event = {}

    def watch():
        if "removed" in event:
            return
        busy = _executing(victim)
        if busy:
            # Remove the whole node (raylet, object store, the worker training a run) while that run trains,
            # then give the cluster a fresh node so the sweep has its capacity back, as on a real cluster.
            event["interrupted"] = busy
            cluster.remove_node(victim, allow_graceful=False)
            event["removed"] = True
            event["replacement"] = cluster.add_node(**NODE_ARGS)

    report, seconds = _watched_sweep(specs, tmp_path, cluster.address, watch)
    print(f"sweep of {len(specs)} runs with a node removed: {seconds:.1f} s")
    assert "removed" in event, f"no {TASK_TITLE} worker was ever seen on the second node"
    survivors = [pid for pid in event["interrupted"] if _alive(pid)]
    assert not survivors, f"the removed node's worker(s) {survivors} still run: the node was not really lost"
    run_ids = sorted(s.run_id for s in specs)
    assert sorted(report.finished) == run_ids, report  # each once: none lost, none twice
    assert not (report.failed or report.skipped or report.claimed or report.repaired), report
    _assert_driver_wrote_everything(tmp_path, specs, writes, serial_tables)
    # Leave the cluster whole for what follows: Ray's GCS marks the lost node dead only once its health checks
    # fail (several seconds after the kill; the retry above did not wait for that), then sees head + replacement.
    cluster.wait_for_nodes(timeout=60)
    import ray

    ray.init(address=cluster.address)
    try:
        alive = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    finally:
        ray.shutdown()
    assert alive == {node.node_id for node in cluster.list_all_nodes()} and victim.node_id not in alive, alive
