"""`otta report` refuses what it must not build and places what it builds all or nothing.

* A chapter is built only from runs of its own experiment at the scale it claims; anything else is refused by
  name before the notebook executes (and every chapter notebook reads with that experiment and scale).
* The executed notebook and its figures reach their destinations together or not at all: every destination is
  checked before anything moves, and a failure while moving puts the old files back.
* Bad destinations (a folder at ``--out``, an unwritable folder, a full disk) are one line and exit 2, and no
  failure leaves its temporary ``otta-report-*`` folder behind.

Papermill is replaced by a fake that "executes" in no time (it writes a notebook, a figure and a table as the
real chapter does), so these tests check the report machinery, not the chapters.
"""

from __future__ import annotations

import ast
import errno
import json
import os
import shutil
import tempfile
from pathlib import Path
from types import SimpleNamespace

import nbformat
import pandas as pd
import pytest

from otta_lib.cli import main
from otta_lib.experiments.storage import hash_spec
from otta_lib.reports import CHAPTERS, REPO, ReportError, execute_notebook

RUNS = REPO / "data" / "runs"
NOVGRID_RUN = "DoorKeyChange-TwoKeyDoorKey-6x6-ppo-seed0"  # a shipped novgrid run at small scale


def snapshot(*paths: Path) -> dict:
    """Every file under ``paths`` (hidden ones included) with its bytes."""
    files = {}
    for path in paths:
        for f in sorted([path] if path.is_file() else path.rglob("*")):
            if f.is_file():
                files[f] = f.read_bytes()
    return files


@pytest.fixture
def temp_root(tmp_path, monkeypatch):
    """The folder ``tempfile`` makes its folders in during the test, so leftovers can be counted."""
    root = tmp_path / "tmp"
    root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    return root


@pytest.fixture
def fake_papermill(monkeypatch, temp_root):
    """``papermill.execute_notebook`` as a fake: writes a one-cell notebook, ``chart.png``, ``table.csv`` and
    ``sub/deep.csv`` (as a chapter writes its figures and tables) and counts its calls; with ``fail`` set it
    then fails in a cell, as papermill does (the executed notebook written, then ``PapermillExecutionError``)."""
    import papermill
    from papermill.exceptions import PapermillExecutionError

    state = SimpleNamespace(calls=0, fail=False)

    def execute(input_path, output_path, parameters=None, **kwargs):
        state.calls += 1
        figures = Path(parameters["figures_dir"])
        (figures / "chart.png").write_bytes(b"new chart")
        (figures / "table.csv").write_text("a,b\n1,0.5\n")
        (figures / "sub").mkdir()
        (figures / "sub" / "deep.csv").write_text("c\n2\n")
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1", id="only")])
        nbformat.write(nb, output_path)
        if state.fail:
            raise PapermillExecutionError(0, 1, "x = 1", "ValueError", "boom", ["ValueError: boom"])

    monkeypatch.setattr(papermill, "execute_notebook", execute)
    return state


@pytest.fixture
def old_report(tmp_path):
    """A report already in place: its notebook and a figures folder holding an older chart and table."""
    notebook, figures = tmp_path / "out" / "chapter.ipynb", tmp_path / "out" / "figures"
    figures.mkdir(parents=True)
    notebook.write_text("old notebook\n")
    (figures / "chart.png").write_bytes(b"old chart")
    (figures / "table.csv").write_text("a,b\n0,0\n")
    return notebook, figures, snapshot(notebook.parent)


def leftovers(temp_root: Path) -> list[str]:
    return sorted(p.name for p in temp_root.glob("otta-report-*"))


def report(capsys, *args) -> tuple[int, list[str]]:
    """``otta report ARGS`` through the CLI: its exit status and the lines it wrote to standard error."""
    rc = main(["report", *map(str, args), "--no-progress"])
    return rc, capsys.readouterr().err.splitlines()


def copy_run(src: Path, dest: Path, run_id: str, new_id: str | None = None, **spec) -> None:
    """Copy ``run_id`` from ``src`` into ``dest`` (as ``new_id``) as a valid run whose spec has ``spec``'s
    fields changed, in its manifest and in its shard's columns alike."""
    new_id = new_id or run_id
    dest.mkdir(parents=True, exist_ok=True)
    manifest = json.loads((src / f"{run_id}.json").read_text())
    manifest["spec"].update(spec)
    manifest.update(run_id=new_id, spec_hash=hash_spec(manifest["spec"]))
    (dest / f"{new_id}.json").write_text(json.dumps(manifest))
    table = pd.read_parquet(src / f"{run_id}.parquet")
    for column, value in {**spec, "run_id": new_id}.items():
        if column in table:
            table[column] = value
    table.to_parquet(dest / f"{new_id}.parquet")


