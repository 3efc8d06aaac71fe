"""WorldCloner's PPO: mixing real and imagined rollouts, counting real steps only, freezing, smoke runs."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from otta_lib.agents.worldcloner.agent import WorldClonerConfig, make_worldcloner
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import train
from otta_lib.experiments.spec import RunSpec

SMOKE_KW = {"n_steps": 128, "batch_size": 64, "n_epochs": 1}


def smoke_spec(novelty="DoorKeyChange", **kwargs):
    base = sweep("novgrid", "smoke")[0]
    size = 6
    return replace(base, novelty=novelty, env=None, size=size, agent="worldcloner", n_envs=3,
                   agent_kwargs={**SMOKE_KW, **kwargs})


@pytest.mark.parametrize("ratio, n_real, expected", [(0.6, 3, 2), (0.5, 4, 4), (1.0, 3, 0)])
def test_imagined_columns_follow_the_mix_ratio(ratio, n_real, expected):
    assert WorldClonerConfig(mix_ratio=ratio).imagined_columns(n_real) == expected


@pytest.mark.parametrize("bad", [-0.1, 1.5, True, "0.6"])
def test_mix_ratio_outside_0_1_is_refused(bad):
    with pytest.raises(ValueError, match="mix_ratio"):
        WorldClonerConfig(mix_ratio=bad)


def test_bad_worldcloner_settings_in_a_spec_are_refused():
    with pytest.raises(ValueError, match="mix_ratio"):
        smoke_spec(mix_ratio=2.0)
    with pytest.raises(ValueError, match="detection_n must be an int >= 1"):
        smoke_spec(detection_n=0)
    with pytest.raises(ValueError, match="unknown worldcloner hyper-parameters \\['eta'\\]"):
        smoke_spec(eta=0.6)


def test_the_imagination_ablation_adapts_on_real_data_only():
    spec = replace(smoke_spec(), agent="worldcloner-real")
    assert spec.agent_config().worldcloner.mix_ratio == 1.0
    assert spec.agent_config().worldcloner.imagined_columns(spec.n_envs) == 0
    with pytest.raises(ValueError, match="worldcloner-real adapts on real data only.*mix_ratio=0.6"):
        replace(smoke_spec(mix_ratio=0.6), agent="worldcloner-real")
    with pytest.raises(ValueError, match="unknown worldcloner-real hyper-parameters \\['eta'\\]"):
        replace(smoke_spec(), agent="worldcloner-real", agent_kwargs={**SMOKE_KW, "eta": 0.6})


@pytest.mark.parametrize("scale", ["smoke", "small", "paper"])
def test_chapter_6_runs_the_ablation_on_lavahurts_at_small_only_with_worldcloners_budgets(scale):
    specs = sweep("worldcloner", scale)
    ablation = [s for s in specs if s.agent == "worldcloner-real"]
    if scale != "small":
        assert ablation == []
        return
    method = {s.seed: s for s in specs if s.agent == "worldcloner" and s.novelty == "LavaHurts"}
    assert {s.novelty for s in ablation} == {"LavaHurts"} and {s.seed for s in ablation} == set(method)
    for s in ablation:  # the same run as WorldCloner's but for the agent
        assert replace(s, agent="worldcloner") == method[s.seed]


def _model(spec):
    venv, model, monitor = make_worldcloner(spec, spec.agent_config().ppo, spec.agent_config().worldcloner, {"max_steps": 30})
    return venv, model, monitor


def test_imagined_rollouts_join_the_update_but_not_the_step_count():
    torch.set_num_threads(1)
    spec = smoke_spec()
    venv, model, monitor = _model(spec)
    model.learn(total_timesteps=128 * 3, callback=monitor)  # one real rollout: rules and start states exist
    assert model.num_timesteps == 384 and model.rollout_buffer.n_envs == 3
    model.start_imagining()
    steps_before, grads_before = model.num_timesteps, model.gradient_steps
    model.learn(total_timesteps=128 * 3, callback=monitor, reset_num_timesteps=False)
    assert model.num_timesteps == steps_before + 384          # real transitions only
    assert model.rollout_buffer.n_envs == 5                     # 3 real + 2 imagined columns
    assert model.gradient_steps - grads_before == 1 * -(-128 * 5 // 64)
    # PPO's update flattened the (steps, envs) buffer: 128 steps x 5 columns, all of them real observations
    assert model.rollout_buffer.observations.shape[0] == 128 * 5
    assert np.isfinite(model.rollout_buffer.observations).all()


def test_a_frozen_policy_does_not_change():
    torch.set_num_threads(1)
    spec = smoke_spec()
    venv, model, monitor = _model(spec)
    model.learning = False
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=128 * 3 * 2)  # no monitor: nothing can turn learning back on
    assert all(torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert model.gradient_steps == 0


@pytest.mark.parametrize("novelty", ["DoorKeyChange", "LavaProof", "LavaHurts"])
def test_smoke_run_through_each_novelty(novelty):
    table = train(smoke_spec(novelty), progress=False)
    assert set(table[~table["eval"]]["phase"]) == {"pre", "post"}
    assert {"detection_step", "detection_reason", "false_detections"} <= set(table.columns)
    detections = table.attrs["detections"]
    assert table["false_detections"].iloc[0] == sum(d["phase"] == "pre" for d in detections)
    post = [d for d in detections if d["phase"] != "pre"]
    if post:
        assert table["detection_step"].iloc[0] == post[0]["env_step"]
        assert table["detection_reason"].iloc[0] == post[0]["reason"]
    else:
        assert np.isnan(table["detection_step"].iloc[0]) and table["detection_reason"].iloc[0] == ""


def test_the_manifest_lists_every_detection(tmp_path):
    from otta_lib.experiments import storage
    from otta_lib.experiments.runner import run
    spec = smoke_spec("DoorKeyChange")
    assert run(spec, tmp_path, progress=False) == "finished"
    manifest = storage.read_manifest(tmp_path, spec.run_id)
    table = storage.read_shard(storage.shard_path(tmp_path, spec.run_id))
    assert table["false_detections"].iloc[0] == sum(d["phase"] == "pre" for d in manifest["detections"])
    assert all(set(d) == {"env_step", "phase", "reason"} for d in manifest["detections"])


def test_same_spec_same_table():
    spec = smoke_spec()
    a, b = train(spec, progress=False), train(spec, progress=False)
    assert a.drop(columns="wall_s").equals(b.drop(columns="wall_s"))


def test_worldcloner_spec_round_trips():
    spec = smoke_spec(mix_ratio=0.5)
    assert RunSpec.from_dict(spec.as_dict()) == spec and spec.agent_config().worldcloner.mix_ratio == 0.5


# ------------------------------------------------------------------------------------------ one PPO baseline (issue 34)
def test_chapters_3_4_and_6_share_one_ppo_configuration_at_small():
    """One PPO baseline per scale: with 3 sub-envs chapter 6's PPO converged on DoorKeyChange in 2 of 5 runs where
    chapter 3's, with 4, did in 5 of 5 -- two baselines under one name. (``smoke`` is plumbing, and ``paper`` is
    each chapter's own published setup.)"""
    configs = {}
    for experiment in ("novgrid", "exploration", "worldcloner"):
        for s in sweep(experiment, "small"):
            if s.agent == "ppo":
                configs.setdefault(experiment, set()).add((s.n_envs, tuple(sorted(s.agent_kwargs.items()))))
    assert all(len(c) == 1 for c in configs.values()), configs
    assert len(set.union(*configs.values())) == 1, configs


def test_worldcloners_eta_at_small_is_the_nearest_to_the_thesis_that_four_real_columns_allow():
    spec = next(s for s in sweep("worldcloner", "small") if s.agent == "worldcloner")
    config = spec.agent_config().worldcloner
    n_imagined = config.imagined_columns(spec.n_envs)
    assert (spec.n_envs, n_imagined) == (4, 3)
    assert min(range(1, 8), key=lambda k: abs(4 / (4 + k) - 0.6)) == n_imagined
    assert config.effective_mix_ratio(spec.n_envs) == 4 / 7 and config.effective_mix_ratio(3) == 0.6
    assert WorldClonerConfig(mix_ratio=1.0).effective_mix_ratio(4) == 1.0

