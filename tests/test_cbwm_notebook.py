"""Chapter 7's draft notebook end to end at smoke scale: the cbwm protocol (four variants, one seed, one task pair)
-> notebooks/drafts/05_cbwm.ipynb executed by papermill into a temporary tree -> its figures, tables and claims ledger;
the same notebook on a partial protocol (phases deleted), which must still execute and say what is missing; and the
analysis functions of otta_lib.cbwm_analysis on hand-made inputs.

The draft is not in the book (``otta_lib.reports.CHAPTERS``) until its ``small`` data lands, so it is executed
here with the library's all-or-nothing runner (:func:`otta_lib.reports.run_notebook`), as tests/test_dops_notebook.py
executes chapter 5's draft. nbval never collects it (the root ``conftest.py``), so this file reads nothing nbval
rewrites.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter

import nbformat
import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from drafts import errors, execute_draft, prose
from otta_lib import cbwm_analysis as A
from otta_lib import reports, verdicts
from otta_lib.book_format import why
from otta_lib.experiments import cbwm
from otta_lib.novgrid.concepts import CONCEPT_NAMES

DRAFT = reports.REPO.joinpath("notebooks", "drafts", "05_cbwm.ipynb")
FIGURES = ["cbwm_smoke_concept_accuracy", "cbwm_smoke_reconstructions", "cbwm_smoke_intervention",
           "cbwm_smoke_concept_change", "cbwm_smoke_dependent_vs_independent", "cbwm_smoke_learning_curves",
           "cbwm_smoke_change_vs_efficiency"]
TABLES = ["cbwm_smoke_claims_ledger", "cbwm_smoke_scale_vs_thesis", "cbwm_smoke_task_dependent_concepts",
          "cbwm_smoke_concept_accuracy", "cbwm_smoke_mean_accuracy", "cbwm_smoke_reconstruction_error",
          "cbwm_smoke_intervention", "cbwm_smoke_concept_change", "cbwm_smoke_embedding_change", "cbwm_smoke_per_run",
          "cbwm_smoke_results_table", "cbwm_smoke_change_vs_efficiency"]
# (1) accuracy x 2, (2) reconstruction, (3) preservation x 3 + task-dependent, (4) efficiency x 2 + scatter, M1' vs M1
LEDGER_ROWS = 11
SMOKE = cbwm.protocol("smoke")
PAIR = SMOKE.pairs[0]           # SpatialSceneBlocked
# deleted for the partial protocol: a pre-training, an adaptation, a return and the dataset's arrays
DELETED = ("seed0/bwm/pretrain", f"seed0/cbwm/{PAIR}/adapt", f"seed0/dreamerv3/{PAIR}/return", "seed0/dataset.npz")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The smoke protocol (4 variants, 17 phases, about a minute on one core) and the draft executed on it."""
    before = torch.get_num_threads()
    tmp = tmp_path_factory.mktemp("cbwm")
    cbwm.Protocol(SMOKE, tmp / "runs", log=None).run()   # one torch thread
    torch.set_num_threads(before)
    return tmp, execute_draft(DRAFT, tmp / "runs", tmp / "full")


