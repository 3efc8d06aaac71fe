"""WorldCloner's modes (learning → frozen → adapting): when it may freeze, that it never re-freezes after a
detection (Algorithm 6.2's ``PostNov ← PostNov OR Detect``), and the per-run record of steps spent in each mode.

Most scenarios run on LavaShortcutMaze-6x6 with ``max_episode_steps=2``: the goal is three steps from the start,
so every episode returns 0 -- the situation in which the plateau test used to declare convergence.
"""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from otta_lib.agents.worldcloner.agent import WorldClonerConfig, make_worldcloner, policy_converged
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import train

# 3 envs × 128 steps = 384 real steps per rollout, 6 minibatches of 64, one epoch: 6 gradient steps per update.
SMOKE_KW = {"n_steps": 128, "batch_size": 64, "n_epochs": 1, "rule_patience": 1}
ROLLOUT = 128 * 3
GRADS_PER_REAL_UPDATE = 6


def zero_return_spec(pre_rollouts=5, post_rollouts=5, **kwargs):
    """LavaHurts on the 6×6 maze where no episode can reach the goal (2 steps; the goal is 3 away)."""
    base = sweep("novgrid", "smoke")[0]
    return replace(base, novelty="LavaHurts", env=None, size=6, agent="worldcloner", n_envs=3,
                   pre_steps=pre_rollouts * ROLLOUT, post_steps=post_rollouts * ROLLOUT, max_episode_steps=2,
                   eval_every=0, agent_kwargs={**SMOKE_KW, **kwargs})


class GradientTrace:
    """Records the model's gradient-step count at the end of every rollout (after its update)."""

    def __init__(self, model):
        self.counts = []
        original = model.train

        def train():
            original()
            self.counts.append(model.gradient_steps)
        model.train = train


def _learn(spec, frozen_at_start=False):
    torch.set_num_threads(1)
    venv, model, monitor = make_worldcloner(spec, spec.agent_config().ppo, spec.agent_config().worldcloner,
                                            {"max_steps": spec.max_episode_steps})
    trace = GradientTrace(model)
    if frozen_at_start:
        model.learning = False  # a caller hands over a "converged" policy: rules empty, detector watching
    try:
        model.learn(total_timesteps=spec.total_steps, callback=monitor)
    finally:
        venv.close()
    return model, monitor, trace


# -- convergence needs a plateau and a floor ---------------------------------------------------------------------

def test_a_return_of_zero_is_not_convergence():
    config = WorldClonerConfig()
    assert not policy_converged([0.0] * 5, config)
    assert not policy_converged([0.0] * 50, config)


def test_a_plateau_above_the_floor_is_convergence():
    config = WorldClonerConfig()
    assert policy_converged([0.90, 0.902, 0.901, 0.903, 0.9], config)


def test_a_slow_rise_below_the_floor_is_not_convergence():
    config = WorldClonerConfig()
    slow = [0.05 + 0.0001 * i for i in range(5)]  # a rise far below 1% of the first value: the old test said yes
    assert not policy_converged(slow, config)


def test_every_rollout_of_the_window_must_clear_the_floor():
    config = WorldClonerConfig(convergence_floor=0.8)
    assert not policy_converged([0.79, 0.795, 0.795, 0.79, 0.79], config)
    assert not policy_converged([0.9, 0.9, 0.79, 0.9, 0.9], config)


def test_a_rise_beyond_the_tolerance_is_not_a_plateau():
    config = WorldClonerConfig(plateau_tolerance=0.01)
    assert not policy_converged([0.85, 0.86, 0.87, 0.88, 0.89], config)


def test_too_few_rollouts_are_not_a_plateau():
    config = WorldClonerConfig(plateau_rollouts=5)
    assert not policy_converged([0.95] * 4, config)


def test_a_floor_of_zero_restores_the_plateau_only_test():
    assert policy_converged([0.0] * 5, WorldClonerConfig(convergence_floor=0.0))


@pytest.mark.parametrize("field, bad", [("convergence_floor", -0.1), ("convergence_floor", 1.5),
                                        ("convergence_floor", True), ("detection_window", 0),
                                        ("detection_window", 2.5), ("plateau_tolerance", -0.01)])
def test_bad_convergence_and_window_settings_are_refused(field, bad):
    with pytest.raises(ValueError, match=field):
        WorldClonerConfig(**{field: bad})


