"""otta counts for itself: an external agent's training env is metered, its reports are checked against the meter,
and the episode table is made from what the env did, never from what the agent says it did.

Runs are tiny (a 5x5 lava maze, 192 env steps, 12-step episodes), a few seconds each.
"""

from __future__ import annotations

import re
import textwrap

import numpy as np
import pytest

from otta_lib.agents import external
from otta_lib.experiments.runner import execute
from otta_lib.experiments.spec import RunSpec

PROBE = """
    import numpy as np

    class Probe:
        def __init__(self, task):
            self.venv, self.task = task.venv, task
            self.calls = 0

        def learn(self, total_steps, recorder):
            venv = self.venv
            venv.seed(self.task.seed)
            venv.reset()
            steps = 0
            while steps < total_steps:
                actions = np.zeros(venv.num_envs, dtype=np.int64)
                {before_step}
                _, rewards, dones, infos = venv.step(actions)
                steps += venv.num_envs
                self.calls += 1
                {report}

        def act(self, observation, state, deterministic):
            return 0, None

        def updates(self):
            return {{"policy_updates": 0}}

    def make(task):
        return Probe(task)
"""
HONEST = "recorder.step(steps, rewards, dones, infos, venv.phase)"


def probe(tmp_path, report=HONEST, before_step="pass", name="probe.py") -> str:
    path = tmp_path / name  # a file is imported once per process: a new body needs a new file
    path.write_text(textwrap.dedent(PROBE.format(report=report, before_step=before_step)))
    return f"{path}:make"


def spec_of(reference: str, **changes) -> RunSpec:
    values = dict(experiment="evaluate", novelty="LavaNotSafe", size=5, pre_steps=96, post_steps=96, n_envs=2,
                  eval_every=0, eval_episodes=1, max_episode_steps=12, scale="smoke", agent="external",
                  agent_kwargs={"factory": reference, "name": "probe"})
    return RunSpec(**{**values, **changes})


def failure(spec) -> str:
    """The last traceback line of ``spec``'s run, which must have failed."""
    table, manifest = execute(spec, progress=False)
    assert table is None and manifest["status"] == "failed", f"the run was stored as {manifest['status']}"
    return manifest["traceback"].strip().splitlines()[-1]


def built(spec):
    """The external agent of ``spec`` and the training env its factory was given."""
    agent = external.build(spec, spec.agent_config())
    return agent, agent.agent.task.venv


# ------------------------------------------------------------------------------------------ the agent's counts
@pytest.mark.parametrize("report, match", [
    # the probe: honest for 120 real steps, then claims the whole budget
    ("recorder.step(steps if steps < 120 else total_steps, rewards, dones, infos, venv.phase)\n"
     "                if steps == 120:\n                    return",
     r"reported env_step 192 after its vector env had made 120 env steps"),
    ("recorder.step(total_steps, rewards, dones, infos, venv.phase)",
     r"reported env_step 192 after its vector env had made 2 env steps"),
    ("recorder.step(steps * 2, rewards, dones, infos, venv.phase)",
     r"reported env_step 4 after its vector env had made 2 env steps"),
])
def test_a_run_whose_reported_env_steps_disagree_with_the_env_fails_naming_both_counts(tmp_path, report, match):
    last = failure(spec_of(probe(tmp_path, report)))
    assert last.startswith("otta_lib.agents.external.ProtocolError") and re.search(match, last), last


def test_inflated_rewards_and_episode_ends_are_refused(tmp_path):
    # the probe: reward 1e9 and done on every step gave 1,030 training episodes of return 1e9
    report = "recorder.step(steps, rewards * 0 + 1e9, dones | True, infos, venv.phase)"
    last = failure(spec_of(probe(tmp_path, report)))
    assert "reported rewards [1e+09, 1e+09] at env step 2, but the env returned [0, 0]" in last, last
    report = "recorder.step(steps, rewards, dones | True, infos, venv.phase)"
    last = failure(spec_of(probe(tmp_path, report, name="dones.py")))
    assert "reported dones [True, True] at env step 2, but the env returned [False, False]" in last, last


def test_a_wrong_phase_is_refused(tmp_path):
    last = failure(spec_of(probe(tmp_path, "recorder.step(steps, rewards, dones, infos, 1)")))
    assert "reported phase 1 at env step 2, but the env was in phase 0" in last, last


