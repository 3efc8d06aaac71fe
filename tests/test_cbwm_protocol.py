"""Chapter 7's protocol (otta_lib.experiments.cbwm) at smoke scale: the pre-training dataset holds none of the
fine-tuning tasks and is split 95/5, random shift moves content by at most its pad, pre-training lowers the
validation loss and scores every concept, the checkpoint round-trips, every variant runs the whole protocol and
writes every phase's files, a rerun skips finished phases, and bad input is a clear error."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pandas as pd
import pytest
import torch

from otta_lib.agents.cbwm.probe import cosine_distance
from otta_lib.experiments import cbwm
from otta_lib.experiments.cbwm import (ONLINE_PHASES, VARIANTS, DatasetConfig, Protocol, ProtocolConfig, SceneTask)
from otta_lib.novgrid.concepts import CONCEPT_NAMES, SCENE_NOVELTIES

from test_dreamer_toys import one_thread  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")

SMOKE = cbwm.protocol("smoke")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The whole smoke protocol for the four variants, once for the module (about a minute on one core)."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("cbwm-smoke")
    lines = []
    start = time.perf_counter()
    Protocol(SMOKE, out, log=lines.append).run()
    return out, lines, time.perf_counter() - start


# ------------------------------------------------------------------------------------------ the dataset
def test_the_pretraining_dataset_holds_no_finetuning_task_and_is_split_95_5():
    pairs = tuple(SCENE_NOVELTIES)                       # every pair of the paper scale
    fine = cbwm.finetuning_tasks(pairs)
    assert len(fine) >= 10
    config = DatasetConfig(tasks=20, expert_episodes=1, random_episodes=1, max_steps=30)
    data = cbwm.collect_dataset(config, pairs, seed=3)
    tasks = cbwm.pretraining_tasks(20, pairs, seed=3)
    assert [t.name for t in tasks] == data["task_names"].tolist() and len(set(tasks)) == 20
    for task in tasks:
        base = task.make_base()
        base.reset(seed=0)
        assert cbwm.task_signature(base) not in fine, task.name
    # the draw depends on the seed, and a fine-tuning task is never drawn: the base scenes (every T1) are out
    assert cbwm.pretraining_tasks(20, pairs, seed=4) != tasks
    farther = SceneTask("LivingRoomScene", target=("ball", "red"), start=(1, 6))   # = LivingRoomFarther's T2
    assert farther in cbwm.candidate_tasks() and farther not in cbwm.pretraining_pool(pairs)
    episodes = len(data["episode_val"])
    assert episodes == 40 and data["episode_val"].sum() == 2            # 5% of the episodes, whole episodes
    train, val = cbwm.split(data, "train"), cbwm.split(data, "val")
    assert len(train["reward"]) + len(val["reward"]) == len(data["reward"])
    assert val["is_first"].sum() == 2 and train["is_first"].sum() == 38
    n = len(data["reward"])
    assert data["obs"].shape == (n, 56, 56, 3) and data["obs"].dtype == np.uint8
    assert data["concepts"].shape == (n, len(CONCEPT_NAMES)) and set(np.unique(data["concepts"])) <= {0.0, 1.0}
    assert (data["action"][data["is_first"]] == -1).all() and (data["action"][~data["is_first"]] >= 0).all()
    # the scripted expert solves its tasks (a paid delivery) and the random policy rarely does
    expert = data["episode_expert"] == 1
    assert (data["episode_return"][expert] > 0).mean() >= 0.9
    assert data["is_terminal"].sum() >= expert.sum() * 0.9


def test_the_expert_opens_a_box_and_carries_the_target_home():
    task = SceneTask("ObjectScene", target=("ball", "yellow"), start=(3, 4), covered=True)
    base = task.make_base(max_steps=60)
    base.reset(seed=0)
    actions = []
    for _ in range(60):
        action = cbwm.expert_action(base)
        actions.append(action)
        _, reward, terminated, _, _ = base.step(action)
        if terminated:
            break
    assert terminated and reward > 0 and 3 in actions   # picked up; the covered red ball was not the target


# ------------------------------------------------------------------------------------------ augmentation
@pytest.mark.parametrize("pad", [2, 4])
def test_random_shift_keeps_the_shape_and_moves_content_by_at_most_the_pad(pad):
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, size=(12, 3, 20, 24, 3), dtype=np.uint8)
    out, shifts = cbwm.random_shift(obs, pad, np.random.default_rng(1))
    assert out.shape == obs.shape and out.dtype == obs.dtype
    assert np.abs(shifts).max() <= pad and len({tuple(s) for s in shifts}) > 1
    for i, (dy, dx) in enumerate(shifts):
        # away from the (reflected) border, every pixel is the input's pixel (y + dy, x + dx), for all T frames
        inner = out[i, :, pad:-pad, pad:-pad]
        np.testing.assert_array_equal(inner, obs[i, :, pad + dy:obs.shape[2] - pad + dy,
                                                 pad + dx:obs.shape[3] - pad + dx])
    same, none = cbwm.random_shift(obs, 0, rng)
    assert same is obs and not none.any()


# ------------------------------------------------------------------------------------------ pre-training
def test_pretraining_lowers_the_validation_loss_and_scores_every_concept(smoke_run):
    out, _, _ = smoke_run
    for variant in VARIANTS:
        curve = pd.read_csv(out / "seed0" / variant / "pretrain" / "curve.csv")
        assert curve["update"].iloc[0] == 0 and curve["update"].is_monotonic_increasing
        assert len(curve) == 1 + SMOKE.pretrain.epochs * SMOKE.pretrain.validations_per_epoch
        assert curve["loss"].iloc[-1] < curve["loss"].iloc[0], (variant, curve["loss"].tolist())
        assert {"reward_pred_rewarded", "reward_true_rewarded", "reward_pred_unrewarded"} <= set(curve)
        assert ("concept" in curve) == (variant == "cbwm") and ("orth" in curve) == (variant in ("bwm-o", "cbwm"))
        accuracy = out / "seed0" / variant / "pretrain" / "concept_accuracy.csv"
        assert accuracy.exists() == (variant != "dreamerv3")
    table = pd.read_csv(out / "seed0" / "cbwm" / "pretrain" / "concept_accuracy.csv")
    assert table["concept"].tolist() == list(CONCEPT_NAMES)
    assert table["accuracy"].between(0, 1).all() and table["majority"].between(0.5, 1).all()
    assert (table["steps"] > 0).all()


def test_validation_reports_the_reward_head_on_rewarded_and_other_steps_apart_from_the_loss():
    spec = cbwm.phase_spec(SMOKE, "dreamerv3", 0, "SpatialSceneBlocked", "source")
    agent, eval_env = cbwm.build_agent(spec, 0)
    try:
        data = cbwm.collect_dataset(DatasetConfig(tasks=2, expert_episodes=2, random_episodes=0, max_steps=30),
                                    SMOKE.pairs, seed=0)
        batch = cbwm._chunks(data, agent.config.seq_len, limit=4)[0]
        reward = np.zeros_like(batch["reward"])
        reward[0, 3], reward[1, 5] = 0.5, 0.9
        batch = {**batch, "reward": reward}
        out = cbwm.validate(agent, [batch])
        losses = {k: v for k, v in out.items() if not k.startswith("reward_") and k != "loss"}
        assert out["loss"] == pytest.approx(sum(losses.values()))      # the reward stats are not losses
        assert out["reward_true_rewarded"] == pytest.approx(0.7)
        # the zero-initialised reward head predicts 0 on every step before any update
        assert out["reward_pred_rewarded"] == pytest.approx(0.0, abs=1e-6)
        assert out["reward_pred_unrewarded"] == pytest.approx(0.0, abs=1e-6)
        none = cbwm.validate(agent, [{**batch, "reward": np.zeros_like(reward)}])
        assert np.isnan(none["reward_pred_rewarded"]) and np.isnan(none["reward_true_rewarded"])
    finally:
        agent.close()
        eval_env.close()


@pytest.mark.parametrize("actor_critic", [True, False])
def test_pretraining_trains_the_actor_critic_in_imagination_or_the_world_model_alone(actor_critic, tmp_path):
    spec = cbwm.phase_spec(SMOKE, "dreamerv3", 0, "SpatialSceneBlocked", "source")
    agent, eval_env = cbwm.build_agent(spec, 0)
    try:
        data = cbwm.collect_dataset(DatasetConfig(tasks=2, expert_episodes=3, random_episodes=3, max_steps=30),
                                    SMOKE.pairs, seed=0)
        before = {name: [p.detach().clone() for p in getattr(agent, name).parameters()]
                  for name in ("wm", "actor", "critic")}
        config = cbwm.PretrainConfig(epochs=2, pad=2, validations_per_epoch=1, actor_critic=actor_critic)
        curve = cbwm.pretrain(agent, data, config, seed=0)
        changed = {name: any(not torch.equal(a, b) for a, b in zip(params, getattr(agent, name).parameters()))
                   for name, params in before.items()}
        assert changed == {"wm": True, "actor": actor_critic, "critic": actor_critic}
        assert agent.policy_updates == (agent.wm_updates if actor_critic else 0) and agent.wm_updates > 0
        rows = pd.DataFrame(curve[1:])
        assert rows["policy_entropy"].notna().all() == actor_critic and rows["policy_entropy"].isna().all() != actor_critic
        assert np.isnan(curve[0]["policy_entropy"])                       # nothing trained before the first update
    finally:
        agent.close()
        eval_env.close()
    loads = Protocol(dataclasses.replace(SMOKE, pretrain=config), tmp_path, log=None).parts_loaded
    assert loads("source") == (cbwm._NETS if actor_critic else ("wm",))
    assert loads("adapt") == loads("return") == cbwm._NETS
    with pytest.raises(ValueError, match=r"unknown online phase 'pretrain'"):
        loads("pretrain")


def test_the_checkpoint_round_trips(tmp_path):
    spec = cbwm.phase_spec(SMOKE, "cbwm", 0, "SpatialSceneBlocked", "source")
    first, eval_env = cbwm.build_agent(spec, 0)
    second, other_env = cbwm.build_agent(spec, 0, seed=5)
    try:
        assert not torch.equal(first.wm.encoder.state_dict()[next(iter(first.wm.encoder.state_dict()))],
                               second.wm.encoder.state_dict()[next(iter(second.wm.encoder.state_dict()))])
        cbwm.save_model(first, tmp_path / "model.pt", {"variant": "cbwm"})
        assert cbwm.load_model(second, tmp_path / "model.pt") == {"variant": "cbwm"}
        for name in ("wm", "actor", "critic", "slow_critic"):
            a, b = getattr(first, name).state_dict(), getattr(second, name).state_dict()
            assert a.keys() == b.keys()
            for key in a:
                if isinstance(a[key], torch.Tensor):
                    assert torch.equal(a[key], b[key]), (name, key)
        # the CEM layer's intervention stream travels with the world model
        assert torch.equal(first.wm.bottleneck.gen.get_state(), second.wm.bottleneck.gen.get_state())
        plain = cbwm.phase_spec(SMOKE, "dreamerv3", 0, "SpatialSceneBlocked", "source")
        v3, v3_env = cbwm.build_agent(plain, 0)
        with pytest.raises(ValueError, match=r"does not fit this agent's wm \(saved from variant 'cbwm'\)"):
            cbwm.load_model(v3, tmp_path / "model.pt")
        v3.close()
        v3_env.close()
        with pytest.raises(ValueError, match=r"unknown model parts \['decoder'\]"):
            cbwm.load_model(second, tmp_path / "model.pt", ("decoder",))
    finally:
        for agent, env in ((first, eval_env), (second, other_env)):
            agent.close()
            env.close()


# ------------------------------------------------------------------------------------------ the whole protocol
@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_runs_the_whole_smoke_protocol_and_writes_every_phase(smoke_run, variant):
    out, _, _ = smoke_run
    seed = out / "seed0"
    assert (seed / "dataset.npz").exists() and json.loads((seed / "dataset.json").read_text())["status"] == "finished"
    pretrain = seed / variant / "pretrain"
    assert {p.name for p in pretrain.iterdir()} >= {"model.pt", "curve.csv", "embeddings.npz", "manifest.json"}
    novelty = SMOKE.pairs[0]
    phases = {"source": seed / variant / SCENE_NOVELTIES[novelty].default_env / "source",
              "adapt": seed / variant / novelty / "adapt", "return": seed / variant / novelty / "return"}
    snapshots = {"M0": np.load(pretrain / "embeddings.npz")}
    for phase, folder in phases.items():
        assert {p.name for p in folder.iterdir()} == {"episodes.parquet", "model.pt", "embeddings.npz",
                                                      "manifest.json"}, phase
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "finished" and manifest["env_steps"] >= SMOKE.online.steps[phase]
        assert manifest["loaded"] == ["wm", "actor", "critic", "slow_critic"]      # all of M0, M1, M2
        assert manifest["world_model_updates"] > 0
        table = pd.read_parquet(folder / "episodes.parquet")
        assert len(table) and set(table["phase"]) == {"post" if phase == "adapt" else "pre"}
        assert table["agent"].unique().tolist() == [variant] and "world_model_updates" in table
        if phase in ("adapt", "return"):    # M1 on T2, M2 on T1: each evaluated before its first update there
            first_eval = table[table["eval"]].iloc[0]
            assert first_eval["policy_updates"] == 0 and first_eval["world_model_updates"] == 0
            if phase == "return":
                assert first_eval["env_step"] == 0
        snapshots[{"source": "M1", "adapt": "M2", "return": "M1'"}[phase]] = np.load(folder / "embeddings.npz")
    k = 0 if variant == "dreamerv3" else len(CONCEPT_NAMES)
    for snapshot in snapshots.values():
        assert snapshot["mean_embedding"].shape[0] == k and np.isfinite(snapshot["mean_latent"]).all()
    if k:
        # Fig. 7.4's data: per-concept cosine distance between the models before and after adaptation
        distance = cosine_distance(snapshots["M1"]["mean_embedding"], snapshots["M2"]["mean_embedding"])
        assert distance.shape == (k,) and np.all((distance >= 0) & (distance <= 2)) and distance.max() > 0
        np.testing.assert_allclose(cosine_distance(snapshots["M1"]["mean_embedding"],
                                                   snapshots["M1"]["mean_embedding"]), 0, atol=1e-6)


def test_a_rerun_skips_finished_phases_and_redoes_only_a_missing_one(smoke_run):
    out, lines, wall_s = smoke_run
    assert not any("skipped" in line for line in lines)
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    again = []
    Protocol(SMOKE, out, log=again.append).run()
    finished = [line for line in lines if "pretrain epoch" not in line]       # not the progress lines
    assert len(again) == len(finished) and all("skipped" in line for line in again)
    progress = [line for line in lines if "seed 0 cbwm: pretrain epoch" in line]
    assert len(progress) == 1 + SMOKE.pretrain.epochs * SMOKE.pretrain.validations_per_epoch
    assert "reward head on rewarded steps" in progress[-1]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == stamps
    # a phase without its manifest (killed before it finished) is played again, and only it
    target = out / "seed0" / "bwm" / SMOKE.pairs[0] / "return"
    (target / "manifest.json").unlink()
    third = []
    Protocol(SMOKE, out, log=third.append).run(variants=["bwm"])
    assert [line for line in third if "skipped" not in line] == [third[-1]] and "return" in third[-1]
    assert (target / "manifest.json").exists()
    # the same folder with another configuration is refused, naming both hashes
    other = ProtocolConfig("smoke", online=cbwm.OnlineConfig(steps={"source": 300, "adapt": 200, "return": 200}))
    with pytest.raises(ValueError, match=r"was made from another configuration \(config_hash '\w+', this one's"):
        Protocol(other, out, log=None).run(variants=["cbwm"])


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("make, message", [
    (lambda: ProtocolConfig("smoke", variants=("cbwm", "cbm")),
     r"unknown chapter-7 variant 'cbm'; allowed: \['dreamerv3', 'bwm', 'bwm-o', 'cbwm'\]"),
    (lambda: ProtocolConfig("smoke", dataset=DatasetConfig(tasks=(SceneTask("ObjectScene", start=(3, 3)),
                                                                  SceneTask("SpatialScene")))),
     r"pre-training task SpatialScene is the fine-tuning task SpatialSceneBlocked T1: the pre-training set must "
     r"hold none"),
    (lambda: ProtocolConfig("smoke", pairs=("LivingRoomFarther",), dataset=DatasetConfig(
        tasks=(SceneTask("LivingRoomScene", start=(1, 6)),))),
     r"LivingRoomScene/start=1,6 is the fine-tuning task LivingRoomFarther T2"),
    (lambda: ProtocolConfig("smoke", pairs=("WalkerThighIncrease",)),
     r"'WalkerThighIncrease' is a dm_control task, which has no concept labels; allowed: .*'SpatialSceneBlocked'"),
    (lambda: ProtocolConfig("smoke", pairs=("DoorKeyChange",)),
     r"'DoorKeyChange' is not a chapter-7 scene novelty .*allowed: \['ObjectSceneTargetMilk'"),
    (lambda: SceneTask("DoorKey"), r"SceneTask.scene = 'DoorKey' is not a chapter-7 scene .*allowed: \['ObjectScene'"),
    (lambda: ProtocolConfig("paper-ish"), r"unknown scale 'paper-ish'; allowed: \['smoke', 'small', 'paper'\]"),
    (lambda: cbwm.PretrainConfig(pad=3), r"PretrainConfig.pad = 3; allowed: 0 \(no augmentation\), 2 or 4"),
    (lambda: cbwm.PretrainConfig(actor_critic="yes"), r"PretrainConfig.actor_critic = 'yes'; allowed: True or False"),
    (lambda: cbwm.OnlineConfig(steps={"source": 10, "adapt": 10}), r"needs exactly the phases \['source', 'adapt'"),
    (lambda: ProtocolConfig("smoke", agent_kwargs={"observation": "vector"}), r"chapter 7 learns from pixels"),
])
def test_bad_input_is_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_a_start_cell_that_is_taken_is_a_clear_error():
    with pytest.raises(ValueError, match=r"the start cell \(2, 2\) holds a ball; the agent must start on an empty"):
        SceneTask("ObjectScene", start=(2, 2)).make_base().reset(seed=0)


def test_the_scales_are_the_documented_ones():
    paper, small = cbwm.protocol("paper"), cbwm.protocol("small")
    assert paper.pretrain.epochs == 5 and set(paper.online.steps.values()) == {500_000}
    assert paper.dataset.tasks == 90 and paper.dataset.expert_episodes == 50 and set(paper.pairs) == set(SCENE_NOVELTIES)
    assert paper.agent_kwargs["preset"] == "m"          # DreamerV3 'm': MLPs of 3 x 640, the thesis's
    assert len(small.seeds) >= 3 and small.pretrain.pad in (2, 4)
    assert SMOKE.pretrain.epochs == 1 and max(SMOKE.online.steps.values()) <= 500
    assert 0 < cbwm.projected_core_hours(small, update_s=0.3) < 50
    with pytest.raises(ValueError, match=r"unknown scale 'huge'"):
        cbwm.protocol("huge")
    assert all(phase in cbwm.PHASE_TASK for phase in ONLINE_PHASES)


def test_otta_run_cbwm_hands_the_protocol_its_options_and_refuses_the_sweeps(tmp_path, capsys):
    from otta_lib.cli import main

    assert main(["run", "cbwm", "--scale", "smoke", "--executor", "process"]) == 2
    assert "takes --scale, --out, --seeds and --agents only; got --executor" in capsys.readouterr().err
    out = tmp_path / "cbwm"
    assert main(["run", "cbwm", "--scale", "smoke", "--out", str(out), "--agents", "dreamerv3", "--seeds", "0"]) == 0
    assert (out / "seed0" / "dataset.npz").exists()
    phases = sorted(p.parent.name for p in (out / "seed0" / "dreamerv3").rglob("manifest.json"))
    assert {"pretrain", "source", "adapt", "return"} <= set(phases)
    assert not (out / "seed0" / "cbwm").exists()              # --agents narrowed the variants
