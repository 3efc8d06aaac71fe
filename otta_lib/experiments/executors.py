"""Sweeps: run every spec that has no valid finished run, with a serial, process-pool or Ray executor.

Whichever executor trains them, a run's result depends only on its spec (one torch thread, seeded), so the shards
are the same. Workers only compute (:func:`runner.execute`); the sweep's own process writes every shard and
manifest, so on a Ray cluster the results land in the driver's folder, not on a worker node's disk.

Resuming: a spec is skipped only when storage's reader accepts its run (:func:`storage.run_problem`); anything
else (missing, failed, truncated, a garbage manifest) is run again, and the report says why. A finished, valid run
of another spec or agent configuration under the same run id is replaced only with ``replace=True``
(``otta run --replace``), and then kept in the folder's ``replaced/``. Before a run starts the sweep claims it
(:class:`storage.RunClaim`), so two sweeps into one folder share the work instead of doing it twice; stale
temporary files of killed processes are removed first.

Refused before anything is written or computed, in one line: specs of another experiment or scale than the
folder's (:func:`storage.check_scope`), replacing finished runs without ``replace``, and a folder that cannot be
written (:func:`storage.prepare_folder`). A run that cannot be stored afterwards (a full disk, a table that breaks
the schema) does not end the sweep: a refused table is stored as a failed run with its reason, a write error is in
the report's ``unstored``, and the other runs go on.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from otta_lib.experiments import storage
from otta_lib.experiments.runner import execute

EXECUTORS = ("serial", "process", "ray")


@dataclass
class SweepReport:
    """What a sweep did: run ids ``finished`` and ``skipped``, ``failed`` (run id -> last traceback line),
    ``repaired`` (run id -> why its stored run was not valid), ``replaced`` (run id -> the ``replaced/`` folder its
    old run was moved to), ``unstored`` (run id -> the write error that kept its result from the folder),
    ``claimed`` (run ids another live sweep holds) and the ``cleaned`` stale files."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    repaired: dict[str, str] = field(default_factory=dict)
    replaced: dict[str, Path] = field(default_factory=dict)
    unstored: dict[str, str] = field(default_factory=dict)
    claimed: list[str] = field(default_factory=list)
    cleaned: list[str] = field(default_factory=list)

    def __str__(self):
        lines = [f"{len(self.finished)} run, {len(self.skipped)} already finished, {len(self.failed)} failed"
                 + (f", {len(self.unstored)} not stored" if self.unstored else "")
                 + (f", {len(self.claimed)} left to another sweep running them" if self.claimed else "")]
        lines += [f"  re-ran {run_id}: {why}" for run_id, why in self.repaired.items()]
        lines += [f"  replaced {run_id}: the old run is in {where}" for run_id, where in self.replaced.items()]
        lines += [f"  removed stale {name}" for name in self.cleaned]
        lines += [f"  FAILED {run_id}: {last}" for run_id, last in self.failed.items()]
        if self.failed:
            lines.append("  (full tracebacks in their manifests)")
        lines += [f"  NOT STORED {run_id}: {why}" for run_id, why in self.unstored.items()]
        return "\n".join(lines)


def unique_specs(specs) -> list:
    """``specs`` without repeats (order kept); two different specs with one run id are a ``ValueError``."""
    by_id = {}
    for spec in specs:
        other = by_id.setdefault(spec.run_id, spec)
        if other.spec_hash != spec.spec_hash:
            raise ValueError(f"two different specs share the run id {spec.run_id!r}: {other} and {spec}")
    return list(by_id.values())


