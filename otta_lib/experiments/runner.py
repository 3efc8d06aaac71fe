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
from otta_lib.experiments.recording import EpisodeRecorder, StopTraining
from otta_lib.experiments.spec import RunSpec


def checkpoint_every(spec: RunSpec) -> int:
    """Env steps between checkpoints of a resumable agent: a tenth of the run, and never under 10,000 steps (a
    checkpoint holds the replay buffer; a smoke run never writes one)."""
    return max(spec.total_steps // 10, 10_000)


def train(spec: RunSpec, progress: bool = True, checkpoint: base.Checkpoint | None = None,
          stop_when=None) -> pd.DataFrame:
    """Train ``spec``'s agent through its novelty and return the episode table (not stored).

    ``table.attrs`` holds what the agent adds to the manifest (WorldCloner: its detections and modes). With a
    ``checkpoint``, an agent that can resume (``agent.resumable``) saves itself there as it goes and, if the file
    exists, resumes from it; other agents ignore it. ``stop_when`` (a pilot's, e.g.
    :class:`~otta_lib.experiments.recording.BarWatch`; never a sweep's, whose runs have their spec's length) is
    asked after every env step and ends training early when it returns True: the table is then the run so far,
    with ``table.attrs["stopped_early"]`` True.
    """
    torch.set_num_threads(1)  # one core per run, so N workers fit N cores and results don't depend on threads
    family, config = get_family(spec.agent), spec.agent_config()
    agent = family.build(spec, config)
    recorder = EpisodeRecorder(spec, agent, family.make_eval_env(spec, config), progress, stop_when=stop_when)
    stopped_early = False
    try:
        if checkpoint is not None and getattr(agent, "resumable", False):
            agent.learn(spec.total_steps, recorder, checkpoint=checkpoint)
        else:
            agent.learn(spec.total_steps, recorder)
    except StopTraining:
        stopped_early = True
    finally:
        recorder.close()
        base.close(agent)
    table = base.finish(agent, recorder.table())
    if stop_when is not None:
        table.attrs["stopped_early"] = stopped_early
    return table


def execute(spec: RunSpec, progress: bool = True, checkpoint_dir=None) -> tuple[pd.DataFrame | None, dict]:
    """Train ``spec``'s run and return what storage keeps of it: ``(episode table, manifest)``.

    ``checkpoint_dir`` (the run folder, for executors whose workers share its disk) is where a resumable agent
    checkpoints the run (:func:`storage.checkpoint_path`), and where it resumes from after a kill.

    A failure inside training gives ``(None, manifest)`` with ``status == "failed"`` and the traceback; this never
    raises for one, so a sweep goes on with its other runs. Nothing is written here: whoever collects the result
    (the sweep's driver, even on a Ray cluster) writes it with :func:`storage.write_result`.
    """
    start = time.perf_counter()
    agent_config, resolved_config = storage.agent_config_record(spec), storage.resolved_config_record(spec)
    manifest = {"run_id": spec.run_id, "spec": spec.as_dict(), "spec_hash": spec.spec_hash,
                "agent_config": agent_config, "agent_config_hash": storage.hash_spec(agent_config),
                "resolved_config": resolved_config, "resolved_config_hash": storage.hash_spec(resolved_config),
                "seeding": seeding.SCHEME, **storage.provenance()}
    try:
        checkpoint = None if checkpoint_dir is None else \
            base.Checkpoint(storage.checkpoint_path(checkpoint_dir, spec), checkpoint_every(spec))
        table = train(spec, progress=progress, checkpoint=checkpoint)
    except Exception:  # noqa: BLE001 -- recorded, reported by the sweep
        return None, {**manifest, "status": "failed", "wall_s": time.perf_counter() - start,
                      "traceback": traceback.format_exc()}
    wall_s = table.attrs.get("wall_s_before_resume", 0.0) + time.perf_counter() - start  # the whole run's
    return table, {**manifest, **table.attrs, "status": "finished", "wall_s": wall_s, "episodes": int(len(table))}


def run(spec: RunSpec, out_dir, progress: bool = True) -> str:
    """Train and store one run (its shard and manifest, or a failed manifest); returns the status."""
    table, manifest = execute(spec, progress=progress, checkpoint_dir=out_dir)
    storage.write_result(out_dir, spec.run_id, table, manifest)
    if manifest["status"] == "finished":
        storage.remove_checkpoints(out_dir, spec.run_id)
    return manifest["status"]
