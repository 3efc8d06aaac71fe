"""DreamerV3 gradient steps/s: ours against sheeprl 0.8.4 (the peer), same model size, batch and threads.

Two halves in one file:

* the **peer measurement** (``--peer ENV``) runs inside a throw-away venv that holds sheeprl 0.8.4 (never the
  project's lock, see DESIGN.md). It builds sheeprl's own configuration (``exp=dreamer_v3 algo=dreamer_v3_XS``,
  vector observations, batch 16 x sequence 64, horizon 15, ``fabric.precision=32-true``) and runs sheeprl's own
  training loop (``sheeprl.cli.run_algorithm`` -> ``sheeprl.algos.dreamer_v3.dreamer_v3.main``): random actions
  fill sheeprl's replay buffer for ``algo.learning_starts`` steps, then the first training iteration does
  ``algo.per_rank_pretrain_steps`` gradient steps back to back. Nothing of sheeprl is re-implemented here: the
  module-level ``train`` (one world-model + actor + critic update) and ``build_agent`` of
  ``sheeprl.algos.dreamer_v3.dreamer_v3`` are wrapped, the first to time each call, the second to count
  parameters. Its first ``warmup`` calls are dropped and the next ``timed`` ones are timed: the batch sampling and
  sheeprl's target-critic EMA (both between ``train`` calls) and all env interaction are outside the timing.
  It prints one JSON object on stdout (sheeprl's own prints go to stderr).
* the **driver** (``python -m otta_lib.bench.dreamer_peers --out data/bench/dreamer_peers.json``, project venv)
  creates or reuses the peer venv, then for each env alternates ours / peer measurements, each in a fresh
  subprocess (so that peak RSS is each one's own), and writes one JSON table.

Ours (``--ours ENV``, project venv) is :class:`otta_lib.agents.dreamer.DreamerAgent` at ``DreamerConfig.v3("xs")``
(Table B.1 XS: GRU 256, 32x32 latents, 1x256 MLPs; batch 16 x 64, horizon 15): its replay is filled by
``learn`` with random actions (``prefill`` above the fill, so no update runs), then ``_update`` -- one
world-model + actor + critic update, which also samples its batch from the replay and updates the slow critic --
is called ``warmup`` times untimed and ``timed`` times timed. The batch sampling is timed apart and reported.

Envs: ``dummy`` -- sheeprl's ``discrete_dummy`` (10-d ``state`` vector, ``Discrete(2)``, 5-step episodes, zero
reward); ours runs on a gymnasium env with the same spaces and episodes (:func:`_dummy_env`). ``cartpole`` --
dm_control ``cartpole/swingup`` with state observations (5-d), continuous 1-d action: sheeprl's ``env=dmc``
wrapper (``from_vectors=True from_pixels=False``), ours the project's dm_control env (``CartpolePoleLength*``
with its novelty never injected, i.e. the stock suite task).

Threads: both sides run with 2 intra-op torch threads, which is what sheeprl gets on this 2-core machine:
its config says ``num_threads: 1``, but ``sheeprl.cli.run_algorithm`` only writes it to ``OMP_NUM_THREADS``
after torch is imported, which leaves torch at its default (the number of cores). The measurement sets
``torch.set_num_threads`` explicitly and records ``torch.get_num_threads()``.

Each update is timed in wall-clock and in process CPU time (both torch threads summed); on a shared machine the
first is this process's share of it, the second less sensitive to the other jobs (though OpenMP spin-waits
inflate it under oversubscription). The load average before and after every measurement is recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PEER_VERSION = "0.8.4"
TORCH_VERSION = "2.13.0"  # the CPU wheel on this machine's disk; a bare "torch" would pull a CUDA build
ENVS = ("dummy", "cartpole")
BATCH, SEQ_LEN, HORIZON = 16, 64, 15
THREADS = 2
FILL_STEPS = 512       # random env steps before the first update (sheeprl's default algo.learning_starts is 1024)
CAPACITY = 100_000     # replay capacity in steps, the same on both sides
SEED = 42
DEFAULT_VENV = ".peers-venv"
REPO = Path(__file__).resolve().parents[2]

# sheeprl configuration, shared by both envs (Hydra overrides of sheeprl's own config tree).
_PEER_COMMON = (
    "exp=dreamer_v3", "algo=dreamer_v3_XS", "fabric.accelerator=cpu", "fabric.devices=1",
    "fabric.precision=32-true", f"algo.per_rank_batch_size={BATCH}", f"algo.per_rank_sequence_length={SEQ_LEN}",
    f"algo.horizon={HORIZON}", "env.num_envs=1", f"buffer.size={CAPACITY}", "buffer.memmap=False",
    "buffer.checkpoint=False", "checkpoint.every=0", "checkpoint.save_last=False", "metric.log_level=0",
    "algo.run_test=False", "model_manager.disabled=True", "env.capture_video=False",
    "algo.cnn_keys.encoder=[]", "algo.cnn_keys.decoder=[]", "algo.mlp_keys.encoder=[state]",
    "algo.mlp_keys.decoder=[state]", f"seed={SEED}",
)
_PEER_ENV = {
    "dummy": ("env=dummy", "env.id=discrete_dummy"),
    "cartpole": ("env=dmc", "env.wrapper.domain_name=cartpole", "env.wrapper.task_name=swingup",
                 "env.wrapper.from_vectors=True", "env.wrapper.from_pixels=False", "env.action_repeat=1",
                 "env.max_episode_steps=-1"),
}


def peer_overrides(env: str, warmup: int, timed: int) -> list[str]:
    """sheeprl's Hydra overrides for one measurement: ``warmup + timed`` pretraining steps on a filled buffer."""
    if env not in _PEER_ENV:
        raise ValueError(f"unknown env {env!r}; choose one of {list(ENVS)}")
    _check_counts(warmup, timed)
    return [*_PEER_COMMON, *_PEER_ENV[env], f"algo.learning_starts={FILL_STEPS}", f"algo.total_steps={FILL_STEPS}",
            f"algo.per_rank_pretrain_steps={warmup + timed}"]


