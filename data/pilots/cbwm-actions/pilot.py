"""Chapter 7's scene actions (issue 37 §4): with MiniGrid's seven actions no online phase ever saw a reward; do the
five actions the task needs (``concepts.SCENE_ACTIONS``: left, right, forward, pickup, toggle) change that?

Arms, each on seed 0, run from the repository root (``PYTHONPATH=$PWD python data/pilots/cbwm-actions/pilot.py ARM``):

- ``random``: a uniformly random policy on each scene, 400 episodes of 256 steps, with MiniGrid's seven actions
  (through ``MiniGridEnv.step``) and with the scene's five (``SceneEnv.step``). A success is an episode that ends
  in the goal holding the target, read off the state, so the same rule judges both. Writes ``random.csv``.
- ``scratch``: the protocol's ``dreamerv3`` variant from scratch on T1 (SpatialScene), the cbwm-scenes pilot's
  ``train_one`` (bar: 95% of the expert's return over the last 50 episodes) with a 30k-step budget, into
  ``runs-scratch/``.
- ``m0``: small's dataset (seed 0) and M0 pre-trained for ``EPOCHS`` epochs with the actor-critic (small's
  setting but for the epochs: the reward head plateaued by epoch 12 in data/pilots/cbwm-pretrain), into
  ``runs-m0/``; then two source phases on T1 of ``SOURCE_STEPS`` env steps from that one M0: ``source-all``
  (every network, small's transfer) and ``source-wm`` (the world model only, the appendix's partial model transfer).

- ``m0-eval``: M0 (every network) played in the real env, 3 greedy and 3 sampled episodes of 256 steps on each of
  its own pre-training tasks and on T1: does the actor pre-trained in the world model's imagination solve the
  tasks it was pre-trained on? Writes ``m0_eval.csv``.

``source-all`` or ``source-wm`` as the arm runs that source phase alone. Finished pieces are skipped.
``pilot.log`` is the log.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
EPOCHS = 20
SOURCE_STEPS = 20_000
SCRATCH_BUDGET = 30_000
VARIANT, SEED = "dreamerv3", 0
SOURCE_ARMS = {"source-all": ("wm", "actor", "critic", "slow_critic"), "source-wm": ("wm",)}


def _log(arm):
    log_file = (HERE / "pilot.log").open("a")

    def log(line):
        print(f"[{arm}] {line}", file=log_file, flush=True)
        print(line, flush=True)
    return log


def random_rates(episodes: int = 400, max_steps: int = 256) -> list[dict]:
    from minigrid.minigrid_env import MiniGridEnv

    from otta_lib.novgrid.concepts import SCENE_ENVS, SceneEnv

    def seven(env, action):   # MiniGrid's own step: its seven actions, drop and done included
        _, _, terminated, truncated, _ = MiniGridEnv.step(env, action)
        return terminated, truncated

    def five(env, action):
        _, _, terminated, truncated, _ = SceneEnv.step(env, action)
        return terminated, truncated

    rows = []
    for scene, (cls, _, _) in SCENE_ENVS.items():
        for n_actions, step in ((7, seven), (5, five)):
            env, rng = cls(max_steps=max_steps), np.random.default_rng(0)
            successes = picked = 0
            for episode in range(episodes):
                env.reset(seed=episode)
                done, held_target = False, False
                while not done:
                    terminated, truncated = step(env, int(rng.integers(n_actions)))
                    held = env.carrying
                    holds = held is not None and (held.type, held.color) == tuple(env.target_kind)
                    held_target |= holds
                    done = terminated or truncated
                successes += bool(terminated and tuple(env.agent_pos) == tuple(env.goal) and holds)
                picked += held_target
            rows.append({"scene": scene, "actions": n_actions, "episodes": episodes, "max_steps": max_steps,
                         "success_rate": successes / episodes, "picked_target_rate": picked / episodes})
    return rows


def scratch(log) -> None:
    spec = importlib.util.spec_from_file_location("scenes_pilot", HERE.parent / "cbwm-scenes" / "pilot.py")
    scenes = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scenes)
    scenes.BUDGET, out = SCRATCH_BUDGET, HERE / "runs-scratch"
    if (out / "T1-s0.json").exists():
        log("scratch: finished, skipped")
        return
    bar = 0.95 * scenes.expert_return("T1")
    log(f"scratch: T1 seed 0 from scratch, budget {SCRATCH_BUDGET}, bar {bar:.3f}")
    table, record = scenes.train_one("T1", SEED, bar, scenes.commit())
    out.mkdir(parents=True, exist_ok=True)
    table.to_parquet(out / "T1-s0.parquet", index=False)
    (out / "T1-s0.json").write_text(json.dumps(record, indent=2, default=repr))
    log(f"scratch: {record['episodes']} episodes, reached {record['reached_step']}, final mean "
        f"{record['final_mean']:.3f}, {record['cpu_s']:.0f} CPU-s")


def protocol_config():
    from otta_lib.experiments import cbwm

    small = cbwm.protocol("small")
    return dataclasses.replace(small, pretrain=dataclasses.replace(small.pretrain, epochs=EPOCHS))


def m0(log, arms=tuple(SOURCE_ARMS)) -> None:
    from otta_lib.experiments import cbwm

    config = protocol_config()
    protocol = cbwm.Protocol(config, HERE / "runs-m0", log=log)
    data = protocol.dataset(SEED)
    protocol.pretrain(SEED, VARIANT, data)
    model = protocol.phase_dir(SEED, VARIANT, "pretrain") / "model.pt"
    novelty = config.pairs[0]
    for arm in arms:
        parts, directory = SOURCE_ARMS[arm], HERE / "runs-m0" / arm
        if (directory / "done.json").exists():
            log(f"{arm}: finished, skipped")
            continue
        spec = dataclasses.replace(cbwm.phase_spec(config, VARIANT, SEED, novelty, "source"),
                                   pre_steps=SOURCE_STEPS, post_steps=SOURCE_STEPS)
        probe = cbwm.probe_set(data, config.pretrain, spec.agent_config().dreamer.seq_len)
        result = cbwm.run_online_phase(spec, "source", model, directory, probe, run_id=f"SpatialScene-{arm}-s0",
                                       parts=parts)
        (directory / "done.json").write_text(json.dumps(result, indent=2))
        log(f"{arm}: {result}")


def _scene_task(name: str):
    """The :class:`~otta_lib.experiments.cbwm.SceneTask` a dataset's task name (``SceneTask.name``) stands for."""
    from otta_lib.experiments import cbwm

    scene, *parts = name.split("/")
    fields = {}
    for part in parts:
        key, _, value = part.partition("=")
        if key == "target":
            fields["target"] = tuple(value.split("-"))
        elif key == "start":
            fields["start"] = tuple(int(v) for v in value.split(","))
        elif key == "cabinet":
            fields["cabinet"] = value == "True"
        else:
            fields[key] = True
    task = cbwm.SceneTask(scene, **fields)
    if task.name != name:
        raise ValueError(f"task name {name!r} parsed as {task.name!r}")
    return task