def test_the_episode_table_is_made_from_what_the_env_returned(tmp_path):
    # forged infos: every episode "post", even those that ended before the injection
    report = "recorder.step(steps, rewards, dones, [dict(phase='post') for _ in infos], venv.phase)"
    spec = spec_of(probe(tmp_path, report))
    table, manifest = execute(spec, progress=False)
    assert manifest["status"] == "finished", manifest.get("traceback")
    train = table[~table["eval"]]
    assert set(train[train["env_step"] <= spec.pre_steps]["phase"]) == {"pre"}
    assert set(train[train["env_step"] > spec.pre_steps + spec.max_episode_steps]["phase"]) == {"post"}


@pytest.mark.parametrize("report, match", [
    ("if self.calls % 2 == 0:\n                    recorder.step(steps, rewards, dones, infos, venv.phase)",
     r"called venv\.step 2 times since its last recorder\.step"),
    ("recorder.step(steps, rewards, dones, infos, venv.phase)\n"
     "                recorder.step(steps, rewards, dones, infos, venv.phase)",
     r"called recorder\.step again without a venv\.step since its last report"),
])
def test_every_step_is_reported_exactly_once(tmp_path, report, match):
    last = failure(spec_of(probe(tmp_path, report)))
    assert re.search(match, last), last


def test_a_refusal_the_agent_swallows_still_fails_the_run(tmp_path):
    report = ("try:\n                    recorder.step(total_steps, rewards, dones, infos, venv.phase)\n"
              "                except Exception:\n                    pass")
    last = failure(spec_of(probe(tmp_path, report)))
    assert "reported env_step 192 after its vector env had made 2 env steps" in last, last
    before = "try:\n                    venv.step(np.full(venv.num_envs, 2.7))\n" \
             "                except Exception:\n                    pass"
    last = failure(spec_of(probe(tmp_path, before_step=before, name="actions.py")))
    assert "action 2.7 of sub-env 0 is not in Discrete(7)" in last, last


# ------------------------------------------------------------------------------------------------- the actions
@pytest.mark.parametrize("actions, match", [
    (np.array([2.7, 0.0]), r"action 2\.7 of sub-env 0 is not in Discrete\(7\)"),
    ([1, 2.7], r"action 2\.7 of sub-env 1 is not in Discrete\(7\)"),
    ([True, False], r"action True of sub-env 0 is not in Discrete\(7\)"),
    (np.array([0, 7]), r"action 7 of sub-env 1 is not in Discrete\(7\)"),
    (np.array([-1, 0]), r"action -1 of sub-env 0 is not in Discrete\(7\)"),
    (np.zeros(3, dtype=int), r"3 actions for 2 sub-envs"),
    (5, r"the scalar 5 for 2 sub-envs"),
])
def test_an_action_outside_the_action_space_is_refused(tmp_path, actions, match):
    agent, venv = built(spec_of(probe(tmp_path)))
    try:
        venv.reset()
        with pytest.raises(external.ProtocolError, match=match):
            venv.step(actions)
        obs, rewards, dones, infos = venv.step(np.array([0, 1]))  # integer actions of the space still work
        assert rewards.shape == (2,)
    finally:
        agent.close()


def test_a_continuous_action_outside_its_box_is_refused(tmp_path):
    spec = spec_of(probe(tmp_path), novelty="CartpolePoleLengthIncrease", size=None, max_episode_steps=None,
                   pre_steps=2000, post_steps=2000)
    agent, venv = built(spec)
    try:
        venv.reset()
        for actions, match in ((np.full((2, 1), 2.0), r"action \[2\.\] of sub-env 0 is not in Box\(-1\.0, 1\.0"),
                               (np.array([[0.0], [np.nan]]), r"action \[nan\] of sub-env 1 is not in Box"),
                               (np.zeros(2), r"actions of shape \(2,\) for 2 sub-envs of Box"),
                               (np.array([[True], [False]]), r"action \[ True\] of sub-env 0 is not in Box")):
            with pytest.raises(external.ProtocolError, match=match):
                venv.step(actions)
        venv.step(np.array([[0.5], [-1.0]]))  # float64 within the bounds is an action of the space
    finally:
        agent.close()


# ---------------------------------------------------------------------------------------------- the meter
def test_the_agent_cannot_move_the_env_behind_the_meter(tmp_path):
    agent, venv = built(spec_of(probe(tmp_path)))
    try:
        assert not hasattr(venv, "venv") and venv.unwrapped is venv  # no public way to the unmetered env
        venv.reset()
        for method in ("step", "reset", "set_next_phase"):
            with pytest.raises(external.ProtocolError, match=rf"env_method\({method!r}\) would .* behind otta's count"):
                venv.env_method(method, 0)
        with pytest.raises(external.ProtocolError, match=r"set_attr\('max_steps'\)"):
            venv.set_attr("max_steps", 10**6)
        assert venv.get_attr("max_steps") == [12, 12]  # reading is fine
    finally:
        agent.close()

