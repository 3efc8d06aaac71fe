"""Chapter 5's mechanism diagnostics (otta_lib.agents.dreamer.diagnostics): the post-novelty share of the world-model
batches, the TD errors of the actor's and the critic's trajectories and their overlap, and the visits of replayed
steps by age -- what notebook 03 reads of a run, recorded as it trains and surviving a checkpoint."""

import math

import numpy as np
import pytest

from otta_lib.agents import get_family
from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig
from otta_lib.agents.dreamer.agent import DIAGNOSTICS
from otta_lib.agents.dreamer.curious_replay import CuriousReplaySelector
from otta_lib.agents.dreamer.diagnostics import REPLAY_DIAGNOSTICS, ReplayRecord, split_td_stats
from otta_lib.agents.dreamer.dops import DOPSSplit, trajectory_td_error
from otta_lib.agents.dreamer.family import RunDreamer, records_replay
from otta_lib.experiments.presets import sweep

from test_curious_replay import _train_until
from test_dops import _batch
from test_dreamer_toys import Chain, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def _study_spec(agent="dops"):
    """The dops study's smoke DoorKeyChange run of ``agent`` (768 steps before the injection, 768 after, 2 envs)."""
    return next(s for s in sweep("dops", "smoke") if s.agent == agent and s.novelty == "DoorKeyChange")


# ------------------------------------------------------------------------------------------------ which runs
def test_the_study_and_the_replay_variants_record_and_a_plain_dreamer_elsewhere_does_not():
    assert all(records_replay(s) for s in sweep("dops", "smoke"))                # uniform included
    import json
    from dataclasses import replace
    from pathlib import Path

    from otta_lib.experiments.spec import RunSpec

    cases = json.loads((Path(__file__).parent / "data" / "agent_seam" / "specs.json").read_text())
    plain = RunSpec.from_dict(cases["LavaProof-LavaShortcutMaze-6x6-dreamerv3-seed0"]["spec"])
    assert not records_replay(plain)             # its table is tests/test_agent_seam.py's reference
    assert records_replay(replace(plain, agent="dops", agent_kwargs={}))
    assert records_replay(replace(plain, agent="dreamerv3-cr", agent_kwargs={}))
    agent = DreamerAgent(vec(Chain), DreamerConfig.v3("smoke"), 0)
    assert agent.replay_record is None and agent.diagnostic_names == DIAGNOSTICS


# ------------------------------------------------------------------------------------------------ the split
def test_the_subsets_td_statistics_are_the_hand_computed_ones():
    td = [4.0, 1.0, 3.0, 0.0, 2.0]
    actor, critic, _ = DOPSSplit(overlap=0.5)(_batch(td))            # k = round(5 / 1.5) = 3
    assert sorted(actor.start_index.tolist()) == [1, 3, 4] and sorted(critic.start_index.tolist()) == [0, 2, 4]
    stats = split_td_stats(trajectory_td_error(_batch(td)).numpy(), actor.start_index.numpy(),
                           critic.start_index.numpy())
    # actor |δ| = {0, 1, 2}, critic {2, 3, 4}; linear quantiles: q10 = 0.2 above the lowest, q90 = 0.2 below the top
    expected = {"actor_td_mean": 1.0, "actor_td_q10": 0.2, "actor_td_q50": 1.0, "actor_td_q90": 1.8,
                "critic_td_mean": 3.0, "critic_td_q10": 2.2, "critic_td_q50": 3.0, "critic_td_q90": 3.8,
                "actor_critic_overlap": 0.2}                           # trajectory 4 (|δ| = 2), in both, of 5
    assert stats == pytest.approx(expected, abs=1e-6)
    assert set(stats) | {"replay_post_share", "replay_post_stored"} == set(REPLAY_DIAGNOSTICS)
    # DreamerV3's split: both sides the whole batch
    whole = split_td_stats(np.array([-1.0, 3.0]), np.array([0, 1]), np.array([0, 1]))
    assert whole["actor_td_mean"] == whole["critic_td_mean"] == 2.0 and whole["actor_critic_overlap"] == 1.0


