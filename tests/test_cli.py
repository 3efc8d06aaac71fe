"""The ``otta`` command and the benchmark's plumbing (not its timings: those live in data/bench/)."""

from __future__ import annotations

import json

from otta_lib.cli import main
from otta_lib.control import registered_ids as control_ids
from otta_lib.novgrid import EXEMPLARS, novgrid_specs, registered_ids


def test_novelties_json_lists_every_exemplar_with_its_coordinates(capsys):
    assert main(["novelties", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["exemplar"] for r in rows} >= set(EXEMPLARS)
    for row in rows:
        assert {"name", "category", "arity", "solution_change", "description"} <= set(row)
        assert row["category"] in ("object", "action") and row["arity"] in ("unary", "non-unary")
        assert row["solution_change"] in ("barrier", "delta", "shortcut")


def test_novelties_table_names_each_novelty(capsys):
    assert main(["novelties"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in EXEMPLARS if name != "DoorLockToggle") and "DoorLockToggle" in out


def test_envs_json_is_every_registered_id(capsys):
    assert main(["envs", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == registered_ids() + control_ids()


def test_bench_writes_its_table(tmp_path, monkeypatch):
    from otta_lib.bench import novgrid as bench

    monkeypatch.setattr(bench, "novgrid_specs", lambda: novgrid_specs()[:2])
    out = tmp_path / "novgrid.json"
    assert main(["bench", "novgrid", "--steps", "50", "--repeats", "1", "--out", str(out), "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert [r["id"] for r in result["rows"]] == [s.id for s in novgrid_specs()[:2]]
    assert all(r["bare_steps_per_s"] > 0 and r["pre_ratio"] > 0 and r["post_ratio"] > 0 for r in result["rows"])


def test_bench_observation_writes_its_table(tmp_path):
    out = tmp_path / "observation.json"
    assert main(["bench", "observation", "--steps", "400", "--repeats", "1", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {(r["novelty"], r["actions"]) for r in rows} == {(n, a) for n in ("DoorKeyChange", "LavaProof")
                                                            for a in ("python int", "numpy int64")}
    assert all(r["minigrid_steps_per_s"] > 0 and r["fast_steps_per_s"] > 0 and r["gen_obs_ratio"] > 0 for r in rows)
