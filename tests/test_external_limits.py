"""A run of an external agent has a wall-clock limit (``otta evaluate --run-timeout``): a hung agent is ended, its
run stored as failed with the reason, and the sweep's claim on it released."""

from __future__ import annotations

import os
import signal
import textwrap
import time

import pytest

from otta_lib import cli
from otta_lib.agents import deadline
from otta_lib.experiments import storage
from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.spec import RunSpec

# act() sleeps 20 s once (so that, without a limit, the run still ends, just late) and swallows Exceptions: the
# limit must not be one an agent's `except Exception` can catch.
SLEEPY = """
    import time

    import numpy as np

    class Sleepy:
        def __init__(self, task):
            self.venv, self.task, self.slept = task.venv, task, False

        def learn(self, total_steps, recorder):
            self.venv.seed(self.task.seed)
            self.venv.reset()
            for steps in range(self.venv.num_envs, total_steps + 1, self.venv.num_envs):
                _, rewards, dones, infos = self.venv.step(np.zeros(self.venv.num_envs, dtype=np.int64))
                recorder.step(steps, rewards, dones, infos, self.venv.phase)

        def act(self, observation, state, deterministic):
            if not self.slept:
                self.slept = True
                try:
                    time.sleep(20)
                except Exception:
                    pass
            return 0, None

        def updates(self):
            return {"policy_updates": 0}

    def make(task):
        {make}
        return Sleepy(task)
"""


def sleepy(tmp_path, make="pass") -> str:
    path = tmp_path / "sleepy.py"
    path.write_text(textwrap.dedent(SLEEPY.replace("{make}", make)))
    return f"{path}:make"


def spec_of(reference: str) -> RunSpec:
    return RunSpec(experiment="evaluate", novelty="LavaNotSafe", size=5, pre_steps=96, post_steps=96, n_envs=2,
                   eval_every=48, eval_episodes=1, max_episode_steps=12, scale="smoke", agent="external",
                   agent_kwargs={"factory": reference, "name": "sleepy"})


def test_a_hung_act_is_ended_by_the_run_timeout_and_stored_as_failed(tmp_path, monkeypatch):
    monkeypatch.setenv(deadline.ENV_VAR, "1.5")
    spec, out = spec_of(sleepy(tmp_path)), tmp_path / "runs"
    start = time.monotonic()
    report = run_sweep([spec], out, progress=False)
    assert time.monotonic() - start < 15, "the limit did not end the sleeping act()"
    why = report.failed[spec.run_id]
    assert "agent 'sleepy'" in why and "ran past its run's wall-clock limit of 1.5 s" in why and "in act()" in why
    manifest = storage.read_manifest(out, spec.run_id)
    assert manifest["status"] == "failed" and "--run-timeout" in manifest["traceback"]
    assert not list(out.glob(".*.claim"))  # the claim is released: another sweep may take the run at once
    claim = storage.RunClaim.take(out, spec.run_id)
    assert claim is not None
    claim.release()


def test_a_hung_factory_is_one_line_from_the_cli(tmp_path, capsys):
    reference = sleepy(tmp_path, make="time.sleep(20)")
    start = time.monotonic()
    code = cli.main(["evaluate", reference, "--suite", "smoke", "--out", str(tmp_path / "out"), "--run-timeout", "1",
                     "--no-progress"])
    assert code == 2 and time.monotonic() - start < 15
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ran past its run's wall-clock limit of 1 s" in err and "in make()" in err
    assert os.environ.get(deadline.ENV_VAR) is None  # evaluate's limit does not outlive it


@pytest.mark.parametrize("text, seconds", [("90", 90.0), ("2.5s", 2.5), ("30m", 1800.0), ("12h", 43200.0),
                                           ("none", None)])
def test_run_timeouts_read_as_durations(text, seconds):
    assert deadline.parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["0", "-5", "abc", "5d", "nan", "inf", ""])
def test_a_bad_run_timeout_is_refused_naming_it(text, capsys):
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "x.py:make", "--run-timeout", text])
    assert f"--run-timeout: {text!r}" in capsys.readouterr().err


def test_the_default_limit_is_generous():
    assert deadline.parse_duration(deadline.DEFAULT) >= 6 * 3600


def test_the_limit_interrupts_a_busy_loop_and_leaves_no_timer_behind():
    before = signal.getsignal(signal.SIGALRM)
    limit = deadline.RunDeadline(0.2, "agent 'x'")
    with pytest.raises(deadline.RunTimeoutError, match=r"agent 'x' ran past .* of 0\.2 s in busy\(\)"):
        with limit.inside("learn()"), limit.inside("busy()"):
            while True:
                pass
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0) and signal.getsignal(signal.SIGALRM) is before
    with pytest.raises(deadline.RunTimeoutError, match="in learn()"):  # once passed, no call starts
        with limit.inside("learn()"):
            pass


def test_a_swallowed_strike_strikes_again():
    limit = deadline.RunDeadline(0.2, "agent 'x'")
    start = time.monotonic()
    with pytest.raises(deadline.RunTimeoutError):
        with limit.inside("learn()"):
            for _ in range(2):
                try:
                    time.sleep(5)
                except BaseException:  # noqa: BLE001 -- an agent that swallows everything
                    pass
            time.sleep(5)
    assert time.monotonic() - start < 4  # three strikes, a second apart


def test_no_limit_arms_nothing():
    with deadline.RunDeadline(None, "agent 'x'").inside("learn()"):
        assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
