"""The committed claims ledgers read their numbers as a sceptical statistician would sign them.

Each test reads what the executed chapter notebooks wrote into ``figures/`` (and, for one sentence, the committed
notebook itself) and checks a reading the verdict rule and the metrics must get right on the shipped data:

* no verdict rests on a zero-width interval, and every row states its claim's threshold, the interval it read
  (with the n from which that interval holds) and the runs a decision would need at the observed effect;
* shortcut discovery compares with one old path's return, the best reading of the old policy (Chapter 4:
  LavaProof PPO seed 1 stays on its old path, and is no discovery);
* Chapter 3's re-convergence is counted (a Wilson interval over the runs that re-converged), not timed;
* Chapter 4's barrier claim is tested in the thesis's direction over one set of methods;
* a failure to adapt reads as one, and a cell over fewer runs than its neighbours says how many and why.

The checks are stated against the per-run tables beside the ledgers, not against today's numbers, so they hold
when the studies are rerun with more seeds.
"""

from __future__ import annotations

import re

import nbformat
import pandas as pd
import pytest

from otta_lib import verdicts as V
from otta_lib.reports import CHAPTERS, REPO
from otta_lib.site import notebook_scale

FIGURES = REPO / "figures"
NOTEBOOKS = REPO / "notebooks"


def scale_of(chapter: str) -> str:
    """The scale the committed notebook of ``chapter`` shows (its tables in figures/ carry it in their names)."""
    return notebook_scale(nbformat.read(NOTEBOOKS / CHAPTERS[chapter].notebook, as_version=4))


def table(chapter: str, name: str) -> pd.DataFrame:
    """A table the chapter's notebook wrote: ``figures/EXPERIMENT_SCALE_NAME.csv``."""
    return pd.read_csv(FIGURES / f"{CHAPTERS[chapter].experiment}_{scale_of(chapter)}_{name}.csv",
                       keep_default_na=False)


LEDGERS = [("novgrid", "claims_ledger"), ("exploration", "claims_ledger"), ("exploration", "claims_ledger_parts"),
           ("worldcloner", "claims_ledger")]
INTERVAL = re.compile(r"\[([-+0-9.e]+), ([-+0-9.e]+)\]")


@pytest.mark.parametrize("chapter, name", LEDGERS, ids=lambda v: v)
def test_no_verdict_rests_on_a_zero_width_interval(chapter, name):
    # Chapter 4's claim (3) was "not reproduced" on 0.5 [0.5, 0.5] (n=29 vs 10): every run scored 0, so the
    # bootstrap could not move. A row combining several parts is checked through its parts' own rows
    # (claims_ledger_parts)
    for _, row in table(chapter, name).iterrows():
        if ";" in row["ours"] or row["verdict"] not in (V.REPRODUCED, V.NOT_REPRODUCED):
            continue
        for low, high in INTERVAL.findall(row["ours"]):
            assert float(low) < float(high), (row["claim"], row["ours"], row["verdict"])


@pytest.mark.parametrize("chapter, name", LEDGERS, ids=lambda v: v)
def test_every_row_states_its_threshold_its_interval_and_the_runs_a_decision_needs(chapter, name):
    rows = table(chapter, name)
    assert {"runs_needed", "interval"} <= set(rows.columns)
    for _, row in rows.iterrows():
        assert "threshold" in row["measure"], row["claim"]
        assert "trustworthy from n =" in row["interval"], row["claim"]
        assert row["runs_needed"], row["claim"]
        # "not testable" says which it means: more seeds (a number, or the interval's minimum) or this task
        if row["verdict"] == V.NOT_TESTABLE and row["note"]:
            assert "cannot answer" in row["runs_needed"] or ";" in row["runs_needed"], row["claim"]


def test_a_run_that_stays_on_its_old_path_discovers_no_shortcut():
    # LavaProof PPO seed 1 counted as a discovery, its post-novelty returns never above the old path's 0.97:
    # the notebook compared with its sampled training episodes (0.9565) instead of the greedy evaluation at the
    # injection (0.970)
    per_run = table("exploration", "per_run_metrics")
    assert "old_path_return" in per_run.columns
    found = per_run[per_run["shortcut_discovered"].astype(str) == "True"]
    assert (found["target_asymptote"].astype(float) > 1.01 * found["old_path_return"].astype(float)).all()
    seed1 = per_run[(per_run["novelty"] == "LavaProof") & (per_run["agent"] == "ppo") & (per_run["seed"] == 1)]
    assert seed1["shortcut_discovered"].astype(str).tolist() == ["False"]
    rate = table("exploration", "shortcut_discovery")
    lp_ppo = rate[(rate["novelty"] == "LavaProof") & (rate["agent"] == "ppo")].iloc[0]
    src = per_run[(per_run["novelty"] == "LavaProof") & (per_run["agent"] == "ppo")
                  & (per_run["converged_source"].astype(str) == "True")]
    assert int(lp_ppo["discovered"]) == int((src["shortcut_discovered"].astype(str) == "True").sum())


