"""Bring your own agent: a user's file runs through the OTTA suite with one command and gets a report card.

Smoke scale: the two example agents end to end (the random one serially, A2C on a process pool, so the factory is
resolved again in a worker), broken factories and agents failing with errors that name what is missing, and the
card built from a partial sweep beside a stored reference run.
"""

from __future__ import annotations

import json
import re
import shutil
import textwrap
from pathlib import Path

import nbformat
import pandas as pd
import pytest

from otta_lib import cli
from otta_lib.agents import external
from otta_lib.evaluation import evaluate, suite_specs
from otta_lib.evaluation.card import execute_card
from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.storage import scan

REPO = Path(__file__).resolve().parent.parent
RANDOM = str(REPO / "examples" / "random_agent.py") + ":make"
SMOKE_RUNS = len(suite_specs("smoke", RANDOM, "random_agent"))


def card_text(path: Path) -> str:
    nb = nbformat.read(path, as_version=4)
    return "\n".join(o.get("text", "") + json.dumps(o.get("data", {}).get("text/plain", ""))
                     for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


@pytest.fixture(scope="module")
def random_runs(tmp_path_factory):
    """The random agent through the smoke suite with one command; returns its run folder."""
    out = tmp_path_factory.mktemp("evaluate") / "random"
    assert cli.main(["evaluate", RANDOM, "--suite", "smoke", "--out", str(out), "--reps", "50",
                     "--no-progress"]) == 0
    return out


def test_a_user_file_runs_through_the_smoke_suite_and_gets_its_card(random_runs):
    runs, problems = scan(random_runs)
    assert problems == {} and len(runs) == SMOKE_RUNS == 4
    assert cli.main(["validate", str(random_runs)]) == 0  # stored exactly like a study's runs
    tasks = {t["novelty"].iat[0] for t in runs.values()}
    assert tasks == {"DoorKeyChange", "LavaNotSafe", "LavaProof", "CartpolePoleLengthIncrease"}
    table = pd.concat(runs.values())
    assert (table["policy_updates"] == 0).all() and set(table["agent"]) == {"external"}
    assert (~table["eval"]).sum() > 0 and set(table["phase"]) == {"pre", "post"}
    manifest = json.loads(next(random_runs.glob("*.json")).read_text())
    assert manifest["spec"]["agent_kwargs"] == {"factory": RANDOM, "name": "random_agent"}
    assert len(manifest["external_agent"]["source_sha256"]) == 64
    text = card_text(random_runs / "report_card.ipynb")
    assert f"the card holds {SMOKE_RUNS} of the suite's {SMOKE_RUNS} runs" in text
    assert "no stored runs of the exploration study at smoke scale" in text
    figures = random_runs / "figures"
    assert (figures / "report_card_random_agent_smoke_curves.png").stat().st_size > 10_000
    verdicts = pd.read_csv(figures / "report_card_random_agent_smoke_verdicts.csv")
    assert list(verdicts["verdict"]) == ["not testable at this scale"] * 4  # nothing stored to compare with
    # resumable: a second evaluation trains nothing
    again = evaluate(RANDOM, "smoke", out=random_runs, progress=False, card=False)
    assert again.report.finished == [] and len(again.report.skipped) == SMOKE_RUNS


def test_the_a2c_example_on_a_process_pool(tmp_path):
    out = tmp_path / "a2c"
    result = evaluate(str(REPO / "examples" / "a2c_agent.py") + ":make", "smoke", out=out, executor="process",
                      workers=2, reps=50, progress=False)
    assert len(result.report.finished) == SMOKE_RUNS
    table = pd.concat(scan(out)[0].values())
    assert table["policy_updates"].max() > 0  # A2C learned: its gradient steps are counted
    assert "the card holds 4 of the suite's 4 runs" in card_text(result.card)


def test_the_card_builds_from_a_partial_sweep_beside_a_stored_reference_run(random_runs, tmp_path):
    partial = tmp_path / "partial"
    partial.mkdir()
    for run_id in ("DoorKeyChange-TwoKeyDoorKey-6x6-external-seed0", "LavaProof-LavaShortcutMaze-6x6-external-seed0"):
        for ext in ("json", "parquet"):
            shutil.copy(random_runs / f"{run_id}.{ext}", partial)
    runs_dir = tmp_path / "runs"
    ppo = sweep("exploration", "smoke", agents=["ppo"], envs=["DoorKeyChange"])
    assert not run_sweep(ppo, runs_dir / "exploration" / "smoke", progress=False).failed
    card = execute_card(partial, "smoke", reps=50, runs_dir=runs_dir, output=tmp_path / "card.ipynb",
                        figures_dir=tmp_path / "figures")
    text = card_text(card)
    assert f"the card holds 2 of the suite's {SMOKE_RUNS} runs" in text and "not run yet" in text
    assert "delta: DoorKeyChange, 1 of 1 runs" in text and "barrier: LavaNotSafe, 0 of 1 runs" in text
    agg = pd.read_csv(tmp_path / "figures" / "report_card_random_agent_smoke_metrics.csv")
    door = agg[agg["novelty"] == "DoorKeyChange"]
    assert list(dict.fromkeys(door["algorithm"])) == ["random_agent", "PPO"]  # the agent, then the reference
    poi = pd.read_csv(tmp_path / "figures" / "report_card_random_agent_smoke_probability_of_improvement.csv")
    assert list(poi[poi["novelty"] == "DoorKeyChange"]["algorithm"]) == ["random_agent"]


def write(tmp_path, body: str, name="agent.py") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return f"{path}:make"


@pytest.mark.parametrize("body, reference, match", [
    ("", "missing.py:make", r"no such file missing\.py"),
    ("def build(task): pass\n", None, r"defines no 'make' \(callables it defines: \['build'\]\)"),
    ("make = 3\n", None, r"make is a int, not callable"),
    ("class Half:\n    def learn(self, total_steps, recorder): pass\ndef make(task):\n    return Half()\n", None,
     r"returned a Half, not an agent: it lacks act, updates"),
    ("def make(task):\n    return None\n", None, r"returned a NoneType, not an agent: it lacks learn, act, updates"),
])
def test_a_bad_factory_names_what_is_missing_before_anything_runs(tmp_path, body, reference, match):
    reference = reference or write(tmp_path, body)
    with pytest.raises(ValueError, match=match):
        evaluate(reference, "smoke", out=tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.json"))  # nothing ran


def test_the_cli_error_is_one_line(tmp_path, capsys):
    reference = write(tmp_path, "def make(task):\n    return object()\n")
    assert cli.main(["evaluate", reference, "--suite", "smoke", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "it lacks learn, act, updates" in err


SILENT = """
    import numpy as np

    class Silent:
        def __init__(self, task):
            self.venv = task.venv

        def learn(self, total_steps, recorder):
            self.venv.reset()
            for step in range(self.venv.num_envs, total_steps + 1, self.venv.num_envs):
                _, rewards, dones, infos = self.venv.step(np.zeros(self.venv.num_envs, dtype=int))
                {report}

        def act(self, observation, state, deterministic):
            return 0, None

        def updates(self):
            return {{"policy_updates": 0}}

    def make(task):
        return Silent(task)
"""


@pytest.mark.parametrize("report, match", [
    ("pass", r"reported no episodes: learn\(\) returned without calling recorder\.step"),
    # the env's episode ends are recorded, not the agent's: hiding them is a disagreement with the env
    ("recorder.step(step, rewards, dones & False, infos, self.venv.phase)",
     r"reported dones \[False, False\] at env step \d+, but the env returned \[True, True\]"),
])
def test_an_agent_that_reports_no_episodes_fails_with_the_reason(tmp_path, report, match):
    from otta_lib.experiments.runner import execute

    spec = suite_specs("smoke", write(tmp_path, SILENT.format(report=report)), "silent")[0]
    table, manifest = execute(spec, progress=False)
    assert table is None and manifest["status"] == "failed"
    last = manifest["traceback"].strip().splitlines()[-1]
    assert last.startswith("otta_lib.agents.external.ProtocolError") and re.search(match, last), last


def test_a_module_factory_resolves_from_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "my_agents.py").write_text("def make(task):\n    return task\n")
    monkeypatch.chdir(tmp_path)
    assert external.load_factory("my_agents:make")(7) == 7
    assert external.default_name("my_agents:make") == "my_agents"
    with pytest.raises(ValueError, match="no module named 'not_there'"):
        external.load_factory("not_there:make")
    with pytest.raises(ValueError, match="expected 'module:factory'"):
        external.load_factory("no_colon")


def test_two_agents_never_share_a_folder(random_runs, tmp_path):
    other = write(tmp_path, "from pathlib import Path\n" + Path(RANDOM[:-5]).read_text(), name="other.py")
    with pytest.raises(ValueError, match="holds runs of another agent"):
        evaluate(other, "smoke", out=random_runs, progress=False)
