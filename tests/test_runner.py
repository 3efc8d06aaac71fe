"""Run specs, the PPO runner, storage and sweeps: determinism, resume, atomicity, executors, bad input."""

from __future__ import annotations

import tempfile
from dataclasses import replace

import pandas as pd
import pytest

from otta_lib.experiments import executors, storage
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import run, train
from otta_lib.experiments.spec import RunSpec

SMOKE = sweep("novgrid", "smoke")[0]


@pytest.fixture(scope="module")
def smoke_table():
    return train(SMOKE, progress=False)


def test_same_spec_same_table(smoke_table):
    again = train(SMOKE, progress=False)
    pd.testing.assert_frame_equal(smoke_table.drop(columns="wall_s"), again.drop(columns="wall_s"))


@pytest.mark.parametrize("agent", ["ppo", "rnd", "worldcloner"])  # each SB3 model class the families build
def test_a_run_leaves_no_sb3_log_folder_in_the_temp_dir(agent, tmp_path, monkeypatch):
    """SB3's default logger makes an empty ``SB3-<date>`` folder in the temp dir on every ``learn`` call."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    spec = next(s for s in sweep("worldcloner" if agent == "worldcloner" else "exploration", "smoke", agents=[agent])
                if s.novelty == "DoorKeyChange")
    assert run(spec, tmp_path / "out", progress=False) == "finished"
    assert sorted(p.name for p in (tmp_path / "tmp").glob("SB3-*")) == []


def test_same_spec_same_table_where_the_table_shows_what_the_agent_does():
    """The DoorKeyChange smoke table is the same whatever the agent does (every episode is truncated at 50 steps
    with return 0). On LavaProof an episode ends where the agent walks into the lava or the goal, so any change
    of behaviour shows in the table: same seed, same table; another seed, another table."""
    spec = replace(SMOKE, novelty="LavaProof", env="LavaShortcutMaze", seed=3)
    first, again = train(spec, progress=False), train(spec, progress=False)
    assert first[~first["eval"]]["length"].nunique() > 5
    pd.testing.assert_frame_equal(first.drop(columns="wall_s"), again.drop(columns="wall_s"), check_exact=True)
    other = train(replace(spec, seed=4), progress=False)
    assert first["length"].tolist() != other["length"].tolist()


def test_table_has_the_schema_and_both_phases(smoke_table):
    storage.validate_table(smoke_table, "smoke")
    train_rows = smoke_table[~smoke_table["eval"]]
    assert set(train_rows["phase"]) == {"pre", "post"}
    assert train_rows["env_step"].is_monotonic_increasing and train_rows["policy_updates"].is_monotonic_increasing
    # episodes that ended before the injection step are all pre-novelty
    assert (train_rows[train_rows["env_step"] <= SMOKE.pre_steps]["phase"] == "pre").all()
    assert set(smoke_table[smoke_table["eval"]]["eval_mode"]) == {"deterministic", "stochastic"}


def test_the_pre_novelty_policy_is_evaluated_right_at_the_injection(smoke_table):
    evals = smoke_table[smoke_table["eval"]]
    first_post = evals[evals["phase"] == "post"].iloc[0]
    rollout = SMOKE.agent_config().ppo.n_steps * SMOKE.n_envs
    assert SMOKE.pre_steps <= first_post["env_step"] < SMOKE.pre_steps + rollout
    last_pre_train = smoke_table[(~smoke_table["eval"]) & (smoke_table["phase"] == "pre")].iloc[-1]
    assert first_post["policy_updates"] == last_pre_train["policy_updates"]  # no post-novelty update yet


@pytest.mark.parametrize("change, match", [
    ({"scale": "huge"}, "unknown scale 'huge'; allowed"),
    ({"agent": "dqn"}, "unknown agent 'dqn'; allowed"),
    ({"pre_steps": -5}, "pre_steps must be an int >= 1, got -5"),
    ({"seed": 1.5}, "seed must be an int >= 0, got 1.5"),
    ({"agent_kwargs": {"lr": 1e-3}}, "unknown ppo hyper-parameters \\['lr'\\]"),
    ({"novelty": "Nope"}, "'Nope' is neither a NovGrid nor a NovControl novelty"),
    ({"size": 4}, "size >= 6 and size <= 64, got size=4"),
    ({"size": 10**6}, "size <= 64, got size=1000000"),
    ({"seed": 2**32}, "seed must be <= 4294967295 \\(2\\*\\*32 - 1\\), got 4294967296"),
    ({"novelty": "LavaProof", "env": "DoorKey"}, "LavaProof cannot apply to DoorKeyEnv.*lava"),
    ({"novelty": "DoorKeyChange", "env": "LavaShortcutMaze"}, "DoorKeyChange cannot apply to LavaShortcutMazeEnv"),
])
def test_bad_specs_are_refused(change, match):
    with pytest.raises(ValueError, match=match):
        replace(SMOKE, **change)


def test_bad_sweep_requests_are_refused():
    with pytest.raises(ValueError, match="unknown experiment 'chess'"):
        sweep("chess", "small")
    with pytest.raises(ValueError, match="unknown scale 'big'"):
        sweep("novgrid", "big")
    with pytest.raises(ValueError, match="unknown agents \\['sac'\\]"):
        sweep("novgrid", "smoke", agents=["sac"])
    with pytest.raises(ValueError, match="unknown executor 'threads'"):
        executors.run_sweep([SMOKE], "/tmp/unused", executor="threads")


def test_paper_preset_is_the_thesis_configuration():
    spec = sweep("novgrid", "paper")[0]
    assert (spec.size, spec.pre_steps, spec.post_steps, spec.n_envs) == (8, 5_000_000, 3_000_000, 5)
    assert len(sweep("novgrid", "paper")) == 10
    config = spec.agent_config().ppo
    assert (config.learning_rate, config.n_steps, config.batch_size, config.n_epochs) == (0.00075, 2048, 256, 4)


def test_a_failed_run_leaves_a_traceback_and_no_shard(tmp_path, monkeypatch):
    import otta_lib.experiments.runner as runner

    def explode(spec, progress, checkpoint=None):
        raise RuntimeError("boom")
    monkeypatch.setattr(runner, "train", explode)
    assert run(SMOKE, tmp_path, progress=False) == "failed"
    assert not storage.shard_path(tmp_path, SMOKE.run_id).exists()
    manifest = storage.read_manifest(tmp_path, SMOKE.run_id)
    assert manifest["status"] == "failed" and "boom" in manifest["traceback"]
    assert not storage.is_finished(tmp_path, SMOKE)


def test_a_write_killed_half_way_leaves_nothing(tmp_path, monkeypatch, smoke_table):
    def half_write(self, path, **kwargs):
        open(path, "wb").write(b"PAR1 half a file")
        raise KeyboardInterrupt
    monkeypatch.setattr(pd.DataFrame, "to_parquet", half_write)
    with pytest.raises(KeyboardInterrupt):
        storage.write_run(tmp_path, SMOKE.run_id, smoke_table, {"status": "finished"})
    assert list(tmp_path.iterdir()) == []


def test_sweep_resumes_and_retries_only_what_is_unfinished(tmp_path, monkeypatch, smoke_table):
    import otta_lib.experiments.executors as ex

    specs = [replace(SMOKE, seed=s) for s in range(3)]
    calls = []

    def fake_execute(spec, progress=True, checkpoint_dir=None):
        calls.append(spec.seed)
        manifest = {"run_id": spec.run_id, "spec": spec.as_dict(), "spec_hash": spec.spec_hash}
        if spec.seed == 1 and calls.count(1) == 1:
            return None, {**manifest, "status": "failed", "traceback": "Traceback...\nRuntimeError: boom\n"}
        table = smoke_table.assign(run_id=spec.run_id, seed=spec.seed)
        return table, {**manifest, "status": "finished", "episodes": len(table)}
    monkeypatch.setattr(ex, "execute", fake_execute)
    first = ex.run_sweep(specs, tmp_path, progress=False)
    assert (sorted(first.finished), first.failed) == (sorted([specs[0].run_id, specs[2].run_id]),
                                                      {specs[1].run_id: "RuntimeError: boom"})
    assert f"FAILED {specs[1].run_id}: RuntimeError: boom" in str(first)
    second = ex.run_sweep(specs, tmp_path, progress=False)
    assert second.finished == [specs[1].run_id] and len(second.skipped) == 2
    assert calls == [0, 1, 2, 1]
    # a changed spec (another hash) is not "finished" any more
    assert not storage.is_finished(tmp_path, replace(specs[0], post_steps=2048))


def test_a_run_finished_under_another_preset_is_not_finished(tmp_path, monkeypatch, smoke_table):
    # The spec hash cannot see a family's presets; the manifest's resolved agent configuration can.
    from dataclasses import replace as replace_config

    from otta_lib.agents.exploration import family

    record = storage.agent_config_record(SMOKE)
    assert record["ppo"]["gamma"] == SMOKE.agent_config().ppo.gamma
    manifest = {"run_id": SMOKE.run_id, "spec": SMOKE.as_dict(), "spec_hash": SMOKE.spec_hash, "status": "finished",
                "agent_config": record, "agent_config_hash": storage.hash_spec(record), "episodes": len(smoke_table)}
    storage.write_result(tmp_path, SMOKE.run_id, smoke_table, manifest)
    assert storage.is_finished(tmp_path, SMOKE)

    make_config = family.make_config
    monkeypatch.setattr(family, "make_config",
                        lambda spec: replace_config(make_config(spec), ppo=replace_config(make_config(spec).ppo,
                                                                                          gamma=0.5)))
    assert storage.hash_spec(storage.agent_config_record(SMOKE)) != manifest["agent_config_hash"]
    assert "finished with another agent configuration" in storage.run_problem(tmp_path, SMOKE)
    # a manifest from before the field existed is taken as it is
    legacy = {k: v for k, v in manifest.items() if not k.startswith("agent_config")}
    storage.write_result(tmp_path, SMOKE.run_id, smoke_table, legacy)
    assert storage.is_finished(tmp_path, SMOKE)
    # and one whose recorded hash is not its own configuration's is refused by every reader
    storage.write_result(tmp_path, SMOKE.run_id, smoke_table, {**manifest, "agent_config_hash": "0" * 16})
    assert "is not the hash of its own agent_config" in storage.run_problem(tmp_path, SMOKE)


def test_a_runs_manifest_records_the_agent_configuration_it_resolved_to(tmp_path):
    assert run(SMOKE, tmp_path, progress=False) == "finished"
    manifest = storage.read_manifest(tmp_path, SMOKE.run_id)
    assert manifest["agent_config"] == storage.agent_config_record(SMOKE)
    assert manifest["agent_config_hash"] == storage.hash_spec(manifest["agent_config"])
    assert manifest["cpu"] == storage.cpu_model()  # a run reproduces bit for bit on its kind of CPU only
    assert storage.is_finished(tmp_path, SMOKE)


def test_cpu_model_is_the_first_processors_vendor_and_model(tmp_path, monkeypatch):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n"
                       "processor\t: 1\nvendor_id\t: GenuineIntel\nmodel name\t: Intel Xeon\n")
    assert storage.cpu_model(cpuinfo) == "AuthenticAMD AMD EPYC"
    monkeypatch.setattr(storage.platform, "processor", lambda: "arm")
    assert storage.cpu_model(tmp_path / "missing") == "arm"  # no /proc/cpuinfo (macOS, Windows)
    monkeypatch.setattr(storage.platform, "processor", lambda: "")
    assert storage.cpu_model(tmp_path / "missing") is None


def test_a_run_made_with_another_calibrated_beta_is_not_finished(tmp_path, monkeypatch):
    # The agent config holds an exploration method's settings as given; the β it resolves at build is a module
    # constant that only the manifest's resolved configuration sees.
    from otta_lib.agents.exploration import intrinsic

    spec = next(s for s in sweep("exploration", "smoke", agents=["rnd"]) if s.novelty == "DoorKeyChange")
    assert run(spec, tmp_path, progress=False) == "finished"
    manifest = storage.read_manifest(tmp_path, spec.run_id)
    resolved = manifest["resolved_config"]
    assert (resolved["beta"], resolved["normalise"]) == (intrinsic.CALIBRATED_BETA, "running")
    assert resolved["method"]["beta_preset"] == "calibrated" and "latent_dim" in resolved["method"]
    assert manifest["resolved_config_hash"] == storage.hash_spec(resolved)
    assert storage.is_finished(tmp_path, spec)

    monkeypatch.setattr(intrinsic, "CALIBRATED_BETA", 2 * intrinsic.CALIBRATED_BETA)
    assert storage.agent_config_record(spec) == manifest["agent_config"]  # what the old check could see
    assert "finished with another resolved configuration" in storage.run_problem(tmp_path, spec)
    # a manifest from before the field existed is taken as it is; one whose hash is not its record's is not
    table = storage.read_shard(storage.shard_path(tmp_path, spec.run_id))
    legacy = {k: v for k, v in manifest.items() if not k.startswith("resolved_config")}
    storage.write_result(tmp_path, spec.run_id, table, legacy)
    assert storage.is_finished(tmp_path, spec)
    storage.write_result(tmp_path, spec.run_id, table, {**manifest, "resolved_config_hash": "0" * 16})
    assert "is not the hash of its own resolved_config" in storage.run_problem(tmp_path, spec)


def test_a_family_that_resolves_nothing_at_build_records_an_empty_resolved_config():
    assert storage.resolved_config_record(SMOKE) == {}  # plain PPO: its config dataclass is all it builds from
    ppo = next(s for s in sweep("exploration", "smoke", agents=["ppo"]) if s.novelty == "DoorKeyChange")
    assert storage.resolved_config_record(ppo) == {}


@pytest.fixture(scope="module")
def serial_sweep(tmp_path_factory):
    """The novgrid smoke sweep run by the serial executor: ``(specs, its folder)``, the others' reference."""
    specs, out_dir = sweep("novgrid", "smoke"), tmp_path_factory.mktemp("serial")
    assert not executors.run_sweep(specs, out_dir, executor="serial", progress=False).failed
    return specs, out_dir


