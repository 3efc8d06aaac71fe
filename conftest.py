"""How `make test` splits the suite over pytest-xdist workers (``--dist loadgroup``).

Every test file is one group, so a module-scoped fixture (a smoke sweep, a trained agent) is built once, in one
worker, as in a serial run. Two kinds of file share a group because they would interfere if run side by side:

- ``repo-tree``: the committed notebooks (nbval re-executes them, rewriting ``figures/``) and the tests that
  read or snapshot ``figures/`` and ``notebooks/`` (a half-written PNG, or a snapshot taken while a notebook
  rewrites it, would fail them).
- ``ray``: the files that start a Ray cluster, so that two clusters never start on one machine at once.

The longest groups are scheduled first (``FIRST``, measured with ``--durations``: the notebooks about 1,100 s of
a 3,000 s serial run, the smoke pipeline 520 s, Ray 430 s while its workers ran at Ray's nice 15: see
``tests/test_ray_cluster.py::WORKER_NICENESS``; chapter 5's draft notebook on its smoke sweep about 200 s since its smoke trains at ratio 8, 500 s before), so that none of them is the last to start; the
Makefile passes ``--no-loadscope-reorder`` so that xdist keeps this order. A serial run (no ``-n``) ignores the
groups and runs in collection order.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
REPO_TREE = {"tests/test_site.py", "tests/test_reports.py", "tests/test_report_guards.py", "tests/test_figure_style.py",
             "tests/test_ledgers.py"}
RAY = {"tests/test_ray_cluster.py", "tests/test_runner.py"}
FIRST = ("repo-tree", "tests/test_pipeline.py", "ray", "tests/test_dops_notebook.py")
# Chapter notebooks whose study's data has not landed yet: executed with papermill by their own tests
# (tests/test_dops_notebook.py), never compared by nbval, which would compare outputs they do not have. (Here, not in
# a notebooks/conftest.py: a second module named conftest shadows this one for tests that import it.)
collect_ignore_glob = ["notebooks/drafts/*"]


def xdist_group_of(path: Path) -> str:
    """The xdist group of a collected file (``path`` absolute): its shared group, else its own path."""
    rel = path.resolve().relative_to(ROOT).as_posix()
    if rel.startswith("notebooks/") or rel in REPO_TREE:
        return "repo-tree"
    if rel in RAY:
        return "ray"
    return rel


def pytest_collection_modifyitems(config, items):
    if "PYTEST_XDIST_WORKER" not in os.environ:  # collected by an xdist worker only
        return
    group = {item: xdist_group_of(Path(item.path)) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group[item]))
    # stable, so the nbval cells of a notebook keep their order
    items.sort(key=lambda item: FIRST.index(group[item]) if group[item] in FIRST else len(FIRST))