def run_sweep(specs, out_dir, executor: str = "serial", workers: int = 1, progress: bool = True,
              address: str | None = None, replace: bool = False) -> SweepReport:
    """Run the ``specs`` that have no valid finished run in ``out_dir``; ``address`` connects Ray to a cluster.

    At most ``workers`` runs are in flight (with Ray and no ``workers`` beyond 1: as many as the cluster has
    CPUs). A ``ValueError`` (one line, nothing written) for specs that do not belong in the folder, for finished
    runs of other specs the sweep would replace without ``replace``, and for a folder that cannot be written.
    Never raises for a failed run or one that could not be stored: those are in the report (and failures in
    their manifests).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; allowed: {list(EXECUTORS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    if address is not None and executor != "ray":
        raise ValueError(f"address={address!r} is for the ray executor, not {executor!r}")
    specs = unique_specs(specs)
    out_dir = Path(out_dir)
    storage.check_scope(out_dir, specs)  # before anything is written: nothing of another study goes in
    report, todo = _plan(specs, out_dir, replace)
    storage.prepare_folder(out_dir)  # before any run is computed: a result that cannot be stored is lost
    report.cleaned = [p.name for p in storage.remove_stale_temporaries(out_dir)]
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), desc=f"sweep ({executor})", unit="run", disable=not progress)
    pool = _POOLS[executor](workers, address, progress, out_dir)
    pending, queue = {}, iter(todo)
    try:
        while True:
            while len(pending) < pool.capacity and (spec := next(queue, None)) is not None:
                claim = storage.RunClaim.take(out_dir, spec.run_id)
                if claim is None:
                    report.claimed.append(spec.run_id)
                    bar.update(1)
                elif storage.run_problem(out_dir, spec) is None:  # another sweep finished it meanwhile
                    claim.release()
                    report.skipped.append(spec.run_id)
                    report.repaired.pop(spec.run_id, None)
                    bar.update(1)
                else:
                    pending[pool.submit(spec)] = (spec, claim)
            if not pending:
                break
            key, (table, manifest) = pool.next_done(pending)
            spec, claim = pending.pop(key)
            try:
                _store(out_dir, spec, table, manifest, replace, report)
            finally:
                claim.release()
            bar.update(1)
    finally:
        for _, claim in pending.values():
            claim.release()
        pool.close()
        bar.close()
    return report


def _plan(specs, out_dir: Path, replace: bool) -> tuple[SweepReport, list]:
    """The report so far (``skipped``, ``repaired``) and the specs to run; a one-line ``ValueError`` if running them
    would replace finished runs of other specs without ``replace``, so that nothing is computed to be refused."""
    report, todo, replacing = SweepReport(), [], {}
    for spec in specs:
        problem = storage.run_problem(out_dir, spec)
        if problem is None:
            report.skipped.append(spec.run_id)
            continue
        if problem != "missing":
            report.repaired[spec.run_id] = problem
            why = storage.replaces(out_dir, spec)
            if why is not None:
                replacing[spec.run_id] = why
        todo.append(spec)
    if replacing and not replace:
        run_id, why = next(iter(replacing.items()))
        raise ValueError(f"{out_dir}: {len(replacing)} finished run(s) of other specs would be replaced, e.g. "
                         f"{run_id}: {why}; rerun with --replace (replace=True) to keep them in "
                         f"{out_dir / storage.REPLACED}/ and run these specs, or sweep into another folder")
    return report, todo


def _store(out_dir: Path, spec, table, manifest: dict, replace: bool, report: SweepReport) -> None:
    """Write one result and file it in ``report``; neither a refused table nor a write error ends the sweep.

    A table that breaks the schema is stored as a failed run whose traceback says why (the agent's fault, not the
    disk's). A write error (a full disk, a folder made read-only, a run of another spec another sweep just
    stored) leaves the folder as it was and goes to ``report.unstored``, one line.
    """
    try:
        try:
            moved = storage.write_result(out_dir, spec.run_id, table, manifest, replace=replace)
        except storage.InvalidTableError as err:
            manifest = {**manifest, "status": "failed", "traceback": f"the episode table was refused: {err}"}
            manifest.pop("episodes", None)
            moved = storage.write_result(out_dir, spec.run_id, None, manifest, replace=replace)
    except (OSError, ValueError) as err:
        report.unstored[spec.run_id] = " ".join(str(err).split()) or type(err).__name__
        return
    if moved is not None:
        report.replaced[spec.run_id] = moved
    if manifest["status"] == "finished":
        storage.remove_checkpoints(out_dir, spec.run_id)
        report.finished.append(spec.run_id)
    else:
        report.failed[spec.run_id] = _last_line(manifest.get("traceback", ""))


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else "(no traceback)"


def _failure(spec, error: BaseException) -> tuple[None, dict]:
    """The manifest of a run whose worker itself was lost (a crashed process, a Ray task out of retries)."""
    return None, {"run_id": spec.run_id, "spec": spec.as_dict(), "spec_hash": spec.spec_hash, "status": "failed",
                  "traceback": f"{type(error).__name__}: {error}", **storage.provenance()}


class _SerialPool:
    """Runs each spec in this process when its result is asked for."""

    capacity = 1

    def __init__(self, workers, address, progress, out_dir):
        self.progress, self.out_dir = progress, out_dir

    def submit(self, spec):
        return spec.run_id

    def next_done(self, pending):
        key = next(iter(pending))
        return key, execute(pending[key][0], progress=self.progress, checkpoint_dir=self.out_dir)

    def close(self):
        pass


# Worker initialiser: exit as soon as the sweep's process is gone (even after ``kill -9``), instead of training on
# as an orphan holding its memory; ``multiprocessing`` gives no such guarantee itself. It is source for the builtin
# ``exec`` (``initargs``: it and its globals), not a function of this module: a spawned worker unpickles its
# initialiser first, and a function here would import this module -- torch and pandas, up to 30 s on a loaded
# machine -- before the watch starts, so a sweep killed meanwhile would leave its workers running that long.
_DIE_WITH_PARENT = """
import os, threading, time