def _check_counts(warmup: int, timed: int) -> None:
    if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"warmup must be an int >= 0, got {warmup!r}")
    if isinstance(timed, bool) or not isinstance(timed, int) or timed < 1:
        raise ValueError(f"timed must be an int >= 1, got {timed!r}")


# -- shared helpers ------------------------------------------------------------------------------------------
def peak_rss_mib() -> float:
    """This process's peak resident set size (Linux reports ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _median(values) -> float:
    ordered = sorted(values)
    n = len(ordered)
    return ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])


def summarize(times: list[float], cpu_times: list[float] | None = None) -> dict:
    """Rate and spread of per-update wall times (seconds), and of process CPU times where given.

    On a shared machine the wall rate is this process's share of it; process CPU time (summed over the torch
    threads) is less sensitive to the other jobs' load.
    """
    if not times:
        raise ValueError("no timed updates")
    n = len(times)
    out = {"updates": n, "seconds": sum(times), "steps_per_s": n / sum(times), "median_s": _median(times),
           "min_s": min(times), "max_s": max(times)}
    if cpu_times:
        if len(cpu_times) != n:
            raise ValueError(f"{len(cpu_times)} CPU times for {n} updates")
        out.update(cpu_seconds=sum(cpu_times), steps_per_cpu_s=n / sum(cpu_times), median_cpu_s=_median(cpu_times))
    return out


def _versions(names) -> dict:
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _torch_settings(torch) -> dict:
    info = {"num_threads": torch.get_num_threads(), "num_interop_threads": torch.get_num_interop_threads(),
            "float32_matmul_precision": torch.get_float32_matmul_precision()}
    with contextlib.suppress(Exception):
        info["mkldnn_matmul_fp32_precision"] = torch.backends.mkldnn.matmul.fp32_precision
    return info


def _json_default(value):
    """numpy scalars and arrays (and anything else with ``item``/``tolist``) as plain JSON values."""
    for attr in ("tolist", "item"):
        if hasattr(value, attr):
            return getattr(value, attr)()
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def dumps(obj, **kwargs) -> str:
    return json.dumps(obj, default=_json_default, **kwargs)


def _params(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


# -- the peer measurement (runs in the sheeprl venv) -----------------------------------------------------------
def measure_peer(env: str, warmup: int = 5, timed: int = 20, threads: int = THREADS) -> dict:
    """sheeprl 0.8.4 DreamerV3-XS: time its ``train`` calls inside its own ``main`` (see the module docstring)."""
    import torch

    torch.set_num_threads(threads)
    import sheeprl
    import sheeprl.algos.dreamer_v3.dreamer_v3 as dv3
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    from sheeprl.cli import check_configs, run_algorithm
    from sheeprl.utils.utils import dotdict

    overrides = peer_overrides(env, warmup, timed)
    with initialize_config_dir(config_dir=str(Path(sheeprl.__file__).parent / "configs"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    cfg = dotdict(OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True))
    check_configs(cfg)

    times, cpu_times, params, spaces = [], [], {}, {}
    original_train, original_build = dv3.train, dv3.build_agent

    def timed_train(*args, **kwargs):
        start, cpu = time.perf_counter(), time.process_time()
        out = original_train(*args, **kwargs)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu)
        return out

    def counted_build(fabric, actions_dim, is_continuous, cfg_, obs_space, *rest, **kwargs):
        world_model, actor, critic, target_critic, player = original_build(
            fabric, actions_dim, is_continuous, cfg_, obs_space, *rest, **kwargs)
        params.update(world_model=_params(world_model), actor=_params(actor), critic=_params(critic),
                      target_critic=_params(target_critic))
        params["total"] = params["world_model"] + params["actor"] + params["critic"]
        params["world_model_parts"] = {name: _params(child) for name, child in world_model.named_children()}
        spaces.update(observation=str(obs_space), actions_dim=[int(d) for d in actions_dim], continuous=bool(is_continuous))
        return world_model, actor, critic, target_critic, player

    dv3.train, dv3.build_agent = timed_train, counted_build
    start = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="sheeprl-bench-") as logs, contextlib.chdir(logs), \
                contextlib.redirect_stdout(sys.stderr):
            run_algorithm(cfg)
            settings = _torch_settings(torch)
    finally:
        dv3.train, dv3.build_agent = original_train, original_build
    wall = time.perf_counter() - start
    if len(times) < warmup + timed:
        raise RuntimeError(f"sheeprl ran {len(times)} gradient steps, fewer than warmup + timed = {warmup + timed}")
    return {
        "side": "peer", "impl": f"sheeprl {sheeprl.__version__} DreamerV3 (dreamer_v3_XS)", "env": env,
        "env_id": cfg.env.id, "spaces": spaces, "params": params, "warmup": warmup,
        "gradient_steps_run": len(times),
        "timing": summarize(times[warmup:warmup + timed], cpu_times[warmup:warmup + timed]),
        "warmup_s": times[:warmup], "timed_s": times[warmup:warmup + timed],
        "timed_cpu_s": cpu_times[warmup:warmup + timed], "peak_rss_mib": peak_rss_mib(),
        "wall_s": wall, "torch": settings, "overrides": overrides,
        "config": {"batch": cfg.algo.per_rank_batch_size, "seq_len": cfg.algo.per_rank_sequence_length,
                   "horizon": cfg.algo.horizon, "precision": cfg.fabric.precision,
                   "dense_units": cfg.algo.dense_units, "mlp_layers": cfg.algo.mlp_layers,
                   "recurrent_state_size": cfg.algo.world_model.recurrent_model.recurrent_state_size,
                   "stochastic_size": cfg.algo.world_model.stochastic_size,
                   "discrete_size": cfg.algo.world_model.discrete_size, "compile": cfg.algo.compile.enabled,
                   "buffer_size": cfg.buffer.size, "learning_starts": cfg.algo.learning_starts,
                   "num_threads_config": cfg.num_threads,
                   "float32_matmul_precision_config": cfg.float32_matmul_precision},
        "versions": _versions(("sheeprl", "torch", "lightning", "hydra-core", "numpy", "gymnasium", "dm_control",
                               "mujoco")),
        "python": platform.python_version(),
    }


# -- ours (project venv) -----------------------------------------------------------------------------------------
def _dummy_env():
    """A gymnasium env with the spaces and episodes of sheeprl's ``discrete_dummy`` (vector observation only):
    a 10-d float32 ``Box(-20, 20)`` filled with the step count, ``Discrete(2)``, zero reward, terminating on the
    fifth step."""
    import gymnasium as gym
    import numpy as np

    class DiscreteDummy(gym.Env):
        observation_space = gym.spaces.Box(-20.0, 20.0, shape=(10,), dtype=np.float32)
        action_space = gym.spaces.Discrete(2)

        def __init__(self):
            self.t = 0

        def _obs(self):
            return np.full(10, self.t, dtype=np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.t = 0
            return self._obs(), {}

        def step(self, action):
            done = self.t == 4
            self.t += 1
            return self._obs(), 0.0, done, False, {}

    return DiscreteDummy()


def _ours_venv(env: str):
    from stable_baselines3.common.vec_env import DummyVecEnv

    if env == "dummy":
        return DummyVecEnv([_dummy_env])
    if env == "cartpole":
        from otta_lib.control.registry import make_control_sb3_vec_env

        # The stock swing-up: the catalogue's pole-length novelty starts at the suite's length 1 and is never injected.
        return make_control_sb3_vec_env("CartpolePoleLengthIncrease", 1, injection_step=10**12)
    raise ValueError(f"unknown env {env!r}; choose one of {list(ENVS)}")


class _NoRecorder:
    def step(self, **_):
        pass


def measure_ours(env: str, warmup: int = 5, timed: int = 20, threads: int = THREADS) -> dict:
    """Our DreamerV3 at ``DreamerConfig.v3("xs")``: time ``DreamerAgent._update`` on a randomly filled replay."""
    _check_counts(warmup, timed)
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig

    config = DreamerConfig.v3("xs", batch_size=BATCH, seq_len=SEQ_LEN, horizon=HORIZON, capacity=CAPACITY,
                              prefill=FILL_STEPS + 1)
    venv = _ours_venv(env)
    agent = DreamerAgent(venv, config, seed=SEED)
    start = time.perf_counter()
    agent.learn(FILL_STEPS, _NoRecorder())   # random actions (env steps < prefill), no update
    if agent.wm_updates or not agent.replay.can_sample():
        raise RuntimeError("the fill ran an update or left too few steps to sample a sequence")
    times, cpu_times = [], []
    for _ in range(warmup + timed):
        t0, c0 = time.perf_counter(), time.process_time()
        agent._update()
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
    rng = np.random.default_rng(SEED)
    sample_times = []
    for _ in range(timed):
        t0 = time.perf_counter()
        agent.replay.sample(config.batch_size, rng)
        sample_times.append(time.perf_counter() - t0)
    wall = time.perf_counter() - start
    params = {"world_model": _params(agent.wm), "actor": _params(agent.actor), "critic": _params(agent.critic),
              "slow_critic": _params(agent.slow_critic)}
    params["total"] = params["world_model"] + params["actor"] + params["critic"]
    params["world_model_parts"] = {name: _params(child) for name, child in agent.wm.named_children()}
    out = {
        "side": "ours", "impl": "otta_lib.agents.dreamer.DreamerAgent, DreamerConfig.v3('xs')", "env": env,
        "spaces": {"observation": str(venv.observation_space), "action": str(venv.action_space),
                   "continuous": not agent.discrete},
        "params": params, "warmup": warmup, "gradient_steps_run": agent.wm_updates,
        "timing": summarize(times[warmup:], cpu_times[warmup:]), "warmup_s": times[:warmup],
        "timed_s": times[warmup:], "timed_cpu_s": cpu_times[warmup:],
        "replay_sample_median_s": summarize(sample_times)["median_s"], "peak_rss_mib": peak_rss_mib(),
        "wall_s": wall, "torch": _torch_settings(torch),
        "config": {"batch": config.batch_size, "seq_len": config.seq_len, "horizon": config.horizon,
                   "precision": "fp32", "size": dict(vars(config.size)), "capacity": config.capacity,
                   "fill_steps": FILL_STEPS},
        "versions": _versions(("otta", "torch", "numpy", "gymnasium", "dm_control", "mujoco",
                               "stable_baselines3")),
        "git_commit": _git_commit(), "dreamer_source_sha256": _dreamer_source_hash(),
        "python": platform.python_version(),
    }
    venv.close()
    return out


def _dreamer_source_hash() -> str:
    """Of ``otta_lib/agents/dreamer/*.py`` as measured (the package may have uncommitted changes)."""
    import hashlib

    digest = hashlib.sha256()
    for path in sorted((REPO / "otta_lib" / "agents" / "dreamer").glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


# -- the driver ------------------------------------------------------------------------------------------------
def venv_python(venv: Path) -> Path:
    return Path(venv) / "bin" / "python"


def install_commands(venv: Path, base_python: str, dm_control: str | None, mujoco: str | None) -> list[list[str]]:
    """The commands that build the peer venv. torch goes in first, pinned to the local CPU wheel, and stays
    pinned in the second command, so that sheeprl's ``torch>=2.6`` is already met and pip fetches no CUDA
    build; dm_control and mujoco are pinned to the project venv's versions (sheeprl's ``dmc`` extra only asks
    for ``dm_control>=1.0.12``)."""
    py = str(venv_python(venv))
    second = [py, "-m", "pip", "install", "--quiet", f"torch=={TORCH_VERSION}", f"sheeprl=={PEER_VERSION}"]
    second += [f"dm_control=={dm_control}"] if dm_control else ["dm_control"]
    if mujoco:
        second.append(f"mujoco=={mujoco}")
    return [[base_python, "-m", "venv", str(venv)],
            [py, "-m", "pip", "install", "--quiet", f"torch=={TORCH_VERSION}"],
            second]


def peer_venv_ok(venv: Path) -> dict | None:
    """The peer venv's versions if it has sheeprl 0.8.4 with the CPU torch, else None."""
    py = venv_python(venv)
    if not py.exists():
        return None
    probe = ("import json; from importlib import metadata as m; "
             "print(json.dumps({n: m.version(n) for n in ('sheeprl', 'torch', 'dm_control', 'mujoco')}))")
    try:
        done = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, timeout=120, check=True)
        versions = json.loads(done.stdout.strip().splitlines()[-1])
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return None
    if versions.get("sheeprl") != PEER_VERSION or not str(versions.get("torch", "")).startswith(TORCH_VERSION):
        return None
    return versions


def ensure_peer_venv(venv: Path, log=print) -> dict:
    """Create (or reuse) the throw-away sheeprl venv; return how it was made."""
    venv = Path(venv)
    found = peer_venv_ok(venv)
    if found is not None:
        return {"venv": str(venv), "reused": True, "versions": found}
    own = _versions(("dm_control", "mujoco"))
    commands = install_commands(venv, sys.executable if not _in_venv() else _base_python(), own["dm_control"],
                                own["mujoco"])
    start = time.perf_counter()
    for cmd in commands:
        log("+ " + shlex.join(cmd))
        subprocess.run(cmd, check=True)
    found = peer_venv_ok(venv)
    if found is None:
        raise RuntimeError(f"{venv} was built but does not hold sheeprl {PEER_VERSION} with torch {TORCH_VERSION}")
    return {"venv": str(venv), "reused": False, "versions": found, "commands": [shlex.join(c) for c in commands],
            "install_s": time.perf_counter() - start}


def _in_venv() -> bool:
    return sys.prefix != getattr(sys, "base_prefix", sys.prefix)


def _base_python() -> str:
    """The interpreter this venv was made from (a venv made from a venv would inherit nothing, but is cleaner)."""
    base = Path(sys.base_prefix) / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    return str(base) if base.exists() else "python3"


def measure_command(side: str, env: str, warmup: int, timed: int, venv: Path) -> list[str]:
    """The subprocess of one measurement: the peer runs this file by path in its venv (it imports nothing of
    otta), ours runs the module in the project's interpreter."""
    counts = ["--warmup", str(warmup), "--timed", str(timed)]
    if side == "peer":
        return [str(venv_python(venv)), str(Path(__file__).resolve()), "--peer", env, *counts]
    if side == "ours":
        return [sys.executable, "-m", "otta_lib.bench.dreamer_peers", "--ours", env, *counts]
    raise ValueError(f"side must be 'ours' or 'peer', got {side!r}")


def schedule(envs, repeats: int) -> list[tuple[str, str]]:
    """(env, side) in run order: pairs alternate ours-peer and peer-ours (counted over all envs, so one repeat
    per env still alternates from one env to the next), so that load drift hits both sides alike."""
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    order, k = [], 0
    for env in envs:
        for _ in range(repeats):
            pair = ("ours", "peer") if k % 2 == 0 else ("peer", "ours")
            order += [(env, side) for side in pair]
            k += 1
    return order


def parse_json_stdout(stdout: str) -> dict:
    """The last line of ``stdout`` that is a JSON object."""
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    raise ValueError("no JSON object on the measurement's stdout")


def run_measurement(side: str, env: str, warmup: int, timed: int, venv: Path, timeout: float = 3600) -> dict:
    cmd = measure_command(side, env, warmup, timed, venv)
    load_before = os.getloadavg()
    environ = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=environ)
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-30:])
        return {"side": side, "env": env, "error": f"exit {done.returncode}", "stderr_tail": tail,
                "loadavg_before": list(load_before), "loadavg_after": list(os.getloadavg())}
    result = parse_json_stdout(done.stdout)
    result["loadavg_before"], result["loadavg_after"] = list(load_before), list(os.getloadavg())
    return result


def pooled(runs: list[dict]) -> dict | None:
    """All timed updates of one side on one env: rate over the pooled time, per-run rates, worst peak RSS."""
    good = [r for r in runs if "timing" in r]
    if not good:
        return None
    times = [t for r in good for t in r["timed_s"]]
    cpu = [t for r in good for t in r.get("timed_cpu_s", [])]
    out = summarize(times, cpu if len(cpu) == len(times) else None)
    out["per_run_steps_per_s"] = [r["timing"]["steps_per_s"] for r in good]
    out["peak_rss_mib"] = max(r["peak_rss_mib"] for r in good)
    out["params"] = good[0]["params"]["total"]
    out["runs"] = len(good)
    return out


def assemble(measurements: list[dict], *, machine: dict, peer_install: dict, settings: dict,
             notes: list[str]) -> dict:
    """The result table: per env, ours and the peer pooled, the ratio ours/peer of gradient steps/s."""
    envs = []
    for m in measurements:
        if m["env"] not in envs:
            envs.append(m["env"])
    per_env = {}
    for env in envs:
        ours = pooled([m for m in measurements if m["env"] == env and m["side"] == "ours"])
        peer = pooled([m for m in measurements if m["env"] == env and m["side"] == "peer"])
        entry = {"ours": ours, "peer": peer, "ratio_ours_over_peer": None, "params_ratio_ours_over_peer": None,
                 "errors": [{k: m[k] for k in ("side", "error", "stderr_tail") if k in m}
                            for m in measurements if m["env"] == env and "error" in m]}
        if ours and peer:
            entry["ratio_ours_over_peer"] = ours["steps_per_s"] / peer["steps_per_s"]
            entry["median_ratio_ours_over_peer"] = peer["median_s"] / ours["median_s"]
            entry["params_ratio_ours_over_peer"] = ours["params"] / peer["params"]
            if "steps_per_cpu_s" in ours and "steps_per_cpu_s" in peer:
                entry["cpu_ratio_ours_over_peer"] = ours["steps_per_cpu_s"] / peer["steps_per_cpu_s"]
        per_env[env] = entry
    first = {side: next((m for m in measurements if m["side"] == side and "versions" in m), {}) for side in
             ("ours", "peer")}
    return {
        "benchmark": "DreamerV3 gradient steps/s (one world-model + actor + critic update each): otta vs sheeprl "
                     f"{PEER_VERSION}, XS size, batch {BATCH} x {SEQ_LEN}, horizon {HORIZON}, fp32, "
                     f"{settings.get('threads', THREADS)} torch threads",
        "settings": settings,
        "results": per_env,
        "params": {env: {side: (per_env[env][side] or {}).get("params") for side in ("ours", "peer")}
                   for env in per_env},
        "versions": {side: first[side].get("versions") for side in ("ours", "peer")},
        "machine": machine,
        "peer_install": peer_install,
        "notes": notes,
        "measurements": measurements,
    }


def machine_info() -> dict:
    info = {"nproc": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "cpu": None, "mem_gib": None}
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["mem_gib"] = round(int(line.split()[1]) / 2**20, 1)
    with contextlib.suppress(AttributeError, OSError):
        info["affinity"] = sorted(os.sched_getaffinity(0))
    return info


NOTES = [
    "Both sides time one full update per call on batches of 16 sequences x 64 steps from a replay filled by "
    f"{FILL_STEPS} random-action env steps; the first `warmup` calls of each measurement are dropped.",
    "Peer: sheeprl's own dreamer_v3.main is run unchanged (exp=dreamer_v3 algo=dreamer_v3_XS, vector keys "
    "[state], replay_ratio 1, per_rank_pretrain_steps = warmup + timed); its module-level `train` is wrapped with "
    "a timer and `build_agent` with a parameter count. Batch sampling and the target-critic EMA happen between "
    "`train` calls, so they are not timed.",
    "Ours: DreamerAgent._update, which samples its batch from the replay and updates the slow critic inside the "
    "call, so both are timed; `replay_sample_median_s` is the sampling alone.",
    "Threads: sheeprl's config has num_threads: 1, written to OMP_NUM_THREADS by sheeprl.cli.run_algorithm only "
    "after torch is imported, so sheeprl runs with torch's default = the core count (2 here); both sides set 2.",
    "float32_matmul_precision: sheeprl's run_algorithm sets 'high' (its config); ours leaves torch's 'highest'. "
    "Both compute in fp32 (sheeprl fabric.precision=32-true).",
    "Parameter totals are world model + actor + critic (the target/slow critic is a copy, not counted).",
    "The machine is shared with other jobs: `steps_per_s` is wall clock (this process's share of the machine), "
    "`steps_per_cpu_s` is over process CPU time summed over both torch threads, less sensitive to the others' "
    "load; `cpu_ratio_ours_over_peer` compares those. See machine.loadavg_* and each measurement's loadavg.",
    "Each measurement is its own subprocess, so peak RSS (ru_maxrss) is that process's: interpreter, imports, "
    "env, replay and training.",
]


def run_driver(out: str, warmup: int = 3, timed: int = 10, repeats: int = 2, envs=ENVS,
               venv: str = DEFAULT_VENV, log=print) -> int:
    from otta_lib.bench import write_result  # here: the peer half of this file runs where otta_lib is not installed

    _check_counts(warmup, timed)
    venv_path = Path(venv) if Path(venv).is_absolute() else REPO / venv
    load_start = os.getloadavg()
    wall_start = time.time()
    peer_install = ensure_peer_venv(venv_path, log=log)
    log(f"peer venv: {peer_install}")
    measurements = []
    for env, side in schedule(envs, repeats):
        log(f"[{time.strftime('%H:%M:%S')}] {side} on {env} ...")
        result = run_measurement(side, env, warmup, timed, venv_path)
        if "error" in result:
            log(f"  failed: {result['error']}\n{result['stderr_tail']}")
        else:
            log(f"  {result['timing']['steps_per_s']:.3f} gradient steps/s "
                f"({result['timing']['median_cpu_s']:.2f} CPU-s per step), {result['params']['total']:,} params, "
                f"peak RSS {result['peak_rss_mib']:.0f} MiB")
        measurements.append(result)
    machine = machine_info()
    machine["loadavg_start"], machine["loadavg_end"] = list(load_start), list(os.getloadavg())
    machine["wall_s"] = time.time() - wall_start
    settings = {"batch": BATCH, "seq_len": SEQ_LEN, "horizon": HORIZON, "precision": "fp32", "threads": THREADS,
                "size": "XS (V3 Table B.1; sheeprl dreamer_v3_XS)", "warmup": warmup, "timed": timed,
                "repeats": repeats, "envs": list(envs), "fill_steps": FILL_STEPS, "capacity": CAPACITY,
                "seed": SEED, "order": [f"{e}:{s}" for e, s in schedule(envs, repeats)]}
    result = assemble(measurements, machine=machine, peer_install=peer_install, settings=settings, notes=NOTES)
    write_result(out, result, indent=1, default=_json_default)
    for env, entry in result["results"].items():
        if entry["ratio_ours_over_peer"] is not None:
            log(f"{env}: ours {entry['ours']['steps_per_s']:.3f} vs sheeprl {entry['peer']['steps_per_s']:.3f} "
                f"gradient steps/s (ours/peer {entry['ratio_ours_over_peer']:.2f}); params ours "
                f"{entry['ours']['params']:,} vs sheeprl {entry['peer']['params']:,}")
        else:
            log(f"{env}: incomplete ({len(entry['errors'])} failed measurements)")
    log(f"wrote {path}")
    return 0 if all(e["ratio_ours_over_peer"] is not None for e in result["results"].values()) else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--peer", choices=ENVS, help="run the sheeprl measurement here (inside the peer venv)")
    what.add_argument("--ours", choices=ENVS, help="run our measurement here (project venv)")
    parser.add_argument("--out", default="data/bench/dreamer_peers.json")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--timed", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2, help="measurements per side and env (driver)")
    parser.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    parser.add_argument("--venv", default=DEFAULT_VENV, help="the throw-away sheeprl venv (relative: to the repo)")
    args = parser.parse_args(argv)
    if args.peer:
        print(dumps(measure_peer(args.peer, args.warmup, args.timed)))
        return 0
    if args.ours:
        print(dumps(measure_ours(args.ours, args.warmup, args.timed)))
        return 0
    return run_driver(args.out, args.warmup, args.timed, args.repeats, tuple(args.envs), args.venv,
                      log=lambda msg: print(msg, file=sys.stderr, flush=True))


if __name__ == "__main__":
    sys.exit(main())
