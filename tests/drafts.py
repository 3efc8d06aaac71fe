"""Executing a chapter's draft notebook (``notebooks/drafts/``) in a test, and reading what it showed."""

from __future__ import annotations

from pathlib import Path

from otta_lib import reports


def execute_draft(draft: Path, data_dir, out: Path) -> Path:
    """``draft`` executed at smoke scale on the runs in ``data_dir`` into ``out`` (the notebook and ``figures/``)."""
    recorded = {"scale": "smoke", "reps": 200, "progress": False, "data_dir": str(data_dir),
                "figures_dir": str(out / "figures")}
    return reports.run_notebook(draft, out / draft.name, out / "figures", recorded, {}, f"{draft.stem} draft, smoke")


def errors(notebook) -> list[dict]:
    """The error outputs of the executed ``notebook``."""
    return [o for o in reports.code_outputs(notebook) if o.get("output_type") == "error"]


def prose(notebook) -> str:
    """The Markdown the notebook said (``otta_lib.book_format.say``), joined, with its Markdown escapes undone."""
    return reports.shown_markdown(notebook).replace("\\", "")