# ------------------------------------------------------------------------------------------------ a dops run
@pytest.fixture(scope="module")
def dops_run():
    """The dops study's smoke DoorKeyChange run, with a window every 4 updates; every split's input and output.
    (A module fixture is set up before the function-scoped ``one_thread``: it sets the thread count itself.)"""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    spec = _study_spec()
    built = get_family("dops").build(spec, spec.agent_config())
    agent = built.agent
    agent.diagnostics_every = 4
    split, seen = agent.split, []

    def recording(batch):
        out = split(batch)
        seen.append((trajectory_td_error(batch).numpy().copy(), out[0].start_index.numpy(), out[1].start_index.numpy()))
        return out
    agent.split = recording
    try:
        agent.learn(spec.total_steps, FakeRecorder())
    finally:
        built.close()
        torch.set_num_threads(threads)
    return spec, agent, seen


def test_the_post_novelty_share_is_zero_before_the_injection_and_rises_after_it(dops_run):
    spec, agent, _ = dops_run
    rows = agent.diagnostics
    assert rows and all(set(REPLAY_DIAGNOSTICS) <= set(row) for row in rows)
    record = agent.replay_record
    first_post = record.written_at[record.post].min()                 # the first post-novelty row's env step
    assert first_post >= spec.pre_steps                               # the task changes at a reset after it
    before = [row for row in rows if row["env_step"] < first_post]
    after = [row for row in rows if row["env_step"] > first_post]
    assert before and after
    assert all(row["replay_post_share"] == 0.0 == row["replay_post_stored"] for row in before)
    assert after[-1]["replay_post_share"] > 0 and after[-1]["replay_post_stored"] > 0
    assert max(row["replay_post_share"] for row in after) > 0
    # the latest window: its share is that of the batches' rows, window-averaged; a hand recount of the last
    # update's is record.last's
    assert 0 < record.last["replay_post_share"] <= 1


def test_a_dops_runs_actor_learns_on_lower_td_errors_than_its_critic_and_the_record_is_the_splits(dops_run):
    spec, agent, seen = dops_run
    config = agent.config
    n = config.batch_size * config.seq_len
    k = round(n / (2 - 0.5))
    for row in agent.diagnostics:
        assert row["actor_td_mean"] <= row["critic_td_mean"] + 1e-12
        assert row["actor_td_q90"] <= row["critic_td_q90"] + 1e-12
        assert row["actor_critic_overlap"] == pytest.approx((2 * k - n) / n)
    # the last update's statistics, recomputed by hand from what the split saw and chose
    td, actor, critic = seen[-1]
    ordered = np.sort(td)
    assert sorted(actor.tolist()) == sorted(np.argsort(td, kind="stable")[:k].tolist())
    last = agent.replay_record.last
    assert last["actor_td_mean"] == pytest.approx(ordered[:k].mean(), rel=1e-6)
    assert last["critic_td_mean"] == pytest.approx(ordered[-k:].mean(), rel=1e-6)
    assert last["critic_td_q50"] == pytest.approx(np.median(ordered[-k:]), rel=1e-6)
    assert last["actor_critic_overlap"] == len(set(actor) & set(critic)) / n
    # a window is the mean of its updates: the last window's actor mean from its 4 updates' (seen[u - 1] is the
    # split of update u)
    end = agent.diagnostics[-1]["world_model_updates"]
    window = [np.sort(t)[:k].mean() for t, _, _ in seen[end - agent.diagnostics_every:end]]
    assert len(seen) == agent.wm_updates
    assert agent.diagnostics[-1]["actor_td_mean"] == pytest.approx(np.mean(window), rel=1e-6)


def test_visits_by_age_sum_to_all_visits_in_a_dops_run(dops_run):
    spec, agent, _ = dops_run
    summary = agent.replay_record.visits_by_age(agent.env_steps)
    config = agent.config
    assert summary["total_visits"] == agent.wm_updates * config.batch_size * config.seq_len
    assert sum(summary["visits"]) + summary["evicted_visits"] == summary["total_visits"]
    assert sum(summary["rows"]) == int((agent.replay_record.written_at >= 0).sum())
    assert sum(summary["post_rows"]) == int(agent.replay_record.post.sum()) > 0
    assert summary["post_rows"][0] > 0 and summary["post_rows"][-1] == 0       # the young rows are post-novelty


