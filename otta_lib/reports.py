"""Chapters: which sweep feeds which notebook, and regenerating them (``make reproduce``, ``otta report``).

Regenerating a chapter is all-or-nothing and repeatable:

* arguments are checked before anything runs (:func:`check_report_arguments`), among them that every run in
  the folder is of the chapter's experiment at the scale the report claims (:func:`check_runs_scope`), and that
  the notebook and figures can be written where they go (:func:`check_destination`);
* the notebook executes into a temporary notebook file and a temporary figures folder, and its notebook and the
  files it wrote are moved into place only when every cell ran, as one step that is undone on failure
  (:func:`_place_all`), so a failed report leaves the committed notebook and ``figures/`` as they were; the
  temporary folder is removed on every path;
* what an execution leaves that is not a function of the data and parameters (timestamps, durations, machine
  paths, papermill's fresh cell id, floating-point noise in the last digits of the tables) is normalised here, in
  one place (:func:`normalise_notebook`, :func:`normalise_csv`), so executing a chapter twice on the same data
  writes the same bytes.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from otta_lib.experiments.storage import SCALES, read_manifest

REPO = Path(__file__).resolve().parent.parent
# The id of the cell papermill injects with the parameters. papermill gives it a fresh random id on every
# execution; a fixed one keeps a regenerated notebook byte-identical (ids allow [a-zA-Z0-9-_], 1-64 chars).
INJECTED_CELL_ID = "injected-parameters"
# Keys of papermill's notebook-level metadata that describe one execution (when, how long, from where on which
# machine) rather than the notebook; dropped so that a re-execution changes no byte.
_VOLATILE_NOTEBOOK_KEYS = ("start_time", "end_time", "duration", "input_path", "output_path", "exception")
# Keys of a cell's metadata that describe one execution: papermill's per-cell start/end/duration/status/exception
# and nbclient's iopub/shell timestamps.
_VOLATILE_CELL_KEYS = ("papermill", "execution")
# Significant digits kept in a non-integer number of a written table. Some tables hold float32 statistics (REVD's
# rewards, summed in float32) whose 7th digit differs between machines: the order of a floating-point sum follows
# the CPU's SIMD kernels. Six digits sit above that noise (float32 carries about seven) and beyond any precision
# a table is read to; a value that straddles a rounding boundary can still flip its last digit.
CSV_SIGNIFICANT_DIGITS = 6
_NUMBER = re.compile(r"[+-]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?")


class ReportError(RuntimeError):
    """A chapter notebook failed to execute or to be placed; nothing it would have written was moved into place.

    ``executed`` is the failed execution when a cell failed (the ``nbformat`` notebook with the error in its
    cell, in memory: its temporary folder is removed like every other), else ``None``.
    """

    def __init__(self, message: str, executed=None):
        super().__init__(message)
        self.executed = executed


@dataclass(frozen=True)
class Chapter:
    name: str
    notebook: str
    experiment: str


CHAPTERS = {c.name: c for c in (
    Chapter("novgrid", "01_novgrid.ipynb", "novgrid"),
    Chapter("exploration", "02_exploration.ipynb", "exploration"),
    Chapter("worldcloner", "04_worldcloner.ipynb", "worldcloner"),
)}


def get_chapter(name: str) -> Chapter:
    if name not in CHAPTERS:
        raise ValueError(f"unknown chapter {name!r}; allowed: {sorted(CHAPTERS)}")
    return CHAPTERS[name]


def check_scale(scale) -> str:
    """``scale`` if it is one of :data:`SCALES`, else a ``ValueError`` naming it and the allowed ones."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(SCALES)}")
    return scale


def check_reps(reps) -> int:
    """``reps`` (bootstrap resamples) if it is a positive ``int`` (not a bool), else a ``ValueError``."""
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive integer (bootstrap resamples), got {reps!r}")
    return reps


def default_data_dir(chapter: str, scale: str) -> Path:
    """Where a chapter's runs at ``scale`` live: ``data/runs/EXPERIMENT/SCALE``."""
    return REPO / "data" / "runs" / get_chapter(chapter).experiment / scale


