"""End to end at smoke scale: sweep -> shards -> notebook executed by papermill -> figures and tables.

The book built from the notebooks is tested in test_site.py."""

from __future__ import annotations

import nbformat
import pytest

from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.presets import sweep
from otta_lib.reports import CHAPTERS, execute_notebook, get_chapter

# what each chapter's notebook must write at smoke scale
FIGURES = {
    "novgrid": ["novgrid_novelties_before_after", "novgrid_smoke_learning_curves", "novgrid_smoke_metrics_illustration"],
    "exploration": ["exploration_smoke_learning_curves_all", "exploration_smoke_learning_curves_selected",
                    "exploration_smoke_probability_of_improvement", "exploration_smoke_performance_profiles"],
    "worldcloner": ["worldcloner_accuracy_curve", "worldcloner_smoke_adaptation_curves"],
}
TABLES = {
    "novgrid": ["novgrid_catalogue", "table_3_1_ontology", "novgrid_demonstrations", "novgrid_smoke_per_run_metrics",
                "novgrid_smoke_aggregate", "novgrid_smoke_vs_thesis"],
    "exploration": ["table_4_1_characteristics", "exploration_smoke_per_run_metrics", "exploration_smoke_aggregate",
                    "exploration_smoke_table_4_2_vs_thesis", "exploration_smoke_table_4_3_vs_thesis",
                    "exploration_smoke_table_a_1_vs_thesis", "exploration_smoke_table_a_2_vs_thesis",
                    "exploration_smoke_ratio_to_ppo", "exploration_smoke_rank_agreement",
                    "exploration_smoke_probability_of_improvement", "exploration_smoke_never_converged_source",
                    "exploration_smoke_revd_floor_share"],
    "worldcloner": ["worldcloner_rule_examples", "worldcloner_accuracy_curve", "worldcloner_smoke_per_run_metrics",
                    "table_6_1_worldcloner_smoke_vs_thesis", "worldcloner_smoke_ratio_to_ppo",
                    "worldcloner_smoke_detections"],
}


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """Every chapter's smoke sweep and its notebook, executed into one temporary tree (as `make reproduce` does)."""
    tmp = tmp_path_factory.mktemp("pipeline")
    outs = {}
    for name in CHAPTERS:
        chapter = get_chapter(name)
        report = run_sweep(sweep(chapter.experiment, "smoke"), tmp / "runs" / name, progress=False)
        assert not report.failed, report
        outs[name] = execute_notebook(name, "smoke", reps=200, data_dir=tmp / "runs" / name,
                                      figures_dir=tmp / "figures", output=tmp / "notebooks" / chapter.notebook)
    return tmp, outs


@pytest.mark.parametrize("chapter", list(CHAPTERS))
def test_notebook_runs_on_smoke_data_and_writes_its_figures_and_tables(executed, chapter):
    tmp, outs = executed
    notebook = nbformat.read(outs[chapter], as_version=4)
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    for name in FIGURES[chapter]:
        for ext in ("pdf", "png"):
            assert (tmp / "figures" / f"{name}.{ext}").stat().st_size > 1000, name
    for name in TABLES[chapter]:
        assert (tmp / "figures" / f"{name}.csv").exists(), name


def test_unknown_chapter_is_refused():
    with pytest.raises(ValueError, match="unknown chapter 'chess'; allowed"):
        get_chapter("chess")
