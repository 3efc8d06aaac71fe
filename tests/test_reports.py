"""Regenerating a chapter: all or nothing (a failed report changes no file), and idempotent (same data, same bytes).

Every execution here writes into temporary copies of the notebook and of the figures folder; nothing in the
repository's notebooks/ or figures/ is written.
"""

from __future__ import annotations

import copy
import shutil
import time
from pathlib import Path

import nbformat
import pytest

from otta_lib import reports
from otta_lib.cli import main
from otta_lib.reports import REPO, ReportError, execute_notebook, normalise_csv, normalise_notebook

NOTEBOOK = REPO / "notebooks" / "01_novgrid.ipynb"  # the cheapest chapter (about 20 s on one core)
FIGURES = REPO / "figures"


def snapshot(*paths: Path) -> dict:
    """Every file under ``paths`` with its bytes and modification time."""
    files = {}
    for path in paths:
        for f in sorted([path] if path.is_file() else path.rglob("*")):
            if f.is_file():
                files[f] = (f.read_bytes(), f.stat().st_mtime_ns)
    return files


@pytest.fixture
def copies(tmp_path):
    """Temporary copies of the novgrid notebook and of figures/, and their snapshot."""
    notebook, figures = tmp_path / "notebook.ipynb", tmp_path / "figures"
    shutil.copy2(NOTEBOOK, notebook)
    shutil.copytree(FIGURES, figures)
    return notebook, figures, snapshot(notebook, figures)


# ------------------------------------------------------------------------------------- failures change nothing
@pytest.mark.parametrize("reps", [0, -5, 1.5, True, "2000"])
def test_bad_reps_is_refused_before_anything_runs(copies, reps):
    notebook, figures, before = copies
    with pytest.raises(ValueError, match=r"reps must be a positive integer .* got"):
        execute_notebook("novgrid", "small", reps=reps, output=notebook, figures_dir=figures)
    assert snapshot(notebook, figures) == before


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"chapter": "chess"}, r"unknown chapter 'chess'; allowed: \['exploration', 'novgrid', 'worldcloner'\]"),
    ({"scale": "huge"}, r"unknown scale 'huge'; allowed: \['smoke', 'small', 'paper'\]"),
])
def test_unknown_chapter_or_scale_is_refused(copies, kwargs, message):
    notebook, figures, before = copies
    args = {"chapter": "novgrid", "scale": "small", **kwargs}
    with pytest.raises(ValueError, match=message):
        execute_notebook(args["chapter"], args["scale"], output=notebook, figures_dir=figures)
    assert snapshot(notebook, figures) == before


def test_missing_or_empty_run_folder_is_refused_before_anything_runs(copies, tmp_path):
    notebook, figures, before = copies
    with pytest.raises(FileNotFoundError, match=r"no such run folder for chapter 'novgrid' at 'smoke' scale; "
                                                r"run the sweep first: `otta run novgrid --scale smoke`"):
        execute_notebook("novgrid", "smoke", data_dir=tmp_path / "nowhere", output=notebook, figures_dir=figures)
    empty = tmp_path / "runs" / "novgrid" / "smoke"
    empty.mkdir(parents=True)
    (empty / ".claimed.parquet").write_bytes(b"")  # hidden: a write in progress, not a run
    with pytest.raises(FileNotFoundError, match=r"no run shards \(\*\.parquet\)"):
        execute_notebook("novgrid", "smoke", data_dir=empty, output=notebook, figures_dir=figures)
    assert snapshot(notebook, figures) == before


def test_cli_report_without_smoke_data_changes_no_committed_file(capsys):
    # the repository ships no smoke runs: the real notebook and figures/ must come out untouched
    assert not (REPO / "data" / "runs" / "novgrid" / "smoke").exists()
    before = snapshot(NOTEBOOK, FIGURES)
    assert main(["report", "novgrid", "--scale", "smoke", "--no-progress"]) != 0
    assert "no such run folder" in capsys.readouterr().err
    assert snapshot(NOTEBOOK, FIGURES) == before


