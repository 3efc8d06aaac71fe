"""Sweeps: run every unfinished spec with a serial, process-pool or Ray executor.

Whichever executor runs them, a run's result depends only on its spec (one torch thread, seeded), so the shards
are the same. Finished runs (same spec hash) are skipped, failed ones retried; failures are reported at the end
without stopping the others.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from otta_lib.experiments import storage
from otta_lib.experiments.runner import run

EXECUTORS = ("serial", "process", "ray")


@dataclass
class SweepReport:
    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)

    def __str__(self):
        text = f"{len(self.finished)} run, {len(self.skipped)} already finished, {len(self.failed)} failed"
        return text + (f": {self.failed} (tracebacks in their manifests)" if self.failed else "")


def run_sweep(specs, out_dir, executor: str = "serial", workers: int = 1, progress: bool = True,
              address: str | None = None) -> SweepReport:
    """Run the unfinished ``specs`` into ``out_dir``; ``address`` connects Ray to a cluster."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; allowed: {list(EXECUTORS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    out_dir = Path(out_dir)
    report = SweepReport()
    todo = []
    for spec in specs:
        (report.skipped if storage.is_finished(out_dir, spec) else todo).append(spec)
    report.skipped = [s.run_id for s in report.skipped]
    from tqdm.auto import tqdm
    bar = tqdm(total=len(todo), desc=f"sweep ({executor})", unit="run", disable=not progress)
    for run_id, status in _execute(todo, out_dir, executor, workers, progress, address):
        (report.finished if status == "finished" else report.failed).append(run_id)
        bar.update(1)
    bar.close()
    return report


def _execute(specs, out_dir, executor, workers, progress, address):
    if executor == "serial":
        for spec in specs:
            yield spec.run_id, run(spec, out_dir, progress=progress)
    elif executor == "process":
        # spawn: a fresh interpreter per worker, no torch/thread state inherited from the parent
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(run, spec, out_dir, False): spec.run_id for spec in specs}
            for future in as_completed(futures):
                yield futures[future], future.result()
    else:
        import ray  # only when chosen: ray is heavy

        if not ray.is_initialized():
            ray.init(address=address) if address else ray.init(num_cpus=workers, include_dashboard=False)
        remote_run = ray.remote(num_cpus=1)(run)
        pending = {remote_run.remote(spec, str(out_dir), False): spec.run_id for spec in specs}
        while pending:
            done, _ = ray.wait(list(pending))
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