def foreign_runs(data_dir, experiment: str, scale: str) -> dict[tuple, list[str]]:
    """The runs in ``data_dir`` whose manifests say they are of another experiment or scale than ``experiment``
    at ``scale``: ``{(their experiment, their scale): [run ids]}``, empty when there are none.

    Read from the manifests' specs only (cheap: no shard is opened). A run without a readable manifest is not
    listed: it is not a valid run, and the reader refuses it by name when the notebook reads the folder.
    """
    found = {}
    data_dir = Path(data_dir)
    # hidden files are writes in progress and claims, not runs (as the storage's scan reads them)
    for path in sorted(p for p in data_dir.glob("*.json") if not p.name.startswith(".")):
        try:
            manifest = read_manifest(data_dir, path.stem)
        except ValueError:
            continue
        spec = (manifest or {}).get("spec")
        if not isinstance(spec, dict):
            continue
        scope = (spec.get("experiment"), spec.get("scale"))
        if scope != (experiment, scale):
            found.setdefault(scope, []).append(path.stem)
    return found


def _some(names: list[str], shown: int = 3) -> str:
    """``names`` for one line: the first ``shown`` and how many more."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def check_runs_scope(chapter: str, scale: str, data_dir) -> None:
    """Refuse a run folder holding any run that is not of ``chapter``'s experiment at ``scale``.

    A chapter built from such runs would show another study's numbers, or one scale's numbers labelled as
    another's. The ``ValueError`` is one line naming the foreign runs, what they are, and what is allowed.
    """
    experiment = get_chapter(chapter).experiment
    found = foreign_runs(data_dir, experiment, scale)
    if not found:
        return
    count = sum(len(ids) for ids in found.values())
    what = "; ".join(f"{_some(ids)} ({e!r} at {s!r} scale)" for (e, s), ids in sorted(found.items(), key=str))
    raise ValueError(f"{data_dir}: {count} run{'s are' if count > 1 else ' is'} not of chapter {chapter!r} at "
                     f"{scale!r} scale: {what}; allowed: only runs of experiment {experiment!r} at scale "
                     f"{scale!r} (pass the folder of those runs, or the scale they have)")


def check_report_arguments(chapter: str, scale: str, reps, data_dir=None) -> Path:
    """Check a report's arguments before anything executes; returns the run folder it will read.

    Raises ``ValueError`` for an unknown chapter or scale, a ``reps`` that is not a positive integer, or a run
    folder holding runs of another experiment or scale (:func:`check_runs_scope`), and ``FileNotFoundError``
    when the run folder does not exist or holds no run shard (``*.parquet``), saying how to produce the runs.
    Whether the shards are valid runs is checked by the notebook when it reads them, with the chapter's
    experiment and scale (a failure there moves nothing into place either).
    """
    get_chapter(chapter)
    check_scale(scale)
    check_reps(reps)
    data = Path(data_dir) if data_dir is not None else default_data_dir(chapter, scale)
    experiment = get_chapter(chapter).experiment
    hint = f"run the sweep first: `otta run {experiment} --scale {scale}`"
    if not data.is_dir():
        raise FileNotFoundError(f"{data}: no such run folder for chapter {chapter!r} at {scale!r} scale; {hint}")
    # hidden files are writes in progress and claims, not runs (as the storage's scan reads them)
    if not any(not p.name.startswith(".") for p in data.glob("*.parquet")):
        raise FileNotFoundError(f"{data}: no run shards (*.parquet) for chapter {chapter!r} at {scale!r} scale; "
                                f"{hint}")
    check_runs_scope(chapter, scale, data)
    return data


# ------------------------------------------------------------------------------------------------ normalising
def _injected_source(parameters: dict) -> str:
    from papermill.translators import translate_parameters

    return translate_parameters("python3", "python", parameters, "Parameters")


def normalise_notebook(nb, parameters: dict | None = None):
    """Strip what one execution adds that is not a function of the notebook, its data and its parameters.

    In place, and returns ``nb`` (an ``nbformat`` notebook papermill executed): drops every cell's
    ``metadata.papermill`` and ``metadata.execution`` (timestamps, durations, status), the timing, paths and
    exception of the notebook-level ``metadata.papermill``, merges a cell's consecutive stream outputs of one
    name (nbconvert's ``CoalesceStreamsPreprocessor``: the kernel flushes prints on a timer, so how a cell's
    text splits into outputs depends on the machine's load; streams a figure separates stay apart), and gives
    the injected-parameters cell the fixed id :data:`INJECTED_CELL_ID` (every other cell keeps the id it has in
    the source notebook). With ``parameters``, the injected-parameters cell and ``metadata.papermill.parameters``
    are rewritten to them: the notebook then records the parameters a reader should use (e.g. the real figures
    folder) rather than the temporary ones it was executed with.
    """
    from nbconvert.preprocessors import CoalesceStreamsPreprocessor

    coalesce = CoalesceStreamsPreprocessor()
    for index, cell in enumerate(nb.cells):
        for key in _VOLATILE_CELL_KEYS:
            cell.metadata.pop(key, None)
        if cell.cell_type == "code":
            coalesce.preprocess_cell(cell, {}, index)
        if "injected-parameters" in cell.metadata.get("tags", []):
            cell["id"] = INJECTED_CELL_ID
            if parameters is not None:
                cell.source = _injected_source(parameters)
    papermill = nb.metadata.get("papermill")
    if papermill is not None:
        for key in _VOLATILE_NOTEBOOK_KEYS:
            papermill.pop(key, None)
        if parameters is not None:
            papermill["parameters"] = dict(parameters)
    return nb


def _round_number(text: str) -> str:
    if "." not in text and "e" not in text.lower():
        return text  # an integer as written: exact, keep it
    x = float(text)
    if not math.isfinite(x) or x == 0:
        return text
    # CSV_SIGNIFICANT_DIGITS significant digits, but never rounded above the units: step counts stay exact.
    decimals = max(0, CSV_SIGNIFICANT_DIGITS - 1 - math.floor(math.log10(abs(x))))
    rounded = round(x, decimals)
    # a value rounding leaves as it is keeps its spelling ("2.25e+06", "0.75")
    return text if rounded == x else repr(rounded)


def normalise_csv(path) -> bool:
    """Round every non-integer number of the CSV table at ``path`` to :data:`CSV_SIGNIFICANT_DIGITS` digits.

    Rewrites the file only when a field changes (returns whether it did). A field that is written as an integer,
    or is not a number (text, ``nan``, a formatted interval), is left as written; rounding never goes above the
    units, so an integer-valued float (``20480.0``) stays exact; a number rounding does not change keeps its
    spelling. Quoting and line endings follow pandas'
    ``to_csv`` defaults (minimal quoting, ``\\n``), which the notebooks use.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    new_rows = [[_round_number(f) if _NUMBER.fullmatch(f) else f for f in row] for row in rows]
    if new_rows == rows:
        return False
    out = io.StringIO(newline="")
    csv.writer(out, lineterminator="\n").writerows(new_rows)
    path.write_text(out.getvalue(), encoding="utf-8", newline="")
    return True


# ------------------------------------------------------------------------------------------------ moving in
def check_destination(path, *, folder: bool = False) -> Path:
    """Refuse a destination a report cannot write, before anything runs or moves; returns ``path``.

    A file destination (``folder=False``) must not be a folder; a folder destination must not be a file. Where
    entries are made (the folder itself, or a file's folder; or, where those do not exist yet, the nearest
    existing folder above, in which the missing ones will be made) must be a writable folder. Raises
    ``ValueError`` (a folder where a file goes), ``NotADirectoryError`` (a file where a folder goes) or
    ``PermissionError`` (not writable), each one line naming ``path``.
    """
    path = Path(path)
    if not folder and path.is_dir():
        raise ValueError(f"{path}: is a folder; a report writes its notebook to a file path (e.g. "
                         f"{path / 'chapter.ipynb'})")
    parent = path if folder else path.parent
    # exists() is False below a file (NotADirectoryError is swallowed), so this stops at the file
    existing = next(p for p in (parent, *parent.parents) if p.exists())
    if not existing.is_dir():
        raise NotADirectoryError(f"{path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(f"{path}: {existing} is not writable")
    return path


class _Unplaced(Exception):
    """Moving files into place failed (``cause``, an ``OSError``) and was undone, except ``unrestored``:
    ``[(destination, where its old bytes are, or None when the new file could not be removed)]``."""

    def __init__(self, cause: OSError, unrestored: list):
        super().__init__(str(cause))
        self.cause, self.unrestored = cause, unrestored


def _beside(dest: Path, kind: str) -> Path:
    """A fresh hidden file beside ``dest`` (``.NAME.KIND-XXXX``): same folder, so renames to ``dest`` are atomic."""
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.{kind}-", dir=dest.parent)
    os.close(fd)
    return Path(name)


def _make_folders(folder: Path) -> list[Path]:
    """Make ``folder`` and its missing parents; returns those it made, outermost first (to undo)."""
    made = []
    for path in [p for p in (folder, *folder.parents) if not p.exists()][::-1]:
        try:
            path.mkdir()
        except FileExistsError:
            continue  # made meanwhile by another process: not ours to remove
        made.append(path)
    return made


def _place_all(moves: list[tuple[Path, Path]]) -> list[Path]:
    """Put every ``src``'s bytes at its ``dest``, all of them or none; returns the destinations that changed.

    A ``dest`` already holding the same bytes is not touched (an unchanged figure keeps its modification
    time). Every other destination is checked first (:func:`check_destination`); then every new file is
    written beside its destination (where a full disk or an unwritable folder fails, before any destination
    changed); only then does each replace its destination, the old file set aside beside it until all are in
    place. A failure on the way undoes everything done (old files back, new files, staged files and the
    folders made removed) and raises :class:`_Unplaced`.
    """
    pending = [(src, dest) for src, dest in moves if not (dest.is_file() and dest.read_bytes() == src.read_bytes())]
    for _, dest in pending:
        check_destination(dest)
    made, staged, replaced = [], [], []  # replaced: (dest, its old file set aside, or None: it had none)
    try:
        for src, dest in pending:
            made += _make_folders(dest.parent)
            tmp = _beside(dest, "tmp")
            staged.append((tmp, dest))
            shutil.copyfile(src, tmp)
            os.chmod(tmp, 0o644)
        for tmp, dest in staged:
            replaced.append((dest, _set_aside(dest) if dest.exists() else None))
            os.replace(tmp, dest)
    except OSError as err:
        raise _Unplaced(err, _undo(made, staged, replaced)) from err
    for _, old in replaced:
        if old is not None:
            old.unlink(missing_ok=True)  # every new file is in place: the old ones are no longer needed
    return [dest for _, dest in pending]


def _set_aside(dest: Path) -> Path:
    """Rename ``dest`` to a fresh hidden file beside it and return that; on failure ``dest`` is as it was."""
    old = _beside(dest, "old")
    try:
        os.replace(dest, old)
    except BaseException:
        old.unlink(missing_ok=True)
        raise
    return old


def _undo(made: list[Path], staged: list, replaced: list) -> list:
    """Put back what :func:`_place_all` had done when it failed; returns what could not be put back."""
    unrestored = []
    for dest, old in reversed(replaced):
        try:
            if old is None:
                dest.unlink(missing_ok=True)
            else:
                os.replace(old, dest)
        except OSError:
            unrestored.append((dest, old))
    for path in [tmp for tmp, _ in staged] + list(reversed(made)):
        try:
            path.rmdir() if path.is_dir() else path.unlink(missing_ok=True)
        except OSError:
            pass  # a folder that is not empty: something else wrote there meanwhile
    return unrestored


def _relative_to_notebooks(path: Path) -> str:
    """``path`` as the notebook should record it: relative to ``notebooks/`` when inside the repository (so the
    committed notebook names no machine's paths), else absolute."""
    path = path.resolve()
    try:
        return os.path.relpath(path, REPO / "notebooks") if path.is_relative_to(REPO) else str(path)
    except ValueError:  # another drive (Windows)
        return str(path)


def execute_notebook(chapter: str, scale: str = "small", *, reps: int = 2000, data_dir=None, figures_dir=None,
                     output=None, progress: bool = False) -> Path:
    """Execute a chapter notebook with papermill (kernel ``python3``, cwd ``notebooks/``); returns ``output``.

    The source is ``notebooks/NOTEBOOK``; ``output`` defaults to it (in place). ``data_dir`` defaults to
    ``data/runs/EXPERIMENT/SCALE`` and ``figures_dir`` to ``figures/``; both reach the notebook's parameters
    cell, so a test can run it on other data into a temporary folder. ``progress`` shows papermill's progress
    bar on the terminal; the notebook's own ``progress`` parameter is always ``False`` (no bars in its outputs).

    All or nothing: the arguments (:func:`check_report_arguments`: among them, only runs of the chapter's
    experiment at ``scale``) and the destinations are checked first; the notebook executes into a temporary
    notebook and figures folder; only when every cell ran are the notebook (normalised,
    :func:`normalise_notebook`) and the files the notebook wrote (tables normalised, :func:`normalise_csv`)
    moved to ``output`` and ``figures_dir``, as one step undone on failure. Files already in ``figures_dir``
    that this execution did not write stay. A failed cell or placement raises a one-line :class:`ReportError`
    naming the cause, with ``output`` and ``figures_dir`` untouched (the failed execution is its ``executed``).
    """
    spec = get_chapter(chapter)
    data = check_report_arguments(chapter, scale, reps, data_dir)
    source = REPO / "notebooks" / spec.notebook
    output = Path(output) if output is not None else source
    figures = Path(figures_dir) if figures_dir is not None else REPO / "figures"
    # What the notebook records: paths relative to notebooks/ inside the repository, absolute outside it.
    # The notebook's own ``progress`` is always off: a progress bar in a cell's output would differ between
    # executions, and the terminal's bar (papermill's, ``progress``) must not change the notebook's bytes.
    recorded = {"scale": scale, "reps": reps, "progress": False, "data_dir": _relative_to_notebooks(data),
                "figures_dir": _relative_to_notebooks(figures)}
    return run_notebook(source, output, figures, recorded, {}, f"{chapter}, {scale} scale", progress=progress)


def run_notebook(source: Path, output: Path, figures: Path, recorded: dict, overrides: dict, label: str,
                 progress: bool = False) -> Path:
    """Execute ``source`` with papermill, all or nothing, into ``output`` and its files into ``figures``.

    ``recorded`` are the parameters the executed notebook shows (paths relative to ``notebooks/``);
    ``overrides`` replace some of them for the execution only (e.g. absolute data paths); ``figures_dir`` always
    points the execution at a temporary folder. ``output`` and ``figures`` are checked before it executes
    (:func:`check_destination`). Only when every cell ran are the notebook (normalised) and the files it wrote
    (CSV tables normalised) moved into place, as one step undone on failure (:func:`_place_all`). A failed
    cell, or an ``OSError`` while executing or moving (a full disk, an unwritable folder), raises a one-line
    :class:`ReportError` naming ``label`` and the cause, with ``output`` and ``figures`` as they were. The
    temporary folder is removed whatever happens.
    """
    import nbformat
    import papermill
    from papermill.exceptions import PapermillExecutionError

    output, figures = check_destination(output), check_destination(figures, folder=True)
    unchanged = f"{output} and {figures} are unchanged"
    try:
        work = Path(tempfile.mkdtemp(prefix=f"otta-report-{source.stem}-"))
    except OSError as err:
        raise ReportError(f"{source.name} ({label}) could not start: {err}; {unchanged}") from err
    try:
        executed, work_figures = work / source.name, work / "figures"
        try:
            work_figures.mkdir()
            papermill.execute_notebook(str(source), str(executed),
                                       parameters={**recorded, **overrides, "figures_dir": str(work_figures)},
                                       kernel_name="python3", cwd=str(REPO / "notebooks"), progress_bar=progress)
        except PapermillExecutionError as err:
            raise ReportError(f"{source.name} ({label}) failed in cell In [{err.exec_count}]: {err.ename}: "
                              f"{err.evalue}; {unchanged}", _read_failed(executed)) from err
        except OSError as err:
            raise ReportError(f"{source.name} ({label}) could not execute: {err}; {unchanged}") from err
        try:
            nb = normalise_notebook(nbformat.read(executed, as_version=4), recorded)
            written = sorted(p for p in work_figures.rglob("*") if p.is_file())
            for path in written:
                if path.suffix == ".csv":
                    normalise_csv(path)
            staged = work / "normalised.ipynb"
            nbformat.write(nb, staged)
            # the notebook last: a reader who sees the new notebook finds its figures already there
            _place_all([(path, figures / path.relative_to(work_figures)) for path in written] + [(staged, output)])
        except OSError as err:
            raise ReportError(f"{source.name} ({label}) was not placed: {err}; {unchanged}") from err
        except _Unplaced as err:
            if not err.unrestored:
                raise ReportError(f"{source.name} ({label}) was not placed: {err.cause}; {unchanged}") from err
            lost = ", ".join(f"{dest} (its old file is {old})" if old else f"{dest} (new, not removed)"
                             for dest, old in err.unrestored)
            raise ReportError(f"{source.name} ({label}) was not placed: {err.cause}; could not put back "
                              f"{lost}") from err
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return output


def code_outputs(notebook) -> list[dict]:
    """Every output of ``notebook``'s code cells, in cell order; ``notebook`` is a path or a read nbformat node."""
    import nbformat

    if isinstance(notebook, (str, os.PathLike)):
        notebook = nbformat.read(notebook, as_version=4)
    return [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def shown_markdown(notebook) -> str:
    """The Markdown an executed notebook displayed (``book_format.say``'s ``text/markdown`` outputs), joined by
    newlines, as written (Markdown escapes kept)."""
    return "\n".join(o["data"]["text/markdown"] for o in code_outputs(notebook) if "text/markdown" in o.get("data", {}))


def _read_failed(executed: Path):
    """The failed execution papermill wrote (the notebook with the error in its cell), or ``None``."""
    import nbformat

    try:
        return nbformat.read(executed, as_version=4)
    except Exception:  # papermill failed before writing it, or wrote half: the error message says enough
        return None


def reproduce(scale: str = "small", *, executor: str = "serial", workers: int = 1, reps: int = 2000,
              progress: bool = True, replace: bool = False) -> None:
    """For every chapter: run the missing shards of its sweep at ``scale``, then execute its notebook.

    Finished runs are skipped, so on complete data this trains nothing; a finished run of another spec or agent
    configuration (a preset that changed) is retrained only with ``replace`` (the old run is kept in
    ``replaced/``), else the sweep refuses before training anything; each notebook's execution is all or
    nothing (:func:`execute_notebook`), and regenerating from the same data writes the same bytes.
    """
    from otta_lib.experiments.executors import EXECUTORS, run_sweep
    from otta_lib.experiments.presets import sweep

    check_scale(scale)
    check_reps(reps)
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; allowed: {list(EXECUTORS)}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    for chapter in CHAPTERS.values():
        out = default_data_dir(chapter.name, scale)
        report = run_sweep(sweep(chapter.experiment, scale), out, executor=executor, workers=workers,
                           progress=progress, replace=replace)
        print(f"{chapter.name}: {report}")
        if report.failed:
            raise RuntimeError(f"{chapter.name}: {len(report.failed)} runs failed; see their manifests in {out}")
        execute_notebook(chapter.name, scale, reps=reps, progress=progress)
        print(f"{chapter.name}: executed notebooks/{chapter.notebook} at {scale} scale")


# ------------------------------------------------------------------------------------------ tables as printed
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def unit_exponent(values, *, threshold: float = 1000.0) -> int:
    """The power of ten a table column is printed in, as the thesis prints its step counts (×10⁵).

    ``floor(log10)`` of the median finite, non-zero ``|value|`` when that median is at least ``threshold``;
    otherwise 0: returns, probabilities and ratios are printed as they are. An empty column is 0.
    """
    import numpy as np

    v = np.abs(np.asarray(values, dtype=float))
    v = v[np.isfinite(v) & (v > 0)]
    if not len(v) or np.median(v) < threshold:
        return 0
    return int(math.floor(math.log10(np.median(v))))


def unit_label(exponent: int, unit: str = "") -> str:
    """A column's unit: ``"×10⁵ env steps"`` (``unit`` after the factor), or ``unit`` alone for exponent 0."""
    factor = f"×10{str(exponent).translate(_SUPERSCRIPT)}" if exponent else ""
    return " ".join(part for part in (factor, unit) if part)


def scaled_cell(row, exponent: int, *, digits: int = 3) -> str:
    """:func:`otta_lib.stats.format_ci` of an aggregate ``row`` (``estimate, ci_low, ci_high, n_runs``) in units
    of ``10**exponent``: ``"0.961 [0.549, 1.12] (n=4)"`` for 9.61e4 [5.49e4, 1.12e5] at exponent 5. The counts
    of a row of :func:`otta_lib.stats.efficiency_over_runs` (``runs, failed, old_path, undefined``), where the row
    has them, are passed on, so the cell says which runs it left out and why."""
    from otta_lib import stats

    scale = 10.0 ** -exponent
    scaled = {k: row[k] * scale if row.get(k) is not None else None for k in ("estimate", "ci_low", "ci_high")}
    counts = {k: row.get(k) for k in ("runs", "failed", "old_path", "undefined") if row.get(k) is not None}
    return stats.format_ci({**scaled, "n_runs": row["n_runs"], **counts}, digits=digits)


def _steps(n: int) -> str:
    """A step count as the tables print budgets: 500k, 2.5M."""
    for size, suffix in ((1_000_000, "M"), (1_000, "k")):
        if n >= size:
            return f"{n / size:g}{suffix}"
    return str(n)


def scale_table(experiment: str, scale: str) -> pd.DataFrame:
    """What a chapter's study runs at ``scale`` beside the thesis's setting (the ``paper`` preset), one row per
    task: the env and grid, steps before and after the injection, seeds, parallel envs per run and the
    evaluation schedule. Both sides are read from the sweeps the runner executes (``presets.sweep``), so the
    table cannot drift from the runs. Tasks are paired in the presets' order; where ``scale`` substitutes a task
    (chapter 4's cartpole for the thesis's walker) the two names differ on the row."""
    import pandas as pd

    from otta_lib.experiments.presets import sweep

    check_scale(scale)

    def tasks(s: str) -> list:
        seen = {}
        for spec in sweep(experiment, s):
            seen.setdefault(spec.novelty, []).append(spec)
        return list(seen.values())

    def describe(specs) -> dict:
        first = specs[0]
        env = first.env_id.split("/")[-1].removesuffix("-v0")
        grid = f"{first.size}×{first.size}" if first.size else "dm_control (state)"
        return {"task": f"{first.novelty} ({env})", "grid": grid, "before": _steps(first.pre_steps),
                "after": _steps(first.post_steps), "seeds": len({s.seed for s in specs}), "envs": first.n_envs,
                "evaluation": f"{first.eval_episodes} episodes every {_steps(first.eval_every)} steps"}

    ours, thesis = tasks(scale), tasks("paper")
    if len(ours) != len(thesis):
        raise ValueError(f"{experiment}: {len(ours)} tasks at {scale} but {len(thesis)} in the paper preset")
    rows = []
    for mine, theirs in zip(ours, thesis):
        a, b = describe(mine), describe(theirs)
        rows.append({f"{k} ({side})": v for side, d in ((scale, a), ("thesis", b)) for k, v in d.items()})
    order = [f"{k} ({side})" for k in ("task", "grid", "before", "after", "seeds", "envs", "evaluation")
             for side in (scale, "thesis")]
    return pd.DataFrame(rows)[order]