@pytest.mark.parametrize("reps", ["0", "-1", "many"])
def test_cli_refuses_bad_reps(reps, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["report", "novgrid", "--reps", reps])
    assert exit_.value.code == 2
    assert f"argument --reps: takes a positive integer, got {reps!r}" in capsys.readouterr().err


def test_a_failed_cell_moves_nothing_into_place(copies, tmp_path):
    """Shards that are not runs pass the argument check; the notebook fails when it reads them, after earlier
    cells have written figures and tables: neither those nor the notebook may reach the real paths."""
    notebook, figures, before = copies
    bad = tmp_path / "runs" / "novgrid" / "smoke"
    bad.mkdir(parents=True)
    (bad / "not-a-run.parquet").write_bytes(b"not parquet")
    with pytest.raises(ReportError, match=r"01_novgrid.ipynb \(novgrid, smoke scale\) failed in cell In \[\d+\]: "
                                          r"InvalidRunsError") as failure:
        execute_notebook("novgrid", "smoke", reps=50, data_dir=bad, output=notebook, figures_dir=figures)
    assert snapshot(notebook, figures) == before
    failed = failure.value.executed  # kept for reading (in memory), with the error in it
    assert any(o.get("output_type") == "error" for c in failed.cells for o in c.get("outputs", []))


# ------------------------------------------------------------------------------------------------ normalising
def test_normalise_notebook_strips_execution_metadata_and_fixes_the_injected_cell():
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("x = 1", id="keep-me"), nbformat.v4.new_code_cell("# Parameters\nx = 2\n")]
    nb.cells[0].metadata.update(tags=["parameters"], execution={"iopub.status.busy": "2026-01-01T00:00:00Z"},
                                papermill={"duration": 0.1, "status": "completed", "exception": False})
    nb.cells[1].metadata.update(tags=["injected-parameters"], papermill={"start_time": "2026"})
    nb.metadata["papermill"] = {"duration": 1.0, "start_time": "a", "end_time": "b", "exception": None,
                                "input_path": "/home/x/in.ipynb", "output_path": "/tmp/out.ipynb",
                                "parameters": {"x": 2}, "version": "2.7.0"}
    normalise_notebook(nb, {"x": 3, "figures_dir": "../figures"})
    assert nb.cells[0].id == "keep-me" and dict(nb.cells[0].metadata) == {"tags": ["parameters"]}
    assert nb.cells[1].id == reports.INJECTED_CELL_ID
    assert dict(nb.cells[1].metadata) == {"tags": ["injected-parameters"]}
    assert nb.cells[1].source == '# Parameters\nx = 3\nfigures_dir = "../figures"\n'
    assert dict(nb.metadata["papermill"]) == {"parameters": {"x": 3, "figures_dir": "../figures"},
                                              "version": "2.7.0"}
    nbformat.validate(nb)


def test_normalise_notebook_merges_a_print_the_kernel_split_and_keeps_apart_what_a_figure_separates():
    """How a kernel splits a cell's prints into stream outputs depends on when it flushed (a timer): two
    executions under different load must still write the same notebook."""
    out = nbformat.v4.new_output
    figure = out("display_data", data={"text/plain": "<Figure>"})
    split = [out("stream", name="stdout", text="a\n"), out("stream", name="stdout", text="b\n"),
             out("stream", name="stderr", text="w\n"), figure, out("stream", name="stdout", text="c\n")]
    whole = [out("stream", name="stdout", text="a\nb\n"), out("stream", name="stderr", text="w\n"), figure,
             out("stream", name="stdout", text="c\n")]
    notebooks = []
    for outputs in (split, whole):
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_code_cell("print('a'); print('b')", id="c", outputs=copy.deepcopy(outputs))]
        notebooks.append(nbformat.writes(normalise_notebook(nb)))
    assert notebooks[0] == notebooks[1]
    assert [o.get("name") for o in nbformat.reads(notebooks[0], as_version=4).cells[0].outputs] == \
        ["stdout", "stderr", None, "stdout"]


