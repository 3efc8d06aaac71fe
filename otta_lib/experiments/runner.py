"""``run(spec)``: train a spec's agent through its novelty and record every episode.

The agent comes from its family in :data:`otta_lib.agents.FAMILIES`; an
:class:`~otta_lib.experiments.recording.EpisodeRecorder` records its training episodes and plays the evaluations
(every ``spec.eval_every`` steps, and once as soon as the first post-novelty episode starts -- before any update
on post-novelty data). The runner names no agent.
"""

from __future__ import annotations

import time
import traceback

import pandas as pd
import torch

from otta_lib import seeding
from otta_lib.agents import base, get_family
from otta_lib.experiments import storage
from otta_lib.experiments.recording import EpisodeRecorder
from otta_lib.experiments.spec import RunSpec


def train(spec: RunSpec, progress: bool = True) -> pd.DataFrame:
    """Train ``spec``'s agent through its novelty and return the episode table (not stored).

    ``table.attrs`` holds what the agent adds to the manifest (WorldCloner: its detections and modes).
    """
    torch.set_num_threads(1)  # one core per run, so N workers fit N cores and results don't depend on threads
    family, config = get_family(spec.agent), spec.agent_config()
    agent = family.build(spec, config)
    recorder = EpisodeRecorder(spec, agent, family.make_eval_env(spec, config), progress)
    try:
        agent.learn(spec.total_steps, recorder)
    finally:
        recorder.close()
        base.close(agent)
    return base.finish(agent, recorder.table())


def execute(spec: RunSpec, progress: bool = True) -> tuple[pd.DataFrame | None, dict]:
    """Train ``spec``'s run and return what storage keeps of it: ``(episode table, manifest)``.

    A failure inside training gives ``(None, manifest)`` with ``status == "failed"`` and the traceback; this never
    raises for one, so a sweep goes on with its other runs. Nothing is written here: whoever collects the result
    (the sweep's driver, even on a Ray cluster) writes it with :func:`storage.write_result`.
    """
    start = time.perf_counter()
    manifest = {"run_id": spec.run_id, "spec": spec.as_dict(), "spec_hash": spec.spec_hash,
                "seeding": seeding.SCHEME, **storage.provenance()}
    try:
        table = train(spec, progress=progress)
    except Exception:  # noqa: BLE001 -- recorded, reported by the sweep
        return None, {**manifest, "status": "failed", "wall_s": time.perf_counter() - start,
                      "traceback": traceback.format_exc()}
    return table, {**manifest, **table.attrs, "status": "finished", "wall_s": time.perf_counter() - start,
                   "episodes": int(len(table))}


def run(spec: RunSpec, out_dir, progress: bool = True) -> str:
    """Train and store one run (its shard and manifest, or a failed manifest); returns the status."""
    table, manifest = execute(spec, progress=progress)
    storage.write_result(out_dir, spec.run_id, table, manifest)
    return manifest["status"]