def test_a_policy_that_never_reaches_the_goal_keeps_learning():
    """Every episode returns 0: the old plateau test froze the policy after 100 episodes and 5 rollouts."""
    spec = zero_return_spec()
    model, monitor, trace = _learn(spec)
    assert model.learning
    assert len(trace.counts) == 10
    assert np.all(np.diff([0, *trace.counts]) == GRADS_PER_REAL_UPDATE)  # an update after every rollout


# -- once a novelty is detected the agent keeps adapting -----------------------------------------------------------

def test_after_a_detection_the_agent_never_freezes_again():
    """Frozen from the start with an empty rule model, the detector fires within a few episodes; from then on every
    rollout ends in an update, although the return stays 0 (the old code froze again after 5 flat rollouts)."""
    spec = zero_return_spec()
    model, monitor, trace = _learn(spec, frozen_at_start=True)
    assert len(monitor.detections) == 1
    detected_at = monitor.detections[0]["env_step"]
    assert detected_at < 2 * ROLLOUT
    assert model.learning and model.imagining
    steps = np.diff([0, *trace.counts])
    first = detected_at // ROLLOUT  # the rollout in which it fired ends in the first update
    assert np.all(steps[:first] == 0)
    assert np.all(steps[first:] > 0), steps   # mixed updates: real and imagined columns


