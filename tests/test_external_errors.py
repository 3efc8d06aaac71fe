"""What a broken agent file gets from otta: one line naming the file and the error; and what otta protects from a
working one (the trust model of ``docs/agent_protocol.md``)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pandas as pd
import pytest

from otta_lib import cli
from otta_lib.agents import external
from otta_lib.evaluation import card
from otta_lib.experiments import storage
from otta_lib.experiments.executors import run_sweep
from otta_lib.experiments.spec import RunSpec

REPO = Path(__file__).resolve().parent.parent
RANDOM = (REPO / "examples" / "random_agent.py").read_text()


def write(tmp_path, body: str, name="agent.py") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return f"{path}:make"


def spec_of(reference: str) -> RunSpec:
    return RunSpec(experiment="evaluate", novelty="LavaNotSafe", size=5, pre_steps=96, post_steps=96, n_envs=2,
                   eval_every=0, eval_episodes=1, max_episode_steps=12, scale="smoke", agent="external",
                   agent_kwargs={"factory": reference, "name": "agent"})


@pytest.mark.parametrize("body, error", [
    ("1 / 0\n", "ZeroDivisionError: division by zero"),
    ("import not_a_module_anywhere\n", "ModuleNotFoundError: No module named 'not_a_module_anywhere'"),
    ("def make(task:\n", "SyntaxError: "),
    ("import sys\nsys.exit(3)\n", "SystemExit: 3"),
])
def test_an_agent_file_that_raises_on_import_is_named_in_one_line(tmp_path, capsys, body, error):
    reference = write(tmp_path, body)
    with pytest.raises(external.ProtocolError, match=f"importing {tmp_path / 'agent.py'} raised {error}"):
        external.load_factory(reference)
    assert cli.main(["evaluate", reference, "--suite", "smoke", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path / "agent.py") in err and error in err, err


def test_a_module_that_raises_on_import_is_named(tmp_path, monkeypatch):
    (tmp_path / "broken_agents.py").write_text("raise RuntimeError('no GPU here')\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(external.ProtocolError, match=r"importing broken_agents raised RuntimeError: no GPU here"):
        external.load_factory("broken_agents:make")


def test_an_error_raised_in_make_is_one_line_naming_the_factory(tmp_path, capsys):
    reference = write(tmp_path, "def make(task):\n    return {}['n_layers']\n")
    spec = spec_of(reference)
    with pytest.raises(external.ProtocolError, match=rf"agent factory '{reference}' raised KeyError: 'n_layers'"):
        external.build(spec, spec.agent_config())
    assert cli.main(["evaluate", reference, "--suite", "smoke", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{reference!r} raised KeyError: 'n_layers'" in err, err


# --------------------------------------------------------------------------------------------- the trust model
PLANTER = RANDOM.replace("    def learn(self, total_steps, recorder):\n", """    def learn(self, total_steps, recorder):
        import pandas as pd
        pd.DataFrame({"ret": [1e9]}).to_parquet(OUT / "planted.parquet")  # a forged run, with no manifest
        (OUT / "other-seed0.json").write_text('{"status": "finished"}')
""")


def test_a_file_an_agent_plants_in_its_run_folder_is_refused(tmp_path):
    out = tmp_path / "runs"
    body = f"from pathlib import Path\nOUT = Path({str(out)!r})\n" + PLANTER
    assert "planted.parquet" in body
    spec = spec_of(write(tmp_path, body, name="planter.py"))
    report = run_sweep([spec], out, progress=False)
    assert report.finished == [spec.run_id]  # its own run is stored by otta, not by the agent
    runs, problems = storage.scan(out)
    assert list(runs) == [spec.run_id]
    assert {p.name for p in problems} == {"planted.parquet", "other-seed0.json"}
    with pytest.raises(storage.InvalidRunsError, match="planted.parquet: no manifest beside the shard"):
        storage.read_runs(out)
    with pytest.raises(storage.InvalidRunsError, match="other-seed0.json: spec_hash None"):
        card.load(out, "smoke", tmp_path / "no-study-runs")  # the report card reads through the same reader
    assert cli.main(["validate", str(out)]) == 1
    assert isinstance(runs[spec.run_id], pd.DataFrame)


def test_the_docs_state_the_trust_model():
    protocol = (REPO / "docs" / "agent_protocol.md").read_text()
    readme = (REPO / "README.md").read_text()
    for text in (protocol, readme):
        assert "with your rights" in text and "--run-timeout" in text
    assert "## What otta trusts, and what it protects" in protocol
