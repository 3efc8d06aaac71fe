"""Results a reader can trust, part two: a sweep never writes outside its folder's study or over a finished run
of another spec, shards carry their hash, every column's values are checked on write and on read, write errors
are one line, and a copied run does not count twice.

Each test is a case seen on copies of the shipped run folders (a smoke sweep into the folder of the ``small`` runs,
single-bit flips in a shard, returns of ±inf and 1e300, a full disk, a run copied under another run id).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from otta_lib.cli import main
from otta_lib.experiments import executors, storage
from otta_lib.experiments.presets import EXPERIMENTS, sweep
from otta_lib.experiments.storage import InvalidRunsError, read_runs, scan
from test_integrity import SPEC, episode_table, fake_training, finished_manifest, folder, run_id, store  # noqa: F401

SHIPPED = Path(__file__).resolve().parent.parent / "data" / "runs"


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones and sub-folders included) with its bytes."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def one_line(err: str) -> str:
    assert err.count("\n") == 1, err
    return err


# ------------------------------------------------------------------------- item 1: a sweep writes only its own
def test_a_smoke_sweep_into_the_folder_of_small_runs_is_refused_and_writes_nothing(tmp_path, fake_training,
                                                                                   capsys):
    """The issue's repro: it replaced a 13,524-episode small run by a smoke run and exited 0."""
    out = tmp_path / "runs" / "novgrid" / "small"
    shutil.copytree(SHIPPED / "novgrid" / "small", out)
    before = snapshot(out)
    rc = main(["run", "novgrid", "--scale", "smoke", "--seeds", "0", "--out", str(out), "--no-progress"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2 and err.startswith("otta run: error: "), err
    assert "'smoke'" in err and "'small'" in err and "allowed" in err, err
    assert snapshot(out) == before and not fake_training


def test_a_sweep_of_another_experiment_is_refused_before_it_creates_anything(tmp_path, fake_training):
    out = tmp_path / "runs" / "novgrid" / "smoke"
    with pytest.raises(ValueError, match="'worldcloner'.*'novgrid'.*allowed"):
        executors.run_sweep(sweep("worldcloner", "smoke")[:1], out, progress=False)
    assert not out.exists() and not fake_training


def test_a_folder_named_by_no_scale_takes_one_study_the_one_it_already_holds(tmp_path, fake_training):
    with pytest.raises(ValueError, match="one experiment at one scale"):
        executors.run_sweep([SPEC, replace(SPEC, seed=1, scale="small")], tmp_path, progress=False)
    assert not list(tmp_path.iterdir())
    store(tmp_path, SPEC)
    with pytest.raises(ValueError, match="'worldcloner'.*holds runs of 'novgrid' at 'smoke'"):
        executors.run_sweep(sweep("worldcloner", "smoke")[:1], tmp_path, progress=False)
    assert not fake_training


def test_a_finished_run_of_another_spec_is_replaced_only_when_asked_and_kept_in_replaced(folder, fake_training):
    changed = replace(SPEC, post_steps=SPEC.post_steps + 1)  # the run id of seed 0, another spec
    assert changed.run_id == run_id(0) and changed.spec_hash != SPEC.spec_hash
    before = snapshot(folder)
    with pytest.raises(ValueError, match=f"{run_id(0)}: .*another spec.*replace"):
        executors.run_sweep([changed], folder, progress=False)
    with pytest.raises(ValueError, match="replace"):  # the writer itself refuses, whoever calls it
        table = episode_table(changed)
        storage.write_result(folder, changed.run_id, table, finished_manifest(changed, table))
    assert snapshot(folder) == before and not fake_training

    report = executors.run_sweep([changed], folder, progress=False, replace=True)
    assert report.finished == [run_id(0)] and list(report.replaced) == [run_id(0)]
    assert f"replaced {run_id(0)}" in str(report)
    kept = folder / "replaced" / SPEC.spec_hash
    assert storage.read_manifest(kept, run_id(0))["spec_hash"] == SPEC.spec_hash
    assert (kept / f"{run_id(0)}.parquet").read_bytes() == before[f"{run_id(0)}.parquet"]
    assert storage.read_manifest(folder, run_id(0))["spec_hash"] == changed.spec_hash
    runs, problems = scan(folder)  # what is in replaced/ is not counted
    assert sorted(runs) == [run_id(s) for s in range(3)] and not problems
    assert len(read_runs(folder)) == 12
    assert sorted(scan(kept)[0]) == [run_id(0)]  # and stays a readable run folder


def test_otta_run_replaces_a_run_of_another_spec_only_with_replace(folder, fake_training, capsys):
    stale = replace(SPEC, post_steps=SPEC.post_steps + 1)
    table = episode_table(stale)
    storage.write_result(folder, stale.run_id, table, finished_manifest(stale, table), replace=True)
    before = snapshot(folder)
    args = ["run", "novgrid", "--scale", "smoke", "--seeds", "0", "--out", str(folder), "--no-progress"]
    assert main(args) == 2
    err = one_line(capsys.readouterr().err)
    assert run_id(0) in err and "--replace" in err and snapshot(folder) == before and not fake_training
    assert main([*args, "--replace"]) == 0
    assert fake_training == [run_id(0)] and storage.is_finished(folder, SPEC)
    assert storage.read_manifest(folder / "replaced" / stale.spec_hash, run_id(0))["spec_hash"] == stale.spec_hash


# ------------------------------------------------------------------------------- item 3: shards carry their hash
def test_the_writer_records_the_shards_sha256(folder):
    for seed in range(3):
        shard = storage.shard_path(folder, run_id(seed))
        assert storage.read_manifest(folder, run_id(seed))["shard_sha256"] == \
            hashlib.sha256(shard.read_bytes()).hexdigest()


def test_a_shard_whose_values_changed_is_refused_by_name_and_rerun(folder, fake_training):
    shard = storage.shard_path(folder, run_id(0))
    table = pd.read_parquet(shard)
    table.loc[1, "ret"] += 0.49  # what one flipped bit did to two returns
    table.to_parquet(shard, index=False)
    with pytest.raises(InvalidRunsError, match=f"{shard.name}: .*sha256") as err:
        read_runs(folder)
    assert list(err.value.problems) == [shard]
    report = executors.run_sweep([replace(SPEC, seed=s) for s in range(3)], folder, progress=False)
    assert fake_training == [run_id(0)] and "sha256" in report.repaired[run_id(0)]


def test_a_flipped_bit_anywhere_in_a_shard_is_refused(folder):
    shard = storage.shard_path(folder, run_id(0))
    data = bytearray(shard.read_bytes())
    for position in np.random.default_rng(0).choice(len(data), size=20, replace=False):
        flipped = data.copy()
        flipped[position] ^= 1 << int(position % 8)
        shard.write_bytes(bytes(flipped))
        runs, problems = scan(folder)
        assert list(problems) == [shard] and run_id(0) not in runs, position


def strip_hash(folder: Path, run: str) -> str:
    """Remove ``shard_sha256`` from a run's manifest as the shipped manifests were written; returns the text."""
    path = storage.manifest_path(folder, run)
    manifest = json.loads(path.read_text())
    del manifest["shard_sha256"]
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return path.read_text()


def test_a_manifest_without_a_shard_hash_is_refused_until_validate_rehash_adds_it(folder, capsys):
    written = storage.manifest_path(folder, run_id(0)).read_text()
    strip_hash(folder, run_id(0))
    assert main(["validate", str(folder)]) == 1
    out = capsys.readouterr().out
    assert f"{run_id(0)}.json: INVALID: " in out and "no shard_sha256" in out and "--rehash" in out

    assert main(["validate", "--rehash", str(folder)]) == 0
    out = capsys.readouterr().out
    assert f"recorded the shard_sha256 of 1 run(s): {run_id(0)}" in out and "3 valid runs, 0 invalid" in out
    assert storage.manifest_path(folder, run_id(0)).read_text() == written  # only the hash was added
    assert main(["validate", "--rehash", str(folder)]) == 0
    assert "recorded the shard_sha256 of 0 run(s)" in capsys.readouterr().out


def test_rehash_hashes_no_run_that_fails_another_check(folder, capsys):
    unhashed = strip_hash(folder, run_id(0))
    shard = storage.shard_path(folder, run_id(0))
    table = pd.read_parquet(shard)
    table.loc[0, "ret"] = np.inf
    table.to_parquet(shard, index=False)
    assert main(["validate", "--rehash", str(folder)]) == 1
    out = capsys.readouterr().out
    assert "recorded the shard_sha256 of 0 run(s)" in out and f"{run_id(0)}.parquet: INVALID: " in out
    assert storage.manifest_path(folder, run_id(0)).read_text() == unhashed


def test_every_shipped_manifest_records_its_shards_hash():
    for folder in sorted(SHIPPED.glob("*/*")):
        for path in sorted(folder.glob("*.json")):
            recorded = json.loads(path.read_text()).get("shard_sha256")
            digest = hashlib.sha256(path.with_suffix(".parquet").read_bytes()).hexdigest()
            assert recorded == digest, f"{path}: records {recorded!r}, its shard hashes to {digest}"


# -------------------------------------------------------------------------------------- item 4: value checks
def _bad_values(how: str, table: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """``table`` damaged as ``how`` says, and the error expected (column, value, what is allowed)."""
    t = table.copy()
    if how == "ret inf":
        t.loc[0, "ret"] = np.inf
        return t, r"column 'ret'.* inf.*allowed"
    if how == "ret -inf":
        t.loc[0, "ret"] = -np.inf
        return t, r"column 'ret'.* -inf.*allowed"
    if how == "ret NaN":
        t.loc[0, "ret"] = np.nan
        return t, r"column 'ret'.* nan.*allowed"
    if how == "ret 1e300":
        t.loc[0, "ret"] = 1e300
        return t, r"column 'ret'.*1e\+300.*allowed.*\[0, 1\]"
    if how == "ret above the env's range":
        t.loc[0, "ret"] = 1.5
        return t, r"column 'ret'.*1\.5.*allowed.*\[0, 1\]"
    if how == "ret below the env's range":
        t.loc[0, "ret"] = -0.25
        return t, r"column 'ret'.*-0\.25.*allowed.*\[0, 1\]"
    if how == "length 0":
        t.loc[0, "length"] = 0
        return t, r"column 'length'.* 0.*allowed"
    if how == "length negative":
        t.loc[0, "length"] = -3
        return t, r"column 'length'.*-3.*allowed"
    if how == "length beyond the time limit":
        t["env_step"] += 10_000
        t.loc[0, "length"] = SPEC.max_episode_steps + 1
        return t, rf"column 'length'.*{SPEC.max_episode_steps + 1}.*time limit.*{SPEC.max_episode_steps}"
    if how == "length a float":
        t["length"] = t["length"] + 0.5
        return t, r"column 'length'.*float64.*allowed.*int64"
    if how == "env_step goes back":
        t.loc[2, "env_step"] = 5
        return t, r"column 'env_step'.*5.*non-decreasing"
    if how == "env_step before the episode's length":
        t.loc[0, "env_step"] = 3
        return t, r"column 'env_step'.* 3.*at least its episode's length"
    if how == "wall_s NaN":
        t.loc[1, "wall_s"] = np.nan
        return t, r"column 'wall_s'.* nan.*allowed"
    if how == "wall_s negative":
        t["wall_s"] = -1.0
        return t, r"column 'wall_s'.*-1\.0.*allowed"
    if how == "wall_s goes back":
        t["wall_s"] = [1.0, 2.0, 0.5, 3.0]
        return t, r"column 'wall_s'.*0\.5.*non-decreasing"
    if how == "policy_updates go back":
        t["policy_updates"] = [0, 5, 4, 6]
        return t, r"column 'policy_updates'.* 4.*non-decreasing"
    if how == "episode numbers repeat":
        t["episode"] = [0, 1, 1, 2]
        return t, r"column 'episode'.* 1.*allowed.*0, 1, 2"
    if how == "all evaluation":
        t["eval"], t["eval_mode"] = True, "deterministic"
        return t, r"no training episode"
    if how == "no post-novelty episode":
        t["phase"] = "pre"
        return t, r"column 'phase'.*no post-novelty episode"
    if how == "evaluation mode on a training episode":
        t.loc[0, "eval_mode"] = "deterministic"
        return t, r"column 'eval_mode'.*'deterministic'.*allowed.*''"
    if how == "seed negative":
        t["seed"] = -1
        return t, r"column 'seed'.*-1.*allowed"
    if how == "unknown scale":
        t["scale"] = "huge"
        return t, r"column 'scale'.*'huge'.*allowed"
    raise AssertionError(how)


BAD_VALUES = ["ret inf", "ret -inf", "ret NaN", "ret 1e300", "ret above the env's range", "ret below the env's "
              "range", "length 0", "length negative", "length beyond the time limit", "length a float",
              "env_step goes back", "env_step before the episode's length", "wall_s NaN", "wall_s negative",
              "wall_s goes back", "policy_updates go back", "episode numbers repeat", "all evaluation",
              "no post-novelty episode", "evaluation mode on a training episode", "seed negative", "unknown scale"]


@pytest.mark.parametrize("how", BAD_VALUES)
def test_the_writer_refuses_bad_values_and_writes_nothing(tmp_path, how):
    table, why = _bad_values(how, episode_table(SPEC))
    with pytest.raises(ValueError, match=why):
        storage.write_run(tmp_path, SPEC.run_id, table, finished_manifest(SPEC, table))
    assert not list(tmp_path.iterdir())


def _plant(folder: Path, run: str, table: pd.DataFrame) -> Path:
    """Write ``table`` as ``run``'s shard past the writer's checks, its manifest's hash and count made to match."""
    shard = storage.shard_path(folder, run)
    table.to_parquet(shard, index=False)
    path = storage.manifest_path(folder, run)
    manifest = json.loads(path.read_text())
    manifest.update(shard_sha256=hashlib.sha256(shard.read_bytes()).hexdigest(), episodes=len(table))
    path.write_text(json.dumps(manifest))
    return shard


@pytest.mark.parametrize("how", BAD_VALUES)
def test_the_reader_refuses_bad_values_by_name(folder, how):
    table, why = _bad_values(how, episode_table(SPEC))
    shard = _plant(folder, run_id(0), table)
    with pytest.raises(InvalidRunsError, match=f"{shard.name}: .*{why}") as err:
        read_runs(folder)
    assert list(err.value.problems) == [shard]


def test_a_dm_control_return_is_at_most_its_episodes_length(tmp_path):
    spec = next(s for s in sweep("exploration", "smoke", agents=["ppo"]) if s.is_control)
    table = episode_table(spec).assign(length=1000, env_step=1000 * np.arange(1, 5), ret=[10.0, 999.5, 1000.0, 3.0])
    storage.write_run(tmp_path, spec.run_id, table, finished_manifest(spec, table))  # in range: written
    table.loc[1, "ret"] = 1000.5
    with pytest.raises(ValueError, match=r"column 'ret'.*1000\.5.*allowed.*\[0, length\]"):
        storage.write_run(tmp_path, spec.run_id, table, finished_manifest(spec, table))


def test_a_run_whose_table_breaks_the_schema_is_stored_as_failed_and_the_sweep_goes_on(tmp_path, monkeypatch):
    specs = [replace(SPEC, seed=s) for s in range(2)]

    def fake_execute(spec, progress=True, checkpoint_dir=None):
        table = episode_table(spec)
        if spec.seed == 0:
            table.loc[0, "ret"] = 1e300
        return table, finished_manifest(spec, table)
    monkeypatch.setattr(executors, "execute", fake_execute)
    report = executors.run_sweep(specs, tmp_path, progress=False)
    assert report.finished == [specs[1].run_id] and "column 'ret'" in report.failed[specs[0].run_id]
    manifest = storage.read_manifest(tmp_path, specs[0].run_id)
    assert manifest["status"] == "failed" and "1e+300" in manifest["traceback"]
    assert not storage.shard_path(tmp_path, specs[0].run_id).exists()


# ------------------------------------------------------------------------------------ item 8: write errors
def test_a_write_error_is_reported_and_the_sweep_goes_on(tmp_path, fake_training, monkeypatch, capsys):
    out = tmp_path / "runs" / "novgrid" / "smoke"
    real = pd.DataFrame.to_parquet

    def disk_full_for_seed_0(self, path, *args, **kwargs):
        if SPEC.run_id in str(path):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(self, path, *args, **kwargs)
    monkeypatch.setattr(pd.DataFrame, "to_parquet", disk_full_for_seed_0)
    rc = main(["run", "novgrid", "--scale", "smoke", "--seeds", "0,1", "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    err = one_line(captured.err)
    assert rc == 2 and "No space left on device" in err and SPEC.run_id in err, err
    assert fake_training == [run_id(0), run_id(1)]  # the other run was trained and stored
    assert sorted(scan(out)[0]) == [run_id(1)] and f"NOT STORED {run_id(0)}" in captured.out
    assert not [p for p in out.iterdir() if p.name.startswith(f".{run_id(0)}")]  # no temporary left


def test_out_a_file_is_one_line_and_exit_2(tmp_path, fake_training, capsys):
    out = tmp_path / "a-file"
    out.write_text("mine")
    assert main(["run", "novgrid", "--scale", "smoke", "--out", str(out), "--no-progress"]) == 2
    err = one_line(capsys.readouterr().err)
    assert str(out) in err and "folder" in err and out.read_text() == "mine" and not fake_training
    assert main(["validate", "--rehash", str(out)]) == 2
    one_line(capsys.readouterr().err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line_and_exit_2(folder, fake_training, capsys):
    folder.chmod(0o555)
    try:
        rc = main(["run", "novgrid", "--scale", "smoke", "--seeds", "5", "--out", str(folder), "--no-progress"])
        assert rc == 2 and "not writable" in one_line(capsys.readouterr().err) and not fake_training
    finally:
        folder.chmod(0o755)


def test_a_folder_that_refuses_writes_is_refused_before_any_run(folder, fake_training, monkeypatch, capsys):
    """What a read-only folder does to a process that may write anywhere else (root ignores the mode bits)."""
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")
    monkeypatch.setattr(storage, "_probe_write", read_only)
    rc = main(["run", "novgrid", "--scale", "smoke", "--seeds", "5", "--out", str(folder), "--no-progress"])
    err = one_line(capsys.readouterr().err)
    assert rc == 2 and "not writable" in err and "Read-only file system" in err and not fake_training


# ------------------------------------------------------------------------- item 9: a copy does not count twice
def test_a_copy_of_a_run_with_its_run_id_rewritten_is_refused(folder):
    copy = "DoorKeyChange-TwoKeyDoorKey-6x6-ppo-seed99"
    table = pd.read_parquet(storage.shard_path(folder, run_id(0))).assign(run_id=copy)
    manifest = {**storage.read_manifest(folder, run_id(0)), "run_id": copy}
    storage.manifest_path(folder, copy).write_text(json.dumps(manifest))
    shard = _plant(folder, copy, table)
    with pytest.raises(InvalidRunsError, match=f"{copy}.json: run_id '{copy}' is not its spec's '{run_id(0)}'"):
        read_runs(folder)
    assert sorted(scan(folder)[0]) == [run_id(s) for s in range(3)] and shard.exists()


def test_storage_names_a_spec_by_the_run_id_runspec_gives_it():
    for experiment in EXPERIMENTS:
        for scale in ("smoke", "small", "paper"):
            for spec in sweep(experiment, scale):
                assert storage.spec_run_id(spec.as_dict()) == spec.run_id