def test_the_latch_not_the_floor_keeps_it_adapting():
    """With the floor at 0 a flat return of 0 *is* convergence, yet after a detection the agent adapts on."""
    spec = zero_return_spec(convergence_floor=0.0)
    model, monitor, trace = _learn(spec, frozen_at_start=True)
    config = spec.agent_config().worldcloner
    assert len(monitor.returns) > 500 and not any(monitor.returns)   # a flat 0 all along ...
    assert policy_converged([0.0] * config.plateau_rollouts, config)   # ... which the plateau test calls converged
    assert model.learning and monitor.mode == "adapting"
    assert np.all(np.diff([0, *trace.counts])[monitor.detections[0]["env_step"] // ROLLOUT:] > 0)


def test_a_detection_without_imagination_keeps_learning_on_real_data():
    """mix_ratio = 1 means no imagined columns: a detection used to crash on starting imagination."""
    spec = zero_return_spec(mix_ratio=1.0)
    model, monitor, trace = _learn(spec, frozen_at_start=True)
    assert len(monitor.detections) == 1 and monitor.mode == "adapting"
    assert not model.imagining and model.learning
    assert np.diff([0, *trace.counts])[-1] == GRADS_PER_REAL_UPDATE


# -- steps in each mode, per run ------------------------------------------------------------------------------------

def test_mode_steps_add_up_and_switches_are_logged():
    spec = zero_return_spec(convergence_floor=0.0)  # freezes at a flat 0 after a few rollouts
    model, monitor, trace = _learn(spec)
    log = monitor.mode_log
    assert sum(log.steps.values()) == model.num_timesteps == spec.total_steps
    switches = log.switches
    assert switches[0] == {"env_step": 0, "from": None, "to": "learning", "reason": "start"}
    assert switches[1]["from"] == "learning" and switches[1]["to"] == "frozen"
    assert switches[1]["env_step"] % ROLLOUT == 0  # freezing happens at a rollout's end
    assert log.steps["learning"] == switches[1]["env_step"]
    # the timeline reproduces the counters
    through = log.steps_through(np.array([model.num_timesteps]))
    assert {m: int(v[0]) for m, v in through.items()} == log.steps


def test_steps_through_splits_a_timeline():
    from otta_lib.agents.worldcloner.agent import ModeLog
    log = ModeLog()
    log.switch(0, "learning", "start")
    log.switch(300, "frozen", "converged")
    log.switch(450, "adapting", "detection")
    got = log.steps_through(np.array([0, 100, 300, 400, 450, 1000]))
    assert got["learning"].tolist() == [0, 100, 300, 300, 300, 300]
    assert got["frozen"].tolist() == [0, 0, 0, 100, 150, 150]
    assert got["adapting"].tolist() == [0, 0, 0, 0, 0, 550]


def test_mode_after_an_env_step_is_the_mode_of_the_next_step():
    from otta_lib.agents.worldcloner.agent import ModeLog
    log = ModeLog()
    log.switch(0, "learning", "start")
    log.switch(300, "frozen", "converged")
    log.switch(450, "adapting", "detection")
    # a switch at k: steps 1..k in the old mode, k + 1 on in the new one
    assert [log.mode_after(k) for k in (0, 299, 300, 449, 450, 10**6)] == [
        "learning", "learning", "frozen", "frozen", "adapting", "adapting"]
    with pytest.raises(ValueError, match="no switches"):
        ModeLog().mode_after(0)
    late = ModeLog()
    late.switch(10, "learning", "start")
    with pytest.raises(ValueError, match="env_step 5 precedes"):
        late.mode_after(5)


def test_a_mode_log_round_trips_through_its_record():
    from otta_lib.agents.worldcloner.agent import ModeLog
    log = ModeLog()
    log.switch(0, "learning", "start")
    log.count(300)
    log.switch(300, "frozen", "converged")
    log.count(20)
    back = ModeLog.from_dict(json.loads(json.dumps(log.as_dict())))
    assert back.as_dict() == log.as_dict() and back.mode == "frozen"
    with pytest.raises(ValueError, match=r"unknown WorldCloner mode\(s\) \['sleeping'\]"):
        ModeLog.from_dict({"steps": {"sleeping": 1}, "switches": []})


def test_the_episode_table_and_manifest_carry_the_mode_steps(tmp_path):
    from otta_lib.experiments import storage
    from otta_lib.experiments.runner import run
    spec = zero_return_spec(pre_rollouts=8, post_rollouts=4, convergence_floor=0.0)
    assert run(spec, tmp_path, progress=False) == "finished"
    manifest = storage.read_manifest(tmp_path, spec.run_id)
    table = storage.read_shard(storage.shard_path(tmp_path, spec.run_id))
    modes = manifest["modes"]
    assert set(modes["steps"]) == {"learning", "frozen", "adapting"}
    assert sum(modes["steps"].values()) == spec.total_steps
    assert modes["switches"][0]["to"] == "learning"
    train_rows = table[~table["eval"]]
    columns = ["steps_learning", "steps_frozen", "steps_adapting"]
    assert (train_rows[columns].sum(axis=1) == train_rows["env_step"]).all()
    assert (train_rows[columns].diff().fillna(0) >= 0).all().all()  # cumulative
    assert all(table[c].dtype == np.int64 for c in columns)
    assert modes["steps"]["frozen"] > 0


def test_same_spec_same_mode_record():
    spec = zero_return_spec(pre_rollouts=4, post_rollouts=4, convergence_floor=0.0)
    a, b = train(spec, progress=False), train(spec, progress=False)
    assert a.attrs["modes"] == b.attrs["modes"]
    assert a.drop(columns="wall_s").equals(b.drop(columns="wall_s"))


# -- a detection says what it fired on ------------------------------------------------------------------------------

def test_a_detection_records_the_transition_it_fired_on_in_feature_names():
    """An empty rule model predicts nothing: the detection names the action, the state and what changed."""
    spec = zero_return_spec()
    model, monitor, _ = _learn(spec, frozen_at_start=True)
    fired = monitor.detections[0]["transition"]
    assert fired["predicted"] is None and fired["rule_id"] is None
    assert fired["action"] in ("left", "right", "forward", "pickup", "drop", "toggle", "done")
    assert set(fired["state"]) == set(monitor.rules.feature_names)
    assert set(fired["observed_change"]) <= set(monitor.rules.feature_names)


def test_a_wrong_prediction_is_recorded_feature_by_feature():
    """A rule that predicted the wrong effect: the record lists exactly the features that differ, both values."""
    from otta_lib.agents.worldcloner.detection import NoveltyDetector
    from otta_lib.agents.worldcloner.agent import WorldClonerMonitor
    from otta_lib.agents.worldcloner.rules import RuleModel

    rules = RuleModel.for_names(["agent_x", "agent_y", "agent_dir", "terminated", "reached_goal"])
    monitor = WorldClonerMonitor(rules, WorldClonerConfig(), NoveltyDetector())
    state, predicted, observed = np.array([1, 1, 0, 0, 0]), np.array([2, 1, 0, 0, 0]), np.array([1, 1, 0, 1, 0])
    record = monitor._transition_record(state, 2, observed, predicted, 7)
    assert record["action"] == "forward" and record["rule_id"] == 7 and record["predicted"] == "differs"
    assert record["differs"] == {"agent_x": {"predicted": 2, "observed": 1}, "terminated": {"predicted": 0, "observed": 1}}
