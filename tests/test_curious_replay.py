"""Curious Replay: the sum tree, the priority, visit counting, which rows may start a sequence, and a whole run of
``dreamerv3-cr`` through the runner with its selector surviving a checkpoint."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig, SequenceReplay
from otta_lib.agents.dreamer.curious_replay import CuriousReplayConfig, CuriousReplaySelector, SumTree

from test_dreamer_toys import Chain, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


# ------------------------------------------------------------------------------------------------ sum tree
@pytest.mark.parametrize("size", [1, 5, 64, 1000])
def test_the_sum_trees_total_is_the_sum_of_its_values_under_random_updates(size):
    rng = np.random.default_rng(size)
    tree, values = SumTree(size), np.zeros(size)
    for _ in range(200):
        index = rng.integers(0, size, rng.integers(1, 8))
        value = rng.exponential(1.0, len(index)) * (rng.random(len(index)) > 0.2)
        tree.set(index, value)
        values[index] = value            # last write wins, as in the tree
        assert tree.total == pytest.approx(values.sum(), rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(tree.values(), values)


def test_the_sum_tree_samples_in_proportion_to_its_values():
    rng = np.random.default_rng(0)
    values = np.array([0.0, 1.0, 2.0, 0.0, 4.0, 8.0, 0.5])
    tree = SumTree(len(values))
    tree.set(np.arange(len(values)), values)
    leaves = tree.find(rng.uniform(0, tree.total, 40_000))
    counts = np.bincount(leaves, minlength=len(values))
    assert counts[values == 0].sum() == 0                      # an empty leaf is never drawn
    expected = 40_000 * values[values > 0] / values.sum()
    assert stats.chisquare(counts[values > 0], expected).pvalue > 0.01
    assert tree.find([tree.total * (1 - 1e-16), tree.total]).tolist() == [6, 6]   # the very end: the last leaf
    tail_empty = SumTree(3)
    tail_empty.set([0, 1, 2], [1.0, 2.0, 0.0])
    assert tail_empty.find([3.0]).tolist() == [1]               # past the end: the last leaf that is not empty


def test_the_sum_tree_refuses_bad_values():
    tree = SumTree(4)
    with pytest.raises(ValueError, match="finite and non-negative"):
        tree.set([1], [-1.0])
    with pytest.raises(IndexError, match="leaves are 0..3"):
        tree.set([4], [1.0])
    with pytest.raises(ValueError, match="positive number of leaves"):
        SumTree(0)


# ------------------------------------------------------------------------------------------------ selector
def test_the_priority_is_the_papers():
    config = CuriousReplayConfig()
    assert (config.c, config.beta, config.alpha, config.eps) == (1e4, 0.7, 0.7, 0.01)
    assert config.priority(np.array([0]), np.array([0.0]))[0] == pytest.approx(1e4 + 0.01 ** 0.7)
    assert config.priority(np.array([3]), np.array([-2.0]))[0] == pytest.approx(1e4 * 0.7 ** 3 + 2.01 ** 0.7)
    with pytest.raises(ValueError, match=r"beta = 1.5 must be in \[0, 1\]"):
        CuriousReplayConfig(beta=1.5)


def _replay(streams=2, capacity=40, seq_len=8):
    selector = CuriousReplaySelector(streams, capacity // streams, seq_len)
    return SequenceReplay(capacity, streams, (3,), np.float32, 2, seq_len, selector), selector


def _write(replay, steps):
    envs = np.arange(replay.num_envs)
    for _ in range(steps):
        replay.add(envs, np.zeros((len(envs), 3)), np.zeros((len(envs), 2)), np.zeros(len(envs)),
                   np.zeros(len(envs), bool), np.zeros(len(envs), bool))


@pytest.mark.parametrize("steps", [3, 8, 15, 20, 33, 57])
def test_only_rows_that_may_start_a_sequence_can_be_drawn_before_and_after_the_rings_wrap(steps):
    replay, selector = _replay()
    _write(replay, steps)
    can_start = np.flatnonzero(selector.tree.values() > 0)
    np.testing.assert_array_equal(can_start, np.sort(replay.valid_starts().all()))


def test_new_rows_enter_at_the_largest_priority_and_every_step_of_a_sequence_is_visited():
    replay, selector = _replay(streams=1, capacity=30, seq_len=4)
    _write(replay, 12)
    rows = replay.rows_of(np.array([2, 3]))                    # overlapping: rows 3-5 are in both
    loss = np.arange(8, dtype=float).reshape(2, 4) * 10.0
    selector.update(np.array([2, 3]), {"rows": rows, "wm_loss": loss})
    assert selector.visits[2] == 1 and selector.visits[3:6].tolist() == [2, 2, 2] and selector.visits[6] == 1
    config = selector.config
    # a row replayed twice in one batch keeps its latest loss (here the second sequence's)
    assert selector.priority[4] == pytest.approx(config.priority(2, 50.0))
    assert selector.priority[2] == pytest.approx(config.priority(1, 0.0))
    assert selector.tree.values([4])[0] == selector.priority[4]
    top = selector.priority.max()
    assert selector.max_priority == top
    _write(replay, 1)                                           # row 12: the largest priority so far
    assert selector.priority[12] == top and selector.visits[12] == 0


def test_curious_replay_needs_the_rows_and_the_loss():
    _, selector = _replay()
    with pytest.raises(ValueError, match=r"needs the feedback 'rows' and 'wm_loss'"):
        selector.update(np.arange(2), {"wm_loss": np.zeros((2, 8))})


def test_unvisited_and_badly_predicted_steps_are_drawn_more_often_in_a_run():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0)
    selector = CuriousReplaySelector(2, config.capacity // 2, config.seq_len)
    agent = DreamerAgent(vec(Chain), config, 0, selector=selector)
    agent.learn(400, FakeRecorder())
    valid = agent.replay.valid_starts().all()
    visits = selector.visits[valid]
    assert visits.max() > 0
    # the sampling mass follows the priority: c·β^visits dominates, so the least visited rows carry the most
    mass = selector.tree.values(valid)
    assert mass[visits == visits.min()].mean() > mass[visits == visits.max()].mean()


# ------------------------------------------------------------------------------------------------ the agent
def test_dreamerv3_cr_runs_through_the_runner_and_resumes_identically(tmp_path):
    from otta_lib.agents import get_family
    from otta_lib.experiments.presets import sweep

    spec = next(s for s in sweep("worldcloner", "smoke") if s.agent == "dreamerv2" and s.novelty == "LavaProof")
    spec = replace(spec, agent="dreamerv3-cr", agent_kwargs={"preset": "smoke", "train_ratio": 8.0})
    config = spec.agent_config()
    assert config.options == {"cr_c": 1e4, "cr_beta": 0.7, "cr_alpha": 0.7, "cr_eps": 0.01}
    built = get_family(spec.agent).build(spec, config)
    assert isinstance(built.agent.replay.selector, CuriousReplaySelector)
    built.close()
    assert_resumes_identically(spec, tmp_path)


def assert_resumes_identically(spec, tmp_path):
    """``spec``'s run, killed after its first checkpoint and resumed, gives the uninterrupted run's table (the
    selector's state is in the checkpoint)."""
    import pandas as pd

    from otta_lib.agents import base
    from otta_lib.experiments import runner

    straight = runner.train(spec, progress=False)
    assert straight["world_model_updates"].max() > 0
    checkpoint = base.Checkpoint(tmp_path / "run.ckpt", 500)
    with pytest.raises(KeyboardInterrupt):
        _train_until(spec, checkpoint, kill_at=900)
    resumed = runner.train(spec, progress=False, checkpoint=checkpoint)
    columns = [c for c in straight.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(resumed[columns], straight[columns], check_exact=True)


def _train_until(spec, checkpoint, kill_at):
    """runner.train, interrupted by a KeyboardInterrupt once the run passes ``kill_at`` env steps."""
    from otta_lib.experiments import recording, runner

    step = recording.EpisodeRecorder.step

    def killing(self, env_step, *args, **kwargs):
        step(self, env_step, *args, **kwargs)
        if env_step >= kill_at:
            raise KeyboardInterrupt
    original, recording.EpisodeRecorder.step = recording.EpisodeRecorder.step, killing
    try:
        runner.train(spec, progress=False, checkpoint=checkpoint)
    finally:
        recording.EpisodeRecorder.step = original
