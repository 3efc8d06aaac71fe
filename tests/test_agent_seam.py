"""The agent seam: one registry of families, a runner and a RunSpec that name no agent, and tables unchanged.

``tests/data/agent_seam/`` holds smoke runs' episode tables (``wall_s`` dropped) and manifest extras written by
the runner as it was before the seam (commit bf4bc3c): PPO, four exploration methods (RND on a grid and on
dm_control, NoisyNets with its mean-weight evaluation, DIAYN with its skill wrapper, RE3), and WorldCloner both
learning only and through a freeze, a detection and imagination. The seam must reproduce them bit for bit.
DreamerV2 and DreamerV3 smoke runs (chapter 6's smoke LavaProof spec) were added at 58c38d8, before the Dreamer
seams of issue 33 (rows and loss components to the selector, mixtures and weights, the split's feedback, info
fields, the bottleneck's context, interventions): those seams must leave both bit-identical. (DreamerV2's table
there is also the one 8b8748a gives: 58c38d8 changed only V3's initial state and imagined continue.)

The dm_control run (continuous actions from float32 networks) differs between CPU families: torch's float32
kernels are chosen by vendor and instruction set, so on an AMD EPYC its first episode's return differs from the
reference's in the 7th significant digit and its last by 3%, while every grid run is identical. Its case therefore holds one
table per CPU family it was made on (``<case>.parquet``, and ``<case>.<family>.parquet``, each written by the
runner at bf4bc3c on that family), and the seam must match one of them bit for bit. DreamerV3's grid case is
float32 networks too, and on an AMD EPYC its critic diagnostics differ in the 9th decimal (6.66e-9 against
8.27e-9) from the reference made elsewhere, so it holds an ``AuthenticAMD`` table as well, written at 58c38d8 (before
the seams) on that CPU; the code after the seams gives that table bit for bit there.
"""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path

import pandas as pd
import pytest

from otta_lib import agents
from otta_lib.experiments import runner, spec as spec_module
from otta_lib.experiments.spec import AGENTS, RunSpec

REFERENCE = Path(__file__).parent / "data" / "agent_seam"
CASES = json.loads((REFERENCE / "specs.json").read_text())


@pytest.mark.parametrize("name", sorted(CASES))
def test_tables_are_bit_identical_to_the_runner_before_the_seam(name):
    case = CASES[name]
    table = runner.train(RunSpec.from_dict(case["spec"]), progress=False)
    attrs = json.loads(json.dumps(table.attrs, default=str))
    got = table.drop(columns=["wall_s"]).reset_index(drop=True)
    differences = []
    for path in [REFERENCE / f"{name}.parquet", *sorted(REFERENCE.glob(f"{name}.*.parquet"))]:
        try:
            pd.testing.assert_frame_equal(got, pd.read_parquet(path), check_exact=True)
            break
        except AssertionError as err:
            differences.append(f"{path.name}: {err}")
    else:
        pytest.fail("the table is none of the runner's before the seam:\n" + "\n".join(differences))
    # Detections record the transition they fired on since ce7b6a1, after the reference: every detection has one,
    # and the rest of the manifest's extras is the reference's
    fired = [detection.pop("transition", None) for detection in attrs.get("detections", [])]
    assert all(isinstance(record, dict) and "action" in record for record in fired)
    assert attrs == case["attrs"]


def test_the_reference_covers_a_freeze_a_detection_and_imagination():
    modes = CASES["DoorKeyChange-TwoKeyDoorKey-6x6-worldcloner-seed3-freezing"]["attrs"]["modes"]
    assert [s["to"] for s in modes["switches"]] == ["learning", "frozen", "adapting"]


@pytest.mark.parametrize("module", [runner, spec_module])
def test_runner_and_spec_name_no_agent(module):
    source = inspect.getsource(module)
    named = sorted({agent for agent in AGENTS if re.search(rf"[\"']{re.escape(agent)}[\"']", source)})
    assert named == [], f"{module.__name__} names agents {named}"
    assert "stable_baselines3" not in source


def test_every_agent_has_exactly_one_family():
    owners = {agent: [f.name for f in agents.FAMILIES.values() if agent in f.agents] for agent in AGENTS}
    assert all(len(o) == 1 for o in owners.values()), owners
    assert agents.get_family("rnd-legacy").name == "exploration"
    with pytest.raises(ValueError, match="unknown agent 'sac'; allowed: .*'ppo'"):
        agents.get_family("sac")


def test_an_sb3_agent_satisfies_the_protocol():
    spec = RunSpec.from_dict(CASES["DoorKeyChange-TwoKeyDoorKey-6x6-ppo-seed0"]["spec"])
    family = agents.get_family(spec.agent)
    built = family.build(spec, spec.agent_config())
    try:
        assert isinstance(built, agents.Agent)
        assert built.updates() == {"policy_updates": 0}
    finally:
        built.close()


def test_unknown_hyper_parameters_name_the_allowed_ones():
    with pytest.raises(ValueError, match=r"unknown worldcloner hyper-parameters \['beta'\]; allowed: .*mix_ratio"):
        RunSpec("t", "DoorKeyChange", 6, 10, 10, agent="worldcloner", agent_kwargs={"beta": 1.0})
    with pytest.raises(ValueError, match=r"unknown ppo hyper-parameters \['mix_ratio'\]"):
        RunSpec("t", "DoorKeyChange", 6, 10, 10, agent="ppo", agent_kwargs={"mix_ratio": 0.5})
