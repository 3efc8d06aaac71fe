"""Chapter 5's draft notebook end to end at smoke scale: the dops sweep -> shards -> notebooks/drafts/03_dops.ipynb
executed by papermill into a temporary tree -> its figures, tables and claims ledger; and the same notebook on a
partial sweep (no DOPS run), which must still execute and say what is missing.

The draft is not in the book (``otta_lib.reports.CHAPTERS``) until its ``small`` data lands, so it is executed
here with the library's all-or-nothing runner (:func:`otta_lib.reports.run_notebook`), as ``execute_notebook``
executes a chapter. nbval never collects it (the root ``conftest.py``), so this file reads nothing nbval rewrites.
"""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest
from PIL import Image

from drafts import errors, execute_draft, prose
from otta_lib import reports, verdicts
from otta_lib.book_format import why
from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.presets import sweep

DRAFT = reports.REPO.joinpath("notebooks", "drafts", "03_dops.ipynb")
FIGURES = ["dops_smoke_learning_curves", "dops_smoke_probability_of_improvement", "dops_smoke_post_novelty_share",
           "dops_smoke_td_split", "dops_smoke_visits_by_age"]
TABLES = ["dops_smoke_claims_ledger", "dops_smoke_claims_ledger_parts", "dops_smoke_scale_vs_thesis",
          "dops_smoke_setup", "dops_smoke_source_convergence", "dops_smoke_per_run_metrics", "dops_smoke_aggregate",
          "dops_smoke_results_table", "dops_smoke_probability_of_improvement",
          "dops_smoke_replay_diagnostics_per_run", "dops_smoke_post_novelty_share", "dops_smoke_td_split",
          "dops_smoke_visits_by_age", "dops_smoke_visits_summary", "dops_sampling_cost"]
# one ledger row per claim and baseline: (1) tabula rasa, (2) the walker's shorter thigh, (3) spread, (4) recovery
LEDGER_ROWS = 8


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The dops smoke sweep (3 agents x 3 tasks, one seed) and the draft executed on it."""
    tmp = tmp_path_factory.mktemp("dops")
    report = run_sweep(sweep("dops", "smoke"), tmp / "runs", progress=False)
    assert not report.failed, report
    return tmp, execute_draft(DRAFT, tmp / "runs", tmp / "full")


def test_the_draft_runs_on_smoke_data_and_writes_its_figures_and_tables(smoke):
    tmp, notebook = smoke
    assert not errors(notebook)
    assert "All 9 runs of the sweep are in" in prose(notebook)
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
    ledger = pd.read_csv(tmp / "full" / "figures" / "dops_smoke_claims_ledger.csv", keep_default_na=False)
    assert list(ledger.columns) == list(verdicts.LedgerRow.__dataclass_fields__)
    assert len(ledger) == LEDGER_ROWS
    for _, row in ledger.iterrows():
        assert row["verdict"] == verdicts.NOT_TESTABLE, row["claim"]           # n = 1 per side at smoke
        assert "threshold" in row["measure"], row["claim"]
        assert "trustworthy from n = 5" in row["interval"], row["claim"]
        assert row["runs_needed"] and row["thesis"] and row["reference"], row["claim"]
        assert why(row.to_dict()), row["claim"]
    walker = ledger[ledger["claim"].str.contains("walker's shorter thigh")]
    assert len(walker) == 2 and walker["note"].str.startswith("the walker is not in the smoke sweep").all()
    parts = pd.read_csv(tmp / "full" / "figures" / "dops_smoke_claims_ledger_parts.csv", keep_default_na=False)
    assert len(parts) == 6 * 3                                                 # 6 claims over tasks x 3 smoke tasks
    assert set(parts["verdict"]) == {verdicts.NOT_TESTABLE}


def test_the_mechanism_tables_hold_every_run_and_dops_splits_its_batch(smoke):
    tmp, _ = smoke
    per_run = pd.read_csv(tmp / "full" / "figures" / "dops_smoke_replay_diagnostics_per_run.csv")
    assert per_run["run_id"].nunique() == 9 and set(per_run["when"]) == {"before", "after"}
    td = pd.read_csv(tmp / "full" / "figures" / "dops_smoke_td_split.csv")
    overlap = td.groupby("agent")["actor_critic_overlap"].agg(["min", "max"])
    # DreamerV3 and Curious Replay give both sides the whole batch; DOPS shares W / (2 - W) = 1/3 of it
    assert (overlap.loc[["DreamerV3 (uniform)", "Curious Replay"]] == 1.0).all().all()
    assert overlap.loc["DOPS"].between(0.3, 0.34).all()
    visits = pd.read_csv(tmp / "full" / "figures" / "dops_smoke_visits_by_age.csv")
    assert visits["run_id"].nunique() == 9


def test_a_partial_sweep_executes_and_says_which_agent_is_missing(smoke, tmp_path):
    tmp, _ = smoke
    partial = tmp_path / "runs"
    partial.mkdir()
    for path in (tmp / "runs").iterdir():
        if path.is_file() and "-dops-" not in path.name and path.suffix in (".parquet", ".json"):
            shutil.copy2(path, partial / path.name)
    notebook = execute_draft(DRAFT, partial, tmp_path / "out")
    assert not errors(notebook)
    assert "6 of 9 runs of the sweep are in" in prose(notebook) and "missing: every run of DOPS" in prose(notebook)
    ledger = pd.read_csv(tmp_path / "out" / "figures" / "dops_smoke_claims_ledger.csv", keep_default_na=False)
    assert (ledger["verdict"] == verdicts.NOT_TESTABLE).all()
    others = ledger[~ledger["claim"].str.contains("walker's shorter thigh")]   # the walker's note says why first
    assert others["note"].str.contains("no DOPS run on DoorKeyChange").all()
    results = pd.read_csv(tmp_path / "out" / "figures" / "dops_smoke_results_table.csv")
    assert "DOPS" not in set(results["agent"])
    for name in FIGURES:
        assert (tmp_path / "out" / "figures" / f"{name}.png").exists(), name
