"""Dreamer through the runner: same RunSpec, episode table and storage as every agent, on NovGrid and dm_control."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from otta_lib.experiments import storage
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import run, train
from otta_lib.experiments.spec import RunSpec

TINY = {"preset": "smoke", "prefill": 100, "train_ratio": 8.0}


def tiny(agent="dreamerv3", novelty="DoorKeyChange", **kwargs) -> RunSpec:
    if novelty.startswith("Cartpole"):  # dm_control episodes are 1,000 steps: a quarter of the replay, whose
        # 29 updates rather than 118 (19-21 vs 26-30 CPU-s a run, warm) are still updates for these tests of storage
        return RunSpec("dreamer-test", novelty, None, 1000, 1000, scale="smoke", agent=agent, n_envs=1,
                       eval_every=1000, eval_episodes=1, agent_kwargs={**TINY, "train_ratio": 2.0, **kwargs})
    return RunSpec("dreamer-test", novelty, 6, 300, 300, scale="smoke", agent=agent, n_envs=2, eval_every=300,
                   eval_episodes=1, max_episode_steps=20, agent_kwargs={**TINY, **kwargs})


@pytest.mark.parametrize("agent,novelty,observation", [("dreamerv3", "DoorKeyChange", "vector"),
                                                       ("dreamerv2", "CartpolePoleLengthIncrease", "vector"),
                                                       ("dreamerv3", "LavaProof", "pixels")])
def test_a_dreamer_run_is_stored_like_any_run(tmp_path, agent, novelty, observation):
    spec = tiny(agent, novelty, observation=observation)
    assert run(spec, tmp_path, progress=False) == "finished"
    table = storage.read_runs(tmp_path, experiment="dreamer-test", scale="smoke")
    assert set(table["run_id"]) == {spec.run_id}
    assert "world_model_updates" in table.columns and table["world_model_updates"].dtype == np.int64
    train_rows = table[~table["eval"]]
    assert train_rows["world_model_updates"].iloc[-1] > 0 and train_rows["policy_updates"].iloc[-1] > 0
    assert np.all(np.diff(train_rows["world_model_updates"]) >= 0)
    # an evaluation as the first post-novelty episode starts, before any update on post-novelty data
    evals = table[table["eval"]]
    first_post = evals[evals["phase"] == "post"]["env_step"].min()
    assert spec.pre_steps <= first_post <= train_rows[train_rows["phase"] == "post"]["env_step"].min()
    assert set(evals["eval_mode"]) == {"deterministic", "stochastic"}
    assert train_rows["env_step"].max() <= spec.total_steps


def test_same_seed_same_table_and_another_seed_another():
    # the lava maze: random early actions end episodes in lava at lengths that depend on the seed
    first, second = (train(tiny(novelty="LavaProof"), progress=False).drop(columns="wall_s") for _ in range(2))
    pd.testing.assert_frame_equal(first, second, check_exact=True)
    other = train(RunSpec.from_dict({**tiny(novelty="LavaProof").as_dict(), "seed": 1}), progress=False)
    assert other["length"].tolist() != first["length"].tolist()


def test_pixels_are_the_agents_view_rendered():
    from otta_lib.agents import get_family

    spec = tiny(observation="pixels")
    built = get_family(spec.agent).build(spec, spec.agent_config())
    try:
        assert built.venv.observation_space.shape == (56, 56, 3)
        assert built.venv.observation_space.dtype == np.uint8
    finally:
        built.close()


@pytest.mark.parametrize("kwargs,message", [
    ({"observation": "rgb"}, r"unknown Dreamer observation 'rgb'; allowed: \['vector', 'pixels'\]"),
    ({"train_ratio": 0}, r"train_ratio"),
    ({"domain": "atari"}, r"dreamerv3 has one setting"),
    ({"learning_rate": 1e-3}, r"unknown dreamerv3 hyper-parameters \['learning_rate'\]; allowed: .*train_ratio"),
    ({"preset": "huge"}, r"unknown Dreamer size preset 'huge'"),
])
def test_bad_dreamer_settings_are_refused_when_the_spec_is_made(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tiny(**kwargs)


def test_pixels_on_dm_control_are_refused():
    with pytest.raises(ValueError, match="dm_control task: Dreamer learns from its state"):
        tiny("dreamerv2", "CartpolePoleLengthIncrease", observation="pixels")


@pytest.mark.parametrize("scale", ["smoke", "paper"])
def test_chapter_6_runs_the_theses_dreamerv2_on_every_task_with_the_other_agents_budgets(scale):
    specs = sweep("worldcloner", scale)
    budget = {(s.novelty, s.seed): (s.pre_steps, s.post_steps, s.n_envs) for s in specs if s.agent == "ppo"}
    dreamer = [s for s in specs if s.agent == "dreamerv2"]
    assert {(s.novelty, s.seed) for s in dreamer} == set(budget)
    assert all(budget[(s.novelty, s.seed)] == (s.pre_steps, s.post_steps, s.n_envs) for s in dreamer)
    assert all(s.agent_config().dreamer.version == "v2" for s in dreamer)


def test_chapter_6_at_small_runs_a_dreamerv3_that_learns_each_source_before_the_injection():
    """DreamerV2 does not learn DoorKey at small; the column is DreamerV3 small, on a source budget that covers
    every seed of issue 33's pilot with room to spare, on PPO's sub-envs, and on a post-novelty budget no longer
    than PPO's whose whole run fits one session of this machine (at most 400k env steps)."""
    from pathlib import Path

    specs = sweep("worldcloner", "small")
    assert not [s for s in specs if s.agent == "dreamerv2"]
    ppo = {s.novelty: (s.post_steps, s.n_envs) for s in specs if s.agent == "ppo"}
    dreamer = [s for s in specs if s.agent == "dreamerv3"]
    assert {s.novelty for s in dreamer} == set(ppo) and len({s.seed for s in dreamer}) >= 5
    assert all(ppo[s.novelty][1] == s.n_envs and 200_000 <= s.post_steps <= ppo[s.novelty][0] for s in dreamer)
    assert max(s.total_steps for s in dreamer) <= 400_000
    config = dreamer[0].agent_config().dreamer
    assert (config.version, config.train_ratio, config.wm_lr) == ("v3", 32.0, 1e-3)   # the piloted candidate
    pilot = pd.read_csv(Path(__file__).parents[1] / "data/pilots/dreamer-small/runs.csv")
    pilot = pilot[pilot.candidate == "lr10-r32"]
    task = {"DoorKeyChange": "doorkey", "LavaProof": "lava", "LavaHurts": "lava"}
    for spec in dreamer:
        reached = pilot[pilot.task == task[spec.novelty]].reached_step
        assert len(reached) >= 4 and np.isfinite(reached).all(), spec.novelty
        assert spec.pre_steps >= 1.25 * reached.max(), (spec.novelty, spec.pre_steps, reached.max())


