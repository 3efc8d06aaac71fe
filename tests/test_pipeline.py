"""End to end at smoke scale: sweep -> shards -> notebook executed by papermill -> figures and tables; the site."""

from __future__ import annotations

import re
import shutil
import subprocess

import nbformat
import pytest

from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.presets import sweep
from otta_lib.reports import execute_notebook, get_chapter
from otta_lib.site import build_site

FIGURES = ["novgrid_novelties_before_after", "novgrid_smoke_learning_curves", "novgrid_smoke_metrics_illustration"]
TABLES = ["novgrid_catalogue", "table_3_1_ontology", "novgrid_demonstrations", "novgrid_smoke_per_run_metrics",
          "novgrid_smoke_aggregate", "novgrid_smoke_vs_thesis"]


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pipeline")
    report = run_sweep(sweep("novgrid", "smoke"), tmp / "runs", progress=False)
    assert not report.failed
    out = execute_notebook("novgrid", "smoke", reps=200, data_dir=tmp / "runs", figures_dir=tmp / "figures",
                           output=tmp / "notebooks" / "01_novgrid.ipynb")
    return tmp, out


def test_notebook_runs_on_smoke_data_and_writes_its_figures_and_tables(executed):
    tmp, out = executed
    notebook = nbformat.read(out, as_version=4)
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    for name in FIGURES:
        for ext in ("pdf", "png"):
            assert (tmp / "figures" / f"{name}.{ext}").stat().st_size > 1000, name
    for name in TABLES:
        assert (tmp / "figures" / f"{name}.csv").exists(), name


def test_unknown_chapter_is_refused():
    with pytest.raises(ValueError, match="unknown chapter 'chess'; allowed"):
        get_chapter("chess")


CHROMIUM = shutil.which("chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom"]


def test_site_pages_render_in_a_browser_with_their_figures(executed, tmp_path):
    assert CHROMIUM, "the site test needs Debian's chromium: `make test` installs it (apt-get install chromium)"
    _, out = executed
    pages = build_site(tmp_path / "site", notebooks_dir=out.parent)
    assert [p.name for p in pages] == ["01_novgrid.html"]
    for page in pages + [tmp_path / "site" / "index.html"]:
        result = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", page.as_uri()],
                                capture_output=True, text=True, timeout=180)
        assert result.returncode == 0, result.stderr[-2000:]
        dom = result.stdout
        page_errors = [line for line in result.stderr.splitlines()
                       if "CONSOLE" in line and re.search(r"Uncaught|Error", line)]
        assert not page_errors, page_errors
        if page.name == "index.html":
            assert 'href="01_novgrid.html"' in dom
            continue
        assert "<h1" in dom and "Chapter 3" in dom
        images = re.findall(r'<img[^>]+src="data:image/png;base64,([A-Za-z0-9+/=]{1000,})"', dom)
        assert len(images) >= len(FIGURES), f"{page.name}: {len(images)} rendered figures"