def test_normalise_csv_rounds_noise_away_and_keeps_everything_else(tmp_path):
    header = 'name,n,share,mean,steps,thesis,interval,missing\n'
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    # the same table with float32 summation noise in the last digits
    a.write_text(header + '"DoorKey, 6x6",3648,0.9819517,18.328821,20480.0,2.25e+06,"[0.1, 0.2]",\n')
    b.write_text(header + '"DoorKey, 6x6",3648,0.98195183,18.32883,20480.0,2.25e+06,"[0.1, 0.2]",\n')
    assert normalise_csv(a) and normalise_csv(b)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_text() == header + '"DoorKey, 6x6",3648,0.981952,18.3288,20480.0,2.25e+06,"[0.1, 0.2]",\n'
    # large numbers are never rounded above the units (steps stay exact), and a clean table is not rewritten
    c = tmp_path / "c.csv"
    c.write_text("steps,x\n2251234.4,0.75\n")
    assert normalise_csv(c) and c.read_text() == "steps,x\n2251234.0,0.75\n"
    mtime = c.stat().st_mtime_ns
    time.sleep(0.01)
    assert not normalise_csv(c) and c.stat().st_mtime_ns == mtime


# ------------------------------------------------------------------------------------------------ idempotency
def test_executing_a_chapter_twice_writes_the_same_bytes(tmp_path):
    """The shipped novgrid data, executed twice into the same temporary notebook and figures folder (as `make
    reproduce` re-executes in place): the second execution changes no byte and leaves unrelated figures alone."""
    notebook, figures = tmp_path / "01_novgrid.ipynb", tmp_path / "figures"
    figures.mkdir()
    (figures / "unrelated.csv").write_text("kept\n")
    execute_notebook("novgrid", "small", output=notebook, figures_dir=figures)
    first = snapshot(notebook, figures)
    assert {p.suffix for p in first} >= {".ipynb", ".csv", ".png", ".pdf"}
    execute_notebook("novgrid", "small", output=notebook, figures_dir=figures)
    second = snapshot(notebook, figures)
    assert second.keys() == first.keys()
    changed = [p.name for p in first if second[p][0] != first[p][0]]
    assert not changed, f"a second execution changed {changed}"
    # files whose bytes did not change are not rewritten either
    assert all(second[p][1] == first[p][1] for p in first)
    nb = nbformat.read(notebook, as_version=4)
    assert all("papermill" not in c.metadata and "execution" not in c.metadata for c in nb.cells)
    injected = next(c for c in nb.cells if "injected-parameters" in c.metadata.get("tags", []))
    # it records the folder the figures are in, not the temporary one it was executed with
    assert injected.id == reports.INJECTED_CELL_ID and f'figures_dir = "{figures.resolve()}"' in injected.source


@pytest.mark.parametrize("experiment", ["novgrid", "exploration", "worldcloner"])
def test_scale_table_reads_both_sides_from_the_sweeps(experiment):
    from otta_lib.experiments.presets import sweep

    table = reports.scale_table(experiment, "small")
    paper = sweep(experiment, "paper")
    novelties = list(dict.fromkeys(s.novelty for s in paper))
    assert len(table) == len(novelties)
    assert [t.split(" (")[0] for t in table["task (thesis)"]] == novelties
    first = next(s for s in paper if s.novelty == novelties[0])
    assert table["seeds (thesis)"].iat[0] == len({s.seed for s in paper if s.novelty == novelties[0]})
    assert table["envs (thesis)"].iat[0] == first.n_envs
    small = next(s for s in sweep(experiment, "small") if s.novelty == table["task (small)"].iat[0].split(" (")[0])
    assert table["before (small)"].iat[0] == reports._steps(small.pre_steps)


def test_scale_table_names_a_bad_scale():
    with pytest.raises(ValueError, match="scale"):
        reports.scale_table("novgrid", "huge")