class Killed(Exception):
    pass


def test_a_killed_run_resumes_from_its_checkpoint_to_the_same_table(tmp_path, monkeypatch):
    from otta_lib.agents.base import Checkpoint
    from otta_lib.experiments import recording

    from otta_lib.agents.dreamer.agent import DreamerAgent

    # diagnostics windows of 4 updates, so the table's diagnostic columns must resume exactly too
    monkeypatch.setitem(DreamerAgent.__init__.__kwdefaults__, "diagnostics_every", 4)
    spec = tiny(novelty="LavaProof")
    whole = train(spec, progress=False).drop(columns="wall_s")
    assert whole["critic_value"].notna().any()
    checkpoint = Checkpoint(tmp_path / "run.ckpt", every=200)
    step = recording.EpisodeRecorder.step

    def dies_at_450(self, env_step, *args, **kwargs):
        step(self, env_step, *args, **kwargs)
        if env_step >= 450:  # after the checkpoint at 400 and before the next
            raise Killed
    monkeypatch.setattr(recording.EpisodeRecorder, "step", dies_at_450)
    with pytest.raises(Killed):
        train(spec, progress=False, checkpoint=checkpoint)
    monkeypatch.setattr(recording.EpisodeRecorder, "step", step)
    assert checkpoint.path.exists()
    resumed = train(spec, progress=False, checkpoint=checkpoint).drop(columns="wall_s")
    pd.testing.assert_frame_equal(resumed, whole, check_exact=True)


