"""Results a reader can trust: the one reader refuses bad data, resume repairs it, sweeps never collide.

Each test is a case that was seen on damaged copies of shipped run folders: a deleted, garbage, failed or
foreign manifest, a shard copied over another seed's, a run of another experiment, a truncated shard, stale
temporary files, two sweeps into one folder, and a killed sweep's workers.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from otta_lib.cli import build_parser, main
from otta_lib.experiments import executors, storage
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.storage import InvalidRunsError, read_runs, scan

SPEC = sweep("novgrid", "smoke")[0]


def episode_table(spec, episodes: int = 4) -> pd.DataFrame:
    """A valid episode table of ``spec`` (the reader checks structure and bookkeeping, not learning)."""
    rows = {"episode": np.arange(episodes), "env_step": 10 * np.arange(1, episodes + 1),
            "phase": ["pre"] * (episodes // 2) + ["post"] * (episodes - episodes // 2), "ret": np.linspace(0, 1, episodes),
            "length": np.full(episodes, 10), "policy_updates": np.arange(episodes), "wall_s": np.zeros(episodes),
            "eval": np.zeros(episodes, bool), "eval_mode": [""] * episodes}
    table = pd.DataFrame(rows).assign(run_id=spec.run_id, experiment=spec.experiment, env_id=spec.env_id,
                                      novelty=spec.novelty, agent=spec.agent, seed=spec.seed, scale=spec.scale)
    return table.astype({c: t for c, t in storage.COLUMNS.items() if t != "object"})[list(storage.COLUMNS)]


def finished_manifest(spec, table) -> dict:
    return {"run_id": spec.run_id, "spec": spec.as_dict(), "spec_hash": spec.spec_hash, "status": "finished",
            "episodes": len(table)}


def store(out_dir, spec, episodes: int = 4) -> None:
    table = episode_table(spec, episodes)
    storage.write_run(out_dir, spec.run_id, table, finished_manifest(spec, table))


@pytest.fixture
def folder(tmp_path):
    """A run folder laid out as shipped (runs/novgrid/smoke) holding three valid runs."""
    out = tmp_path / "runs" / "novgrid" / "smoke"
    for seed in range(3):
        store(out, replace(SPEC, seed=seed))
    return out


def run_id(seed: int) -> str:
    return replace(SPEC, seed=seed).run_id


def test_a_valid_folder_reads_whole(folder):
    runs = read_runs(folder)
    assert sorted(runs["run_id"].unique()) == [run_id(s) for s in range(3)] and len(runs) == 12


def _damage(folder, how):
    manifest, shard = storage.manifest_path(folder, run_id(0)), storage.shard_path(folder, run_id(0))
    if how == "manifest deleted":
        manifest.unlink()
        return shard, "no manifest beside the shard"
    if how == "manifest garbage":
        manifest.write_text("{not json")
        return manifest, "corrupt manifest"
    if how == "manifest a list":
        manifest.write_text("[1, 2]")
        return manifest, "a JSON list, expected an object"
    m = json.loads(manifest.read_text())
    if how == "manifest failed":
        m["status"] = "failed"
        why = "status='failed'"
    elif how == "hash of another spec":
        m["spec_hash"] = "0123456789abcdef"
        why = "is not the hash of its own spec"
    elif how == "spec edited":
        m["spec"]["post_steps"] += 1
        why = "is not the hash of its own spec"
    elif how == "episode count":
        m["episodes"] = 99
        manifest.write_text(json.dumps(m))
        return shard, "4 episodes, its manifest says 99"
    elif how == "shard copied over another seed's":
        shutil.copy(storage.shard_path(folder, run_id(1)), shard)
        return shard, f"run_id column holds \\['{run_id(1)}'\\]"
    elif how == "shard truncated":
        shard.write_bytes(shard.read_bytes()[:100])
        return shard, "not a readable Parquet shard"
    elif how == "shard deleted":
        shard.unlink()
        return manifest, "its shard is missing"
    manifest.write_text(json.dumps(m))
    return manifest, why


DAMAGE = ["manifest deleted", "manifest garbage", "manifest a list", "manifest failed", "hash of another spec",
          "spec edited", "episode count", "shard copied over another seed's", "shard truncated", "shard deleted"]


@pytest.mark.parametrize("how", DAMAGE)
def test_the_reader_refuses_a_damaged_run_and_names_the_file(folder, how):
    bad, why = _damage(folder, how)
    with pytest.raises(InvalidRunsError, match=f"{bad.name}: .*{why}") as err:
        read_runs(folder)
    assert list(err.value.problems) == [bad]
    runs, problems = scan(folder)
    assert sorted(runs) == [run_id(1), run_id(2)] and list(problems) == [bad]


def test_a_copied_shard_does_not_merge_into_a_run_of_twice_the_episodes(folder):
    shutil.copy(storage.shard_path(folder, run_id(1)), folder / "copy.parquet")
    with pytest.raises(InvalidRunsError, match="copy.parquet: no manifest beside the shard"):
        read_runs(folder)


def plant(folder: Path, spec) -> None:
    """Put a valid run of ``spec`` in ``folder`` past the writer (which refuses a run of another study there), as
    a copy by hand would."""
    elsewhere = folder.parent / f"elsewhere-{spec.run_id}"
    store(elsewhere, spec)
    for path in elsewhere.iterdir():
        shutil.move(path, folder / path.name)


def test_a_run_of_another_experiment_or_scale_is_not_counted(folder):
    foreign = replace(sweep("worldcloner", "smoke")[0])
    plant(folder, foreign)
    other_scale = replace(SPEC, seed=7, scale="small")
    plant(folder, other_scale)
    with pytest.raises(InvalidRunsError) as err:
        read_runs(folder)
    assert set(err.value.problems) == {storage.shard_path(folder, foreign.run_id),
                                       storage.shard_path(folder, other_scale.run_id)}
    assert "a run of 'worldcloner' at 'smoke' scale in a folder of 'novgrid' at 'smoke'" in str(err.value)


def test_a_folder_not_named_by_its_scale_must_hold_one_experiment(tmp_path):
    for seed in range(2):
        store(tmp_path, replace(SPEC, seed=seed))
    foreign = sweep("worldcloner", "smoke")[0]
    store(tmp_path, foreign)
    runs, problems = scan(tmp_path)
    assert sorted(runs) == [run_id(0), run_id(1)] and list(problems) == [storage.shard_path(tmp_path,
                                                                                             foreign.run_id)]
    assert sorted(scan(tmp_path, experiment="worldcloner")[0]) == [foreign.run_id]


def test_validate_lists_every_bad_file_and_exits_nonzero(folder, capsys):
    _damage(folder, "manifest failed")
    m = storage.manifest_path(folder, run_id(1))
    m.write_text(m.read_text().replace('"spec_hash": "', '"spec_hash": "ff'))
    plant(folder, sweep("worldcloner", "smoke")[0])
    assert main(["validate", str(folder)]) == 1
    out = capsys.readouterr().out
    assert f"{run_id(0)}.json: INVALID: manifest says status='failed'" in out
    assert f"{run_id(1)}.json: INVALID: spec_hash" in out
    assert "INVALID: a run of 'worldcloner'" in out
    assert f"{run_id(2)}: 4 episodes, ok" in out and "1 valid runs, 3 invalid files" in out


def test_validate_passes_a_clean_folder(folder, capsys):
    assert main(["validate", str(folder)]) == 0
    assert "3 valid runs, 0 invalid files" in capsys.readouterr().out


def test_the_shipped_run_folders_are_valid():
    root = Path(__file__).resolve().parent.parent / "data" / "runs"
    folders = sorted(root.glob("*/*"))
    assert folders
    for folder in folders:
        runs, problems = scan(folder)
        assert runs and not problems, (folder, problems)


# the studies shipped whole: every run of their preset is in data/runs
COMPLETE = ("novgrid", "exploration-calibration", "exploration", "worldcloner")


def test_the_shipped_runs_are_runs_of_their_presets():
    """``make reproduce`` on shipped data trains only what is missing: every stored run is a spec of its folder's
    preset (a run whose spec has left the preset is stale, and would be shown beside runs it does not match), and
    the complete studies hold their whole sweep (the continuous task of chapter 4's small preset once changed
    without its runs)."""
    root = Path(__file__).resolve().parent.parent / "data" / "runs"
    for folder in sorted(root.glob("*/*")):
        experiment, scale = folder.parent.name, folder.name
        preset = {s.run_id: s.spec_hash for s in sweep(experiment, scale)}
        stored = {p.stem: json.loads(p.read_text())["spec_hash"] for p in folder.glob("*.json")
                  if not p.name.startswith(".")}
        stale = sorted(run_id for run_id, spec_hash in stored.items() if preset.get(run_id) != spec_hash)
        assert not stale, f"{folder}: runs that are not the {scale} preset's: {stale[:5]} ({len(stale)} in all)"
        if experiment in COMPLETE:
            missing = sorted(set(preset) - set(stored))
            assert not missing, f"{folder}: the preset's runs not stored: {missing[:5]} ({len(missing)} in all)"


def test_a_sweep_on_the_shipped_data_trains_nothing():
    """``make reproduce`` on shipped data trains nothing: every preset run of the complete studies is one a sweep
    skips, its spec and its agent configuration those the preset resolves to now (a config field added without
    migrating the shipped manifests, data/migrations/, made 15 DreamerV2 runs read as stale)."""
    from otta_lib.experiments.storage import run_problem

    root = Path(__file__).resolve().parent.parent / "data" / "runs"
    for experiment in COMPLETE:
        folder = root / experiment / "small"
        problems = {s.run_id: run_problem(folder, s) for s in sweep(experiment, "small")}
        stale = {run_id: why for run_id, why in problems.items() if why is not None}
        assert not stale, f"{folder}: {len(stale)} runs a sweep would train again, e.g. {next(iter(stale.items()))}"


# ------------------------------------------------------------------------------------------------ resume
@pytest.fixture
def fake_training(monkeypatch):
    """Replace training by a table of the spec's own, recording which specs were trained."""
    trained = []

    def fake_execute(spec, progress=True, checkpoint_dir=None):
        trained.append(spec.run_id)
        table = episode_table(spec)
        return table, finished_manifest(spec, table)
    monkeypatch.setattr(executors, "execute", fake_execute)
    return trained


