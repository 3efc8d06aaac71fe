"""Chapter 3's presets: the small DoorKeyChange source is long enough for PPO to converge before the injection."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from otta_lib.experiments.presets import sweep

PILOT = Path(__file__).resolve().parent.parent / "data/pilots/ppo-doorkey-budget/runs"


@pytest.mark.parametrize("experiment", ["novgrid", "worldcloner"])
def test_the_doorkey_source_budget_covers_every_converging_seed_of_ppos_budget_pilot(experiment):
    """The thesis injects after every agent converged: the small DoorKeyChange source is at least the steps at which
    the slowest seed of the PPO budget pilot that converged at all reached the bar (data/pilots/ppo-doorkey-budget)."""
    records = [json.loads(p.read_text()) for p in sorted(PILOT.glob("s*.json"))]
    reached = [r["reached_step"] for r in records if r["reached_step"] is not None]
    assert len(records) == 10 and len(reached) == 9
    spec = next(s for s in sweep(experiment, "small") if s.agent == "ppo" and s.novelty == "DoorKeyChange")
    assert spec.pre_steps >= max(reached)
    assert len({s.seed for s in sweep(experiment, "small")}) == 10


def test_every_small_novgrid_seed_runs_the_same_ppo():
    specs = sweep("novgrid", "small")
    assert {s.agent for s in specs} == {"ppo"}
    assert len({(s.n_envs, s.pre_steps, s.post_steps, tuple(sorted(s.agent_kwargs.items()))) for s in specs}) == 1