def test_a_resumed_runs_manifest_counts_the_wall_clock_before_the_kill(tmp_path, monkeypatch):
    from otta_lib.experiments import recording, runner

    spec = tiny(novelty="LavaProof")
    monkeypatch.setattr(runner, "checkpoint_every", lambda spec: 200)
    step = recording.EpisodeRecorder.step

    def dies_at_450(self, env_step, *args, **kwargs):
        step(self, env_step, *args, **kwargs)
        if env_step >= 450:
            raise Killed
    monkeypatch.setattr(recording.EpisodeRecorder, "step", dies_at_450)
    table, manifest = runner.execute(spec, progress=False, checkpoint_dir=tmp_path)
    assert table is None and manifest["status"] == "failed"  # the kill, recorded as a failure
    monkeypatch.setattr(recording.EpisodeRecorder, "step", step)
    table, manifest = runner.execute(spec, progress=False, checkpoint_dir=tmp_path)
    before = manifest["wall_s_before_resume"]
    assert before > 0 and table.loc[table["env_step"] <= 400, "wall_s"].max() <= before
    assert manifest["wall_s"] >= table["wall_s"].max() > before


def test_an_uninterrupted_runs_manifest_has_no_resume_entry(tmp_path):
    from otta_lib.experiments import runner

    table, manifest = runner.execute(tiny(), progress=False, checkpoint_dir=tmp_path)
    assert "wall_s_before_resume" not in manifest and manifest["wall_s"] >= table["wall_s"].max()


def test_a_finished_run_leaves_no_checkpoint_and_removes_only_its_own(tmp_path, monkeypatch):
    from otta_lib.experiments import runner

    spec = tiny()
    written = []
    monkeypatch.setattr(runner, "checkpoint_every", lambda spec: 200)  # checkpoint during this tiny run
    other = tmp_path / f".{spec.run_id}x.{'0' * 16}.ckpt"
    other.write_bytes(b"another run's")
    from otta_lib.agents.dreamer.agent import DreamerAgent
    original = DreamerAgent.save

    def recording_save(self, path, recorder):
        written.append(path)
        original(self, path, recorder)
    monkeypatch.setattr(DreamerAgent, "save", recording_save)
    assert run(spec, tmp_path, progress=False) == "finished"
    assert written and set(written) == {storage.checkpoint_path(tmp_path, spec)}
    assert not storage.checkpoint_path(tmp_path, spec).exists() and other.exists()


def test_the_table_carries_what_the_agent_believed_window_by_window(monkeypatch):
    from otta_lib.agents.dreamer.agent import DIAGNOSTICS, DreamerAgent
    from otta_lib.agents.dreamer.family import with_diagnostics

    monkeypatch.setitem(DreamerAgent.__init__.__kwdefaults__, "diagnostics_every", 4)
    table = train(tiny(agent="dreamerv2", novelty="LavaProof"), progress=False)
    assert set(DIAGNOSTICS) <= set(table.columns)
    before = table["env_step"] < table["env_step"][table["critic_value"].notna()].min()
    assert before.any() and table.loc[before, list(DIAGNOSTICS)].isna().all().all()
    later = table[~before]
    assert len(later) and np.isfinite(later[["critic_value", "policy_entropy", "wm_loss"]].to_numpy()).all()
    # each row reads the latest window at or before its env step (hand case)
    rows = [{"env_step": 10, **dict.fromkeys(DIAGNOSTICS, 1.0)}, {"env_step": 20, **dict.fromkeys(DIAGNOSTICS, 2.0)}]
    out = with_diagnostics(pd.DataFrame({"env_step": [5, 10, 19, 20, 99, 12]}), rows)
    assert out["critic_value"].fillna(-1).tolist() == [-1, 1, 1, 2, 2, 1]