# ------------------------------------------------------------------------------------------------ visits by age
def test_visits_by_age_sum_to_all_visits_when_the_replay_wraps_and_match_curious_replays_counts():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0, capacity=160)
    selector = CuriousReplaySelector(2, config.capacity // 2, config.seq_len)
    agent = DreamerAgent(vec(Chain), config, 0, selector=selector, replay_diagnostics=True)
    agent.learn(400, FakeRecorder())
    record = agent.replay_record
    summary = record.visits_by_age(agent.env_steps)
    assert summary["evicted_visits"] > 0                              # the ring wrapped: old rows' visits kept
    assert sum(summary["visits"]) + summary["evicted_visits"] == summary["total_visits"]
    assert summary["total_visits"] == agent.wm_updates * config.batch_size * config.seq_len
    assert sum(summary["rows"]) == len(agent.replay) == config.capacity
    assert sum(summary["post_rows"]) == 0                              # Chain has no novelty
    # the record counts visits as Curious Replay does (every step of every sampled sequence, 0 at a rewrite)
    np.testing.assert_array_equal(record.visits, selector.visits)
    width = summary["age_bin_width"]
    assert summary["age_lo"] == [i * width for i in range(20)] and 20 * width > agent.env_steps - record.written_at.min()


def test_visits_by_age_bins_by_hand():
    record = ReplayRecord(4)
    record.on_write(np.array([0, 1]), 0, [0, 0])
    record.on_write(np.array([2, 3]), 2, [0, 1])
    record.on_sample(np.array([[0, 1], [1, 3]]))
    assert record.last == {"replay_post_share": 0.25, "replay_post_stored": 0.25}
    record.on_write(np.array([0]), 4, [1])                               # row 0 (1 visit) is overwritten
    summary = record.visits_by_age(4, bins=2)                            # ages 0 (row 0), 4, 2, 2: width 3
    assert summary["age_bin_width"] == 3 and summary["age_lo"] == [0, 3]
    assert summary["rows"] == [3, 1] and summary["post_rows"] == [2, 0] and summary["visits"] == [1, 2]
    assert summary["evicted_visits"] == 1 and summary["total_visits"] == 4
    assert record.post_stored == 2 and record.stored == 4
    empty = ReplayRecord(2).visits_by_age(0, bins=3)                    # nothing written yet: empty bins
    assert empty["rows"] == [0, 0, 0] and empty["total_visits"] == 0
    assert math.isnan(ReplayRecord(2).last.get("replay_post_share", math.nan))


# ------------------------------------------------------------------------------------------------ resume
def test_a_resumed_dops_run_keeps_its_diagnostics_identical(tmp_path, monkeypatch):
    """Killed after its first checkpoint (before the injection) and resumed: every diagnostics window, the
    table's columns and the visits by age are the uninterrupted run's."""
    import pandas as pd

    from otta_lib.agents import base
    from otta_lib.experiments import runner

    windows = []
    finish = RunDreamer.finish

    def capturing(self, table):
        windows.append(list(self.agent.diagnostics))
        return finish(self, table)
    monkeypatch.setattr(RunDreamer, "finish", capturing)
    monkeypatch.setitem(DreamerAgent.__init__.__kwdefaults__, "diagnostics_every", 4)
    spec = _study_spec()
    straight = runner.train(spec, progress=False)
    checkpoint = base.Checkpoint(tmp_path / "run.ckpt", 500)
    with pytest.raises(KeyboardInterrupt):
        _train_until(spec, checkpoint, kill_at=900)
    resumed = runner.train(spec, progress=False, checkpoint=checkpoint)
    assert set(REPLAY_DIAGNOSTICS) <= set(straight.columns)
    columns = [c for c in straight.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(resumed[columns], straight[columns], check_exact=True)
    assert resumed.attrs["replay_visits_by_age"] == straight.attrs["replay_visits_by_age"]
    first, last = windows[0], windows[-1]
    assert len(first) > 10 and any(row["replay_post_share"] > 0 for row in first)
    pd.testing.assert_frame_equal(pd.DataFrame(last), pd.DataFrame(first), check_exact=True)
