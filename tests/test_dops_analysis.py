"""Chapter 5's analysis (otta_lib.dops_analysis) against hand-computed values on synthetic runs: per-run metrics
with the task's best source plateau as the reference, the censoring of failures, DOPS against a baseline task by
task (a missing side a NaN row), the spread comparison, the diagnostics read from episode tables and manifests,
the benchmark file, and what the study's tables and sentences say about a partial sweep."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from otta_lib import dops_analysis as D
from otta_lib import stats
from otta_lib.agents.dreamer.diagnostics import REPLAY_DIAGNOSTICS, ReplayRecord
from otta_lib.experiments.presets import DOPS_AGENTS, sweep

L = 10          # steps per synthetic episode
PRE = 20        # source episodes: the injection is at env step 200


def episodes(pre, post, *, old=0.0, run_id="r", agent="dops", novelty="DoorKeyChange", seed=0):
    """One run: ``pre`` then ``post`` training returns, ``L`` steps each, and the stochastic evaluation at the
    injection (return ``old``), before any post-novelty update."""
    rows, step = [], 0
    for i, (phase, r) in enumerate([("pre", r) for r in pre] + [("post", r) for r in post]):
        step += L
        rows.append(dict(episode=i, env_step=step, phase=phase, ret=float(r), length=L, policy_updates=i,
                         eval=False, eval_mode=""))
    rows.append(dict(episode=10_000, env_step=L * len(pre), phase="post", ret=float(old), length=L,
                     policy_updates=len(pre) - 1, eval=True, eval_mode="stochastic"))
    table = pd.DataFrame(rows)
    for col, val in dict(run_id=run_id, experiment="dops", env_id="NovGrid/DoorKeyChange-6x6-v0", novelty=novelty,
                         agent=agent, seed=seed, scale="smoke", wall_s=0.0).items():
        table[col] = val
    return table


def spec(run_id, agent, novelty="DoorKeyChange", seed=0, pre=PRE * L, post=30 * L):
    return SimpleNamespace(run_id=run_id, novelty=novelty, agent=agent, seed=seed, pre_steps=pre, post_steps=post,
                           is_control=False)


@pytest.fixture
def study():
    """DOPS learns the source (plateau 1) and adapts; DreamerV3 plateaus at 0.25; on a second task nobody learns."""
    tables = {"a": episodes([0.0] * 10 + [1.0] * 10, [0.0] * 5 + [1.0] * 25, run_id="a", agent="dops"),
              "b": episodes([0.0] * 15 + [0.5] * 5, [0.0] * 30, run_id="b", agent="dreamerv3"),
              "c": episodes([0.0] * 20, [0.0] * 30, run_id="c", agent="dops", novelty="LavaProof")}
    specs = {"a": spec("a", "dops"), "b": spec("b", "dreamerv3"), "c": spec("c", "dops", novelty="LavaProof")}
    return tables, specs


def false(value) -> bool:
    """False, as a table holds it (numpy's or Python's), and not None (undefined)."""
    return value is not None and not value


# --------------------------------------------------------------------------------------------------- per run
def test_per_run_metrics_use_the_tasks_best_source_plateau(study):
    tables, specs = study
    per_run = D.per_run_metrics(tables, specs, last_n=10).set_index("run_id")
    a, b, c = per_run.loc["a"], per_run.loc["b"], per_run.loc["c"]
    assert a["source_best"] == b["source_best"] == 1.0
    assert a["converged_source"] and false(b["converged_source"])                # 0.25 < 0.9 x 1.0
    assert a["converged_target"] and false(b["converged_target"])
    # the trailing 10-episode mean first reaches 0.95 of the best plateau when the tenth 1 ends, at step 200
    assert a["convergence_efficiency"] == 200.0 and math.isnan(b["convergence_efficiency"])
    # after the injection (step 200) the tenth 1 of the post phase ends at step 200 + 15 x 10
    assert a["adaptive_efficiency"] == 150.0
    assert a["no_adaptation_performance"] == 0.0 and false(a["old_solution_meets_threshold"])
    assert a["transfer_auc_weighting"] == "curve" and a["pre_steps"] == 200 and a["post_steps"] == 300
    # nobody learned LavaProof: a bar of 0.9 x 0 would pass every run, so none counts as converged
    assert c["source_best"] == 0.0 and false(c["converged_source"]) and false(c["converged_target"])
    assert math.isnan(c["convergence_efficiency"])


def test_per_run_metrics_rows_are_in_the_studys_order(study):
    tables, specs = study
    per_run = D.per_run_metrics(tables, specs, last_n=10)
    assert list(zip(per_run["novelty"], per_run["agent"])) == [("DoorKeyChange", "dreamerv3"),
                                                               ("DoorKeyChange", "dops"), ("LavaProof", "dops")]


def test_per_run_metrics_refuse_bad_input(study):
    tables, specs = study
    with pytest.raises(ValueError, match=r"no spec for run\(s\) \['c'\]"):
        D.per_run_metrics(tables, {k: v for k, v in specs.items() if k != "c"}, last_n=10)
    with pytest.raises(ValueError, match="last_n must be a positive int, got 0"):
        D.per_run_metrics(tables, specs, last_n=0)
    with pytest.raises(ValueError, match="tables is empty"):
        D.per_run_metrics({}, specs, last_n=10)


# --------------------------------------------------------------------------------------------------- censoring
def frame(values, *, agents=None, tasks=None, source=None, target=None):
    n = len(values)
    return pd.DataFrame({"novelty": tasks or ["T"] * n, "agent": agents or ["dops"] * n, "seed": range(n),
                         "adaptive_efficiency": values, "convergence_efficiency": values, "transfer_auc": values,
                         "converged_source": source or [True] * n, "converged_target": target or [True] * n})


def test_censor_unreached_ranks_a_run_that_never_reached_the_level_last_in_its_task():
    per_run = frame([100.0, np.nan, 300.0, np.nan], tasks=["T", "T", "T", "U"])
    out = D.censor_unreached(per_run, "convergence_efficiency")
    assert out["convergence_efficiency"].tolist() == [100.0, 301.0, 300.0, 1.0]   # U has no finite value: 1
    assert per_run["convergence_efficiency"].isna().sum() == 2                     # a copy
    with pytest.raises(ValueError, match="lower-is-better metric; got 'transfer_auc'"):
        D.censor_unreached(per_run, "transfer_auc")


def test_censor_unadapted_leaves_a_run_whose_target_is_unknown_out():
    per_run = frame([50.0, np.nan, np.nan], target=[True, False, None])
    out = D.censor_unadapted(per_run)
    assert out["adaptive_efficiency"].iloc[:2].tolist() == [50.0, 51.0]            # failed: slower than every adapted
    assert math.isnan(out["adaptive_efficiency"].iloc[2])                          # too short to tell: dropped
    with pytest.raises(ValueError, match=r"no column\(s\) \['converged_target'\]"):
        D.censor_unadapted(per_run.drop(columns="converged_target"))


# --------------------------------------------------------------------------------------------------- comparisons
def test_improvement_over_is_the_score_interval_of_p_dops_beats_the_baseline_with_fewer_steps_better():
    per_run = frame([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 2.5], agents=["dops"] * 3 + ["dreamerv3"] * 3 + ["dreamerv3-cr"])
    out = D.improvement_over(per_run, "adaptive_efficiency", "dreamerv3")
    row = out.iloc[0]
    expected = stats.poi_score_interval(-np.array([1.0, 2.0, 3.0]), -np.array([4.0, 5.0, 6.0]))
    assert row["estimate"] == 1.0 and (row["ci_low"], row["ci_high"]) == (expected["ci_low"], expected["ci_high"])
    assert (row["n_x"], row["n_y"], row["runs_x"], row["runs_y"]) == (3, 3, 3, 3)
    assert row["interval"] == "poi_score" and row["baseline"] == "dreamerv3"
    assert row["conditioned_on"] == "runs that converged on the first task"
    higher = D.improvement_over(per_run, "transfer_auc", "dreamerv3").iloc[0]      # higher is better: reversed
    assert higher["estimate"] == 0.0


def test_improvement_over_gives_a_nan_row_where_a_side_has_no_run_and_applies_the_filter():
    per_run = frame([1.0, 2.0, 3.0, 4.0], agents=["dops", "dops", "dreamerv3", "dreamerv3"],
                    source=[True, False, True, True])
    out = D.improvement_over(per_run, "adaptive_efficiency", "dreamerv3-cr", tasks=["T", "Walker"])
    assert len(out) == 2 and out["estimate"].isna().all()
    assert out[["n_x", "n_y", "runs_x", "runs_y"]].values.tolist() == [[1, 0, 2, 0], [0, 0, 0, 0]]
    filtered = D.improvement_over(per_run, "adaptive_efficiency", "dreamerv3").iloc[0]
    assert (filtered["n_x"], filtered["runs_x"]) == (1, 2)                         # the unconverged DOPS run left out
    everyone = D.improvement_over(per_run, "adaptive_efficiency", "dreamerv3", on=None).iloc[0]
    assert everyone["n_x"] == 2 and everyone["conditioned_on"] == "all runs"
    with pytest.raises(ValueError, match="direction of 'wall_s' unknown"):
        D.improvement_over(per_run.assign(wall_s=1.0), "wall_s", "dreamerv3")
    with pytest.raises(ValueError, match="agent and baseline are both 'dops'"):
        D.improvement_over(per_run, "adaptive_efficiency", "dops")


def test_spread_over_compares_absolute_deviations_from_each_agents_median():
    per_run = frame([10.0, 10.1, 9.9, 0.0, 10.0, 20.0], agents=["dops"] * 3 + ["dreamerv3"] * 3)
    row = D.spread_over(per_run, "transfer_auc", "dreamerv3").iloc[0]
    # DOPS deviates by 0, 0.1, 0.1 and DreamerV3 by 10, 0, 10: of the 9 pairs DOPS lies closer in 6, ties in 1
    assert row["estimate"] == pytest.approx(6.5 / 9)
    assert row["spread_x"] == pytest.approx(0.1) and row["spread_y"] == 10.0
    assert 0 <= row["ci_low"] < row["estimate"] < row["ci_high"] <= 1
    empty = D.spread_over(per_run, "transfer_auc", "dreamerv3-cr").iloc[0]
    assert math.isnan(empty["estimate"]) and math.isnan(empty["spread_x"]) and empty["n_y"] == 0


# --------------------------------------------------------------------------------------------------- curves
def test_phase_curves_smooth_within_the_phase_and_read_the_grid_after_each_episode():
    table = episodes([1.0] * 4, [0.0, 0.5, 1.0])                                  # injection at step 40
    pre = D.phase_curves([table], [0, 15, 20, 40], phase="pre", starts=[0], window=2)
    np.testing.assert_array_equal(pre, [[np.nan, np.nan, 1.0, 1.0]])               # 2 episodes end at 20
    post = D.phase_curves([table], [0, 20, 25, 30], phase="post", starts=[40], window=2)
    np.testing.assert_array_equal(post, [[np.nan, 0.25, 0.25, 0.75]])             # never the source's 1s
    with pytest.raises(ValueError, match="phase must be 'pre'"):
        D.phase_curves([table], [0], phase="target", starts=[0], window=2)
    with pytest.raises(ValueError, match="one start per table"):
        D.phase_curves([table], [0], phase="pre", starts=[], window=2)


def diagnosed(values_by_step):
    """A table whose training episodes end at the given steps, each reading the given diagnostics window."""
    table = episodes([0.0] * len(values_by_step), [])
    table = table[~table["eval"]].reset_index(drop=True)
    table["env_step"] = list(values_by_step)
    for name in REPLAY_DIAGNOSTICS:
        table[name] = [values_by_step[s].get(name, 0.0) for s in values_by_step]
    return table


def test_diagnostic_on_grid_is_the_latest_episodes_window():
    table = diagnosed({10: {"replay_post_share": 0.0}, 20: {"replay_post_share": 0.5},
                       30: {"replay_post_share": 0.8}})
    got = D.diagnostic_on_grid(table, "replay_post_share", [-15, -5, 0, 9, 15], injection_step=15)
    np.testing.assert_array_equal(got, [np.nan, 0.0, 0.0, 0.5, 0.8])
    with pytest.raises(ValueError, match=r"no column\(s\) \['actor_td_q50'\]"):
        D.diagnostic_on_grid(table.drop(columns="actor_td_q50"), "actor_td_q50", [0], injection_step=0)


def test_a_window_read_by_several_episodes_counts_once_before_and_after_the_injection():
    window = {"replay_post_share": 0.2, "actor_td_mean": 1.0}
    table = diagnosed({10: window, 20: window, 30: {"replay_post_share": 0.6, "actor_td_mean": 3.0},
                       40: {"replay_post_share": 0.8, "actor_td_mean": 5.0}})
    assert D.window_rows(table)["env_step"].tolist() == [10, 30, 40]
    summary = D.window_summary(table, injection_step=20).set_index("when")
    assert summary.loc["before", "windows"] == 1 and summary.loc["after", "windows"] == 2
    assert summary.loc["before", "replay_post_share"] == 0.2 and summary.loc["after", "actor_td_mean"] == 4.0
    assert set(REPLAY_DIAGNOSTICS) <= set(summary.columns)
    empty = D.window_summary(table, injection_step=100).set_index("when")
    assert empty.loc["after", "windows"] == 0 and math.isnan(empty.loc["after", "replay_post_share"])


# --------------------------------------------------------------------------------------------------- visits
@pytest.fixture
def visits():
    """A replay of 4 rows: two written at step 0 (pre-novelty), two at step 2 (post-novelty), sampled 2 and 6
    times in all."""
    record = ReplayRecord(4)
    record.on_write(np.array([0, 1]), 0, [0, 0])
    record.on_write(np.array([2, 3]), 2, [1, 1])
    record.on_sample(np.array([[0, 1], [2, 3]]))
    record.on_sample(np.array([[2, 3], [2, 3]]))
    return record.visits_by_age(4, bins=2)                                        # ages 4, 4, 2, 2: width 3


def test_visits_by_age_is_the_summarys_bins_with_visits_per_stored_step(visits):
    frame = D.visits_by_age(visits)
    assert frame["age_lo"].tolist() == [0, 3] and frame["age_hi"].tolist() == [3, 6]
    assert frame["age_mid"].tolist() == [1.5, 4.5]
    assert frame["rows"].tolist() == [2, 2] and frame["post_rows"].tolist() == [2, 0]
    assert frame["visits"].tolist() == [6, 2] and frame["visits_per_row"].tolist() == [3.0, 1.0]
    with pytest.raises(ValueError, match=r"lacks \['total_visits'\]"):
        D.visits_by_age({k: v for k, v in visits.items() if k != "total_visits"})
    with pytest.raises(ValueError, match="does not add up"):
        D.visits_by_age({**visits, "total_visits": 99})
    with pytest.raises(ValueError, match="bins disagree in length"):
        D.visits_by_age({**visits, "rows": [2]})


def test_visits_on_grid_is_exact_at_the_midpoints_and_nan_outside(visits):
    np.testing.assert_array_equal(D.visits_on_grid([visits], [0.0, 1.5, 3.0, 4.5, 6.0]),
                                  [[np.nan, 3.0, 2.0, 1.0, np.nan]])


def test_visits_summary_compares_the_visits_of_post_novelty_steps_with_their_share_of_the_replay(visits):
    summary = D.visits_summary(visits)
    assert summary == {"youngest_per_row": 3.0, "oldest_per_row": 1.0, "post_visit_share": 0.75,
                       "post_row_share": 0.5, "evicted_share": 0.0}


# --------------------------------------------------------------------------------------------------- the study
def test_the_labels_name_the_studys_agents():
    assert D.AGENTS == DOPS_AGENTS and set(D.BASELINES) == set(DOPS_AGENTS) - {"dops"}
    assert set(D.TD_COLUMNS) == set(REPLAY_DIAGNOSTICS) - {"replay_post_share", "replay_post_stored",
                                                           "actor_critic_overlap"}


def test_read_sampling_cost_reads_the_committed_benchmark_and_refuses_a_malformed_one(tmp_path):
    from otta_lib.reports import REPO as repo

    table, info = D.read_sampling_cost(repo.joinpath("data", "bench", "dreamer_selectors.json"))
    assert table["agent"].tolist() == list(DOPS_AGENTS)
    assert (table["cpu_s_min"] <= table["cpu_s_per_update"]).all()
    assert (table["cpu_s_per_update"] <= table["cpu_s_max"]).all()
    assert info["targets"] == {"selector_share_of_update": 0.05, "dops_ratio_to_uniform": 1.1}
    bad = tmp_path / "bench.json"
    bad.write_text(json.dumps({"rows": {}}))
    with pytest.raises(ValueError, match=r"no \['targets'\]"):
        D.read_sampling_cost(bad)
    bad.write_text(json.dumps({"rows": {"dops": {"cpu_s_per_update": 1.0}}, "targets": {}}))
    with pytest.raises(ValueError, match="row 'dops' lacks"):
        D.read_sampling_cost(bad)
    bad.write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        D.read_sampling_cost(bad)
    with pytest.raises(FileNotFoundError):
        D.read_sampling_cost(tmp_path / "none.json")


def test_scale_table_pairs_the_tasks_by_name():
    table = D.scale_table("small").set_index("task")
    assert list(table.index)[0] == "DoorKeyChange"                                 # the scale's tasks first
    assert {"WalkerThighDecrease", "QuadrupedTorsoDensityIncrease", "CrossingBarrier"} <= set(table.index)
    assert table.loc["DoorKeyChange", "env (small)"] == "TwoKeyDoorKey 6×6"
    assert table.loc["DoorKeyChange", "env (thesis)"] == "TwoKeyDoorKey 8×8"
    assert table.loc["DoorKeyChange", "before (small)"] == "200k" and table.loc["DoorKeyChange", "seeds (small)"] == 5
    assert table.loc["WalkerThighDecrease", "env (small)"] == "—"
    assert table.loc["WalkerThighDecrease", "before (thesis)"] == "2M"
    with pytest.raises(ValueError, match="unknown scale 'huge'"):
        D.scale_table("huge")


def test_run_settings_say_what_each_replay_scheme_trains_with():
    settings = D.run_settings(sweep("dops", "small")).set_index("agent")
    assert settings["seeds"].tolist() == [5, 5, 5]
    assert settings.loc["DreamerV3 (uniform)", "replay"] == "uniform"
    assert settings.loc["DOPS", "critic loss"] == "huber" and settings.loc["Curious Replay", "critic loss"] == "nll"
    assert "80% CR + 20% uniform, W=0.5" in settings.loc["DOPS", "replay"]
    assert settings.loc["Curious Replay", "replay"].startswith("CR c=10000, β=0.7, α=0.7")


def test_a_partial_sweep_says_which_runs_are_missing():
    specs = sweep("dops", "smoke")
    every = {s.run_id for s in specs}
    complete = D.sweep_coverage(specs, every)
    assert complete["missing seeds"].map(len).sum() == 0
    assert D.missing_runs_text(complete, where="here") == f"All {len(specs)} runs of the sweep are in here."
    no_dops = D.sweep_coverage(specs, {s.run_id for s in specs if s.agent != "dops"})
    text = D.missing_runs_text(no_dops, where="here")
    assert text.startswith(f"{len(specs) - 3} of {len(specs)} runs of the sweep are in here; "
                           "missing: every run of DOPS.")
    no_task = D.sweep_coverage(specs, {s.run_id for s in specs if s.novelty != "DoorKeyChange"})
    assert "missing: every run on DoorKeyChange." in D.missing_runs_text(no_task)
    reseeded = sweep("dops", "smoke", seeds=[0, 1])
    one_cell = D.sweep_coverage(reseeded, {s.run_id for s in reseeded if (s.agent, s.seed) != ("dreamerv3-cr", 1)
                                           or s.novelty != "DoorKeyChange"})
    assert "missing: DoorKeyChange, Curious Replay: seed 1." in D.missing_runs_text(one_cell)
    assert one_cell.set_index(["task", "agent"]).loc[("DoorKeyChange", "dreamerv3-cr"), "present"] == 1