@pytest.mark.parametrize("how", ["shard truncated", "manifest garbage", "manifest failed", "shard copied over "
                                 "another seed's", "manifest deleted"])
def test_resume_reruns_what_is_not_valid_and_says_why(folder, fake_training, how):
    specs = [replace(SPEC, seed=s) for s in range(3)]
    _damage(folder, how)
    report = executors.run_sweep(specs, folder, progress=False)
    assert fake_training == [run_id(0)] and report.finished == [run_id(0)] and len(report.skipped) == 2
    assert list(report.repaired) == [run_id(0)] and f"re-ran {run_id(0)}" in str(report)
    assert not scan(folder)[1]


def test_resume_removes_stale_temporaries_of_dead_processes_only(folder, fake_training):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = folder / f".{run_id(0)}.parquet.tmp-{dead.pid}"
    live = folder / f".{run_id(1)}.parquet.tmp-{os.getpid()}"
    left_claim = folder / f".{run_id(2)}.claim"
    for path in (stale, live, left_claim):
        path.write_bytes(b"half")
    report = executors.run_sweep([replace(SPEC, seed=s) for s in range(3)], folder, progress=False)
    assert not stale.exists() and live.exists() and not left_claim.exists()
    assert sorted(report.cleaned) == sorted([stale.name, left_claim.name]) and not fake_training


