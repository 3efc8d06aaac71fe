"""The xdist groups of conftest.py keep apart the test files that would interfere when run side by side."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import ROOT, xdist_group_of

TEST_FILES = sorted(p for p in (ROOT / "tests").glob("test_*.py") if p.name != Path(__file__).name)  # not its own patterns
# how a test file reaches the committed notebooks/ or figures/ (which nbval rewrites) rather than a tmp copy
REPO_TREE_USE = re.compile(r'(REPO|parent\.parent|parents\[1\]) / "(figures|notebooks)"|^from otta_lib\.reports import .*REPO', re.M)
RAY_USE = re.compile(r'^\s*import ray\b|executor="ray"|ray\.cluster_utils', re.M)


@pytest.mark.parametrize("path", TEST_FILES, ids=lambda p: p.name)
def test_a_file_that_reads_the_committed_outputs_runs_beside_no_notebook(path):
    if REPO_TREE_USE.search(path.read_text()):
        assert xdist_group_of(path) == "repo-tree", f"{path.name} reads notebooks/ or figures/: add it to REPO_TREE"


@pytest.mark.parametrize("path", TEST_FILES, ids=lambda p: p.name)
def test_a_file_that_starts_ray_runs_beside_no_other_ray_file(path):
    if RAY_USE.search(path.read_text()):
        assert xdist_group_of(path) == "ray", f"{path.name} starts Ray: add it to RAY"


def test_every_notebook_is_in_the_repo_tree_group_and_every_other_file_its_own():
    assert all(xdist_group_of(p) == "repo-tree" for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert xdist_group_of(ROOT / "tests" / "test_stats.py") == "tests/test_stats.py"
