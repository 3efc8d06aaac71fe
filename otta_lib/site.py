"""``make site``: an offline static HTML site of the executed chapter notebooks (nbconvert; no web at build time)."""

from __future__ import annotations

import html
from pathlib import Path

import nbformat

from otta_lib.reports import CHAPTERS, REPO


def build_site(site_dir=None, notebooks_dir=None) -> list[Path]:
    """Write one page per executed chapter notebook plus ``index.html``; returns the chapter pages.

    Figures are the notebooks' own outputs, embedded in the pages, so the site is a folder that opens offline.
    A notebook that was never executed is an error (a page without results would look like one with them).
    """
    from nbconvert import HTMLExporter

    site_dir = Path(site_dir) if site_dir else REPO / "site"
    notebooks_dir = Path(notebooks_dir) if notebooks_dir else REPO / "notebooks"
    site_dir.mkdir(parents=True, exist_ok=True)
    exporter = HTMLExporter(template_name="lab")
    pages, links = [], []
    # the chapters, then the report card of an outside agent (A2C) through the OTTA suite
    pages_of = [(c.notebook, f"otta report {c.name}") for c in CHAPTERS.values()]
    pages_of.append(("report_card.ipynb", "otta evaluate examples/a2c_agent.py:make"))
    for notebook_name, command in pages_of:
        path = notebooks_dir / notebook_name
        if not path.exists():
            continue
        notebook = nbformat.read(path, as_version=4)
        if not any(cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"):
            raise ValueError(f"{path} has no outputs: execute it first ({command})")
        body, _ = exporter.from_notebook_node(notebook)
        page = site_dir / f"{Path(notebook_name).stem}.html"
        page.write_text(body, encoding="utf-8")
        pages.append(page)
        links.append(f'<li><a href="{page.name}">{html.escape(notebook_name)}</a></li>')
    index = ("<!doctype html><html><head><meta charset='utf-8'><title>otta: the chapters</title></head><body>"
             "<h1>otta: online test-time adaptation in RL</h1><p>The executed chapter notebooks.</p>"
             f"<ul>{''.join(links)}</ul></body></html>")
    (site_dir / "index.html").write_text(index, encoding="utf-8")
    return pages