def test_a_sweep_skips_a_run_another_live_sweep_holds_and_takes_a_dead_ones(tmp_path, fake_training):
    specs = [replace(SPEC, seed=s) for s in range(2)]
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from otta_lib.experiments.storage import RunClaim
        claim = RunClaim.take({str(tmp_path)!r}, {specs[0].run_id!r})
        print("held" if claim else "refused", flush=True)
        time.sleep(60)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        report = executors.run_sweep(specs, tmp_path, progress=False)
        assert report.claimed == [specs[0].run_id] and fake_training == [specs[1].run_id]
        assert "1 left to another sweep running them" in str(report)
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing: the claim is not held forever
    report = executors.run_sweep(specs, tmp_path, progress=False)
    assert report.finished == [specs[0].run_id] and not report.claimed
    assert not list(tmp_path.glob(".*"))


def test_a_claim_taken_twice_in_one_process_is_refused_until_released(tmp_path):
    first = storage.RunClaim.take(tmp_path, "r")
    assert first is not None and storage.RunClaim.take(tmp_path, "r") is None
    first.release()
    again = storage.RunClaim.take(tmp_path, "r")
    assert again is not None
    again.release()


def test_repeated_seeds_are_one_run_and_two_different_specs_with_one_id_are_refused(tmp_path, fake_training):
    specs = sweep("novgrid", "smoke", seeds=[0, 0, 1])
    assert [s.seed for s in specs] == [0, 1]
    executors.run_sweep([SPEC, SPEC], tmp_path, progress=False)
    assert fake_training == [SPEC.run_id]
    with pytest.raises(ValueError, match="two different specs share the run id"):
        executors.run_sweep([SPEC, replace(SPEC, post_steps=2048)], tmp_path, progress=False)