# --------------------------------------------------------------------------------------------------- the notebook
def test_the_stored_draft_is_unexecuted_and_has_the_parameters_cell():
    notebook = nbformat.read(DRAFT, as_version=4)
    assert not reports.code_outputs(notebook)
    params = [c for c in notebook.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1
    for name in ("scale", "reps", "data_dir", "figures_dir"):
        assert f"{name} = " in params[0].source, name


def test_the_draft_runs_on_a_fresh_smoke_protocol_and_writes_its_figures_and_tables(smoke):
    tmp, notebook = smoke
    assert not errors(notebook)
    assert "All 17 phases of the protocol are in" in prose(notebook)
    for name in FIGURES:
        for ext in ("pdf", "png"):
            assert (tmp / "full" / "figures" / f"{name}.{ext}").stat().st_size > 1000, name
        png = Image.open(tmp / "full" / "figures" / f"{name}.png")
        assert "(smoke scale)" in png.text["Title"], name                      # every figure says its scale
        assert all(panel["x"] and panel["y"] for panel in json.loads(png.text["Axes"])), name
    for name in TABLES:
        assert (tmp / "full" / "figures" / f"{name}.csv").exists(), name


def test_the_claims_ledger_is_well_formed_and_nothing_is_decided_on_one_seed(smoke):
    tmp, _ = smoke
    ledger = pd.read_csv(tmp / "full" / "figures" / "cbwm_smoke_claims_ledger.csv", keep_default_na=False)
    assert list(ledger.columns) == list(verdicts.LedgerRow.__dataclass_fields__)
    assert len(ledger) == LEDGER_ROWS
    for _, row in ledger.iterrows():
        assert row["verdict"] == verdicts.NOT_TESTABLE, row["claim"]           # n = 1 per side at smoke
        assert "threshold" in row["measure"], row["claim"]
        assert "trustworthy from n = " in row["interval"], row["claim"]
        assert row["runs_needed"] and row["thesis"] and row["reference"] and row["ours"], row["claim"]
        assert why(row.to_dict()), row["claim"]
    accuracy = ledger[ledger["claim"].str.contains("at least 80%")].iloc[0]
    assert "91.9%" in accuracy["thesis"] and "percentile bootstrap (IQM)" in accuracy["interval"]


def test_the_tables_hold_every_variant_and_the_concept_split_of_the_pair(smoke):
    tmp, _ = smoke
    figures = tmp / "full" / "figures"
    per_run = pd.read_csv(figures / "cbwm_smoke_per_run.csv")
    assert Counter(per_run["model"]) == {"M1": 4, "M2": 4, "M1′": 4}         # 4 variants x 1 seed
    change = pd.read_csv(figures / "cbwm_smoke_concept_change.csv")
    assert set(change["variant"]) == set(A.BOTTLENECKED)                      # DreamerV3 has no concepts
    assert (change.groupby("variant").size() == len(CONCEPT_NAMES)).all()
    assert set(change.loc[change["task_dependent"], "concept"]) == {"see_ball_green", "carry_ball_green",
                                                                     "front_blocked"}
    accuracy = pd.read_csv(figures / "cbwm_smoke_concept_accuracy.csv")
    assert set(accuracy["variant"]) == set(A.BOTTLENECKED)
    intervention = pd.read_csv(figures / "cbwm_smoke_intervention.csv")
    assert set(intervention["forced to"].astype(str)) == {"0", "1"}
    assert intervention.loc[intervention["forced to"].astype(str) == "0", "inside"].notna().all()
    setting = pd.read_csv(figures / "cbwm_smoke_scale_vs_thesis.csv")
    assert {"smoke", "paper preset", "thesis (§ 7.3)"} <= set(setting.columns)


def test_a_partial_protocol_executes_and_says_which_phases_are_missing(smoke, tmp_path):
    tmp, _ = smoke
    partial = tmp_path / "runs"
    shutil.copytree(tmp / "runs", partial)
    for rel in DELETED:
        path = partial / rel
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    notebook = execute_draft(DRAFT, partial, tmp_path / "out")
    assert not errors(notebook)
    said = prose(notebook)
    assert "13 of 17 phases of the protocol are in" in said
    for words in ("seed 0 BWM pre-training (M0)", f"seed 0 CBWM adaptation on {PAIR} (M2)",
                  f"seed 0 DreamerV3 return on {PAIR} (M1′)", "incomplete: seed 0's dataset"):
        assert words in said, words
    assert "seed 0's dataset is not in" in said                              # reconstructions fall back
    figures = tmp_path / "out" / "figures"
    ledger = pd.read_csv(figures / "cbwm_smoke_claims_ledger.csv", keep_default_na=False)
    assert len(ledger) == LEDGER_ROWS and (ledger["verdict"] == verdicts.NOT_TESTABLE).all()
    supervised = ledger[ledger["claim"].str.contains("than BWM's") & ledger["claim"].str.contains("CBWM")]
    assert supervised["note"].str.contains("no CBWM M1 → M2 snapshot pair").all()
    per_run = pd.read_csv(figures / "cbwm_smoke_per_run.csv")
    assert not ((per_run["variant"] == "cbwm") & (per_run["model"] == "M2")).any()
    assert "BWM" not in set(pd.read_csv(figures / "cbwm_smoke_reconstruction_error.csv")["variant"])
    for name in FIGURES:
        assert (figures / f"{name}.png").exists(), name


def test_a_protocol_whose_agents_learnt_fills_the_tables_and_the_scatter(smoke, tmp_path):
    """The smoke agents learn nothing in 200 steps (every return 0), which leaves every efficiency undefined; with
    returns that rise in each phase the notebook's other branches run: converged models, defined efficiencies, the
    comparisons of row (4), the scatter's points and its Kendall's tau."""
    tmp, _ = smoke
    learnt = tmp_path / "runs"
    shutil.copytree(tmp / "runs", learnt)
    for i, path in enumerate(sorted(learnt.rglob("episodes.parquet"))):
        table = pd.read_parquet(path)
        train = ~table["eval"].astype(bool)
        # each phase's first episode returns a value of its own, every later one 0.9: every model converges (its
        # plateau within 10% of its task's best) whatever the phase's episode count, and adapts by its second episode
        returns = np.full(int(train.sum()), 0.9)
        returns[0] = 0.7 + 0.05 * (i % 4)
        table.loc[train, "ret"] = returns
        table.to_parquet(path, index=False)
    notebook = execute_draft(DRAFT, learnt, tmp_path / "out")
    assert not errors(notebook)
    figures = tmp_path / "out" / "figures"
    per_run = pd.read_csv(figures / "cbwm_smoke_per_run.csv")
    assert per_run["plateau"].gt(0).all() and per_run["adaptive_efficiency"].notna().all()
    assert per_run["converged_target"].all() and per_run["converged_source"].all()
    points = pd.read_csv(figures / "cbwm_smoke_change_vs_efficiency.csv")
    assert len(points) == 6 and points["adaptive_efficiency"].notna().all()   # 3 variants x (M1→M2, M2→M1′)
    assert "Kendall's τ" in prose(notebook)
    ledger = pd.read_csv(figures / "cbwm_smoke_claims_ledger.csv", keep_default_na=False)
    split = ledger[ledger["claim"].str.contains("Less embedding change")].iloc[0]
    assert split["n"] == "1 vs 1" and not split["note"]                       # compared, but one run a side
    results = pd.read_csv(figures / "cbwm_smoke_results_table.csv")
    assert not results["cell"].str.startswith("undefined").any()


# --------------------------------------------------------------------------------------------------- coverage
def test_missing_phases_text_names_each_missing_phase():
    coverage = pd.DataFrame([
        dict(seed=0, variant=None, phase="dataset", key=None, status="finished"),
        dict(seed=0, variant="cbwm", phase="pretrain", key=None, status="missing"),
        dict(seed=0, variant="cbwm", phase="adapt", key=PAIR, status="other configuration")])
    text = A.missing_phases_text(coverage, where="DIR")
    assert text.startswith("1 of 3 phases of the protocol are in DIR; missing: seed 0 CBWM pre-training (M0)")
    assert f"other configuration: seed 0 CBWM adaptation on {PAIR} (M2)" in text
    assert A.missing_phases_text(coverage.assign(status="finished"), where="DIR") == \
        "All 3 phases of the protocol are in DIR."


def test_expected_phases_counts_a_shared_source_scene_once():
    config = cbwm.ProtocolConfig("smoke", variants=("cbwm",), pairs=("SpatialSceneBlocked", "SpatialSceneCookies"))
    phases = A.expected_phases(config)
    assert list(phases["phase"]) == ["dataset", "pretrain", "source", "adapt", "return", "adapt", "return"]
    assert phases.loc[phases["phase"] == "source", "directory"].item() == "seed0/cbwm/SpatialScene/source"


def test_a_missing_folder_is_all_missing(tmp_path):
    coverage = A.protocol_coverage(tmp_path / "nothing", SMOKE)
    assert len(coverage) == 17 and (coverage["status"] == "missing").all()


# --------------------------------------------------------------------------------------------------- task-dependence
def contents(target, objects, blocking=()):
    return {"target": target, "objects": Counter(objects), "blocking": frozenset(blocking)}


def test_a_target_change_makes_both_targets_concepts_task_dependent():
    objects = [("ball", "red"), ("key", "blue"), ("goal", "green")]
    dep = A.dependent_concepts(contents(("ball", "red"), objects), contents(("key", "blue"), objects), CONCEPT_NAMES)
    assert dep == ("see_key_blue", "see_ball_red", "carry_key_blue", "carry_ball_red")


def test_a_replaced_object_and_a_new_wall_are_task_dependent_and_nothing_else_is():
    t1 = contents(("ball", "green"), [("ball", "green"), ("box", "red")], {(0, 0)})
    t2 = contents(("ball", "green"), [("box", "grey"), ("box", "red")], {(0, 0), (4, 1)})
    dep = A.dependent_concepts(t1, t2, CONCEPT_NAMES)
    assert set(dep) == {"see_ball_green", "carry_ball_green", "see_box_grey", "carry_box_grey", "front_blocked"}
    assert "see_box_red" not in dep                                           # in both tasks: task-independent
    with pytest.raises(ValueError, match="task_contents"):
        A.dependent_concepts({"target": ("ball", "red")}, t2, CONCEPT_NAMES)


def test_the_scene_pairs_split_as_their_novelties_say():
    assert A.task_dependent_concepts("SpatialSceneBlocked") == ("see_ball_green", "carry_ball_green", "front_blocked")
    cookies = A.task_dependent_concepts("SpatialSceneCookies")
    assert set(cookies) == {"see_key_purple", "see_ball_green", "carry_key_purple", "carry_ball_green"}
    assert A.task_dependent_concepts("LivingRoomFarther") == ("see_ball_red", "carry_ball_red")   # distance only
    with pytest.raises(ValueError, match="not a chapter-7 task pair"):
        A.task_dependent_concepts("DoorKeyChange")


# --------------------------------------------------------------------------------------------------- embeddings
def snapshot(embedding):
    return {"mean_embedding": np.asarray(embedding, float)}


def test_embedding_changes_are_cosine_distances_split_by_task_dependence():
    names = ["see_a", "see_b", "see_c"]
    snaps = {(0, "cbwm", "source", "SpatialScene"): snapshot([[1, 0], [0, 1], [1, 1]]),
             (0, "cbwm", "adapt", PAIR): snapshot([[1, 0], [1, 0], [-1, -1]]),
             (0, "dreamerv3", "source", "SpatialScene"): {"mean_embedding": np.zeros((0, 0))},
             (0, "dreamerv3", "adapt", PAIR): {"mean_embedding": np.zeros((0, 0))}}
    changes = A.embedding_changes(snaps, [PAIR], {PAIR: ["see_b"]}, names)
    assert set(changes["models"]) == {"M1→M2"} and set(changes["variant"]) == {"cbwm"}   # no M1', no concepts
    np.testing.assert_allclose(changes["cosine_distance"], [0.0, 1.0, 2.0])
    totals = A.change_totals(changes).iloc[0]
    assert totals["total"] == pytest.approx(3.0) and totals["mean_dependent"] == pytest.approx(1.0)
    assert totals["mean_independent"] == pytest.approx(1.0)
    assert (totals["n_dependent"], totals["n_independent"]) == (1, 2)
    with pytest.raises(ValueError, match="no task-dependent concepts"):
        A.embedding_changes(snaps, [PAIR], {}, names)
    with pytest.raises(ValueError, match="names has 2"):
        A.embedding_changes(snaps, [PAIR], {PAIR: []}, names[:2])


# --------------------------------------------------------------------------------------------------- the tables
def episodes(returns, phase="pre", step=10):
    """A phase's episode table: one episode per ``step`` env steps, a policy update after each (counters from 0)."""
    n = len(returns)
    table = pd.DataFrame(dict(episode=range(n), env_step=[step * (i + 1) for i in range(n)], phase=phase, ret=returns,
                              length=step, policy_updates=range(1, n + 1), eval=False, eval_mode=None))
    table.attrs["env_steps"] = step * n
    return table


@pytest.fixture
def protocol_tables():
    """Three seeds of BWM and CBWM: M1 learns T1 by its 5th episode; BWM's M2 reaches T2's plateau 0.5 at its 3rd
    episode and CBWM's at its 4th; M1' learns T1 again after 1 + seed episodes."""
    tables = {}
    for seed in range(3):
        for variant, late in (("bwm", 0), ("cbwm", 1)):
            tables[(seed, variant, "source", "SpatialScene")] = episodes([0] * 4 + [1] * 8)
            tables[(seed, variant, "adapt", PAIR)] = episodes([0] * (2 + late) + [0.5] * (8 - late), phase="post")
            tables[(seed, variant, "return", PAIR)] = episodes([0] * (1 + seed) + [1] * (9 - seed))
    return tables


def test_phase_runs_fills_converged_reward_and_adaptive_efficiency_per_model(protocol_tables):
    per_run = (A.phase_runs(protocol_tables, [PAIR], last_n=4, window=2).set_index(["model", "variant", "seed"])
               .sort_index())
    assert len(per_run) == 18
    assert (per_run.loc["M1", "plateau"] == 1.0).all() and (per_run.loc["M1", "adaptive_efficiency"] == 60).all()
    assert (per_run.loc[("M2", "bwm"), "adaptive_efficiency"] == 40).all()     # steps since the adaptation began
    assert (per_run.loc[("M2", "cbwm"), "adaptive_efficiency"] == 50).all()
    assert list(per_run.loc[("M1′", "cbwm"), "adaptive_efficiency"]) == [30, 40, 50]
    assert per_run["converged_target"].map(lambda v: v is True).all() and per_run["converged_source"].all()
    assert set(per_run.loc["M2", "task"]) == {f"{PAIR} T2"} and set(per_run.loc["M1′", "task"]) == {"SpatialScene"}
    with pytest.raises(ValueError, match="last_n must be a positive int"):
        A.phase_runs(protocol_tables, [PAIR], last_n=0, window=2)


def test_m1_primes_old_solution_is_read_from_the_evaluation_the_return_phase_plays_first(protocol_tables):
    """M2 on T1 before any update there (the return phase's evaluation at env step 0) is M1′'s old-solution
    reading; a return phase without that evaluation leaves it undefined rather than read after updates."""
    before = A.phase_runs(protocol_tables, [PAIR], last_n=4, window=2)
    assert before.loc[before["model"] == "M1′", "no_adaptation_performance"].isna().all()
    for seed in range(3):
        table = protocol_tables[(seed, "cbwm", "return", PAIR)]
        first = pd.DataFrame(dict(episode=[0], env_step=[0], phase="pre", ret=[0.25 * seed], length=10,
                                  policy_updates=[0], eval=True, eval_mode="stochastic"))
        later = first.assign(env_step=50, ret=1.0, policy_updates=5)   # after updates: never the old solution
        with_eval = pd.concat([first, table, later], ignore_index=True)
        with_eval.attrs = table.attrs
        protocol_tables[(seed, "cbwm", "return", PAIR)] = with_eval
    after = (A.phase_runs(protocol_tables, [PAIR], last_n=4, window=2).set_index(["model", "variant", "seed"])
             .sort_index())
    assert list(after.loc[("M1′", "cbwm"), "no_adaptation_performance"]) == [0.0, 0.25, 0.5]
    assert after.loc[("M1′", "bwm"), "no_adaptation_performance"].isna().all()


def test_the_tables_cells_are_iqms_with_their_counts(protocol_tables):
    per_run = A.phase_runs(protocol_tables, [PAIR], last_n=4, window=2)
    cells = A.iqm_cells(per_run, "adaptive_efficiency", ["model", "variant"], reps=200).set_index(["model", "variant"])
    assert cells.loc[("M2", "cbwm"), "cell"] == "50 [50, 50] (n=3)"
    assert cells.loc[("M1′", "bwm"), "estimate"] == pytest.approx(40.0)
    seed0 = per_run["seed"] == 0
    with_gap = per_run.assign(adaptive_efficiency=np.where(seed0, np.nan, per_run["adaptive_efficiency"]))
    gap = A.iqm_cells(with_gap, "adaptive_efficiency", ["model", "variant"], reps=200).set_index(["model", "variant"])
    assert gap.loc[("M2", "bwm"), "cell"] == "40 (n=2 of 3: 1 undefined, no CI)"
    none = A.iqm_cells(per_run.assign(plateau=np.nan), "plateau", ["model"], reps=200)
    assert (none["cell"] == "undefined on its 6 runs").all()


def test_compare_reads_fewer_steps_as_better_and_censors_failures(protocol_tables):
    per_run = A.phase_runs(protocol_tables, [PAIR], last_n=4, window=2)
    m2 = per_run[per_run["model"] == "M2"]
    row = A.compare(m2, "adaptive_efficiency", "bwm", "cbwm", higher_is_better=False, tasks=[PAIR], on="source").iloc[0]
    assert row["estimate"] == 1.0 and row["ci_low"] > 0.5 and (row["n_x"], row["n_y"]) == (3, 3)
    assert row["interval"] == "poi_score"
    failed = m2.assign(converged_target=np.where(m2["variant"] == "bwm", False, True).tolist(),
                       adaptive_efficiency=np.where(m2["variant"] == "bwm", np.nan, m2["adaptive_efficiency"]))
    censored = A.censor_unadapted(failed, "adaptive_efficiency")
    assert (censored.loc[censored["variant"] == "bwm", "adaptive_efficiency"] == 51).all()   # worst + 1
    row = A.compare(censored, "adaptive_efficiency", "cbwm", "bwm", higher_is_better=False, tasks=[PAIR],
                    on="source").iloc[0]
    assert row["estimate"] == 1.0                                              # a failure loses the comparison
    empty = A.compare(m2, "adaptive_efficiency", "cbwm", "bwm-o", higher_is_better=False, tasks=[PAIR]).iloc[0]
    assert np.isnan(empty["estimate"]) and empty["n_y"] == 0
    with pytest.raises(ValueError, match="two different variants"):
        A.compare(m2, "adaptive_efficiency", "cbwm", "cbwm", higher_is_better=False, tasks=[PAIR])


def test_paired_and_median_split_comparisons():
    frame = pd.DataFrame({"novelty": PAIR, "a": [3.0, 2.0, 5.0, np.nan], "b": [1.0, 2.0, 4.0, 0.0]})
    row = A.paired_comparison(frame, "a", "b", tasks=[PAIR]).iloc[0]
    assert (row["wins"], row["losses"], row["ties"], row["n_runs"], row["runs"]) == (2, 0, 1, 2, 4)
    assert row["estimate"] == 1.0 and row["interval"] == "sign_wilson"
    one = A.paired_comparison(frame.iloc[:2], "a", "b", tasks=[PAIR]).iloc[0]   # one untied pair
    assert one["estimate"] == 1.0 and one["n_runs"] == 1 and 0 < one["ci_low"] < one["ci_high"] == 1.0
    split = A.median_split_comparison(pd.DataFrame({"change": [1, 2, 3, 4, 5.0], "steps": [10, 20, 30, 40, 50.0]}),
                                      "change", "steps", higher_is_better=False)
    assert split["median"] == 3 and (split["n_x"], split["n_y"]) == (2, 2) and split["estimate"] == 1.0


def test_protocol_curve_places_each_phase_after_the_one_before():
    first, second = episodes([0.0, 1.0, 1.0]), episodes([0.5, 0.5], phase="post")
    grid = np.array([5, 20, 30, 35, 50])
    curve = A.protocol_curve([first, second, None], grid, window=1)
    np.testing.assert_allclose(curve, [np.nan, 1.0, 1.0, np.nan, 0.5])     # 35: the second phase's first episode
    np.testing.assert_allclose(A.protocol_curve([None, second], grid, window=1), [np.nan] * 5)


# --------------------------------------------------------------------------------------------------- decoding
def test_concept_regions_cover_exactly_the_see_concepts_that_hold():
    rollout = A.expert_rollout("SpatialScene", 10, seed=0)
    assert rollout["frames"].shape[1:] == (56, 56, 3) and rollout["actions"][0] == -1
    for labels, regions in zip(rollout["labels"], rollout["regions"]):
        on = {n for n, v in zip(CONCEPT_NAMES, labels) if v and n.startswith("see_")}
        assert set(regions) == on
        for mask in regions.values():
            assert mask.shape == (56, 56) and mask.sum() % 64 == 0 and mask.any()   # whole 8-px tiles


def test_region_change_inside_and_outside():
    a = np.zeros((4, 4, 3))
    b = a.copy()
    b[:2, :2] = 30.0
    b[3, 3] = 12.0
    mask = np.zeros((4, 4), bool)
    mask[:2, :2] = True
    change = A.region_change(a, b, mask)
    assert change["inside"] == 30.0 and change["outside"] == pytest.approx(1.0) and change["ratio"] == pytest.approx(30)
    assert np.isnan(A.region_change(a, b)["inside"])
    with pytest.raises(ValueError, match="one shape"):
        A.region_change(a, b[:2])