# ------------------------------------------------------------------------------------------- item 2: whose data
def test_a_chapter_refuses_runs_of_another_experiment_by_name(fake_papermill, old_report, capsys):
    """Chapter 3 pointed at the WorldCloner runs: refused before executing, naming the foreign experiment."""
    notebook, figures, before = old_report
    rc, err = report(capsys, "novgrid", "--scale", "small", "--data-dir", RUNS / "worldcloner" / "small",
                     "--out", notebook, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1, err
    assert "'worldcloner'" in err[0] and "allowed" in err[0] and "'novgrid'" in err[0], err
    assert fake_papermill.calls == 0
    assert snapshot(notebook.parent) == before


def test_a_chapter_refuses_runs_of_another_scale_by_name(fake_papermill, old_report, tmp_path, capsys):
    """A folder of smoke runs read as `--scale small`: refused, naming the run and its scale; a folder mixing
    one such run among runs of the right scale is refused too."""
    notebook, figures, before = old_report
    smoke = tmp_path / "runs" / "novgrid" / "small"  # named small, holds a smoke run
    copy_run(RUNS / "novgrid" / "small", smoke, NOVGRID_RUN, scale="smoke")
    rc, err = report(capsys, "novgrid", "--scale", "small", "--data-dir", smoke, "--out", notebook,
                     "--figures-dir", figures)
    assert rc == 2 and len(err) == 1, err
    assert NOVGRID_RUN in err[0] and "'smoke'" in err[0] and "'small'" in err[0], err
    mixed = tmp_path / "mixed"
    shutil.copytree(RUNS / "novgrid" / "small", mixed)
    copy_run(RUNS / "novgrid" / "small", mixed, NOVGRID_RUN, NOVGRID_RUN.replace("seed0", "seed9"), seed=9,
             scale="smoke")
    with pytest.raises(ValueError, match=r"1 run .*seed9.*'smoke'"):
        execute_notebook("novgrid", "small", data_dir=mixed, output=notebook, figures_dir=figures)
    assert fake_papermill.calls == 0
    assert snapshot(notebook.parent) == before


def test_the_right_runs_pass_the_check(fake_papermill, tmp_path):
    """The shipped runs of a chapter, at their scale, in a folder of any name, reach the notebook."""
    runs = tmp_path / "anywhere"
    shutil.copytree(RUNS / "novgrid" / "small", runs)
    out = execute_notebook("novgrid", "small", data_dir=runs, output=tmp_path / "nb.ipynb",
                           figures_dir=tmp_path / "figures")
    assert fake_papermill.calls == 1 and out.is_file() and (tmp_path / "figures" / "chart.png").is_file()


def _read_runs_calls(source: str) -> list[ast.Call]:
    code = "\n".join(line for line in source.splitlines() if not line.lstrip().startswith(("%", "!")))
    return [node for node in ast.walk(ast.parse(code)) if isinstance(node, ast.Call)
            and getattr(node.func, "id", getattr(node.func, "attr", None)) == "read_runs"]


@pytest.mark.parametrize("chapter", list(CHAPTERS))
def test_every_chapter_notebook_reads_its_own_experiment_at_its_scale(chapter):
    """The notebook itself never reads a folder's runs unfiltered: each ``read_runs`` call names the chapter's
    experiment and the ``scale`` parameter, so a notebook executed by hand refuses foreign runs as well."""
    spec = CHAPTERS[chapter]
    nb = nbformat.read(REPO / "notebooks" / spec.notebook, as_version=4)
    calls = [call for cell in nb.cells if cell.cell_type == "code" for call in _read_runs_calls(cell.source)]
    assert calls, f"{spec.notebook} reads no runs"
    for call in calls:
        keywords = {k.arg: k.value for k in call.keywords}
        assert isinstance(keywords.get("experiment"), ast.Constant), ast.unparse(call)
        assert keywords["experiment"].value == spec.experiment, ast.unparse(call)
        assert isinstance(keywords.get("scale"), ast.Name) and keywords["scale"].id == "scale", ast.unparse(call)


# ------------------------------------------------------------------------------------- item 5: all or nothing
def test_a_folder_at_out_is_refused_before_anything_runs_or_moves(fake_papermill, old_report, temp_root, capsys):
    notebook, figures, before = old_report
    folder = notebook.parent / "a-folder.ipynb"
    folder.mkdir()
    rc, err = report(capsys, "novgrid", "--out", folder, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1 and str(folder) in err[0] and "folder" in err[0], err
    assert fake_papermill.calls == 0
    assert snapshot(notebook.parent) == before
    assert leftovers(temp_root) == []


def test_figures_dir_under_a_file_is_refused_before_anything_runs(fake_papermill, old_report, temp_root, capsys):
    notebook, figures, before = old_report
    rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", notebook / "figures")
    assert rc == 2 and len(err) == 1 and str(notebook) in err[0] and "not a folder" in err[0], err
    rc, err = report(capsys, "novgrid", "--out", notebook / "nb.ipynb", "--figures-dir", figures)
    assert rc == 2 and len(err) == 1 and "not a folder" in err[0], err
    assert fake_papermill.calls == 0
    assert snapshot(notebook.parent) == before


_REAL_REPLACE, _REAL_MKSTEMP = os.replace, tempfile.mkstemp


@pytest.mark.parametrize(("step", "code"), [("replace", errno.EROFS), ("replace", errno.ENOSPC),
                                            ("stage", errno.ENOSPC), ("stage", errno.EACCES)])
def test_a_notebook_that_cannot_be_placed_leaves_the_old_report_whole(fake_papermill, old_report, temp_root,
                                                                      monkeypatch, capsys, step, code):
    """The notebook's destination fails after the checks (a full disk, a folder turned read-only): either while
    its new bytes are written beside it (``stage``) or when they replace it (``replace``). The figures, checked
    and movable, must not be left new beside the old notebook: the old report stays as it was, byte for byte,
    with no temporary file beside it, and the error is one line."""
    notebook, figures, before = old_report

    def fail_for_the_notebook(real, target):
        def wrapper(*args, **kwargs):
            if target(*args, **kwargs):
                raise OSError(code, os.strerror(code), str(notebook))
            return real(*args, **kwargs)
        return wrapper

    if step == "replace":  # the new notebook onto the old one; putting the old one back still works
        monkeypatch.setattr(os, "replace", fail_for_the_notebook(
            _REAL_REPLACE, lambda src, dst, **kw: Path(dst) == notebook and ".tmp-" in Path(src).name))
    else:
        monkeypatch.setattr(tempfile, "mkstemp", fail_for_the_notebook(
            _REAL_MKSTEMP, lambda *a, dir=None, prefix=None, **kw: prefix is not None
            and prefix.startswith(f".{notebook.name}.") and Path(dir) == notebook.parent))
    rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1 and os.strerror(code) in err[0] and "unchanged" in err[0], err
    assert fake_papermill.calls == 1
    assert snapshot(notebook.parent) == before
    assert not (figures / "sub").exists()  # the folder it made for a new table is gone with the table
    assert leftovers(temp_root) == []


def test_an_old_file_that_cannot_be_put_back_is_named_with_where_its_bytes_are(fake_papermill, old_report,
                                                                               monkeypatch, capsys):
    """The undo itself fails for one figure: the error says so, and where that figure's old bytes are kept."""
    notebook, figures, before = old_report
    chart = figures / "chart.png"

    def replace(src, dst, **kwargs):
        src, dst = Path(src), Path(dst)
        if (dst == notebook and ".tmp-" in src.name) or (dst == chart and ".old-" in src.name):
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(dst))
        return _REAL_REPLACE(src, dst, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1 and f"could not put back {chart} (its old file is " in err[0], err
    kept = Path(err[0].split("its old file is ")[1].rstrip(")"))
    assert kept.read_bytes() == before[chart] and notebook.read_bytes() == before[notebook]
    assert (figures / "table.csv").read_bytes() == before[figures / "table.csv"]


def test_a_report_places_its_new_files_and_keeps_the_others(fake_papermill, old_report, temp_root):
    notebook, figures, before = old_report
    (figures / "unrelated.csv").write_text("kept\n")
    execute_notebook("novgrid", "small", output=notebook, figures_dir=figures)
    assert (figures / "chart.png").read_bytes() == b"new chart"
    assert (figures / "sub" / "deep.csv").read_text() == "c\n2\n"
    assert (figures / "unrelated.csv").read_text() == "kept\n"
    assert nbformat.read(notebook, as_version=4).cells[0].source == "x = 1"
    assert sorted(p.name for p in notebook.parent.rglob(".*")) == []  # no staged file or old copy left
    assert leftovers(temp_root) == []


# -------------------------------------------------------------------------------- item 8 and 5: failure paths
def test_a_failed_cell_leaves_no_temporary_folder(fake_papermill, old_report, temp_root, capsys):
    notebook, figures, before = old_report
    fake_papermill.fail = True
    with pytest.raises(ReportError, match=r"failed in cell In \[1\]: ValueError: boom") as failure:
        execute_notebook("novgrid", "small", output=notebook, figures_dir=figures)
    assert "\n" not in str(failure.value)
    # the failed execution is kept in memory for reading, not in a folder left behind
    assert failure.value.executed.cells[0].source == "x = 1"
    rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1, err
    assert snapshot(notebook.parent) == before
    assert leftovers(temp_root) == []


def test_a_crash_before_the_notebook_ran_leaves_no_temporary_folder(fake_papermill, monkeypatch, old_report,
                                                                    temp_root, capsys):
    """A full temporary disk while papermill writes: one line, nothing moved, nothing left."""
    import papermill

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(temp_root))

    monkeypatch.setattr(papermill, "execute_notebook", full)
    notebook, figures, before = old_report
    rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", figures)
    assert rc == 2 and len(err) == 1 and os.strerror(errno.ENOSPC) in err[0], err
    assert snapshot(notebook.parent) == before
    assert leftovers(temp_root) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_destination_is_one_line_before_anything_runs(fake_papermill, old_report, temp_root, capsys):
    notebook, figures, before = old_report
    figures.chmod(0o555)
    try:
        rc, err = report(capsys, "novgrid", "--out", notebook, "--figures-dir", figures)
    finally:
        figures.chmod(0o755)
    assert rc == 2 and len(err) == 1 and str(figures) in err[0] and "not writable" in err[0], err
    assert fake_papermill.calls == 0
    assert snapshot(notebook.parent) == before
    assert leftovers(temp_root) == []