def watch():
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)

threading.Thread(target=watch, daemon=True, name="die-with-parent").start()
"""


class _ProcessPool:
    """A pool of fresh interpreters (spawn: no torch or thread state inherited) that die with the sweep."""

    def __init__(self, workers, address, progress, out_dir):
        self.capacity, self.out_dir = workers, out_dir
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=exec, initargs=(_DIE_WITH_PARENT, {"parent": os.getpid()}))

    def submit(self, spec):
        return self.pool.submit(execute, spec, False, self.out_dir)

    def next_done(self, pending):
        future = next(iter(wait(list(pending), return_when=FIRST_COMPLETED).done))
        try:
            return future, future.result()
        except Exception as error:  # noqa: BLE001 -- the worker process died (BrokenProcessPool)
            return future, _failure(pending[future][0], error)

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


class _RayPool:
    """Ray tasks (one CPU each) that return their result to this driver; a task whose node is lost is retried.

    The result travels back as the task's return value, so it reaches the driver without any shared file system.
    A lost worker or node (the task's or, for a result not yet fetched, the object's) is a system failure that Ray
    retries up to ``RETRIES`` times, and since the task holds no files, a retry can leave nothing half done
    (``tests/test_ray_cluster.py`` removes a node mid-run). Application errors are not retried
    (no ``retry_exceptions``): ``execute`` returns a failed training as a failed manifest, so an exception means
    the node cannot run the task at all (say, ``otta_lib`` missing there), which a retry would only repeat; it
    becomes the run's failed manifest.
    """

    RETRIES = 3

    def __init__(self, workers, address, progress, out_dir):  # no checkpoints: a node shares no disk
        import ray  # only when chosen: ray is heavy

        self.ray = ray
        self.started_here = not ray.is_initialized()
        if self.started_here:
            ray.init(address=address) if address else ray.init(num_cpus=workers, include_dashboard=False)
        cluster_cpus = int(ray.cluster_resources().get("CPU", 1))
        self.capacity = max(workers, cluster_cpus) if workers == 1 else workers
        self.remote_execute = ray.remote(num_cpus=1, max_retries=self.RETRIES)(execute)

    def submit(self, spec):
        return self.remote_execute.remote(spec, False)

    def next_done(self, pending):
        (ref,), _ = self.ray.wait(list(pending), num_returns=1)
        try:
            return ref, self.ray.get(ref)
        except Exception as error:  # noqa: BLE001 -- the task failed beyond its retries (node lost)
            return ref, _failure(pending[ref][0], error)

    def close(self):
        if self.started_here:
            self.ray.shutdown()


_POOLS = {"serial": _SerialPool, "process": _ProcessPool, "ray": _RayPool}