def test_chapter_3_counts_reconvergence_instead_of_timing_it():
    # "PPO re-converges" was reproduced on adaptive efficiency, which a run reaches against its own final level
    # whether or not it re-converged (seed 3: post-novelty level 0.747, recovery 0.78)
    per_run = table("novgrid", "per_run_metrics")
    src = per_run[per_run["converged_source"].astype(str) == "True"]
    k, n = int((src["converged_target"].astype(str) == "True").sum()), len(src)
    row = table("novgrid", "claims_ledger").set_index("claim").loc["PPO re-converges on the target task (in most runs)"]
    assert row["interval"].startswith(V.INTERVAL_WORDS["wilson"])
    assert f"{k} of {n}" in row["measure"] and row["ours"].startswith(f"{k / n:.3g} ")
    assert row["measure"].endswith("threshold: > 0.5")
    breaks = table("novgrid", "claims_ledger").iloc[0]
    assert breaks["claim"].startswith("DoorKeyChange (a delta novelty) breaks the old solution")
    assert breaks["measure"].endswith("threshold: > 0")  # it had none


def test_chapter_4_tests_the_barrier_claim_in_the_thesis_direction_over_one_set_of_methods():
    # the thesis: "there is larger variance between methods within and across the categories" on barriers (its
    # Table 4.3 ranges); the ledger tested that barriers *shrink* the differences, over 8, 11 and 10 methods
    rows = table("exploration", "claims_ledger")
    row = rows[rows["claim"].str.contains("Barrier")].iloc[0]
    assert "larger" in row["claim"] and "shrink" not in row["claim"]
    assert "larger variance between methods" in row["thesis"]
    assert row["measure"].endswith("threshold: > 0")
    same = re.search(r"over the same (\d+) methods on every task \(([^;]+);", row["measure"])
    assert same and len(same.group(2).split(", ")) == int(same.group(1))
    assert f"over the same {same.group(1)} methods" in row["thesis"]  # the thesis's range over the same methods


def test_chapter_6_reads_a_failure_to_adapt_as_one():
    # WorldCloner's LavaHurts adaptive efficiency read "undefined (n=5)" where 0 of 5 runs adapted, and PPO's
    # n = 4 sat beside a column with n = 5
    per_run = table("worldcloner", "per_run_metrics")
    t61 = pd.read_csv(FIGURES / f"table_6_1_worldcloner_{scale_of('worldcloner')}_vs_thesis.csv", keep_default_na=False)
    label = {"WorldCloner": "worldcloner", "PPO": "ppo", "DreamerV2": "dreamerv2",
             "DreamerV3 (thesis: DreamerV2)": "dreamerv3"}  # small's Dreamer column (presets, _WORLDCLONER)
    effs = [c for c in t61.columns if "| ours" in c and ("efficiency" in c)]
    assert len(effs) == 2
    checked = 0
    for _, cell in t61.iterrows():
        runs = per_run[(per_run["novelty"] == cell["novelty"]) & (per_run["agent"] == label[cell["agent"]])
                       & (per_run["converged_source"].astype(str) == "True")]
        failed = int((runs["converged_target"].astype(str) == "False").sum())
        for column in effs:
            text = cell[column]
            if failed and failed == len(runs):
                assert text == f"failed to adapt (0 of {len(runs)})", (cell["novelty"], cell["agent"], text)
                checked += 1
            elif failed:
                assert f"of {len(runs)}: {failed} failed to adapt" in text, (cell["novelty"], cell["agent"], text)
                checked += 1
    assert checked  # the shipped data have both kinds of cell
    ledger = table("worldcloner", "claims_ledger")
    assert not ledger[["WorldCloner IQM", "PPO IQM"]].apply(lambda c: c.str.startswith("undefined (n=")).any().any()


def test_chapter_6_does_not_count_runs_that_never_left_the_old_path_as_converged_again():
    # "converged again 4/5" on LavaProof counted runs whose old path already passed the bar
    nb = nbformat.read(NOTEBOOKS / CHAPTERS["worldcloner"].notebook, as_version=4)
    # printed lines (streams) and the conclusions a notebook shows as prose (book_format.say: their text/plain)
    text = "\n".join(o.get("text", "") or o.get("data", {}).get("text/plain", "")
                      for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    line = next(ln for ln in text.splitlines() if ln.startswith("- LavaProof (") and "Verdicts:" in ln)
    said = re.search(r"converged again after the novelty: WorldCloner (\d+) of (\d+)", line)
    assert said, line
    per_run = table("worldcloner", "per_run_metrics")
    src = per_run[(per_run["novelty"] == "LavaProof") & (per_run["agent"] == "worldcloner")
                  & (per_run["converged_source"].astype(str) == "True")]
    stayed = int((src["old_solution_meets_threshold"].astype(str) == "True").sum())
    assert int(said.group(2)) <= len(src) - stayed