def m0_eval(log, episodes: int = 3, max_steps: int = 256) -> list[dict]:
    from otta_lib.experiments import cbwm

    config = protocol_config()
    protocol = cbwm.Protocol(config, HERE / "runs-m0", log=log)
    if not protocol.finished(SEED, VARIANT, "pretrain"):
        raise SystemExit("M0 is not pre-trained yet: run the m0 arm first")
    spec = cbwm.phase_spec(config, VARIANT, SEED, config.pairs[0], "source")
    agent, eval_env = cbwm.build_agent(spec, 0)
    cbwm.load_model(agent, protocol.phase_dir(SEED, VARIANT, "pretrain") / "model.pt")
    names = json.loads((protocol.seed_dir(SEED) / "dataset.json").read_text())["tasks"]
    eval_env.get_wrapper_attr("set_next_phase")(0)
    envs = [(name, cbwm._pixel_env(_scene_task(name).make_base(max_steps=max_steps))) for name in names]
    envs.append(("T1 (SpatialScene, the source phase's evaluation env)", eval_env))
    rows = []
    for name, env in envs:
        for mode in ("greedy", "sampled"):
            for episode in range(episodes):
                obs, _ = env.reset(seed=10_000 + episode)
                state, ret, length, done = None, 0.0, 0, False
                while not done:
                    action, state = agent.act(obs, state, deterministic=mode == "greedy")
                    obs, reward, terminated, truncated, _ = env.step(action)
                    ret, length, done = ret + float(reward), length + 1, terminated or truncated
                rows.append({"task": name, "mode": mode, "episode": episode, "return": ret, "length": length,
                             "success": ret > 0})
        done_rows = [r for r in rows if r["task"] == name]
        log(f"m0-eval: {name}: {sum(r['success'] for r in done_rows)} of {len(done_rows)} succeeded")
    agent.close()
    return rows


def main(arm: str) -> int:
    torch.set_num_threads(1)
    log = _log(arm)
    if arm == "random":
        import pandas as pd
        table = pd.DataFrame(random_rates())
        table.to_csv(HERE / "random.csv", index=False)
        log(table.to_string(index=False))
    elif arm == "scratch":
        scratch(log)
    elif arm == "m0":
        m0(log)
    elif arm == "m0-eval":
        import pandas as pd
        pd.DataFrame(m0_eval(log)).to_csv(HERE / "m0_eval.csv", index=False)
    elif arm in SOURCE_ARMS:   # one source phase alone (M0 pre-trained first if it is not yet)
        m0(log, (arm,))
    else:
        raise SystemExit(f"unknown arm {arm!r}; allowed: random, scratch, m0, m0-eval, {', '.join(SOURCE_ARMS)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
