"""Issue 33's seeded pilot (data/pilots/dreamer-small): the committed table is what its analysis computes from the
committed runs, and the goal's verdict is decided only when the seeds still to run cannot change it."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

PILOT = Path(__file__).resolve().parent.parent / "data/pilots/dreamer-small"


@pytest.fixture(scope="module")
def analyse():
    sys.path.insert(0, str(PILOT))       # analyse.py imports its sibling pilot.py
    try:
        spec = importlib.util.spec_from_file_location("dreamer_small_analyse", PILOT / "analyse.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:  # leave no pilot folder on the path and no module named "pilot" behind
        sys.path[:] = [entry for entry in sys.path if entry != str(PILOT)]
        sys.modules.pop("pilot", None)


@pytest.mark.parametrize("within, seeds, cpu, verdict", [
    (4, 4, 29.0, "met"),            # a fifth seed cannot undo 4 of 4
    (3, 5, 24.8, "not met"),        # every seed run, one short
    (0, 2, 20.0, "not met"),        # even 3 more successes make only 3
    (1, 2, 20.0, "undecided"),      # 3 more successes would make 4
    (0, 0, 0.0, "undecided"),
    (5, 5, 30.1, "not met"),        # over the CPU goal, however many seeds learn
    (5, 5, 30.0, "met"),
])
def test_the_goal_is_decided_only_when_the_remaining_seeds_cannot_change_it(analyse, within, seeds, cpu, verdict):
    assert analyse.goal_verdict(within, seeds, cpu) == verdict


@pytest.mark.parametrize("within, seeds", [(3, 2), (-1, 2), (2, 6)])
def test_an_impossible_count_is_refused(analyse, within, seeds):
    with pytest.raises(ValueError, match=f"within={within}, seeds={seeds}"):
        analyse.goal_verdict(within, seeds, 10.0)


def test_the_committed_table_is_what_the_analysis_computes_from_the_committed_runs(analyse):
    ppo, runs = analyse.ppo_table(), analyse.runs_table()
    computed = analyse.summary(runs, ppo)
    committed = pd.read_csv(PILOT / "table.csv")
    assert list(computed.columns) == list(committed.columns)
    pd.testing.assert_frame_equal(computed.reset_index(drop=True), committed, check_dtype=False)


def test_the_preset_meets_the_goal_on_doorkey_and_its_misses_are_recorded(analyse):
    """DreamerV3 small (candidate lr10-r32) is the preset chapters 5 and 6 run; the README's verdicts are the table's."""
    table = pd.read_csv(PILOT / "table.csv").set_index(["candidate", "task"])
    assert table.loc[("lr10-r32", "doorkey"), "goal"] == "met"
    assert table.loc[("lr10-r32", "lava"), "goal"] == "not met"
    assert table.loc[("lr10-r32", "cartpole"), "goal"] == "not met"
    assert np.isinf(table.loc[("lr10-r32", "cartpole"), "median_reached_step"])