def test_empty_filters_are_refused_rather_than_running_nothing():
    for kwargs in ({"seeds": []}, {"agents": []}, {"envs": []}):
        with pytest.raises(ValueError, match="is empty"):
            sweep("novgrid", "smoke", **kwargs)


def test_a_failed_run_is_summarised_by_its_last_traceback_line(tmp_path, monkeypatch):
    import otta_lib.experiments.runner as runner

    def explode(spec, progress, checkpoint=None):
        raise RuntimeError("the lava is too hot")
    monkeypatch.setattr(runner, "train", explode)
    monkeypatch.setattr(executors, "execute", runner.execute)
    report = executors.run_sweep([SPEC], tmp_path, progress=False)
    assert report.failed == {SPEC.run_id: "RuntimeError: the lava is too hot"}
    assert f"FAILED {SPEC.run_id}: RuntimeError: the lava is too hot" in str(report)


def test_a_killed_sweeps_process_workers_die_with_it(tmp_path):
    script = textwrap.dedent(f"""
        from otta_lib.experiments.executors import run_sweep
        from otta_lib.experiments.presets import sweep
        from dataclasses import replace
        specs = [replace(s, pre_steps=10**6) for s in sweep("novgrid", "smoke")]  # far longer than the test
        run_sweep(specs, {str(tmp_path)!r}, executor="process", workers=2, progress=False)
        """)
    parent = subprocess.Popen([sys.executable, "-c", script])
    try:
        workers = []
        for _ in range(240):
            workers = _children(parent.pid)
            if len(workers) >= 2:
                break
            time.sleep(0.25)
        assert len(workers) >= 2, "the sweep never started its workers"
    finally:
        parent.kill()  # SIGKILL: no cleanup runs in the parent
        parent.wait()
    # a worker still importing torch when its parent died notices once its initialiser runs; on a loaded
    # machine that can take tens of seconds, so allow two minutes (an orphan would train for hours)
    for _ in range(480):
        alive = [pid for pid in workers if _alive(pid)]
        if not alive:
            break
        time.sleep(0.25)
    assert not alive, f"workers {alive} outlived their killed sweep"


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and "python" in Path(stat.parent / "cmdline").read_bytes().decode(errors="ignore"):
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# --------------------------------------------------------------------------------------------------- CLI
def test_cli_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("otta validate: error: ") and "no such run folder" in err
    with pytest.raises(ValueError, match="no such run folder"):
        main(["--debug", "validate", str(tmp_path / "nowhere")])
    assert main(["run", "novgrid", "--scale", "smoke", "--envs", "LavaProof", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown novelties ['LavaProof'] for novgrid; allowed: ['DoorKeyChange']" in err and "noveltys" not in err


def test_cli_refuses_empty_seed_lists(capsys):
    with pytest.raises(SystemExit):
        main(["run", "novgrid", "--seeds", ""])
    assert "at least one seed expected" in capsys.readouterr().err


def _actions(parser):
    for action in parser._actions:
        if hasattr(action, "choices") and isinstance(action.choices, dict):  # the subcommands
            for name, sub in action.choices.items():
                yield from ((f"{name} {a.dest}", a) for _, a in _actions(sub))
        else:
            yield action.dest, action


def test_every_cli_argument_has_help():
    parser = build_parser()
    missing = [name for name, action in _actions(parser) if not action.help]
    assert not missing, missing
    commands = next(a for a in parser._actions if isinstance(getattr(a, "choices", None), dict)).choices
    assert all(sub.description for sub in commands.values())
    text = parser.format_help()
    assert all(name in text for name in commands)


def test_cli_choices_are_the_librarys():
    from otta_lib.experiments.presets import EXPERIMENTS
    from otta_lib.reports import CHAPTERS

    run = next(a for a in build_parser()._actions if isinstance(getattr(a, "choices", None), dict)).choices["run"]
    experiment = next(a for a in run._actions if a.dest == "experiment")
    from otta_lib.experiments import PROTOCOL_NAMES

    assert sorted(experiment.choices) == sorted([*EXPERIMENTS, *PROTOCOL_NAMES])
    assert {c.experiment for c in CHAPTERS.values()} <= set(EXPERIMENTS)