def _assert_same_shards(specs, expected_dir, out_dir):
    for spec in specs:
        a = storage.read_shard(storage.shard_path(expected_dir, spec.run_id))
        b = storage.read_shard(storage.shard_path(out_dir, spec.run_id))
        pd.testing.assert_frame_equal(a.drop(columns="wall_s"), b.drop(columns="wall_s"))


def test_serial_and_process_executors_write_the_same_shards(serial_sweep, tmp_path):
    specs, serial_dir = serial_sweep
    report = executors.run_sweep(specs, tmp_path, executor="process", workers=2, progress=False)
    assert not report.failed
    _assert_same_shards(specs, serial_dir, tmp_path)


def test_corrupt_and_incomplete_shards_are_named(tmp_path, smoke_table):
    bad = tmp_path / "broken.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(ValueError, match="broken.parquet: not a readable Parquet shard"):
        storage.read_shard(bad)
    partial = tmp_path / "partial.parquet"
    smoke_table.drop(columns=["ret"]).to_parquet(partial)
    with pytest.raises(ValueError, match="partial.parquet: episode table lacks columns \\['ret'\\]"):
        storage.read_shard(partial)


def test_ray_executor_writes_the_same_shards_as_serial(serial_sweep, tmp_path, monkeypatch):
    import ray

    # the local cluster's workers at nice 0, not Ray's 15: beside the suite's other worker they would starve
    monkeypatch.setenv("RAY_worker_niceness", "0")
    specs, serial_dir = serial_sweep
    try:
        report = executors.run_sweep(specs, tmp_path, executor="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    assert not report.failed
    _assert_same_shards(specs, serial_dir, tmp_path)


# ------------------------------------------------------------------------------------------ stopping a pilot early
def test_a_watch_stops_a_run_once_it_has_held_the_bar_and_the_table_is_the_full_runs_prefix(smoke_table):
    """A pilot's ``stop_when``: a bar every window of 3 episodes reaches (0) is reached once 3 episodes have ended,
    and the run stops ``hold`` env steps later; the table then is the full run's up to that step, row for row."""
    from otta_lib.experiments.recording import BarWatch

    watch = BarWatch(bar=0.0, window=3, hold=200)
    stopped = train(SMOKE, progress=False, stop_when=watch)
    training = smoke_table[~smoke_table["eval"]].sort_values("env_step", kind="stable")
    assert watch.reached_step == int(training["env_step"].iloc[2]) and stopped.attrs["stopped_early"] is True
    last = int(stopped["env_step"].max())
    assert watch.reached_step + 200 - SMOKE.n_envs < last <= watch.reached_step + 200 + SMOKE.n_envs
    assert last < SMOKE.total_steps
    pd.testing.assert_frame_equal(stopped.drop(columns="wall_s").reset_index(drop=True),
                                  smoke_table[smoke_table["env_step"] <= last].drop(columns="wall_s")
                                  .reset_index(drop=True).iloc[:len(stopped)])
    never = train(SMOKE, progress=False, stop_when=BarWatch(bar=10.0, window=3, hold=0))
    assert never.attrs["stopped_early"] is False and int(never["env_step"].max()) == int(smoke_table["env_step"].max())
    assert "stopped_early" not in smoke_table.attrs          # a sweep's run (no watch) says nothing of stopping


def test_a_watch_reads_each_training_return_once_and_takes_hold_as_a_function_of_the_reached_step():
    from otta_lib.experiments.recording import BarWatch

    class Recorder:
        rows, env_step = [], 0

    rec, watch = Recorder(), BarWatch(bar=0.75, window=2, hold=lambda reached: reached // 2)
    for step, ret, evaluation in [(10, 0.0, False), (20, 1.0, False), (20, 1.0, True), (30, 1.0, False),
                                  (40, 0.0, False), (44, 1.0, False), (45, 1.0, False)]:
        rec.rows = rec.rows + [{"ret": ret, "eval": evaluation}]
        rec.env_step = step
        stop = watch(rec)
        assert stop is (step >= 45), step          # reached at 30 (1.0, 1.0; the evaluation not counted), held 15
    assert watch.reached_step == 30
    for bad, message in [(dict(window=0), "window must be an int >= 1"), (dict(hold=-1), "hold must be an int >= 0"),
                         (dict(hold=1.5), "hold must be an int >= 0")]:
        with pytest.raises(ValueError, match=message):
            BarWatch(**{"bar": 0.5, "window": 2, "hold": 0, **bad})
